r"""Time-step rules per route: the step each term of a scene allows, and the least of them (issue 15).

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
* **Loaded pair** (the cylinder scene's rule, :func:`loaded_pair_time_step`): ``dt = C_p sqrt(m*/k_lin)`` with the
  pair's reduced mass ``m* = m/2`` at the overlap of a contact deep in a long chain, ``C_p =``
  :data:`PAIR_FRACTION`.
* **Contacts as distance constraints** (RATTLE, no contact force): the fastest motion left is magnetic (the dipole
  tilt modes), on the natural time ``t_B = a sqrt(mu0 rho) / B`` (:func:`magnetic_time`); the rule is
  :func:`constraint_time_step`, ``dt = C_B t_B`` with ``C_B =`` :data:`CONSTRAINT_FRACTION`.
* **Table friction** (exact stick-slip impulse) and drag are exact for any step; they add no limit (the stability
  map measures that the limit of a sliding sphere does not move with ``mu``).
* **A dipole in a uniform field** ``B_ext``: ``omega = sqrt(|m| B_ext / I)`` (:func:`field_time_step`).

:func:`auto_time_step` takes the smallest of these for a scene or a :class:`~omm_magnets.engine.MagnetSystem` and
says which one it took and why. The measured limits (``benchmarks/stability_map.py``, ``docs/stability.md``)
are the safety factors: ``limit / rule`` per route.

Units: SI throughout (s, kg, m, N/m^1.5, T) unless a name says otherwise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from omm_magnets import units
from omm_magnets.engine import MagnetSystem
from omm_magnets.terms import Dipoles, Gravity, HertzContact, Table, UniformField
from omm_magnets.theory.constants import CHAIN_CONTACT_LOAD  # the chain's load, (pi/6) zeta(3), re-exported

#: ``C`` of the contact rule ``dt = C sqrt(m / k_lin)``: a quarter of the ring's linear limit (1.0).
CONTACT_FRACTION = 0.25
#: ``C_B`` of the constraint rule ``dt = C_B a sqrt(mu0 rho) / B``.
CONSTRAINT_FRACTION = 0.5
#: ``C_f`` of the field rule ``dt = C_f sqrt(I / (|m| B_ext))`` (linear limit 2).
FIELD_FRACTION = 0.25
#: Measured limit / rule of each rule (benchmarks/stability_map.json, docs/stability.md), quoted in the reasons:
#: the safety factor each rule keeps at its default fraction. Loaded contacts: rings N = 12, 40, NdFeB to 1e-4 of
#: it; impacts: two spheres at 0.3 and 1 m/s; table: drops at 0.3-1 m/s, a sphere resting or sliding, and the
#: cylinder's first stretch (its rule is the table impact at 1 m/s: 4.9-7.5); magnetic: the RATTLE ring.
MEASURED_MARGINS = {"loaded contact": (4.0, 4.65), "impact": (2.77, 2.77), "table": (3.91, 8.0),
                    "magnetic": (4.65, 4.76)}
#: ``C_p`` of the loaded-pair rule ``dt = C_p sqrt((m/2) / k_lin)`` (the cylinder scene's, docs/cylinder.md).
PAIR_FRACTION = 0.2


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


def loaded_pair_contact_time(mass: float, stiffness: float, overlap: float) -> float:
    r"""``sqrt(m* / k_lin(delta))`` of two spheres in contact, reduced mass ``m* = m/2``, s (``mass`` ``m`` in kg,
    ``stiffness`` in N/m^1.5, ``overlap`` in m): the duration scale of a Hertz impact at that overlap."""
    return contact_time(0.5 * mass, stiffness, overlap)


def loaded_pair_time_step(mass: float, stiffness: float, overlap: float, fraction: float = PAIR_FRACTION) -> float:
    r"""The loaded-pair rule ``dt = C_p sqrt((m/2) / k_lin)``, s, at ``overlap`` (m; the cylinder scene passes the
    static overlap of a contact deep in a long chain under :data:`CHAIN_CONTACT_LOAD`)."""
    _positive("fraction", fraction)
    return fraction * loaded_pair_contact_time(mass, stiffness, overlap)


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
                overlaps.append((static_overlap(load, k), "loaded contact",
                                 f"static overlap {static_overlap(load, k):.3g} m under "
                                 f"the magnetic load of touching spheres ({load:.3g} N)"))
            if state_overlap > 0:
                overlaps.append((state_overlap, "loaded contact", f"overlap {state_overlap:.3g} m in the initial state"))
        if speed:
            d = impact_overlap(0.5 * m, k, speed)
            overlaps.append((d, "impact", f"impact overlap {d:.3g} m of two spheres meeting at {speed:g} m/s"))
        if overlaps:
            delta, kind, why = max(overlaps)
            tc = contact_time(m, k, delta)
            adjective = "loaded" if kind == "loaded contact" else "impact"
            out.append(Candidate(c * tc, "contact", f"{c:g} of sqrt(m/k_lin) of the {adjective} {_material(k, a)} "
                                                    f"contact = {c:g} x {tc:.3g} s = {c * tc:.3g} s ({why})"
                                                    + _margin(kind, c / CONTACT_FRACTION)))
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


def _positive(name, value):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


__all__ = ["CONTACT_FRACTION", "CONSTRAINT_FRACTION", "FIELD_FRACTION", "PAIR_FRACTION", "CHAIN_CONTACT_LOAD",
           "MEASURED_MARGINS", "linear_contact_stiffness", "static_overlap", "impact_overlap", "contact_time",
           "contact_time_step", "magnetic_time", "constraint_time_step", "field_time_step", "chain_contact_load",
           "loaded_pair_contact_time", "loaded_pair_time_step", "Candidate", "time_step_candidates",
           "auto_time_step"]
