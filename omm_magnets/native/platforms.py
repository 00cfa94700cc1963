"""Which OpenMM platform runs a system when the engine is asked for ``platform="auto"``, and with how many threads.

The rule (no measurement, so the same answer idle and under load):

* **native kernels** (the plugin's dipole and contact forces, and its integrator): **Reference**. The kernels
  run the same code on the Reference and the CPU platform and split their pairs over their own threads on both
  (``threads``, default every core), so the CPU platform adds only its fixed cost per force evaluation (its own
  thread pool and bookkeeping) and never wins: measured side by side, the CPU platform ran at 0.06x the Reference
  rate at N = 20, 0.5x at N = 400 and 0.9-1.05x (within the load's noise) at N = 1000 with the same 2 threads
  (docs/native_integrator.md, "Platform choice").
* **custom forces** (``dipole_engine="custom"``, or the plugin unavailable): **CPU**, whose threaded kernels
  run the custom forces many times faster than the Reference platform's single-threaded ones at every size.

GPU platforms are used only when named.

What the CPU offers the kernels (:func:`cpu_model`, :func:`instruction_sets`) is read here too, for
``omm-magnets doctor``.
"""
from __future__ import annotations

import numbers
import os
import platform as _platform
import subprocess
from dataclasses import dataclass
from pathlib import Path

from omm_magnets.errors import require

__all__ = ["PlatformChoice", "choose_platform", "platform_choice", "fastest_platform", "available_cores", "MAX_THREADS",
           "THREADS_VARIABLE", "cpu_model", "instruction_sets", "SIMD_FEATURES"]

#: Instruction sets the kernels' paths are written for (x86: AVX-512, AVX2 with FMA; ARM: NEON/ASIMD, SVE), by the
#: names numpy's CPU dispatcher gives them (``numpy._core._multiarray_umath.__cpu_features__``).
SIMD_FEATURES = ("AVX512F", "AVX2", "FMA3", "NEON", "ASIMD", "SVE")

#: The largest thread count the options accept (a sanity bound: far beyond any core count here).
MAX_THREADS = 1024
#: Environment variable that sets the default thread count (see :func:`available_cores`).
THREADS_VARIABLE = "OMM_MAGNETS_THREADS"


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS reports it, else ``os.cpu_count()``): what the
    native kernels use when no thread count is given. ``$OMM_MAGNETS_THREADS`` (an integer >= 1), where set,
    replaces that count: a sweep's local Dask workers are given their share of the cores this way, so that W
    workers of T threads each do not put W x T busy threads on T cores (the kernels' workers spin between jobs)."""
    value = os.environ.get(THREADS_VARIABLE, "").strip()
    if value:
        require(value.isascii() and value.isdigit() and 1 <= int(value) <= MAX_THREADS, THREADS_VARIABLE,
                f"an integer in [1, {MAX_THREADS}] (threads of each native kernel), or unset (every core)", value)
        return int(value)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):            # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class PlatformChoice:
    """The platform ``auto`` resolved to, and the one-line reason written into the run's parameters."""

    platform: str
    reason: str


def choose_platform(n_spheres: int, native: bool, threads: int | None = None) -> PlatformChoice:
    """The platform for ``platform="auto"``: Reference with the native kernels, CPU with the custom forces.

    Parameters
    ----------
    n_spheres : int
        Number of spheres (>= 0; the choice does not depend on it, the reason names it).
    native : bool
        Whether the plugin's kernels run the system.
    threads : int, optional
        Threads of the native kernels / the CPU platform (None: every core).
    """
    require(isinstance(n_spheres, numbers.Integral) and n_spheres >= 0, "n_spheres", "an integer >= 0", n_spheres)
    count = threads if threads is not None else available_cores()
    if native:
        return PlatformChoice("Reference", f"auto: Reference for the native kernels at N = {n_spheres}: they split "
                                           f"their pairs over {count} thread(s) on either platform, and the CPU "
                                           f"platform only adds its fixed cost per force evaluation")
    return PlatformChoice("CPU", f"auto: CPU for the custom forces at N = {n_spheres} ({count} thread(s)): its "
                                 f"threaded kernels run them faster than Reference at every size")


def platform_choice(platform: str, n_spheres: int, threads: int | None, native) -> PlatformChoice:
    """``platform`` as named in the options (the reason says so), or for ``"auto"`` :func:`choose_platform`;
    ``native`` is called (for ``"auto"`` only, so that nothing is compiled for a named platform) to say whether
    the plugin's kernels run the system. The one home of the rule, for ``EngineOptions`` and the build's plan."""
    if platform != "auto":
        return PlatformChoice(platform, f"{platform}: named in the options")
    return choose_platform(n_spheres, native(), threads)


def fastest_platform(n_spheres: int, threads: int | None = None, native: bool = True) -> str:
    """``choose_platform(n_spheres, native, threads).platform``: "Reference" for the native kernels, else "CPU"."""
    return choose_platform(n_spheres, native, threads).platform


def cpu_model() -> str:
    """The CPU's model name: Linux's ``/proc/cpuinfo``, macOS's ``sysctl machdep.cpu.brand_string``, else what
    :func:`platform.processor` says (Windows), else the machine type."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.split(":", 1)[0].strip() in ("model name", "Model", "Hardware"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    if _platform.system() == "Darwin":
        try:
            name = subprocess.run(["sysctl", "-n", "machdep.cpu.brand_string"], capture_output=True, text=True,
                                  timeout=10).stdout.strip()
            if name:
                return name
        except (OSError, subprocess.SubprocessError):
            pass
    return _platform.processor() or _platform.machine() or "unknown"


def instruction_sets() -> tuple:
    """Which of :data:`SIMD_FEATURES` this CPU has, as numpy's run-time dispatcher detected them (it asks the CPU
    itself, on every OS numpy runs on); ``()`` where numpy does not say."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features      # numpy >= 2
    except ImportError:                                                            # pragma: no cover - numpy 1.x
        try:
            from numpy.core._multiarray_umath import __cpu_features__ as features
        except ImportError:
            return ()
    return tuple(name for name in SIMD_FEATURES if features.get(name))
