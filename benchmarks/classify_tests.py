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
  or calls a name imported from such a module (:data:`TRUTH_MODULES`):
  a second code (LAMMPS: ``lammps``; magpylib), arbitrary precision or scipy's integrators and special functions
  (``mpmath``, ``scipy``), the exact discrete theory (``omm_magnets.theory``: energetics, normal modes, buckling,
  the elastica; ``omm_magnets.dipolar``'s exact pair sums; the test module's own numpy reference of a formula),
  finite differences of the energy, a conservation law or a symmetry, an analytic formula or closed form. The
  markers are the words below (:data:`TRUTH_MARKERS`), matched in the text as whole words, case-insensitive, with
  ``_`` read as a space (so a test's name counts: ``test_energy_conservation_is_second_order``) and every run of
  white space as one space (a marker split over a line break of a docstring or of ``#`` comments counts);
* three rules keep words from counting where they name no reference: a truth marker is matched in the text with
  its **string literals blanked** (docstrings and comments stay: they are the test's own words; a value it passes,
  the refused precision ``"quad"``, a file name ``"lammps.data"``, is not); an imported name counts only where the
  text **calls** it or passes it to a call (``zeta(3)``, ``theory.ring_modes(...)``), not where it reads a constant
  from it, and ``scipy.constants`` never counts (:data:`CONSTANT_MODULES`); a reviewed **override table**
  (:data:`OVERRIDES`, ``file::test -> (class, reason)``) decides the tests no rule can (a CLI test comparing printed
  JSON with the theory it calls, a native-against-custom comparison whose helper says "conserved", a truth check
  whose docstring names no reference): ``--list`` shows ``override: reason`` for each;
* **second implementation** (class ``second``), when it has no truth marker but compares two of the package's own
  paths (native kernel against custom forces, CustomIntegrator, another platform or thread count):
  :data:`SECOND_MARKERS`, matched in the whole text (a string such as ``"native"`` is how a test picks a path);
* **behaviour** otherwise (input checks, files written, errors, the layering, caching, the CLI).

The rules still err on the side of counting where a docstring names a reference the assertions do not use (a test
whose docstring says "closed form" but only checks a file's presence would be miscounted): the override table holds
those found by reading ``--list`` (2026-12-23, every truth test of the CLI, file, resume, report, stability and
LAMMPS-input modules, and the behaviour and second tests of the physics modules); ``--list`` prints every test with
its class and the marker, import or override that decided it, for review.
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
#: Tests no rule can decide, reviewed by hand: ``file::test`` -> (class, why). See the module docstring.
OVERRIDES: dict[str, tuple[str, str]] = {
    # counted as truth by a marker or an import, but checking no independent reference
    "test_architecture.py::test_constants_have_one_home_by_value": ("behaviour", "the layering's constants rule"),
    "test_architecture.py::test_the_value_check_catches_a_recomputed_constant": ("behaviour", "the layering's rule"),
    "test_architecture.py::test_constants_are_not_written_again_as_literals": ("behaviour", "the layering's rule"),
    "test_architecture.py::test_the_literal_check_catches_a_constant": ("behaviour", "the layering's rule"),
    "test_assay.py::test_cli_ring_frequency_text_and_json": ("behaviour", "printed JSON against the theory it calls"),
    "test_assay.py::test_amplitude_shift_table_is_reproduced_at_its_rows_and_bounded_beyond":
        ("behaviour", "a table lookup against its own rows"),
    "test_assay.py::test_ring_frequency_inverts_to_the_remanence":
        ("second", "the package's formula and its own inverse, round trip"),
    "test_assay.py::test_column_interval_is_theory_buckling_inverted":
        ("second", "the assay's inversion of the package's own critical_g"),
    "test_assay.py::test_the_continuum_formula_is_8_to_18_percent_off_at_n_8_to_12":
        ("behaviour", "pins the gap between two of the package's formulas to a band"),
    "test_buckling.py::test_cli_buckling_json": ("behaviour", "printed JSON against the theory it calls"),
    "test_cli_rules.py::test_jobs_beyond_the_limit_are_refused_with_their_estimate": ("behaviour", "a refusal"),
    "test_cli_rules.py::test_a_forced_long_job_checked_with_validate_only_stops_after_its_estimate":
        ("behaviour", "the CLI's estimate rule"),
    "test_cli_rules.py::test_column_with_absurd_gravity_warns_that_its_verdict_contradicts_linear_stability":
        ("behaviour", "a warning's text"),
    "test_cylinder_dynamics.py::test_the_stall_rule_waits_for_a_seed_that_accelerates_from_rest_and_stops_one_at_rest":
        ("behaviour", "the stall rule"),
    "test_cylinder_dynamics.py::test_regression_a_tight_seed_stalls": ("behaviour", "the stall rule ends the run"),
    "test_elastica.py::test_bad_compression_names_the_parameter": ("behaviour", "an input refusal"),
    "test_energetics.py::test_energy_command_json": ("behaviour", "printed JSON against the theory it calls"),
    "test_engine_integrators.py::test_every_3d_term_with_dissipation_moves_alike_on_both_integrators":
        ("second", "native step against the CustomIntegrator ('conserv' only in a helper)"),
    "test_export.py::test_lammps_dump_reads_back_in_ase": ("behaviour", "a file read back ('lammps' is the format)"),
    "test_fuzz_cli.py::test_no_input_reaches_an_internal_error": ("behaviour", "a fuzzer of the CLI"),
    "test_fuzz_cli.py::test_no_input_reaches_an_internal_error_2000": ("behaviour", "a fuzzer of the CLI"),
    "test_granular.py::test_the_slip_case_saturates_the_springs":
        ("behaviour", "exercises only the test's own reference helper"),
    "test_lammps_cylinder.py::test_input_writer_carries_the_scene": ("behaviour", "the LAMMPS input file's text"),
    "test_lammps_cylinder.py::test_an_installed_lammps_that_does_not_load_fails_and_only_a_missing_one_skips":
        ("behaviour", "the loader's failure rule"),
    "test_native_integrator.py::test_table_friction_equals_custom_baoab":
        ("second", "native against custom BAOAB ('conserv' only in a helper)"),
    "test_native_integrator.py::test_contact_damping_and_friction_equal_custom_baoab":
        ("second", "native against custom BAOAB ('conserv' only in a helper)"),
    "test_native_integrator.py::test_explicit_dissipation_api": ("second", "two ways to build one integrator, XML"),
    "test_native.py::test_rigid_dipole_dynamics_same_trajectory":
        ("second", "native against custom forces ('dipole_torques' only in a comment)"),
    "test_native.py::test_threaded_kernel_after_fork_and_from_two_python_threads":
        ("second", "one kernel's energy from a forked child and two threads, to the bit"),
    "test_opencl.py::test_energies_forces_torques_match_reference":
        ("second", "OpenCL against the Reference platform"),
    "test_ring_modes.py::test_cli_json": ("behaviour", "printed JSON against the theory it calls"),
    "test_ring_modes.py::test_cli_hertz_and_bad_input": ("behaviour", "printed JSON and a refusal"),
    "test_sphere_files.py::test_lammps_data_file_gives_the_state_that_wrote_it":
        ("behaviour", "a file round trip ('lammps' is the format)"),
    "test_sphere_files.py::test_lammps_data_file_refusals": ("behaviour", "input refusals"),
    "test_sphere_files.py::test_a_run_continues_from_its_exported_extended_xyz_and_from_a_lammps_data_file":
        ("behaviour", "a resume from exported files"),
    "test_spheres_walls.py::test_a_checkpoint_carries_the_walls_contacts_and_the_fields_time":
        ("behaviour", "a checkpoint (scipy's Rotation builds the start)"),
    "test_stability.py::test_contact_rule_by_hand": ("behaviour", "the dt rule's arithmetic"),
    "test_stability.py::test_magnetic_and_field_rules_by_hand": ("behaviour", "the dt rules' arithmetic"),
    "test_stability.py::test_auto_time_step_of_the_ring_is_the_scene_contact_time":
        ("behaviour", "the dt rule's arithmetic"),
    "test_classify_tests.py::test_the_rules_read_words_not_values_and_calls_not_constants"
    "_and_every_override_names_a_test":
        ("behaviour", "tests this script; its sample sources name markers"),
    # truth checks whose reference no marker names
    "test_buckling.py::test_gravity_term_is_m_g_z_over_e0": ("truth", "against m g a z / E0 computed in SI"),
    "test_ring_modes.py::test_natural_mass_and_inertia": ("truth", "the natural units against rho a^3 in SI"),
    "test_truth_fields.py::test_each_sphere_feels_the_field_with_its_own_moment":
        ("truth", "torques and energy against m x B and -m.B, |m| = 4 pi a^3 B_r / 3 mu0"),
    "test_ring_dynamics.py::test_pinched_ring_touches_everywhere":
        ("truth", "exact contact distances and the mode's symmetry axis"),
    "test_ring_dynamics.py::test_offset_equals_static_overlap": ("truth", "against the Hertz static overlap"),
    "test_ring_dynamics.py::test_descriptors_oscillate_at_the_right_multiple":
        ("truth", "a synthetic ring of known frequency"),
    "test_ring_dynamics.py::test_fit_recovers_damped_sinusoid_with_honest_error":
        ("truth", "a known damped sinusoid in noise, the error against the spread"),
    "test_engine.py::test_dipole_in_uniform_field_oscillates_at_sqrt_mB_over_I":
        ("truth", "the period against 2 pi sqrt(I / m B)"),
    "test_cylinder_sensitivity.py::test_the_fit_recovers_an_exact_line_and_its_zero_crossing":
        ("truth", "an exact line and N_0 = sqrt(-b/a)"),
}
#: Modules of constants: a constant read from them is a number, not a reference.
CONSTANT_MODULES = ("scipy.constants",)
#: Comparisons of the package's own two paths (module docstring).
SECOND_MARKERS = (r"custom[_ ]force\w*", r"customintegrator", r"custom_baoab",
                  r"native", r"reference platform", r"opencl", r"thread counts?", r"bit[ -]for[ -]bit",
                  r"same trajectory", r"to the bit")


def functions(tree: ast.Module) -> dict:
    return {node.name: node for node in tree.body if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))}


def names_used(node) -> set:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name)} | \
           {n.arg for n in ast.walk(node) if isinstance(n, ast.arg)}


def _root(node):
    """The name an attribute chain starts from (``scipy`` of ``scipy.special.zeta``), or None."""
    while isinstance(node, ast.Attribute):
        node = node.value
    return node.id if isinstance(node, ast.Name) else None


def names_called(node) -> set:
    """Names the node calls, directly or as the root of a called attribute chain (``zeta(3)``,
    ``theory.ring_modes(...)``, ``scipy.integrate.quad(...)``), or passes to a call (``map(dipole_energy, ...)``):
    a module or function used for what it computes. A constant read from a module (``mu_0``,
    ``scipy.constants.g``) is not among them."""
    called = set()
    for n in ast.walk(node):
        if isinstance(n, ast.Call):
            called.add(_root(n.func))
            called |= {_root(a) for a in n.args if isinstance(a, (ast.Name, ast.Attribute))
                       and not _is_constant_name(a)}
    return called - {None}


def _is_constant_name(node) -> bool:
    """``MU0``, ``units.MU0``: a constant's spelling (upper case)."""
    name = node.attr if isinstance(node, ast.Attribute) else node.id
    return name.isupper()


_LINES: dict = {}


def source_segment(source: str, node) -> str:
    """``ast.get_source_segment`` with the file's lines split once (the standard one splits the whole file at each
    call, seconds for the suite)."""
    if id(source) not in _LINES:
        _LINES.clear()
        _LINES[id(source)] = [line.encode() for line in source.splitlines(keepends=True)]
    lines = _LINES[id(source)][node.lineno - 1:node.end_lineno]
    if len(lines) == 1:
        return lines[0][node.col_offset:node.end_col_offset].decode()
    return b"".join([lines[0][node.col_offset:], *lines[1:-1], lines[-1][:node.end_col_offset]]).decode()


def without_string_literals(node, source: str) -> str:
    """The node's source with every string literal that is not a docstring blanked: a marker word inside a value
    the test passes (the refused precision ``"quad"``, a file name ``"lammps.in"``) names no reference; its
    docstring and comments are its own words and stay."""
    segment = source_segment(source, node)
    lines = segment.splitlines(keepends=True)
    first_line, first_col = node.lineno, node.col_offset
    docstrings = set()
    for n in ast.walk(node):
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and n.body \
                and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant) \
                and isinstance(n.body[0].value.value, str):
            docstrings.add(id(n.body[0].value))
    spans = []
    for n in ast.walk(node):
        if isinstance(n, ast.JoinedStr) or (isinstance(n, ast.Constant) and isinstance(n.value, str)
                                              and id(n) not in docstrings):
            spans.append((n.lineno, n.col_offset, n.end_lineno, n.end_col_offset))
    # blank from the end so earlier offsets stay valid (offsets are in UTF-8 bytes per line)
    encoded = [line.encode() for line in lines]
    for l0, c0, l1, c1 in sorted(spans, reverse=True):
        i0, i1 = l0 - first_line, l1 - first_line
        if i0 == 0:
            c0 -= first_col
        if i1 == 0:
            c1 -= first_col
        if i0 < 0 or i1 >= len(encoded):
            continue
        if i0 == i1:
            encoded[i0] = encoded[i0][:c0] + b'""' + encoded[i0][c1:]
        else:
            encoded[i0] = encoded[i0][:c0] + b'""' + encoded[i1][c1:]
            del encoded[i0 + 1:i1 + 1]
    return b"".join(encoded).decode(errors="replace")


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


_PIECES: dict = {}


def _pieces(node, source: str) -> tuple[str, str, set, set]:
    """One function's source, its words, the names it calls and uses: computed once per function (a helper is
    reached from many tests)."""
    key = (id(source), node.lineno, node.col_offset)
    if key not in _PIECES:
        _PIECES[key] = (source_segment(source, node), without_string_literals(node, source),
                        names_called(node), names_used(node))
    return _PIECES[key]


def text_of(name: str, defs: dict, source: str, depth: int = 2, seen=None) -> tuple[str, str, set]:
    """The function's source and that of the module-level helpers and fixtures it names, ``depth`` levels: in full,
    and with its string literals blanked (:func:`without_string_literals`); and every name they call."""
    seen = set() if seen is None else seen
    seen.add(name)
    text, words, called, used = _pieces(defs[name], source)
    if depth:
        for other in sorted(used & set(defs) - seen):
            more, more_words, more_called = text_of(other, defs, source, depth - 1, seen)
            text, words, called = text + "\n" + more, words + "\n" + more_words, called | more_called
    return text, words, called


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


def _words(text: str) -> str:
    """Lower case, ``_`` read as a space (names match as words: energy_conservation -> conservation), every run of
    white space (a line break and the comment's ``#`` or the docstring's indent included) one space."""
    return re.sub(r"\s+(#\s*)?", " ", text.lower().replace("_", " "))


def classify(text: str, modules=(), words: str | None = None) -> tuple[str, str]:
    """``(class, the marker that decided it)`` of a test's text and the modules of the imported names it calls.
    Truth markers are matched in ``words`` (the text without its string literals) where given, second markers in
    the whole text (``integrator="custom"``, ``platform="Reference"`` are how a test names the package's paths)."""
    for module in sorted(modules):
        if module.startswith(TRUTH_MODULES) and not module.startswith(CONSTANT_MODULES):
            return "truth", f"import {module}"
    for kind, markers, where in (("truth", TRUTH_MARKERS, text if words is None else words),
                                 ("second", SECOND_MARKERS, text)):
        lowered = _words(where)
        for marker in markers:
            # whole words: no word character either side (``\b`` would never match after a closing quote)
            if re.search(rf"(?<!\w){marker.replace('_', ' ')}(?!\w)", lowered):
                return kind, marker
    return "behaviour", ""


def classify_all(folder: Path = TESTS) -> list[dict]:
    rows = []
    for path in sorted(folder.glob("test_*.py")):
        _PIECES.clear()                        # keys hold id(source): valid for one file's source only
        source = path.read_text()
        tree = ast.parse(source)
        defs, imports = functions(tree), imported_names(tree)
        for name, node in defs.items():
            if not name.startswith("test_"):
                continue
            text, words, called = text_of(name, defs, source)
            kind, marker = classify(text, {imports[n] for n in called if n in imports}, words)
            if f"{path.name}::{name}" in OVERRIDES:
                kind, reason = OVERRIDES[f"{path.name}::{name}"]
                marker = f"override: {reason}"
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
