"""The native plugin on targets other than this machine's g++ on x86-64: aarch64 (cross-compiled with Debian's
``g++-aarch64-linux-gnu``, run under ``qemu-aarch64-static``) and clang++.

PyPI's OpenMM has no Linux aarch64 wheel, so the aarch64 build is checked in three steps that need none: every
plugin source compiles for aarch64 against this OpenMM's headers and links into a shared library with OpenMM's
symbols left unresolved; the dipole tiles in it are NEON fused multiply-adds (``fmla`` on ``.2d`` registers); and
the kernels' arithmetic (dipole_pairs.cpp, contact_pairs.cpp: plain arrays in, forces out, no OpenMM) built for
aarch64 into ``tests/native_driver/kernel_driver.cpp`` gives, under qemu, the numbers the x86 build gives. Each test
skips, saying which, where a tool is not installed (``.ci/run`` installs them where it can), and all skip where
the plugin itself cannot be built (the ``native_plugin`` fixture: no compiler or no OpenMM headers).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from omm_magnets.native import build

CPU_IDENTITY = build.cpu_identity
DRIVER = Path(__file__).resolve().parent / "native_driver" / "kernel_driver.cpp"
ARITHMETIC = [build.SOURCE_DIR / "dipole_pairs.cpp", build.SOURCE_DIR / "contact_pairs.cpp"]
CROSS, QEMU = "aarch64-linux-gnu-g++", "qemu-aarch64-static"
COMPILE_TIMEOUT_S = 600


def require(tool: str, package: str) -> str:
    path = shutil.which(tool)
    if path is None:
        pytest.skip(f"{tool} is not installed (Debian package {package}; .ci/run installs it where apt-get works)")
    return path


def include_flags() -> list[str]:
    simde = build.simde_include()
    return [f"-I{build.find_toolchain().include_dir}", *([f"-I{simde}"] if simde else []), f"-I{build.SOURCE_DIR}"]


def compile_or_fail(command: list[str], cwd: Path) -> None:
    result = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=COMPILE_TIMEOUT_S)
    assert result.returncode == 0, f"{' '.join(command)}\n{result.stderr[-4000:]}"


@pytest.fixture(scope="module")
def aarch64_build(tmp_path_factory, native_plugin):
    """Every plugin source compiled for aarch64 (the build's own flags, no x86 target flag: aarch64 needs none) into
    objects, the plugin library linked from them without libOpenMM, and the kernel driver linked statically."""
    compiler = require(CROSS, "g++-aarch64-linux-gnu")
    folder = tmp_path_factory.mktemp("aarch64")
    flags = [f for f in build.CXX_FLAGS if f != "-shared"] + list(build.target_flags("aarch64"))
    sources = build.source_files()
    compile_or_fail([compiler, *flags, *include_flags(), "-c", *map(str, sources + [DRIVER])], folder)
    objects = {source.stem: folder / f"{source.stem}.o" for source in sources + [DRIVER]}
    library = folder / build.LIBRARY_NAME
    compile_or_fail([compiler, "-shared", *[str(objects[s.stem]) for s in sources], "-o", str(library)], folder)
    driver = folder / "kernel_driver"
    compile_or_fail([compiler, "-static", *[str(objects[s.stem]) for s in [DRIVER] + ARITHMETIC], "-o", str(driver)],
                    folder)
    return {"library": library, "driver": driver, "objects": objects}


def binutil(name: str) -> str:
    return shutil.which(f"aarch64-linux-gnu-{name}") or pytest.skip(f"aarch64-linux-gnu-{name} is not installed")


def test_every_source_builds_for_aarch64_with_openmm_left_unresolved(aarch64_build):
    library = aarch64_build["library"]
    header = subprocess.run([binutil("readelf"), "-h", str(library)], capture_output=True, text=True, check=True)
    assert "AArch64" in header.stdout
    undefined = subprocess.run([binutil("nm"), "-uC", str(library)], capture_output=True, text=True, check=True).stdout
    assert "OpenMM::" in undefined            # the plugin's calls into libOpenMM, resolved when OpenMM loads it
    defined = subprocess.run([binutil("nm"), "-DC", "--defined-only", str(library)], capture_output=True, text=True,
                             check=True).stdout
    for hook in ("registerKernelFactories", "registerPlatforms", "magnetDipolePluginAbiVersion",
                 "ommMagnetsIntegratorLedger"):
        assert hook in defined


def tile_functions(disassembly: str) -> dict[str, str]:
    """The bodies of the dipole tile rows (``dipoleTileRow<...>``, one per lane width) in an objdump -dC listing."""
    bodies, name = {}, None
    for line in disassembly.splitlines():
        if line.endswith(">:") and "<" in line:
            name = line[line.index("<") + 1:-2]
            name = name if "dipoleTileRow" in name else None
            if name:
                bodies[name] = ""
        elif name:
            bodies[name] += line + "\n"
    return bodies


def test_aarch64_dipole_tiles_are_neon_fused_multiply_adds(aarch64_build):
    # The tiles are written once on SIMDe's x86 types; on aarch64 SIMDe maps them to NEON. Vectorised means the
    # pair terms are 2-double NEON FMAs (fmla/fmls vN.2d), not scalar d-register arithmetic.
    listing = subprocess.run([binutil("objdump"), "-dC", "--no-show-raw-insn",
                              str(aarch64_build["objects"]["dipole_pairs"])], capture_output=True, text=True,
                             check=True).stdout
    bodies = tile_functions(listing)
    assert len(bodies) == 2            # the 8- and the 4-lane tiles (SplitLanes<4>, <2> on aarch64: simd.h)
    for name, body in bodies.items():
        vector_fma = [line for line in body.splitlines() if ("fmla" in line or "fmls" in line) and ".2d" in line]
        assert len(vector_fma) >= 10, f"{name}: {len(vector_fma)} NEON fmla/fmls on .2d"


def driver_input(n: int, seed: int) -> str:
    """A chain of n touching-ish spheres with random dipoles, as the driver reads it (exact hex floats)."""
    rng = np.random.default_rng(seed)
    centres = np.cumsum(rng.uniform(1.8, 2.1, (n, 3)) * [1, 0.3, 0.2], axis=0)
    dipoles = rng.normal(size=(n, 3))
    dipoles /= np.linalg.norm(dipoles, axis=1)[:, None]
    numbers = [float(v).hex() for v in np.concatenate([centres.ravel(), dipoles.ravel(), [2.0]])]
    return f"{n}\n" + " ".join(numbers) + "\n"


def run_driver(command: list[str], text: str) -> dict[tuple[str, str], np.ndarray]:
    result = subprocess.run(command, input=text, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    values = {}
    for line in result.stdout.splitlines()[1:]:          # the first line says which SIMD the build has
        kind, path, *numbers = line.split()
        values[kind, path] = np.array([float.fromhex(v) for v in numbers])
    return values


@pytest.fixture(scope="module")
def x86_driver(tmp_path_factory, native_plugin):
    toolchain = build.find_toolchain()
    folder = tmp_path_factory.mktemp("host")
    driver = folder / "kernel_driver"
    flags = [f for f in build.CXX_FLAGS if f not in ("-shared", "-fPIC")] + list(build.target_flags())
    compile_or_fail([toolchain.compiler, *flags, *include_flags(), str(DRIVER), *map(str, ARITHMETIC), "-o",
                     str(driver)], folder)
    return driver


def test_aarch64_kernels_under_qemu_give_the_x86_numbers(aarch64_build, x86_driver):
    qemu = require(QEMU, "qemu-user-static")
    for n, seed in ((20, 1), (37, 2)):                 # 20 = 2 x 8 + 4, 37 = 4 x 8 + 5 = 9 x 4 + 1: every tail
        text = driver_input(n, seed)
        x86 = run_driver([str(x86_driver)], text)
        arm = run_driver([qemu, str(aarch64_build["driver"])], text)
        assert set(x86) == set(arm) == {(k, p) for k in ("dipole", "contact") for p in ("portable", "avx2", "avx512")}
        for (kind, path), values in x86.items():
            scale = np.max(np.abs(x86[kind, "portable"]))
            assert scale > 0 and x86[kind, "portable"][0] != 0          # the contact chain does overlap
            if kind == "contact" or path == "portable":
                # IEEE operations in the same order, no contraction (-ffp-contract=off on both), correctly rounded
                # square roots and divisions: the same bits on both CPUs.
                assert np.array_equal(arm[kind, path], values), (kind, path)
            else:
                # The tiles: whether SIMDe's emulation on one CPU fuses a multiply-add the other's instruction
                # fuses moves a pair term by an ulp; 1e-14 of the largest entry is ~50 ulps, over <= 40 pair terms.
                assert np.max(np.abs(arm[kind, path] - values)) <= 1e-14 * scale, (kind, path)
            # each path against the portable rows on the same CPU: different summation order only
            assert np.max(np.abs(values - x86[kind, "portable"])) <= 1e-14 * scale, (kind, path)


CLANG_CHECK = r"""
import numpy as np, openmm
from omm_magnets import forces
from omm_magnets.native import build, native_contact_force, native_dipole_force
def evaluate(force, positions):
    system = openmm.System()
    for _ in range(len(positions)):
        system.addParticle(1.0)
    system.addForce(force)
    context = openmm.Context(system, openmm.VerletIntegrator(1e-6), openmm.Platform.getPlatformByName("Reference"))
    context.setPositions(positions)
    state = context.getState(getEnergy=True, getForces=True)
    return state.getPotentialEnergy()._value, state.getForces(asNumpy=True)._value
rng = np.random.default_rng(5)
n = 21
centres = np.cumsum(rng.uniform(1.8, 2.1, (n, 3)) * [1, 0.2, 0.1], axis=0)
directions = rng.normal(size=(n, 3))
positions = np.vstack([centres, directions / np.linalg.norm(directions, axis=1)[:, None]])
worst = 0.0
for native, custom in ((native_dipole_force(n, 3.0), forces.dipole_force(n, 3.0)),
                       (native_contact_force(n, 2.0, 5.0), forces.hertz_contact_force(n, 2.0, 5.0))):
    (e1, f1), (e2, f2) = evaluate(native, positions), evaluate(custom, positions)
    assert e2 != 0
    worst = max(worst, abs(e1 - e2) / abs(e2), np.max(np.abs(f1 - f2)) / np.max(np.abs(f2)))
print(build.find_toolchain().compiler_version)
print(worst)
"""


def test_plugin_builds_and_runs_with_clang(tmp_path, native_plugin):
    # clang++ is macOS's compiler: the plugin must build with it as with g++ (same flags), and its kernels match
    # the custom forces to round-off (1e-12 relative, as test_native.py), on the default path and on the 8-lane
    # tiles (emulated where the CPU has no AVX-512). One build serves both (the path is read at run time).
    clang = require("clang++", "clang")
    for level in ("", "avx512"):
        env = dict(os.environ, CXX=clang, OMM_MAGNETS_CACHE=str(tmp_path / "cache"), OMM_MAGNETS_SIMD=level)
        result = subprocess.run([sys.executable, "-c", CLANG_CHECK], env=env, capture_output=True, text=True,
                                timeout=COMPILE_TIMEOUT_S, cwd=tmp_path)
        assert result.returncode == 0, result.stderr[-3000:]
        version, worst = result.stdout.strip().splitlines()[-2:]
        assert "clang" in version
        assert float(worst) < 1e-12, level
    assert len(list((tmp_path / "cache").glob(f"native/*/{build.LIBRARY_NAME}"))) == 1


def test_native_avx512_branch_compiles_to_avx512_instructions(tmp_path, native_plugin):
    # An AVX-512 machine builds the 8-lane tiles from SIMDe's native branch plus the two AVX-512 instructions
    # simd.h names itself (vrsqrt14pd, valignq). This CPU may not run them, but the build for one
    # (-march=x86-64-v4: AVX-512 F/BW/CD/DQ/VL) must compile and use zmm registers.
    if not build.target_flags():
        pytest.skip("not an x86-64 machine: no AVX-512 build to check")
    toolchain = build.find_toolchain()
    flags = [f for f in build.CXX_FLAGS if f != "-shared"] + ["-march=x86-64-v4"]
    compile_or_fail([toolchain.compiler, *flags, *include_flags(), "-c", str(ARITHMETIC[0]), "-o", "tiles.o"], tmp_path)
    objdump = shutil.which("objdump") or pytest.skip("objdump is not installed (binutils)")
    listing = subprocess.run([objdump, "-dC", "--no-show-raw-insn", str(tmp_path / "tiles.o")], capture_output=True,
                             text=True, check=True).stdout
    wide = next(body for name, body in tile_functions(listing).items() if "Lanes8" in name)
    assert "vrsqrt14pd" in wide and "valignq" in wide and "zmm" in wide
    assert wide.count("vfmadd") + wide.count("vfnmadd") + wide.count("vfmsub") >= 20


def test_build_key_follows_the_cpu_and_the_target_flags(monkeypatch, native_plugin):
    # The library is compiled for this CPU (-march=native on x86): a cache shared with another CPU model, or a
    # build without native intrinsics ($OMM_MAGNETS_SIMDE_PORTABLE), must get a library of its own.
    monkeypatch.delenv("OMM_MAGNETS_SIMDE_PORTABLE", raising=False)
    monkeypatch.delenv("OMM_MAGNETS_MARCH", raising=False)
    toolchain = build.find_toolchain()
    key = build.build_key(toolchain)
    monkeypatch.setattr(build, "cpu_identity", lambda: "model name: another CPU")
    assert build.build_key(toolchain) != key
    monkeypatch.setattr(build, "cpu_identity", CPU_IDENTITY)
    assert build.build_key(toolchain) == key
    monkeypatch.setenv("OMM_MAGNETS_SIMDE_PORTABLE", "1")
    assert "-DSIMDE_NO_NATIVE" in build.compile_command(toolchain, Path("lib.so"))
    assert build.build_key(toolchain) != key
    assert build.target_flags("aarch64") == ("-DSIMDE_NO_NATIVE",) and build.target_flags("arm64") == \
        ("-DSIMDE_NO_NATIVE",)
    monkeypatch.delenv("OMM_MAGNETS_SIMDE_PORTABLE")
    assert build.target_flags("aarch64") == () and build.target_flags("x86_64") == ("-march=native",)
