"""Compile the native OpenMM plugin on first use and keep it in a per-user cache.

The shared library is built from the C++ sources shipped in this package (``omm_magnets/native/*.cpp``, with the
headers ``*.h`` they include) against the headers and ``libOpenMM.so`` of the installed ``openmm`` wheel (``OpenMM.libs/include`` and ``OpenMM.libs/lib``),
with the C++ compiler ``$CXX`` (default ``g++``). The library lands in ``$OMM_MAGNETS_CACHE`` (default
``~/.cache/omm-magnets``) under ``native/<key>/``, where the key hashes the sources, the OpenMM version and build,
the compiler's version and the flags: a changed source or a new OpenMM builds a fresh library, an unchanged one is
reused. An exclusive ``flock`` on ``native/<key>.lock`` keeps two processes from building at once; the library is
written to a temporary name and renamed into place, so a reader never sees half a file.
"""
from __future__ import annotations

import fcntl
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import openmm
import openmm.version

SOURCE_DIR = Path(__file__).resolve().parent
LIBRARY_NAME = "libMagnetDipolePlugin.so"
# -ffp-contract=off: no fused multiply-add the source does not ask for (-march=native gives the compiler FMA on most
# CPUs, and a contracted a*b + c would change the last bits of the integrator, which the tests compare to the bit
# with OpenMM's CustomIntegrator); the kernels' own fused steps are explicit (simd.h). -fno-math-errno: sqrt
# becomes the instruction (nothing here reads errno; the results are the same, correctly rounded): the portable
# rows ran 2.3x faster for it, and the vector extensions' sqrt vectorises only with it.
CXX_FLAGS = ("-O3", "-std=c++17", "-shared", "-fPIC", "-Wall", "-fopenmp-simd", "-ffp-contract=off",
             "-fno-math-errno", "-Wno-psabi")


def target_flags(machine: str | None = None) -> tuple[str, ...]:
    """The instruction-set flags: the build runs on the machine that will use it, so on x86-64 it targets that CPU
    (``-march=native``: AVX-512 where the CPU has it, AVX2 + FMA on an AVX2-only CPU; the CPU goes into the build
    key, see :func:`cpu_identity`). aarch64 / arm64 need none: NEON is part of the base instruction set, and SIMDe
    uses it. ``$OMM_MAGNETS_MARCH`` replaces the x86 choice (e.g. ``x86-64-v3``), for a cache shared by machines of
    different CPUs."""
    machine = (machine or platform.machine()).lower()
    # $OMM_MAGNETS_SIMDE_PORTABLE (any value; build time): SIMDe without any native intrinsic, so an x86 machine
    # builds and times the kernels with no x86 intrinsic (the compiler's vector extensions, simd.h's VectorLanes:
    # the build of a target SIMDe has no native code for; benchmarks/simd_paths_benchmark.py's "ARM build").
    portable = ("-DSIMDE_NO_NATIVE",) if os.environ.get("OMM_MAGNETS_SIMDE_PORTABLE") else ()
    if machine in ("x86_64", "amd64", "i386", "i686"):
        return (f"-march={os.environ.get('OMM_MAGNETS_MARCH') or 'native'}",) + portable
    return portable


def simde_include() -> Path | None:
    """The folder that holds ``simde/x86/avx512.h``: the ``simde-py`` package's (a dependency), or None where the
    compiler finds it on its own path (Debian's ``libsimde-dev``: /usr/include/simde)."""
    try:
        import simde_py
    except ImportError:
        simde_py = None
    if simde_py is not None:
        folder = Path(simde_py.get_include())
        if (folder / "simde" / "x86" / "avx512.h").is_file():
            return folder
    if Path("/usr/include/simde/x86/avx512.h").is_file():
        return None
    raise NativeBuildError("the SIMDe headers (simde/x86/avx512.h) are missing: pip install simde-py "
                           "(or apt-get install libsimde-dev)")


def cpu_identity() -> str:
    """What the ``-march=native`` code depends on: the CPU model and its feature flags (Linux: /proc/cpuinfo; macOS:
    the brand string; elsewhere the processor name), so that a cache shared by two machines keeps one library per
    CPU."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as info:
            lines = [line.strip() for line in info.read().split("\n\n", 1)[0].splitlines()]
        wanted = [line for line in lines if line.split(":")[0].strip() in ("model name", "flags", "Features",
                                                                           "CPU implementer", "CPU part")]
        if wanted:
            return "; ".join(wanted)
    except OSError:
        pass
    if platform.system() == "Darwin":
        try:
            return subprocess.run(["sysctl", "-n", "machdep.cpu.brand_string"], capture_output=True, text=True,
                                  timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            pass
    return platform.processor()


# Headers the plugin needs beyond the public API: the wheel must ship the internal and Reference-platform ones.
REQUIRED_HEADERS = ("openmm/Force.h", "openmm/internal/ContextImpl.h",
                    "openmm/reference/ReferencePlatform.h", "openmm/serialization/SerializationProxy.h")
BUILD_TIMEOUT_S = 300


class NativeBuildError(RuntimeError):
    """The plugin cannot be built or loaded here; the message says why."""


@dataclass(frozen=True)
class Toolchain:
    """What the build uses: the compiler, its version line, and the OpenMM include and library folders."""

    compiler: str
    compiler_version: str
    include_dir: Path
    library_dir: Path


def cache_root() -> Path:
    """``$OMM_MAGNETS_CACHE`` or ``~/.cache/omm-magnets``."""
    return Path(os.environ.get("OMM_MAGNETS_CACHE") or Path.home() / ".cache" / "omm-magnets")


def source_files() -> list[Path]:
    """The C++ sources of the plugin, in a fixed order."""
    return sorted(SOURCE_DIR.glob("*.cpp"))


def header_files() -> list[Path]:
    """The plugin's own headers (included by the sources, so part of the build key)."""
    return sorted(SOURCE_DIR.glob("*.h"))


def find_toolchain() -> Toolchain:
    """Locate the compiler and OpenMM's headers and library; :class:`NativeBuildError` names what is missing."""
    compiler = shutil.which(os.environ.get("CXX", "g++"))
    if compiler is None:
        raise NativeBuildError(f"no C++ compiler: {os.environ.get('CXX', 'g++')!r} is not on PATH (set $CXX)")
    try:
        version = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=30,
                                 check=True).stdout.splitlines()[0]
    except (OSError, subprocess.SubprocessError, IndexError) as error:
        raise NativeBuildError(f"the C++ compiler {compiler} does not run: {error}") from error
    library_dir = Path(openmm.version.openmm_library_path)
    include_dir = library_dir.parent / "include"
    missing = [h for h in REQUIRED_HEADERS if not (include_dir / h).is_file()]
    if missing:
        raise NativeBuildError(f"the openmm package lacks the C++ headers {', '.join(missing)} under {include_dir}")
    if not (library_dir / "libOpenMM.so").is_file():
        raise NativeBuildError(f"the openmm package lacks libOpenMM.so in {library_dir}")
    if not source_files():
        raise NativeBuildError(f"no C++ sources in {SOURCE_DIR} (package data not installed?)")
    return Toolchain(compiler, version, include_dir, library_dir)


def build_key(toolchain: Toolchain) -> str:
    """Hash of everything the library depends on: sources, OpenMM build, compiler, flags, machine."""
    digest = hashlib.sha256()
    for path in source_files() + header_files():
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    simde = simde_include()
    for item in (openmm.version.full_version, openmm.version.git_revision, str(toolchain.library_dir),
                 toolchain.compiler_version, " ".join(CXX_FLAGS + target_flags()), platform.machine(),
                 cpu_identity(), simde, (simde / "simde" / "simde-common.h").read_bytes() if simde else b""):
        digest.update(str(item).encode() + b"\0")
    return digest.hexdigest()[:20]


def compile_command(toolchain: Toolchain, output: Path) -> list[str]:
    simde = simde_include()
    return [toolchain.compiler, *CXX_FLAGS, *target_flags(), f"-I{toolchain.include_dir}",
            *([f"-I{simde}"] if simde else []), *map(str, source_files()),
            f"-L{toolchain.library_dir}", "-lOpenMM", f"-Wl,-rpath,{toolchain.library_dir}", "-o", str(output)]


def ensure_built() -> tuple[Path, bool]:
    """Path of the plugin library, compiling it if the cache has none for this key.

    Returns ``(path, built)``: ``built`` is True when this call ran the compiler.
    """
    toolchain = find_toolchain()
    key = build_key(toolchain)
    folder = cache_root() / "native"
    library = folder / key / LIBRARY_NAME
    if library.is_file():
        return library, False
    try:
        library.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise NativeBuildError(f"cannot create the cache folder {library.parent}: {error}") from error
    with open(folder / f"{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)   # released when the file closes
        if library.is_file():              # another process built it while we waited
            return library, False
        with tempfile.TemporaryDirectory(dir=library.parent) as scratch:
            partial = Path(scratch) / LIBRARY_NAME
            command = compile_command(toolchain, partial)
            try:
                result = subprocess.run(command, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
            except subprocess.TimeoutExpired as error:
                raise NativeBuildError(f"compiling the plugin took over {BUILD_TIMEOUT_S} s") from error
            if result.returncode != 0:
                raise NativeBuildError(f"compiling the plugin failed ({' '.join(command)}):\n{result.stderr[-4000:]}")
            os.replace(partial, library)
    return library, True
