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
#: Layers, bottom first: (name, modules). Every module is named here, none through a prefix: a new module fails
#: :func:`test_every_module_has_a_layer` until it is given a layer here and in docs/architecture.md.
LAYERS = [
    ("foundation", ["omm_magnets", "omm_magnets.errors", "omm_magnets.units", "omm_magnets.validation",
                    "omm_magnets.assembly", "omm_magnets.dipolar", "omm_magnets.restitution", "omm_magnets.checkpoint",
                    "omm_magnets.jsontypes"]),
    ("geometry", ["omm_magnets.systems.geometry", "omm_magnets.systems.helix", "omm_magnets.systems.lattice"]),
    ("theory", ["omm_magnets.theory", "omm_magnets.theory.constants", "omm_magnets.theory.energetics",
                "omm_magnets.theory.ring_modes", "omm_magnets.theory.buckling", "omm_magnets.theory.elastica",
                "omm_magnets.theory.chain_statics", "omm_magnets.theory.assay"]),
    ("forces", ["omm_magnets.forces", "omm_magnets.granular", "omm_magnets.native", "omm_magnets.native.build",
                "omm_magnets.native.integrator", "omm_magnets.native.platforms", "omm_magnets.terms"]),
    ("integrators", ["omm_magnets.integrators"]),
    ("engine", ["omm_magnets.engine", "omm_magnets.precision", "omm_magnets.stability",
                "omm_magnets.stability.rules", "omm_magnets.stability.diagnosis", "omm_magnets.stability.trials"]),
    ("io", ["omm_magnets.trajectory", "omm_magnets.reporters", "omm_magnets.simulation", "omm_magnets.export"]),
    ("scenes", ["omm_magnets.systems", "omm_magnets.systems.scene", "omm_magnets.systems.ring",
                "omm_magnets.systems.column", "omm_magnets.systems.confinement", "omm_magnets.systems.cylinder",
                "omm_magnets.systems.spheres"]),
    ("analysis", ["omm_magnets.analysis", "omm_magnets.analysis.animation", "omm_magnets.analysis.confinement",
                  "omm_magnets.analysis.cylinder", "omm_magnets.analysis.dissipation",
                  "omm_magnets.analysis.ring_frequency", "omm_magnets.analysis.ring_track",
                  "omm_magnets.analysis.ensemble"]),
    ("runs", ["omm_magnets.arguments", "omm_magnets.runs", "omm_magnets.runs.ring", "omm_magnets.runs.column",
              "omm_magnets.runs.column_growth", "omm_magnets.runs.confinement", "omm_magnets.runs.cylinder",
              "omm_magnets.runs.spheres", "omm_magnets.runs.sphere_files"]),
    ("drivers", ["omm_magnets.analysis.assay_study", "omm_magnets.analysis.figure1", "omm_magnets.analysis.figure5",
                 "omm_magnets.analysis.figure6",
                 "omm_magnets.analysis.figure8", "omm_magnets.analysis.report", "omm_magnets.analysis.speed_accuracy",
                 "omm_magnets.sweep", "omm_magnets.ensemble",
                 "omm_magnets.reproduce"]),
    ("cli", ["omm_magnets.cli", "omm_magnets.commands", "omm_magnets.commands.analyze", "omm_magnets.commands.assay",
             "omm_magnets.commands.bench",
             "omm_magnets.commands.buckling", "omm_magnets.commands.ensemble", "omm_magnets.commands.energy",
             "omm_magnets.commands.modes",
             "omm_magnets.commands.doctor", "omm_magnets.commands.reproduce", "omm_magnets.commands.run",
             "omm_magnets.commands.stiffness", "omm_magnets.commands.export",
             "omm_magnets.commands.sweep"]),
]
LAYER_OF = {module: rank for rank, (_, modules) in enumerate(LAYERS) for module in modules}
#: The paper's constants: assigned in omm_magnets/theory/constants.py and nowhere else.
PAPER_CONSTANTS = ("ZETA3", "K_EFF_NATURAL", "FTILDE_LIMIT", "OMEGA_N2_CONTINUUM", "PAPER_PREFACTOR",
                   "GREENHILL_CONSTANT", "PAPER_ALPHA", "INFINITE_CHAIN_ENERGY_PER_SPHERE", "CHAIN_CONTACT_LOAD")
#: Modules that define constants by value and may hold their literals.
CONSTANT_HOMES = ("omm_magnets.theory.constants", "omm_magnets.units")


def layer_of(module: str) -> int:
    """The layer of ``module``, or of the module a name is imported from (``omm_magnets.units.MU0`` -> units):
    the longest prefix that is a module of ours, which LAYERS must name (its package's layer does not count)."""
    name = module
    while name and not _is_module(name):
        name = name.rpartition(".")[0]
    if name in LAYER_OF:
        return LAYER_OF[name]
    raise AssertionError(f"module {name or module} has no layer: add it to LAYERS and docs/architecture.md")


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
    missing = [name for name, _ in MODULES if name not in LAYER_OF]
    assert not missing, f"modules with no layer (add them to LAYERS and docs/architecture.md): {missing}"
    stale = sorted(set(LAYER_OF) - {name for name, _ in MODULES})
    assert not stale, f"LAYERS names modules that do not exist: {stale}"


def test_an_unlisted_module_fails_the_layer_check(monkeypatch):
    """No catch-all: a module that LAYERS does not name has no layer, even inside a listed package."""
    monkeypatch.delitem(LAYER_OF, "omm_magnets.theory.elastica")
    with pytest.raises(AssertionError, match="omm_magnets.theory.elastica has no layer"):
        layer_of("omm_magnets.theory.elastica")
    with pytest.raises(AssertionError, match="has no layer"):
        layer_of("omm_magnets.theory.elastica.clamped_elastica")               # a name imported from it
    assert layer_of("omm_magnets.units.MU0") == LAYER_OF["omm_magnets.units"]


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


def _constant_values():
    """Name -> value of every paper constant and of mu0 (and of the paper's ``4 pi 1e-7``): what no other module
    may write as a literal."""
    import math

    from omm_magnets import units
    from omm_magnets.theory import constants
    values = {name: getattr(constants, name) for name in PAPER_CONSTANTS if hasattr(constants, name)}
    values.update({"units.MU0": units.MU0, "4 pi 1e-7 (mu0)": 4e-7 * math.pi,
                   "4e-7 of mu0": 4e-7})
    return values


def literal_constants(path: Path):
    """(line, name) of every float literal in ``path`` equal (to 1e-9) to a constant of :func:`_constant_values`."""
    values = _constant_values()
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Constant) and isinstance(node.value, float) and node.value:
            for name, value in values.items():
                if abs(node.value - value) <= 1e-9 * abs(value):
                    found.append((node.lineno, name))
    return found


#: Modules that still write a constant as a literal, each with the issue whose owner rewrites the file. Strict xfail:
#: once the literal is gone the test passes, fails as XPASS, and the entry must go. (Empty since issue 29: the
#: cylinder scene, its analysis and the report take mu0 from units.MU0.)
PENDING_LITERALS: dict = {}


def duplicated_constants(module_name: str):
    """Names of ``module_name``'s module-level floats that equal (to 1e-12) a constant of theory.constants or
    ``units.MU0`` without being that constant (imported): the same fact computed a second time."""
    import importlib
    import math

    from omm_magnets import units
    from omm_magnets.theory import constants
    homes = {name: getattr(constants, name) for name in PAPER_CONSTANTS if hasattr(constants, name)}
    homes["MU0"] = units.MU0
    module = importlib.import_module(module_name)
    found = []
    for name, value in vars(module).items():
        if isinstance(value, float) and not isinstance(value, bool) and math.isfinite(value):
            for home, constant in homes.items():
                if value is not constant and abs(value - constant) <= 1e-12 * abs(constant):
                    found.append(f"{name} (= {home})")
    return found


@pytest.mark.parametrize("module", [m for m, _ in MODULES if m not in CONSTANT_HOMES])
def test_constants_have_one_home_by_value(module):
    """By value, not by name: a module-level number equal to zeta(3), mu0, the chain's contact load or another
    paper constant is imported from its home (the same object), not computed again (the cylinder scene once held
    ``3/8 * 4 pi/9 * zeta(3)`` beside stability's ``pi/6 zeta(3)``)."""
    found = duplicated_constants(module)
    assert not found, f"{module} computes again: {found} (import it from theory.constants or units)"


def test_the_value_check_catches_a_recomputed_constant(tmp_path, monkeypatch):
    """The checker itself: the cylinder's old ``3/8 * (4 pi/9) * zeta(3)`` is flagged, an imported ZETA3 is not."""
    (tmp_path / "fake_constants_module.py").write_text(
        "import math\nfrom omm_magnets.theory.constants import ZETA3\n"
        "LOAD = 3.0 / 8.0 * (4 * math.pi / 9) * ZETA3\nSAME = ZETA3\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert duplicated_constants("fake_constants_module") == ["LOAD (= CHAIN_CONTACT_LOAD)"]


def _literal_cases():
    for module, path in MODULES:
        if module in CONSTANT_HOMES:
            continue
        marks = [pytest.mark.xfail(strict=True, reason=PENDING_LITERALS[module])] if module in PENDING_LITERALS else []
        yield pytest.param(module, path, marks=marks, id=module)


@pytest.mark.parametrize("module,path", list(_literal_cases()))
def test_constants_are_not_written_again_as_literals(module, path):
    """By value: zeta(3), the paper's constants and mu0 (``4e-7 * pi``) live in theory.constants and units only."""
    found = literal_constants(path)
    assert not found, f"{module} writes constants as literals: " + ", ".join(f"{n} at line {k}" for k, n in found)


def test_the_literal_check_catches_a_constant(tmp_path):
    fake = tmp_path / "fake.py"
    fake.write_text("import math\nLOAD = math.pi / 6 * 1.2020569031595942\nMU = 4e-7 * math.pi\n")
    assert [name for _, name in literal_constants(fake)] == ["ZETA3", "4e-7 of mu0"]


def test_native_test_modules_skip_only_without_a_toolchain():
    """A test module skipped on ``native_available()`` would skip silently on a C++ compile error; the
    ``native_plugin`` fixture (tests/conftest.py) skips only without a compiler and fails a broken build."""
    offenders = []
    for path in sorted(Path(__file__).parent.glob("test_*.py")):
        offenders += native_skips(path)
    assert not offenders, f"skip on native_available (use the native_plugin fixture): {offenders}"


def native_skips(path: Path) -> list:
    """``file:line`` of each skip decided by ``native_available()``: a ``skipif`` on it, or a function that calls it
    and ``pytest.skip`` without asking for the toolchain (``build.find_toolchain``) first."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "skipif" and \
                "native_available" in ast.unparse(node):
            found.append(f"{path.name}:{node.lineno}")
        elif isinstance(node, ast.FunctionDef):
            calls = {ast.unparse(call.func) for call in ast.walk(node) if isinstance(call, ast.Call)}
            if any(c.endswith("native_available") for c in calls) and "pytest.skip" in calls and \
                    not any(c.endswith("find_toolchain") for c in calls):
                found.append(f"{path.name}:{node.lineno}")
    return sorted(found, key=lambda where: int(where.rpartition(":")[2]))


def test_the_native_skip_check_catches_both_forms(tmp_path):
    fake = tmp_path / "test_fake.py"
    fake.write_text("import pytest\nfrom omm_magnets.native import native_available\n"
                    "pytestmark = pytest.mark.skipif(not native_available()[0], reason='')\n"
                    "def test_it():\n    if not native_available()[0]:\n        pytest.skip('no plugin')\n")
    assert native_skips(fake) == ["test_fake.py:3", "test_fake.py:4"]


def test_the_layer_check_catches_an_upward_import(tmp_path):
    """The checker itself: an engine module importing a scene is flagged (a check that cannot fail proves nothing)."""
    fake = tmp_path / "engine.py"
    fake.write_text("from omm_magnets.systems.ring import RingScene\nfrom . import units\n")
    found = dict(imported_modules("omm_magnets.engine", fake))
    assert "omm_magnets.systems.ring" in found and "omm_magnets.units" in found
    assert layer_of("omm_magnets.systems.ring") > layer_of("omm_magnets.engine")


def test_build_climbs_back_at_most_three_times():
    """docs/architecture.md, "Walking create_simulation": from ``build_system`` to the running simulation the data
    returns to a higher floor at most 3 times (issue 19's bound; the plan of the terms, the one pass over them, the
    integrator), measured by the walk of benchmarks/build_walk.py itself, so a new detour back into the engine
    fails here. The scene's own returns (its geometry, its term objects) come before ``build_system``."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("build_walk", ROOT / "benchmarks" / "build_walk.py")
    walk = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(walk)
    stops, msys = walk.walk()
    passes = walk.fold_loops(stops)
    assert walk.returns(passes, walk.first_build_stop(passes)) <= 3, passes
