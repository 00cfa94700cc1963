"""Mutation check: deliberate bugs in the physics, each applied to a COPY of the tree, each shown to fail the tests.

    python benchmarks/mutants.py [--only NAME ...] [--no-control] [--json benchmarks/mutants.json]
        [--table out/mutants.md] [--timeout 900]

A test suite that passes proves something only if it fails when the physics is wrong. Each mutant below changes one
thing in the current sources (a sign, an exponent, the history reset, the Coulomb cap, the restitution coefficient,
the rotation update, each SIMD path of the C++ kernels) by an exact text replacement (the text must occur exactly
once, or the mutant is reported as stale: the source changed under it). For each mutant:

1. the tree (tracked and untracked, not ignored files: ``git ls-files -co --exclude-standard``) is copied into a
   temporary folder, never edited in place; the package's folders mapped by ``[tool.setuptools.package-dir]``
   (systems/, runs/, analysis/) are linked under the copy's ``omm_magnets/`` so that ``PYTHONPATH=<copy>`` imports
   every module from the copy (checked before the tests run);
2. the replacement is made in the copy, the native plugin is built from the copy's C++ into a temporary cache
   (``$OMM_MAGNETS_CACHE``), and the mutant's test files (part of the default suite) are run with pytest, with
   ``$OMM_MAGNETS_SIMD`` set where the mutant breaks one path of the kernels (so the tests run that path on any
   CPU: the 8-lane path is native AVX-512 or SIMDe's emulation of it);
3. the mutant is *killed* when pytest fails (exit 1) with at least one failed test, which are listed.

A control run (the unmutated copy, every test selection with its environment once) must pass first, so that a kill
is the mutant's doing and not the copy's. A mutant whose code needs a CPU feature the machine lacks (``needs``; none
today) is reported as "not run" with the reason, never as killed. The results go to ``--json`` and a markdown table (``--table``, and
stdout); docs/testing.md keeps the table of the last run.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
DIPOLE_PAIRS = "omm_magnets/native/dipole_pairs.cpp"
CONTACT_PAIRS = "omm_magnets/native/contact_pairs.cpp"
INTEGRATOR = "omm_magnets/native/magnet_integrator.cpp"
FORCES = "omm_magnets/forces.py"
GRANULAR_TESTS = ("tests/test_granular.py", "tests/test_lammps_granular.py", "tests/test_collision.py")
# $OMM_MAGNETS_SIMD picks the kernels' path (native/simd_path.h): "avx512" the 8-lane tiles and 8 contact pairs at
# a time (native AVX-512, or SIMDe's emulation of it on a CPU without), "avx2" the 4-lane tiles and the scalar
# contact pairs, "portable" the plain C++ rows and the scalar contact pairs. A mutant of one path runs its tests
# with the variable set, so that the path it breaks is the one the tests run on any CPU.
LANES8, LANES4, PORTABLE = (("OMM_MAGNETS_SIMD", "avx512"),), (("OMM_MAGNETS_SIMD", "avx2"),), \
    (("OMM_MAGNETS_SIMD", "portable"),)
# With the variable set, the native-against-custom tests (and the closed forms) run the mutated path; the test
# parametrised over the four paths (each in a subprocess with its own variable, as the default suite runs it, where
# $OMM_MAGNETS_SIMD is unset) shows which of them the bug is in.
OVER_PATHS = "tests/test_native_integrator.py::test_portable_kernels_without_avx512"
NATIVE_DIPOLE_TESTS = ("tests/test_native.py", OVER_PATHS, "-k", "(custom_force and not contact) or portable_kernels")
NATIVE_CONTACT_TESTS = ("tests/test_native.py", "tests/test_truth_contacts.py", "tests/test_collision.py", OVER_PATHS,
                        "-k", "test_contact or closed_form_at_every_overlap or elastic_impact or portable_kernels")


@dataclass(frozen=True)
class Mutant:
    """One deliberate bug: replace ``old`` by ``new`` in ``path``; ``tests``: the pytest arguments that must catch
    it; ``env``: (name, value) pairs set for those tests (the SIMD path); ``needs``: a CPU feature
    (``/proc/cpuinfo`` flag) without which the mutated code never runs (none today: SIMDe emulates the 8-lane
    path where AVX-512 is missing)."""

    name: str
    what: str
    path: str
    old: str
    new: str
    tests: tuple
    env: tuple = ()
    needs: str | None = None

    @property
    def selection(self) -> tuple:
        """What a control run must pass once: the tests and their environment."""
        return self.env, self.tests


def _tile_width_only(width: int) -> str:
    """The tiles' 3/r^5 factor (one template for both widths) multiplied by 5 in the tiles of ``width`` lanes only."""
    return f"const V t = L::mul(L::W == {width} ? L::set1(15.0) : three, invR5);"


MUTANTS = (
    Mutant("history kept on opening", "a sphere-sphere contact that opens keeps its Mindlin history (LAMMPS "
           "deletes it)", INTEGRATOR,
           "if (!(delta > 0) || r == 0.0)\n                continue;\n            const Vec3 nx = dx / r;",
           "if (!(delta > 0) || r == 0.0) {\n                newPairs.push_back({i, j, history});\n"
           "                continue;\n            }\n            const Vec3 nx = dx / r;", GRANULAR_TESTS),
    Mutant("no Coulomb cap", "the tangential force is never limited to mu |F_n|", INTEGRATOR,
           "if (magnitude > fscrit) {", "if (false && magnitude > fscrit) {", GRANULAR_TESTS),
    Mutant("spring sign", "the Mindlin spring pushes along the history instead of against it", INTEGRATOR,
           "Vec3 fs = history * -k + damping;", "Vec3 fs = history * k + damping;", GRANULAR_TESTS),
    Mutant("pair torque sign", "the tangential force's torque on two touching spheres has the wrong sign",
           INTEGRATOR, "const Vec3 torque = nx.cross(fs);", "const Vec3 torque = fs.cross(nx);", GRANULAR_TESTS),
    Mutant("table torque lever", "the table contact's torque lever a - delta/2 instead of LAMMPS's a", INTEGRATOR,
           "forces[3][n + i] += nx.cross(fs) * -ai;\n            newTable.push_back",
           "forces[3][n + i] += nx.cross(fs) * -(ai - 0.5 * delta);\n            newTable.push_back",
           GRANULAR_TESTS),
    Mutant("history not rotated", "the history is not rotated onto the tangent plane of the turning contact",
           INTEGRATOR, "if (std::fabs(rsht) * k > 1e-10 * fscrit) {", "if (false) {", GRANULAR_TESTS),
    Mutant("damping sign", "the normal damping force pushes along the normal velocity (energy gain)", INTEGRATOR,
           "const double fdamp = -eta * vnnr;", "const double fdamp = eta * vnnr;", GRANULAR_TESTS),
    Mutant("clamped partner m/2", "a sphere touching a clamped one damped with the reduced mass m/2 (as between "
           "two free spheres) instead of its own m", INTEGRATOR,
           "            if (in.isClamped[i])\n                meff = each ? masses[j] : mass;\n"
           "            else if (in.isClamped[j])\n                meff = each ? masses[i] : mass;\n", "",
           ("tests/test_truth_contacts.py", "-k", "clamped")),
    Mutant("restitution coefficient", "coeff_restitution's sqrt(5) replaced by sqrt(6)", "omm_magnets/granular.py",
           "return -math.sqrt(5.0) * log / math.sqrt(math.pi**2 + log**2)",
           "return -math.sqrt(6.0) * log / math.sqrt(math.pi**2 + log**2)", GRANULAR_TESTS),
    Mutant("Mindlin stiffness", "k_t = 4 G* a_c instead of 8 G* a_c at sphere pairs", "omm_magnets/granular.py",
           "shear_pair=8.0 * g_star,", "shear_pair=4.0 * g_star,", GRANULAR_TESTS),
    Mutant("Hertz exponent (scalar pairs)", "the contact force k delta instead of k delta^{3/2} in the scalar "
           "pairs (the 4-lane and portable paths)", CONTACT_PAIRS,
           "const double scale = delta * root / distance;", "const double scale = delta / distance;",
           NATIVE_CONTACT_TESTS, env=LANES4),
    Mutant("Hertz exponent (8-lane pairs)", "the same in the 8 pairs at a time of the 8-lane path", CONTACT_PAIRS,
           "L::store(scale, L::div(L::mul(delta, root), distance));", "L::store(scale, L::div(delta, distance));",
           NATIVE_CONTACT_TESTS, env=LANES8),
    Mutant("Hertz exponent (custom pair force)", "the CustomBondForce's energy (2/5) k delta^2 instead of "
           "delta^{5/2}", FORCES, '"0.4*k_hertz*max(0, d0 - r)^2.5"', '"0.4*k_hertz*max(0, d0 - r)^2.0"',
           ("tests/test_truth_contacts.py", "-k", "closed_form_at_every_overlap")),
    Mutant("Hertz exponent (table)", "the table's energy (2/5) k (a - z)^2 instead of (a - z)^{5/2}", FORCES,
           '"0.4*k_table*max(0, a_table - z)^2.5"', '"0.4*k_table*max(0, a_table - z)^2.0"',
           ("tests/test_truth_contacts.py", "-k", "closed_form_at_every_overlap")),
    Mutant("dipole force (portable row)", "the 3/r^5 factor of the plain C++ row multiplied by 5", DIPOLE_PAIRS,
           "const double s = (-3.0 * a + 15.0 * b * c * invR2) * invR5, t = 3.0 * invR5;",
           "const double s = (-3.0 * a + 15.0 * b * c * invR2) * invR5, t = 15.0 * invR5;",
           NATIVE_DIPOLE_TESTS, env=PORTABLE),
    Mutant("dipole force (4-lane tile)", "the 3/r^5 factor of the 4-lane tiles multiplied by 5", DIPOLE_PAIRS,
           "const V t = L::mul(three, invR5);", _tile_width_only(4), NATIVE_DIPOLE_TESTS, env=LANES4),
    Mutant("dipole force (8-lane tile)", "the 3/r^5 factor of the 8-lane tiles multiplied by 5", DIPOLE_PAIRS,
           "const V t = L::mul(three, invR5);", _tile_width_only(8), NATIVE_DIPOLE_TESTS, env=LANES8),
    Mutant("dipole energy sign (numpy sums)", "the exact sums' pair energy a/r^3 + 3 b c/r^5 (sign of the "
           "orientation term)", "omm_magnets/dipolar.py",
           "pair = prefactor * (mi_mj * inv3 - 3.0 * mi_r * mj_r * inv3 / dist**2)",
           "pair = prefactor * (mi_mj * inv3 + 3.0 * mi_r * mj_r * inv3 / dist**2)", ("tests/test_truth_dipoles.py",)),
    Mutant("field energy sign", "the uniform field's energy +m.B instead of -m.B", FORCES,
           '"field", "-(mBx*x + mBy*y + mBz*z)"', '"field", "(mBx*x + mBy*y + mBz*z)"',
           ("tests/test_truth_fields.py", "-k", "uniform_field")),
    Mutant("gravity sign", "gravity along +z (U = -m g z)", FORCES, '"gravity", "weight*z"',
           '"gravity", "-weight*z"', ("tests/test_truth_contacts.py", "-k", "rests or incline or bounces_back")),
    Mutant("rotation (native)", "the dipole turned about -omega in the native step", INTEGRATOR,
           "return m * c + w.cross(m) * s1 + w * w.dot(m) * s2;",
           "return m * c - w.cross(m) * s1 + w * w.dot(m) * s2;",
           ("tests/test_native_integrator.py", "tests/test_engine_integrators.py", "-k", "not portable")),
    Mutant("rotation (CustomIntegrator)", "the dipole turned about -omega in the CustomIntegrator",
           "omm_magnets/integrators.py", "cross(v, x)*s1", "cross(x, v)*s1",
           ("tests/test_engine_integrators.py", "tests/test_ring_dynamics.py")),
    Mutant("drag after the drift (native)", "the native step's drag after the full drift instead of between the "
           "half drifts (first order in dt)", INTEGRATOR,
           "constrainedDrift(pos, vel, 0.5 * dt, tolerance);\n                applyDrag(vel, dragFactor);\n"
           "                constrainedDrift(pos, vel, 0.5 * dt, tolerance);\n            } else {",
           "constrainedDrift(pos, vel, 1.0 * dt, tolerance);\n                applyDrag(vel, dragFactor);\n"
           "            } else {", ("tests/test_truth_fields.py", "-k", "dragged")),
    Mutant("drag after the drift (CustomIntegrator)", "the same in the CustomIntegrator", "omm_magnets/integrators.py",
           '        drift(0.5)\n        integrator.addComputePerDof("v", f"v*exp(-{drag_rate}*dt)")\n'
           '        drift(0.5)\n    else:',
           '        drift(1.0)\n        integrator.addComputePerDof("v", f"v*exp(-{drag_rate}*dt)")\n    else:',
           ("tests/test_truth_fields.py", "-k", "dragged")),
    Mutant("table friction cap", "the table's stick-slip friction limited at 2 mu N", INTEGRATOR,
           "const double g = slip <= sStar ? 1.0 / (kappa * in.dt) : mu * normal / slip;",
           "const double g = slip <= sStar ? 1.0 / (kappa * in.dt) : 2.0 * mu * normal / slip;",
           ("tests/test_native_integrator.py", "-k", "friction")),
)


@dataclass
class Result:
    name: str
    what: str
    path: str
    tests: str
    status: str                   # "killed", "survived", "not run", "stale", "error"
    caught_by: list = field(default_factory=list)
    seconds: float = 0.0
    note: str = ""
    first_failure: bool | None = None   # run with pytest -x (one catching test named); None: not recorded


def cpu_flags() -> set[str] | None:
    """The CPU's feature flags (Linux's /proc/cpuinfo), or None where they cannot be read."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None
    match = re.search(r"^flags\s*:\s*(.*)$", text, re.M)
    return set(match.group(1).split()) if match else None


def copy_tree(destination: Path) -> Path:
    """The working tree's tracked and untracked (not ignored) files, copied into ``destination/tree``, with the
    package-dir folders linked under ``omm_magnets/`` (module docstring)."""
    tree = destination / "tree"
    names = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT, check=True,
                           capture_output=True).stdout.decode().split("\0")
    for name in filter(None, names):
        source = ROOT / name
        if source.is_file():
            target = tree / name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)
    for package in ("systems", "runs", "analysis"):
        link = tree / "omm_magnets" / package
        if not link.exists():
            link.symlink_to(Path("..") / package)
    return tree


def environment(tree: Path, cache: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OMM_MAGNETS_CACHE=str(cache))
    env.pop("PYTEST_ADDOPTS", None)
    return env


def check_imports(tree: Path, env: dict) -> None:
    """Every omm_magnets module the tests import comes from the copy (not the editable install's tree)."""
    code = ("import omm_magnets, omm_magnets.systems, omm_magnets.native.build as b; "
            "print(omm_magnets.__file__); print(omm_magnets.systems.__file__); print(b.SOURCE_DIR)")
    lines = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, check=True, capture_output=True,
                           text=True).stdout.split()
    resolved = tree.resolve()
    for line in lines:
        if resolved not in Path(line).resolve().parents:
            raise RuntimeError(f"the copy imports {line}, outside {tree}: the mutants would test the wrong tree")


def run_tests(tree: Path, env: dict, selection: tuple, timeout: float, first_failure=False) -> tuple[int, list, str]:
    """pytest on ``selection`` = (extra environment, tests) in the copy: (exit code, failed test ids, output tail);
    ``first_failure``: stop at the first failed test (``-x``: a kill in less time, one catching test named)."""
    extra, tests = selection
    env = dict(env, **dict(extra))
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rf", *(["-x"] if first_failure else []),
               *tests]
    try:
        done = subprocess.run(command, cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return -1, [], f"timed out after {timeout:.0f} s"
    output = done.stdout + done.stderr
    failed = sorted(set(re.findall(r"^FAILED (\S+)", output, re.M)))
    return done.returncode, failed, output[-3000:]


def describe(selection: tuple) -> str:
    """The selection as a command line's arguments: ``NAME=value ... pytest-arguments``."""
    extra, tests = selection
    return " ".join([f"{name}={value}" for name, value in extra] + list(tests))


def markdown_table(results) -> str:
    lines = ["| mutant | what it breaks | file | tests run | status | caught by |", "|---|---|---|---|---|---|"]
    for r in results:
        # the test over the four SIMD paths first: its failed cases name the path the bug is in
        shown = sorted(r.caught_by, key=lambda t: OVER_PATHS not in t)[:4]
        caught = "<br>".join(f"`{t.split('::')[0].removeprefix('tests/')}::{t.split('::', 1)[1]}`" for t in shown)
        if len(r.caught_by) > 4:
            caught += f"<br>(+{len(r.caught_by) - 4} more, {len(r.caught_by)} failed in all)"
        what = r.what.replace("|", "\\|")       # a pipe would end the markdown cell
        lines.append(f"| {r.name} | {what} | `{Path(r.path).name}` | `{r.tests}` | {r.status}"
                     f"{': ' + r.note if r.note else ''} | {caught} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", nargs="*", default=None, help="run only the mutants with these names")
    parser.add_argument("--no-control", action="store_true", help="skip the unmutated control run")
    parser.add_argument("--json", default="benchmarks/mutants.json")
    parser.add_argument("--table", default=None, help="also write the markdown table here")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per pytest run")
    parser.add_argument("--first-failure", action="store_true",
                        help="stop each mutant's tests at the first failure (pytest -x): faster, names one test")
    args = parser.parse_args(argv)
    mutants = [m for m in MUTANTS if args.only is None or m.name in args.only]
    if args.only is not None and len(mutants) != len(args.only):
        unknown = set(args.only) - {m.name for m in MUTANTS}
        print(f"mutants: unknown --only {sorted(unknown)}; known: {[m.name for m in MUTANTS]}", file=sys.stderr)
        return 2
    flags = cpu_flags()
    results = []
    # with --only, the other mutants' results of an earlier run (--json) are kept beside the new ones
    kept = []
    if args.only is not None and args.json and Path(args.json).exists():
        kept = [Result(**r) for r in json.loads(Path(args.json).read_text()).get("results", [])
                if r["name"] not in args.only]

    def save():
        order = {m.name: k for k, m in enumerate(MUTANTS)}
        everything = sorted(kept + results, key=lambda r: order.get(r.name, len(order)))
        record = {"machine": {"cpu": platform.processor() or platform.machine(), "python": platform.python_version(),
                              "avx512f": None if flags is None else "avx512f" in flags,
                              "load_average": os.getloadavg()[0] if hasattr(os, "getloadavg") else None},
                  "first_failure": args.first_failure, "control": None if args.no_control else "passed",
                  # with --only, the rows kept from the earlier run keep their own first_failure
                  "results": [asdict(r) for r in everything]}
        if args.json:
            Path(args.json).write_text(json.dumps(record, indent=1) + "\n")
        return everything
    with tempfile.TemporaryDirectory(prefix="omm-mutants-") as scratch:
        scratch = Path(scratch)
        cache = scratch / "cache"
        if not args.no_control:
            tree = copy_tree(scratch / "control")
            env = environment(tree, cache)
            check_imports(tree, env)
            for selection in tqdm(sorted({m.selection for m in mutants}), desc="control", unit="selection"):
                code, failed, tail = run_tests(tree, env, selection, args.timeout)
                tqdm.write(f"control: {describe(selection)}: exit {code}")
                if code != 0:
                    print(f"mutants: the UNMUTATED copy fails {describe(selection)} (exit {code}): {failed}\n{tail}",
                          file=sys.stderr)
                    return 1
            shutil.rmtree(scratch / "control")
        for mutant in tqdm(mutants, desc="mutants", unit="mutant"):
            result = Result(mutant.name, mutant.what, mutant.path, describe(mutant.selection), "error",
                            first_failure=args.first_failure)
            results.append(result)
            if mutant.needs and flags is not None and mutant.needs not in flags:
                result.status, result.note = "not run", f"this CPU has no {mutant.needs}"
                continue
            start = time.perf_counter()
            tree = copy_tree(scratch / re.sub(r"\W+", "_", mutant.name))
            source = tree / mutant.path
            text = source.read_text()
            if text.count(mutant.old) != 1:
                result.status = "stale"
                result.note = f"the text to replace occurs {text.count(mutant.old)} times in {mutant.path}"
                continue
            source.write_text(text.replace(mutant.old, mutant.new))
            env = environment(tree, cache)
            check_imports(tree, env)
            code, failed, tail = run_tests(tree, env, mutant.selection, args.timeout, args.first_failure)
            result.seconds = round(time.perf_counter() - start, 1)
            result.caught_by = failed
            if code == 1 and failed:
                result.status = "killed"
            elif code == 0:
                result.status = "survived"
            else:
                result.note = f"pytest exit {code}: {tail[-300:]}"
            shutil.rmtree(tree.parent)
            tqdm.write(f"{mutant.name}: {result.status} ({len(failed)} failed, {result.seconds} s)")
            save()
    results = save()
    table = markdown_table(results)
    print(table)
    if args.table:
        Path(args.table).parent.mkdir(parents=True, exist_ok=True)
        Path(args.table).write_text(table)
    runnable = [r for r in results if r.status != "not run"]
    return 0 if all(r.status == "killed" for r in runnable) else 1


if __name__ == "__main__":
    raise SystemExit(main())
