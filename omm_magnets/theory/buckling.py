r"""Buckling of a heavy vertical column of magnetic spheres: exact threshold of the discrete chain.

Model (natural units: length ``a``, energy ``E0 = B^2 a^3 / mu0``)
------------------------------------------------------------------
``N`` touching spheres in the vertical ``xz`` plane. Sphere 0 is clamped: its centre sits at the origin and its
dipole points straight up. Contacts are held, so the centres follow from the bond angles ``theta_l`` (from the
vertical) of bonds ``l = 1 .. N-1``,

.. math::  x_k = \sum_{l \le k} 2 \sin\theta_l, \qquad z_k = \sum_{l \le k} 2\cos\theta_l ,

and each free dipole has its own angle ``phi_k`` from the vertical, ``m_k = (sin phi_k, cos phi_k)``. The
generalized coordinates are ``q = (theta_1 .. theta_{N-1}, phi_1 .. phi_{N-1})``. The energy is

.. math::

    E(q) = \sum_{i<j} U_{ij} + \frac{4\pi}{3} G \sum_k z_k ,
    \qquad
    U_{ij} = -\frac{k}{2}\left[\frac{\cos(\phi_i-\phi_j)}{r^3}
             + 3\,\frac{\cos s\,(Z^2-X^2) + 2\sin s\,XZ}{r^5}\right],

with ``k = 4 pi / 9``, ``(X, Z) = r_j - r_i``, ``s = phi_i + phi_j``: the point-dipole pair energy
``k [m_i.m_j - 3 (m_i.r^)(m_j.r^)] / r^3`` written with angles. The gravitational term is ``m g z`` of each
sphere divided by ``E0``: ``(4 pi a^3 rho / 3) g (a z) mu0 / (B^2 a^3) = (4 pi / 3) G z``.

Linear stability
----------------
The straight column ``q = 0`` is an equilibrium for every ``G`` (mirror symmetry ``x -> -x``). Its Hessian is
``H(G) = H_mag + G H_grav``, with ``H_grav = -(8 pi / 3) diag(N - l)`` on the bond angles and zero on the dipole
angles. Eliminating the dipole angles (their block of ``H_mag`` is positive definite: a dipole alone in the
straight chain's field is stable) leaves the bending stiffness matrix
``S = H_tt - H_tp H_pp^-1 H_pt``, and the column loses stability at the smallest eigenvalue of the symmetric
generalized problem ``S v = G_c D v`` with ``D = (8 pi / 3) diag(N - l)``: an exact threshold, no search.

Derivatives are exact: each pair energy is differentiated with hyper-dual numbers (no truncation error), and the
chain rule to the bond angles is applied in closed form.

Three-dimensional modes
-----------------------
The straight column is symmetric under the mirrors ``x -> -x`` and ``y -> -y`` and under rotations about ``z``,
and the energy is built only from dot products of ``r`` and ``m`` (so every orthogonal map of both leaves it
unchanged). Second-order energy terms coupling an ``x`` deflection to a ``y`` deflection change sign under
``y -> -y`` and must vanish; the quarter turn maps the ``xz`` block onto the ``yz`` block. The 3D Hessian is
therefore two copies of the planar one: every planar threshold is a doubly degenerate 3D threshold and no
out-of-plane mode goes first. (A point dipole has no spin degree of freedom about its own axis, so there is
no twist mode.) :func:`critical_g_3d` checks this numerically with a finite-difference 3D Hessian.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.optimize

from omm_magnets.units import DIPOLE_PREFACTOR_NATURAL
from omm_magnets.dipolar import dipole_energy
from omm_magnets.theory.constants import ZETA3, K_EFF_NATURAL, PAPER_PREFACTOR, GREENHILL_CONSTANT

#: Gravitational energy per sphere per unit height, in E0 / a per unit G: ``(4 pi / 3) G z``.
GRAVITY_COEFFICIENT = 4.0 * math.pi / 3.0


def paper_prefactor_from_theory() -> float:
    r"""``N_c G^(1/3)`` from Greenhill's constant and the paper's ``K_eff``.

    With ``L = 2 a N`` and ``rho_l = 2 pi rho a^2 / 3``,
    ``(2N)^3 = 7.8373 K_eff / (rho_l g a^3) = 7.8373 (zeta(3) + 1/6) / (12 G)``, so
    ``N_c = 0.5 [7.8373 (zeta(3) + 1/6) / 12]^(1/3) G^(-1/3) = 0.4816 G^(-1/3)``.
    """
    return 0.5 * (GREENHILL_CONSTANT * (ZETA3 + 1.0 / 6.0) / 12.0) ** (1.0 / 3.0)


def paper_critical_g(n, prefactor: float = PAPER_PREFACTOR):
    """The paper's critical ``G`` for ``n`` spheres: ``G_c = (0.4817 / n)^3`` (dimensionless)."""
    return (prefactor / np.asarray(n, dtype=float)) ** 3


# --------------------------------------------------------------------------------------------------------------
# Hyper-dual numbers: f(a + b e1 + c e2 + d e1 e2) = f(a) + f'(a) b e1 + f'(a) c e2 + (f'(a) d + f''(a) b c) e1 e2,
# so one evaluation seeded with e1 along q_p and e2 along q_q returns d2E/dq_p dq_q exactly.
# --------------------------------------------------------------------------------------------------------------
class HyperDual:
    """Array of hyper-dual numbers ``a + b e1 + c e2 + d e1 e2`` (``e1^2 = e2^2 = 0``), numpy broadcasting."""

    __slots__ = ("a", "b", "c", "d")

    def __init__(self, a, b=0.0, c=0.0, d=0.0):
        self.a, self.b, self.c, self.d = a, b, c, d

    @staticmethod
    def _lift(other):
        return other if isinstance(other, HyperDual) else HyperDual(other)

    def __add__(self, other):
        o = self._lift(other)
        return HyperDual(self.a + o.a, self.b + o.b, self.c + o.c, self.d + o.d)

    __radd__ = __add__

    def __sub__(self, other):
        o = self._lift(other)
        return HyperDual(self.a - o.a, self.b - o.b, self.c - o.c, self.d - o.d)

    def __rsub__(self, other):
        return self._lift(other) - self

    def __neg__(self):
        return HyperDual(-self.a, -self.b, -self.c, -self.d)

    def __mul__(self, other):
        o = self._lift(other)
        return HyperDual(self.a * o.a, self.a * o.b + self.b * o.a, self.a * o.c + self.c * o.a,
                         self.a * o.d + self.b * o.c + self.c * o.b + self.d * o.a)

    __rmul__ = __mul__

    def apply(self, f, df, d2f):
        """``f(self)`` given ``f``, ``f'`` and ``f''`` evaluated at the real part."""
        fp = df(self.a)
        return HyperDual(f(self.a), fp * self.b, fp * self.c, fp * self.d + d2f(self.a) * self.b * self.c)

    def power(self, p: float):
        return self.apply(lambda x: x**p, lambda x: p * x ** (p - 1), lambda x: p * (p - 1) * x ** (p - 2))


def _sin(x):
    return x.apply(np.sin, np.cos, lambda t: -np.sin(t)) if isinstance(x, HyperDual) else np.sin(x)


def _cos(x):
    return x.apply(np.cos, lambda t: -np.sin(t), lambda t: -np.cos(t)) if isinstance(x, HyperDual) else np.cos(x)


def _power(x, p):
    return x.power(p) if isinstance(x, HyperDual) else x**p


def pair_energy(X, Z, phi_i, phi_j, prefactor=DIPOLE_PREFACTOR_NATURAL):
    r"""Planar point-dipole pair energy ``U(X, Z, phi_i, phi_j)`` (E0), separation ``(X, Z) = r_j - r_i`` (a).

    ``U = -(k/2) [cos(phi_i - phi_j) / r^3 + 3 (cos s (Z^2 - X^2) + 2 sin s X Z) / r^5]``, ``s = phi_i + phi_j``,
    angles from the vertical ``z`` axis (rad). Works on floats, arrays and :class:`HyperDual`.
    """
    r2 = X * X + Z * Z
    s = phi_i + phi_j
    aligned = _cos(phi_i - phi_j) * _power(r2, -1.5)
    axial = (_cos(s) * (Z * Z - X * X) + 2.0 * _sin(s) * X * Z) * _power(r2, -2.5)
    return -0.5 * prefactor * (aligned + 3.0 * axial)


def _pair_derivatives(X, Z, phi_i, phi_j, prefactor):
    """Value, gradient (npairs, 4) and Hessian (npairs, 4, 4) of :func:`pair_energy` in ``(X, Z, phi_i, phi_j)``."""
    local = np.stack([X, Z, phi_i, phi_j])                       # (4, npairs)
    eye = np.eye(4)
    # Seed e1 along local variable p and e2 along q for all 16 (p, q) at once: batch axes (p, q, pair).
    b = np.broadcast_to(eye[:, None, :, None], (4, 4, 4, local.shape[1]))
    c = np.broadcast_to(eye[None, :, :, None], (4, 4, 4, local.shape[1]))
    args = [HyperDual(local[v], b[:, :, v], c[:, :, v], 0.0) for v in range(4)]
    u = pair_energy(*args, prefactor=prefactor)
    value = np.broadcast_to(u.a, u.d.shape)[0, 0]
    gradient = u.b[:, 0].T                                        # (npairs, 4)
    hessian = np.moveaxis(u.d, -1, 0)                             # (npairs, 4, 4)
    return value, gradient, hessian


# --------------------------------------------------------------------------------------------------------------
# The column in generalized coordinates
# --------------------------------------------------------------------------------------------------------------
def column_geometry(n: int, q):
    """Centres ``(n, 2)`` as ``(x, z)`` and dipole angles ``(n,)`` of the clamped column at coordinates ``q``.

    Parameters
    ----------
    n : int
        Number of spheres, the clamped one included (>= 2).
    q : (2 (n-1),) or (2 n - 1,) array
        Bond angles ``theta_1 .. theta_{n-1}`` then dipole angles ``phi_1 .. phi_{n-1}``, rad from the vertical;
        with ``2 n - 1`` entries the base's dipole angle ``phi_0`` is a coordinate too (a base held by a finite
        rotational stiffness, ``base_stiffness`` of :func:`column_derivatives`), ``phi_0 .. phi_{n-1}``.
    """
    q = np.asarray(q, dtype=float)
    theta, phi = q[: n - 1], q[n - 1:]
    x = np.concatenate([[0.0], np.cumsum(2.0 * np.sin(theta))])
    z = np.concatenate([[0.0], np.cumsum(2.0 * np.cos(theta))])
    return np.stack([x, z], axis=1), (phi if len(phi) == n else np.concatenate([[0.0], phi]))


def column_energy(n: int, q, g: float, prefactor=DIPOLE_PREFACTOR_NATURAL) -> float:
    """Total energy ``E(q)`` (E0) of the clamped column: all-pairs dipole energy plus ``(4 pi/3) G sum z_k``."""
    centres, phi = column_geometry(n, q)
    i, j = np.triu_indices(n, 1)
    sep = centres[j] - centres[i]
    dipolar = pair_energy(sep[:, 0], sep[:, 1], phi[i], phi[j], prefactor).sum()
    return float(dipolar + GRAVITY_COEFFICIENT * g * centres[:, 1].sum())


@dataclass
class ColumnDerivatives:
    """Energy (E0), gradient and Hessian in ``q`` of the dipolar part and of the gravity part per unit ``G``."""

    magnetic_energy: float
    magnetic_gradient: np.ndarray
    magnetic_hessian: np.ndarray
    gravity_energy: float          # per unit G
    gravity_gradient: np.ndarray   # per unit G
    gravity_hessian: np.ndarray    # per unit G

    def energy(self, g):
        return self.magnetic_energy + g * self.gravity_energy

    def gradient(self, g):
        return self.magnetic_gradient + g * self.gravity_gradient

    def hessian(self, g):
        return self.magnetic_hessian + g * self.gravity_hessian


def column_derivatives(n: int, q, prefactor=DIPOLE_PREFACTOR_NATURAL, max_separation=None,
                       base_stiffness: float = math.inf) -> ColumnDerivatives:
    r"""Exact energy, gradient and Hessian of the clamped column at ``q`` (see module docstring).

    The pair energies are differentiated in their local variables ``(X_ij, Z_ij, phi_i, phi_j)`` with hyper-dual
    numbers; ``X_ij = sum_{i<l<=j} 2 sin theta_l`` (likewise ``Z`` with ``cos``) carries the chain rule:
    ``H_q = J^T H_local J + sum (dE/dX) d2X/dtheta^2 + ...`` where the second derivatives of ``X``, ``Z`` are
    diagonal in ``theta``. ``max_separation`` (int or None) keeps only pairs with ``j - i <= max_separation``:
    a diagnostic that measures how much of the stiffness comes from beyond nearest neighbours.

    ``base_stiffness`` ``k_b`` (E0 / rad^2): the clamp holds the base's dipole vertical; a finite ``k_b`` lets it
    turn against the restoring energy ``(k_b / 2) phi_0^2`` (a base that is not an ideal clamp), and ``q`` then
    has ``2 n - 1`` entries with ``phi_0`` first among the dipole angles (:func:`column_geometry`). ``k_b = 0`` is
    a freely pivoting base: the straight column is then an inverted pendulum (a zero mode at ``G = 0``).
    """
    q = np.asarray(q, dtype=float)
    nb = n - 1
    free_base = math.isfinite(base_stiffness)
    if free_base and not base_stiffness >= 0:
        raise ValueError(f"base_stiffness must be >= 0 (E0 / rad^2) or inf (an ideal clamp), got {base_stiffness}")
    n_phi = n if free_base else nb
    theta = q[:nb]
    centres, phi = column_geometry(n, q)
    i, j = np.triu_indices(n, 1)
    if max_separation is not None:
        keep = (j - i) <= max_separation
        i, j = i[keep], j[keep]
    sep = centres[j] - centres[i]
    value, grad_local, hess_local = _pair_derivatives(sep[:, 0], sep[:, 1], phi[i], phi[j], prefactor)

    # Bond l (1-based, joining spheres l-1 and l) lies between spheres i and j when i < l <= j.
    bonds = np.arange(1, n)
    between = (i[:, None] < bonds[None, :]) & (bonds[None, :] <= j[:, None])      # (npairs, nb)
    jac = np.zeros((len(i), 4, nb + n_phi))
    jac[:, 0, :nb] = between * (2.0 * np.cos(theta))
    jac[:, 1, :nb] = between * (-2.0 * np.sin(theta))
    # With an ideal clamp phi_0 is held: sphere 0 contributes no dipole coordinate.
    rows = np.arange(len(i))
    first = 0 if free_base else 1
    free_i, free_j = i >= first, j >= first
    jac[rows[free_i], 2, nb + i[free_i] - first] = 1.0
    jac[rows[free_j], 3, nb + j[free_j] - first] = 1.0

    gradient = np.einsum("pa,pam->m", grad_local, jac)
    hessian = np.einsum("pam,pab,pbn->mn", jac, hess_local, jac, optimize=True)
    curvature = (grad_local[:, 0, None] * (-2.0 * np.sin(theta)) + grad_local[:, 1, None] * (-2.0 * np.cos(theta)))
    hessian[:nb, :nb] += np.diag((between * curvature).sum(axis=0))

    # Gravity per unit G: (4 pi/3) sum_k z_k, and z_k depends on bonds l <= k, so bond l carries n - l spheres.
    above = n - bonds
    grav_grad = np.zeros(nb + n_phi)
    grav_grad[:nb] = -GRAVITY_COEFFICIENT * 2.0 * np.sin(theta) * above
    grav_hess = np.zeros((nb + n_phi, nb + n_phi))
    grav_hess[:nb, :nb] = np.diag(-GRAVITY_COEFFICIENT * 2.0 * np.cos(theta) * above)
    energy = float(value.sum())
    if free_base:                      # the base's holding spring (k_b / 2) phi_0^2
        energy += 0.5 * base_stiffness * phi[0] ** 2
        gradient[nb] += base_stiffness * phi[0]
        hessian[nb, nb] += base_stiffness
    return ColumnDerivatives(energy, gradient, 0.5 * (hessian + hessian.T),
                             float(GRAVITY_COEFFICIENT * centres[:, 1].sum()), grav_grad, grav_hess)


# --------------------------------------------------------------------------------------------------------------
# Method 1: linear stability of the straight column
# --------------------------------------------------------------------------------------------------------------
@dataclass
class StabilityResult:
    """Exact threshold of the straight column.

    ``g_c``: critical G; ``g_c_n3``: ``G_c N^3``; ``n_c_prefactor``: ``N G_c^(1/3)`` (the paper's 0.4817);
    ``mode``: the buckling mode's bond and dipole angles, normalised to unit tip slope... (see ``mode_theta``).
    """

    n: int
    g_c: float
    higher_g: np.ndarray = field(repr=False)
    mode_theta: np.ndarray = field(repr=False)
    mode_phi: np.ndarray = field(repr=False)

    @property
    def g_c_n3(self) -> float:
        return self.g_c * self.n**3

    @property
    def n_c_prefactor(self) -> float:
        return self.n * self.g_c ** (1.0 / 3.0)

    @property
    def paper_g_c(self) -> float:
        return float(paper_critical_g(self.n))

    def as_dict(self) -> dict:
        return {"n": self.n, "G_c": self.g_c, "G_c_N3": self.g_c_n3, "N_Gc_cuberoot": self.n_c_prefactor,
                "paper_G_c": self.paper_g_c, "paper_G_c_N3": PAPER_PREFACTOR**3,
                "relative_difference_G_c": self.g_c / self.paper_g_c - 1.0,
                "second_G": float(self.higher_g[0]) if len(self.higher_g) else None}


def tangent_map(n: int) -> np.ndarray:
    """Linear map ``phi = T theta`` that holds each free dipole along the chain's local tangent.

    Sphere ``k`` (1 <= k < n-1) takes the mean of its two bond angles (the tangent of the circle through its
    neighbours, as in a ring); the top sphere takes its only bond's angle.
    """
    nb = n - 1
    t = np.zeros((nb, nb))
    for k in range(1, n):
        if k < n - 1:
            t[k - 1, k - 1] = t[k - 1, k] = 0.5
        else:
            t[k - 1, k - 1] = 1.0
    return t


def bending_stiffness_matrix(n: int, dipoles: str = "free", prefactor=DIPOLE_PREFACTOR_NATURAL,
                             max_separation=None, base_stiffness: float = math.inf):
    """Magnetic stiffness of the straight column on the bond angles (E0 / rad^2) and the dipole map ``phi = P theta``.

    ``dipoles='free'``: the dipole angles relax (Schur complement ``H_tt - H_tp H_pp^-1 H_pt``), the exact model.
    ``dipoles='tangent'``: each dipole is held along the local tangent (:func:`tangent_map`), which measures what
    the dipoles' freedom to tilt off the tangent is worth.
    """
    free_base = math.isfinite(base_stiffness)
    if free_base and dipoles != "free":
        raise ValueError("a base with finite base_stiffness needs dipoles='free'")
    der = column_derivatives(n, np.zeros(2 * n - 1 if free_base else 2 * (n - 1)), prefactor, max_separation,
                             base_stiffness)
    nb = n - 1
    h = der.magnetic_hessian
    h_tt, h_tp, h_pp = h[:nb, :nb], h[:nb, nb:], h[nb:, nb:]
    if dipoles == "free":
        p = -np.linalg.solve(h_pp, h_tp.T)
    elif dipoles == "tangent":
        p = tangent_map(n)
    else:
        raise ValueError(f"dipoles must be 'free' or 'tangent', got {dipoles!r}")
    stiffness = h_tt + h_tp @ p + p.T @ h_tp.T + p.T @ h_pp @ p
    return 0.5 * (stiffness + stiffness.T), p, der


def critical_g(n: int, dipoles: str = "free", max_separation=None, base_stiffness: float = math.inf
               ) -> StabilityResult:
    """Exact critical ``G`` of the ``n``-sphere clamped column (linear stability, generalized eigenproblem).

    Solves ``S v = G D v`` with ``S`` from :func:`bending_stiffness_matrix` and ``D = -H_grav`` (positive
    diagonal); the smallest eigenvalue is ``G_c``. The mode's dipole angles follow from ``phi = P v``.
    ``base_stiffness`` (E0 / rad^2, default an ideal clamp): see :func:`column_derivatives`.
    """
    if n < 2:
        raise ValueError(f"n must be >= 2, got {n}")
    stiffness, dipole_map, der = bending_stiffness_matrix(n, dipoles, max_separation=max_separation,
                                                          base_stiffness=base_stiffness)
    nb = n - 1
    weight = -der.gravity_hessian[:nb, :nb]
    values, vectors = scipy.linalg.eigh(stiffness, weight)
    theta = vectors[:, 0]
    phi = dipole_map @ theta
    scale = theta[np.argmax(np.abs(theta))]
    return StabilityResult(n, float(values[0]), values[1:], theta / scale, phi / scale)


def critical_g_residual(n: int, dipoles: str = "free") -> float:
    """How well :func:`critical_g`'s eigenpair solves its eigenproblem: ``|S v - G_c D v| / |S v|`` (float64
    rounding, about 1e-15 for the exact hyper-dual Hessian). A measured precision of ``G_c``: the eigenvalue of a
    symmetric-definite problem is no further off than this residual times ``G_c``."""
    stiffness, _, der = bending_stiffness_matrix(n, dipoles)
    weight = -der.gravity_hessian[:n - 1, :n - 1]
    values, vectors = scipy.linalg.eigh(stiffness, weight)
    vector = vectors[:, 0]
    return float(np.linalg.norm(stiffness @ vector - values[0] * (weight @ vector))
                 / np.linalg.norm(stiffness @ vector))


def growth_rate(n: int, g: float, drag: float = 0.0) -> float:
    r"""Growth rate of the fastest linear mode of the straight clamped column (natural units, ``1 / t0`` with
    ``t0 = a sqrt(mu0 rho) / B``): ``sigma > 0`` past the threshold, the slowest decay rate ``< 0`` below it.

    Linearised about ``q = 0`` with the spheres' inertia and a drag that damps velocities and angular velocities
    alike (rate ``gamma``, the :class:`~omm_magnets.terms.Drag` term),

    .. math::  M \ddot q + \gamma M \dot q + H(G) q = 0, \qquad
               M = \begin{pmatrix} 4 m L^T L & 0 \\ 0 & \tfrac{2}{5} m I \end{pmatrix},

    with ``m = 4 pi / 3`` (the sphere's mass in units of ``rho a^3``), ``L`` the lower triangle of ones (sphere
    ``k`` moves sideways by ``2 sum_{l<=k} theta_l``) and ``H(G) = H_mag + G H_grav`` the full Hessian (bond
    and dipole angles; a dipole turns with its sphere). A mode ``q = v exp(lambda t)`` solves
    ``-H v = mu M v`` with ``mu = lambda^2 + gamma lambda``; the largest ``mu`` gives
    ``sigma = (-gamma + sqrt(gamma^2 + 4 mu)) / 2`` (real when ``gamma^2 + 4 mu >= 0``, else ``-gamma/2``: an
    oscillation decaying at half the drag rate). At ``G = G_c`` the largest ``mu`` is 0 and ``sigma = 0``.

    Parameters
    ----------
    n : int
        Spheres, the clamped one included (>= 2).
    g : float
        Magneto-gravitational number ``G = mu0 rho g a / B^2``.
    drag : float
        Drag rate ``gamma`` in units of ``1 / t0`` (``gamma_SI * t0``; >= 0).
    """
    if n < 2:
        raise ValueError(f"n must be >= 2, got {n}")
    der = column_derivatives(n, np.zeros(2 * (n - 1)))
    hessian = der.magnetic_hessian + g * der.gravity_hessian
    nb = n - 1
    lower = np.tril(np.ones((nb, nb)))
    mass_sphere = 4.0 * math.pi / 3.0
    mass = np.zeros((2 * nb, 2 * nb))
    mass[:nb, :nb] = mass_sphere * 4.0 * lower.T @ lower
    mass[nb:, nb:] = 0.4 * mass_sphere * np.eye(nb)
    mu = float(scipy.linalg.eigh(-hessian, mass, eigvals_only=True)[-1])
    discriminant = drag**2 + 4.0 * mu
    return (-drag + math.sqrt(discriminant)) / 2.0 if discriminant >= 0 else -drag / 2.0


def discrete_elastica_critical_g(n: int, stiffness: float = K_EFF_NATURAL) -> float:
    r"""``G_c`` of a chain of ``n`` point masses on rigid links ``2a`` joined by angular springs, clamped at sphere 0.

    Each joint (between consecutive bonds, and between the clamp and bond 1) has spring constant
    ``kappa = K_eff / (2a)`` (E0 / rad^2): the nearest-neighbour, local-bending model with the paper's
    stiffness, so the difference between its threshold and the full dipolar chain isolates the long-range part,
    and the difference between it and Greenhill's constant isolates discreteness.
    """
    nb = n - 1
    kappa = stiffness / 2.0
    # Bending energy (kappa/2) [theta_1^2 + sum_l (theta_{l+1} - theta_l)^2]: the clamp holds theta_0 = 0.
    diff = np.eye(nb) - np.eye(nb, k=-1)
    s = kappa * diff.T @ diff
    weight = np.diag(2.0 * GRAVITY_COEFFICIENT * (n - np.arange(1, n)))
    return float(scipy.linalg.eigh(s, weight, eigvals_only=True)[0])


# --------------------------------------------------------------------------------------------------------------
# 3D check by finite differences (independent of the planar machinery)
# --------------------------------------------------------------------------------------------------------------
def _energy_3d(n: int, q, g: float) -> float:
    """Energy of the clamped column in 3D: bond ``l`` along ``(tx, ty, 1)/norm``, dipole along ``(ux, uy, 1)/norm``."""
    q = np.asarray(q, dtype=float).reshape(2, n - 1, 2)
    def unit(t):
        v = np.column_stack([t[:, 0], t[:, 1], np.ones(len(t))])
        return v / np.linalg.norm(v, axis=1, keepdims=True)
    centres = np.vstack([np.zeros(3), np.cumsum(2.0 * unit(q[0]), axis=0)])
    dipoles = np.vstack([[0.0, 0.0, 1.0], unit(q[1])])
    return float(dipole_energy(centres, dipoles) + GRAVITY_COEFFICIENT * g * centres[:, 2].sum())


def hessian_3d(n: int, g: float, step: float = 1e-3) -> np.ndarray:
    """Fourth-order central finite-difference Hessian of the 3D energy at the straight column (E0 per coordinate^2).

    Truncation error ~ step^4 f^(6) ~ 1e-12; rounding ~ eps E / step^2 ~ 1e-10 relative to E ~ N.
    """
    m = 4 * (n - 1)
    h = np.zeros((m, m))
    offsets = [(-2, 1.0 / 12), (-1, -2.0 / 3), (1, 2.0 / 3), (2, -1.0 / 12)]  # first-derivative stencil
    eye = np.eye(m) * step
    for p in range(m):
        for r in range(p, m):
            total = 0.0
            for a, wa in offsets:
                for b, wb in offsets:
                    total += wa * wb * _energy_3d(n, a * eye[p] + b * eye[r], g)
            h[p, r] = h[r, p] = total / step**2
    return h


def critical_g_3d(n: int, step: float = 1e-3) -> np.ndarray:
    """The lowest thresholds of the 3D column from :func:`hessian_3d` (expected: the planar ones, each twice)."""
    h_mag = hessian_3d(n, 0.0, step)
    h_grav = hessian_3d(n, 1.0, step) - h_mag
    # Reorder so that bond coordinates come first; the dipole block is eliminated as in the planar case.
    m = 4 * (n - 1)
    bond, dip = np.arange(m // 2), np.arange(m // 2, m)
    s = h_mag[np.ix_(bond, bond)] - h_mag[np.ix_(bond, dip)] @ np.linalg.solve(h_mag[np.ix_(dip, dip)],
                                                                               h_mag[np.ix_(dip, bond)])
    w = -h_grav[np.ix_(bond, bond)]
    w = 0.5 * (w + w.T)
    return scipy.linalg.eigh(0.5 * (s + s.T), w, eigvals_only=True)


# --------------------------------------------------------------------------------------------------------------
# Method 2: energy minimisation from a tilted start (the paper's approach)
# --------------------------------------------------------------------------------------------------------------
@dataclass
class RelaxedColumn:
    """Minimum-energy shape reached from the tilted start.

    ``centres`` (n, 2) and ``dipole_angles`` (n,) in natural units (a, rad); ``tip_deflection``: horizontal
    displacement of the top sphere's centre (a); ``buckled``: the top sphere left the straight column's tip,
    sideways (tip deflection) or downwards (a column of 2 folds over its clamped base to hang straight below it,
    tip deflection 0), by more than ``BUCKLING_TOLERANCE``.
    """

    n: int
    g: float
    q: np.ndarray = field(repr=False)
    centres: np.ndarray = field(repr=False)
    dipole_angles: np.ndarray = field(repr=False)
    energy: float
    tip_deflection: float
    buckled: bool
    min_eigenvalue: float
    converged: bool
    min_nonneighbour_gap: float

    def as_dict(self) -> dict:
        return {"n": self.n, "G": self.g, "energy_E0": self.energy, "tip_deflection_a": self.tip_deflection,
                "buckled": self.buckled, "min_hessian_eigenvalue": self.min_eigenvalue,
                "converged": self.converged, "min_nonneighbour_gap_a": self.min_nonneighbour_gap}


#: Tip deflections (in a) below this count as 'straight'. A converged straight state has |x_tip| ~ 1e-12; just
#: above threshold (G/G_c - 1 = 1e-6) the buckled tip moves by ~1e-3 N, so the cut sits far from both.
BUCKLING_TOLERANCE = 1e-6
#: Largest gradient component (E0 / rad) accepted as a converged minimum: energies are O(N) E0, so this is
#: ~1e6 rounding units, while the straight state's residual tilt it allows is 1e-9 / lambda_min.
CONVERGED_GRADIENT = 1e-9


def relax_column(n: int, g: float, tilt: float = math.pi / 100, gtol: float = 1e-11,
                 max_iterations: int = 2000, callback=None) -> RelaxedColumn:
    """Minimise the column's energy over bond and dipole angles from a start tilted by ``tilt`` (rad).

    All free bonds and dipoles start at ``tilt`` from the vertical (the paper's straight, tilted chain with
    aligned dipoles); the clamped sphere stays vertical. Exact gradient and Hessian drive scipy's
    ``trust-exact`` Newton method, which converges quadratically even where the lowest mode is soft.
    ``callback(q)``, if given, sees the start and every iterate (to record the minimisation path).
    """
    q0 = np.full(2 * (n - 1), float(tilt))
    if callback is not None:
        callback(q0)

    cache = {}
    def derivatives(q):
        key = q.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = column_derivatives(n, q)
        return cache[key]

    result = scipy.optimize.minimize(
        lambda q: derivatives(q).energy(g), q0, method="trust-exact",
        jac=lambda q: derivatives(q).gradient(g), hess=lambda q: derivatives(q).hessian(g),
        options={"gtol": gtol, "maxiter": max_iterations},
        callback=None if callback is None else (lambda xk: callback(np.array(xk))))
    q = _newton_polish(result.x, derivatives, g)
    if callback is not None:
        callback(q)
    centres, phi = column_geometry(n, q)
    final = derivatives(q)
    lowest = float(np.linalg.eigvalsh(final.hessian(g))[0])
    # trust-exact may stop on 'precision loss' at a converged point; judge convergence by the gradient itself.
    converged = float(np.abs(final.gradient(g)).max()) < CONVERGED_GRADIENT
    dist = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    gaps = dist[np.triu_indices(n, 2)] - 2.0
    tip = float(abs(centres[-1, 0]))
    # the straight column's tip is at height 2 (n - 1); a tilt q lowers it by O(q^2) ~ 1e-30 at a straight minimum
    drop = float(2.0 * (n - 1) - centres[-1, 1])
    buckled = tip > BUCKLING_TOLERANCE or drop > BUCKLING_TOLERANCE
    return RelaxedColumn(n, g, q, centres, phi, float(result.fun), tip, buckled, lowest,
                         converged, float(gaps.min()) if len(gaps) else math.inf)


def _newton_polish(q, derivatives, g, steps: int = 5):
    """A few plain Newton steps from the minimiser's answer while the Hessian is positive definite.

    trust-exact can stop on 'a bad approximation' with the gradient at ~1e-9; at a positive-definite point
    Newton converges quadratically to rounding (~1e-15), so polishing cannot move to a different minimum.
    """
    for _ in range(steps):
        der = derivatives(q)
        gradient, hessian = der.gradient(g), der.hessian(g)
        if np.abs(gradient).max() < 1e-14:
            break
        try:
            factor = np.linalg.cholesky(hessian)
        except np.linalg.LinAlgError:
            break
        q = q - scipy.linalg.cho_solve((factor, True), gradient)
    return q


def critical_g_by_minimisation(n: int, g_low: float, g_high: float, rtol: float = 1e-6,
                               tilt: float = math.pi / 100) -> tuple[float, float]:
    """Bisect on ``G`` with :func:`relax_column` until the stand/buckle boundary is bracketed to ``rtol``.

    ``g_low`` must stand and ``g_high`` must buckle (checked). Returns the bracket ``(G_stand, G_buckle)``.
    """
    if relax_column(n, g_low, tilt).buckled:
        raise ValueError(f"the column of {n} buckles already at G = {g_low}")
    if not relax_column(n, g_high, tilt).buckled:
        raise ValueError(f"the column of {n} still stands at G = {g_high}")
    while g_high - g_low > rtol * g_high:
        mid = math.sqrt(g_low * g_high)
        if relax_column(n, mid, tilt).buckled:
            g_high = mid
        else:
            g_low = mid
    return g_low, g_high
