"""The package's layering and single homes, checked from the source (ast), not by convention.

Layers, bottom to top (docs/architecture.md): a module may import from its own layer and the ones below it only.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Source folders and the package each is installed as (pyproject's package-dir).
PACKAGES = {"omm_magnets": "omm_magnets", "systems": "omm_magnets.systems", "runs": "omm_magnets.runs",
            "analysis": "omm_magnets.analysis"}
#: Layers, bottom first: (name, module prefixes). The first matching prefix (longest first) decides.
LAYERS = [
    ("foundation", ["omm_magnets", "omm_magnets.errors", "omm_magnets.units", "omm_magnets.validation",
                    "omm_magnets.assembly", "omm_magnets.dipolar", "omm_magnets.restitution"]),
    ("geometry", ["omm_magnets.systems.geometry", "omm_magnets.systems.helix", "omm_magnets.systems.lattice"]),
    ("theory", ["omm_magnets.theory"]),
    ("forces", ["omm_magnets.forces", "omm_magnets.granular", "omm_magnets.native", "omm_magnets.terms"]),
    ("integrators", ["omm_magnets.integrators"]),
    ("engine", ["omm_magnets.engine", "omm_magnets.precision", "omm_magnets.stability"]),
    ("io", ["omm_magnets.trajectory", "omm_magnets.reporters", "omm_magnets.simulation"]),
    ("scenes", ["omm_magnets.systems"]),
    ("analysis", ["omm_magnets.analysis"]),
    ("runs", ["omm_magnets.arguments", "omm_magnets.runs"]),
    ("drivers", ["omm_magnets.analysis.figure", "omm_magnets.analysis.speed_accuracy", "omm_magnets.sweep",
                 "omm_magnets.reproduce"]),
    ("cli", ["omm_magnets.cli", "omm_magnets.commands"]),
]
PREFIXES = sorted(((prefix, rank) for rank, (_, prefixes) in enumerate(LAYERS) for prefix in prefixes),
                  key=lambda item: -len(item[0]))
#: The paper's constants: assigned in omm_magnets/theory/constants.py and nowhere else.
PAPER_CONSTANTS = ("ZETA3", "K_EFF_NATURAL", "FTILDE_LIMIT", "OMEGA_N2_CONTINUUM", "PAPER_PREFACTOR",
                   "GREENHILL_CONSTANT", "PAPER_ALPHA", "INFINITE_CHAIN_ENERGY_PER_SPHERE")


def layer_of(module: str) -> int:
    for prefix, rank in PREFIXES:
        if module == prefix or module.startswith(prefix + ".") or (
                prefix.endswith("figure") and module.startswith(prefix)):
            return rank
    raise AssertionError(f"module {module} has no layer: add it to LAYERS and docs/architecture.md")


def source_modules():
    """(module name, path) of every installed Python module."""
    for folder, package in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = path.relative_to(ROOT / folder).with_suffix("").parts
            if folder == "omm_magnets" and parts[0] in ("systems", "runs", "analysis"):
                continue
            name = ".".join((package, *parts)).removesuffix(".__init__")
            yield name, path


def imported_modules(module: str, path: Path):
    """Every omm_magnets module imported by ``path`` (top level and inside functions), with its line."""
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{base}.{node.module}" if node.module else base
            else:
                base = node.module
            names = [base] + [f"{base}.{alias.name}" for alias in node.names]
            names = [n for n in names if _is_module(n)] or [base]
        else:
            continue
        for name in names:
            if name.startswith("omm_magnets"):
                yield name, node.lineno


def _is_module(name: str) -> bool:
    """Whether ``name`` is a module or package of ours (not a function or class imported from one)."""
    for folder, package in PACKAGES.items():
        if name == package or name.startswith(package + "."):
            rest = name[len(package):].lstrip(".").split(".") if name != package else []
            target = ROOT / folder / Path(*rest) if rest else ROOT / folder
            if target.with_suffix(".py").is_file() or (target / "__init__.py").is_file():
                return True
    return False


MODULES = list(source_modules())


def test_every_module_has_a_layer():
    for name, _ in MODULES:
        layer_of(name)


@pytest.mark.parametrize("module,path", MODULES, ids=[m for m, _ in MODULES])
def test_no_import_goes_up_a_layer(module, path):
    own = layer_of(module)
    upward = [(name, line, LAYERS[layer_of(name)][0]) for name, line in imported_modules(module, path)
              if layer_of(name) > own]
    assert not upward, (f"{module} ({LAYERS[own][0]}) imports from higher layers: "
                        + ", ".join(f"{n} ({layer}) at line {line}" for n, line, layer in upward))


def test_each_paper_constant_is_assigned_once():
    homes = {}
    for module, path in MODULES:
        for node in ast.walk(ast.parse(path.read_text())):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(
                node, ast.AnnAssign) else []
            for target in targets:
                if isinstance(target, ast.Name) and target.id in PAPER_CONSTANTS:
                    homes.setdefault(target.id, []).append(module)
    assert homes, "no paper constant found at all: the check is looking in the wrong place"
    for name, modules in homes.items():
        assert modules == ["omm_magnets.theory.constants"], f"{name} is assigned in {modules}"


def test_the_layer_check_catches_an_upward_import(tmp_path):
    """The checker itself: an engine module importing a scene is flagged (a check that cannot fail proves nothing)."""
    fake = tmp_path / "engine.py"
    fake.write_text("from omm_magnets.systems.ring import RingScene\nfrom . import units\n")
    found = dict(imported_modules("omm_magnets.engine", fake))
    assert "omm_magnets.systems.ring" in found and "omm_magnets.units" in found
    assert layer_of("omm_magnets.systems.ring") > layer_of("omm_magnets.engine")
