r"""A vertical column of touching magnetic spheres clamped at its base (paper section 3, figures 2a and 5).

Sphere 0 sits at the origin with its dipole along ``+z`` and is clamped (position and dipole held); spheres
``1 .. N-1`` stand on it, centres ``2a`` apart, dipoles head to tail. ``N`` counts every sphere, the clamped one
included. Gravity acts along ``-z``.

In natural units (length ``a``, energy ``E0 = B^2 a^3 / mu0``) the weight enters only through the
magneto-gravitational number ``G = mu0 rho g a / B^2``: a sphere at height ``z`` has gravitational energy
``(4 pi / 3) G z`` (``m g a z / E0`` with ``m = 4 pi a^3 rho / 3``). The paper predicts buckling for
``N > N_c = 0.4817 G^(-1/3)`` (Greenhill's heavy column with the ring's bending stiffness).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from omm_magnets.assembly import SphereAssembly
from omm_magnets.errors import require
from omm_magnets.systems.scene import Scene
from omm_magnets.terms import Clamp, Dipoles, Drag, Gravity, HertzContact
from omm_magnets.theory.buckling import critical_g
from omm_magnets.theory.constants import PAPER_PREFACTOR
from omm_magnets.units import DEFAULT_DENSITY, DEFAULT_GRAVITY, DEFAULT_REMANENCE, hertz_stiffness
from omm_magnets.validation import integer_at_least, non_negative, positive

#: The column's radius, m (5 mm spheres; remanence, density and gravity: the defaults of omm_magnets.units).
DEFAULT_RADIUS = 2.5e-3


#: The dynamic scenes soften the NdFeB contact by this factor (allows dt = 2e-5 s; the offset keeps spacing 2a).
CONTACT_SOFTENING = 1000.0


@dataclass(frozen=True)
class MagneticColumn(Scene):
    """Vertical column of ``n`` touching NdFeB spheres, clamped at the bottom (openmmtools test-system style).

    Parameters
    ----------
    n : int
        Number of spheres, the clamped one included (>= 2).
    radius, remanence, density : float
        The material (checked by ``Scene._validate_material``): ``a`` in m (default 2.5 mm), ``B`` in T
        (default 1.195 T), ``rho`` in kg/m^3 (default 7500), each > 0.
    gravity : float
        Gravitational acceleration ``g`` along ``-z``, m / s^2 (>= 0; default 9.81).
    clamp : bool
        Clamp sphere 0 (position and dipole). Without a clamp the column is not a buckling problem; the flag
        exists for dynamics that want to hold the base some other way.
    contact_stiffness : float, optional
        Hertz constant of the dynamic scenes, N/m^1.5 (default NdFeB / :data:`CONTACT_SOFTENING`); the contact is
        shifted by the static overlap (:meth:`static_contact_overlap`) so loaded centres stay 2a apart.
    drag : float
        Viscous damping rate of the dynamic scenes, 1/s (>= 0).
    tilt : float
        Initial lean of every bond towards +x, rad (the paper starts its minimisation at pi/100).
    """

    n: int
    radius: float = DEFAULT_RADIUS
    remanence: float = DEFAULT_REMANENCE
    density: float = DEFAULT_DENSITY
    gravity: float = DEFAULT_GRAVITY
    clamp: bool = True
    contact_stiffness: float | None = None
    drag: float = 0.0
    tilt: float = 0.0
    name: ClassVar[str] = "column"

    def __post_init__(self):
        integer_at_least("n", self.n, 2)
        object.__setattr__(self, "n", int(self.n))
        self._validate_material()
        object.__setattr__(self, "gravity", non_negative("gravity", self.gravity, "m/s^2"))
        object.__setattr__(self, "clamp", bool(self.clamp))
        stiffness = (hertz_stiffness(self.radius) / CONTACT_SOFTENING if self.contact_stiffness is None
                     else self.contact_stiffness)
        object.__setattr__(self, "contact_stiffness", positive("contact_stiffness", stiffness, "N/m^1.5"))
        object.__setattr__(self, "drag", non_negative("drag", self.drag, "1/s"))
        object.__setattr__(self, "tilt", non_negative("tilt", self.tilt, "rad"))

    def terms(self) -> list:
        """Dipoles, the softened Hertz contact shifted by the static overlap, gravity, drag; the clamp."""
        return [Dipoles(), HertzContact(self.contact_stiffness, self.static_contact_overlap(self.contact_stiffness)),
                Gravity(self.gravity), Drag(self.drag), Clamp(self.clamped)]

    def theory(self) -> dict:
        """The exact linear-stability threshold beside the paper's formula."""
        g_c = critical_g(self.n).g_c
        return {"G": self.G, "exact_G_c": g_c, "linear_stability_predicts": "buckles" if self.G > g_c else "stands",
                "paper_N_c": self.paper_critical_n(), "paper_G_c": self.paper_critical_g(),
                "paper_predicts": "buckles" if self.paper_predicts_buckling() else "stands"}

    # ---- dimensionless numbers ------------------------------------------------------------------------------
    @property
    def G(self) -> float:  # noqa: N802 - the paper's symbol
        """Magneto-gravitational number ``G = mu0 rho g a / B^2``."""
        return self.units.magneto_gravitational_number(self.gravity)

    def paper_critical_n(self) -> float:
        """The paper's critical number of spheres ``N_c = 0.4817 G^(-1/3)`` (inf without gravity)."""
        return math.inf if self.G == 0 else PAPER_PREFACTOR * self.G ** (-1.0 / 3.0)

    def paper_critical_g(self) -> float:
        """The paper's critical ``G`` for this ``n``: ``(0.4817 / n)^3``."""
        return (PAPER_PREFACTOR / self.n) ** 3

    def paper_predicts_buckling(self) -> bool:
        """``n > N_c`` by the paper's formula."""
        return self.n > self.paper_critical_n()

    @property
    def clamped(self) -> tuple:
        """Indices of clamped spheres: ``(0,)`` with a clamp."""
        return (0,) if self.clamp else ()

    # ---- states ---------------------------------------------------------------------------------------------
    def straight_state(self, tilt: float = 0.0):
        """Straight column in natural units: centres ``(n, 3)`` (a) and unit dipoles ``(n, 3)``.

        ``tilt`` (rad) leans every bond and free dipole by that angle towards ``+x`` (the paper's start for the
        minimisation is ``pi / 100``); the clamped sphere stays upright.
        """
        bond = np.array([math.sin(tilt), 0.0, math.cos(tilt)])
        positions = np.zeros((self.n, 3))
        positions[1:] = 2.0 * np.arange(1, self.n)[:, None] * bond[None, :]
        directions = np.tile(bond, (self.n, 1))
        directions[0] = (0.0, 0.0, 1.0)
        return positions, directions

    @property
    def positions(self) -> np.ndarray:
        """Centres of the straight column, m (sphere 0 at the origin)."""
        return self.straight_state()[0] * self.radius

    @property
    def directions(self) -> np.ndarray:
        """Unit dipoles of the straight column (all ``+z``)."""
        return self.straight_state()[1]

    def assembly(self, tilt: float | None = None, n_spheres: int | None = None):
        """:class:`omm_magnets.assembly.SphereAssembly` of the column (SI) for the dynamic scenes.

        ``tilt`` defaults to the scene's; ``n_spheres`` (default ``n``) builds only the bottom part, for growing
        the column one sphere at a time.
        """
        tilt = self.tilt if tilt is None else tilt
        count = self.n if n_spheres is None else int(n_spheres)
        require(2 <= count <= self.n, "n_spheres", f"an integer in [2, {self.n}]", n_spheres)
        positions, directions = self.straight_state(tilt)
        return SphereAssembly(positions=positions[:count] * self.radius, directions=directions[:count],
                              radius=self.radius, remanence=self.remanence, density=self.density,
                              clamped=self.clamped)

    def static_contact_overlap(self, stiffness: float, n_spheres: int | None = None) -> float:
        """Mean Hertz overlap (m) of the contacts of the straight column: ``delta = (F / k)^(2/3)``.

        ``F`` across contact ``l`` sums the head-to-tail pair forces ``6 k_d / r^4`` of all pairs straddling it
        plus the weight above. Shifting the contact law by it keeps loaded centres ~2a apart (a contact 1000x
        softer than NdFeB would otherwise overlap by ~3 % of a diameter and shorten the column).

        Parameters
        ----------
        stiffness : float
            Hertz constant ``k``, N / m^1.5.
        n_spheres : int, optional
            Column length (default ``n``).
        """
        n = self.n if n_spheres is None else int(n_spheres)
        i, j = np.triu_indices(n, 1)
        pair = 6.0 * self.units.dipole_prefactor / (2.0 * self.radius * (j - i)) ** 4
        forces = [pair[(i < l) & (l <= j)].sum() + (n - l) * self.units.mass * self.gravity for l in range(1, n)]
        return float(np.mean((np.asarray(forces) / stiffness) ** (2.0 / 3.0)))
