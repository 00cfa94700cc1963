r"""The classical planar elastica, clamped at both ends, compressed by a given end shortening.

An inextensible rod of length ``L`` and bending stiffness ``K``, arc length ``s``, tangent angle ``theta(s)``:

.. math:: K\theta'' = -P\sin\theta + Q\cos\theta,\qquad x' = \cos\theta,\quad y' = \sin\theta,

with ``P`` the compressive end force along the line of the clamps and ``Q`` the transverse one. Clamped-clamped
ends: ``theta(0) = theta(L) = 0``, ``x(0) = y(0) = 0``, ``x(L) = L - dL``, ``y(L) = 0``. The first symmetric mode
(the branch from Euler's ``P = 4 pi^2 K / L^2``) has ``Q = 0`` and is a full period of the elastica wave, so
exactly (elliptic modulus ``k = sin(theta_max / 2)``, complete integrals ``K(k)``, ``E(k)``)

.. math:: \frac{P L^2}{K} = 16\,\mathrm{K}(k)^2,\qquad \frac{dL}{L} = 2 - 2\frac{\mathrm{E}(k)}{\mathrm{K}(k)}.

:func:`clamped_elastica` solves the boundary-value problem with ``scipy.integrate.solve_bvp`` (continuation in
``dL`` from the linear mode); :func:`clamped_elastica_exact` is the closed form above, its independent check.
Lengths in any unit (the solver works with ``L = 1``), forces in ``K / L^2``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_bvp, trapezoid
from scipy.optimize import brentq
from scipy.special import ellipe, ellipk

from omm_magnets.errors import InputError, require

#: The clamped-clamped rod's first buckling load, ``P L^2 / K = 4 pi^2``.
EULER_CLAMPED = 4.0 * math.pi**2
#: End shortening at which the first symmetric mode touches itself (the loop closes at the midpoint), dL/L.
MAX_COMPRESSION = 0.9


@dataclass(frozen=True)
class ElasticaShape:
    """One solution: ``s``, ``x``, ``y``, ``theta`` on a grid (units of ``L``) and the end force ``P L^2 / K``."""

    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    force: float
    compression: float

    def bending_energy(self) -> float:
        """``(1/2) int theta'^2 ds`` in ``K / L``."""
        curvature = np.gradient(self.theta, self.s)
        return 0.5 * float(trapezoid(curvature**2, self.s))


def clamped_elastica_exact(compression: float) -> tuple[float, float]:
    """``(P L^2 / K, theta_max)`` of the first symmetric mode at ``dL / L = compression`` (closed form)."""
    require(0 < compression < 2, "compression", "an end shortening dL/L in (0, 2)", compression)

    def shortening(m):
        return 2.0 - 2.0 * ellipe(m) / ellipk(m) - compression
    m = brentq(shortening, 1e-16, 1 - 1e-16, xtol=1e-15)
    return 16.0 * ellipk(m) ** 2, 2.0 * math.asin(math.sqrt(m))


def _equations(s, y, p):
    theta, kappa, _x, _y = y
    force, transverse = p
    return np.vstack([kappa, -force * np.sin(theta) + transverse * np.cos(theta), np.cos(theta), np.sin(theta)])


def _solve(compression, guess_s, guess_y, guess_p, tol):
    def boundary(ya, yb, p):
        return np.array([ya[0], yb[0], ya[2], ya[3], yb[2] - (1.0 - compression), yb[3]])
    solution = solve_bvp(_equations, boundary, guess_s, guess_y, p=guess_p, tol=tol, max_nodes=100000)
    if not solution.success:
        raise InputError(f"compression: the elastica solver did not converge at dL/L = {compression:g} "
                         f"({solution.message})")
    return solution


def clamped_elastica(compressions, n_points: int = 201, tol: float = 1e-8, step: float = 0.05) -> list:
    """Shapes of the clamped-clamped elastica at each end shortening ``dL / L`` in ``compressions``.

    Follows the first symmetric mode from the linear one (``theta = A sin 2 pi s``) by continuation in steps of
    at most ``step``; valid up to :data:`MAX_COMPRESSION`, where the rod first touches itself.
    """
    targets = sorted(float(c) for c in np.atleast_1d(compressions))
    for c in targets:
        require(0 < c < MAX_COMPRESSION, "compression", f"an end shortening dL/L in (0, {MAX_COMPRESSION})", c)
    s = np.linspace(0.0, 1.0, n_points)
    start = min(targets[0], 0.01)
    amplitude = 2.0 * math.sqrt(start)          # linear mode: dL/L = A^2 / 4 for theta = A sin 2 pi s
    y = np.vstack([amplitude * np.sin(2 * math.pi * s), 2 * math.pi * amplitude * np.cos(2 * math.pi * s),
                   s * (1 - start), amplitude / (2 * math.pi) * (1 - np.cos(2 * math.pi * s))])
    p = np.array([EULER_CLAMPED, 0.0])
    shapes, current = [], start
    path = sorted({round(c, 12) for c in np.arange(start, targets[-1], step)} | set(targets))
    for c in path:
        solution = _solve(c, s, y, p, tol)
        s, y, p = solution.x, solution.y, solution.p
        current = c
        if current in targets:
            grid = np.linspace(0.0, 1.0, n_points)
            values = solution.sol(grid)
            shapes.append(ElasticaShape(grid, values[2], values[3], values[0], float(p[0]), current))
    return shapes


def _continued(compressions, n_points, tol, step=0.05, start=None):
    """Solutions (``solve_bvp`` objects) along the first symmetric mode at increasing ``compressions``.

    ``start``: ``(compression, solution)`` to continue from (default: the linear mode at ``min(c, 0.01)``).
    """
    targets = sorted(float(c) for c in compressions)
    if start is None:
        c0 = min(targets[0], 0.01)
        s = np.linspace(0.0, 1.0, n_points)
        amplitude = 2.0 * math.sqrt(c0)
        y = np.vstack([amplitude * np.sin(2 * math.pi * s), 2 * math.pi * amplitude * np.cos(2 * math.pi * s),
                       s * (1 - c0), amplitude / (2 * math.pi) * (1 - np.cos(2 * math.pi * s))])
        p = np.array([EULER_CLAMPED, 0.0])
    else:
        c0, solution = start
        s, y, p = solution.x, solution.y, solution.p
    path = sorted({round(c, 12) for c in np.arange(c0, targets[-1], step)} | set(targets))
    out = {}
    for c in path:
        solution = _solve(c, s, y, p, tol)
        s, y, p = solution.x, solution.y, solution.p
        if c in targets:
            out[c] = solution
    return [out[c] for c in targets]


def nearest_approach(compression_or_solution, exclude: float, n_points: int = 2001, tol: float = 1e-8) -> float:
    """Smallest distance (units of ``L``) between two points of the rod more than ``exclude`` apart along it.

    ``compression_or_solution``: ``dL / L`` (solved here) or a ``solve_bvp`` solution of the first mode. Points
    close along the rod are always close in space (the chord of an arc ``exclude`` is nearly ``exclude``), so
    ``exclude`` must exceed the distance looked for.
    """
    solution = compression_or_solution
    if not hasattr(solution, "sol"):
        solution = _continued([float(compression_or_solution)], 201, tol)[0]
    s = np.linspace(0.0, 1.0, n_points)
    values = solution.sol(s)
    points = np.stack([values[2], values[3]], axis=1)
    distance = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    apart = np.abs(s[:, None] - s[None, :]) > exclude
    return float(distance[apart].min())


def self_contact_compression(thickness: float, exclude: float | None = None, tolerance: float = 1e-6,
                             tol: float = 1e-8) -> float:
    """End shortening ``dL / L`` at which a rod of diameter ``thickness`` (units of ``L``) first touches itself.

    The first symmetric mode closes a loop as it is compressed; contact is the first compression where two points
    more than ``exclude`` apart along the rod (default ``2 thickness``: beyond the next neighbour of a chain of
    spheres of that diameter) come within ``thickness``. Found by a scan in steps of 0.01 along the branch, then
    bisection, each solve continued from the last one below contact.
    """
    require(0 < thickness < 0.5, "thickness", "a rod diameter over its length in (0, 0.5)", thickness)
    exclude = 2.0 * thickness if exclude is None else exclude
    grid = [round(c, 12) for c in np.arange(0.05, MAX_COMPRESSION, 0.01)]
    solutions = _continued(grid, 201, tol, step=0.01)
    below = None
    for c, solution in zip(grid, solutions):
        if nearest_approach(solution, exclude) <= thickness:
            break
        below = (c, solution)
    else:
        return math.nan
    require(below is not None, "thickness", "thin enough that the rod is free of contact at dL/L = 0.05", thickness)
    low, high = below[0], c
    while high - low > tolerance:
        mid = 0.5 * (low + high)
        solution = _continued([mid], 201, tol, start=below)[0]
        if nearest_approach(solution, exclude) <= thickness:
            high = mid
        else:
            low, below = mid, (mid, solution)
    return 0.5 * (low + high)
