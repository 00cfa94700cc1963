"""Compile the native OpenMM plugin on first use and keep it in a per-user cache.

The shared library is built from the C++ sources shipped in this package (``omm_magnets/native/*.cpp``, with the
headers ``*.h`` they include) against the headers and the OpenMM library of the installed ``openmm`` wheel
(``OpenMM.libs/include``, and ``OpenMM.libs/lib`` holding ``libOpenMM.so`` on Linux, ``libOpenMM.dylib`` on macOS,
``OpenMM.lib``/``OpenMM.dll`` on Windows: :func:`openmm_library_names`), with the C++ compiler ``$CXX`` (default
``clang++`` on macOS, ``g++`` elsewhere: :func:`default_compiler`). The library (``libMagnetDipolePlugin.so``,
``.dylib``, or ``MagnetDipolePlugin.dll``: :func:`plugin_library_name`) lands in ``$OMM_MAGNETS_CACHE`` (default
``~/.cache/omm-magnets``) under ``native/<key>/``, where the key hashes the sources, the OpenMM version and build,
the compiler's version and the flags: a changed source or a new OpenMM builds a fresh library, an unchanged one is
reused. A file lock (the ``filelock`` package: ``flock`` on POSIX, ``msvcrt.locking`` on Windows) on
``native/<key>.lock`` keeps two processes from building at once; the library is written to a temporary name and
renamed into place, so a reader never sees half a file. A build says on stderr that it compiles and how long it
took (a first run waits for it: 22 s for these sources, 86 s with issue 28's SIMDe kernels, on the shared 2-core
AMD EPYC this was written on).

Every failure (no compiler, a compiler that does not run or fails, missing headers, an unwritable cache) raises
:class:`NativeBuildError` with a one-line reason; the compiler's own output, where there is one, is in its
``detail``.
"""
from __future__ import annotations

import hashlib
import io
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import filelock
import openmm
import openmm.version

SOURCE_DIR = Path(__file__).resolve().parent
#: OpenMM's library in the wheel's ``OpenMM.libs/lib``, by ``platform.system()`` (any one of them will do; Windows
#: links against the import library ``OpenMM.lib`` and runs ``OpenMM.dll``). Other systems are taken as Linux.
OPENMM_LIBRARIES = {"Linux": ("libOpenMM.so",), "Darwin": ("libOpenMM.dylib",), "Windows": ("OpenMM.lib", "OpenMM.dll")}
#: The plugin's own file name, by ``platform.system()``.
PLUGIN_LIBRARIES = {"Linux": "libMagnetDipolePlugin.so", "Darwin": "libMagnetDipolePlugin.dylib",
                    "Windows": "MagnetDipolePlugin.dll"}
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
#: Environment variables: the compiler, and the cache folder.
COMPILER_VARIABLE, CACHE_VARIABLE = "CXX", "OMM_MAGNETS_CACHE"


class NativeBuildError(RuntimeError):
    """The plugin cannot be built or loaded here: ``str(error)`` says why in one line, ``detail`` holds the
    compiler's output where there is one (else "")."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(reason)
        self.detail = detail


@dataclass(frozen=True)
class Toolchain:
    """What the build uses: the compiler, its version line, and the OpenMM include and library folders."""

    compiler: str
    compiler_version: str
    include_dir: Path
    library_dir: Path


def _system(system: str | None) -> str:
    return system or platform.system()


def openmm_library_names(system: str | None = None) -> tuple:
    """File names of OpenMM's library on ``system`` (``platform.system()`` by default): one must be in the
    wheel's library folder."""
    return OPENMM_LIBRARIES.get(_system(system), OPENMM_LIBRARIES["Linux"])


def plugin_library_name(system: str | None = None) -> str:
    """File name of the plugin's shared library on ``system`` (``platform.system()`` by default)."""
    return PLUGIN_LIBRARIES.get(_system(system), PLUGIN_LIBRARIES["Linux"])


LIBRARY_NAME = plugin_library_name()


def default_compiler(system: str | None = None) -> str:
    """The compiler used when ``$CXX`` is unset: ``clang++`` on macOS (Apple's toolchain; its ``g++`` is the same
    clang under another name), ``g++`` elsewhere (Linux; MinGW-w64 on Windows)."""
    return "clang++" if _system(system) == "Darwin" else "g++"


def compiler_name() -> str:
    """``$CXX`` where set and not blank, else :func:`default_compiler`."""
    return os.environ.get(COMPILER_VARIABLE, "").strip() or default_compiler()


def cache_root() -> Path:
    """``$OMM_MAGNETS_CACHE`` or ``~/.cache/omm-magnets``."""
    value = os.environ.get(CACHE_VARIABLE, "").strip()
    if value:
        return Path(value)
    try:
        return Path.home() / ".cache" / "omm-magnets"
    except (RuntimeError, KeyError) as error:       # no home folder known (a bare service account)
        raise NativeBuildError(f"no home folder to cache the plugin in ({error}); set ${CACHE_VARIABLE}") from error


def source_files() -> list[Path]:
    """The C++ sources of the plugin, in a fixed order."""
    return sorted(SOURCE_DIR.glob("*.cpp"))


def header_files() -> list[Path]:
    """The plugin's own headers (included by the sources, so part of the build key)."""
    return sorted(SOURCE_DIR.glob("*.h"))


def find_compiler() -> tuple[str, str]:
    """``(path, first line of --version)`` of the C++ compiler; :class:`NativeBuildError` says why there is none."""
    name = compiler_name()
    compiler = shutil.which(name)
    if compiler is None:
        raise NativeBuildError(f"no C++ compiler {name!r} on PATH; set ${COMPILER_VARIABLE}")
    try:
        result = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as error:
        raise NativeBuildError(f"the C++ compiler {compiler} does not run ({type(error).__name__}: {error}); "
                               f"set ${COMPILER_VARIABLE}") from error
    lines = [line for line in (result.stdout or result.stderr).splitlines() if line.strip()]
    if result.returncode != 0 or not lines:
        raise NativeBuildError(f"the C++ compiler {compiler} does not run ('--version' exited {result.returncode}"
                               f"{': ' + lines[0] if lines else ''}); set ${COMPILER_VARIABLE}",
                               result.stdout + result.stderr)
    return compiler, lines[0].strip()


def openmm_folders() -> tuple[Path, Path]:
    """``(include folder, library folder)`` of the installed OpenMM; :class:`NativeBuildError` names what lacks."""
    library_dir = Path(openmm.version.openmm_library_path)
    include_dir = library_dir.parent / "include"
    missing = [h for h in REQUIRED_HEADERS if not (include_dir / h).is_file()]
    if missing:
        raise NativeBuildError(f"the openmm package lacks the C++ headers {', '.join(missing)} under {include_dir}")
    names = openmm_library_names()
    if not any((library_dir / name).is_file() for name in names):
        raise NativeBuildError(f"the openmm package lacks {' or '.join(names)} in {library_dir}")
    return include_dir, library_dir


def find_toolchain() -> Toolchain:
    """Locate the compiler and OpenMM's headers and library; :class:`NativeBuildError` names what is missing."""
    compiler, version = find_compiler()
    include_dir, library_dir = openmm_folders()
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


def notify(message: str) -> None:
    """``omm-magnets: message`` as one line on stderr, flushed: the build's progress and the fallback notice.

    Where stderr is redirected into a string buffer (a sweep point's captured output, :mod:`omm_magnets.sweep`,
    which ``reproduce`` runs on too), the line goes to the process's own stderr as well: it is for the user, and a
    sweep's workers and its parent (which builds each point once to validate it) would otherwise swallow it."""
    line = f"omm-magnets: {message}\n"
    streams = [sys.stderr]
    if isinstance(sys.stderr, io.StringIO) and sys.__stderr__ is not None:
        streams.append(sys.__stderr__)
    for stream in streams:
        stream.write(line)
        stream.flush()


def compiler_error_line(output: str) -> str:
    """The first line of the compiler's output that reports an error (GCC and clang ``file:line:col: error: ...``,
    ``fatal error:``, the linker's ``undefined reference``; MSVC ``error C2065:``), else the first that names one,
    else the last line: the one-line reason of a failed build (300 characters at most)."""
    lines = [line.strip() for line in output.splitlines() if line.strip()]
    reports = [line for line in lines if "error:" in line.lower() or " error " in line.lower()
               or "undefined reference" in line]
    named = [line for line in lines if "error" in line.lower()]
    return (reports or named or lines[-1:] or ["no output"])[0][:300]


def library_path(toolchain: Toolchain | None = None) -> Path:
    """Where the plugin of this toolchain lives in the cache (built or not)."""
    toolchain = toolchain or find_toolchain()
    return cache_root() / "native" / build_key(toolchain) / LIBRARY_NAME


def ensure_built() -> tuple[Path, bool]:
    """Path of the plugin library, compiling it if the cache has none for this key.

    Returns ``(path, built)``: ``built`` is True when this call ran the compiler. Raises :class:`NativeBuildError`
    (one line: no compiler, missing headers, an unwritable cache, a failed compile) and says on stderr while it
    compiles or waits for another process that does.
    """
    toolchain = find_toolchain()
    library = library_path(toolchain)
    if library.is_file():
        return library, False
    folder = library.parent.parent
    try:
        library.parent.mkdir(parents=True, exist_ok=True)
        lock = filelock.FileLock(str(folder / f"{library.parent.name}.lock"))
        try:
            lock.acquire(timeout=0)
        except filelock.Timeout:
            notify(f"waiting for another process that compiles the native kernels into {library.parent}")
            lock.acquire(timeout=BUILD_TIMEOUT_S + 60)
        try:
            if library.is_file():              # another process built it while we waited
                return library, False
            _compile(toolchain, library)
        finally:
            lock.release()
    except filelock.Timeout as error:
        raise NativeBuildError(f"another process held the build lock {error.lock_file} for over "
                               f"{BUILD_TIMEOUT_S + 60} s") from error
    except OSError as error:
        raise NativeBuildError(f"cannot write the plugin cache {library.parent} ({type(error).__name__}: "
                               f"{error.strerror or error}); set ${CACHE_VARIABLE} to a writable folder") from error
    return library, True


def _compile(toolchain: Toolchain, library: Path) -> None:
    """Compile into a scratch folder beside ``library`` and rename the result into place."""
    notify(f"compiling the native kernels with {Path(toolchain.compiler).name} into {library.parent} (once for these "
           f"sources, this OpenMM and this compiler; it can take a minute or two)")
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=library.parent) as scratch:
        partial = Path(scratch) / LIBRARY_NAME
        command = compile_command(toolchain, partial)
        try:
            result = subprocess.run(command, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
        except subprocess.TimeoutExpired as error:
            raise NativeBuildError(f"compiling the plugin took over {BUILD_TIMEOUT_S} s") from error
        except OSError as error:           # the compiler vanished or cannot be executed after --version ran
            raise NativeBuildError(f"the C++ compiler {toolchain.compiler} does not run ({error}); set "
                                   f"${COMPILER_VARIABLE}") from error
        if result.returncode != 0:
            raise NativeBuildError(f"compiling the plugin with {toolchain.compiler} failed (exit {result.returncode}: "
                                   f"{compiler_error_line(result.stderr + result.stdout)})",
                                   f"{' '.join(command)}\n{result.stdout}{result.stderr}")
        os.replace(partial, library)
    notify(f"native kernels compiled in {time.perf_counter() - start:.1f} s")
