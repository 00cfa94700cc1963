"""The input of every simulation: a set of identical magnetic spheres, in SI units, validated."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.distance import pdist, squareform

from .errors import InputError, require
from .units import DEFAULT_DENSITY, SphereUnits

#: Relative overlap of two initial spheres (fraction of the diameter) that is still read as touching.
TOUCHING_TOLERANCE = 1e-6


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
    """Identical uniformly magnetised spheres: state and material, all SI.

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
        require(np.isfinite(self.allowed_overlap) and 0 <= self.allowed_overlap < 2 * self.radius, "allowed_overlap",
                f"in [0, 2 * radius = {2 * self.radius:g}) (m)", self.allowed_overlap)
        self._check_overlaps()

    def _check_overlaps(self):
        if self.n_spheres < 2:
            return
        distances = squareform(pdist(self.positions))
        np.fill_diagonal(distances, np.inf)
        i, j = np.unravel_index(np.argmin(distances), distances.shape)
        closest = 2.0 * self.radius - self.allowed_overlap
        if distances[i, j] < closest * (1.0 - TOUCHING_TOLERANCE):
            raise InputError(
                f"positions: spheres {min(i, j)} and {max(i, j)} overlap (centre distance {distances[i, j]:.6g} m "
                f"< {closest:.6g} m); initial centres must be at least 2 * radius - allowed_overlap apart")

    @property
    def n_spheres(self) -> int:
        return self.positions.shape[0]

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
