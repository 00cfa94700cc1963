"""The input of every simulation: a set of magnetic spheres (identical, or each with its own radius, remanence and
density), in SI units, validated."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.distance import pdist, squareform

from .errors import InputError, require
from .units import DEFAULT_DENSITY, SphereUnits

#: Relative overlap of two initial spheres (fraction of the diameter) that is still read as touching.
TOUCHING_TOLERANCE = 1e-6


def _per_sphere(name, value, n, low_inclusive: bool, unit: str):
    """``value`` as an ``(n,)`` array of finite numbers > 0 (``>= 0`` where ``low_inclusive``), or None."""
    if value is None:
        return None
    array = np.asarray(value, dtype=float)
    if array.shape != (n,):
        raise InputError(f"{name} must have one value per sphere, shape ({n},), got {array.shape}")
    bad = ~np.isfinite(array) | ((array < 0) if low_inclusive else (array <= 0))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(f"{name} of sphere {k} must be a finite number {'>= 0' if low_inclusive else '> 0'} "
                         f"({unit}), got {array[k]:g}")
    return array


def _vectors(name, value, n):
    array = np.asarray(value, dtype=float)
    if array.shape != (n, 3):
        raise InputError(f"{name} must have shape ({n}, 3), got {array.shape}")
    if not np.all(np.isfinite(array)):
        bad = int(np.argwhere(~np.isfinite(array))[0, 0])
        raise InputError(f"{name} must be finite numbers, got NaN or infinity for sphere {bad}")
    return array


@dataclass
class SphereAssembly:
    """Uniformly magnetised spheres: state and material, all SI.

    The scalars ``radius``, ``remanence`` and ``density`` are the reference sphere (the natural units,
    :attr:`units`); ``radii``, ``remanences`` and ``densities`` give each sphere its own (a polydisperse assembly,
    or non-magnetic spheres of remanence 0 among magnets). Every force term reads the per-sphere values
    (:attr:`sphere_radii`, :attr:`masses`, :attr:`dipole_moments`); where they are all the reference's the assembly
    is :attr:`uniform` and runs exactly the identical-sphere code.

    Parameters
    ----------
    positions : (n, 3) array
        Sphere centres, m. No two spheres may overlap by more than ``TOUCHING_TOLERANCE`` of a diameter.
    directions : (n, 3) array
        Dipole directions (normalised here; must be non-zero).
    radius : float
        Sphere radius ``a``, m (> 0).
    remanence : float
        Remanent field ``B = mu0 M``, T (> 0).
    density : float
        Mass density, kg / m^3 (> 0).
    velocities : (n, 3) array, optional
        Centre velocities, m / s (default zero).
    angular_velocities : (n, 3) array, optional
        Angular velocities, rad / s (default zero).
    clamped : sequence of int
        Spheres whose position and dipole are held fixed.
    allowed_overlap : float
        Overlap, m, that initial spheres may have (the compression of loaded contacts, for a start in contact
        equilibrium); in [0, 2 radius). Default 0: initial spheres may touch but not interpenetrate.
    radii : (n,) array, optional
        Radius of each sphere, m (> 0; default ``radius`` for all).
    remanences : (n,) array, optional
        Remanent field of each sphere, T (>= 0: 0 is a non-magnetic sphere, steel or glass; default ``remanence``).
    densities : (n,) array, optional
        Density of each sphere, kg/m^3 (> 0; default ``density``).
    """

    positions: np.ndarray
    directions: np.ndarray
    radius: float
    remanence: float
    density: float = DEFAULT_DENSITY
    velocities: np.ndarray | None = None
    angular_velocities: np.ndarray | None = None
    clamped: tuple = field(default_factory=tuple)
    allowed_overlap: float = 0.0
    radii: np.ndarray | None = None
    remanences: np.ndarray | None = None
    densities: np.ndarray | None = None

    def __post_init__(self):
        for name, allowed in (("radius", "a finite length > 0 (m)"), ("remanence", "a finite field > 0 (T)"),
                              ("density", "a finite density > 0 (kg/m^3)")):
            value = getattr(self, name)
            require(isinstance(value, (int, float, np.floating)) and np.isfinite(value) and value > 0,
                    name, allowed, value)
        positions = np.asarray(self.positions, dtype=float)
        require(positions.ndim == 2 and positions.shape[0] >= 1, "positions",
                "an (n, 3) array with at least one sphere", positions.shape)
        n = positions.shape[0]
        self.positions = _vectors("positions", positions, n)
        directions = _vectors("directions", self.directions, n)
        norms = np.linalg.norm(directions, axis=1)
        if np.any(norms == 0):
            raise InputError(f"directions must be non-zero vectors, sphere {int(np.argmin(norms))} has zero length")
        self.directions = directions / norms[:, None]
        self.velocities = (np.zeros((n, 3)) if self.velocities is None
                           else _vectors("velocities", self.velocities, n))
        self.angular_velocities = (np.zeros((n, 3)) if self.angular_velocities is None
                                   else _vectors("angular_velocities", self.angular_velocities, n))
        clamped = tuple(int(i) for i in self.clamped)
        for i in clamped:
            require(0 <= i < n, "clamped", f"sphere indices in [0, {n - 1}]", i)
        self.clamped = clamped
        self.radii = _per_sphere("radii", self.radii, n, False, "m")
        self.remanences = _per_sphere("remanences", self.remanences, n, True, "T")
        self.densities = _per_sphere("densities", self.densities, n, False, "kg/m^3")
        require(np.isfinite(self.allowed_overlap) and 0 <= self.allowed_overlap < 2 * self.radius, "allowed_overlap",
                f"in [0, 2 * radius = {2 * self.radius:g}) (m)", self.allowed_overlap)
        self._check_overlaps()

    def _check_overlaps(self):
        if self.n_spheres < 2:
            return
        distances = squareform(pdist(self.positions))
        a = self.sphere_radii
        closest = a[:, None] + a[None, :] - self.allowed_overlap
        gap = distances / closest
        np.fill_diagonal(gap, np.inf)
        i, j = np.unravel_index(np.argmin(gap), gap.shape)
        if gap[i, j] < 1.0 - TOUCHING_TOLERANCE:
            raise InputError(
                f"positions: spheres {min(i, j)} and {max(i, j)} overlap (centre distance {distances[i, j]:.6g} m "
                f"< {closest[i, j]:.6g} m); initial centres must be at least the sum of their radii - "
                f"allowed_overlap apart")

    @property
    def n_spheres(self) -> int:
        return self.positions.shape[0]

    @property
    def uniform(self) -> bool:
        """Whether every sphere is the reference sphere (no per-sphere value differs from the scalar)."""
        return all(values is None or np.all(values == reference) for values, reference in
                   ((self.radii, self.radius), (self.remanences, self.remanence), (self.densities, self.density)))

    @property
    def sphere_radii(self) -> np.ndarray:
        """Radius of each sphere, m."""
        return np.full(self.n_spheres, float(self.radius)) if self.radii is None else self.radii

    @property
    def sphere_remanences(self) -> np.ndarray:
        """Remanent field of each sphere, T (0: non-magnetic)."""
        return np.full(self.n_spheres, float(self.remanence)) if self.remanences is None else self.remanences

    @property
    def sphere_densities(self) -> np.ndarray:
        """Density of each sphere, kg/m^3."""
        return np.full(self.n_spheres, float(self.density)) if self.densities is None else self.densities

    @property
    def masses(self) -> np.ndarray:
        """``m_i = (4/3) pi a_i^3 rho_i``, kg."""
        if self.uniform:
            return np.full(self.n_spheres, self.units.mass)
        return 4.0 / 3.0 * np.pi * self.sphere_radii**3 * self.sphere_densities

    @property
    def moments_of_inertia(self) -> np.ndarray:
        """``I_i = (2/5) m_i a_i^2``, kg m^2."""
        if self.uniform:
            return np.full(self.n_spheres, self.units.moment_of_inertia)
        return 0.4 * self.masses * self.sphere_radii**2

    @property
    def dipole_moments(self) -> np.ndarray:
        """``|m_i| = (4/3) pi a_i^3 B_i / mu0``, A m^2 (0 for a non-magnetic sphere)."""
        if self.uniform:
            return np.full(self.n_spheres, self.units.dipole_moment)
        reference = self.units
        return reference.dipole_moment * (self.sphere_radii / reference.radius)**3 \
            * (self.sphere_remanences / reference.remanence)

    @property
    def units(self) -> SphereUnits:
        return SphereUnits(float(self.radius), float(self.remanence), float(self.density))

    @classmethod
    def from_natural(cls, positions, directions, radius, remanence, density=DEFAULT_DENSITY, **kwargs):
        """Build from centres in units of the radius (touching neighbours 2 apart)."""
        return cls(np.asarray(positions, float) * radius, directions, radius, remanence, density, **kwargs)

    def with_state(self, positions, directions, velocities, angular_velocities) -> "SphereAssembly":
        """A copy with a new state (SI), skipping the overlap check: spheres in contact overlap slightly."""
        new = object.__new__(SphereAssembly)
        new.__dict__.update(self.__dict__)
        new.positions, new.directions = np.array(positions, float), np.array(directions, float)
        new.velocities, new.angular_velocities = np.array(velocities, float), np.array(angular_velocities, float)
        return new


#: The random stream of perturbed start K: ``numpy.random.default_rng(K)``, i.e. PCG64 seeded by
#: ``SeedSequence(K)`` (the same numbers on every platform and numpy >= 1.17). Drawn in this order: the velocities
#: (every sphere, x, y, z), then the position jitter. It is the start of ``benchmarks/lammps_cylinder.py``.
PERTURBATION_STREAM = "numpy.random.default_rng(SeedSequence(start)): velocities N(0, speed) per component, then " \
                      "positions N(0, jitter) per component; clamped spheres and out-of-plane components left as are"


def perturbed(assembly: SphereAssembly, speed: float, start: int, jitter: float = 0.0,
              plane_normal=None) -> SphereAssembly:
    r"""``assembly`` with a random perturbation of start ``start``: every free sphere gets

    .. math:: \Delta v_{i\alpha} \sim \mathcal N(0, s^2), \qquad \Delta x_{i\alpha} \sim \mathcal N(0, j^2)

    added to its velocity and its centre, drawn from :data:`PERTURBATION_STREAM` (``numpy.random.default_rng``
    seeded with ``start``): the same ``start`` gives the same numbers, to the bit, on any machine.

    Parameters
    ----------
    speed : float
        ``s``, standard deviation of each velocity component, m/s (>= 0).
    start : int
        ``K``, the number of the random stream (>= 0).
    jitter : float
        ``j``, standard deviation of each position component, m (>= 0; default 0). A jitter moves touching spheres
        into each other by about ``j``: their contacts start loaded.
    plane_normal : (3,) array, optional
        For an in-plane scene: the components along this normal are not perturbed (the draws are made and
        discarded, so that the stream of the other components does not depend on it).

    Clamped spheres are left as they are. ``speed = jitter = 0`` returns the assembly unchanged.
    """
    require(isinstance(start, (int, np.integer)) and not isinstance(start, bool) and start >= 0, "start",
            "an integer >= 0 (the number of the random stream)", start)
    for name, value, unit in (("speed", speed, "m/s"), ("jitter", jitter, "m")):
        require(isinstance(value, (int, float, np.floating)) and np.isfinite(value) and value >= 0, name,
                f"a finite number >= 0 ({unit})", value)
    if speed == 0 and jitter == 0:
        return assembly
    rng = np.random.default_rng(int(start))
    shape = assembly.positions.shape
    dv = rng.normal(0.0, float(speed), shape)
    dx = rng.normal(0.0, float(jitter), shape) if jitter else np.zeros(shape)
    free = np.ones(shape[0], bool)
    free[list(assembly.clamped)] = False
    dv[~free], dx[~free] = 0.0, 0.0
    if plane_normal is not None:
        normal = np.asarray(plane_normal, float) / np.linalg.norm(plane_normal)
        dv -= np.outer(dv @ normal, normal)
        dx -= np.outer(dx @ normal, normal)
    return assembly.with_state(assembly.positions + dx, assembly.directions, assembly.velocities + dv,
                               assembly.angular_velocities)
