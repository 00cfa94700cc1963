r"""Time-step rules per route, a stability trial, and a diagnosis of a run that diverged (issue 15).

Every route integrates with the same kick-drift-kick step (velocity Verlet for the centres, an exact rotation of
the dipoles), which is stable for a harmonic mode of angular frequency ``omega`` only while ``omega dt < 2``. What
sets ``omega`` is different per route:

* **Hertz contacts** (``F = k delta^{3/2}``): the stiffest motion is the contact vibration, linearised at the
  largest overlap ``delta`` that the run reaches, ``k_lin = dF/d delta = (3/2) k delta^{1/2}``. With the sphere
  mass ``m`` and ``t_c = sqrt(m / k_lin)``, the linear limits are ``dt < 1.0 t_c`` for a closed ring or a chain
  (its alternating stretch mode has ``omega = 2 sqrt(k_lin/m)``), ``sqrt(2) t_c`` for an isolated pair (reduced
  mass ``m/2``) and ``2 t_c`` for a sphere on the table (``k_t`` in place of ``k``). The rule is
  :func:`contact_time_step`: ``dt = C t_c`` with ``C =`` :data:`CONTACT_FRACTION`. The overlap is the static
  one under the load (:func:`static_overlap`: the magnetic pull of touching spheres, the weight on the table), or
  the impact overlap at the fastest expected speed (:func:`impact_overlap`), whichever is larger.
* **Contacts as distance constraints** (RATTLE, no contact force): the fastest motion left is magnetic (the dipole
  tilt modes), on the natural time ``t_B = a sqrt(mu0 rho) / B`` (:func:`magnetic_time`); the rule is
  :func:`constraint_time_step`, ``dt = C_B t_B`` with ``C_B =`` :data:`CONSTRAINT_FRACTION`.
* **Table friction** (exact stick-slip impulse) and drag are exact for any step; they add no limit (the stability
  map measures that the limit of a sliding sphere does not move with ``mu``).
* **A dipole in a uniform field** ``B_ext``: ``omega = sqrt(|m| B_ext / I)`` (:func:`field_time_step`).

:func:`auto_time_step` takes the smallest of these for a scene or a :class:`~omm_magnets.engine.MagnetSystem` and
says which one it took and why. The measured limits (``benchmarks/stability_map.py``, ``docs/stability.md``)
are the safety factors: ``limit / rule`` per route.

:func:`diagnose_divergence` looks at a state after a run went wrong and names what diverged (non-finite values,
a contact overlap far beyond the expected one, the energy rise, a distance constraint not held, a friction slip that
flipped sign between two states) and the parameter to change.

Units: SI throughout (s, kg, m, N/m^1.5, T) unless a name says otherwise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import openmm

from . import units
from .engine import MagnetSystem, create_simulation
from .terms import Dipoles, Gravity, HertzContact, Table, UniformField

#: ``C`` of the contact rule ``dt = C sqrt(m / k_lin)``: a quarter of the ring's linear limit (1.0).
CONTACT_FRACTION = 0.25
#: ``C_B`` of the constraint rule ``dt = C_B a sqrt(mu0 rho) / B``.
CONSTRAINT_FRACTION = 0.5
#: ``C_f`` of the field rule ``dt = C_f sqrt(I / (|m| B_ext))`` (linear limit 2).
FIELD_FRACTION = 0.25
#: Contact load of an infinite straight head-to-tail chain of touching spheres, natural units ``B^2 a^2 / mu0``:
#: the pair force at ``2 a k`` is ``(pi/6) k^{-4}`` and ``k`` pairs straddle each bond, so ``(pi/6) zeta(3)``.
#: The largest load touching spheres carry in a line; a ring of N carries less (0.605 at N = 12, 0.627 at 40).
CHAIN_CONTACT_LOAD = math.pi / 6.0 * 1.2020569031595942
#: Measured limit / rule of each rule (benchmarks/stability_map.json, docs/stability.md), quoted in the reasons:
#: the safety factor each rule keeps at its default fraction. Loaded contacts: rings N = 12, 40, NdFeB to 1e-4 of
#: it; impacts: two spheres at 0.3 and 1 m/s; table: drops at 0.3-1 m/s, a sphere resting or sliding, and the
#: cylinder's first stretch (its rule is the table impact at 1 m/s: 4.9-7.5); magnetic: the RATTLE ring.
MEASURED_MARGINS = {"loaded contact": (4.0, 4.65), "impact": (2.77, 2.77), "table": (3.91, 8.0),
                    "magnetic": (4.65, 4.76)}
#: An overlap is called diverged beyond this many times the expected overlap ...
OVERLAP_FACTOR = 4.0
#: ... and beyond this fraction of the radius (below it the contact is only soft, not unstable).
OVERLAP_FRACTION = 0.02
#: Energy rise (fraction of the initial energy scale) called divergence; the same as ``simulation.integrate``.
ENERGY_RISE_LIMIT = 0.1


# ---- the rules ---------------------------------------------------------------------------------------------------
def linear_contact_stiffness(stiffness: float, overlap: float) -> float:
    r"""``k_lin = dF/d delta = (3/2) k delta^{1/2}`` of the Hertz law ``F = k delta^{3/2}``, N/m.

    ``stiffness`` ``k`` in N/m^1.5, ``overlap`` ``delta`` in m (> 0).
    """
    _positive("stiffness", stiffness)
    _positive("overlap", overlap)
    return 1.5 * stiffness * math.sqrt(overlap)


def static_overlap(load: float, stiffness: float) -> float:
    r"""Overlap ``delta = (F / k)^{2/3}`` of a Hertz contact carrying the force ``load`` (N), m."""
    _positive("load", load)
    _positive("stiffness", stiffness)
    return (load / stiffness) ** (2.0 / 3.0)


def impact_overlap(reduced_mass: float, stiffness: float, speed: float) -> float:
    r"""Largest overlap of an elastic Hertz impact at normal speed ``speed`` (m/s), m.

    Energy balance ``(1/2) m* v^2 = (2/5) k delta^{5/2}`` gives ``delta = (5 m* v^2 / (4 k))^{2/5}``; ``m*`` (kg)
    is the reduced mass: ``m/2`` for two equal spheres, ``m`` for a sphere on the table (with ``k_t``).
    """
    _positive("reduced_mass", reduced_mass)
    _positive("stiffness", stiffness)
    _positive("speed", speed)
    return (5.0 * reduced_mass * speed**2 / (4.0 * stiffness)) ** 0.4


def contact_time(mass: float, stiffness: float, overlap: float) -> float:
    r"""``t_c = sqrt(m / k_lin(delta))``, s: the contact's time scale at the overlap ``delta`` (m).

    ``mass`` is the sphere mass ``m`` (kg; not the reduced mass: the limits of the pair and the table are then
    ``sqrt(2) t_c`` and ``2 t_c``, that of a ring or chain ``t_c``).
    """
    _positive("mass", mass)
    return math.sqrt(mass / linear_contact_stiffness(stiffness, overlap))


def contact_time_step(mass: float, stiffness: float, overlap: float, fraction: float = CONTACT_FRACTION) -> float:
    r"""The contact rule ``dt = C sqrt(m / k_lin)``, ``k_lin = (3/2) k delta^{1/2}``, s.

    Parameters: sphere mass ``m`` (kg), Hertz constant ``k`` (N/m^1.5), expected overlap ``delta`` (m: the static
    overlap under the load, :func:`static_overlap`, or the impact overlap at the fastest speed,
    :func:`impact_overlap`), ``C`` (default :data:`CONTACT_FRACTION`).
    """
    _positive("fraction", fraction)
    return fraction * contact_time(mass, stiffness, overlap)


def magnetic_time(radius: float, remanence: float, density: float = units.DEFAULT_DENSITY) -> float:
    r"""The natural time ``t_B = a sqrt(mu0 rho) / B``, s (radius m, remanence T, density kg/m^3).

    2.44e-4 s for NdFeB at a = 3 mm, B = 1.195 T, rho = 7500 kg/m^3.
    """
    return units.SphereUnits(radius, remanence, density).time


def constraint_time_step(radius: float, remanence: float, density: float = units.DEFAULT_DENSITY,
                         fraction: float = CONSTRAINT_FRACTION) -> float:
    r"""The constraint (RATTLE) rule ``dt = C_B a sqrt(mu0 rho) / B``, s (default ``C_B`` :data:`CONSTRAINT_FRACTION`)."""
    _positive("fraction", fraction)
    return fraction * magnetic_time(radius, remanence, density)


def field_time_step(radius: float, remanence: float, field_strength: float, density: float = units.DEFAULT_DENSITY,
                    fraction: float = FIELD_FRACTION) -> float:
    r"""``dt = C_f sqrt(I / (|m| B_ext))``, s: a dipole oscillating in a uniform field ``B_ext`` (T)."""
    _positive("field_strength", field_strength)
    sphere = units.SphereUnits(radius, remanence, density)
    return fraction * math.sqrt(sphere.moment_of_inertia / (sphere.dipole_moment * field_strength))


def chain_contact_load(radius: float, remanence: float) -> float:
    r"""Force in a contact of a long straight chain of touching spheres, N: :data:`CHAIN_CONTACT_LOAD` ``B^2 a^2/mu0``."""
    return CHAIN_CONTACT_LOAD * remanence**2 * radius**2 / units.MU0


# ---- the rule for a scene or a system -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Candidate:
    """One limit :func:`auto_time_step` considered: the step (s) and the sentence that explains it."""

    dt: float
    route: str
    reason: str


def _material(stiffness, radius):
    ndfeb = units.hertz_stiffness(radius)
    ratio = stiffness / ndfeb
    return "NdFeB" if abs(ratio - 1) < 1e-9 else f"{ratio:.3g} x NdFeB (k = {stiffness:.3g} N/m^1.5)"


def _margin(kind, scale=1.0):
    """``"; measured limit X-Y x this"`` for a rule of ``kind`` taken at ``scale`` times its default fraction."""
    low, high = (m / scale for m in MEASURED_MARGINS[kind])
    span = f"{low:.2g}" if abs(high - low) < 0.01 * low else f"{low:.2g}-{high:.2g}"
    return f"; measured limit {span} x this (docs/stability.md)"


def _system_parts(scene_or_system):
    """(assembly, terms) of a Scene (anything with ``assembly()`` and ``terms()``) or a MagnetSystem."""
    if isinstance(scene_or_system, MagnetSystem):
        return scene_or_system.assembly, list(scene_or_system.terms)
    if hasattr(scene_or_system, "assembly") and hasattr(scene_or_system, "terms"):
        return scene_or_system.assembly(), list(scene_or_system.terms())
    raise TypeError(f"auto_time_step needs a scene or a MagnetSystem, got {type(scene_or_system).__name__}")


def _state_overlaps(assembly, offset):
    """Largest pair overlap ``2a + offset - r`` (m, >= 0) and largest table overlap ``a - z`` (m) of the assembly."""
    x = np.asarray(assembly.positions, float)
    a = assembly.radius
    pair = 0.0
    if len(x) > 1:
        d = np.linalg.norm(x[:, None] - x[None], axis=-1)
        iu = np.triu_indices(len(x), 1)
        pair = max(0.0, float(np.max(2 * a + offset - d[iu])))
    return pair, max(0.0, float(np.max(a - x[:, 2])))


def time_step_candidates(scene_or_system, speed: float | None = None, constrained: bool = False,
                         fraction: float | None = None) -> list:
    """Every limit the terms of ``scene_or_system`` set, as :class:`Candidate`; :func:`auto_time_step` takes the least."""
    assembly, terms = _system_parts(scene_or_system)
    a, sphere = assembly.radius, assembly.units
    m = sphere.mass
    c = CONTACT_FRACTION if fraction is None else fraction
    n = assembly.n_spheres
    out = []
    contact = next((t for t in terms if isinstance(t, HertzContact)), None)
    table = next((t for t in terms if isinstance(t, Table)), None)
    dipoles = any(isinstance(t, Dipoles) for t in terms)
    gravity = next((t for t in terms if isinstance(t, Gravity)), None)
    field_term = next((t for t in terms if isinstance(t, UniformField)), None)
    if contact is not None and n > 1:
        k = contact.stiffness_for(a)
        overlaps = []
        state_overlap, _ = _state_overlaps(assembly, contact.offset)
        if not constrained:
            if dipoles:
                load = chain_contact_load(a, assembly.remanence)
                overlaps.append((static_overlap(load, k), f"static overlap {static_overlap(load, k):.3g} m under "
                                                          f"the magnetic load of touching spheres ({load:.3g} N)"))
            if state_overlap > 0:
                overlaps.append((state_overlap, f"overlap {state_overlap:.3g} m in the initial state"))
        if speed:
            d = impact_overlap(0.5 * m, k, speed)
            overlaps.append((d, f"impact overlap {d:.3g} m of two spheres meeting at {speed:g} m/s"))
        if overlaps:
            delta, why = max(overlaps)
            tc = contact_time(m, k, delta)
            loaded = "loaded " if "load" in why or "initial" in why else "impact "
            out.append(Candidate(c * tc, "contact", f"{c:g} of sqrt(m/k_lin) of the {loaded}{_material(k, a)} contact "
                                                    f"= {c:g} x {tc:.3g} s = {c * tc:.3g} s ({why})"
                                                    + _margin(("loaded contact" if loaded == "loaded " else "impact"),
                                                            c / CONTACT_FRACTION)))
    if table is not None:
        kt = table.stiffness_for(a)
        overlaps = []
        if gravity is not None and gravity.acceleration > 0:
            d = static_overlap(m * gravity.acceleration, kt)
            overlaps.append((d, f"static overlap {d:.3g} m under the weight"))
        _, z_overlap = _state_overlaps(assembly, 0.0)
        if z_overlap > 0:
            overlaps.append((z_overlap, f"table overlap {z_overlap:.3g} m in the initial state"))
        if speed:
            d = impact_overlap(m, kt, speed)
            overlaps.append((d, f"impact overlap {d:.3g} m of a sphere hitting the table at {speed:g} m/s"))
        if overlaps:
            delta, why = max(overlaps)
            tc = contact_time(m, kt, delta)
            out.append(Candidate(c * tc, "table", f"{c:g} of sqrt(m/k_lin) of the table contact (k_t = {kt:.3g} "
                                                  f"N/m^1.5) = {c:g} x {tc:.3g} s = {c * tc:.3g} s ({why})"
                                                  + _margin("table", c / CONTACT_FRACTION)))
    if dipoles and n > 1:
        tb = magnetic_time(a, assembly.remanence, assembly.density)
        cb = CONSTRAINT_FRACTION
        out.append(Candidate(cb * tb, "magnetic", f"{cb:g} of the magnetic time a sqrt(mu0 rho)/B = {cb:g} x "
                                                  f"{tb:.3g} s = {cb * tb:.3g} s (dipole tilt modes; contacts "
                                                  f"{'held by constraints' if constrained else 'rigid'})"
                                                  + _margin("magnetic")))
    if field_term is not None and np.linalg.norm(field_term.field) > 0:
        b = float(np.linalg.norm(field_term.field))
        dt = field_time_step(a, assembly.remanence, b, assembly.density)
        out.append(Candidate(dt, "field", f"{FIELD_FRACTION:g} of sqrt(I/(|m| B)) of a dipole in the {b:g} T "
                                          f"field = {dt:.3g} s"))
    return out


def auto_time_step(scene_or_system, speed: float | None = None, constrained: bool = False,
                   fraction: float | None = None, default: float = 1e-4) -> tuple:
    r"""The time step (s) of ``scene_or_system`` by the rules of this module, and a one-line reason.

    Parameters
    ----------
    scene_or_system : Scene or MagnetSystem
        Anything with ``assembly()`` and ``terms()`` (every :class:`~omm_magnets.systems.scene.Scene`), or a
        :class:`~omm_magnets.engine.MagnetSystem`. The initial state's overlaps count as expected overlaps.
    speed : float, optional
        Fastest expected normal impact speed, m/s (sphere-sphere and sphere-table; the cylinder reaches
        0.2-0.8 m/s, docs/cylinder.md): adds the impact overlap :func:`impact_overlap`.
    constrained : bool
        Contacts are held by distance constraints (the RATTLE route): their static load sets no limit.
    fraction : float, optional
        ``C`` of the contact rules (default :data:`CONTACT_FRACTION`).
    default : float
        The step when no term sets a limit (a free sphere, gravity only), s.

    Returns
    -------
    (dt, reason) : (float, str)
        ``reason`` reads e.g. ``"0.25 of sqrt(m/k_lin) of the loaded NdFeB contact = 0.25 x 1.07e-05 s = ..."``.
    """
    candidates = time_step_candidates(scene_or_system, speed, constrained, fraction)
    if not candidates:
        return default, f"no term limits the step (no contact, dipole pair or field): the default {default:g} s"
    best = min(candidates, key=lambda cand: cand.dt)
    return best.dt, best.reason


# ---- diagnosis -----------------------------------------------------------------------------------------------------
def _arrays(msys, context_or_state):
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
    r"""What diverged in ``context_or_state`` and what to change, as one line (empty causes: says so).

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
        The RATTLE constraints (d in mm, as given to the integrator): one off by more than 1e-6 relative is named.
    previous_state : openmm.State, optional
        A state one step (or a few) earlier: a table-friction slip that reversed direction between the two is named.
    speed : float, optional
        The fastest expected impact speed (m/s), for the expected overlap.
    error : exception or str, optional
        The error the run raised (an OpenMM exception from SHAKE, a NaN).

    Checks, in this order (all that hold are named, the first is the primary cause): non-finite positions or
    velocities; a pair (or table) overlap beyond :data:`OVERLAP_FACTOR` times the expected overlap
    (:func:`time_step_candidates`' static/impact overlap) and beyond :data:`OVERLAP_FRACTION` of the radius; a
    distance constraint not held; the total energy risen beyond the limit; a friction slip that flipped sign.
    The advice names ``--dt`` (with the rule's step from :func:`auto_time_step`) and, for contacts,
    ``--contact-stiffness``.
    """
    x, v, context, dt = _arrays(msys, context_or_state)
    n = msys.n_spheres
    a_mm = units.length_to_omm(msys.assembly.radius)
    causes = []
    try:
        rule_dt, rule_reason = auto_time_step(msys, speed=speed, constrained=bool(distance_constraints))
    except Exception:                                   # a diagnosis never fails on the rule itself
        rule_dt, rule_reason = None, "no rule"
    dt_text = f"dt {dt:.3g} s" if dt else "dt"
    rule_text = f"rule dt {rule_dt:.3g} s: {rule_reason}" if rule_dt else rule_reason
    bad = ~np.isfinite(x[:2 * n]).all(axis=1) | ~np.isfinite(v[:2 * n]).all(axis=1)
    if bad.any() or (error is not None and "nan" in str(error).lower()):
        spheres = sorted({int(i) % n for i in np.flatnonzero(bad)})
        causes.append(f"non-finite positions or velocities ({len(spheres)} of {n} spheres, first {spheres[:5]}); "
                      f"the step is past the stability limit: reduce --dt ({dt_text} now, {rule_text})")
    centres = x[:n]
    contact = msys.term("contact")
    table = msys.term("table")
    ok = np.isfinite(centres).all(axis=1)
    if contact is not None and n > 1 and ok.sum() > 1:
        k = contact.stiffness_for(msys.assembly.radius)
        d0 = 2 * a_mm + units.length_to_omm(contact.offset)
        c = centres[ok]
        r = np.linalg.norm(c[:, None] - c[None], axis=-1)
        iu = np.triu_indices(len(c), 1)
        depth = d0 - r[iu]
        worst = int(np.argmax(depth))
        expected = [static_overlap(chain_contact_load(msys.assembly.radius, msys.assembly.remanence), k)] \
            if msys.term("dipole") else []
        if speed:
            expected.append(impact_overlap(0.5 * msys.units.mass, k, speed))
        expected_mm = units.length_to_omm(max(expected)) if expected else 0.0
        if depth[worst] > max(OVERLAP_FACTOR * expected_mm, OVERLAP_FRACTION * a_mm):
            i, j = np.flatnonzero(ok)[iu[0][worst]], np.flatnonzero(ok)[iu[1][worst]]
            causes.append(f"contact overlap: spheres {i} and {j} overlap by {depth[worst] / a_mm:.3g} a "
                          f"({units.length_from_omm(depth[worst]):.3g} m, {depth[worst] / expected_mm:.3g} x the "
                          f"expected {units.length_from_omm(expected_mm):.3g} m)" if expected_mm else
                          f"contact overlap: spheres {i} and {j} overlap by {depth[worst] / a_mm:.3g} a")
            causes[-1] += f"; reduce --dt ({dt_text} now, {rule_text}) or soften --contact-stiffness"
    if table is not None and ok.any():
        kt = table.stiffness_for(msys.assembly.radius)
        depth = a_mm - centres[ok][:, 2]
        worst = int(np.argmax(depth))
        gravity = msys.term("gravity")
        expected = [static_overlap(msys.units.mass * gravity.acceleration, kt)] if gravity and \
            gravity.acceleration > 0 else []
        if speed:
            expected.append(impact_overlap(msys.units.mass, kt, speed))
        expected_mm = units.length_to_omm(max(expected)) if expected else 0.0
        if depth[worst] > max(OVERLAP_FACTOR * expected_mm, OVERLAP_FRACTION * a_mm):
            causes.append(f"table overlap: sphere {np.flatnonzero(ok)[worst]} is {depth[worst] / a_mm:.3g} a into "
                          f"the table; reduce --dt ({dt_text} now, {rule_text}) or soften the table stiffness")
    if distance_constraints and ok.all():
        worst, where = 0.0, None
        for i, j, d in distance_constraints:
            rel = abs(np.linalg.norm(centres[j] - centres[i]) - d) / d
            if rel > worst:
                worst, where = rel, (i, j)
        if worst > 1e-6 or (error is not None and "constraint" in str(error).lower()):
            causes.append(f"a distance constraint cannot be satisfied (pair {where}: off by {worst:.3g} of its "
                          f"length): the constrained route's step is past its limit; reduce --dt ({dt_text} now, "
                          f"{rule_text})")
    elif error is not None and ("constraint" in str(error).lower() or "shake" in str(error).lower()):
        causes.append(f"a distance constraint cannot be satisfied ({error}); reduce --dt ({dt_text} now, "
                      f"{rule_text})")
    if context is not None and initial_energy is not None and not bad.any():
        total = msys.energies(context)["total"]
        scale = energy_scale if energy_scale else abs(initial_energy) or 1.0
        conservative = not any(t.kind == "dissipative" for t in msys.terms) and msys.drag_rate == 0
        change = total - initial_energy
        if not math.isfinite(total) or change > ENERGY_RISE_LIMIT * scale or \
                (conservative and abs(change) > ENERGY_RISE_LIMIT * scale):
            verb = "rose" if not math.isfinite(total) or change > 0 else "fell (a conservative system)"
            causes.append(f"energy: the total energy {verb} from {initial_energy:.6g} J to {total:.6g} J "
                          f"({(total - initial_energy) / scale:.3g} of its scale {scale:.3g} J); reduce --dt "
                          f"({dt_text} now, {rule_text})"
                          + (" or soften --contact-stiffness" if contact is not None or table is not None else ""))
    friction = msys.term("table_friction")
    if friction is not None and previous_state is not None and ok.all():
        xp = np.asarray(previous_state.getPositions(asNumpy=True)._value, float)
        vp = np.asarray(previous_state.getVelocities(asNumpy=True)._value, float)

        def slip(xx, vv):
            w = vv[n:2 * n]
            return np.column_stack([vv[:n, 0] - a_mm * w[:, 1], vv[:n, 1] + a_mm * w[:, 0]]), xx[:n, 2] < a_mm
        s0, on0 = slip(xp, vp)
        s1, on1 = slip(x, v)
        scale = np.maximum(np.linalg.norm(s0, axis=1), np.linalg.norm(s1, axis=1))
        flipped = on0 & on1 & (np.sum(s0 * s1, axis=1) < -0.25 * scale**2) & (scale > 1e-9)
        if flipped.any():
            causes.append(f"table friction: the slip of sphere(s) {np.flatnonzero(flipped)[:5].tolist()} flipped "
                          f"sign between the two states (the friction impulse overshoots: the regularised kick is "
                          f"past dt < 2 m eps / (mu N)); reduce --dt ({dt_text} now, {rule_text})")
    if error is not None and not causes:
        causes.append(f"the run raised: {error}; reduce --dt ({dt_text} now, {rule_text})")
    if not causes:
        return (f"no divergence detected (finite, overlaps within {OVERLAP_FACTOR:g} x the expected, "
                f"energy within {ENERGY_RISE_LIMIT:g} of its scale); {dt_text}, {rule_text}")
    return "diverged: " + " | ".join(causes)


# ---- one stability trial ------------------------------------------------------------------------------------------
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


def _positive(name, value):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


__all__ = ["CONTACT_FRACTION", "CONSTRAINT_FRACTION", "FIELD_FRACTION", "CHAIN_CONTACT_LOAD", "MEASURED_MARGINS",
           "OVERLAP_FACTOR",
           "OVERLAP_FRACTION", "ENERGY_RISE_LIMIT", "linear_contact_stiffness", "static_overlap", "impact_overlap",
           "contact_time", "contact_time_step", "magnetic_time", "constraint_time_step", "field_time_step",
           "chain_contact_load", "Candidate", "time_step_candidates", "auto_time_step", "diagnose_divergence",
           "Trial", "trial_context", "run_trial", "largest_stable_dt"]
