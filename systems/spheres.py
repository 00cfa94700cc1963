"""Any arrangement of identical spheres with the forces a user switches on (``omm-magnets run spheres``)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from omm_magnets.assembly import SphereAssembly
from omm_magnets.terms import (ContactDamping, Dipoles, Drag, Gravity, HertzContact, Table, TableFriction,
                               UniformField, default_table_stiffness)
from omm_magnets.systems.scene import Scene
from omm_magnets.units import DEFAULT_DENSITY
from omm_magnets.validation import positive, unit_interval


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
        m, T, kg/m^3.
    clamped : tuple of int
        Spheres held fixed.
    contact_stiffness : float, optional
        Hertz constant, N/m^1.5 (default NdFeB).
    gravity : float, optional
        m/s^2 along -z.
    field : 3-tuple, optional
        Uniform field, T.
    table_friction : float, optional
        Adds a table at z = 0 with this Coulomb coefficient (0 = smooth).
    restitution : float, optional
        Coefficient of restitution of sphere contacts, in (0, 1].
    drag : float, optional
        Global viscous damping rate, 1/s.
    """

    positions: tuple
    directions: tuple
    radius: float = 3e-3
    remanence: float = 1.195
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
    name: ClassVar[str] = "spheres"

    def __post_init__(self):
        for name in ("positions", "directions", "velocities", "angular_velocities"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, tuple(tuple(float(c) for c in row) for row in np.asarray(value)))
        object.__setattr__(self, "clamped", tuple(int(i) for i in self.clamped))
        if self.field is not None:
            object.__setattr__(self, "field", tuple(float(b) for b in self.field))
        positive("radius", self.radius, "m")
        self.assembly()                                   # validates shapes, overlaps and clamps now

    def assembly(self) -> SphereAssembly:
        return SphereAssembly(np.array(self.positions), np.array(self.directions), self.radius, self.remanence,
                              self.density, None if self.velocities is None else np.array(self.velocities),
                              None if self.angular_velocities is None else np.array(self.angular_velocities),
                              self.clamped)

    def terms(self) -> list:
        """Dipoles and Hertz contacts always; the table's stiffness is ``sqrt(2)`` times the pair constant."""
        contact = HertzContact(self.contact_stiffness)
        terms = [Dipoles(), contact]
        if self.gravity:
            terms.append(Gravity(self.gravity))
        if self.field is not None:
            terms.append(UniformField(self.field))
        if self.table_friction is not None:
            k_table = default_table_stiffness(self.radius, contact.stiffness_for(self.radius))
            terms.append(Table(k_table))
            if self.table_friction > 0:
                terms.append(TableFriction(self.table_friction, k_table))
        if self.restitution is not None and unit_interval("restitution", self.restitution, open_high=False) < 1:
            terms.append(ContactDamping(self.restitution, contact.stiffness_for(self.radius)))
        if self.drag is not None:
            terms.append(Drag(self.drag))
        return terms
