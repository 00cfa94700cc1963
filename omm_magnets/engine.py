"""Turn a :class:`SphereAssembly` into an OpenMM System and Simulation, and read physical energies back.

Data flow: ``SphereAssembly`` (SI) -> :func:`build_magnet_system` -> :class:`MagnetSystem` (an ``openmm.System``
with one force group per physical term) -> :func:`create_simulation` -> ``openmm.app.Simulation``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import openmm
from openmm import app

from . import forces, units
from .assembly import SphereAssembly
from .errors import InputError, require
from .integrators import rigid_dipole_integrator, set_particle_masks
from .restitution import damping_for_restitution

PLATFORMS = ("Reference", "CPU", "OpenCL", "CUDA")
DIPOLE_ENGINES = ("auto", "native", "custom")
#: Platforms with kernels for the native dipole and contact forces (omm_magnets.native).
NATIVE_PLATFORMS = ("Reference", "CPU")
PRECISIONS = ("single", "mixed", "double")

# Force groups. Physical terms report energies; the two auxiliary groups exist only for dissipation.
GROUPS = {"dipole": 0, "contact": 1, "gravity": 2, "field": 3, "table": 4}
COPY_GROUP = 30
DISSIPATION_GROUP = 31


@dataclass
class TableSettings:
    """A horizontal table at ``z = 0``.

    Parameters
    ----------
    friction : float
        Coulomb friction coefficient ``mu`` (>= 0; 0 is a smooth table).
    stiffness : float, optional
        Hertz constant of the sphere-table contact, N / m^1.5 (default ``sqrt(2)`` times the pair constant).
    """

    friction: float = 0.0
    stiffness: float | None = None

    def __post_init__(self):
        require(math.isfinite(self.friction) and self.friction >= 0, "table.friction", ">= 0", self.friction)
        require(self.stiffness is None or self.stiffness > 0, "table.stiffness", "> 0 (N/m^1.5)", self.stiffness)


@dataclass
class MagnetSystem:
    """An ``openmm.System`` of magnetic spheres and what is needed to read it (see :mod:`omm_magnets.forces`)."""

    system: openmm.System
    topology: app.Topology
    assembly: SphereAssembly
    force_groups: dict
    conservative_groups: tuple
    dissipative: bool
    planar: bool
    drag_rate: float
    parameters: dict = field(default_factory=dict)
    dipole_engine: str = "custom"

    @property
    def n_spheres(self) -> int:
        return self.assembly.n_spheres

    @property
    def units(self) -> units.SphereUnits:
        return self.assembly.units

    @property
    def centre_indices(self) -> np.ndarray:
        return np.arange(self.n_spheres)

    @property
    def orientation_indices(self) -> np.ndarray:
        return np.arange(self.n_spheres, 2 * self.n_spheres)

    def energies(self, context: openmm.Context) -> dict:
        """Physical energies in J: one entry per force group, kinetic terms, ``potential`` and ``total``."""
        result = {}
        for name, group in self.force_groups.items():
            state = context.getState(getEnergy=True, groups={group})
            result[name] = units.energy_from_omm(state.getPotentialEnergy().value_in_unit(openmm.unit.kilojoule_per_mole))
        velocities = context.getState(getVelocities=True).getVelocities(asNumpy=True)._value
        masses = np.array([self.system.getParticleMass(i)._value for i in range(2 * self.n_spheres)])
        v, w = velocities[: self.n_spheres], velocities[self.n_spheres: 2 * self.n_spheres]
        n = self.n_spheres
        result["kinetic_translational"] = float(units.energy_from_omm(0.5 * np.sum(masses[:n, None] * v**2)))
        result["kinetic_rotational"] = float(units.energy_from_omm(0.5 * np.sum(masses[n:2 * n, None] * w**2)))
        result["potential"] = sum(result[name] for name in self.force_groups)
        result["kinetic"] = result["kinetic_translational"] + result["kinetic_rotational"]
        result["total"] = result["potential"] + result["kinetic"]
        return result

    def set_state(self, context: openmm.Context, assembly: SphereAssembly | None = None) -> None:
        """Load positions, dipoles, velocities and angular velocities (SI) into ``context``."""
        assembly = assembly or self.assembly
        centres = units.length_to_omm(assembly.positions)
        positions = [centres, assembly.directions]
        velocities = [assembly.velocities / units.OMM_VELOCITY, assembly.angular_velocities * units.OMM_TIME]
        if self.system.getNumParticles() > 2 * self.n_spheres:
            positions.append(centres)
            velocities.append(np.zeros_like(centres))
        for i in assembly.clamped:
            velocities[0][i] = 0.0
            velocities[1][i] = 0.0
        context.setPositions(np.concatenate(positions))
        context.setVelocities(np.concatenate(velocities))

    def read_state(self, context: openmm.Context) -> SphereAssembly:
        """The current state of ``context`` as a new :class:`SphereAssembly` (SI)."""
        state = context.getState(getPositions=True, getVelocities=True)
        x = state.getPositions(asNumpy=True)._value
        v = state.getVelocities(asNumpy=True)._value
        n = self.n_spheres
        asm = self.assembly
        return _unchecked_assembly(
            asm, units.length_from_omm(x[:n]), x[n:2 * n], v[:n] * units.OMM_VELOCITY, v[n:2 * n] / units.OMM_TIME)


def _unchecked_assembly(template, positions, directions, velocities, angular_velocities):
    """A copy of ``template`` with a new state, skipping the overlap check (spheres in contact overlap slightly)."""
    new = object.__new__(SphereAssembly)
    new.__dict__.update(template.__dict__)
    new.positions, new.directions = np.array(positions), np.array(directions)
    new.velocities, new.angular_velocities = np.array(velocities), np.array(angular_velocities)
    return new


def _topology(n, with_slots):
    topology = app.Topology()
    for chain_name, residue_name in (("S", "MAG"), ("O", "ORI")) + ((("X", "SLT"),) if with_slots else ()):
        chain = topology.addChain(chain_name)
        for _ in range(n):
            topology.addAtom(residue_name, None, topology.addResidue(residue_name, chain))
    return topology


def build_magnet_system(assembly: SphereAssembly, dipoles: bool = True, contact: str | None = "hertz",
                        contact_stiffness: float | None = None, contact_offset: float = 0.0,
                        gravity: float | None = None, field: tuple | None = None,
                        table: TableSettings | dict | None = None, restitution: float | None = None,
                        drag: float | None = None, planar: bool = False, scene: str = "custom",
                        dipole_engine: str = "auto", extra_parameters: dict | None = None) -> MagnetSystem:
    """Build the OpenMM system of ``assembly`` with the terms a scene asks for.

    Parameters
    ----------
    dipoles : bool
        All-pairs point-dipole interaction (no cutoff).
    contact : {"hertz", None}
        Sphere-sphere contact law.
    contact_stiffness : float, optional
        Hertz constant ``k`` in ``F = k delta^1.5``, N / m^1.5 (> 0; default: NdFeB, :func:`units.hertz_stiffness`).
    contact_offset : float
        Contact distance beyond ``2a``, m (>= 0).
    gravity : float, optional
        Gravitational acceleration along -z, m / s^2 (>= 0).
    field : (3,) sequence, optional
        Uniform external field, T.
    table : TableSettings or dict, optional
        A table at z = 0 with optional Coulomb friction at the contact point.
    restitution : float, optional
        Coefficient of restitution of sphere-sphere contacts, in (0, 1] (needs ``contact``).
    drag : float, optional
        Global viscous damping rate, 1/s (>= 0), for relaxation runs.
    planar : bool
        Lock the motion to the xy plane.
    dipole_engine : {"auto", "native", "custom"}
        Engine of the dipole and the Hertz contact forces. ``"custom"``: a ``CustomCompoundBondForce`` and a
        ``CustomBondForce`` over all pairs (any platform). ``"native"``: the compiled :mod:`omm_magnets.native`
        forces (CPU and Reference platforms; all-pairs dipoles 10-30x faster, contacts by cell list; equal to the
        custom forces to 1e-12). ``"auto"``: native where the plugin builds, and swapped for the custom forces by
        :func:`create_simulation` on a GPU platform. ``parameters["dipole_engine"]`` records the one used (None
        when the system has neither term).
    """
    n, a = assembly.n_spheres, assembly.radius
    sphere = assembly.units
    k_si = units.hertz_stiffness(a) if contact_stiffness is None else contact_stiffness
    require(math.isfinite(k_si) and k_si > 0, "contact_stiffness", "a finite Hertz constant > 0 (N/m^1.5)", k_si)
    require(contact in ("hertz", None), "contact", "'hertz' or None", contact)
    require(contact_offset >= 0, "contact_offset", ">= 0 (m)", contact_offset)
    require(gravity is None or (math.isfinite(gravity) and gravity >= 0), "gravity", ">= 0 (m/s^2)", gravity)
    require(drag is None or (math.isfinite(drag) and drag >= 0), "drag", ">= 0 (1/s)", drag)
    require(dipole_engine in DIPOLE_ENGINES, "dipole_engine", f"one of {', '.join(DIPOLE_ENGINES)}", dipole_engine)
    if restitution is not None:
        require(contact is not None, "restitution", "used only with a contact law (contact='hertz')", restitution)
        require(0 < restitution <= 1, "restitution", "in (0, 1]", restitution)
    if isinstance(table, dict):
        table = TableSettings(**table)
    k = units.hertz_stiffness_to_omm(k_si)
    diameter, offset = units.length_to_omm(2 * a), units.length_to_omm(contact_offset)
    mass = units.mass_to_omm(sphere.mass)
    inertia = units.mass_to_omm(sphere.moment_of_inertia) / units.OMM_LENGTH**2
    friction = table is not None and table.friction > 0
    damping = restitution is not None and restitution < 1
    dissipative = friction or damping

    system = openmm.System()
    for _ in range(n):
        system.addParticle(mass)
    for _ in range(n):
        system.addParticle(inertia)
    if dissipative:
        for _ in range(n):
            system.addParticle(1.0)   # slots are never kicked; any mass > 0 keeps the integrator updating them

    terms = {}
    native = bool(dipoles or contact) and _native_engine(dipole_engine)
    engine_used = "native" if native else "custom"
    if dipoles:
        terms["dipole"] = _dipole_term(n, sphere, native)
    if contact:
        terms["contact"] = _contact_term(n, diameter, k, assembly.clamped, offset, native)
    if gravity:
        terms["gravity"] = forces.gravity_force(n, mass * units.acceleration_to_omm(gravity), assembly.clamped)
    if field is not None:
        field = np.asarray(field, float)
        require(field.shape == (3,) and np.all(np.isfinite(field)), "field", "a finite 3-vector (T)", field)
        moment_field = units.energy_to_omm(sphere.dipole_moment * field)
        terms["field"] = forces.field_force(n, moment_field)
    if table is not None:
        k_table = units.hertz_stiffness_to_omm(table.stiffness if table.stiffness else math.sqrt(2) * k_si)
        terms["table"] = forces.table_force(n, units.length_to_omm(a), k_table, assembly.clamped)
    force_groups = {}
    for name, force in terms.items():
        force.setForceGroup(GROUPS[name])
        system.addForce(force)
        force_groups[name] = GROUPS[name]

    if dissipative:
        dissipation = [forces.position_copy_force(n)]
        if friction:
            dissipation.append(forces.table_friction_dissipation(
                n, units.length_to_omm(a), k_table, table.friction, mass, assembly.clamped))
        if damping:
            coefficient = damping_for_restitution(restitution) * math.sqrt(0.5 * mass * k)   # reduced mass m/2
            dissipation.append(forces.contact_damping_dissipation(n, diameter, coefficient, assembly.clamped, offset))
        for force in dissipation:
            force.setForceGroup(COPY_GROUP if force is dissipation[0] else DISSIPATION_GROUP)
            system.addForce(force)

    parameters = {
        "scene": scene, "n_spheres": n, "radius": a, "remanence": assembly.remanence, "density": assembly.density,
        "dipoles": dipoles, "contact": contact, "contact_stiffness": k_si, "contact_offset": contact_offset,
        "gravity": gravity, "field": None if field is None else list(map(float, field)),
        "table": None if table is None else vars(table), "restitution": restitution, "drag": drag,
        "planar": planar, "clamped": list(assembly.clamped),
    }
    parameters.update(extra_parameters or {})
    parameters["dipole_engine"] = engine_used if dipoles or contact else None
    return MagnetSystem(system, _topology(n, dissipative), assembly, force_groups, tuple(force_groups.values()),
                        dissipative, planar, 0.0 if drag is None else drag * units.OMM_TIME, parameters,
                        engine_used if dipole_engine != "auto" or engine_used == "custom" else "auto-native")


def _native_engine(dipole_engine):
    """Whether to build the native forces: on "native" (an error if the plugin is unavailable), or "auto" if it builds."""
    if dipole_engine == "custom":
        return False
    from .native import native_available
    available, reason = native_available()
    if not available and dipole_engine == "native":
        raise InputError(f"dipole_engine: the native forces are not available here ({reason}); "
                         f"use dipole_engine='custom'")
    return available


def _dipole_term(n, sphere, native):
    """The all-pairs dipole force, native or custom (same energy), prefactor ``mu0 |m|^2 / 4 pi`` in mJ mm^3."""
    prefactor = units.energy_to_omm(sphere.dipole_prefactor) / units.OMM_LENGTH**3
    if native:
        from .native import native_dipole_force
        return native_dipole_force(n, prefactor)
    return forces.dipole_force(n, prefactor)


def _contact_term(n, diameter, stiffness, clamped, offset, native):
    """The Hertz contact force, native (cell list) or custom (all pairs), same energy; internal units."""
    if native:
        from .native import native_contact_force
        return native_contact_force(n, diameter, stiffness, clamped, offset)
    return forces.hertz_contact_force(n, diameter, stiffness, clamped, offset)


def _use_custom_forces(msys: MagnetSystem) -> None:
    """Swap the native dipole and contact forces for their custom equivalents (platforms without native kernels)."""
    system, n, a = msys.system, msys.n_spheres, msys.assembly.radius
    custom = {"dipole": lambda: _dipole_term(n, msys.units, native=False),
              "contact": lambda: _contact_term(
                  n, units.length_to_omm(2 * a), units.hertz_stiffness_to_omm(msys.parameters["contact_stiffness"]),
                  msys.assembly.clamped, units.length_to_omm(msys.parameters["contact_offset"]), native=False)}
    for index in reversed(range(system.getNumForces())):
        force = system.getForce(index)
        if type(force) is openmm.Force and force.getName() in custom:   # a plugin force: Python sees the base class
            replacement = custom[force.getName()]()
            replacement.setForceGroup(force.getForceGroup())
            system.removeForce(index)
            system.addForce(replacement)
    msys.dipole_engine = "custom"
    msys.parameters["dipole_engine"] = "custom"


def get_platform(name: str = "CPU", precision: str | None = None):
    """The OpenMM platform ``name`` and its properties; a clear error if it is unknown or missing here."""
    require(name in PLATFORMS, "platform", f"one of {', '.join(PLATFORMS)}", name)
    available = [openmm.Platform.getPlatform(i).getName() for i in range(openmm.Platform.getNumPlatforms())]
    if name not in available:
        raise InputError(f"platform {name!r} is not available on this machine (available: {', '.join(available)})")
    platform = openmm.Platform.getPlatformByName(name)
    properties = {}
    if precision is not None:
        require(precision in PRECISIONS, "precision", f"one of {', '.join(PRECISIONS)}", precision)
        if name in ("CUDA", "OpenCL"):
            properties["Precision"] = precision
        elif precision != "double" and name == "Reference":
            raise InputError("precision: the Reference platform is double precision only")
    return platform, properties


def create_simulation(msys: MagnetSystem, dt: float = 1e-5, platform: str = "CPU",
                      precision: str | None = None, threads: int | None = None) -> app.Simulation:
    """An ``openmm.app.Simulation`` of ``msys`` with the rigid-dipole integrator, state loaded.

    Parameters
    ----------
    dt : float
        Time step, s (> 0).
    platform : {"Reference", "CPU", "OpenCL", "CUDA"}
    precision : {"single", "mixed", "double"}, optional
        Where the platform has the choice (CUDA, OpenCL).
    """
    require(math.isfinite(dt) and dt > 0, "dt", "a time step > 0 (s)", dt)
    omm_platform, properties = get_platform(platform, precision)
    if platform not in NATIVE_PLATFORMS:
        if msys.dipole_engine == "native":
            raise InputError(f"platform: the native dipole and contact forces run on {', '.join(NATIVE_PLATFORMS)} "
                             f"only; build the system with dipole_engine='custom' (or 'auto') for {platform}")
        if msys.dipole_engine == "auto-native":
            _use_custom_forces(msys)
    if threads and platform == "CPU":
        properties["Threads"] = str(threads)
    integrator = rigid_dipole_integrator(
        units.time_to_omm(dt), msys.conservative_groups,
        COPY_GROUP if msys.dissipative else None, DISSIPATION_GROUP if msys.dissipative else None,
        msys.drag_rate)
    simulation = app.Simulation(msys.topology, msys.system, integrator, omm_platform, properties)
    set_particle_masks(integrator, msys.n_spheres, msys.system.getNumParticles(), msys.assembly.clamped,
                       msys.planar)
    if "dt_friction" in simulation.context.getParameters():
        simulation.context.setParameter("dt_friction", units.time_to_omm(dt))
    msys.set_state(simulation.context)
    simulation.magnet_system = msys
    msys.parameters.update({"dt": dt, "platform": platform, "precision": precision})
    return simulation


def dipole_energy_openmm(positions, directions, platform: str = "Reference") -> float:
    """Dipolar energy of a configuration (centres in units of ``a``) computed by the engine, in ``E0``."""
    radius, remanence = 1e-3, 1.0
    assembly = SphereAssembly.from_natural(positions, directions, radius, remanence)
    msys = build_magnet_system(assembly, dipoles=True, contact=None)
    context = openmm.Context(msys.system, openmm.VerletIntegrator(1e-6), get_platform(platform)[0])
    msys.set_state(context)
    return msys.energies(context)["dipole"] / assembly.units.energy
