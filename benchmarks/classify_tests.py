"""What each test function checks against: independent truth, the package's own second implementation, or behaviour.

    python benchmarks/classify_tests.py [--list] [--json out/test_classes.json]

The count docs/architecture.md quotes ("share of test functions checked against independent truth") comes from
this script, by rules a reader can audit, applied to the source of ``tests/test_*.py`` (``ast``, nothing runs):

* a **test function** is a module-level ``def test_*`` (a parametrised function counts once; ``--list`` also gives
  the collected count with each function's parameter cases, from the ``parametrize`` marks' argument lists);
* its **text** is its own source (docstring and comments included) plus the source of the module-level helper
  functions and fixtures it names, followed two levels deep (the references a test reaches through a helper such as
  ``reference_run`` or ``lammps_and_package``);
* **independent truth** (class ``truth``), when the text names a reference that does not share the engine's code
  (or uses a name imported from such a module, :data:`TRUTH_MODULES`):
  a second code (LAMMPS: ``lammps``; magpylib), arbitrary precision or scipy's integrators and special functions
  (``mpmath``, ``scipy``), the exact discrete theory (``omm_magnets.theory``: energetics, normal modes, buckling,
  the elastica; ``omm_magnets.dipolar``'s exact pair sums; the test module's own numpy reference of a formula),
  finite differences of the energy, a conservation law or a symmetry, an analytic formula or closed form. The
  markers are the words below (:data:`TRUTH_MARKERS`), matched in the text as whole words, case-insensitive, with
  ``_`` read as a space (so a test's name counts: ``test_energy_conservation_is_second_order``);
* **second implementation** (class ``second``), when it has no truth marker but compares two of the package's own
  paths (native kernel against custom forces, CustomIntegrator, another platform or thread count):
  :data:`SECOND_MARKERS`;
* **behaviour** otherwise (input checks, files written, errors, the layering, caching, the CLI).

The rules err on the side of counting: a test whose docstring says "exact" but only checks a file's presence would be
miscounted; ``--list`` prints every test with its class and the first marker that decided it, for review.
"""
from __future__ import annotations

import argparse
import ast
import json
import re
from collections import Counter
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1] / "tests"

#: References independent of the engine's code (module docstring); regular expressions, whole words.
TRUTH_MARKERS = (
    r"lammps", r"magpylib", r"mpmath", r"scipy", r"solve_ivp", r"quad", r"brentq",
    r"omm_magnets\.theory", r"theory\.\w+", r"en\.\w+", r"energetics", r"normal[ -]modes?", r"ring_modes",
    r"critical_g", r"euler_load", r"elastica", r"dipole_energy", r"dipole_forces", r"dipole_torques",
    r"finite[ -]differences?", r"central difference", r"conserv\w*", r"symmetr\w*", r"analytic\w*",
    r"closed[ -]form", r"exact(ly)? (sum|sums|formula|solution|answer|result)", r"richardson",
    r"numpy reference", r"reference_run", r"lammps_contact", r"hertz_contact_time", r"scaled_collision",
    r"t_c", r"restitution_from_damping", r"virial", r"equipartition", r"momentum",
    r"five sevenths", r"5/7", r"hand[ -]derived", r"by hand", r"exact rotation", r"energy (conservation|drift|error)",
    r"second[ -]order", r"newton's third law", r"steady state", r"terminal velocity", r"coulomb",
    r"requested restitution", r"linear stability",
)
#: Modules whose names, imported by a test module and used by a test (or its helpers), make it a truth check: the
#: exact theory, the exact numpy pair sums, a second code, arbitrary precision, scipy.
TRUTH_MODULES = ("omm_magnets.theory", "omm_magnets.dipolar", "omm_magnets.restitution", "scipy", "mpmath",
                 "magpylib", "lammps")
#: Comparisons of the package's own two paths (module docstring).
SECOND_MARKERS = (r"custom[_ ]force\w*", r"customintegrator", r"custom_baoab", r"integrator=\"custom\"",
                  r"native", r"reference platform", r"opencl", r"thread counts?", r"bit[ -]for[ -]bit",
                  r"same trajectory", r"to the bit")


def functions(tree: ast.Module) -> dict:
    return {node.name: node for node in tree.body if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))}


def names_used(node) -> set:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name)} | \
           {n.arg for n in ast.walk(node) if isinstance(n, ast.arg)}


def imported_names(tree: ast.Module) -> dict:
    """Name -> the module it was imported from (module-level ``import`` and ``from ... import``)."""
    found = {}
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.module:
            for alias in node.names:             # a name from X is X.name (a submodule or a function of X)
                found[alias.asname or alias.name] = f"{node.module}.{alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                found[alias.asname or alias.name.split(".")[0]] = alias.name
    return found


def text_of(name: str, defs: dict, source: str, depth: int = 2, seen=None) -> tuple[str, set]:
    """The function's source and that of the module-level helpers and fixtures it names, ``depth`` levels, and
    every name they use."""
    seen = set() if seen is None else seen
    seen.add(name)
    node = defs[name]
    text, used = ast.get_source_segment(source, node) or "", names_used(node)
    if depth:
        for other in sorted(used & set(defs) - seen):
            more, more_used = text_of(other, defs, source, depth - 1, seen)
            text, used = text + "\n" + more, used | more_used
    return text, used


def parameter_cases(node) -> int:
    """How many items pytest collects from the function: the product of its parametrize marks' list lengths
    (1 where a list is not a literal)."""
    count = 1
    for decorator in node.decorator_list:
        if isinstance(decorator, ast.Call) and ast.unparse(decorator.func).endswith("parametrize"):
            values = decorator.args[1] if len(decorator.args) > 1 else None
            if isinstance(values, (ast.List, ast.Tuple)):
                count *= max(1, len(values.elts))
    return count


def classify(text: str, modules=()) -> tuple[str, str]:
    """``(class, the marker that decided it)`` of a test's text and the modules of the imported names it uses."""
    for module in sorted(modules):
        if module.startswith(TRUTH_MODULES):
            return "truth", f"import {module}"
    lowered = text.lower().replace("_", " ")          # names match as words: energy_conservation -> conservation
    for kind, markers in (("truth", TRUTH_MARKERS), ("second", SECOND_MARKERS)):
        for marker in markers:
            if re.search(rf"\b{marker.replace('_', ' ')}\b", lowered):
                return kind, marker
    return "behaviour", ""


def classify_all(folder: Path = TESTS) -> list[dict]:
    rows = []
    for path in sorted(folder.glob("test_*.py")):
        source = path.read_text()
        tree = ast.parse(source)
        defs, imports = functions(tree), imported_names(tree)
        for name, node in defs.items():
            if not name.startswith("test_"):
                continue
            text, used = text_of(name, defs, source)
            kind, marker = classify(text, {imports[n] for n in used if n in imports})
            rows.append({"file": path.name, "test": name, "class": kind, "marker": marker,
                         "cases": parameter_cases(node)})
    return rows


def shares(rows) -> dict:
    functions_by_class = Counter(r["class"] for r in rows)
    cases_by_class = Counter()
    for r in rows:
        cases_by_class[r["class"]] += r["cases"]
    total, cases = len(rows), sum(cases_by_class.values())
    return {"functions": total, "cases": cases,
            "by_function": {k: round(v / total, 3) for k, v in sorted(functions_by_class.items())},
            "by_case": {k: round(v / cases, 3) for k, v in sorted(cases_by_class.items())},
            "counts": dict(sorted(functions_by_class.items()))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--list", action="store_true", help="print every test with its class and marker")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    rows = classify_all()
    if args.list:
        for r in rows:
            print(f"{r['class']:9s} {r['marker']:24s} {r['file']}::{r['test']} [{r['cases']}]")
    result = shares(rows)
    print(json.dumps(result, indent=1))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"shares": result, "tests": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
