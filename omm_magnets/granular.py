r"""Granular contact mechanics as Rayleigh dissipation functions: sphere-sphere Coulomb friction, table restitution,
table rolling resistance (and the table's sliding friction with the same multi-contact relaxation).

Same particle layout and convention as :mod:`omm_magnets.forces`, internal units (mm, ms, g; force N). Each builder
returns a ``CustomCompoundBondForce`` whose *energy* is a Rayleigh function ``R``, evaluated while

* centre particles ``0..n-1`` hold their **velocities** ``v``,
* orientation particles ``n..2n-1`` their **angular velocities** ``omega`` (as always),
* slot particles ``2n..3n-1`` the true centre **positions**,

so that ``-dR/dv`` is a force and ``-dR/d omega`` a torque, applied as one impulse ``dt (-dR/dv)`` in the
dissipative kick of :func:`omm_magnets.integrators.rigid_dipole_integrator`. Forces OpenMM computes on the slot
particles are derivatives with respect to positions and are discarded by the integrator.

Tangential friction between spheres: which law and why
-------------------------------------------------------
Hertz-Mindlin keeps a tangential spring per contact (history), which a ``CustomCompoundBondForce`` cannot store.
The law used here is the pair generalisation of the table's exact stick-slip impulse
(:func:`omm_magnets.forces.table_friction_dissipation`): *Coulomb friction as a per-step impulse* (the
"velocity-level" or impulse-based friction of non-smooth contact dynamics, Moreau-Jean). For the contact of spheres
``i`` and ``j`` (equal radii ``a``, normal ``n = (s_j - s_i)/|s_j - s_i|``) the slip of the contact point is

.. math:: u = v_j - v_i - \tfrac{r}{2}\,(\omega_i + \omega_j)\times n,\qquad u_t = u - (u\cdot n)\,n ,

the contact point being the midpoint of the centres (lever ``r/2``, not ``a``: then the pair of friction forces
and their torques conserve angular momentum exactly, even at an overlap). An equal and opposite tangential impulse
``J`` at the contact changes ``u_t`` by ``kappa J`` with ``kappa = 2 (1/m + (r/2)^2/I)``, ``7/m`` at touching. Coulomb's law over one step: ``J = -min(mu F_n dt, |u_t|/kappa) u_t/|u_t|``,
full stick or sliding at ``mu F_n``, with ``F_n = k max(0, d_0 - r)^{3/2}`` the Hertz normal load (the magnetic
attraction is carried by that load). It is ``-dt dR/du_t`` of

.. math:: R = \begin{cases} |u_t|^2/(2\kappa_e\,dt) & |u_t| < u_* \\ \mu F_n (|u_t| - u_*/2) & |u_t| \ge u_*\end{cases},
          \qquad u_* = \kappa_e \mu F_n\,dt .

Why this law: it needs no history, it is exactly Coulomb in sliding (force ``mu F_n`` opposite the slip), and a
sticking contact is brought to rest instead of oscillating on a stiff regularisation (a regularised Coulomb law
``mu F_n tanh(u/u_0)`` is an explicit viscous damper of rate ``mu F_n/(u_0 m*)``: stable only for
``dt < 2 u_0 m*/(mu F_n)``, DESIGN pitfall 10). What it gives up against Mindlin: no elastic tangential compliance
(no micro-slip, no tangential vibration), which at the speeds of the rolling cylinder (~1 m/s, contact times of
ms) is a small effect; the force-level stick is exact only to ``O(dt)``: under a steady tangential driving force
``F`` the contact creeps at about ``F kappa_e dt / 2`` (see ``docs/cylinder.md``).

Several contacts on one sphere (relaxation ``zeta``): all contacts get their impulse from the same state (a
Jacobi step), so a sphere with ``c`` sticking contacts would receive ``c`` full-stick impulses at once. In contact
space the explicit update is ``u_t <- (1 - G/kappa_e) u_t`` with ``G`` the contact mobility matrix: diagonal
``kappa`` (pair) or ``kappa_table = 7/(2m)`` (table), coupling ``<= 7/(2m)`` between contacts that share a
sphere. It is stable when every eigenvalue of ``G/kappa_e`` is below 2. With ``kappa_e = zeta kappa`` for every
contact (sphere-sphere and table alike: use :func:`table_friction_dissipation` here, not the ``zeta = 1`` one of
:mod:`omm_magnets.forces`, in multi-contact scenes), Gershgorin's bound on the symmetrically scaled ``G`` for a
sphere of the triangular packing (6 sphere contacts and the table) is ``7.4/zeta``, so ``zeta >= 4`` is stable for
any packing of equal spheres on a table (``zeta = 1`` is exact and dead-beat for one isolated contact).
:data:`DEFAULT_RELAXATION` is 4.

Rolling resistance at the table: a torque ``-mu_r a F_n`` opposing the horizontal angular velocity, with the same
stick-slip form in ``omega`` (mobility ``1/I``). Table normal damping: the Tsuji form already used for sphere
contacts, ``R = (1/2) c delta^{1/4} v_z^2`` with ``c = alpha sqrt(m k_t)`` (the table has infinite mass) so that the
restitution against the table depends on ``alpha`` only (:mod:`omm_magnets.restitution`).
"""
from __future__ import annotations

import math

import numpy as np
import openmm

from .forces import all_pairs

#: Relaxation ``zeta`` of the stick impulse when spheres carry several contacts (see the module docstring).
DEFAULT_RELAXATION = 4.0
#: Pair tangential mobility ``kappa m`` (two spheres, translation 1/m and rotation a^2/I = 5/(2m) each).
PAIR_MOBILITY = 7.0
#: Table tangential mobility ``kappa m`` (one sphere).
TABLE_MOBILITY = 3.5

_STICK_SLIP = (
    "select(step(u_star - slip), slip2/(2*{kap}*{dt}), {mu}*normal*(slip - 0.5*u_star));"
    "u_star = {kap}*{mu}*normal*{dt};"
    "slip = sqrt(slip2 + 1e-300);"
)


def pair_friction_expression() -> str:
    """Lepton expression of the pair friction (particles: c_i, c_j, o_i, o_j, s_i, s_j; definitions read backwards)."""
    return (
        _STICK_SLIP.format(kap="kap", dt="dt_friction", mu="mu_pair")
        + "kap = inv_m_pf*(2 + 1.25*(r/a_pf)^2);"
        "slip2 = utx^2 + uty^2 + utz^2;"
        "utx = ux - un*nx; uty = uy - un*ny; utz = uz - un*nz;"
        "un = ux*nx + uy*ny + uz*nz;"
        "ux = x2 - x1 - 0.5*r*(wy*nz - wz*ny);"
        "uy = y2 - y1 - 0.5*r*(wz*nx - wx*nz);"
        "uz = z2 - z1 - 0.5*r*(wx*ny - wy*nx);"
        "wx = x3 + x4; wy = y3 + y4; wz = z3 + z4;"
        "normal = k_pf*max(0, d0_pf - r)^1.5;"
        "nx = (x6 - x5)/r; ny = (y6 - y5)/r; nz = (z6 - z5)/r;"
        "r = distance(p5, p6)"
    )


def pair_friction_dissipation(n, radius, stiffness, friction_coefficient, mass, pairs=None, clamped=(),
                              offset=0.0, relaxation=DEFAULT_RELAXATION):
    r"""Coulomb friction at sphere-sphere contacts as the Rayleigh function of a stick-slip impulse (module doc).

    Parameters
    ----------
    n : int
        Number of spheres.
    radius : float
        ``a``, mm.
    stiffness : float
        Hertz constant of the pair contact, N / mm^1.5 (the normal load is ``k max(0, 2a + offset - r)^1.5``).
    friction_coefficient : float
        Coulomb ``mu`` between spheres (>= 0).
    mass : float
        Sphere mass, g.
    pairs : sequence of (i, j), optional
        Pairs that may touch (default: all pairs). Scenes whose contacts are known in advance (a chain winding into
        a helix only touches ``k +- 1, N, N + 1``) pass a band of pairs to save work; other pairs get no friction.
    clamped : sequence of int
        Pairs whose both members are clamped are left out.
    offset : float
        Contact distance beyond ``2a``, mm (as in the Hertz contact).
    relaxation : float
        ``zeta >= 1``: ``kappa_e = zeta 7/m``.

    The global parameter ``dt_friction`` must equal the time step in ms (the engine sets it when it exists).
    """
    force = openmm.CustomCompoundBondForce(6, pair_friction_expression())
    force.addGlobalParameter("mu_pair", float(friction_coefficient))
    force.addGlobalParameter("inv_m_pf", relaxation / mass)
    force.addGlobalParameter("dt_friction", 1.0)
    force.addGlobalParameter("k_pf", float(stiffness))
    force.addGlobalParameter("d0_pf", 2.0 * radius + offset)
    force.addGlobalParameter("a_pf", float(radius))
    clamped = set(clamped)
    for i, j in (all_pairs(n) if pairs is None else pairs):
        i, j = int(min(i, j)), int(max(i, j))
        if i == j or (i in clamped and j in clamped):
            continue
        force.addBond([i, j, n + i, n + j, 2 * n + i, 2 * n + j], [])
    force.setName("pair-friction")
    return force


def band_pairs(n, width):
    """Pairs ``(i, j)`` with ``0 < j - i <= width``: the contacts a chain wound in sequence can make."""
    return [(i, j) for i in range(n) for j in range(i + 1, min(n, i + width + 1))]


def offset_pairs(n, offsets):
    """Pairs ``(i, i + d)`` for ``d`` in ``offsets``: a helix with N a turn touches at ``d = 1, N, N + 1``."""
    return sorted({(i, i + int(d)) for d in offsets for i in range(n - int(d)) if int(d) > 0})


def table_friction_dissipation(n, radius, stiffness, friction_coefficient, mass, clamped=(),
                               relaxation=DEFAULT_RELAXATION):
    """Coulomb friction at the table contact, :func:`omm_magnets.forces.table_friction_dissipation` with the
    multi-contact relaxation ``kappa_e = zeta 7/(2m)`` (module doc); ``zeta = 1`` is that function exactly."""
    expression = (
        _STICK_SLIP.format(kap="kappa_tf", dt="dt_friction", mu="mu_tf")
        + "slip2 = (x1 - a_tf*y2)^2 + (y1 + a_tf*x2)^2;"
        "normal = k_tf*max(0, a_tf - z3)^1.5"
    )
    force = openmm.CustomCompoundBondForce(3, expression)
    force.addGlobalParameter("mu_tf", float(friction_coefficient))
    force.addGlobalParameter("kappa_tf", relaxation * TABLE_MOBILITY / mass)
    force.addGlobalParameter("dt_friction", 1.0)
    force.addGlobalParameter("k_tf", float(stiffness))
    force.addGlobalParameter("a_tf", float(radius))
    for i in range(n):
        if i not in clamped:
            force.addBond([i, n + i, 2 * n + i], [])
    force.setName("table-friction")
    return force


def rolling_resistance_dissipation(n, radius, stiffness, coefficient, inertia, clamped=(),
                                   relaxation=DEFAULT_RELAXATION):
    r"""Rolling resistance at the table: a torque of at most ``mu_r a F_n`` opposing the horizontal spin.

    ``R`` is the stick-slip form in ``w = (omega_x, omega_y)`` with mobility ``1/I``: below
    ``w_* = zeta mu_r a F_n dt / I`` the torque stops the rolling within the step (``zeta`` as for friction),
    above it the torque is ``mu_r a F_n``. ``coefficient`` is the dimensionless ``mu_r`` (lever arm ``mu_r a``);
    ``inertia`` is ``I`` in g mm^2 (the orientation particle's mass).
    """
    expression = (
        _STICK_SLIP.format(kap="kappa_rr", dt="dt_friction", mu="mu_rr")
        + "slip2 = x1^2 + y1^2;"
        "normal = a_rr*k_rr*max(0, a_rr - z2)^1.5"
    )
    force = openmm.CustomCompoundBondForce(2, expression)
    force.addGlobalParameter("mu_rr", float(coefficient))
    force.addGlobalParameter("kappa_rr", relaxation / inertia)
    force.addGlobalParameter("dt_friction", 1.0)
    force.addGlobalParameter("k_rr", float(stiffness))
    force.addGlobalParameter("a_rr", float(radius))
    for i in range(n):
        if i not in clamped:
            force.addBond([n + i, 2 * n + i], [])
    force.setName("rolling-resistance")
    return force


def table_damping_dissipation(n, radius, coefficient, clamped=()):
    r"""Normal damping at the table contact (Tsuji-Hertz): ``R = (1/2) c max(0, a - z)^{1/4} v_z^2``.

    ``c = alpha sqrt(m k_t)`` (internal units) gives the restitution ``e(alpha)`` of
    :func:`omm_magnets.restitution.restitution_from_damping` against the immovable table.
    """
    expression = "0.5*c_td*select(step(a_td - z2), (a_td - z2)^0.25, 0)*z1^2"
    force = openmm.CustomCompoundBondForce(2, expression)
    force.addGlobalParameter("c_td", float(coefficient))
    force.addGlobalParameter("a_td", float(radius))
    for i in range(n):
        if i not in clamped:
            force.addBond([i, 2 * n + i], [])
    force.setName("table-damping")
    return force


def table_damping_coefficient(restitution, mass, table_stiffness):
    """``c = alpha(e) sqrt(m k_t)`` for :func:`table_damping_dissipation` (internal units)."""
    from .restitution import damping_for_restitution

    return damping_for_restitution(restitution) * math.sqrt(mass * table_stiffness)


def pair_damping_coefficient(restitution, mass, stiffness):
    """``c = alpha(e) sqrt(m* k)``, ``m* = m/2``, for :func:`omm_magnets.forces.contact_damping_dissipation`."""
    from .restitution import damping_for_restitution

    return damping_for_restitution(restitution) * math.sqrt(0.5 * mass * stiffness)


# ------------------------------------------------------------------------------------------ numpy references
def stick_slip_rayleigh(slip, normal, mu, kappa, dt):
    """The stick-slip Rayleigh function of a slip magnitude (numpy; the tests' independent reference)."""
    slip = np.asarray(slip, float)
    u_star = kappa * mu * normal * dt
    return np.where(slip < u_star, slip**2 / (2 * kappa * dt), mu * normal * (slip - 0.5 * u_star))


def pair_mobility(distance, radius, mass):
    """``kappa = 2/m + 2 (r/2)^2 / I`` of a contact whose point is the midpoint at ``r/2`` (7/m at contact)."""
    return (2.0 + 1.25 * (distance / radius) ** 2) / mass


def pair_slip(v_i, v_j, w_i, w_j, s_i, s_j, radius=None):
    """Tangential slip ``u_t`` of the contact point (the midpoint) of spheres ``i``, ``j`` (numpy, any units)."""
    d = np.asarray(s_j, float) - np.asarray(s_i, float)
    normal = d / np.linalg.norm(d)
    lever = 0.5 * np.linalg.norm(d)
    u = np.asarray(v_j, float) - np.asarray(v_i, float) - lever * np.cross(np.add(w_i, w_j), normal)
    return u - np.dot(u, normal) * normal


# ---------------------------------------------------------------------------------------------- force terms
# The scene interface of omm_magnets.terms: each mechanism as a ForceTerm (SI parameters, switched off by leaving
# the term out). Imported lazily by name so that the force builders above stay usable on their own.
from dataclasses import dataclass  # noqa: E402
from typing import ClassVar  # noqa: E402

from . import units  # noqa: E402
from .terms import ContactDamping, ForceTerm, default_pair_stiffness, default_table_stiffness  # noqa: E402
from .validation import non_negative, positive, unit_interval  # noqa: E402


def _pairs(context, band):
    """``band``: None (all pairs), an int (pairs up to that index distance) or a tuple of index offsets."""
    if band is None:
        return None
    if isinstance(band, (tuple, list)):
        return offset_pairs(context.n, band)
    return band_pairs(context.n, int(band))


@dataclass(frozen=True)
class PairFriction(ForceTerm):
    """Coulomb friction ``friction`` at sphere-sphere contacts (stick-slip impulse, :func:`pair_friction_dissipation`).

    ``stiffness`` (N/m^1.5) and ``offset`` (m) must be the :class:`~omm_magnets.terms.HertzContact`'s (they give
    the normal load). ``band``: only pairs ``0 < j - i <= band`` (a chain winding in sequence); None = all pairs.
    ``relaxation`` is ``zeta`` (module docstring).
    """

    friction: float = 0.5
    stiffness: float | None = None
    offset: float = 0.0
    band: int | None = None
    relaxation: float = DEFAULT_RELAXATION
    name: ClassVar[str] = "pair_friction"
    kind: ClassVar[str] = "dissipative"

    def __post_init__(self):
        non_negative("friction", self.friction)
        if self.stiffness is not None:
            positive("contact_stiffness", self.stiffness, "N/m^1.5")
        non_negative("contact_offset", self.offset, "m")
        require_relaxation(self.relaxation)

    def forces(self, context):
        if self.friction == 0:
            return []
        k = units.hertz_stiffness_to_omm(self.stiffness if self.stiffness is not None
                                         else default_pair_stiffness(context.radius))
        return [pair_friction_dissipation(context.n, units.length_to_omm(context.radius), k, self.friction,
                                          context.mass_omm, _pairs(context, self.band), context.clamped,
                                          units.length_to_omm(self.offset), self.relaxation)]

    def native_dissipation(self, context):
        """The same friction computed by the native integrator's kernel (same pairs, constants and formula)."""
        if self.friction == 0:
            return {}
        k = units.hertz_stiffness_to_omm(self.stiffness if self.stiffness is not None
                                         else default_pair_stiffness(context.radius))
        radius = units.length_to_omm(context.radius)
        pairs = _native_pairs(context, self.band)
        return {"pair_friction": _native().PairFriction(
            self.friction, k, radius, 2.0 * radius + units.length_to_omm(self.offset), context.mass_omm,
            self.relaxation, pairs)}


@dataclass(frozen=True)
class RelaxedTableFriction(ForceTerm):
    """Table Coulomb friction with the multi-contact relaxation ``zeta`` (:func:`table_friction_dissipation`): use it
    instead of :class:`~omm_magnets.terms.TableFriction` (same name, so not both) when spheres on the table also
    carry sphere-sphere friction. ``stiffness`` must be the :class:`~omm_magnets.terms.Table`'s."""

    friction: float = 0.5
    stiffness: float | None = None
    relaxation: float = DEFAULT_RELAXATION
    name: ClassVar[str] = "table_friction"
    kind: ClassVar[str] = "dissipative"

    def __post_init__(self):
        non_negative("table.friction", self.friction)
        if self.stiffness is not None:
            positive("table.stiffness", self.stiffness, "N/m^1.5")
        require_relaxation(self.relaxation)

    def forces(self, context):
        if self.friction == 0:
            return []
        k = units.hertz_stiffness_to_omm(self.stiffness if self.stiffness is not None
                                         else default_table_stiffness(context.radius))
        return [table_friction_dissipation(context.n, units.length_to_omm(context.radius), k, self.friction,
                                           context.mass_omm, context.clamped, self.relaxation)]

    def native_dissipation(self, context):
        """The native kernel's table friction with ``kappa_e = zeta 7/(2m)`` (``TableFriction.relaxation``)."""
        if self.friction == 0:
            return {}
        k = units.hertz_stiffness_to_omm(self.stiffness if self.stiffness is not None
                                         else default_table_stiffness(context.radius))
        return {"table_friction": _native().TableFriction(self.friction, k, units.length_to_omm(context.radius),
                                                          context.mass_omm, self.relaxation)}


@dataclass(frozen=True)
class TableDamping(ForceTerm):
    """Normal damping at the table contact with restitution ``restitution`` in (0, 1] against the table
    (:func:`table_damping_dissipation`); ``stiffness`` must be the Table's."""

    restitution: float = 0.5
    stiffness: float | None = None
    name: ClassVar[str] = "table_damping"
    kind: ClassVar[str] = "dissipative"

    def __post_init__(self):
        unit_interval("table restitution", self.restitution, open_high=False)
        if self.stiffness is not None:
            positive("table.stiffness", self.stiffness, "N/m^1.5")

    def forces(self, context):
        if self.restitution >= 1:
            return []
        k = units.hertz_stiffness_to_omm(self.stiffness if self.stiffness is not None
                                         else default_table_stiffness(context.radius))
        coefficient = table_damping_coefficient(self.restitution, context.mass_omm, k)
        return [table_damping_dissipation(context.n, units.length_to_omm(context.radius), coefficient,
                                          context.clamped)]

    def native_dissipation(self, context):
        """The native kernel's table damping, same coefficient."""
        if self.restitution >= 1:
            return {}
        k = units.hertz_stiffness_to_omm(self.stiffness if self.stiffness is not None
                                         else default_table_stiffness(context.radius))
        coefficient = table_damping_coefficient(self.restitution, context.mass_omm, k)
        return {"table_damping": _native().TableDamping(coefficient, units.length_to_omm(context.radius))}


@dataclass(frozen=True)
class BandContactDamping(ContactDamping):
    """Sphere-sphere normal damping (:func:`omm_magnets.forces.contact_damping_dissipation`, restitution
    ``restitution``) on the pairs of ``band`` only (as in :class:`PairFriction`): :class:`~omm_magnets.terms.ContactDamping` for a
    chain whose contacts are known to stay within the band (a cylinder winding in sequence), at a fraction of the
    cost. Same name as ContactDamping: one or the other. Its fields, checks and damping coefficient are
    ContactDamping's."""

    band: int | tuple = 1

    def forces(self, context):
        if self.restitution >= 1:
            return []
        return [band_contact_damping_dissipation(context.n, context.diameter_omm, self._coefficient(context),
                                                 _pairs(context, self.band), context.clamped,
                                                 units.length_to_omm(self.offset))]

    def native_dissipation(self, context):
        """The native kernel's normal damping on the same pairs (``Dissipation.pair_damping``)."""
        if self.restitution >= 1:
            return {}
        return {"pair_damping": _native().PairDamping(
            self._coefficient(context), context.diameter_omm + units.length_to_omm(self.offset),
            _native_pairs(context, self.band))}


@dataclass(frozen=True)
class RollingResistance(ForceTerm):
    """Rolling resistance at the table, lever arm ``coefficient * a`` (:func:`rolling_resistance_dissipation`)."""

    coefficient: float = 0.0
    stiffness: float | None = None
    relaxation: float = DEFAULT_RELAXATION
    name: ClassVar[str] = "rolling_resistance"
    kind: ClassVar[str] = "dissipative"

    def __post_init__(self):
        non_negative("rolling_resistance", self.coefficient)
        require_relaxation(self.relaxation)

    def forces(self, context):
        if self.coefficient == 0:
            return []
        k = units.hertz_stiffness_to_omm(self.stiffness if self.stiffness is not None
                                         else default_table_stiffness(context.radius))
        inertia = units.mass_to_omm(context.assembly.units.moment_of_inertia) / units.OMM_LENGTH**2
        return [rolling_resistance_dissipation(context.n, units.length_to_omm(context.radius), k, self.coefficient,
                                               inertia, context.clamped, self.relaxation)]

    def native_dissipation(self, context):
        """The native kernel's rolling resistance, same constants."""
        if self.coefficient == 0:
            return {}
        k = units.hertz_stiffness_to_omm(self.stiffness if self.stiffness is not None
                                         else default_table_stiffness(context.radius))
        inertia = units.mass_to_omm(context.assembly.units.moment_of_inertia) / units.OMM_LENGTH**2
        return {"rolling_resistance": _native().RollingResistance(
            self.coefficient, k, units.length_to_omm(context.radius), inertia, self.relaxation)}


def _native():
    """:mod:`omm_magnets.native.integrator` (imported on use: the custom forces above need no plugin)."""
    from .native import integrator

    return integrator


def _native_pairs(context, band):
    """The pairs of ``band`` as the custom force adds them (all pairs for None), ``i < j``, both-clamped pairs
    and ``i == j`` left out (the kernel skips both-clamped pairs too)."""
    pairs = _pairs(context, band)
    pairs = all_pairs(context.n) if pairs is None else pairs
    clamped = set(context.clamped)
    return tuple((int(min(i, j)), int(max(i, j))) for i, j in pairs
                 if i != j and not (i in clamped and j in clamped))


def require_relaxation(value):
    from .errors import require

    require(isinstance(value, (int, float)) and math.isfinite(value) and value >= 1, "relaxation",
            ">= 1 (1: exact single-contact stick; 4: stable for packed spheres)", value)


def band_contact_damping_dissipation(n, diameter, coefficient, pairs, clamped=(), offset=0.0):
    """:func:`omm_magnets.forces.contact_damping_dissipation` on the given pairs only (same expression)."""
    from .forces import contact_damping_dissipation

    force = contact_damping_dissipation(2, diameter, coefficient, (), offset)   # expression and parameters
    result = openmm.CustomCompoundBondForce(4, force.getEnergyFunction())
    for index in range(force.getNumGlobalParameters()):
        result.addGlobalParameter(force.getGlobalParameterName(index), force.getGlobalParameterDefaultValue(index))
    clamped = set(clamped)
    for i, j in pairs:
        if not (i in clamped and j in clamped):
            result.addBond([i, j, 2 * n + i, 2 * n + j], [])
    result.setName("contact-damping")
    return result
