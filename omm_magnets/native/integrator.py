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

Dissipation (:class:`Dissipation`: a list of term nodes, each one XML node and one C++ ``DissipativeTerm`` with its
own kick and state), at the mid-step positions and with the velocities after step 1: :class:`TableFriction` (the
exact single-contact stick-slip impulse of :func:`omm_magnets.forces.table_friction_dissipation`),
:class:`ContactDamping` (normal damping ``F = -c (d0 - r)^{1/4} v_n n`` at sphere contacts,
:func:`omm_magnets.forces.contact_damping_dissipation`) and :class:`GranularContact` (the standard DEM contact with a
tangential spring per contact, :mod:`omm_magnets.granular`). All are computed from the same state and applied as
one kick. The kernel keeps an energy ledger: each mechanism's share of every kick's kinetic-energy change (they add
up to the change exactly) and what it stores (the tangential springs); :meth:`Dissipation.energies` reads it, and
the per-contact history and the ledger are written into ``Context.createCheckpoint`` (a resumed run is
bit-identical).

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
from typing import ClassVar
from xml.sax.saxutils import quoteattr

import openmm

from omm_magnets.errors import require
from omm_magnets.native import load_plugin
from omm_magnets.native.platforms import fastest_platform  # noqa: F401  (re-exported: the engine's 'auto' rule)

__all__ = ["INTEGRATOR_TYPE", "DissipationNode", "TableFriction", "ContactDamping", "GranularContact", "Dissipation",
           "integrator_ledger", "native_rigid_dipole_integrator", "integrator_xml", "fastest_platform",
           "ring_neighbour_constraints"]

INTEGRATOR_TYPE = "MagnetRigidDipoleIntegrator"


class DissipationNode:
    """One dissipative term of the native integrator: one XML node, one C++ ``DissipativeTerm`` with its kick.

    Subclasses are frozen dataclasses of internal-unit constants; :attr:`node` is the XML element name (the C++
    class in ``makeTerm``), :attr:`mechanisms` the energy ledger's entries the kernel keeps for it (the energy each
    mechanism dissipated, and what it stores: ``stores`` maps a mechanism to the name of its stored energy).
    """

    node: ClassVar[str] = ""
    mechanisms: ClassVar[tuple] = ()
    stores: ClassVar[dict] = {}

    def properties(self) -> dict:
        """The node's attributes (name -> number), as the C++ term reads them."""
        raise NotImplementedError

    def xml(self) -> str:
        def written(value):                  # a number, or a per-sphere list as space-separated numbers
            if isinstance(value, tuple):
                return " ".join(repr(float(v)) for v in value)
            return repr(float(value))
        text = " ".join(f"{key}={quoteattr(written(value))}" for key, value in self.properties().items())
        return f"<{self.node} {text}/>"


@dataclass(frozen=True)
class TableFriction(DissipationNode):
    """Coulomb friction at the table contact of each free sphere, the exact single-contact stick-slip impulse of
    :func:`omm_magnets.forces.table_friction_dissipation` (internal units): slip ``s = (v_x - a w_y, v_y + a w_x)``,
    ``N = k_t max(0, a - z)^{3/2}``, ``kappa = 7/(2m)``; ``F = -s/(kappa h)`` if ``|s| <= kappa mu N h`` else
    ``-mu N s/|s|``; torque ``(-a z) x F``.

    Parameters
    ----------
    coefficient : float
        Coulomb ``mu`` (> 0).
    stiffness : float
        Hertz constant of the sphere-table contact ``k_t``, N/mm^1.5.
    radius : float
        Sphere radius ``a``, mm.
    mass : float
        Sphere mass ``m``, g.
    """

    coefficient: float
    stiffness: float
    radius: float
    mass: float
    node: ClassVar[str] = "TableFriction"
    mechanisms: ClassVar[tuple] = ("table_friction",)

    def __post_init__(self):
        for name in ("coefficient", "stiffness", "radius", "mass"):
            _require_positive(f"table_friction.{name}", getattr(self, name))

    @property
    def kappa(self) -> float:
        """``kappa = 3.5/m``, as the custom force's ``kappa_tf`` (same operations)."""
        return 3.5 / self.mass

    def properties(self):
        return {"coefficient": self.coefficient, "stiffness": self.stiffness, "radius": self.radius,
                "kappa": self.kappa}


@dataclass(frozen=True)
class ContactDamping(DissipationNode):
    """Normal damping at sphere-sphere contacts (all pairs not both clamped),
    ``F_j = -F_i = -c (d0 - r)^{1/4} v_n n`` for ``r < d0``.

    Parameters
    ----------
    coefficient : float
        ``c`` (internal units: g / (ms mm^{1/4})), e.g. ``damping_for_restitution(e) * sqrt(m k / 2)``.
    contact_distance : float
        ``d0 = 2a + offset``, mm (the contact force's).
    """

    coefficient: float
    contact_distance: float
    node: ClassVar[str] = "ContactDamping"
    mechanisms: ClassVar[tuple] = ("contact_damping",)

    def __post_init__(self):
        for name in ("coefficient", "contact_distance"):
            _require_positive(f"contact_damping.{name}", getattr(self, name))

    def properties(self):
        return {"coefficient": self.coefficient, "contactDistance": self.contact_distance}


@dataclass(frozen=True)
class GranularContact(DissipationNode):
    r"""The standard DEM contact (LAMMPS ``pair granular hertz/material E e nu damping coeff_restitution tangential
    mindlin NULL 1.0 mu`` and ``fix wall/gran granular ... zplane``) minus its elastic normal force, which the
    conservative Hertz terms carry (``k delta^{3/2}``, ``k = (4/3) E* sqrt(R*)``); see
    :mod:`omm_magnets.granular` for the law and ``GranularContactTerm`` in ``magnet_integrator.cpp`` for the code.
    Every touching sphere pair (a Verlet list with a skin) and, with ``table``, each free sphere's contact with ``z = 0``; each
    contact keeps its tangential spring (history) in the kernel. Internal units.

    Parameters
    ----------
    radius : float
        ``a``, mm (spheres touch at ``r < 2a``, the table at ``z < a``).
    mass : float
        ``m``, g (``m* = m/2`` for a pair, ``m`` at the table).
    normal_pair, normal_table : float
        ``(4/3) E*``, N/mm^2: ``F_ne = (4/3) E* a_c delta``, ``a_c = sqrt(R* delta)``, ``R* = a/2`` (pair), ``a``
        (table).
    shear_pair, shear_table : float
        ``8 G*``, N/mm^2: ``k_t = 8 G* a_c``.
    damping : float
        ``d`` of ``eta = d sqrt(m* F_ne/delta)``: ``-sqrt(5) ln e / sqrt(pi^2 + ln^2 e)`` for restitution ``e``.
    tangential_damping : float
        ``x_t``: tangential damping ``x_t eta`` (LAMMPS's "1.0").
    friction_pair, friction_table : float
        Coulomb ``mu`` at sphere and table contacts (>= 0).
    table : bool
        Whether the table at ``z = 0`` is a contact.
    radii, masses : tuple of float, optional
        Each sphere's radius (mm) and mass (g), both or neither: spheres of different sizes, ``delta = a_i + a_j -
        r``, ``R* = a_i a_j / (a_i + a_j)``, ``m* = m_i m_j / (m_i + m_j)`` (``radius`` and ``mass`` are then the
        reference sphere's, unused by the law).
    walls : tuple of 7-tuples
        Planes ``(px, py, pz, nx, ny, nz, mu)``: a point (mm), the unit normal towards the spheres and the Coulomb
        ``mu``; each the table's law with its own friction (their energy is credited to the table's mechanisms).
    """

    radius: float
    mass: float
    normal_pair: float
    normal_table: float
    shear_pair: float
    shear_table: float
    damping: float
    tangential_damping: float = 1.0
    friction_pair: float = 0.0
    friction_table: float = 0.0
    table: bool = True
    radii: tuple | None = None
    masses: tuple | None = None
    walls: tuple = ()
    node: ClassVar[str] = "GranularContact"
    mechanisms: ClassVar[tuple] = ("sphere_normal_damping", "sphere_tangential", "table_normal_damping",
                                   "table_tangential")
    stores: ClassVar[dict] = {"sphere_tangential": "tangential_spring", "table_tangential": "tangential_spring"}

    def __post_init__(self):
        for name in ("radius", "mass", "normal_pair", "normal_table", "shear_pair", "shear_table"):
            _require_positive(f"granular_contact.{name}", getattr(self, name))
        for name in ("damping", "tangential_damping", "friction_pair", "friction_table"):
            value = getattr(self, name)
            require(isinstance(value, numbers.Real) and math.isfinite(value) and value >= 0,
                    f"granular_contact.{name}", "a finite number >= 0", value)
        object.__setattr__(self, "walls", tuple(tuple(float(v) for v in wall) for wall in self.walls))
        for wall in self.walls:
            require(len(wall) == 7 and all(map(math.isfinite, wall)) and wall[6] >= 0
                    and abs(math.hypot(*wall[3:6]) - 1.0) < 1e-12, "granular_contact.walls",
                    "(px, py, pz, nx, ny, nz, mu) with a unit normal and mu >= 0", wall)
        require((self.radii is None) == (self.masses is None), "granular_contact.radii",
                "given together with masses, one of each per sphere", self.radii)
        if self.radii is not None:
            object.__setattr__(self, "radii", tuple(float(a) for a in self.radii))
            object.__setattr__(self, "masses", tuple(float(m) for m in self.masses))
            require(len(self.radii) == len(self.masses), "granular_contact.masses", "one per sphere, as radii",
                    len(self.masses))
            for name in ("radii", "masses"):
                for value in getattr(self, name):
                    _require_positive(f"granular_contact.{name}", value)

    def properties(self):
        each = {} if self.radii is None else {"radii": self.radii, "masses": self.masses}
        if self.walls:
            each["walls"] = tuple(float(v) for wall in self.walls for v in wall)
        return {"radius": self.radius, "mass": self.mass, "normalPair": self.normal_pair,
                "normalTable": self.normal_table, "shearPair": self.shear_pair, "shearTable": self.shear_table,
                "damping": self.damping, "tangentialDamping": self.tangential_damping,
                "frictionPair": self.friction_pair, "frictionTable": self.friction_table,
                "table": 1.0 if self.table else 0.0, **each}


def _require_positive(name, value):
    require(isinstance(value, numbers.Real) and math.isfinite(value) and value > 0, name, "a finite number > 0",
            value)


class Dissipation:
    """The dissipative terms the native integrator applies between its half drifts, in the order given.

    All are evaluated from the same state (mid-step positions, velocities after the first half kick), summed, and
    applied as one kick. ``Dissipation(node, ...)`` (None entries are dropped); ``dissipation.table_friction`` etc.
    name a node by its first mechanism (None if absent)."""

    def __init__(self, *terms):
        terms = tuple(t for t in terms if t is not None)
        for term in terms:
            require(isinstance(term, DissipationNode), "dissipation", "DissipationNode terms", term)
        names = [t.node for t in terms]
        require(len(set(names)) == len(names), "dissipation", "at most one term of each kind", names)
        self.terms = terms

    def __getattr__(self, name):
        if name.startswith("_") or name == "terms":
            raise AttributeError(name)
        return next((t for t in self.terms if t.mechanisms and t.mechanisms[0] == name), None)

    def __eq__(self, other):
        return isinstance(other, Dissipation) and self.terms == other.terms

    def __bool__(self):
        return bool(self.terms)

    def __repr__(self):
        return f"Dissipation{self.terms!r}"

    def xml(self) -> str:
        return "<Dissipation>" + "".join(t.xml() for t in self.terms) + "</Dissipation>"

    def energies(self, integrator) -> dict:
        """The kernel's energy ledger, J: ``dissipated_<mechanism>`` (cumulative, since the Context was created or
        as restored from a checkpoint) and each stored energy (``tangential_spring``), summed by name."""
        from omm_magnets import units

        if isinstance(integrator, openmm.CustomIntegrator):
            return {}       # the same system on the CustomIntegrator (a comparison): no kernel, no ledger
        size = sum(2 * len(t.mechanisms) for t in self.terms)
        values = integrator_ledger(integrator, size)
        result, k = {}, 0
        for term in self.terms:
            m = len(term.mechanisms)
            for name, dissipated, stored in zip(term.mechanisms, values[k:k + m], values[k + m:k + 2 * m]):
                result[f"dissipated_{name}"] = float(units.energy_from_omm(dissipated))
                if name in term.stores:
                    key = term.stores[name]
                    result[key] = result.get(key, 0.0) + float(units.energy_from_omm(stored))
            k += 2 * m
        return result


def integrator_ledger(integrator, size: int) -> list:
    """The ``size`` ledger values (internal units) of a bound ``MagnetRigidDipoleIntegrator`` (module docstring)."""
    import ctypes

    function = _ledger_function()
    buffer = (ctypes.c_double * max(size, 1))()
    count = function(ctypes.c_void_p(int(integrator.this)), buffer, size)
    if count < 0:
        raise ValueError("integrator: not a MagnetRigidDipoleIntegrator bound to a Context")
    if count != size:
        raise ValueError(f"integrator: the kernel keeps {count} ledger values, the terms name {size}")
    return list(buffer[:size])


_LEDGER = {}


def _ledger_function():
    if "function" not in _LEDGER:
        import ctypes

        library = ctypes.CDLL(load_plugin())
        function = library.ommMagnetsIntegratorLedger
        function.restype = ctypes.c_int
        function.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_double), ctypes.c_int]
        _LEDGER["function"] = function
    return _LEDGER["function"]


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
    spheres = "".join(f'<Sphere index="{int(i)}"/>' for i in clamped)
    attributes = {
        "version": 2, "stepSize": float(timestep), "constraintTolerance": float(constraint_tolerance),
        "integrationForceGroups": _group_mask(groups), "numSpheres": int(n_spheres), "planar": int(bool(planar)),
        "dragRate": float(drag_rate),
        "slowGroups": _group_mask(slow_groups) if slow_groups else 0, "slowInterval": int(slow_interval),
    }
    text = " ".join(f"{key}={quoteattr(repr(value) if isinstance(value, float) else str(value))}"
                    for key, value in attributes.items())
    pairs = "".join(f'<Pair i="{int(i)}" j="{int(j)}" distance="{float(d)!r}"/>' for i, j, d in distance_constraints)
    terms = dissipation.xml() if dissipation else "<Dissipation></Dissipation>"
    return (f'<?xml version="1.0" ?>\n<Integrator type="{INTEGRATOR_TYPE}" {text}>'
            f'<Clamped>{spheres}</Clamped><Constraints>{pairs}</Constraints>{terms}'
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
        The velocity-dependent terms computed in the kernel, one node each (:class:`TableFriction`,
        :class:`ContactDamping`, :class:`GranularContact`); their energy ledger is :meth:`Dissipation.energies`.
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


