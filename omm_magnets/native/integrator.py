r"""The native rigid-dipole integrator: one compiled OpenMM ``Integrator`` step (CPU and Reference platforms).

It performs exactly the step of :func:`omm_magnets.integrators.rigid_dipole_integrator` (same operations, same
order, so the two agree to round-off) in one C++ call per step instead of ~30 interpreted per-DOF computations,
and computes the velocity-dependent forces (table friction, contact damping) itself from the velocities, so a
dissipative system needs no slot particles and no Rayleigh-function force groups.

Particle layout (:mod:`omm_magnets.forces`): for ``n`` spheres, particles ``0..n-1`` are centres (mass ``m``),
``n..2n-1`` orientation particles: position = unit dipole :math:`\hat m`, velocity slot = angular velocity
:math:`\omega`, mass = moment of inertia ``I``. Particles ``2n..`` (slot particles, if the system has them) are
never moved. Equations of motion of an isotropic rigid sphere:

.. math:: \dot r = v,\quad m\dot v = F + F_d,\qquad \dot{\hat m} = \omega\times\hat m,\quad
          I\dot\omega = \hat m\times f_{\hat m} + T_d,

``F`` and ``f_m`` the forces of the integration force groups on the centre and on the orientation particle,
``F_d, T_d`` the dissipative force and torque. One step of size ``h`` (``K`` the kick mask: 0 for a clamped
sphere; with ``planar`` the centres move in x, y and omega is about z only):

1. ``v += K (h/2) F/m``, ``omega += K (h/2) (m_hat x f_m)/I``;
2. drift ``h/2``: ``x += (h/2) v``, ``m_hat <- R(omega, h/2) m_hat`` (exact Rodrigues rotation by
   ``|omega| h/2`` about omega);
3. dissipative kick (only with ``dissipation``): ``v += K h F_d/m``, ``omega += K h T_d/I``;
4. drag: ``v, omega *= exp(-drag_rate h)``;
5. drift ``h/2``; forces at the new positions (the only force evaluation of the step: the integrator keeps the
   forces for the next step's first kick); 6. the second half kick.

Without dissipation steps 2-5 are one full drift followed by the drag, as in the ``CustomIntegrator``. The
conservative scheme is symplectic and second order (energy error ~ h^2).

Dissipation (:class:`Dissipation`), at the mid-step positions and with the velocities after step 1: the same
forces as the Rayleigh functions of :func:`omm_magnets.forces.table_friction_dissipation` (Coulomb friction at
each free sphere's table contact as the exact stick-slip impulse, kappa = 7/(2m)) and
:func:`omm_magnets.forces.contact_damping_dissipation` (normal damping ``F = -c (d0 - r)^{1/4} v_n n`` at sphere
contacts, pairs not both clamped), and the granular terms of :mod:`omm_magnets.granular` (the cylinder scene's):
sphere-sphere stick-slip friction on listed pairs (:class:`PairFriction`), table friction with the multi-contact
relaxation (``TableFriction.relaxation``), normal damping on listed pairs (:class:`PairDamping`), table normal
damping (:class:`TableDamping`) and rolling resistance (:class:`RollingResistance`), each the force ``-dR/dv``,
``-dR/domega`` of that module's Rayleigh function. All are computed from the same state and applied as one kick.

Units are OpenMM's internal units as used by :mod:`omm_magnets.forces` (mm, ms, g; N, mJ): the time step in ms,
rates in 1/ms, lengths in mm, Hertz constants in N/mm^1.5.

The integrator is created by deserialising its XML with ``openmm.XmlSerializer`` (there is no SWIG wrapper), so
Python sees an ``openmm.Integrator``: ``step``, ``getStepSize``/``setStepSize`` (the friction impulse follows the
current step size) and ``get/setIntegrationForceGroups`` work, and ``openmm.Context`` and ``openmm.app.Simulation``
take it. Its other settings are fixed at creation. It needs the CPU or Reference platform and a system with no
constraints and no virtual sites.

Usage: a system built with ``EngineOptions(integrator="native")`` (or ``"auto"``, where it runs) creates its own
step, every setting read from its terms::

    msys = build_system(assembly, terms, EngineOptions(integrator="native"))
    simulation = create_simulation(msys, dt=2e-6)          # msys.create_integrator(dt): clamps, drag, dissipation
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

import openmm

from omm_magnets.errors import require
from omm_magnets.native import load_plugin
from omm_magnets.native.platforms import fastest_platform  # noqa: F401  (re-exported: the engine's 'auto' rule)

__all__ = ["INTEGRATOR_TYPE", "TableFriction", "ContactDamping", "PairFriction", "PairDamping", "TableDamping",
           "RollingResistance", "Dissipation", "native_rigid_dipole_integrator", "integrator_xml", "fastest_platform",
           "ring_neighbour_constraints"]

INTEGRATOR_TYPE = "MagnetRigidDipoleIntegrator"


@dataclass(frozen=True)
class TableFriction:
    """Coulomb friction at the table contact of each free sphere (internal units).

    Parameters
    ----------
    coefficient : float
        Coulomb ``mu`` (> 0).
    stiffness : float
        Hertz constant of the sphere-table contact ``k_t``, N/mm^1.5: normal force ``N = k_t max(0, a - z)^{3/2}``.
    radius : float
        Sphere radius ``a``, mm (the table is ``z = 0``, the contact point ``-a z_hat`` from the centre).
    mass : float
        Sphere mass ``m``, g: an impulse ``J`` at the contact point changes the slip by ``kappa J``,
        ``kappa = 1/m + a^2/I = 7/(2m)``.
    relaxation : float
        Multi-contact relaxation ``zeta >= 1`` of :func:`omm_magnets.granular.table_friction_dissipation`: the
        stick impulse uses ``kappa_e = zeta 7/(2m)``. 1 (default) is the exact single-contact impulse of
        :func:`omm_magnets.forces.table_friction_dissipation`.
    """

    coefficient: float
    stiffness: float
    radius: float
    mass: float
    relaxation: float = 1.0

    def __post_init__(self):
        for name in ("coefficient", "stiffness", "radius", "mass"):
            _require_positive(f"table_friction.{name}", getattr(self, name))
        _require_relaxation("table_friction.relaxation", self.relaxation)

    @property
    def kappa(self) -> float:
        """``kappa_e = zeta 3.5/m``, as the custom force's ``kappa_tf`` (same operations)."""
        return self.relaxation * 3.5 / self.mass


@dataclass(frozen=True)
class ContactDamping:
    """Normal damping at sphere-sphere contacts, ``F_j = -F_i = -c (d0 - r)^{1/4} v_n n`` for ``r < d0``.

    Parameters
    ----------
    coefficient : float
        ``c`` (internal units: g / (ms mm^{1/4})), e.g. ``damping_for_restitution(e) * sqrt(m k / 2)``.
    contact_distance : float
        ``d0 = 2a + offset``, mm (the contact force's).
    """

    coefficient: float
    contact_distance: float

    def __post_init__(self):
        for name in ("coefficient", "contact_distance"):
            _require_positive(f"contact_damping.{name}", getattr(self, name))


def _require_positive(name, value):
    require(isinstance(value, numbers.Real) and math.isfinite(value) and value > 0, name, "a finite number > 0",
            value)


def _require_relaxation(name, value):
    require(isinstance(value, numbers.Real) and math.isfinite(value) and value >= 1, name, "a finite number >= 1",
            value)


def _pair_list(name, pairs):
    """``pairs`` as a tuple of ``(i, j)`` with ``0 <= i < j`` (each given pair once, in the given order)."""
    result = []
    for pair in pairs:
        require(len(pair) == 2 and all(isinstance(k, numbers.Integral) and k >= 0 for k in pair)
                and pair[0] != pair[1], name, "pairs (i, j) of two different sphere indices >= 0", pair)
        result.append((int(min(pair)), int(max(pair))))
    return tuple(result)


@dataclass(frozen=True)
class PairFriction:
    """Coulomb friction at sphere-sphere contacts, :func:`omm_magnets.granular.pair_friction_dissipation`.

    For a listed pair at ``r = |x_j - x_i| < d0``, ``n = (x_j - x_i)/r``, the contact point is the midpoint: slip
    ``u_t = P (v_j - v_i - (r/2)(omega_i + omega_j) x n)``, ``P = 1 - n n``; normal load
    ``F_n = k max(0, d0 - r)^{3/2}``; ``kappa_e = (zeta/m)(2 + 1.25 (r/a)^2)``; ``G = u_t/(kappa_e h)`` when
    ``|u_t| <= kappa_e mu F_n h`` (stick) else ``mu F_n u_t/|u_t|`` (slide); ``F_i = -F_j = G``, torques
    ``T_i = T_j = (r/2) n x G``. Pairs of two clamped spheres are skipped.

    Parameters
    ----------
    coefficient : float
        Coulomb ``mu`` between spheres (> 0).
    stiffness : float
        Hertz constant ``k`` of the pair contact, N/mm^1.5.
    radius : float
        ``a``, mm.
    contact_distance : float
        ``d0 = 2a + offset``, mm (the Hertz contact's).
    mass : float
        Sphere mass ``m``, g.
    relaxation : float
        ``zeta >= 1``.
    pairs : tuple of (i, j)
        The pairs that carry friction (stored with ``i < j``).
    """

    coefficient: float
    stiffness: float
    radius: float
    contact_distance: float
    mass: float
    relaxation: float
    pairs: tuple

    def __post_init__(self):
        for name in ("coefficient", "stiffness", "radius", "contact_distance", "mass"):
            _require_positive(f"pair_friction.{name}", getattr(self, name))
        _require_relaxation("pair_friction.relaxation", self.relaxation)
        object.__setattr__(self, "pairs", _pair_list("pair_friction.pairs", self.pairs))

    @property
    def inverse_mass(self) -> float:
        """``zeta/m``, as the custom force's ``inv_m_pf``."""
        return self.relaxation / self.mass


@dataclass(frozen=True)
class PairDamping:
    """:class:`ContactDamping` (``F_j = -F_i = -c (d0 - r)^{1/4} v_n n`` for ``r < d0``) on the listed pairs only,
    :func:`omm_magnets.granular.band_contact_damping_dissipation`. Pairs of two clamped spheres are skipped."""

    coefficient: float
    contact_distance: float
    pairs: tuple

    def __post_init__(self):
        for name in ("coefficient", "contact_distance"):
            _require_positive(f"pair_damping.{name}", getattr(self, name))
        object.__setattr__(self, "pairs", _pair_list("pair_damping.pairs", self.pairs))


@dataclass(frozen=True)
class TableDamping:
    """Normal damping at each free sphere's table contact, :func:`omm_magnets.granular.table_damping_dissipation`:
    ``F_z = -c (a - z)^{1/4} v_z`` for ``z <= a``.

    Parameters
    ----------
    coefficient : float
        ``c = alpha(e) sqrt(m k_t)``, internal units.
    radius : float
        ``a``, mm.
    """

    coefficient: float
    radius: float

    def __post_init__(self):
        for name in ("coefficient", "radius"):
            _require_positive(f"table_damping.{name}", getattr(self, name))


@dataclass(frozen=True)
class RollingResistance:
    """Rolling resistance at each free sphere's table contact,
    :func:`omm_magnets.granular.rolling_resistance_dissipation`: with ``w = (omega_x, omega_y)``,
    ``F_n = k_t max(0, a - z)^{3/2}``, ``kappa = zeta/I``: the torque is ``-w/(kappa h)`` when
    ``|w| <= kappa mu_r a F_n h`` (stick) else ``-mu_r a F_n w/|w|``.

    Parameters
    ----------
    coefficient : float
        ``mu_r`` (lever arm ``mu_r a``, > 0).
    stiffness : float
        Hertz constant of the table contact, N/mm^1.5.
    radius : float
        ``a``, mm.
    inertia : float
        Moment of inertia ``I``, g mm^2.
    relaxation : float
        ``zeta >= 1``.
    """

    coefficient: float
    stiffness: float
    radius: float
    inertia: float
    relaxation: float

    def __post_init__(self):
        for name in ("coefficient", "stiffness", "radius", "inertia"):
            _require_positive(f"rolling_resistance.{name}", getattr(self, name))
        _require_relaxation("rolling_resistance.relaxation", self.relaxation)

    @property
    def kappa(self) -> float:
        """``zeta/I``, as the custom force's ``kappa_rr``."""
        return self.relaxation / self.inertia


@dataclass(frozen=True)
class Dissipation:
    """The velocity-dependent forces the native integrator applies between its half drifts (any may be None).

    All are evaluated from the same state (mid-step positions, velocities after the first half kick), summed, and
    applied as one kick, as the Rayleigh forces of the custom path's dissipation group are."""

    table_friction: TableFriction | None = None
    contact_damping: ContactDamping | None = None
    pair_friction: PairFriction | None = None
    pair_damping: PairDamping | None = None
    table_damping: TableDamping | None = None
    rolling_resistance: RollingResistance | None = None


def _group_mask(groups):
    if groups is None:
        return -1
    mask = 0
    for group in groups:
        require(isinstance(group, numbers.Integral) and 0 <= group < 32, "groups", "force groups in 0..31", group)
        mask |= 1 << int(group)
    return mask - (1 << 32) if mask >= 1 << 31 else mask      # the C++ int of the bit mask


def integrator_xml(timestep, n_spheres, clamped=(), planar=False, drag_rate=0.0, groups=None,
                   dissipation: Dissipation | None = None, distance_constraints=(),
                   constraint_tolerance=1e-10, slow_groups=(), slow_interval=1) -> str:
    """The XML that ``openmm.XmlSerializer`` turns into a ``MagnetRigidDipoleIntegrator``."""
    friction = dissipation.table_friction if dissipation else None
    damping = dissipation.contact_damping if dissipation else None
    pair_friction = dissipation.pair_friction if dissipation else None
    pair_damping = dissipation.pair_damping if dissipation else None
    table_damping = dissipation.table_damping if dissipation else None
    rolling = dissipation.rolling_resistance if dissipation else None
    spheres = "".join(f'<Sphere index="{int(i)}"/>' for i in clamped)
    attributes = {
        "version": 1, "stepSize": float(timestep), "constraintTolerance": float(constraint_tolerance),
        "integrationForceGroups": _group_mask(groups), "numSpheres": int(n_spheres), "planar": int(bool(planar)),
        "dragRate": float(drag_rate),
        "frictionCoefficient": friction.coefficient if friction else 0.0,
        "tableStiffness": friction.stiffness if friction else 0.0,
        "radius": friction.radius if friction else 0.0,
        "kappa": friction.kappa if friction else 0.0,
        "dampingCoefficient": damping.coefficient if damping else 0.0,
        "contactDistance": damping.contact_distance if damping else 0.0,
        "pairFrictionCoefficient": pair_friction.coefficient if pair_friction else 0.0,
        "pairFrictionStiffness": pair_friction.stiffness if pair_friction else 0.0,
        "pairFrictionRadius": pair_friction.radius if pair_friction else 0.0,
        "pairFrictionDistance": pair_friction.contact_distance if pair_friction else 0.0,
        "pairFrictionInverseMass": pair_friction.inverse_mass if pair_friction else 0.0,
        "pairDampingCoefficient": pair_damping.coefficient if pair_damping else 0.0,
        "pairDampingDistance": pair_damping.contact_distance if pair_damping else 0.0,
        "tableDampingCoefficient": table_damping.coefficient if table_damping else 0.0,
        "tableDampingRadius": table_damping.radius if table_damping else 0.0,
        "rollingCoefficient": rolling.coefficient if rolling else 0.0,
        "rollingStiffness": rolling.stiffness if rolling else 0.0,
        "rollingRadius": rolling.radius if rolling else 0.0,
        "rollingKappa": rolling.kappa if rolling else 0.0,
        "slowGroups": _group_mask(slow_groups) if slow_groups else 0, "slowInterval": int(slow_interval),
    }
    text = " ".join(f"{key}={quoteattr(repr(value) if isinstance(value, float) else str(value))}"
                    for key, value in attributes.items())
    pairs = "".join(f'<Pair i="{int(i)}" j="{int(j)}" distance="{float(d)!r}"/>' for i, j, d in distance_constraints)
    friction_pairs = "".join(f'<Pair i="{i}" j="{j}"/>' for i, j in (pair_friction.pairs if pair_friction else ()))
    damping_pairs = "".join(f'<Pair i="{i}" j="{j}"/>' for i, j in (pair_damping.pairs if pair_damping else ()))
    return (f'<?xml version="1.0" ?>\n<Integrator type="{INTEGRATOR_TYPE}" {text}>'
            f'<Clamped>{spheres}</Clamped><Constraints>{pairs}</Constraints>'
            f'<FrictionPairs>{friction_pairs}</FrictionPairs><DampingPairs>{damping_pairs}</DampingPairs>'
            f'</Integrator>\n')


def native_rigid_dipole_integrator(timestep, n_spheres, clamped=(), planar=False, drag_rate=0.0, groups=None,
                                   dissipation: Dissipation | None = None, distance_constraints=(),
                                   constraint_tolerance=1e-10, slow_groups=(), slow_interval=1) -> openmm.Integrator:
    """The native rigid-dipole integrator (see the module docstring for the step), internal units.

    Parameters
    ----------
    timestep : float
        Step ``h``, ms (> 0).
    n_spheres : int
        Number of spheres ``n``: centres ``0..n-1``, orientation particles ``n..2n-1``.
    clamped : sequence of int
        Spheres whose centre and dipole never move (kick mask 0; their velocities must be zero, as
        :meth:`MagnetSystem.set_state` sets them). Table friction skips them; damping skips pairs of two.
    planar : bool
        Lock the centres to their plane (no z kick) and the angular velocities to z.
    drag_rate : float
        Global viscous drag, 1/ms (>= 0): every velocity decays as ``exp(-drag_rate t)``.
    groups : iterable of int, optional
        Force groups that drive the motion (``MagnetSystem.conservative_groups``); default all groups. A system
        built with slot particles and Rayleigh-function groups (``msys.dissipative``) must pass its conservative
        groups, or the auxiliary forces would act.
    dissipation : Dissipation, optional
        The velocity-dependent forces computed in the kernel: table friction (relaxed or exact), contact damping
        (all pairs or listed pairs), sphere-sphere friction, table damping, rolling resistance.
    distance_constraints : sequence of (i, j, d)
        Rigid distances ``|x_j - x_i| = d`` (mm) between centres, kept by RATTLE (SHAKE after each drift along
        the pre-drift pair axes, velocity projection at the end of the step): the least model of contacts that
        never open (ring neighbours, :func:`ring_neighbour_constraints`), so the step is set by the magnetic
        motion and not by the contact stiffness. Valid while every constrained contact stays closed (its
        constraint force compressive); a Hertz contact on the same pair at ``d0 <= d`` exerts nothing.
    constraint_tolerance : float
        Relative tolerance of the constrained distances and of the removed normal relative velocity.
    slow_groups, slow_interval : iterable of int, int
        Multiple time stepping (impulse r-RESPA): the forces of ``slow_groups`` (e.g. the all-pairs dipole group)
        are evaluated once every ``slow_interval`` = K steps and act as a kick ``(K h/2) F_slow`` at the start and
        at the end of each cycle of K steps; the other integration groups (contact, gravity, ...) act every step.
        Positions and velocities are those of the multiple-time-step scheme at every step, but the velocities
        (hence the kinetic energy) are the cycle's synchronous ones only at multiples of K steps. Setting positions
        through the Context restarts the cycle. K must stay well below the half period of the fastest motion the
        slow forces drive (resonance), a few contact periods at most.

    Returns an ``openmm.Integrator`` (the base class in Python). Raises :class:`NativeBuildError` if the plugin
    is unavailable (see :func:`omm_magnets.native.native_available`).
    """
    require(isinstance(timestep, numbers.Real) and math.isfinite(timestep) and timestep > 0,
            "timestep", "a finite number > 0 (ms)", timestep)
    require(isinstance(n_spheres, numbers.Integral) and n_spheres >= 0, "n_spheres", "an integer >= 0", n_spheres)
    require(isinstance(drag_rate, numbers.Real) and math.isfinite(drag_rate) and drag_rate >= 0,
            "drag_rate", "a finite number >= 0 (1/ms)", drag_rate)
    clamped = sorted({int(i) for i in clamped})
    require(all(0 <= i < n_spheres for i in clamped), "clamped", f"sphere indices in 0..{n_spheres - 1}", clamped)
    require(dissipation is None or isinstance(dissipation, Dissipation), "dissipation", "a Dissipation or None",
            dissipation)
    for field in ("pair_friction", "pair_damping"):
        term = getattr(dissipation, field, None)
        if term is not None:
            require(all(j < n_spheres for _, j in term.pairs), f"{field}.pairs",
                    f"pairs of sphere indices in 0..{n_spheres - 1}", term.pairs)
    distance_constraints = [(int(i), int(j), float(d)) for i, j, d in distance_constraints]
    for i, j, d in distance_constraints:
        require(0 <= i < n_spheres and 0 <= j < n_spheres and i != j and math.isfinite(d) and d > 0,
                "distance_constraints", f"(i, j, d) with two different spheres in 0..{n_spheres - 1} and d > 0 (mm)",
                (i, j, d))
    require(math.isfinite(constraint_tolerance) and 0 < constraint_tolerance < 1, "constraint_tolerance",
            "in (0, 1)", constraint_tolerance)
    require(isinstance(slow_interval, numbers.Integral) and slow_interval >= 1, "slow_interval", "an integer >= 1",
            slow_interval)
    slow_groups = tuple(slow_groups)
    _group_mask(slow_groups)
    load_plugin()
    return openmm.XmlSerializer.deserialize(
        integrator_xml(timestep, n_spheres, clamped, planar, drag_rate, groups, dissipation, distance_constraints,
                       constraint_tolerance, slow_groups, slow_interval))


def ring_neighbour_constraints(n_spheres, distance):
    """``[(i, i + 1 mod n, distance)]``: the neighbour distances of a closed ring, mm."""
    return [(i, (i + 1) % n_spheres, float(distance)) for i in range(n_spheres)]


