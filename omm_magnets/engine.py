"""Turn a :class:`SphereAssembly` and a list of force terms into an OpenMM System and Simulation.

Data flow: ``SphereAssembly`` (SI) + ``[ForceTerm, ...]`` (:mod:`omm_magnets.terms`) + :class:`EngineOptions`
(platform, precision, dipole engine: chosen once, before anything is built) -> :func:`build_system` ->
:class:`MagnetSystem` (an ``openmm.System``, one force group per conservative term) -> :func:`create_simulation`
-> :class:`MagnetSimulation` (an ``openmm.app.Simulation`` that knows its MagnetSystem). Nothing is swapped or
mutated after it is built: asking for another platform builds a new MagnetSystem from the same terms.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import openmm
from openmm import app

from . import units
from .assembly import SphereAssembly
from .errors import InputError, require
from .forces import FIELD_TIME
from .integrators import rigid_dipole_integrator, set_particle_masks
from .native import announce_fallback, native_available
from .precision import check_precision
from .native.integrator import native_rigid_dipole_integrator
from .native.platforms import MAX_THREADS, PlatformChoice, platform_choice
from .terms import COPY_GROUP, DISSIPATION_GROUP, Dipoles, ForceTerm, plan_terms, term_forces
from .validation import one_of

PLATFORMS = ("auto", "Reference", "CPU", "OpenCL", "CUDA")
DIPOLE_ENGINES = ("auto", "native", "custom")
#: Platforms with kernels for the native dipole and contact forces (omm_magnets.native).
NATIVE_PLATFORMS = ("Reference", "CPU")
PRECISIONS = ("single", "mixed", "double")
#: Integrators: the compiled one-call step (omm_magnets.native, Reference and CPU) or the CustomIntegrator (any).
INTEGRATORS = ("auto", "native", "custom")


@dataclass(frozen=True)
class EngineOptions:
    """How a system runs, fixed before it is built.

    Parameters
    ----------
    platform : {"auto", "Reference", "CPU", "OpenCL", "CUDA"}
        ``"auto"`` (default): Reference with the native kernels (they thread themselves on either platform, and the
        CPU platform only adds its fixed cost), CPU with the custom forces (:mod:`omm_magnets.native.platforms`),
        resolved when the system is built and recorded with its reason in ``MagnetSystem.parameters``; GPU
        platforms are used only when named.
    precision : {"single", "mixed", "double"}, optional
        Where the platform offers the choice (CUDA, OpenCL); Reference is double only.
    dipole_engine : {"auto", "native", "custom"}
        Dipole and Hertz contact kernels: ``"custom"`` OpenMM custom forces (every platform); ``"native"`` the
        compiled plugin (:mod:`omm_magnets.native`, Reference and CPU; an error elsewhere or where it cannot be
        built); ``"auto"`` native where both hold, custom otherwise.
    threads : int, optional
        Threads of the native kernels (dipole and contact pairs, on Reference and CPU alike) and of the CPU
        platform; default every core this process may use.
    integrator : {"auto", "native", "custom"}
        ``"native"``: the compiled rigid-dipole step (:mod:`omm_magnets.native.integrator`; Reference and CPU,
        velocity-dependent terms computed in the kernel, no slot particles); ``"custom"``: the
        ``CustomIntegrator`` of :mod:`omm_magnets.integrators` (every platform, the reference the native step is
        tested against); ``"auto"``: native where it runs and carries every dissipative term, custom otherwise.
    """

    platform: str = "auto"
    precision: str | None = None
    dipole_engine: str = "auto"
    threads: int | None = None
    integrator: str = "auto"
    #: Refuse a precision that cannot hold the scene's stated accuracy (omm_magnets.precision); False only to
    #: measure that loss (benchmarks/opencl_precision.py).
    precision_policy: bool = True

    def __post_init__(self):
        one_of("platform", self.platform, PLATFORMS)
        one_of("dipole_engine", self.dipole_engine, DIPOLE_ENGINES)
        one_of("integrator", self.integrator, INTEGRATORS)
        if self.integrator == "native" and self.platform not in NATIVE_PLATFORMS + ("auto",):
            raise InputError(f"integrator: the native integrator runs on {', '.join(NATIVE_PLATFORMS)} only; use "
                             f"integrator='custom' (or 'auto') for {self.platform}")
        if self.precision is not None:
            one_of("precision", self.precision, PRECISIONS)
            if self.platform in ("Reference", "auto") and self.precision != "double":
                raise InputError(f"precision: the {self.platform} platform is double precision only (a precision "
                                 f"is chosen on CUDA and OpenCL)")
        if self.dipole_engine == "native" and self.platform not in NATIVE_PLATFORMS + ("auto",):
            raise InputError(f"platform: the native dipole and contact forces run on {', '.join(NATIVE_PLATFORMS)} "
                             f"only; use dipole_engine='custom' (or 'auto') for {self.platform}")
        require(self.threads is None or (isinstance(self.threads, int) and not isinstance(self.threads, bool)
                                         and 1 <= self.threads <= MAX_THREADS),
                "threads", f"an integer in [1, {MAX_THREADS}] (or None: every core)", self.threads)

    def resolved(self, n_spheres: int) -> "EngineOptions":
        """These options with ``platform="auto"`` replaced by the platform chosen for ``n_spheres`` spheres."""
        if self.platform != "auto":
            return self
        return replace(self, platform=self.platform_choice(n_spheres).platform)

    def platform_choice(self, n_spheres: int) -> PlatformChoice:
        """The platform these options run ``n_spheres`` spheres on, and why (``auto``'s rule, or named)."""
        return platform_choice(self.platform, n_spheres, self.threads,
                               lambda: self.dipole_engine != "custom" and native_available()[0])

    def _native(self, option: str, what: str, carried, plugin=None) -> bool:
        """The one rule of ``dipole_engine`` and ``integrator``: "custom" or a GPU platform never, "native" or an
        error that says why not, "auto" where it runs (``carried``: the names of terms it cannot run; ``plugin``:
        ``native_available()`` where it was asked already, by :func:`~omm_magnets.terms.plan_terms`)."""
        choice = getattr(self, option)
        if choice == "custom" or self.platform not in NATIVE_PLATFORMS:
            return False
        if carried:
            if choice == "native":
                raise InputError(f"{option}: {what} does not carry the term(s) {', '.join(carried)}; "
                                 f"use {option}='custom' (or 'auto')")
            return False
        available, reason = plugin if plugin is not None else native_available()
        if not available and choice == "native":
            raise InputError(f"{option}: {what} {'is' if option == 'integrator' else 'are'} not available here "
                             f"({reason}); use {option}='custom'")
        return available

    def platform_and_properties(self):
        """The OpenMM platform object and its properties; a clear error if it is missing here."""
        available = [openmm.Platform.getPlatform(i).getName() for i in range(openmm.Platform.getNumPlatforms())]
        if self.platform not in available:
            raise InputError(f"platform {self.platform!r} is not available on this machine "
                             f"(available: {', '.join(available)})")
        properties = {}
        if self.precision is not None and self.platform in ("CUDA", "OpenCL"):
            properties["Precision"] = self.precision
        if self.threads and self.platform == "CPU":
            properties["Threads"] = str(self.threads)
        return openmm.Platform.getPlatformByName(self.platform), properties


@dataclass
class MagnetSystem:
    """An ``openmm.System`` of magnetic spheres built from ``terms``, and what is needed to read it."""

    system: openmm.System
    topology: app.Topology
    assembly: SphereAssembly
    terms: tuple
    options: EngineOptions
    native: bool
    force_groups: dict
    clamped: tuple                   # from the assembly and the Clamp terms
    planar: bool                     # from the PlanarMotion term
    drag_rate: float                 # 1/ms (internal), from the Drag terms
    integrator: str                  # "native" (the compiled step) or "custom" (the CustomIntegrator)
    parameters: dict = field(default_factory=dict)
    native_dissipation: object = None    # omm_magnets.native.integrator.Dissipation of the dissipative terms

    @property
    def native_integrator(self) -> bool:
        """Whether the compiled step runs this system (``integrator == "native"``)."""
        return self.integrator == "native"

    @property
    def dissipative(self) -> bool:
        """Whether the System carries slot particles and Rayleigh-function groups (the CustomIntegrator's
        dissipative terms)."""
        return self.system.getNumParticles() > 2 * self.n_spheres

    @property
    def conservative_groups(self) -> tuple:
        return tuple(self.force_groups.values())

    @property
    def dipole_engine(self) -> str | None:
        """The kernels in use: ``"native"`` or ``"custom"`` (None when neither dipoles nor contacts are present)."""
        return self.parameters.get("dipole_engine")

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

    def term(self, name: str) -> ForceTerm | None:
        """The term called ``name``, or None."""
        return next((t for t in self.terms if t.name == name), None)

    def with_options(self, options: EngineOptions) -> MagnetSystem:
        """A new MagnetSystem of the same assembly and terms for other engine options (this one is unchanged)."""
        metadata = {k: v for k, v in self.parameters.items() if k not in _BUILT_KEYS}
        return build_system(self.assembly, self.terms, options, scene=self.parameters.get("scene", "custom"),
                            metadata=metadata)

    def create_integrator(self, dt: float, distance_constraints=(), constraint_tolerance: float = 1e-10,
                          slow_groups=(), slow_interval: int = 1) -> openmm.Integrator:
        """The integrator of this system at time step ``dt`` (s), everything it holds read from the terms.

        The clamps (:attr:`clamped`: the assembly's and the :class:`~omm_magnets.terms.Clamp` terms'), the planar
        lock, the drag, the integration groups and, for the native step, the dissipative terms' kernel settings
        (:attr:`native_dissipation`) all come from :func:`build_system`, so the two integrators run the same
        model. ``distance_constraints`` (``(i, j, d)``, d in mm), ``constraint_tolerance``, ``slow_groups`` and
        ``slow_interval`` are options of the native step only
        (:func:`omm_magnets.native.integrator.native_rigid_dipole_integrator`).
        """
        h = units.time_to_omm(dt)
        if self.native_integrator:
            return native_rigid_dipole_integrator(h, self.n_spheres, self.clamped, self.planar, self.drag_rate,
                                                  self.conservative_groups, self.native_dissipation,
                                                  distance_constraints, constraint_tolerance, slow_groups,
                                                  slow_interval)
        require(not distance_constraints and not slow_groups, "integrator",
                "'native' for distance constraints or multiple time stepping (this system runs the "
                "CustomIntegrator)", self.integrator)
        integrator = rigid_dipole_integrator(h, self.conservative_groups, COPY_GROUP if self.dissipative else None,
                                             DISSIPATION_GROUP if self.dissipative else None, self.drag_rate,
                                             FIELD_TIME if self.time_dependent else None)
        set_particle_masks(integrator, self.n_spheres, self.system.getNumParticles(), self.clamped, self.planar)
        return integrator

    @property
    def time_dependent(self) -> bool:
        """Whether a force depends on the time (a global parameter :data:`~omm_magnets.forces.FIELD_TIME`, which
        both integrators advance: the native step in its kernel, the CustomIntegrator by a step of its own)."""
        return any(force.getGlobalParameterName(k) == FIELD_TIME for force in self.system.getForces()
                   if hasattr(force, "getNumGlobalParameters") for k in range(force.getNumGlobalParameters()))

    def energies(self, context: openmm.Context) -> dict:
        """Physical energies in J: one entry per conservative term, kinetic terms, ``potential`` and ``total``."""
        result = {}
        for name, group in self.force_groups.items():
            state = context.getState(getEnergy=True, groups={group})
            result[name] = units.energy_from_omm(state.getPotentialEnergy().value_in_unit(openmm.unit.kilojoule_per_mole))
        result.update(self.kinetic_energies(context))
        result["potential"] = sum(result[name] for name in self.force_groups)
        result["kinetic"] = result["kinetic_translational"] + result["kinetic_rotational"]
        result["total"] = result["potential"] + result["kinetic"]
        if self.native_integrator and self.native_dissipation:
            # the kernel's ledger: energy dissipated by each mechanism, energy stored by the tangential springs
            result.update(self.native_dissipation.energies(context.getIntegrator()))
        return result

    def kinetic_energies(self, context: openmm.Context) -> dict:
        """``kinetic_translational`` and ``kinetic_rotational`` of the spheres, J, from the velocities alone (no
        force evaluation: what a stop rule asks every frame)."""
        velocities = context.getState(getVelocities=True).getVelocities(asNumpy=True)._value
        n = self.n_spheres
        masses = np.array([self.system.getParticleMass(i)._value for i in range(2 * n)])
        v, w = velocities[:n], velocities[n:2 * n]
        return {"kinetic_translational": float(units.energy_from_omm(0.5 * np.sum(masses[:n, None] * v**2))),
                "kinetic_rotational": float(units.energy_from_omm(0.5 * np.sum(masses[n:2 * n, None] * w**2)))}

    def set_state(self, context: openmm.Context, assembly: SphereAssembly | None = None) -> None:
        """Load positions, dipoles, velocities and angular velocities (SI) into ``context``."""
        assembly = assembly or self.assembly
        centres = units.length_to_omm(assembly.positions)
        positions = [centres, assembly.directions]
        velocities = [assembly.velocities / units.OMM_VELOCITY, assembly.angular_velocities * units.OMM_TIME]
        if self.dissipative:
            positions.append(centres)
            velocities.append(np.zeros_like(centres))
        for i in self.clamped:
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
        return self.assembly.with_state(units.length_from_omm(x[:n]), x[n:2 * n], v[:n] * units.OMM_VELOCITY,
                                        v[n:2 * n] / units.OMM_TIME)


#: Keys of ``MagnetSystem.parameters`` that :func:`build_system` writes itself.
_BUILT_KEYS = ("scene", "n_spheres", "radius", "remanence", "density", "sphere_radii", "sphere_remanences",
               "sphere_densities", "terms", "planar", "clamped", "integrator",
               "dipole_engine", "native_unavailable", "platform", "platform_choice", "threads", "precision")


def _per_sphere_parameters(assembly: SphereAssembly) -> dict:
    """Each sphere's radius, remanence and density (SI lists) where the assembly gives them, for the file."""
    if assembly.uniform:
        return {}
    return {"sphere_radii": assembly.sphere_radii.tolist(), "sphere_remanences": assembly.sphere_remanences.tolist(),
            "sphere_densities": assembly.sphere_densities.tolist()}


def _topology(n, with_slots):
    topology = app.Topology()
    for chain_name, residue_name in (("S", "MAG"), ("O", "ORI")) + ((("X", "SLT"),) if with_slots else ()):
        chain = topology.addChain(chain_name)
        for _ in range(n):
            topology.addAtom(residue_name, None, topology.addResidue(residue_name, chain))
    return topology


def _fallback(plan, requested: EngineOptions, platform: str) -> str | None:
    """Why the plugin is not used where ``"auto"`` would have used it (the one-line notice printed, once per
    process), or None where it is used or was not wanted (``"custom"`` asked, a GPU platform, no native term)."""
    if plan.plugin is None or plan.plugin[0] or platform not in NATIVE_PLATFORMS:
        return None
    instead = [what for wanted, what in ((plan.pair_kernels and requested.dipole_engine == "auto",
                                          "OpenMM custom forces"),
                                         (requested.integrator == "auto" and not plan.uncarried, "the CustomIntegrator"))
               if wanted]
    if not instead:
        return None
    announce_fallback(plan.plugin[1], " and ".join(instead))
    return plan.plugin[1]


def build_system(assembly: SphereAssembly, terms, options: EngineOptions | None = None, scene: str = "custom",
                 metadata: dict | None = None) -> MagnetSystem:
    """The OpenMM system of ``assembly`` with the force ``terms``, for the engine ``options``.

    Conservative terms get their own force group and report their energy by name; dissipative terms are
    evaluated in :data:`~omm_magnets.terms.DISSIPATION_GROUP` with slot particles (see
    :mod:`omm_magnets.integrators`) or as nodes of the native step; motion terms set clamps, the planar lock and
    drag. ``metadata`` is stored in ``parameters`` beside what the build records (the scene's own parameters, for
    the trajectory file).

    Three visits below the engine (docs/architecture.md, "Walking create_simulation"): the plan
    (:func:`~omm_magnets.terms.plan_terms`: terms checked, platform chosen, plugin asked once), one pass over the
    terms (:func:`~omm_magnets.terms.term_forces`: forces, native nodes, motion settings), and later the integrator.
    """
    n = assembly.n_spheres
    requested = options or EngineOptions()
    plan = plan_terms(terms, assembly, requested.platform, requested.dipole_engine, requested.integrator,
                      requested.threads, NATIVE_PLATFORMS)
    options = replace(requested, platform=plan.platform_choice.platform)
    # on GPU platforms: the cheapest precision that keeps the scene's stated accuracy, single refused where it can't
    if options.precision_policy:
        options = replace(options, precision=check_precision(options.platform, options.precision, scene))
    if not assembly.uniform and plan.pair_kernels and options.dipole_engine == "native":
        raise InputError("dipole_engine: the native dipole and contact kernels take spheres of one radius, "
                         "remanence and density; this assembly gives each sphere its own, which the custom forces "
                         "carry: use dipole_engine='custom' (or 'auto')")
    native = (plan.pair_kernels and assembly.uniform
              and options._native("dipole_engine", "the native forces", (), plan.plugin))
    native_step = options._native("integrator", "the native integrator", plan.uncarried, plan.plugin)
    unavailable = _fallback(plan, requested, options.platform)
    built = term_forces(plan, assembly, native, native_step, options.threads)

    system = openmm.System()
    for mass in assembly.masses:
        system.addParticle(units.mass_to_omm(mass))
    for inertia in assembly.moments_of_inertia:
        system.addParticle(units.mass_to_omm(inertia) / units.OMM_LENGTH**2)
    if built.dissipation:
        for _ in range(n):
            system.addParticle(1.0)   # slots are never kicked; any mass > 0 keeps the integrator updating them

    force_groups = {}
    for name, group, term_forces_ in built.conservative:
        for force in term_forces_:
            force.setForceGroup(group)
            system.addForce(force)
        force_groups[name] = group
    for k, force in enumerate(built.dissipation):        # the position copy first, then the Rayleigh functions
        force.setForceGroup(COPY_GROUP if k == 0 else DISSIPATION_GROUP)
        system.addForce(force)

    integrator = "native" if native_step else "custom"
    parameters = {"scene": scene, "n_spheres": n, "radius": assembly.radius, "remanence": assembly.remanence,
                  "density": assembly.density, **_per_sphere_parameters(assembly),
                  "terms": built.parameters, "planar": built.planar,
                  "clamped": list(plan.clamped), **(metadata or {}),
                  "dipole_engine": ("native" if native else "custom") if plan.pair_kernels else None,
                  # only where it fell back: a run that uses the plugin keeps the parameters (and so the checkpoints
                  # that --resume compares them with) of the code before this key
                  **({"native_unavailable": unavailable} if unavailable else {}),
                  "integrator": integrator, "platform": options.platform,
                  "platform_choice": plan.platform_choice.reason, "threads": plan.threads,
                  "precision": options.precision}
    return MagnetSystem(system, _topology(n, bool(built.dissipation)), assembly, plan.terms, options, native,
                        force_groups, plan.clamped, built.planar, built.drag * units.OMM_TIME, integrator,
                        parameters, built.native_dissipation)


class MagnetSimulation(app.Simulation):
    """An ``openmm.app.Simulation`` of a :class:`MagnetSystem` with its integrator, state loaded.

    ``magnet_system`` reads energies and states back; ``dt`` is the time step in s; ``native_options`` go to
    :meth:`MagnetSystem.create_integrator` (the native step's distance constraints and multiple time stepping).
    """

    def __init__(self, magnet_system: MagnetSystem, dt: float, **native_options):
        self.magnet_system = magnet_system
        self.dt = dt
        platform, properties = magnet_system.options.platform_and_properties()
        integrator = magnet_system.create_integrator(dt, **native_options)
        super().__init__(magnet_system.topology, magnet_system.system, integrator, platform, properties)
        if "dt_friction" in self.context.getParameters():
            self.context.setParameter("dt_friction", units.time_to_omm(dt))
        magnet_system.set_state(self.context)

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return self.context.getTime().value_in_unit(openmm.unit.picosecond) * units.OMM_TIME

    def energies(self) -> dict:
        return self.magnet_system.energies(self.context)

    def run_parameters(self) -> dict:
        """What the trajectory file records about this run: the system's parameters and the time step."""
        return {**self.magnet_system.parameters, "dt": self.dt}


def get_platform(name: str = "CPU", precision: str | None = None):
    """The OpenMM platform ``name`` and its properties; a clear error if it is unknown or missing here."""
    return EngineOptions(name, precision, "custom", integrator="custom").platform_and_properties()


def create_simulation(msys: MagnetSystem, dt: float = 1e-5, platform: str | None = None,
                      precision: str | None = None, threads: int | None = None,
                      **native_options) -> MagnetSimulation:
    """A :class:`MagnetSimulation` of ``msys`` at time step ``dt`` (s, > 0).

    ``platform``, ``precision`` and ``threads`` default to the options ``msys`` was built for; other values build
    a new MagnetSystem from the same terms for them (``msys`` itself is never changed). ``native_options``
    (``distance_constraints``, ``constraint_tolerance``, ``slow_groups``, ``slow_interval``) go to
    :meth:`MagnetSystem.create_integrator`.
    """
    require(isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0, "dt", "a time step > 0 (s)", dt)
    if platform == "auto":
        platform = replace(msys.options, platform="auto").resolved(msys.n_spheres).platform
    wanted = replace(msys.options, platform=platform or msys.options.platform,
                     precision=precision if precision is not None else msys.options.precision,
                     threads=threads if threads is not None else msys.options.threads)
    if wanted != msys.options:
        wanted.platform_and_properties()              # an unknown or missing platform fails before the rebuild
        msys = msys.with_options(wanted)
    return MagnetSimulation(msys, dt, **native_options)


def dipole_energy_openmm(positions, directions, platform: str = "Reference") -> float:
    """Dipolar energy of a configuration (centres in units of ``a``) computed by the engine, in ``E0``."""
    assembly = SphereAssembly.from_natural(positions, directions, 1e-3, 1.0)
    msys = build_system(assembly, [Dipoles()], EngineOptions(platform))
    context = openmm.Context(msys.system, openmm.VerletIntegrator(1e-6), msys.options.platform_and_properties()[0])
    msys.set_state(context)
    return msys.energies(context)["dipole"] / assembly.units.energy


__all__ = ["INTEGRATORS", "EngineOptions", "MagnetSystem", "MagnetSimulation", "build_system", "create_simulation",
           "get_platform", "SphereAssembly", "PLATFORMS", "DIPOLE_ENGINES", "NATIVE_PLATFORMS", "PRECISIONS",
           "dipole_energy_openmm", "COPY_GROUP", "DISSIPATION_GROUP"]
