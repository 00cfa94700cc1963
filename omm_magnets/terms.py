r"""Force terms: each physical interaction of a scene as one object, HOOMD ``integrator.forces`` style.

A scene's system is a list of terms. Each term

* declares the OpenMM force(s) it adds, for the engine variant chosen before the System is built
  (``TermContext.native``: the compiled kernels of :mod:`omm_magnets.native`, or the custom forces that run on
  every platform);
* has a force group: a *conservative* term gets its own group, named by :attr:`ForceTerm.name`, whose energy is
  reported under that name; a *dissipative* term is a Rayleigh dissipation function evaluated in the shared
  :data:`DISSIPATION_GROUP` (see :mod:`omm_magnets.integrators`); a *motion* term adds no force and sets what the
  integrator holds fixed or damps (clamps, the planar lock, drag);
* reports its parameters for the trajectory file (:meth:`ForceTerm.parameters`).

Adding an interaction is adding a subclass here (or in a module of its own) with a unique ``name`` and ``group``:
the engine needs no edit. Every value is SI; conversion to OpenMM's internal units (mm, ms, g) happens in
:meth:`ForceTerm.forces` through :mod:`omm_magnets.units`.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, fields
from typing import Callable, ClassVar

import numpy as np
import openmm

from . import forces, units
from .assembly import SphereAssembly
from .errors import require
from .jsontypes import plain
from .native import integrator as native_integrator
from .native import native_available, native_contact_force, native_dipole_force
from .native.platforms import PlatformChoice, available_cores, platform_choice
from .restitution import damping_for_restitution
from .validation import finite_vector, non_negative, positive, unit_interval

#: Group of the position-copy force and of every Rayleigh dissipation function (they never drive the motion).
COPY_GROUP = 30
DISSIPATION_GROUP = 31


@dataclass(frozen=True)
class TermContext:
    """What a term needs to build its forces: the assembly (SI), the engine variant, the clamped spheres, and the
    threads of the native kernels (None: every core)."""

    assembly: SphereAssembly
    native: bool
    clamped: tuple
    threads: int | None = None
    #: Read from the assembly once: spheres, radius (m), sphere mass (g), diameter (mm) of the reference sphere.
    n: int = field(init=False)
    radius: float = field(init=False)
    mass_omm: float = field(init=False)
    diameter_omm: float = field(init=False)
    #: Spheres of their own sizes (None where the assembly is uniform): radii (mm) and masses (g) of each, and the
    #: ratios of each sphere's mass and dipole moment to the reference sphere's.
    radii_omm: tuple | None = field(init=False)
    masses_omm: tuple | None = field(init=False)
    mass_scales: tuple | None = field(init=False)
    moment_scales: tuple | None = field(init=False)

    def __post_init__(self):
        spheres = self.assembly
        derived = {"n": spheres.n_spheres, "radius": spheres.radius, "mass_omm": units.mass_to_omm(spheres.units.mass),
                   "diameter_omm": units.length_to_omm(2 * spheres.radius), "radii_omm": None, "masses_omm": None,
                   "mass_scales": None, "moment_scales": None}
        if not spheres.uniform:
            reference = spheres.units
            derived.update(radii_omm=tuple(units.length_to_omm(spheres.sphere_radii).tolist()),
                           masses_omm=tuple(units.mass_to_omm(spheres.masses).tolist()),
                           mass_scales=tuple((spheres.masses / reference.mass).tolist()),
                           moment_scales=tuple((spheres.dipole_moments / reference.dipole_moment).tolist()))
        for name, value in derived.items():
            object.__setattr__(self, name, value)

    @property
    def uniform(self) -> bool:
        """Whether every sphere is the reference sphere (the identical-sphere forces and kernels apply)."""
        return self.radii_omm is None


@dataclass(frozen=True)
class ForceSpecification:
    """One OpenMM force of a term, resolved to internal units once: the arguments that both of its builders take.

    ``custom`` builds the custom force of :mod:`omm_magnets.forces` (every platform), ``native`` the compiled
    kernel of :mod:`omm_magnets.native` (Reference and CPU), or None where there is only the custom force; both
    take ``arguments``, so the two variants of a term cannot drift apart.
    """

    custom: Callable
    arguments: tuple
    native: Callable | None = None

    def build(self, native: bool) -> openmm.Force:
        return (self.native if native and self.native is not None else self.custom)(*self.arguments)


class ForceTerm:
    """Base class of every term. Subclasses are frozen dataclasses of SI parameters.

    A conservative term states its forces once, as :meth:`specifications` (internal units, every guard and default
    resolved there); :meth:`forces` builds them for the engine variant of the context.
    """

    #: Energy name in the file and in :meth:`MagnetSystem.energies`; also the name of the OpenMM force.
    name: ClassVar[str] = ""
    #: Force group of a conservative term (unique per term class); dissipative terms use ``DISSIPATION_GROUP``.
    group: ClassVar[int | None] = None
    kind: ClassVar[str] = "conservative"     # "conservative", "dissipative" or "motion"
    #: A dissipative term that the native integrator computes in its kernel overrides this with a method
    #: ``native_dissipation(context) -> [node, ...]``: its ``native.integrator.DissipationNode`` specification(s),
    #: each one node of the integrator's XML and one C++ term with its own kick.
    native_dissipation: ClassVar = None

    def native_carries(self, assembly) -> bool:
        """Whether the native step's node of this dissipative term runs ``assembly`` (the kernels that take one
        sphere size say no to spheres of their own sizes)."""
        return self.native_dissipation is not None

    def specifications(self, context: TermContext) -> list:
        """The :class:`ForceSpecification` of each OpenMM force of this term (none for a motion term)."""
        return []

    def forces(self, context: TermContext) -> list:
        """The OpenMM forces of this term (internal units), groups not yet set: :meth:`specifications` built for
        ``context.native``."""
        return [specification.build(context.native) for specification in self.specifications(context)]

    def parameters(self) -> dict:
        """The term's parameters (SI) as written to the trajectory file."""
        return {"term": self.name, **{f.name: plain(getattr(self, f.name)) for f in fields(self)}}

    # motion terms override these
    def clamped_spheres(self) -> tuple:
        return ()

    def drag_rate(self) -> float:
        return 0.0

    def planar(self) -> bool:
        return False


def default_pair_stiffness(radius: float) -> float:
    """Hertz constant of two NdFeB spheres of ``radius`` (N/m^1.5): :func:`omm_magnets.units.hertz_stiffness`."""
    return units.hertz_stiffness(radius)


def default_table_stiffness(radius: float, pair_stiffness: float | None = None) -> float:
    """Sphere on a flat of the same material: ``sqrt(2)`` times the pair constant (N/m^1.5)."""
    return math.sqrt(2) * (pair_stiffness if pair_stiffness is not None else default_pair_stiffness(radius))


class HertzStiffness:
    """A term with a Hertz constant ``stiffness`` (N/m^1.5, > 0) or None for the material's default: the check
    and the default written once, for every term of a Hertz law (call :meth:`_check_stiffness` in
    ``__post_init__``)."""

    #: The parameter's name in error messages.
    stiffness_parameter: ClassVar[str] = "contact_stiffness"
    #: The default for a sphere of radius a: ``default_stiffness(a)``, N/m^1.5.
    default_stiffness: ClassVar[Callable] = staticmethod(default_pair_stiffness)

    def _check_stiffness(self) -> None:
        if self.stiffness is not None:
            positive(self.stiffness_parameter, self.stiffness, "N/m^1.5")

    def stiffness_for(self, radius: float) -> float:
        """``stiffness``, or the default for spheres of ``radius`` (m), N/m^1.5."""
        return self.stiffness if self.stiffness is not None else self.default_stiffness(radius)

    def stiffness_omm(self, context: TermContext) -> float:
        """:meth:`stiffness_for` the context's spheres, internal units (N/mm^1.5)."""
        return units.hertz_stiffness_to_omm(self.stiffness_for(context.radius))


@dataclass(frozen=True)
class Dipoles(ForceTerm):
    r"""All-pairs point dipoles, no cutoff: ``U = (mu0/4pi) sum_{i<j} [m_i.m_j/r^3 - 3(m_i.r)(m_j.r)/r^5]``."""

    name: ClassVar[str] = "dipole"
    group: ClassVar[int] = 0

    def specifications(self, context):
        prefactor = units.energy_to_omm(context.assembly.units.dipole_prefactor) / units.OMM_LENGTH**3
        if not context.uniform:       # k_ij = k s_i s_j: the custom force (the native kernel takes one moment)
            return [ForceSpecification(forces.dipole_force, (context.n, prefactor, context.moment_scales))]
        native = functools.partial(native_dipole_force, threads=context.threads)
        return [ForceSpecification(forces.dipole_force, (context.n, prefactor), native)]

    def parameters(self):
        return {"term": self.name}


@dataclass(frozen=True)
class HertzContact(HertzStiffness, ForceTerm):
    r"""Hertz contact between every pair of spheres: ``F = k delta^{3/2}``, ``delta = max(0, 2a + offset - r)``.

    Spheres of their own radii: ``delta = a_i + a_j + offset - r`` and ``k_ij = k sqrt(R*_ij / (a/2))``,
    ``R*_ij = a_i a_j / (a_i + a_j)`` (the Hertz law's effective radius; ``k`` is the reference pair's).

    Parameters
    ----------
    stiffness : float, optional
        ``k``, N/m^1.5 (> 0; default NdFeB, :func:`omm_magnets.units.hertz_stiffness`).
    offset : float
        Contact distance beyond ``2a``, m (>= 0): a loaded contact then rests at exactly ``2a``.
    """

    stiffness: float | None = None
    offset: float = 0.0
    name: ClassVar[str] = "contact"
    group: ClassVar[int] = 1

    def __post_init__(self):
        self._check_stiffness()
        non_negative("contact_offset", self.offset, "m")

    def specifications(self, context):
        arguments = (context.n, context.diameter_omm, self.stiffness_omm(context), context.clamped,
                     units.length_to_omm(self.offset))
        if not context.uniform:       # each pair its own contact distance and constant: the custom force
            return [ForceSpecification(forces.hertz_contact_force, arguments + (context.radii_omm,))]
        return [ForceSpecification(forces.hertz_contact_force, arguments,
                                  functools.partial(native_contact_force, threads=context.threads))]


@dataclass(frozen=True)
class Gravity(ForceTerm):
    """Uniform gravity along -z on every free centre: ``U = m g z``. ``acceleration`` in m/s^2 (>= 0)."""

    acceleration: float = units.DEFAULT_GRAVITY
    name: ClassVar[str] = "gravity"
    group: ClassVar[int] = 2

    def __post_init__(self):
        non_negative("gravity", self.acceleration, "m/s^2")

    def specifications(self, context):
        weight = context.mass_omm * units.acceleration_to_omm(self.acceleration)
        extra = () if context.uniform else (context.mass_scales,)
        return [ForceSpecification(forces.gravity_force, (context.n, weight, context.clamped) + extra)]


@dataclass(frozen=True)
class UniformField(ForceTerm):
    """Uniform external field ``B`` (T, a 3-vector): ``U = -m . B`` on every dipole."""

    field: tuple = (0.0, 0.0, 0.0)
    name: ClassVar[str] = "field"
    group: ClassVar[int] = 3

    def __post_init__(self):
        object.__setattr__(self, "field", tuple(float(b) for b in finite_vector("field", self.field, 3, "T")))

    def specifications(self, context):
        moment_field = units.energy_to_omm(context.assembly.units.dipole_moment * np.asarray(self.field))
        extra = () if context.uniform else (context.moment_scales,)
        return [ForceSpecification(forces.field_force, (context.n, moment_field) + extra)]


def _field_basis(axis) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal ``e1, e2`` with ``e1 x e2 = axis / |axis|``: the field points along ``e1`` at ``t = 0`` and turns
    right-handed about the axis; ``e1`` is whichever of x, y, z is least parallel to the axis, projected onto the
    plane of rotation (the axis z: ``e1 = x``, ``e2 = y``)."""
    n = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    helper = np.eye(3)[int(np.argmin(np.abs(n)))]
    first = helper - (helper @ n) * n
    first /= np.linalg.norm(first)
    return first, np.cross(n, first)


@dataclass(frozen=True)
class RotatingField(UniformField):
    r"""A uniform field of strength ``amplitude`` (T) turning at ``frequency`` (Hz) about ``axis``:
    ``B(t) = B (cos(2 pi f t) e1 + sin(2 pi f t) e2)``, ``U = -m . B(t)`` on every dipole (:func:`_field_basis`:
    ``e1 x e2 = axis``). A time-dependent term: the energy it reports is ``-m . B(t)`` at the frame's time, and the
    total energy changes by the field's work. ``field`` is ``B e1``, the field at ``t = 0``."""

    amplitude: float = 0.0
    frequency: float = 0.0
    axis: tuple = (0.0, 0.0, 1.0)

    def __post_init__(self):
        non_negative("field_rotating.amplitude", self.amplitude, "T")
        non_negative("field_rotating.frequency", self.frequency, "Hz")
        axis = finite_vector("field_rotating.axis", self.axis, 3)
        require(np.linalg.norm(axis) > 0, "field_rotating.axis", "a non-zero vector", tuple(axis))
        object.__setattr__(self, "axis", tuple(float(a) for a in axis))
        object.__setattr__(self, "field", tuple(float(b) for b in self.amplitude * _field_basis(axis)[0]))

    def specifications(self, context):
        moment = units.energy_to_omm(context.assembly.units.dipole_moment * self.amplitude)
        first, second = _field_basis(self.axis)
        omega = 2.0 * math.pi * self.frequency * units.OMM_TIME            # rad / ms
        return [ForceSpecification(forces.rotating_field_force,
                                   (context.n, moment, omega, tuple(first), tuple(second), context.moment_scales))]

    def field_at(self, time: float) -> np.ndarray:
        """``B(t)``, T, at ``time`` (s)."""
        first, second = _field_basis(self.axis)
        phase = 2.0 * math.pi * self.frequency * time
        return self.amplitude * (math.cos(phase) * first + math.sin(phase) * second)


@dataclass(frozen=True)
class TabulatedField(UniformField):
    r"""A uniform field read from samples ``fields`` (``(k, 3)``, T) at evenly spaced ``times`` (s, ``k >= 2``,
    increasing): each component is the natural cubic spline through them (OpenMM's ``Continuous1DFunction``),
    ``U = -m . B(t)``; outside ``[times[0], times[-1]]`` there is no field, so a run must lie inside
    (``runs/spheres.py`` checks). ``field`` is the sample of largest ``|B|``."""

    times: tuple = ()
    fields: tuple = ()
    #: Relative tolerance of "evenly spaced": the CSV's decimal digits.
    SPACING_TOLERANCE: ClassVar[float] = 1e-6

    def __post_init__(self):
        times = np.asarray(self.times, dtype=float)
        values = np.asarray(self.fields, dtype=float)
        require(times.ndim == 1 and times.size >= 2 and np.all(np.isfinite(times)), "field_csv.t",
                "at least two finite sample times (s)", times.size)
        require(values.shape == (times.size, 3) and np.all(np.isfinite(values)), "field_csv.B",
                f"one finite (Bx, By, Bz) row, T, per sample time ({times.size})", values.shape)
        steps = np.diff(times)
        require(np.all(steps > 0) and np.ptp(steps) <= self.SPACING_TOLERANCE * steps.mean(), "field_csv.t",
                "evenly spaced increasing times (the spline's grid)", f"steps from {steps.min():g} to {steps.max():g}")
        object.__setattr__(self, "times", tuple(float(t) for t in times))
        object.__setattr__(self, "fields", tuple(tuple(float(b) for b in row) for row in values))
        object.__setattr__(self, "field", tuple(float(b) for b in values[int(np.argmax(np.linalg.norm(values, axis=1)))]))

    def specifications(self, context):
        moment = units.energy_to_omm(context.assembly.units.dipole_moment)
        start, end = (units.time_to_omm(t) for t in (self.times[0], self.times[-1]))
        return [ForceSpecification(forces.tabulated_field_force,
                                   (context.n, start, end, moment * np.asarray(self.fields), context.moment_scales))]


@dataclass(frozen=True)
class Table(HertzStiffness, ForceTerm):
    """A table at ``z = 0``: Hertz contact ``U = (2/5) k_t max(0, a - z)^{5/2}`` of each free sphere.

    ``stiffness`` is ``k_t`` in N/m^1.5 (default ``sqrt(2)`` times the NdFeB pair constant).
    """

    stiffness: float | None = None
    name: ClassVar[str] = "table"
    group: ClassVar[int] = 4
    stiffness_parameter: ClassVar[str] = "table.stiffness"
    default_stiffness: ClassVar[Callable] = staticmethod(default_table_stiffness)

    def __post_init__(self):
        self._check_stiffness()

    def specifications(self, context):
        arguments = (context.n, units.length_to_omm(context.radius), self.stiffness_omm(context), context.clamped)
        extra = () if context.uniform else (context.radii_omm,)
        return [ForceSpecification(forces.table_force, arguments + extra)]


@dataclass(frozen=True)
class Walls(HertzStiffness, ForceTerm):
    """Planes the spheres rest against: Hertz contact ``U = (2/5) k_w max(0, a - d)^{5/2}`` of each free sphere,
    ``d = (x - p) . n`` its distance from the plane through ``p`` (m) of unit normal ``n`` (towards the spheres).

    ``planes`` is a tuple of ``(px, py, pz, nx, ny, nz)`` (the normal is normalised here); ``stiffness`` ``k_w``
    (N/m^1.5) as the :class:`Table`'s (default ``sqrt(2)`` times the NdFeB pair constant; spheres of their own
    radii ``k_w sqrt(a_i / a)``). Their friction is the granular law's (:class:`~omm_magnets.granular.GranularContact`
    ``walls``)."""

    planes: tuple = ()
    stiffness: float | None = None
    name: ClassVar[str] = "wall"
    group: ClassVar[int] = 5
    stiffness_parameter: ClassVar[str] = "wall.stiffness"
    default_stiffness: ClassVar[Callable] = staticmethod(default_table_stiffness)

    def __post_init__(self):
        self._check_stiffness()
        planes = []
        for plane in self.planes:
            values = finite_vector("wall", plane, 6, "m")
            normal = values[3:]
            require(np.linalg.norm(normal) > 0, "wall", "a plane with a non-zero normal (NX, NY, NZ)", tuple(plane))
            planes.append(tuple(float(v) for v in (*values[:3], *(normal / np.linalg.norm(normal)))))
        require(len(planes) >= 1, "wall", "at least one plane", planes)
        object.__setattr__(self, "planes", tuple(planes))

    def specifications(self, context):
        radius = units.length_to_omm(context.radius)
        return [ForceSpecification(forces.wall_force, (context.n, tuple(units.length_to_omm(np.array(plane[:3]))),
                                                       plane[3:], radius, self.stiffness_omm(context),
                                                       context.clamped, context.radii_omm, k))
                for k, plane in enumerate(self.planes)]


@dataclass(frozen=True)
class TableFriction(HertzStiffness, ForceTerm):
    """Coulomb friction ``mu`` at each sphere's table contact, an exact stick-slip impulse per step
    (:func:`omm_magnets.forces.table_friction_dissipation`); ``stiffness`` must equal the :class:`Table`'s."""

    friction: float = 0.5
    stiffness: float | None = None
    name: ClassVar[str] = "table_friction"
    kind: ClassVar[str] = "dissipative"
    stiffness_parameter: ClassVar[str] = "table.stiffness"
    default_stiffness: ClassVar[Callable] = staticmethod(default_table_stiffness)

    def __post_init__(self):
        non_negative("table.friction", self.friction)
        self._check_stiffness()

    def forces(self, context):
        return [forces.table_friction_dissipation(context.n, units.length_to_omm(context.radius),
                                                  self.stiffness_omm(context), self.friction, context.mass_omm,
                                                  context.clamped, context.radii_omm, context.masses_omm)]

    def native_carries(self, assembly) -> bool:
        """The kernel's table friction takes one sphere size: spheres of their own run the custom path."""
        return assembly.uniform

    def native_dissipation(self, context):
        if self.friction == 0:
            return []
        return [native_integrator.TableFriction(self.friction, self.stiffness_omm(context),
                                                units.length_to_omm(context.radius), context.mass_omm)]


@dataclass(frozen=True)
class ContactDamping(HertzStiffness, ForceTerm):
    """Normal damping at sphere-sphere contacts giving the coefficient of restitution ``restitution`` in (0, 1)
    for the Hertz law ``stiffness`` (N/m^1.5), ``offset`` (m): the damped Hertz (Tsuji) form of
    :func:`omm_magnets.forces.contact_damping_dissipation`."""

    restitution: float = 0.5
    stiffness: float | None = None
    offset: float = 0.0
    name: ClassVar[str] = "contact_damping"
    kind: ClassVar[str] = "dissipative"

    def __post_init__(self):
        unit_interval("restitution", self.restitution, open_high=False)
        self._check_stiffness()
        non_negative("contact_offset", self.offset, "m")

    def forces(self, context):
        if self.restitution >= 1:
            return []
        return [forces.contact_damping_dissipation(context.n, context.diameter_omm, self._coefficient(context),
                                                   context.clamped, units.length_to_omm(self.offset),
                                                   context.radii_omm, context.masses_omm, context.mass_omm)]

    def native_carries(self, assembly) -> bool:
        """The kernel's contact damping takes one sphere size: spheres of their own run the custom path."""
        return assembly.uniform

    def native_dissipation(self, context):
        if self.restitution >= 1:
            return []
        return [native_integrator.ContactDamping(self._coefficient(context),
                                                 context.diameter_omm + units.length_to_omm(self.offset))]

    def _coefficient(self, context) -> float:
        """``c = alpha(e) sqrt(m* k)``, internal units, reduced mass ``m* = m/2``."""
        reduced_mass = 0.5 * context.mass_omm
        return damping_for_restitution(self.restitution) * math.sqrt(reduced_mass * self.stiffness_omm(context))


@dataclass(frozen=True)
class Clamp(ForceTerm):
    """Hold spheres ``spheres`` fixed (position and dipole). Pairs of two clamped spheres are left out of the
    contact and damping forces (they cannot move relative to each other); the dipole pair stays in the energy, a
    constant."""

    spheres: tuple = ()
    name: ClassVar[str] = "clamp"
    kind: ClassVar[str] = "motion"

    def clamped_spheres(self):
        return tuple(int(i) for i in self.spheres)


@dataclass(frozen=True)
class Drag(ForceTerm):
    """Global viscous drag: velocities and angular velocities decay as ``exp(-rate t)``; ``rate`` in 1/s (>= 0)."""

    rate: float = 0.0
    name: ClassVar[str] = "drag"
    kind: ClassVar[str] = "motion"

    def __post_init__(self):
        non_negative("drag", self.rate, "1/s")

    def drag_rate(self):
        return self.rate


@dataclass(frozen=True)
class PlanarMotion(ForceTerm):
    """Lock centres to the xy plane and angular velocities to z (the in-plane scenes: ring, confinement)."""

    name: ClassVar[str] = "planar"
    kind: ClassVar[str] = "motion"

    def planar(self):
        return True

    def parameters(self):
        return {"term": self.name}


def check_terms(terms) -> list:
    """Validate a term list: instances of :class:`ForceTerm`, unique names and conservative groups."""
    terms = list(terms)
    names, groups = set(), set()
    for term in terms:
        require(isinstance(term, ForceTerm), "terms", "ForceTerm instances", term)
        require(term.name not in names, "terms", f"at most one {term.name!r} term", term.name)
        names.add(term.name)
        if term.kind == "conservative":
            require(term.group is not None and 0 <= term.group < COPY_GROUP and term.group not in groups,
                    f"{type(term).__name__}.group", f"a unique force group in 0..{COPY_GROUP - 1}", term.group)
            groups.add(term.group)
    return terms


@dataclass(frozen=True)
class TermPlan:
    """The terms read once, before anything is built, with the machine's answers that the engine decides from.

    ``terms`` checked (:func:`check_terms`); ``clamped`` the assembly's and the :class:`Clamp` terms' spheres;
    ``pair_kernels`` whether a term has a native pair kernel (dipoles, Hertz contact); ``uncarried`` the names of
    the dissipative terms the native step cannot run; ``platform_choice`` the platform and why; ``plugin``
    ``native_available()`` asked once where an option may use the plugin on that platform, else None (not asked:
    nothing is compiled for a run that cannot use it); ``threads`` the threads recorded (every core for None).
    """

    terms: tuple
    clamped: tuple
    pair_kernels: bool
    uncarried: tuple
    platform_choice: PlatformChoice
    plugin: tuple | None
    threads: int


def plan_terms(terms, assembly: SphereAssembly, platform: str, dipole_engine: str, integrator: str,
               threads: int | None, native_platforms: tuple) -> TermPlan:
    """One visit before the build: the terms checked, the platform chosen (``"auto"``:
    :func:`~omm_magnets.native.platforms.choose_platform`), the plugin asked at most once."""
    terms = check_terms(terms)
    n = assembly.n_spheres
    clamped = tuple(sorted(set(assembly.clamped).union(*(t.clamped_spheres() for t in terms))))
    require(all(0 <= i < n for i in clamped), "clamped", f"sphere indices in 0..{n - 1}", clamped)
    answers = []                                # native_available(), once, where it is asked

    def plugin():
        if not answers:
            answers.append(native_available())
        return answers[0]

    # the native pair kernels take one sphere size: spheres of their own run the custom forces, so 'auto' picks
    # the platform of the custom forces for them
    choice = platform_choice(platform, n, threads,
                             lambda: dipole_engine != "custom" and assembly.uniform and plugin()[0])
    if choice.platform in native_platforms and (dipole_engine, integrator) != ("custom", "custom"):
        plugin()
    return TermPlan(tuple(terms), clamped, any(isinstance(t, (Dipoles, HertzContact)) for t in terms),
                    tuple(t.name for t in terms if t.kind == "dissipative" and not t.native_carries(assembly)),
                    choice, answers[0] if answers else None, threads or available_cores())


@dataclass(frozen=True)
class TermForces:
    """What one pass over the terms gives the system builder: ``conservative`` ``(name, group, [force, ...])``
    of each conservative term, ``dissipation`` the Rayleigh functions of the CustomIntegrator (the position copy
    first; empty on the native step), ``native_dissipation`` the native step's nodes (None on the CustomIntegrator),
    the motion settings ``planar`` and ``drag`` (1/s), and ``parameters`` of each term for the file."""

    conservative: list
    dissipation: list
    native_dissipation: object
    planar: bool
    drag: float
    parameters: list


def term_forces(plan: TermPlan, assembly: SphereAssembly, native: bool, native_step: bool,
                threads: int | None) -> TermForces:
    """One pass over ``plan.terms``: their forces for the engine variant ``native`` (compiled kernels or custom
    forces), their dissipation for the integrator (``native_step``: nodes of the native step, else Rayleigh
    functions with the position copy), their motion settings and parameters."""
    context = TermContext(assembly, native, plan.clamped, threads)
    conservative, dissipation, nodes = [], [], []
    for term in plan.terms:
        if term.kind == "conservative":
            conservative.append((term.name, term.group, term.forces(context)))
        elif term.kind == "dissipative":
            if native_step:
                nodes.extend(term.native_dissipation(context))
            else:
                dissipation.extend(term.forces(context))
    if dissipation:
        dissipation.insert(0, forces.position_copy_force(context.n))
    return TermForces(conservative, dissipation, native_integrator.Dissipation(*nodes) if native_step else None,
                      any(t.planar() for t in plan.terms), sum(t.drag_rate() for t in plan.terms),
                      [t.parameters() for t in plan.terms])


__all__ = ["ForceTerm", "ForceSpecification", "HertzStiffness", "TermContext", "TermPlan", "TermForces",
           "plan_terms", "term_forces", "Dipoles", "HertzContact", "Gravity", "UniformField", "RotatingField",
           "TabulatedField", "Table", "Walls",
           "TableFriction", "ContactDamping", "Clamp", "Drag", "PlanarMotion", "check_terms", "COPY_GROUP",
           "DISSIPATION_GROUP", "default_pair_stiffness", "default_table_stiffness"]
