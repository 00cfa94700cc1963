r"""Linear in-plane normal modes of a ring of N touching magnetic spheres (paper section 4a, figure 6).

Model
-----
N rigid spheres of radius 1 (natural units: length ``a``, energy ``E0 = B^2 a^3/mu0``, time
``tau = a sqrt(mu0 rho)/B``) lie on a smooth table.  Each sphere has three in-plane degrees of freedom:
its centre ``r_i = (x_i, y_i)`` and its rotation angle about ``z``, which *is* the in-plane dipole angle
``phi_i`` because the dipole is frozen into the sphere, ``m_i = (cos phi_i, sin phi_i)``.

Masses follow from the units: the natural mass unit is ``E0 tau^2 / a^2 = rho a^3``, so a sphere of mass
``(4/3) pi a^3 rho`` has mass ``4 pi / 3`` and moment of inertia ``(2/5) (4 pi / 3)`` in natural units.
The natural frequency unit is ``1/tau``, so an eigenfrequency ``omega`` computed here is directly the
paper's ``Omega = sqrt(mu0 rho) a omega / B``.

The potential energy is the exact point-dipole sum (prefactor ``4 pi/9``, as in
:mod:`omm_magnets.dipolar`), written for planar dipoles as

.. math::

    U = \sum_{i<j} k\left[\frac{\hat m_i\cdot\hat m_j}{r_{ij}^3}
        - 3\frac{(\hat m_i\cdot r_{ij})(\hat m_j\cdot r_{ij})}{r_{ij}^5}\right],\qquad k = 4\pi/9 .

Its gradient and Hessian with respect to the ``3N`` coordinates are evaluated analytically (vectorised over
pairs).  Coordinates are laid out as ``q = (x_0, y_0, ..., x_{N-1}, y_{N-1}, phi_0, ..., phi_{N-1})``.

Contacts between neighbours ``k, k+1`` are treated in one of two ways:

* ``"constraint"``: holonomic constraints ``g_k = |r_{k+1} - r_k| - 2 = 0``.  The regular polygon with tangent
  dipoles is an equilibrium, ``grad U = sum_k lambda_k grad g_k`` with equal contact forces ``lambda_k``.  The
  second variation on the constraint manifold is the Hessian of ``L = U - sum_k lambda_k g_k`` restricted to the
  null space of the constraint Jacobian (the ``lambda`` terms carry the manifold's curvature; without them the
  rigid rotation would not be a zero mode).
* ``"hertz"``: elastic spheres, ``U_c = sum_k (2/5) k_H delta_k^{5/2}`` with overlap ``delta_k = 2 - |r_{k+1}-r_k|``
  (force ``k_H delta^{3/2}``).  The compressed regular ring is found first; as ``k_H -> infinity`` its modes
  converge to the constrained ones and ``N`` extra stretch modes go off to infinite frequency.

Frequencies solve the mass-weighted generalised eigenproblem ``T^T H T w = omega^2 T^T M T w`` in a basis ``T``
of allowed displacements.  Variants used to explain the finite-N deviation from the paper's formula:
dipoles ``"clamped"`` to the local tangent (bisector of the two bonds at a sphere) instead of ``"free"``, and
rotational inertia switched off (massless dipole angles are then eliminated by static condensation: they follow
the positions adiabatically).  :func:`discrete_elastic_ring_modes` is a ring of point masses with a purely local
bending energy ``K_eff``: Hoppe's model made discrete, which isolates discreteness from magnetism.

The paper's prediction (Hoppe's ring with ``K_eff = (pi/18)(zeta(3)+1/6)``, ``rho_l = m/2a``, ``R = N a/pi``) is
``Omega N^2 = pi^2 sqrt((3/5)(zeta(3)+1/6)) ~ 8.944``  (:data:`OMEGA_N2_CONTINUUM`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from scipy.optimize import brentq

from omm_magnets.errors import require
from omm_magnets.units import DIPOLE_PREFACTOR_NATURAL, hertz_stiffness, natural_contact_stiffness
from omm_magnets.theory.constants import K_EFF_NATURAL, OMEGA_N2_CONTINUUM, ZETA3

#: Sphere mass ``(4/3) pi a^3 rho`` in natural units (mass unit ``rho a^3``).
SPHERE_MASS = 4.0 * math.pi / 3.0
#: Moment of inertia ``(2/5) m a^2`` in natural units.
SPHERE_INERTIA = 0.4 * SPHERE_MASS

CONTACTS = ("constraint", "hertz")
DIPOLE_TREATMENTS = ("free", "clamped")


def hoppe_omega_n2(n: int = 2) -> float:
    r"""Hoppe's continuum ``Omega N^2`` of mode ``n`` with the paper's ``K_eff``, ``rho_l`` and ``R = N a / pi``.

    ``omega_n^2 = K / (rho_l R^4) n^2 (n^2-1)^2 / (n^2+1)`` with ``K = K_eff``, ``rho_l = 2 pi/3`` (natural units).
    """
    rho_l = SPHERE_MASS / 2.0
    return math.sqrt(K_EFF_NATURAL / rho_l * math.pi**4 * n**2 * (n**2 - 1) ** 2 / (n**2 + 1))


def ndfeb_contact_stiffness_natural(radius: float = 3e-3, remanence: float = 1.195) -> float:
    """Natural Hertz constant of NdFeB spheres (E = 160 GPa, nu = 0.24); about 7e4 for a = 3 mm, B = 1.195 T."""
    return natural_contact_stiffness(hertz_stiffness(radius), radius, remanence)


# --------------------------------------------------------------------------------------------------------
# Dipole energy, gradient and Hessian in the plane
# --------------------------------------------------------------------------------------------------------

def _pair_terms(positions, angles):
    """Pair geometry for all ordered pairs (i, j): separation ``d = r_j - r_i`` and dipole projections."""
    pos = np.asarray(positions, dtype=float)
    phi = np.asarray(angles, dtype=float)
    n = len(pos)
    m = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    mp = np.stack([-np.sin(phi), np.cos(phi)], axis=1)      # dm/dphi
    d = pos[None, :, :] - pos[:, None, :]
    s = np.linalg.norm(d, axis=-1)
    off = ~np.eye(n, dtype=bool)
    s = np.where(off, s, 1.0)                                 # dummy on the diagonal, masked below
    t = dict(
        d=d, s=s, off=off, m=m, mp=mp,
        A=np.einsum("ik,ijk->ij", m, d), B=np.einsum("jk,ijk->ij", m, d),
        Ap=np.einsum("ik,ijk->ij", mp, d), Bp=np.einsum("jk,ijk->ij", mp, d),
        C=m @ m.T, Cpi=mp @ m.T, Cpj=m @ mp.T, Cpp=mp @ mp.T,
    )
    return t


def dipole_energy_2d(positions, angles, prefactor=DIPOLE_PREFACTOR_NATURAL) -> float:
    """Dipolar energy (natural units: E0) of planar dipoles at angles ``phi`` (rad) at ``positions`` (n, 2), a."""
    t = _pair_terms(positions, angles)
    f = prefactor * (t["C"] * t["s"] ** -3 - 3.0 * t["A"] * t["B"] * t["s"] ** -5)
    return 0.5 * float(np.sum(np.where(t["off"], f, 0.0)))


def dipole_gradient_2d(positions, angles, prefactor=DIPOLE_PREFACTOR_NATURAL):
    """Gradient ``dU/dq`` (3n,), layout ``(x0, y0, ..., phi_0, ...)``: minus the forces, minus the z torques."""
    t = _pair_terms(positions, angles)
    k, s, d, off = prefactor, t["s"], t["d"], t["off"][..., None]
    grad_d = k * (-3.0 * (t["C"] * s**-5)[..., None] * d
                  - 3.0 * (s**-5)[..., None] * (t["B"][..., None] * t["m"][:, None, :]
                                                + t["A"][..., None] * t["m"][None, :, :])
                  + 15.0 * (t["A"] * t["B"] * s**-7)[..., None] * d)
    grad_d = np.where(off, grad_d, 0.0)
    dphi_i = np.where(t["off"], k * (t["Cpi"] * s**-3 - 3.0 * t["Ap"] * t["B"] * s**-5), 0.0)
    return np.concatenate([-grad_d.sum(axis=1).ravel(), dphi_i.sum(axis=1)])


def dipole_hessian_2d(positions, angles, prefactor=DIPOLE_PREFACTOR_NATURAL):
    r"""Analytic Hessian ``d^2 U / dq dq`` (3n, 3n) of the planar dipole energy.

    With ``f_ij = m_i^T T(d) m_j``, ``d = r_j - r_i`` and ``m_i' = dm_i/dphi_i``, the blocks are
    ``d^2U/dr_i dr_j = -H_dd[i,j]`` (``i != j``), ``d^2U/dr_i^2 = sum_j H_dd[i,j]``,
    ``d^2U/dr_j dphi_i = G[i,j]``, ``d^2U/dr_i dphi_i = -sum_j G[i,j]``,
    ``d^2U/dphi_i dphi_j = m_i'^T T m_j'`` and ``d^2U/dphi_i^2 = -sum_j f_ij``, where ``H_dd = d^2 f/dd dd`` and
    ``G = d^2 f / dd dphi_i``.

    Parameters
    ----------
    positions : (n, 2) array
        Sphere centres, natural units (a).
    angles : (n,) array
        Dipole angles, rad.
    prefactor : float
        ``mu0 |m|^2 / 4 pi``; ``4 pi / 9`` gives E0 units.
    """
    t = _pair_terms(positions, angles)
    n = len(t["s"])
    k, s, d, off = prefactor, t["s"], t["d"], t["off"]
    A, B, C = t["A"], t["B"], t["C"]
    m_i = np.broadcast_to(t["m"][:, None, :], d.shape)
    m_j = np.broadcast_to(t["m"][None, :, :], d.shape)
    mp_i = np.broadcast_to(t["mp"][:, None, :], d.shape)
    eye = np.eye(2)[None, None]
    outer = lambda u, v: u[..., :, None] * v[..., None, :]     # noqa: E731  (pairwise outer products)
    sc = lambda x: x[..., None, None]                          # noqa: E731  (scalar field -> 2x2 broadcast)
    w = B[..., None] * m_i + A[..., None] * m_j                # d(A B)/dd
    h_dd = k * (-3.0 * sc(C) * (sc(s**-5) * eye - 5.0 * sc(s**-7) * outer(d, d))
                - 3.0 * sc(s**-5) * (outer(m_i, m_j) + outer(m_j, m_i))
                + 15.0 * sc(s**-7) * (outer(w, d) + outer(d, w))
                + 15.0 * sc(A * B * s**-7) * eye
                - 105.0 * sc(A * B * s**-9) * outer(d, d))
    h_dd = np.where(off[..., None, None], h_dd, 0.0)
    g = k * (-3.0 * (t["Cpi"] * s**-5)[..., None] * d
             - 3.0 * (s**-5)[..., None] * (B[..., None] * mp_i + t["Ap"][..., None] * m_j)
             + 15.0 * (t["Ap"] * B * s**-7)[..., None] * d)
    g = np.where(off[..., None], g, 0.0)
    f = np.where(off, k * (C * s**-3 - 3.0 * A * B * s**-5), 0.0)
    h_pp = np.where(off, k * (t["Cpp"] * s**-3 - 3.0 * t["Ap"] * t["Bp"] * s**-5), 0.0)

    rr = -h_dd.copy()
    rr[np.arange(n), np.arange(n)] = h_dd.sum(axis=1)
    rphi = g.transpose(1, 2, 0).copy()                         # [j, :, i] = G[i, j]
    rphi[np.arange(n), :, np.arange(n)] = -g.sum(axis=1)
    hess = np.empty((3 * n, 3 * n))
    hess[: 2 * n, : 2 * n] = rr.transpose(0, 2, 1, 3).reshape(2 * n, 2 * n)
    hess[: 2 * n, 2 * n:] = rphi.reshape(2 * n, n)
    hess[2 * n:, : 2 * n] = hess[: 2 * n, 2 * n:].T
    hess[2 * n:, 2 * n:] = h_pp + np.diag(-f.sum(axis=1))
    return hess


# --------------------------------------------------------------------------------------------------------
# Bonds (neighbour contacts) of a closed ring
# --------------------------------------------------------------------------------------------------------

def _bonds(positions):
    """Bond vectors ``d_k = r_{k+1} - r_k`` (cyclic), lengths, unit vectors and their left normals."""
    d = np.roll(positions, -1, axis=0) - positions
    s = np.linalg.norm(d, axis=1)
    e = d / s[:, None]
    e_perp = np.stack([-e[:, 1], e[:, 0]], axis=1)
    return d, s, e, e_perp


def _bond_row_jacobian(vectors):
    """(n, 2n) matrix whose row k is ``v_k . (dr_{k+1} - dr_k)`` for bond vectors ``v_k`` (n, 2)."""
    n = len(vectors)
    jac = np.zeros((n, n, 2))
    jac[np.arange(n), np.arange(n)] -= vectors
    jac[np.arange(n), (np.arange(n) + 1) % n] += vectors
    return jac.reshape(n, 2 * n)


def _assemble_bond_blocks(blocks):
    """Position Hessian (2n, 2n) of ``sum_k h_k(d_k)`` from the per-bond 2x2 Hessians ``d^2 h_k / dd^2``."""
    n = len(blocks)
    out = np.zeros((n, n, 2, 2))
    i, j = np.arange(n), (np.arange(n) + 1) % n
    np.add.at(out, (i, i), blocks)
    np.add.at(out, (j, j), blocks)
    np.add.at(out, (i, j), -blocks)
    np.add.at(out, (j, i), -blocks)
    return out.transpose(0, 2, 1, 3).reshape(2 * n, 2 * n)


def constraint_jacobian(positions):
    """Jacobian (n, 2n) of the contact constraints ``g_k = |r_{k+1} - r_k| - 2``."""
    _, _, e, _ = _bonds(positions)
    return _bond_row_jacobian(e)


def constraint_curvature(positions, multipliers):
    """``sum_k lambda_k d^2 g_k / dr dr`` (2n, 2n); ``d^2 |d| / dd^2 = (I - e e^T) / |d|``."""
    _, s, e, _ = _bonds(positions)
    blocks = (np.eye(2)[None] - e[:, :, None] * e[:, None, :]) / s[:, None, None]
    return _assemble_bond_blocks(multipliers[:, None, None] * blocks)


def hertz_energy(positions, stiffness) -> float:
    """``sum_k (2/5) k delta_k^{5/2}``, ``delta_k = max(0, 2 - |d_k|)`` (natural units)."""
    _, s, _, _ = _bonds(positions)
    return float(np.sum(0.4 * stiffness * np.clip(2.0 - s, 0.0, None) ** 2.5))


def hertz_hessian(positions, stiffness):
    """Position Hessian (2n, 2n) of the Hertz contacts: ``(3/2) k delta^{1/2} e e^T - k delta^{3/2} (I - e e^T)/|d|``."""
    _, s, e, _ = _bonds(positions)
    delta = np.clip(2.0 - s, 0.0, None)
    ee = e[:, :, None] * e[:, None, :]
    blocks = (1.5 * stiffness * np.sqrt(delta))[:, None, None] * ee \
        - (stiffness * delta**1.5 / s)[:, None, None] * (np.eye(2)[None] - ee)
    return _assemble_bond_blocks(blocks)


def tangent_angle_jacobian(positions):
    """Jacobian (n, 2n) of the bisector tangent angle ``psi_i = (alpha_{i-1} + alpha_i) / 2`` of sphere i.

    ``alpha_k`` is the direction of bond ``d_k``; ``d alpha_k / d d_k = e_perp_k / |d_k|``.
    """
    _, s, _, e_perp = _bonds(positions)
    bond_angle = _bond_row_jacobian(e_perp / s[:, None])        # row k: d alpha_k / dr
    return 0.5 * (bond_angle + np.roll(bond_angle, 1, axis=0))  # row i: alpha_i and alpha_{i-1}


# --------------------------------------------------------------------------------------------------------
# Equilibria
# --------------------------------------------------------------------------------------------------------

def regular_ring(n: int, spacing: float = 2.0):
    """Regular n-gon with centre spacing ``spacing`` (a) and counter-clockwise tangent dipoles.

    Returns positions (n, 2), dipole angles (n,) and the polar angles ``theta_i = 2 pi i / n`` of the spheres.
    """
    theta = 2.0 * np.pi * np.arange(n) / n
    radius = 0.5 * spacing / np.sin(np.pi / n)
    positions = radius * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    return positions, theta + 0.5 * np.pi, theta


def hertz_equilibrium_spacing(n: int, stiffness: float) -> float:
    r"""Centre spacing ``s < 2`` of the compressed regular ring: ``k (2 - s)^{3/2} = -3 U_dip(s) / (n s)``.

    The dipole energy of the regular ring scales as ``s^{-3}``, so ``dU_dip/ds = -3 U_dip / s`` is balanced
    by the n contact forces.
    """
    pos, phi, _ = regular_ring(n)
    u_touching = dipole_energy_2d(pos, phi)
    balance = lambda s: stiffness * (2.0 - s) ** 1.5 + 3.0 * u_touching * (2.0 / s) ** 3 / (n * s)  # noqa: E731
    # The stable spacing is the sign change nearest to touching (for soft contacts a second, unstable one lies
    # deeper, where the s^-4 dipole force wins again): scan the overlap 2 - s upwards geometrically.
    overlaps = np.geomspace(1e-14, 1.0, 300)
    positive = np.flatnonzero([balance(2.0 - d) > 0 for d in overlaps])
    require(positive.size > 0, "contact_stiffness", "large enough that the ring compresses by less than 1 a",
            stiffness)
    first = positive[0]
    low, high = 2.0 - overlaps[first], 2.0 - (overlaps[first - 1] if first else 0.0)
    return brentq(balance, low, high, xtol=1e-15, rtol=1e-15)


# --------------------------------------------------------------------------------------------------------
# Normal modes
# --------------------------------------------------------------------------------------------------------

@dataclass
class RingMode:
    """One normal mode.

    Attributes
    ----------
    n : int
        Mode number: the dominant Fourier harmonic ``cos(n theta)`` of the displacement (0 .. N/2).
    kind : str
        ``"rigid"`` (translation/rotation of the whole ring), ``"bending"`` (mostly translational kinetic
        energy, bonds inextensible), ``"tilt"`` (dipoles rock against the tangent, centres nearly still) or
        ``"stretch"`` (more than half of its potential energy in the Hertz contacts: only with
        ``contact="hertz"``).
    Omega : float
        Angular frequency in units of ``B / (a sqrt(mu0 rho))``: the paper's ``Omega``.
    Omega_N2 : float
        ``Omega N^2``.
    purity : float
        Fraction of the displacement's Fourier power in harmonic ``n`` (1 for a clean mode).
    translational_fraction : float
        Share of the kinetic energy in centre motion (the rest is sphere rotation).
    radial_rms, tangential_rms, tilt_rms : float
        RMS radial and tangential centre displacement (a) and RMS dipole tilt off the tangent (rad),
        for a mode normalised to unit kinetic energy at unit frequency (``w^T M w = 1``).
    displacement : (N, 2) array
        Centre displacements (a).
    rotation : (N,) array
        Sphere (dipole) rotations, rad.
    """

    n: int
    kind: str
    Omega: float
    Omega_N2: float
    purity: float
    translational_fraction: float
    radial_rms: float
    tangential_rms: float
    tilt_rms: float
    displacement: np.ndarray = field(repr=False)
    rotation: np.ndarray = field(repr=False)

    def summary(self) -> dict:
        """JSON-ready description (no arrays)."""
        return dict(n=self.n, kind=self.kind, Omega=self.Omega, Omega_N2=self.Omega_N2,
                    shape=dict(purity=self.purity, translational_fraction=self.translational_fraction,
                               radial_rms=self.radial_rms, tangential_rms=self.tangential_rms,
                               tilt_rms=self.tilt_rms))


@dataclass
class RingModes:
    """All normal modes of one ring, sorted by frequency."""

    N: int
    contact: str
    contact_stiffness: float | None
    dipoles: str
    rotational_inertia: bool
    spacing: float
    modes: list
    multiplier: float | None = None

    def of_kind(self, kind: str) -> list:
        return [mode for mode in self.modes if mode.kind == kind]

    def mode(self, n: int, kind: str = "bending") -> RingMode:
        """The lowest mode of harmonic ``n`` and the given kind."""
        for candidate in self.modes:
            if candidate.n == n and candidate.kind == kind:
                return candidate
        raise LookupError(f"no {kind} mode with n = {n} in a ring of N = {self.N}")

    @property
    def Omega_N2(self) -> float:
        """``Omega N^2`` of the prolate-oblate (n = 2) bending mode."""
        return self.mode(2).Omega_N2

    def lowest(self, count: int, include_rigid: bool = False) -> list:
        return [m for m in self.modes if include_rigid or m.kind != "rigid"][:count]


def _generalised_modes(hess, mass, basis, massless):
    """Solve ``K w = omega^2 M w`` in the displacement basis; massless basis columns are condensed out.

    Returns ``omega^2`` (ascending) and the full displacement vectors (3n, k), normalised to ``u^T M u = 1``.
    """
    stiff = basis.T @ hess @ basis
    inertia = basis.T @ (mass[:, None] * basis)
    heavy = ~massless
    if massless.any():
        # Static condensation: massless coordinates sit at the minimum of U for given heavy ones.
        k_ll = stiff[np.ix_(massless, massless)]
        follow = -np.linalg.solve(k_ll, stiff[np.ix_(massless, heavy)])
        stiff = stiff[np.ix_(heavy, heavy)] + stiff[np.ix_(heavy, massless)] @ follow
        inertia = inertia[np.ix_(heavy, heavy)]
        expand = np.zeros((basis.shape[1], heavy.sum()))
        expand[heavy] = np.eye(heavy.sum())
        expand[massless] = follow
    else:
        expand = np.eye(basis.shape[1])
    omega2, vecs = scipy.linalg.eigh(0.5 * (stiff + stiff.T), inertia)
    return omega2, basis @ expand @ vecs


def _rigid_motions(positions):
    """Orthonormalised (3n, 3) basis of in-plane translations and the rigid rotation (centres and dipoles)."""
    n = len(positions)
    tx = np.concatenate([np.tile([1.0, 0.0], n), np.zeros(n)])
    ty = np.concatenate([np.tile([0.0, 1.0], n), np.zeros(n)])
    rot = np.concatenate([np.stack([-positions[:, 1], positions[:, 0]], axis=1).ravel(), np.ones(n)])
    q, _ = np.linalg.qr(np.stack([tx, ty, rot], axis=1))
    return q


def _describe(vec, omega2, theta, mass, rigid, contact_hess, tangent_jac, n_spheres):
    n = n_spheres
    disp = vec[: 2 * n].reshape(n, 2)
    rot = vec[2 * n:]
    radial = disp[:, 0] * np.cos(theta) + disp[:, 1] * np.sin(theta)
    tangential = -disp[:, 0] * np.sin(theta) + disp[:, 1] * np.cos(theta)
    tilt = rot - tangent_jac @ vec[: 2 * n]
    power = sum(np.abs(np.fft.fft(x)) ** 2 for x in (radial, tangential, tilt))
    harmonics = np.arange(n // 2 + 1)
    folded = power[harmonics] + np.where((harmonics > 0) & (2 * harmonics != n), power[(n - harmonics) % n], 0.0)
    mode_n = int(np.argmax(folded))
    kinetic = float(vec @ (mass * vec))
    translational = float(vec[: 2 * n] @ (mass[: 2 * n] * vec[: 2 * n])) / kinetic
    # Overlap with rigid-body motions in the Euclidean metric (the rigid modes form a degenerate 3-space).
    rigid_overlap = float(np.sum((rigid.T @ vec) ** 2) / (vec @ vec))
    # Share of the mode's potential energy (omega^2 u^T M u) stored in the Hertz contacts.
    stretch = 0.0
    if contact_hess is not None and omega2 > 0:
        stretch = float(vec[: 2 * n] @ contact_hess @ vec[: 2 * n]) / (omega2 * kinetic)
    if rigid_overlap > 0.99:
        kind = "rigid"
    elif stretch > 0.5:
        kind = "stretch"
    elif translational > 0.5:
        kind = "bending"
    else:
        kind = "tilt"
    omega = math.copysign(math.sqrt(abs(omega2)), omega2)
    return RingMode(n=mode_n, kind=kind, Omega=omega, Omega_N2=omega * n**2,
                    purity=float(folded[mode_n] / folded.sum()), translational_fraction=translational,
                    radial_rms=float(np.sqrt(np.mean(radial**2))),
                    tangential_rms=float(np.sqrt(np.mean(tangential**2))),
                    tilt_rms=float(np.sqrt(np.mean(tilt**2))), displacement=disp, rotation=rot)


def ring_normal_modes(n: int, contact: str = "constraint", contact_stiffness: float | None = None,
                      dipoles: str = "free", rotational_inertia: bool = True) -> RingModes:
    r"""Linear in-plane normal modes of the regular ring of ``n`` magnetic spheres.

    Parameters
    ----------
    n : int
        Number of spheres (>= 4).
    contact : {"constraint", "hertz"}
        Rigid contacts as holonomic constraints, or Hertz springs ``F = k delta^{3/2}``.
    contact_stiffness : float
        Hertz constant ``k`` in natural units ``(E0/a) / a^{3/2}`` (see :func:`natural_contact_stiffness`;
        NdFeB with a = 3 mm, B = 1.195 T is about 7e4).  Required for ``contact="hertz"``.
    dipoles : {"free", "clamped"}
        Dipole angle is the sphere's own rotation (free), or is forced to the bisector tangent (clamped).
    rotational_inertia : bool
        Give the spheres their moment of inertia ``(2/5) m a^2``; off, free dipole angles are massless and
        follow the centres adiabatically.

    Returns
    -------
    RingModes
        Modes sorted by ``Omega``; frequencies in units of ``B / (a sqrt(mu0 rho))``.
    """
    require(isinstance(n, (int, np.integer)) and n >= 4, "n", "an integer >= 4", n)
    require(contact in CONTACTS, "contact", f"one of {CONTACTS}", contact)
    require(dipoles in DIPOLE_TREATMENTS, "dipoles", f"one of {DIPOLE_TREATMENTS}", dipoles)
    n = int(n)
    multiplier = None
    if contact == "hertz":
        require(contact_stiffness is not None and np.isfinite(contact_stiffness) and contact_stiffness > 0,
                "contact_stiffness", "a finite number > 0 (natural units) for Hertz contact", contact_stiffness)
        spacing = hertz_equilibrium_spacing(n, contact_stiffness)
    else:
        spacing = 2.0
    positions, angles, theta = regular_ring(n, spacing)
    hess = dipole_hessian_2d(positions, angles)
    contact_jac = constraint_jacobian(positions)
    if contact == "constraint":
        gradient = dipole_gradient_2d(positions, angles)
        # grad U = J^T lambda: all lambda equal by symmetry; the torques vanish (tangent dipoles).
        lam, *_ = np.linalg.lstsq(contact_jac.T, gradient[: 2 * n], rcond=None)
        hess[: 2 * n, : 2 * n] -= constraint_curvature(positions, lam)
        multiplier = float(np.mean(lam))
        positions_basis = scipy.linalg.null_space(contact_jac)     # (2n, n): inextensible displacements
        contact_hess = None
    else:
        contact_hess = hertz_hessian(positions, contact_stiffness)
        hess[: 2 * n, : 2 * n] += contact_hess
        multiplier = float(contact_stiffness * (2.0 - spacing) ** 1.5)
        positions_basis = np.eye(2 * n)
    tangent_jac = tangent_angle_jacobian(positions)
    p = positions_basis.shape[1]
    if dipoles == "free":
        basis = scipy.linalg.block_diag(positions_basis, np.eye(n))
        massless = np.r_[np.zeros(p, bool), np.full(n, not rotational_inertia)]
    else:
        basis = np.vstack([positions_basis, tangent_jac @ positions_basis])
        massless = np.zeros(p, bool)
    mass = np.r_[np.full(2 * n, SPHERE_MASS), np.full(n, SPHERE_INERTIA if rotational_inertia else 0.0)]
    omega2, vecs = _generalised_modes(hess, mass, basis, massless)
    rigid = _rigid_motions(positions)
    modes = [_describe(vecs[:, k], omega2[k], theta, mass, rigid, contact_hess, tangent_jac, n)
             for k in range(vecs.shape[1])]
    modes.sort(key=lambda mode: mode.Omega)
    return RingModes(N=n, contact=contact, contact_stiffness=contact_stiffness, dipoles=dipoles,
                     rotational_inertia=rotational_inertia, spacing=spacing, modes=modes, multiplier=multiplier)


def discrete_elastic_ring_modes(n: int, bending_stiffness: float = K_EFF_NATURAL) -> RingModes:
    r"""Hoppe's ring made discrete: point masses ``4 pi/3`` joined by inextensible bonds of length 2 (a),
    bending energy ``U = (K / 4a) sum_i theta_i^2`` with ``theta_i`` the turning angle at sphere i.

    ``(K/4a) theta^2`` is ``(K/2) kappa^2 ds`` for ``kappa = theta / 2a``, ``ds = 2a``: the uniform ring has
    the paper's ``2 pi^2 K / L``.  Only local bending, no dipoles, no rotational inertia: the deviation of its
    ``Omega N^2`` from 8.944 is the pure discreteness (polygon geometry) effect.

    Parameters
    ----------
    n : int
        Number of spheres (>= 4).
    bending_stiffness : float
        ``K`` in units of ``B^2 a^4 / mu0`` (default: the paper's ``K_eff``).
    """
    require(isinstance(n, (int, np.integer)) and n >= 4, "n", "an integer >= 4", n)
    positions, _, theta = regular_ring(int(n))
    _, s, _, e_perp = _bonds(positions)
    bond_angle = _bond_row_jacobian(e_perp / s[:, None])
    turning = bond_angle - np.roll(bond_angle, 1, axis=0)        # d theta_i/dr, theta_i = alpha_i - alpha_{i-1}
    # Uniform turning angles: the gradient and the theta_i d^2 theta_i terms sum to zero (sum theta_i = 2 pi).
    hess_pos = 0.5 * bending_stiffness * turning.T @ turning
    basis = scipy.linalg.null_space(constraint_jacobian(positions))
    mass = np.full(2 * n, SPHERE_MASS)
    omega2, vecs = _generalised_modes(hess_pos, mass, basis, np.zeros(basis.shape[1], bool))
    full = np.vstack([vecs, tangent_angle_jacobian(positions) @ vecs])   # report rotation = tangent rotation
    mass3 = np.r_[mass, np.zeros(n)]
    rigid = _rigid_motions(positions)
    tangent_jac = np.zeros((n, 2 * n))                            # tilt measured against the sphere's own frame
    modes = [_describe(full[:, k], omega2[k], theta, mass3, rigid, None, tangent_jac, int(n))
             for k in range(full.shape[1])]
    for mode in modes:
        if mode.kind == "tilt":
            mode.kind = "bending"
    modes.sort(key=lambda mode: mode.Omega)
    return RingModes(N=int(n), contact="constraint", contact_stiffness=None, dipoles="none",
                     rotational_inertia=False, spacing=2.0, modes=modes)


def rotational_inertia_factor(n_spheres: int, n: int = 2) -> float:
    r"""Continuum estimate of the slow-down by the spheres' spin following the tangent.

    For the inextensible mode ``u_r = cos n theta``, ``u_theta = -sin(n theta)/n`` the tangent turns by
    ``(n - 1/n) sin(n theta)/R``; spin energy over translational energy is
    ``(I/m R^2) (n^2-1)^2/(n^2+1)`` and ``omega`` drops by ``(1 + that)^{-1/2}``.  ``R = a csc(pi/N)``.
    """
    radius = 1.0 / math.sin(math.pi / n_spheres)
    ratio = (SPHERE_INERTIA / SPHERE_MASS) / radius**2 * (n**2 - 1) ** 2 / (n**2 + 1)
    return 1.0 / math.sqrt(1.0 + ratio)


def omega_n2_variants(n: int, hertz_stiffness_natural: float | None = None) -> dict:
    """``Omega N^2`` of the n = 2 mode for the variants that switch effects on one at a time."""
    out = {
        "elastic_discrete": discrete_elastic_ring_modes(n).Omega_N2,
        "clamped_no_inertia": ring_normal_modes(n, dipoles="clamped", rotational_inertia=False).Omega_N2,
        "clamped_inertia": ring_normal_modes(n, dipoles="clamped", rotational_inertia=True).Omega_N2,
        "free_no_inertia": ring_normal_modes(n, dipoles="free", rotational_inertia=False).Omega_N2,
        "free_inertia": ring_normal_modes(n, dipoles="free", rotational_inertia=True).Omega_N2,
    }
    if hertz_stiffness_natural is not None:
        out["free_inertia_hertz"] = ring_normal_modes(n, contact="hertz",
                                                      contact_stiffness=hertz_stiffness_natural).Omega_N2
    return out


def fit_large_n(ns, values, orders=(0, 2, 4)):
    r"""Least-squares fit ``values = sum_p c_p N^{-p}`` over ``orders``; returns the coefficients ``c_p``."""
    ns = np.asarray(ns, dtype=float)
    design = np.stack([ns ** (-p) for p in orders], axis=1)
    coef, *_ = np.linalg.lstsq(design, np.asarray(values, dtype=float), rcond=None)
    return dict(zip(orders, coef))


def uniform_ring_stiffness(n: int) -> float:
    r"""Bending stiffness ``K(N) = Delta U_N L / (2 pi^2)`` of the exact uniform ring, ``L = 2aN`` (units B^2 a^4/mu0).

    ``Delta U_N = U_ring + N pi zeta(3)/9`` is the ring energy minus that of N spheres of the infinite chain
    (paper eq. 2.12); ``K(N) -> K_eff`` with a relative correction of about ``-2.41 / N^2``.
    """
    positions, angles, _ = regular_ring(int(n))
    delta_u = dipole_energy_2d(positions, angles) + n * math.pi * ZETA3 / 9.0
    return delta_u * n / math.pi**2


VARIANT_LABELS = {
    "elastic_discrete": "point masses, local bending K_eff (discrete Hoppe ring)",
    "clamped_no_inertia": "dipoles, clamped tangent, no rotational inertia",
    "clamped_inertia": "dipoles, clamped tangent, rotational inertia",
    "free_no_inertia": "dipoles free (massless, adiabatic), no rotational inertia",
    "free_inertia": "full model: free dipoles, rotational inertia",
    "free_inertia_hertz": "full model, Hertz NdFeB contacts (a = 3 mm, B = 1.195 T)",
}


def finite_n_table(ns=(8, 12, 20, 40, 60, 100), hertz_stiffness_natural=None) -> str:
    """Markdown table of ``Omega N^2`` (n = 2) of every variant for each N (the docs/ring.md table)."""
    if hertz_stiffness_natural is None:
        hertz_stiffness_natural = ndfeb_contact_stiffness_natural()
    rows = {n: omega_n2_variants(n, hertz_stiffness_natural) for n in ns}
    keys = list(rows[ns[0]])
    head = "| N | " + " | ".join(keys) + " | full / 8.944 |"
    lines = [head, "|" + "---|" * (len(keys) + 2)]
    for n in ns:
        values = " | ".join(f"{rows[n][k]:.4f}" for k in keys)
        lines.append(f"| {n} | {values} | {rows[n]['free_inertia'] / OMEGA_N2_CONTINUUM:.4f} |")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover  (regenerates the docs/ring.md tables)
    print(finite_n_table())
    ns = (16, 20, 24, 30, 40, 50, 60, 80, 100, 140, 200)
    for key in ("elastic_discrete", "clamped_no_inertia", "clamped_inertia", "free_no_inertia", "free_inertia"):
        values = [omega_n2_variants(n)[key] for n in ns]
        fit = fit_large_n(ns, values, (0, 2, 3, 4))
        print(f"{key:20s} c0 = {fit[0]:.5f} (c0/8.944 - 1 = {fit[0] / OMEGA_N2_CONTINUUM - 1:+.1e}), "
              f"c2 = {fit[2]:.2f}, c2/c0 = {fit[2] / fit[0]:.3f}")
    for n in (8, 12, 20, 40, 100):
        print(f"N = {n}: K(N)/K_eff - 1 = {uniform_ring_stiffness(n) / K_EFF_NATURAL - 1:+.5f}, "
              f"rotational-inertia factor (continuum) = {rotational_inertia_factor(n):.5f}")
