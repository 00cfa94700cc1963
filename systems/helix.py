r"""Helical cylinders of touching spheres (paper section 4b), natural units (radius 1, contact distance 2).

Sphere ``k`` sits on the circular helix

.. math::

    r_k = \bigl(R\cos k\theta,\; R\sin k\theta,\; k h\bigr),

with ``R`` the radius of the cylinder through the centres, ``theta`` the twist per sphere and ``h`` the rise per
sphere. With ``N`` spheres a turn, sphere ``k`` touches ``k +- 1``, ``k +- N`` and ``k +- (N + 1)``: the chord lengths

.. math::

    d_m^2 = 4R^2\sin^2\frac{m\theta}{2} + m^2h^2

must satisfy ``d_1 = d_N = d_{N+1} = 2``. These three equations fix ``(R, theta, h)`` (see :func:`contact_helix`). For large
``N`` the helix is the triangular lattice of spacing 2 rolled up with circumference vector ``C = N b - e`` (``b`` the
chain step, ``e`` the step ``b`` turned by 120 degrees), ``|C| = 2 sqrt(N^2 + N + 1)``.
``N = 2`` is the Boerdijk-Coxeter helix (each sphere touching ``k +- 1, 2, 3``).

Dipoles are placed along the tangent of the continuous helix through the centres,
``t = (-R theta sin k theta, R theta cos k theta, h) / sqrt(R^2 theta^2 + h^2)``, the natural generalisation of the
ring's tangent dipoles; :func:`helix_directions` also takes another pitch of the dipoles (angle out of the horizontal
plane) for the relaxed, screw-symmetric arrangement.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from omm_magnets.errors import require

CONTACT = 2.0  # centre distance of touching spheres, units of a


@dataclass(frozen=True)
class ContactHelix:
    """Geometry of the contacting helix with ``n_per_turn`` spheres a turn (lengths in units of a).

    Attributes
    ----------
    n_per_turn : int
        ``N``, spheres per turn (>= 2).
    radius : float
        ``R``, distance of the centres from the axis.
    twist : float
        ``theta``, azimuthal step per sphere, rad (``N theta < 2 pi < (N + 1) theta``).
    rise : float
        ``h``, axial step per sphere.
    """

    n_per_turn: int
    radius: float
    twist: float
    rise: float

    @property
    def tangent_pitch(self) -> float:
        """Angle of the helix tangent out of the plane normal to the axis, rad: ``atan(h / (R theta))``."""
        return float(np.arctan2(self.rise, self.radius * self.twist))

    def chord(self, m):
        """Distance ``d_m`` between spheres ``k`` and ``k + m`` (units of a)."""
        m = np.asarray(m, dtype=float)
        return np.sqrt(4.0 * self.radius**2 * np.sin(0.5 * m * self.twist) ** 2 + (m * self.rise) ** 2)


def _radius_and_rise(twist, n):
    """``(R^2, h^2)`` from ``d_1 = d_N = 2`` at a given twist (either may come out negative: no helix)."""
    s1 = np.sin(0.5 * twist) ** 2
    radius_sq = (n * n - 1.0) / (n * n * s1 - np.sin(0.5 * n * twist) ** 2)
    return radius_sq, CONTACT**2 - 4.0 * radius_sq * s1


def _third_contact_residual(twist, n):
    """``d_{N+1}^2 - 4`` once ``d_1 = d_N = 2`` hold."""
    radius_sq, rise_sq = _radius_and_rise(twist, n)
    return 4.0 * radius_sq * np.sin(0.5 * (n + 1) * twist) ** 2 + (n + 1) ** 2 * rise_sq - CONTACT**2


def contact_helix(n_per_turn: int) -> ContactHelix:
    """Solve ``d_1 = d_N = d_{N+1} = 2`` for the helix with ``N`` spheres a turn.

    ``d_1 = d_N = 2`` give ``R^2 = (N^2 - 1) / (N^2 sin^2(theta/2) - sin^2(N theta/2))`` and
    ``h^2 = 4 - 4 R^2 sin^2(theta/2)``; the remaining equation ``d_{N+1} = 2`` is a root in the twist, bracketed in
    ``(2 pi/(N+1), 2 pi/N)`` (sphere ``k + N`` short of a full turn, ``k + N + 1`` past it) and found by Brent's
    method to machine precision. Exactly one root with ``R^2, h^2 > 0`` must exist. Raises
    :class:`~omm_magnets.errors.InputError` if ``N < 2``. The result is checked to be a packing: no pair closer
    than contact (to 1e-12).
    """
    require(isinstance(n_per_turn, (int, np.integer)) and n_per_turn >= 2, "n (spheres per turn)",
            "an integer >= 2", n_per_turn)
    n = int(n_per_turn)
    lo, hi = 2.0 * np.pi / (n + 1), 2.0 * np.pi / n
    grid = np.linspace(lo, hi, 2001)[1:-1]
    radius_sq, rise_sq = _radius_and_rise(grid, n)
    valid = (radius_sq > 0) & (rise_sq > 0)
    residual = np.where(valid, _third_contact_residual(grid, n), np.nan)
    change = np.flatnonzero(valid[:-1] & valid[1:] & (np.sign(residual[:-1]) != np.sign(residual[1:])))
    if len(change) != 1:
        raise RuntimeError(f"contact helix for N = {n}: expected one root of d_(N+1) = 2, found {len(change)}")
    i = change[0]
    twist = brentq(_third_contact_residual, grid[i], grid[i + 1], args=(n,), xtol=1e-16, rtol=1e-15)
    radius_sq, rise_sq = _radius_and_rise(twist, n)
    radius, twist, rise = _newton_polish(np.array([np.sqrt(radius_sq), twist, np.sqrt(rise_sq)]), n)
    helix = ContactHelix(n, radius, twist, rise)
    _check_packing(helix)
    return helix


def _newton_polish(x, n, steps=3):
    """Newton steps on all three equations ``d_m^2 = 4``: the closed form for ``R^2`` loses digits to cancellation
    at large ``N`` (``N^2 sin^2(theta/2) ~ sin^2(N theta/2)``), the direct residuals do not."""
    m = np.array([1.0, n, n + 1.0])
    for _ in range(steps):
        radius, twist, rise = x
        residual = 4.0 * radius**2 * np.sin(0.5 * m * twist) ** 2 + (m * rise) ** 2 - CONTACT**2
        jacobian = np.stack([8.0 * radius * np.sin(0.5 * m * twist) ** 2,
                             2.0 * radius**2 * m * np.sin(m * twist),
                             2.0 * m**2 * rise], axis=1)
        x = x - np.linalg.solve(jacobian, residual)
    return float(x[0]), float(x[1]), float(x[2])


def _check_packing(helix: ContactHelix) -> None:
    n = helix.n_per_turn
    # Within a few turns every closer pair would show up; beyond that the rise keeps spheres apart.
    m = np.arange(1, 4 * (n + 2))
    closest = helix.chord(m).min()
    if closest < CONTACT * (1.0 - 1e-12):
        raise RuntimeError(f"contact helix for N = {n} overlaps: closest pair {closest:.15g} < 2")
    if not (n * helix.twist < 2.0 * np.pi < (n + 1) * helix.twist):
        raise RuntimeError(f"contact helix for N = {n} has twist {helix.twist} outside (2pi/(N+1), 2pi/N)")


def helix_positions(helix: ContactHelix, p: int):
    """Centres of spheres ``k = 0 .. p-1`` on the helix, shape (p, 3), units of a."""
    k = np.arange(p, dtype=float)
    phi = k * helix.twist
    return np.stack([helix.radius * np.cos(phi), helix.radius * np.sin(phi), k * helix.rise], axis=1)


def helix_directions(helix: ContactHelix, p: int, pitch: float | None = None):
    """Unit dipoles ``cos(psi) e_phi + sin(psi) e_z`` at spheres ``0 .. p-1``, shape (p, 3).

    Parameters
    ----------
    pitch : float or None
        ``psi``, rad, the dipoles' angle out of the plane normal to the axis; ``None`` gives the helix tangent,
        ``psi = atan(h / (R theta))``.
    """
    psi = helix.tangent_pitch if pitch is None else float(pitch)
    phi = np.arange(p, dtype=float) * helix.twist
    return np.stack([-np.cos(psi) * np.sin(phi), np.cos(psi) * np.cos(phi), np.full(p, np.sin(psi))], axis=1)


def finite_helix(n_per_turn: int, p: int, pitch: float | None = None):
    """``(positions, directions)`` of ``p`` spheres wound on the contact helix with ``n_per_turn`` a turn."""
    require(isinstance(p, (int, np.integer)) and p >= 1, "p (spheres in the helix)", "an integer >= 1", p)
    helix = contact_helix(n_per_turn)
    return helix_positions(helix, p), helix_directions(helix, p, pitch)
