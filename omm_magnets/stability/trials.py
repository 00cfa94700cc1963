r"""Trial runs of the stability map: integrate a system at a step and say whether it stayed stable, and bisect the
largest stable step (``benchmarks/stability_map.py``, ``docs/stability.md``, issue 15).

Stable: every sampled state finite and the total energy within a bound of its initial value, relative to the
initial energy scale; an unstable trial carries the diagnosis of :mod:`omm_magnets.stability.diagnosis`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import openmm

from omm_magnets.engine import MagnetSystem, create_simulation

from .diagnosis import ENERGY_RISE_LIMIT, diagnose_divergence


@dataclass
class Trial:
    """The outcome of :func:`run_trial`: stable or not, the worst energy deviation and why it stopped."""

    dt: float
    steps: int
    stable: bool
    max_rise: float                   # max (E - E0) / scale over the samples
    max_deviation: float              # max |E - E0| / scale
    scale: float                      # J
    diagnosis: str = ""
    energies: list = field(default_factory=list)


def trial_context(msys: MagnetSystem, dt: float, distance_constraints=()) -> openmm.Context:
    """A Context of ``msys`` at time step ``dt`` (s), its state loaded: the system's own integrator, with
    ``distance_constraints`` (mm) for the RATTLE route (a system built for the native step)."""
    native_options = {"distance_constraints": distance_constraints} if distance_constraints else {}
    return create_simulation(msys, dt, **native_options).context


def run_trial(msys: MagnetSystem, dt: float, duration: float, distance_constraints=(), samples: int = 50,
              bound: float = ENERGY_RISE_LIMIT, dissipative: bool | None = None, speed: float | None = None) -> Trial:
    """Integrate ``msys`` for ``duration`` (s) at ``dt`` (s) and say whether it stayed stable.

    Stable: every sampled state finite and the total energy within ``bound`` of its initial value, relative to the
    initial energy scale (sum of the magnitudes of the terms, as ``simulation.integrate``): ``|E - E0| <= bound
    scale`` for a conservative system; for a dissipative one (``dissipative``, default: any dissipative term or
    drag) only the rise ``E - E0 <= bound scale`` counts, as in ``integrate``. ``samples`` energy checks, evenly
    spaced; an OpenMM error (SHAKE not converging) counts as unstable.
    """
    steps = max(1, int(math.ceil(duration / dt)))
    if dissipative is None:
        dissipative = any(t.kind == "dissipative" for t in msys.terms) or msys.drag_rate > 0
    context = trial_context(msys, dt, distance_constraints)
    e0 = msys.energies(context)
    total0 = e0["total"]
    scale = sum(abs(e0[k]) for k in e0 if k not in ("potential", "kinetic", "total")) or 1.0
    chunk = max(1, steps // samples)
    done, rise, dev, history = 0, 0.0, 0.0, [total0]
    stable, error = True, None
    while done < steps:
        try:
            context.getIntegrator().step(min(chunk, steps - done))
        except openmm.OpenMMException as exc:
            stable, error = False, exc
            break
        done += min(chunk, steps - done)
        total = msys.energies(context)["total"]
        history.append(total)
        if not math.isfinite(total):
            stable = False
            break
        rise = max(rise, (total - total0) / scale)
        dev = max(dev, abs(total - total0) / scale)
        if rise > bound or (not dissipative and dev > bound):
            stable = False
            break
    diagnosis = "" if stable else diagnose_divergence(msys, context, total0, scale, distance_constraints,
                                                      speed=speed, error=error)
    return Trial(dt, done, stable, rise if math.isfinite(rise) else math.inf, dev, scale, diagnosis, history)


def largest_stable_dt(msys_for_dt, low: float, high: float, duration: float, rel_tol: float = 0.03,
                      max_evaluations: int = 14, **trial_options) -> dict:
    """Bisection (geometric) of the largest stable ``dt`` in ``[low, high]`` (s) over ``duration`` (s).

    ``msys_for_dt(dt) -> MagnetSystem`` (the same system each time; a callable so that a test can vary it);
    ``low`` must be stable (checked; widened down by 2x up to 4 times) and ``high`` unstable (widened up by 2x up
    to 8 times). Stops when ``high / low - 1 < rel_tol``. Returns ``{"stable": low, "unstable": high, "trials":
    [...], "diagnosis": of the smallest unstable step}``.
    """
    trials = []

    def trial(dt):
        result = run_trial(msys_for_dt(dt), dt, duration, **trial_options)
        trials.append({"dt": dt, "stable": result.stable, "steps": result.steps, "max_deviation":
                       result.max_deviation, "max_rise": result.max_rise})
        return result

    for _ in range(5):
        if trial(low).stable:
            break
        high, low = low, low / 2
    else:
        return {"stable": None, "unstable": high, "trials": trials, "diagnosis": ""}
    diagnosis = ""
    for _ in range(9):
        t = trial(high)
        if not t.stable:
            diagnosis = t.diagnosis
            break
        low, high = high, high * 2
    else:
        return {"stable": low, "unstable": None, "trials": trials, "diagnosis": ""}
    while high / low - 1 > rel_tol and len(trials) < max_evaluations:
        mid = math.sqrt(low * high)
        t = trial(mid)
        if t.stable:
            low = mid
        else:
            high, diagnosis = mid, t.diagnosis
    return {"stable": low, "unstable": high, "trials": trials, "diagnosis": diagnosis}


__all__ = ["Trial", "trial_context", "run_trial", "largest_stable_dt"]
