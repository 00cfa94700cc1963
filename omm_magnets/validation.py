"""One home for checking values: each check raises :class:`~omm_magnets.errors.InputError` naming the parameter,
its allowed range and its unit. Scenes, terms and the engine use these; the CLI's ``bounded`` type uses the same
wording."""
from __future__ import annotations

import math
import numbers

import numpy as np

from .errors import InputError, require


def _is_real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _unit(unit: str) -> str:
    return f" ({unit})" if unit else ""


def positive(name: str, value, unit: str = "") -> float:
    """``value`` as a float, which must be finite and > 0."""
    require(_is_real(value) and math.isfinite(value) and value > 0, name, f"a finite number > 0{_unit(unit)}", value)
    return float(value)


def non_negative(name: str, value, unit: str = "") -> float:
    """``value`` as a float, which must be finite and >= 0."""
    require(_is_real(value) and math.isfinite(value) and value >= 0, name, f"a finite number >= 0{_unit(unit)}",
            value)
    return float(value)


def unit_interval(name: str, value, open_high: bool = True) -> float:
    """``value`` in (0, 1) or, with ``open_high=False``, in (0, 1]."""
    ok = _is_real(value) and math.isfinite(value) and 0 < value and (value < 1 if open_high else value <= 1)
    require(ok, name, "in (0, 1)" if open_high else "in (0, 1]", value)
    return float(value)


def integer_at_least(name: str, value, low: int) -> int:
    """``value`` as an int, which must be an integer >= ``low``."""
    require(isinstance(value, numbers.Integral) and not isinstance(value, bool) and value >= low, name,
            f"an integer >= {low}", value)
    return int(value)


def finite_vector(name: str, value, length: int, unit: str = "") -> np.ndarray:
    """``value`` as a float array of shape ``(length,)`` with finite entries."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        array = None
    require(array is not None and array.shape == (length,) and bool(np.all(np.isfinite(array))), name,
            f"a finite {length}-vector{_unit(unit)}", value)
    return array


def one_of(name: str, value, allowed) -> str:
    """``value``, which must be one of ``allowed``."""
    require(value in allowed, name, f"one of {', '.join(map(str, allowed))}", value)
    return value


# ---------------------------------------------------------------------------------------------- physical ranges
#: name -> (low, high, unit): the ranges every entry point accepts (inclusive). Reasons: a radius from a
#: micrometre bead to a metre-size magnet; a remanence up to 2 T, above every permanent magnet (NdFeB reaches
#: about 1.5 T); a density from foams (100 kg/m^3) to beyond tungsten (19300 kg/m^3); a time step from 1e-12 s
#: (below it no run of even one simulated microsecond finishes) to 1 s.
PHYSICAL_RANGES = {
    "radius": (1e-6, 1.0, "m"),
    "remanence": (1e-3, 2.0, "T"),
    "density": (100.0, 3e4, "kg/m^3"),
    "dt": (1e-12, 1.0, "s"),
}
#: An explicit step of a viscous drag ``dv/dt = -gamma v`` is stable and accurate only for ``gamma dt`` well
#: below 1 (at 2 the velocity changes sign every step); this is the largest ``gamma dt`` accepted.
MAX_DAMPING_STEP = 0.5
#: Most steps one run may take without ``--force`` and the projected wall time it may need (12 h).
MAX_STEPS = 10**9
MAX_WALL_SECONDS = 12 * 3600.0
#: Cost model of one step, s: a fixed part (the Python loop, reporters, integrator kernels) and all-pairs dipoles.
#: Measured on this project's loaded 2-core machine (Reference, native integrator, frames and energy checks
#: included): a ring of 8 spheres 4000-4300 steps/s (2.5e-4 s a step), the 98-sphere cylinder 3900 steps/s
#: (4753 pairs within the same 2.6e-4 s, so 1e-8 s a pair is an upper bound). It only decides when to ask for
#: --force.
STEP_SECONDS_FIXED = 2.5e-4
STEP_SECONDS_PER_PAIR = 1e-8
#: Bytes a sphere pair may need at most in an all-pairs analysis or system (a few N x N float64 arrays).
BYTES_PER_PAIR = 3 * 8


def in_range(name: str, value, low: float, high: float, unit: str = "") -> float:
    """``value`` as a float, which must be finite and in ``[low, high]``."""
    require(_is_real(value) and math.isfinite(value) and low <= value <= high, name,
            f"in [{low:g}, {high:g}]{_unit(unit)}", value)
    return float(value)


def physical(name: str, value, option: str | None = None) -> float:
    """``value`` checked against :data:`PHYSICAL_RANGES` ``[name]``; the message names ``option`` (or ``name``)."""
    low, high, unit = PHYSICAL_RANGES[name]
    return in_range(option or name, value, low, high, unit)


def damping_rate(name: str, rate, dt: float) -> float:
    """A viscous damping rate (1/s) that the time step resolves: ``0 <= rate <= MAX_DAMPING_STEP / dt``."""
    high = MAX_DAMPING_STEP / dt
    require(_is_real(rate) and math.isfinite(rate) and 0 <= rate <= high, name,
            f"in [0, {high:.3g}] 1/s (at most {MAX_DAMPING_STEP} / dt for dt = {dt:g} s)", rate)
    return float(rate)


def report_interval(name: str, interval, n_steps: int) -> int:
    """Steps between frames: an integer in ``[1, n_steps]`` (a run needs a frame beside the initial one)."""
    require(isinstance(interval, numbers.Integral) and 1 <= interval <= n_steps, name,
            f"an integer in [1, {n_steps}] (the run's steps)", interval)
    return int(interval)


def projected_seconds(n_steps: int, n_spheres: int) -> float:
    """Projected wall time of ``n_steps`` steps of ``n_spheres`` spheres on CPU, s (see the cost model above)."""
    return n_steps * (STEP_SECONDS_FIXED + STEP_SECONDS_PER_PAIR * n_spheres * (n_spheres - 1) / 2)


def work(name: str, n_steps: int, n_spheres: int, dt: float, force: bool = False) -> float:
    """Refuse a run beyond :data:`MAX_STEPS` steps or :data:`MAX_WALL_SECONDS` projected unless ``force``;
    the message names ``name`` (the option that sets the length), the steps and the projected time."""
    seconds = projected_seconds(n_steps, n_spheres)
    if not force and (n_steps > MAX_STEPS or seconds > MAX_WALL_SECONDS):
        raise InputError(f"{name}: the run needs {n_steps:.3g} steps of dt = {dt:g} s for {n_spheres} spheres, "
                         f"projected {seconds / 3600:.3g} h of wall time; the limit is {MAX_STEPS:.0e} steps and "
                         f"{MAX_WALL_SECONDS / 3600:g} h: shorten the run, raise --dt, or pass --force")
    return seconds


def max_sphere_count(memory_bytes: int | None = None, bytes_per_unit: float = BYTES_PER_PAIR, power: int = 2) -> int:
    """The most spheres whose ``bytes_per_unit N^power`` fit in half the physical memory."""
    if memory_bytes is None:
        memory_bytes = physical_memory()
    return int((memory_bytes / 2 / bytes_per_unit) ** (1.0 / power))


def sphere_count(name: str, n, memory_bytes: int | None = None, low: int = 1,
                 bytes_per_unit: float = BYTES_PER_PAIR, power: int = 2,
                 what: str = f"all-pairs arrays of N^2 x {BYTES_PER_PAIR} bytes") -> int:
    """A number of spheres the memory can hold: ``bytes_per_unit N^power`` (``what`` says which arrays) within half
    the physical memory, and at least ``low`` (the scene's own minimum, so the message gives the true range)."""
    if memory_bytes is None:
        memory_bytes = physical_memory()
    high = max(low, max_sphere_count(memory_bytes, bytes_per_unit, power))
    require(isinstance(n, numbers.Integral) and not isinstance(n, bool) and low <= n <= high, name,
            f"an integer in [{low}, {high}] ({what} in half of this machine's {memory_bytes / 2**30:.0f} GiB)", n)
    return int(n)


#: Peak memory of the ring's normal modes (omm_magnets.theory.ring_modes: the initial mode shape, the predicted
#: period, the summary's theory), bytes per N^2: measured 520-620 (peak RSS of ring_normal_modes(N).mode(2) for
#: N = 300, 600, 900); every ring run computes them, so they, not the engine's pairs, bound its N.
RING_MODES_BYTES_PER_N2 = 640
#: Peak memory of a planar chain's dense derivatives (theory.buckling.column_derivatives: per-pair Jacobians of
#: all bonds, N^2 x N), bytes per N^3: measured 130-133 for ``buckling`` (critical_g, N = 200, 400) and 138-142 for
#: the confinement chain (ChainModel energy, gradient and Hessian, N = 100, 200).
CHAIN_BYTES_PER_N3 = 150


# ------------------------------------------------------------------------------------------------ job estimates
#: A job estimated at more than this many seconds or bytes prints its estimate before it starts.
ANNOUNCE_SECONDS = 60.0
ANNOUNCE_BYTES = 2**30
#: A job estimated beyond this many seconds is refused unless ``--force`` (the runs' own wall-time limit,
#: :data:`MAX_WALL_SECONDS`); one beyond half the physical memory is refused as well (it would swap or be killed).
MAX_JOB_SECONDS = MAX_WALL_SECONDS
#: Cost models of the dense theory every such job computes first, fitted to measured sizes on this project's
#: shared 2-core EPYC (load 7-9 from other jobs, 2026-12-23, wall seconds, so an upper estimate on an idle one):
#: the ring's normal modes (RingScene(N).predicted_period() and .theory(): dense eigenproblems of 3N unknowns,
#: solved four times) took 1.2, 4.4 and 43.6 s at N = 40, 80, 160: t = 1 s + 1.06e-5 s N^3;
#: the column's buckling bisection by minimisation (buckling --check-minimisation) 1.1, 12.1 and 74.7 s at
#: N = 10, 20, 40: t = 1.5e-3 s N^3 (the largest of the three ratios); the linear threshold alone (critical_g)
#: 0.45, 1.9 and 10.3 s at N = 50, 100, 200 (peak RSS 0.09, 0.21, 1.09 GB): t = 1.3e-6 s N^3.
RING_MODES_SECONDS = (1.0, 1.06e-5)
MINIMISATION_SECONDS_PER_N3 = 1.5e-3
BUCKLING_SECONDS_PER_N3 = 1.3e-6


#: ``energy`` (measured on the same shared 2-core EPYC, load 6-7, 2026-12-23): the infinite helix of N spheres a
#: turn (its lattice sums over turns) 0.95, 3.2 and 13.5 s at N = 500, 1000, 2000: t = 3.4e-6 s N^2; an L x L
#: patch of the triangular sheet (dense all-pairs sums of L^2 spheres) 2.4 and 41.7 s at L = 50, 100:
#: t = 4.2e-7 s L^4, with 24 L^4 bytes of pair separations (the 181 GiB numpy asked for at L = 300).
HELIX_SECONDS_PER_N2 = 3.4e-6
#: ``modes ring``: one dense normal-mode solve (theory.ring_modes.ring_normal_modes) took 3.2 and 28.7 s at
#: N = 200, 400 (same machine, load 8): t = 4.5e-7 s N^3 (RING_MODES_SECONDS is a scene's four solves and more)
MODES_SECONDS_PER_N3 = 4.5e-7
LATTICE_SECONDS_PER_L4 = 4.2e-7
LATTICE_BYTES_PER_L4 = 24


def ring_modes_seconds(n: int) -> float:
    """Estimated wall seconds of the ring's normal modes at ``n`` spheres (:data:`RING_MODES_SECONDS`)."""
    fixed, per_n3 = RING_MODES_SECONDS
    return fixed + per_n3 * float(n) ** 3


def job_estimate(option: str, what: str, seconds: float, nbytes: float, force: bool = False,
                 memory_bytes: int | None = None, stream=None, validate_only: bool = False) -> str | None:
    """Print the estimate of a job over :data:`ANNOUNCE_SECONDS` or :data:`ANNOUNCE_BYTES` (to stderr, before it
    starts) and refuse one over :data:`MAX_JOB_SECONDS` unless ``force``, or over half the memory, naming ``option``
    (what sets its size). The printed line, or None for a small job.

    ``validate_only`` (a command run to check its input, ``RunOptions.validate_only``): an announced job stops
    here, raising :class:`omm_magnets.checkpoint.Validated`, since its input is checked and its long work is next.
    """
    import sys
    memory_bytes = physical_memory() if memory_bytes is None else memory_bytes
    text = f"{_duration(seconds)} and {nbytes / 2**30:.2g} GB"
    if nbytes > memory_bytes / 2:
        raise InputError(f"{option}: {what} needs about {nbytes / 2**30:.3g} GB, more than half of this machine's "
                         f"{memory_bytes / 2**30:.0f} GiB (cost model of omm_magnets.validation): reduce {option}")
    if seconds > MAX_JOB_SECONDS and not force:
        raise InputError(f"{option}: {what} is estimated at {text} (cost model of omm_magnets.validation, measured "
                         f"on a shared 2-core machine); the limit is {_duration(MAX_JOB_SECONDS)}: reduce {option} "
                         f"or pass --force")
    if seconds <= ANNOUNCE_SECONDS and nbytes <= ANNOUNCE_BYTES:
        return None
    line = (f"estimate: {what}: about {text} (cost model of omm_magnets.validation, measured on a shared 2-core "
            f"machine; the limit without --force is {_duration(MAX_JOB_SECONDS)})")
    print(line, file=stream or sys.stderr, flush=True)
    if validate_only:
        from .checkpoint import Validated
        raise Validated(None)
    return line


def _duration(seconds: float) -> str:
    """``42 s``, ``3.5 min``, ``7.1 h`` or ``12 days``."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    if seconds < 3 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.3g} days"


def ring_sphere_count(name: str, n, memory_bytes: int | None = None) -> int:
    """The ring's N: >= 4 and within the memory of its normal modes and its all-pairs arrays."""
    return sphere_count(name, n, memory_bytes, low=4, bytes_per_unit=max(RING_MODES_BYTES_PER_N2, BYTES_PER_PAIR),
                        what=f"the ring's normal modes, N^2 x {RING_MODES_BYTES_PER_N2} bytes,")


def chain_sphere_count(name: str, n, low: int, memory_bytes: int | None = None) -> int:
    """A planar chain's N (``buckling``, ``run confinement``): within the memory of its dense derivatives."""
    return sphere_count(name, n, memory_bytes, low=low, bytes_per_unit=CHAIN_BYTES_PER_N3, power=3,
                        what=f"dense chain derivatives of N^3 x {CHAIN_BYTES_PER_N3} bytes")


def physical_memory() -> int:
    """This machine's physical memory, bytes (16 GiB when the system does not say)."""
    try:
        import os
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 16 * 2**30


def input_file(option: str, path, max_bytes: int | None = None, what: str = "file") -> "os.PathLike":
    """``path`` as given, once it is a regular file of at most ``max_bytes``: a FIFO, a device (``/dev/zero``), a
    socket or a directory is refused naming ``option`` (reading one would block forever or never end), as is a
    file larger than ``max_bytes`` (the size of the largest input the command can hold in memory)."""
    import os
    import stat
    try:
        info = os.stat(path)
    except (OSError, ValueError) as error:
        raise InputError(f"{option}: cannot read {path}: {getattr(error, 'strerror', None) or error}") from None
    if stat.S_ISDIR(info.st_mode):
        raise InputError(f"{option}: {path} is a directory, not a {what}")
    if not stat.S_ISREG(info.st_mode):
        kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(info.st_mode) else "a device" if
                stat.S_ISCHR(info.st_mode) or stat.S_ISBLK(info.st_mode) else "a socket" if
                stat.S_ISSOCK(info.st_mode) else "not a regular file")
        raise InputError(f"{option}: {path} is {kind}; give a regular {what} (a stream is refused: it could "
                         f"block or never end)")
    if max_bytes is not None and info.st_size > max_bytes:
        raise InputError(f"{option}: {path} is {info.st_size / 2**20:.4g} MiB; at most {max_bytes / 2**20:.4g} MiB "
                         f"is read (the largest {what} whose contents this machine's memory can hold)")
    return path
