"""Any arrangement of spheres with the forces a user switches on (``omm-magnets run spheres``).

Each sphere may have its own radius, remanence (0: a non-magnetic steel or glass sphere) and density; the contact
law is chosen by name: ``"hertz"`` (the conservative Hertz law, an optional restitution damping and a Coulomb table)
or ``"granular"`` (the Hertz-Mindlin DEM contact with history of :mod:`omm_magnets.granular`, exactly the cylinder
scene's, with Young's modulus, Poisson ratio, restitution and friction at sphere pairs and at the table).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from omm_magnets.assembly import SphereAssembly
from omm_magnets.errors import InputError
from omm_magnets.terms import (ContactDamping, Dipoles, Drag, Gravity, HertzContact, RotatingField, Table,
                               TableFriction, TabulatedField, UniformField, Walls, default_table_stiffness)
from omm_magnets.systems.scene import Scene
from omm_magnets.units import DEFAULT_DENSITY, DEFAULT_REMANENCE, NDFEB_POISSON_RATIO, NDFEB_YOUNG_MODULUS
from omm_magnets.validation import non_negative, one_of, positive, unit_interval

#: The contact laws, by name.
CONTACTS = ("hertz", "granular")
#: Defaults of the granular law: the cylinder scene's restitution and friction (systems/cylinder.py); Young's
#: modulus NdFeB's own (the hertz law's default constant is NdFeB's too).
GRANULAR_RESTITUTION = 0.5
GRANULAR_FRICTION = 0.3
#: Options of one law only (scene field -> the command line's name), refused with the other.
HERTZ_ONLY = {"contact_stiffness": "--contact-stiffness"}
GRANULAR_ONLY = {"youngs_modulus": "--youngs-modulus", "poisson_ratio": "--poisson", "friction": "--friction"}


@dataclass(frozen=True)
class SpheresScene(Scene):
    """Spheres at ``positions`` (m, one row each) with dipoles along ``directions``, and optional terms.

    Parameters
    ----------
    positions, directions : sequence of 3-sequences
        Centres, m; dipole directions (normalised by the assembly).
    velocities, angular_velocities : sequence of 3-sequences, optional
        m/s and rad/s (default at rest).
    radius, remanence, density : float
        m, T, kg/m^3: every sphere's, or the reference sphere's where ``radii`` etc. are given.
    radii, remanences, densities : sequence of float, optional
        Each sphere's own radius (m, > 0), remanence (T, >= 0; 0 is non-magnetic) and density (kg/m^3, > 0).
    clamped : tuple of int
        Spheres held fixed.
    contact : {"hertz", "granular"}
        The contact law (module docstring; default ``"hertz"``).
    contact_stiffness : float, optional
        Hertz constant of a reference pair, N/m^1.5 (``"hertz"`` only; default NdFeB). A pair of other radii has
        ``k sqrt(R*_ij / (a/2))``.
    youngs_modulus, poisson_ratio : float, optional
        ``E`` (Pa, default NdFeB's 160 GPa) and ``nu`` (default 0.24) of the granular law.
    friction : float, optional
        Coulomb ``mu`` between spheres (granular only; default 0.3).
    gravity : float, optional
        m/s^2 along -z.
    field : 3-tuple, optional
        Uniform field, T.
    table_friction : float, optional
        Adds a table at z = 0 with this Coulomb coefficient (0 = smooth).
    restitution : float, optional
        Coefficient of restitution of contacts, in (0, 1] (hertz: of sphere pairs, default elastic; granular: of
        sphere pairs and the table, default 0.5).
    drag : float, optional
        Global viscous damping rate, 1/s.
    allowed_overlap : float
        Overlap, m, initial spheres may have (loaded contacts; :class:`~omm_magnets.assembly.SphereAssembly`).
    field_rotating : 5-tuple, optional
        ``(B, f, ax, ay, az)``: a uniform field of ``B`` T turning at ``f`` Hz about the axis
        (:class:`~omm_magnets.terms.RotatingField`).
    field_times, field_values : tuples, optional
        A uniform field ``B(t)`` sampled at evenly spaced times (s) with one ``(Bx, By, Bz)`` (T) each
        (:class:`~omm_magnets.terms.TabulatedField`). At most one of ``field``, ``field_rotating``, ``field_times``.
    walls : tuple of 7-tuples
        Planes ``(px, py, pz, nx, ny, nz, mu)``: a point (m), the normal towards the spheres and the plane's own
        Coulomb ``mu`` (the granular law's; with the hertz law a wall is smooth, ``mu = 0``). Hertz constant that
        of the table.
    """

    positions: tuple
    directions: tuple
    radius: float = 3e-3
    remanence: float = DEFAULT_REMANENCE
    density: float = DEFAULT_DENSITY
    velocities: tuple | None = None
    angular_velocities: tuple | None = None
    clamped: tuple = ()
    contact_stiffness: float | None = None
    gravity: float | None = None
    field: tuple | None = None
    table_friction: float | None = None
    restitution: float | None = None
    drag: float | None = None
    radii: tuple | None = None
    remanences: tuple | None = None
    densities: tuple | None = None
    contact: str = "hertz"
    youngs_modulus: float | None = None
    poisson_ratio: float | None = None
    friction: float | None = None
    allowed_overlap: float = 0.0
    field_rotating: tuple | None = None
    field_times: tuple | None = None
    field_values: tuple | None = None
    walls: tuple = ()
    name: ClassVar[str] = "spheres"

    def __post_init__(self):
        for name in ("positions", "directions", "velocities", "angular_velocities"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, tuple(tuple(float(c) for c in row) for row in np.asarray(value)))
        for name in ("radii", "remanences", "densities"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, tuple(float(c) for c in np.asarray(value, dtype=float).ravel()))
        object.__setattr__(self, "clamped", tuple(int(i) for i in self.clamped))
        if self.field is not None:
            object.__setattr__(self, "field", tuple(float(b) for b in self.field))
        if self.field_rotating is not None:
            object.__setattr__(self, "field_rotating", tuple(float(b) for b in self.field_rotating))
        if self.field_times is not None:
            object.__setattr__(self, "field_times", tuple(float(t) for t in self.field_times))
            object.__setattr__(self, "field_values", tuple(tuple(float(b) for b in row) for row in self.field_values))
        given = [name for name, value in (("--field", self.field), ("--field-rotating", self.field_rotating),
                                          ("--field-csv", self.field_times)) if value is not None]
        if len(given) > 1:
            raise InputError(f"{' and '.join(given)}: give one uniform field (constant, rotating or from a CSV)")
        self.field_term()                                 # validates the field now
        object.__setattr__(self, "walls", tuple(tuple(float(v) for v in wall) for wall in self.walls))
        for k, wall in enumerate(self.walls):
            if len(wall) != 7 or not all(map(np.isfinite, wall)) or np.linalg.norm(wall[3:6]) == 0 or wall[6] < 0:
                raise InputError(f"--wall {k + 1}: give PX PY PZ NX NY NZ MU (a point in m, a non-zero normal towards "
                                 f"the spheres, mu >= 0), got {' '.join(f'{v:g}' for v in wall)}")
            if self.contact == "hertz" and wall[6] > 0:
                raise InputError(f"--wall {k + 1}: a wall's friction (mu = {wall[6]:g}) is the granular law's; give "
                                 f"--contact granular, or mu = 0 for a smooth wall")
        positive("radius", self.radius, "m")
        one_of("contact", self.contact, CONTACTS)
        other = GRANULAR_ONLY if self.contact == "hertz" else HERTZ_ONLY
        for name, option in other.items():
            if getattr(self, name) is not None:
                raise InputError(f"{option} belongs to the {'granular' if self.contact == 'hertz' else 'hertz'} "
                                 f"contact law; give --contact {'granular' if self.contact == 'hertz' else 'hertz'} "
                                 f"or leave {option} out (the {self.contact} law is chosen)")
        if self.contact == "granular":
            positive("youngs_modulus", self.granular_modulus, "Pa")
            nu = self.granular_poisson_ratio
            if not (isinstance(nu, (int, float)) and -1.0 < nu < 0.5):
                raise InputError(f"--poisson must be in (-1, 0.5), got {nu}")
            non_negative("friction", self.granular_friction)
        if self.restitution is not None:
            unit_interval("restitution", self.restitution, open_high=False)
        self._check_walls(self.assembly())                # validates shapes, overlaps and clamps now

    # ---- the granular law's values, defaults resolved -------------------------------------------------------
    @property
    def granular_modulus(self) -> float:
        return NDFEB_YOUNG_MODULUS if self.youngs_modulus is None else self.youngs_modulus

    @property
    def granular_poisson_ratio(self) -> float:
        return NDFEB_POISSON_RATIO if self.poisson_ratio is None else self.poisson_ratio

    @property
    def granular_friction(self) -> float:
        return GRANULAR_FRICTION if self.friction is None else self.friction

    @property
    def granular_restitution(self) -> float:
        return GRANULAR_RESTITUTION if self.restitution is None else self.restitution

    def _check_walls(self, assembly) -> None:
        """No sphere starts behind a wall: its centre at least its radius (less ``allowed_overlap``) in front."""
        for k, wall in enumerate(self.walls):
            normal = np.asarray(wall[3:6]) / np.linalg.norm(wall[3:6])
            distance = (assembly.positions - np.asarray(wall[:3])) @ normal
            low = distance < assembly.sphere_radii * (1 - 1e-9) - self.allowed_overlap
            if low.any():
                i = int(np.flatnonzero(low)[0])
                raise InputError(f"--wall {k + 1}: sphere {i} starts inside it (its centre {distance[i]:.6g} m in "
                                 f"front of the plane, its radius {assembly.sphere_radii[i]:g} m)")

    def _walls_term(self, stiffness):
        return [Walls(tuple(wall[:6] for wall in self.walls), stiffness)] if self.walls else []

    def field_term(self):
        """The uniform field's term: constant, rotating or tabulated (None without a field)."""
        if self.field_rotating is not None:
            amplitude, frequency, *axis = self.field_rotating
            return RotatingField(amplitude=amplitude, frequency=frequency, axis=tuple(axis))
        if self.field_times is not None:
            return TabulatedField(times=self.field_times, fields=self.field_values)
        return None if self.field is None else UniformField(self.field)

    def assembly(self) -> SphereAssembly:
        def array(value):
            return None if value is None else np.array(value)
        return SphereAssembly(np.array(self.positions), np.array(self.directions), self.radius, self.remanence,
                              self.density, array(self.velocities), array(self.angular_velocities), self.clamped,
                              radii=array(self.radii), remanences=array(self.remanences),
                              densities=array(self.densities), allowed_overlap=self.allowed_overlap)

    def terms(self) -> list:
        """Dipoles and the contact law; gravity, field, table, drag as asked."""
        terms = self._granular_terms() if self.contact == "granular" else self._hertz_terms()
        if self.drag is not None:
            terms.append(Drag(self.drag))
        return terms

    def _hertz_terms(self) -> list:
        """Hertz contacts; the table's stiffness is ``sqrt(2)`` times the pair constant."""
        contact = HertzContact(self.contact_stiffness)
        terms = [Dipoles(), contact]
        if self.gravity:
            terms.append(Gravity(self.gravity))
        if self.field_term() is not None:
            terms.append(self.field_term())
        if self.table_friction is not None:
            k_table = default_table_stiffness(self.radius, contact.stiffness_for(self.radius))
            terms.append(Table(k_table))
            if self.table_friction > 0:
                terms.append(TableFriction(self.table_friction, k_table))
        if self.restitution is not None and self.restitution < 1:
            terms.append(ContactDamping(self.restitution, contact.stiffness_for(self.radius)))
        return terms + self._walls_term(default_table_stiffness(self.radius, contact.stiffness_for(self.radius)))

    def _granular_terms(self) -> list:
        """The cylinder scene's model, term for term and in its order (systems/cylinder.py ``terms``): the Hertz
        constants of :func:`~omm_magnets.granular.pair_hertz_constant` and ``table_hertz_constant`` carry the elastic
        normal force, :class:`~omm_magnets.granular.GranularContact` the rest."""
        from omm_magnets.granular import GranularContact, pair_hertz_constant, table_hertz_constant

        modulus, nu = self.granular_modulus, self.granular_poisson_ratio
        table = self.table_friction is not None
        terms = [Dipoles(), HertzContact(pair_hertz_constant(self.radius, modulus, nu))]
        if table:
            terms.append(Table(table_hertz_constant(self.radius, modulus, nu)))
        if self.gravity:
            terms.append(Gravity(self.gravity))
        if self.field_term() is not None:
            terms.append(self.field_term())
        terms += self._walls_term(table_hertz_constant(self.radius, modulus, nu))
        terms.append(GranularContact(modulus, self.granular_restitution, self.granular_friction,
                                     table_friction=self.table_friction if table else None, poisson_ratio=nu,
                                     table=table, walls=self.walls))
        return terms
