r"""What diverged in a run that went wrong, and what to change: one check per cause (issue 15).

:func:`diagnose_divergence` gathers the state once (:class:`Evidence`) and runs every check of :data:`CHECKS` on
it; each check looks for one cause and returns its sentence or None:

* :func:`non_finite`: positions or velocities that are not finite (or an error that says NaN);
* :func:`contact_overlap`: a pair overlap beyond :data:`OVERLAP_FACTOR` times the expected one (the static overlap
  under the chain's load, the impact overlap at ``speed``) and beyond :data:`OVERLAP_FRACTION` of the radius;
* :func:`table_overlap`: the same for the table (the weight, the impact on the table);
* :func:`constraint_not_held`: a RATTLE distance constraint off by more than 1e-6 of its length (or SHAKE failing);
* :func:`energy_change`: the total energy risen beyond :data:`ENERGY_RISE_LIMIT` of its scale (or fallen, for a
  conservative system);
* :func:`friction_slip_flip`: a table-friction slip that reversed between two states (the impulse overshoots).

All causes that hold are named, the first is the primary one. The advice names ``--dt`` with the rule's step
(:func:`omm_magnets.stability.rules.auto_time_step`) and, for contacts, the stiffness.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import openmm

from omm_magnets import units
from omm_magnets.engine import MagnetSystem

from .rules import auto_time_step, chain_contact_load, impact_overlap, static_overlap

#: An overlap is called diverged beyond this many times the expected overlap ...
OVERLAP_FACTOR = 4.0
#: ... and beyond this fraction of the radius (below it the contact is only soft, not unstable).
OVERLAP_FRACTION = 0.02
#: Energy rise (fraction of the initial energy scale) called divergence; the same as ``simulation.integrate``.
ENERGY_RISE_LIMIT = 0.1
#: A distance constraint off by more than this fraction of its length is not held.
CONSTRAINT_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Evidence:
    """The state a diagnosis looks at, read once (internal units: mm, mm/ms), and what the run knew."""

    msys: MagnetSystem
    x: np.ndarray                 # positions of every particle, mm
    v: np.ndarray                 # velocities, mm/ms (angular velocities in 1/ms for orientation particles)
    context: openmm.Context | None
    dt: float | None              # the step, s
    initial_energy: float | None
    energy_scale: float | None
    distance_constraints: tuple
    previous_state: object
    speed: float | None
    error: object
    advice: str                   # "reduce --dt (dt ... now, rule dt ...: why)"
    n: int                        # spheres
    a_mm: float                   # radius, mm
    advice_context: str = ""      # "dt ... s, rule dt ... s: why" (the healthy verdict quotes it)

    @property
    def bad(self) -> np.ndarray:
        """Per particle: a non-finite position or velocity."""
        n = self.n
        return ~np.isfinite(self.x[:2 * n]).all(axis=1) | ~np.isfinite(self.v[:2 * n]).all(axis=1)

    @property
    def finite(self) -> np.ndarray:
        """Per sphere: a finite centre."""
        return np.isfinite(self.x[:self.n]).all(axis=1)

    def error_says(self, *words) -> bool:
        text = str(self.error).lower() if self.error is not None else ""
        return any(word in text for word in words)


def _expected_mm(overlaps) -> float:
    return units.length_to_omm(max(overlaps)) if overlaps else 0.0


def non_finite(e: Evidence) -> str | None:
    bad = e.bad
    if not (bad.any() or e.error_says("nan")):
        return None
    spheres = sorted({int(i) % e.n for i in np.flatnonzero(bad)})
    return (f"non-finite positions or velocities ({len(spheres)} of {e.n} spheres, first {spheres[:5]}); "
            f"the step is past the stability limit: {e.advice}")


def contact_overlap(e: Evidence) -> str | None:
    msys, ok = e.msys, e.finite
    contact = msys.term("contact")
    if contact is None or e.n < 2 or ok.sum() < 2:
        return None
    k = contact.stiffness_for(msys.assembly.radius)
    d0 = 2 * e.a_mm + units.length_to_omm(contact.offset)
    c = e.x[:e.n][ok]
    iu = np.triu_indices(len(c), 1)
    depth = d0 - np.linalg.norm(c[:, None] - c[None], axis=-1)[iu]
    worst = int(np.argmax(depth))
    expected = [static_overlap(chain_contact_load(msys.assembly.radius, msys.assembly.remanence), k)] \
        if msys.term("dipole") else []
    if e.speed:
        expected.append(impact_overlap(0.5 * msys.units.mass, k, e.speed))
    expected_mm = _expected_mm(expected)
    if depth[worst] <= max(OVERLAP_FACTOR * expected_mm, OVERLAP_FRACTION * e.a_mm):
        return None
    i, j = np.flatnonzero(ok)[iu[0][worst]], np.flatnonzero(ok)[iu[1][worst]]
    text = f"contact overlap: spheres {i} and {j} overlap by {depth[worst] / e.a_mm:.3g} a"
    if expected_mm:
        text += (f" ({units.length_from_omm(depth[worst]):.3g} m, {depth[worst] / expected_mm:.3g} x the expected "
                 f"{units.length_from_omm(expected_mm):.3g} m)")
    return text + f"; {e.advice} or soften --contact-stiffness"


def table_overlap(e: Evidence) -> str | None:
    msys, ok = e.msys, e.finite
    table = msys.term("table")
    if table is None or not ok.any():
        return None
    kt = table.stiffness_for(msys.assembly.radius)
    depth = e.a_mm - e.x[:e.n][ok][:, 2]
    worst = int(np.argmax(depth))
    gravity = msys.term("gravity")
    expected = [static_overlap(msys.units.mass * gravity.acceleration, kt)] if gravity and \
        gravity.acceleration > 0 else []
    if e.speed:
        expected.append(impact_overlap(msys.units.mass, kt, e.speed))
    if depth[worst] <= max(OVERLAP_FACTOR * _expected_mm(expected), OVERLAP_FRACTION * e.a_mm):
        return None
    return (f"table overlap: sphere {np.flatnonzero(ok)[worst]} is {depth[worst] / e.a_mm:.3g} a into the table; "
            f"{e.advice} or soften the table stiffness")


def constraint_not_held(e: Evidence) -> str | None:
    if not e.distance_constraints or not e.finite.all():
        if e.error_says("constraint", "shake"):
            return f"a distance constraint cannot be satisfied ({e.error}); {e.advice}"
        return None
    centres = e.x[:e.n]
    worst, where = 0.0, None
    for i, j, d in e.distance_constraints:
        rel = abs(np.linalg.norm(centres[j] - centres[i]) - d) / d
        if rel > worst:
            worst, where = rel, (i, j)
    if worst <= CONSTRAINT_TOLERANCE and not e.error_says("constraint"):
        return None
    return (f"a distance constraint cannot be satisfied (pair {where}: off by {worst:.3g} of its length): the "
            f"constrained route's step is past its limit; {e.advice}")


def energy_change(e: Evidence) -> str | None:
    if e.context is None or e.initial_energy is None or e.bad.any():
        return None
    msys = e.msys
    total = msys.energies(e.context)["total"]
    scale = e.energy_scale if e.energy_scale else abs(e.initial_energy) or 1.0
    conservative = not any(t.kind == "dissipative" for t in msys.terms) and msys.drag_rate == 0
    change = total - e.initial_energy
    if math.isfinite(total) and change <= ENERGY_RISE_LIMIT * scale and not (
            conservative and abs(change) > ENERGY_RISE_LIMIT * scale):
        return None
    verb = "rose" if not math.isfinite(total) or change > 0 else "fell (a conservative system)"
    contacts = msys.term("contact") is not None or msys.term("table") is not None
    return (f"energy: the total energy {verb} from {e.initial_energy:.6g} J to {total:.6g} J "
            f"({change / scale:.3g} of its scale {scale:.3g} J); {e.advice}"
            + (" or soften --contact-stiffness" if contacts else ""))


def friction_slip_flip(e: Evidence) -> str | None:
    if e.msys.term("table_friction") is None or e.previous_state is None or not e.finite.all():
        return None
    n, a_mm = e.n, e.a_mm
    xp = np.asarray(e.previous_state.getPositions(asNumpy=True)._value, float)
    vp = np.asarray(e.previous_state.getVelocities(asNumpy=True)._value, float)

    def slip(xx, vv):
        w = vv[n:2 * n]
        return np.column_stack([vv[:n, 0] - a_mm * w[:, 1], vv[:n, 1] + a_mm * w[:, 0]]), xx[:n, 2] < a_mm
    s0, on0 = slip(xp, vp)
    s1, on1 = slip(e.x, e.v)
    scale = np.maximum(np.linalg.norm(s0, axis=1), np.linalg.norm(s1, axis=1))
    flipped = on0 & on1 & (np.sum(s0 * s1, axis=1) < -0.25 * scale**2) & (scale > 1e-9)
    if not flipped.any():
        return None
    return (f"table friction: the slip of sphere(s) {np.flatnonzero(flipped)[:5].tolist()} flipped sign between "
            f"the two states (the friction impulse overshoots: the regularised kick is past dt < 2 m eps / (mu N)); "
            f"{e.advice}")


#: The checks, in the order their causes are named (the first that holds is the primary cause).
CHECKS = (non_finite, contact_overlap, table_overlap, constraint_not_held, energy_change, friction_slip_flip)


def _arrays(context_or_state):
    """(positions mm, velocities mm/ms, context or None, step size s or None) from a Context, Simulation or State."""
    context = getattr(context_or_state, "context", context_or_state)
    dt = None
    if isinstance(context, openmm.Context):
        state = context.getState(getPositions=True, getVelocities=True)
        step = context.getIntegrator().getStepSize()
        dt = units.time_from_omm(step.value_in_unit(openmm.unit.picosecond) if hasattr(step, "value_in_unit")
                                 else float(step))
    else:
        state, context = context_or_state, None
    x = np.asarray(state.getPositions(asNumpy=True)._value, float)
    v = np.asarray(state.getVelocities(asNumpy=True)._value, float)
    return x, v, context, dt


def diagnose_divergence(msys: MagnetSystem, context_or_state, initial_energy: float | None = None,
                        energy_scale: float | None = None, distance_constraints=(), previous_state=None,
                        speed: float | None = None, error: BaseException | str | None = None) -> str:
    r"""What diverged in ``context_or_state`` and what to change, as one line (no cause found: says so).

    Parameters
    ----------
    msys : MagnetSystem
        The system that ran.
    context_or_state : openmm.Context, MagnetSimulation or openmm.State
        After the failure (a State must hold positions and velocities; the energy check needs a Context).
    initial_energy, energy_scale : float, optional
        Total energy at the start and the energy scale (J; what ``simulation.integrate`` records: the sum of the
        magnitudes of the initial terms). A rise beyond :data:`ENERGY_RISE_LIMIT` of the scale is named.
    distance_constraints : sequence of (i, j, d)
        The RATTLE constraints (d in mm, as given to the integrator): one off by more than
        :data:`CONSTRAINT_TOLERANCE` relative is named.
    previous_state : openmm.State, optional
        A state one step (or a few) earlier: a table-friction slip that reversed direction between the two is named.
    speed : float, optional
        The fastest expected impact speed (m/s), for the expected overlap.
    error : exception or str, optional
        The error the run raised (an OpenMM exception from SHAKE, a NaN).

    Runs every check of :data:`CHECKS` (module docstring) on :func:`gather_evidence` and joins the causes found.
    """
    evidence = gather_evidence(msys, context_or_state, initial_energy, energy_scale, distance_constraints,
                               previous_state, speed, error)
    causes = [cause for cause in (check(evidence) for check in CHECKS) if cause]
    if error is not None and not causes:
        causes.append(f"the run raised: {error}; {evidence.advice}")
    if not causes:
        return (f"no divergence detected (finite, overlaps within {OVERLAP_FACTOR:g} x the expected, "
                f"energy within {ENERGY_RISE_LIMIT:g} of its scale); {evidence.advice_context}")
    return "diverged: " + " | ".join(causes)


def gather_evidence(msys: MagnetSystem, context_or_state, initial_energy: float | None = None,
                    energy_scale: float | None = None, distance_constraints=(), previous_state=None,
                    speed: float | None = None, error: BaseException | str | None = None) -> Evidence:
    """The :class:`Evidence` every check reads (parameters as :func:`diagnose_divergence`), with the advice that
    names the step now and the rule's step."""
    x, v, context, dt = _arrays(context_or_state)
    try:
        rule_dt, rule_reason = auto_time_step(msys, speed=speed, constrained=bool(distance_constraints))
    except Exception:                                   # a diagnosis never fails on the rule itself
        rule_dt, rule_reason = None, "no rule"
    dt_text = f"dt {dt:.3g} s" if dt else "dt"
    rule_text = f"rule dt {rule_dt:.3g} s: {rule_reason}" if rule_dt else rule_reason
    return Evidence(msys, x, v, context, dt, initial_energy, energy_scale, tuple(distance_constraints),
                    previous_state, speed, error, f"reduce --dt ({dt_text} now, {rule_text})", msys.n_spheres,
                    units.length_to_omm(msys.assembly.radius), f"{dt_text}, {rule_text}")


__all__ = ["OVERLAP_FACTOR", "OVERLAP_FRACTION", "ENERGY_RISE_LIMIT", "CONSTRAINT_TOLERANCE", "Evidence", "CHECKS",
           "non_finite", "contact_overlap", "table_overlap", "constraint_not_held", "energy_change",
           "friction_slip_flip", "gather_evidence", "diagnose_divergence"]
