"""The ring's exact discrete normal modes (:mod:`omm_magnets.theory.ring_modes`) against truth that does not share
their code: the same ring built here from its energy (a planar point-dipole sum written here, differentiated by
central differences) with its contacts as stiff springs or Hertz contacts (bond Hessians written here, equilibrium
from the virial of the ``1/r^3`` energy), the virial's contact force, the variational (Courant-Fischer) order of
the model's variants mode by mode, and Hoppe's continuum formula.

Natural units: length ``a``, energy ``E0``, time ``a sqrt(mu0 rho) / B``; sphere mass ``4 pi / 3``, moment of
inertia ``(2/5)(4 pi / 3)``."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import brentq

from omm_magnets.theory import energetics as en
from omm_magnets.theory import ring_modes as rm
from omm_magnets.theory.constants import CHAIN_CONTACT_LOAD

K = 4 * math.pi / 9
MASS, INERTIA = 4 * math.pi / 3, 0.4 * 4 * math.pi / 3


def planar_dipole_energy(q, n):
    """``sum_{i<j} k [m_i.m_j - 3 (m_i.r)(m_j.r)/r^2] / r^3`` of centres ``q[:2n]`` and dipole angles ``q[2n:]``."""
    x = q[: 2 * n].reshape(n, 2)
    m = np.stack([np.cos(q[2 * n:]), np.sin(q[2 * n:])], axis=1)
    i, j = np.triu_indices(n, 1)
    r = x[j] - x[i]
    d2 = np.einsum("pk,pk->p", r, r)
    mi_r, mj_r = np.einsum("pk,pk->p", m[i], r), np.einsum("pk,pk->p", m[j], r)
    return float(np.sum(K * (np.einsum("pk,pk->p", m[i], m[j]) / d2**1.5 - 3 * mi_r * mj_r / d2**2.5)))


def central_hessian(f, q, h=2e-4):
    """Second-order central-difference Hessian, ``[f(+,+) - f(+,-) - f(-,+) + f(-,-)] / 4 h^2``."""
    dim = len(q)
    eye = np.eye(dim) * h
    out = np.empty((dim, dim))
    for a in range(dim):
        for b in range(a, dim):
            out[a, b] = out[b, a] = (f(q + eye[a] + eye[b]) - f(q + eye[a] - eye[b]) - f(q - eye[a] + eye[b])
                                     + f(q - eye[a] - eye[b])) / (4 * h * h)
    return out


def bond_hessian(positions, first, second):
    """Position Hessian (2n, 2n) of ``sum_k V(|r_{k+1} - r_k|)`` (cyclic) given ``V'`` and ``V''`` at the bond
    length: the 2 x 2 block ``V'' e e^T + (V'/s)(I - e e^T)`` in the bond vector, assembled with signs +, +, -, -."""
    n = len(positions)
    out = np.zeros((2 * n, 2 * n))
    for k in range(n):
        i, j = k, (k + 1) % n
        d = positions[j] - positions[i]
        s = np.linalg.norm(d)
        e = d / s
        block = second * np.outer(e, e) + first / s * (np.eye(2) - np.outer(e, e))
        for a, b, sign in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            out[2 * a:2 * a + 2, 2 * b:2 * b + 2] += sign * block
    return out


def ring_state(n, spacing):
    theta = 2 * np.pi * np.arange(n) / n
    radius = 0.5 * spacing / math.sin(math.pi / n)
    positions = radius * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    return positions, theta + math.pi / 2


def independent_modes(n, spacing, first, second):
    """``Omega`` (ascending, signed) of the ring at ``spacing`` whose bonds have ``V'``, ``V''`` there: the dipole
    Hessian by central differences of :func:`planar_dipole_energy` plus :func:`bond_hessian`, mass-weighted."""
    positions, angles = ring_state(n, spacing)
    q = np.r_[positions.ravel(), angles]
    hessian = central_hessian(lambda p: planar_dipole_energy(p, n), q)
    hessian[: 2 * n, : 2 * n] += bond_hessian(positions, first, second)
    mass = np.r_[np.full(2 * n, MASS), np.full(n, INERTIA)]
    omega2 = scipy.linalg.eigh(hessian, np.diag(mass), eigvals_only=True)
    return np.sign(omega2) * np.sqrt(np.abs(omega2))


@pytest.mark.parametrize("n", [5, 8, 12])
def test_rigid_contact_modes_are_the_stiff_spring_limit_of_the_ring_built_here(n):
    """Rigid contacts as springs of stiffness ``k_s = 1e6`` (``V'' = k_s``) loaded to hold the spacing at 2: the
    virial of the ``s^-3`` dipole energy gives the bond force ``V'(2) = 3 U / (2 N)`` (compressive). The lowest
    ``2N`` modes of this ring (the N stretch modes go to ``sqrt(k_s / m)``) are the constrained model's."""
    u = planar_dipole_energy(np.r_[ring_state(n, 2.0)[0].ravel(), ring_state(n, 2.0)[1]], n)
    omega = independent_modes(n, 2.0, first=3 * u / (2 * n), second=1e6)[: 2 * n]
    exact = np.array([mode.Omega for mode in rm.ring_normal_modes(n).modes])
    assert len(exact) == 2 * n
    # rigid modes: zero to the differences' error (Omega^2 ~ 1e-7); the others to 3e-6 relative, measured 6e-7:
    # central differences with h = 2e-4 (h^2 U'''' ~ 1e-7 of the Hessian), Omega^2 m / k_s ~ 1e-8 of the spring's
    # give, and eigh's eps k_s ~ 2e-10 (a stiffer spring would lose the soft modes to round-off)
    assert np.abs(omega[:3]).max() < 1e-3 and np.abs(exact[:3]).max() < 1e-6
    np.testing.assert_allclose(omega[3:], exact[3:], rtol=3e-6)


def test_hertz_contact_modes_equal_the_hertz_ring_built_here():
    """Hertz contacts ``V = (2/5) k delta^{5/2}`` (``k = 1e4``): the spacing where the contacts balance the
    virial of the dipole energy, ``k (2 - s)^{3/2} = -3 U(s) / (N s)`` with ``U(s) = U(2) (2/s)^3``, found here by
    brentq; then all ``3N`` modes (``V' = -k delta^{3/2}``, ``V'' = (3/2) k delta^{1/2}``) against the model's."""
    n, k = 10, 1e4
    u2 = planar_dipole_energy(np.r_[ring_state(n, 2.0)[0].ravel(), ring_state(n, 2.0)[1]], n)
    spacing = brentq(lambda s: k * (2 - s) ** 1.5 + 3 * u2 * (2 / s) ** 3 / (n * s), 2 - 1e-2, 2 - 1e-14,
                     xtol=1e-16)
    delta = 2 - spacing
    model = rm.ring_normal_modes(n, contact="hertz", contact_stiffness=k)
    assert model.spacing == pytest.approx(spacing, rel=1e-13)
    omega = independent_modes(n, spacing, first=-k * delta**1.5, second=1.5 * k * delta**0.5)
    exact = np.array([mode.Omega for mode in model.modes])
    assert np.abs(omega[:3]).max() < 1e-3 and np.abs(exact[:3]).max() < 1e-5
    np.testing.assert_allclose(omega[3:], exact[3:], rtol=3e-6)   # the differences' error (measured 3e-7)


@pytest.mark.parametrize("n", [6, 12, 40])
def test_contact_force_of_the_ring_is_its_virial(n):
    """The constrained model's multiplier is the contact force: a uniform dilation ``s -> s + ds`` changes the
    dipole energy by ``-3 U ds / s`` and stretches every bond by ``ds``, so ``lambda = -3 U_ring / (2 N)`` with
    ``U_ring`` of eq. (2.13). The infinite chain's load is the same virial of ``u_chain = -pi zeta(3)/9``, so the
    ring's falls short of ``(pi/6) zeta(3)`` by exactly ``3 dU_N / (2N)``, its excess energy's share."""
    from omm_magnets.systems.ring import ring_contact_force
    force = rm.ring_normal_modes(n).multiplier
    assert force == pytest.approx(-3 * en.ring_energy(n) / (2 * n), rel=1e-12)   # lstsq on the equilibrium
    assert ring_contact_force(n) == pytest.approx(force, rel=1e-12)             # the ring scene's offset uses it
    assert CHAIN_CONTACT_LOAD - force == pytest.approx(3 * en.ring_excess_energy(n) / (2 * n), rel=1e-10)
    assert 0 < force < CHAIN_CONTACT_LOAD


@pytest.mark.parametrize("n", [8, 16])
def test_freeing_the_dipoles_lowers_every_mode_courant_fischer(n):
    """Without rotational inertia the free dipoles follow the centres at the minimum of the energy over their
    angles, the clamped ones are held on the tangent: the free stiffness is the minimum of the clamped one's
    quadratic form, with the same (translational) mass, so every eigenvalue is lower or equal, mode by mode."""
    free = [m.Omega for m in rm.ring_normal_modes(n, dipoles="free", rotational_inertia=False).modes]
    clamped = [m.Omega for m in rm.ring_normal_modes(n, dipoles="clamped", rotational_inertia=False).modes]
    assert len(free) == len(clamped) == n
    assert np.all(np.array(free[3:]) <= np.array(clamped[3:]) * (1 + 1e-12))


@pytest.mark.parametrize("dipoles", ["free", "clamped"])
def test_rotational_inertia_lowers_every_mode_courant_fischer(dipoles):
    """Giving the spheres their moment of inertia adds a positive semi-definite term to the mass matrix at a fixed
    stiffness, so every eigenfrequency can only fall (free dipoles: the massless ones are the condensed limit)."""
    n = 12
    with_spin = rm.ring_normal_modes(n, dipoles=dipoles, rotational_inertia=True)
    without = rm.ring_normal_modes(n, dipoles=dipoles, rotational_inertia=False)
    a = np.array([m.Omega for m in with_spin.modes if m.kind != "rigid"])
    b = np.array([m.Omega for m in without.modes if m.kind != "rigid"])
    k = min(len(a), len(b))
    assert np.all(a[:k] <= b[:k] * (1 + 1e-12))
    assert with_spin.Omega_N2 < without.Omega_N2


def test_hoppe_formula_ratios_of_the_n_equals_3_and_4_modes():
    """Hoppe: ``omega_n^2 ~ n^2 (n^2 - 1)^2 / (n^2 + 1)``, so ``omega_3 / omega_2 = sqrt(8)`` and
    ``omega_4 / omega_2 = sqrt(16 * 225 / 17 / 7.2)`` exactly; and the discrete elastic ring's exact dispersion
    (:func:`discrete_elastic_omega`, whose agreement with the model is tested below) tends to Hoppe's formula for
    every ``n`` as ``N -> infinity``, with the relative correction ``-(2n^4 - n^2 + 1)(pi/N)^2 / (6 (n^2 + 1))`` of its
    expansion (derived in the N^-2 test below)."""
    assert rm.hoppe_omega_n2(3) / rm.hoppe_omega_n2(2) == pytest.approx(math.sqrt(8), rel=1e-14)
    assert rm.hoppe_omega_n2(4) / rm.hoppe_omega_n2(2) == pytest.approx(math.sqrt(16 * 225 / 17 / 7.2), rel=1e-14)
    big = 1000
    for n in (2, 3, 4):
        miss = discrete_elastic_omega(big, n) * big**2 / rm.hoppe_omega_n2(n) - 1
        expected = -(2 * n**4 - n**2 + 1) / (6 * (n**2 + 1)) * (math.pi / big) ** 2    # -9.5e-6 for n = 2
        # the next order is (pi n / N)^2 ~ 2e-4 of this one
        assert miss == pytest.approx(expected, rel=2e-3)


@pytest.mark.parametrize("n", [5, 12, 30])
def test_uniform_ring_stiffness_is_the_exact_ring_sum_of_eq_2_13(n):
    """``K(N)`` of the ring-modes module (an all-pairs sum of planar dipoles) against ``ftilde(N)`` of
    :mod:`~omm_magnets.theory.energetics` (the closed trigonometric sum of eq. 2.13): two formulas, one number."""
    assert rm.uniform_ring_stiffness(n) == pytest.approx(en.ftilde(n), rel=1e-12)


def exact_ring_sum(n, radial_share):
    """Energy (E0) of the regular ring of touching spheres whose dipoles are ``cos(psi) t + sin(psi) r^`` (t the
    tangent, r^ the radius), ``sin(psi) = radial_share``: the all-pairs sum written out here."""
    theta = 2 * np.pi * np.arange(n) / n
    radius = 1.0 / math.sin(math.pi / n)
    x = radius * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    c, s = math.sqrt(1 - radial_share**2), radial_share
    m = c * np.stack([-np.sin(theta), np.cos(theta)], axis=1) + s * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    i, j = np.triu_indices(n, 1)
    r = x[j] - x[i]
    d2 = np.einsum("pk,pk->p", r, r)
    return float(np.sum(K * (np.einsum("pk,pk->p", m[i], m[j]) / d2**1.5
                             - 3 * np.einsum("pk,pk->p", m[i], r) * np.einsum("pk,pk->p", m[j], r) / d2**2.5)))


@pytest.mark.parametrize("n", [7, 12, 30])
def test_uniform_tilt_mode_of_the_rigid_ring_in_closed_form(n):
    """The n = 0 tilt mode: every dipole turns off the tangent by the same ``psi`` (positions cannot breathe with
    rigid contacts). By the mirror symmetry ``U(psi) = A cos^2 psi + B sin^2 psi`` (tangent ``A``, radial ``B``,
    exact sums written here), so ``U'' = 2 (B - A)``; the ring counter-rotates to keep zero angular momentum,
    ``m R^2 alpha' + I (alpha' + psi') = 0``, which leaves the inertia ``N I m R^2 / (m R^2 + I)``:
    ``omega^2 = 2 (B - A)(m R^2 + I) / (N I m R^2)``, ``R = csc(pi/N)``."""
    a, b = exact_ring_sum(n, 0.0), exact_ring_sum(n, 1.0)
    cross = exact_ring_sum(n, math.sin(0.3)) - (a * math.cos(0.3) ** 2 + b * math.sin(0.3) ** 2)
    assert abs(cross) < 1e-13 * abs(a)                           # the mirror kills the cos psi sin psi term
    r2 = 1.0 / math.sin(math.pi / n) ** 2
    omega = math.sqrt(2 * (b - a) * (MASS * r2 + INERTIA) / (n * INERTIA * MASS * r2))
    tilt = [mode for mode in rm.ring_normal_modes(n).modes if mode.n == 0 and mode.kind == "tilt"]
    assert len(tilt) == 1
    assert tilt[0].Omega == pytest.approx(omega, rel=1e-11)       # the model's float64 generalized eigh


def test_breathing_mode_of_the_hertz_ring_in_closed_form():
    """The n = 0 stretch mode of the Hertz ring: all spheres move radially, dipoles stay tangent (the mirror
    decouples the tilt). With spacing ``s``, ``U(s) = U_2 (2/s)^3 + N (2/5) k (2 - s)^{5/2}`` and the kinetic
    energy ``N m R'^2 / 2`` with ``R = s / (2 sin(pi/N))``: ``omega^2 = U''(s) 4 sin^2(pi/N) / (N m)``,
    ``U'' = 96 U_2 / s^5 + (3/2) N k (2 - s)^{1/2}`` at the balanced spacing (found here by brentq)."""
    n, k = 10, 1e4
    u2 = exact_ring_sum(n, 0.0)
    spacing = brentq(lambda s: k * (2 - s) ** 1.5 + 3 * u2 * (2 / s) ** 3 / (n * s), 2 - 1e-2, 2 - 1e-14,
                     xtol=1e-16)
    curvature = 96 * u2 / spacing**5 + 1.5 * n * k * (2 - spacing) ** 0.5
    omega = math.sqrt(curvature * 4 * math.sin(math.pi / n) ** 2 / (n * MASS))
    breathing = [mode for mode in rm.ring_normal_modes(n, contact="hertz", contact_stiffness=k).modes
                 if mode.n == 0 and mode.kind == "stretch"]
    assert len(breathing) == 1
    # the contact's (2 - s)^{1/2} at an overlap of 1e-4 carries brentq's 1e-16 in s as 1e-12 relative
    assert breathing[0].Omega == pytest.approx(omega, rel=1e-9)


def bisector_angles(x):
    """Angle of each sphere's tangent as the bisector of its two bonds, ``alpha_{i-1} + theta_i / 2`` with the
    turning angle ``theta_i`` (an ``atan2`` of the two bonds, free of branch cuts), written here from positions."""
    d = np.roll(x, -1, axis=0) - x                          # bond i: r_{i+1} - r_i
    before = np.roll(d, 1, axis=0)                          # bond i - 1
    turning = np.arctan2(before[:, 0] * d[:, 1] - before[:, 1] * d[:, 0], np.einsum("ij,ij->i", before, d))
    return np.arctan2(before[:, 1], before[:, 0]) + 0.5 * turning, turning


def modes_of_position_energy(energy, n, spring_force, inertia_jacobian=None):
    """``Omega`` (ascending) of a ring whose only coordinates are the centres: ``energy(x)`` differentiated by
    central differences, stiff springs ``k_s = 1e6`` carrying ``spring_force``, masses ``4 pi/3`` and, if given,
    the rotational kinetic energy ``(I/2) |J x'|^2`` of the spheres turning with their tangents."""
    positions, _ = ring_state(n, 2.0)
    q = positions.ravel()
    hessian = central_hessian(lambda p: energy(p.reshape(n, 2)), q, h=1e-4)
    hessian += bond_hessian(positions, spring_force, 1e6)
    mass = MASS * np.eye(2 * n)
    if inertia_jacobian is not None:
        mass += INERTIA * inertia_jacobian.T @ inertia_jacobian
    omega2 = scipy.linalg.eigh(hessian, mass, eigvals_only=True)
    return (np.sign(omega2) * np.sqrt(np.abs(omega2)))[:n]


def test_discrete_elastic_ring_modes_equal_the_bending_ring_built_here():
    """Hoppe's ring made discrete, rebuilt here: point masses on stiff springs, bending energy
    ``(K/4) sum_i theta_i^2`` with the turning angles computed from the positions (``K = K_eff``); its lowest N
    modes against :func:`discrete_elastic_ring_modes` (rigid contacts, analytic turning-angle Jacobian)."""
    n = 12
    bending = lambda x: rm.K_EFF_NATURAL / 4 * float(np.sum(bisector_angles(x)[1] ** 2))  # noqa: E731
    omega = modes_of_position_energy(bending, n, spring_force=0.0)   # bending is scale-free: no spring load
    exact = np.array([mode.Omega for mode in rm.discrete_elastic_ring_modes(n).modes])
    assert len(exact) == n
    assert np.abs(omega[:3]).max() < 1e-3 and np.abs(exact[:3]).max() < 1e-6
    # central differences (h = 1e-4) of an energy ~ 1e-1: 1e-7 of the Hessian; springs: Omega^2 m / k_s ~ 1e-9
    np.testing.assert_allclose(omega[3:], exact[3:], rtol=1e-5)


@pytest.mark.parametrize("inertia", [False, True])
def test_clamped_dipole_modes_equal_the_ring_with_bisector_dipoles_built_here(inertia):
    """Dipoles held on the bisector of their bonds, rebuilt here: the dipole energy of the centres with dipoles at
    :func:`bisector_angles` (so the Hessian carries the tangent's dependence on the centres), stiff springs
    loaded with the virial force ``3U / 2N``, and with ``inertia`` the spheres' spin ``I psi'^2 / 2`` through
    the central-difference Jacobian of the bisector angles; against the model's ``dipoles = "clamped"``."""
    n = 10
    def energy(x):
        return planar_dipole_energy(np.r_[x.ravel(), bisector_angles(x)[0]], n)
    positions, _ = ring_state(n, 2.0)
    u = energy(positions)
    jacobian = None
    if inertia:
        h = 1e-6
        jacobian = np.empty((n, 2 * n))
        for c in range(2 * n):
            step = np.zeros(2 * n)
            step[c] = h
            change = (bisector_angles((positions.ravel() + step).reshape(n, 2))[0]
                      - bisector_angles((positions.ravel() - step).reshape(n, 2))[0])
            jacobian[:, c] = ((change + math.pi) % (2 * math.pi) - math.pi) / (2 * h)   # across atan2's cut
    omega = modes_of_position_energy(energy, n, 3 * u / (2 * n), jacobian)
    model = rm.ring_normal_modes(n, dipoles="clamped", rotational_inertia=inertia)
    exact = np.array([mode.Omega for mode in model.modes])
    assert len(exact) == n
    assert np.abs(omega[:3]).max() < 1e-3
    np.testing.assert_allclose(omega[3:], exact[3:], rtol=1e-5)     # as above


def discrete_elastic_omega(n_spheres, n, stiffness=rm.K_EFF_NATURAL):
    r"""Exact ``Omega`` of harmonic ``n`` of the discrete elastic ring (point masses ``m`` on inextensible bonds
    ``l = 2``, bending energy ``(K/4) sum theta_i^2``), derived by hand: with ``z = e^{2 pi i/N}`` the mode
    ``u_j = P z^{(1+n) j} + Q z^{(1-n) j}`` (complex displacements), inextensibility fixes ``Q/P = -c_+/conj(c_-)``
    with ``|c_+-| = |z^{1 +- n} - 1|``, the turning angles are ``(2/l) Im(P c_+ (1 - z^{-n}) z^{nj})`` and the
    kinetic energy ``(m N/2)(P'^2 + Q'^2)``, so with ``s_k = sin(pi k / N)``

    .. math:: \Omega_n^2 = \frac{4 K s_n^2 s_{n-1}^2 s_{n+1}^2}{m (s_{n-1}^2 + s_{n+1}^2)} ,

    which tends to Hoppe's ``2 K pi^4 n^2 (n^2-1)^2 / (m N^4 (n^2+1))`` for ``N >> n``."""
    s = [math.sin(math.pi * k / n_spheres) ** 2 for k in (n - 1, n, n + 1)]
    return math.sqrt(4 * stiffness * s[0] * s[1] * s[2] / (MASS * (s[0] + s[2])))


@pytest.mark.parametrize("n_spheres", [7, 12, 31])
def test_discrete_elastic_ring_has_the_exact_polygon_dispersion(n_spheres):
    """Every harmonic ``2 <= n < N/2`` of :func:`discrete_elastic_ring_modes` against the dispersion relation
    derived by hand (:func:`discrete_elastic_omega`): no fit, no continuum approximation."""
    ring = rm.discrete_elastic_ring_modes(n_spheres)
    for n in range(2, (n_spheres + 1) // 2):
        # float64 generalized eigh of a problem of size N (measured 5e-14 at N = 31)
        assert ring.mode(n).Omega == pytest.approx(discrete_elastic_omega(n_spheres, n), rel=1e-12)


def test_the_continuum_frequency_and_its_n_minus_two_correction_for_the_discrete_elastic_ring():
    """Expanding the exact dispersion in ``pi/N``: ``ln Omega^2`` gains ``-(pi/N)^2 (2n^4 - n^2 + 1)/(3(n^2+1))``,
    so the paper's continuum ``Omega N^2 = 8.944`` (n = 2) holds with the correction ``1 - 29 pi^2 / (30 N^2)``
    (``-9.54 / N^2``) for a ring of point masses with local bending; the model's ``Omega N^2`` times ``N^2`` of its
    relative miss tends to ``-29 pi^2/30`` with an ``O(N^-2)`` remainder."""
    misses = []
    for n_spheres in (40, 80):
        value = rm.discrete_elastic_ring_modes(n_spheres).Omega_N2
        misses.append((value / rm.OMEGA_N2_CONTINUUM - 1) * n_spheres**2)
    # the next order is O(N^-2) relative to this one: measured 1.1e-3 at N = 40, 2.7e-4 at 80
    assert misses[1] == pytest.approx(-29 * math.pi**2 / 30, rel=1e-3)
    assert abs(misses[1] + 29 * math.pi**2 / 30) < abs(misses[0] + 29 * math.pi**2 / 30)


def test_massless_free_dipoles_follow_the_centres_at_the_minimum_built_here():
    """Without rotational inertia the free dipoles follow the centres adiabatically: here the full Hessian of the
    ring built in the test (central differences, stiff loaded springs) with the angles eliminated by hand
    (``H_xx - H_xa H_aa^-1 H_ax``, the minimum over the angles), masses on the centres only, against the model's
    static condensation (``rotational_inertia=False``)."""
    n = 12
    positions, angles = ring_state(n, 2.0)
    q = np.r_[positions.ravel(), angles]
    u = planar_dipole_energy(q, n)
    hessian = central_hessian(lambda p: planar_dipole_energy(p, n), q)
    hessian[: 2 * n, : 2 * n] += bond_hessian(positions, 3 * u / (2 * n), 1e6)
    h_xx, h_xa, h_aa = hessian[: 2 * n, : 2 * n], hessian[: 2 * n, 2 * n:], hessian[2 * n:, 2 * n:]
    condensed = h_xx - h_xa @ np.linalg.solve(h_aa, h_xa.T)
    omega2 = scipy.linalg.eigh(condensed, MASS * np.eye(2 * n), eigvals_only=True)[:n]
    omega = np.sign(omega2) * np.sqrt(np.abs(omega2))
    exact = np.array([mode.Omega for mode in rm.ring_normal_modes(n, rotational_inertia=False).modes])
    assert len(exact) == n
    assert np.abs(omega[:3]).max() < 1e-3
    np.testing.assert_allclose(omega[3:], exact[3:], rtol=3e-6)   # the differences' error, as for the full ring


def test_ring_assay_inverts_the_frequency_of_the_ring_built_here():
    """The assay's analytic inversion ``B = sqrt(mu0 rho) a omega / Omega_N`` fed with the frequency of spheres of
    known remanence computed from the ring built in this test (its n = 2 mode, stiff springs), not from the model:
    it must return that remanence to the independent model's accuracy (6e-7 in Omega)."""
    from scipy.constants import mu_0
    from omm_magnets.theory import assay
    n, radius, remanence, density = 8, 3e-3, 1.31, 7400.0
    positions, angles = ring_state(n, 2.0)
    u = planar_dipole_energy(np.r_[positions.ravel(), angles], n)
    omega = independent_modes(n, 2.0, first=3 * u / (2 * n), second=1e6)[3]     # n = 2, the lowest bending mode
    frequency = omega * remanence / (math.sqrt(mu_0 * density) * radius) / (2 * math.pi)
    result = assay.ring_remanence(n, radius, frequency, density=density)
    assert result.remanence == pytest.approx(remanence, rel=3e-6)                  # measured 5e-8


def test_large_n_fit_recovers_an_exact_series_and_the_discrete_dispersions_coefficient():
    """:func:`fit_large_n` (the fit behind docs/ring.md's ``c0`` and ``c2``) returns the coefficients of data that
    are exactly ``c0 + c2/N^2 + c4/N^4``, and on the discrete elastic ring's exact dispersion (derived above) its
    ``c2/c0`` is the expansion's ``-29 pi^2/30`` once the ``N^-4`` and ``N^-6`` terms are fitted too."""
    ns = np.array([16, 20, 30, 40, 60, 100, 200], dtype=float)
    exact = {0: 8.9, 2: -85.0, 4: 310.0}
    fit = rm.fit_large_n(ns, [sum(c * n**-p for p, c in exact.items()) for n in ns], (0, 2, 4))
    for p, c in exact.items():
        assert fit[p] == pytest.approx(c, rel=1e-9)                     # lstsq on exact data: conditioning only
    values = [discrete_elastic_omega(int(n), 2) * n**2 for n in ns]
    fit = rm.fit_large_n(ns, values, (0, 2, 4, 6))
    # the N^-8 term left out biases the fit: measured 5e-10 in c0, 6e-7 in c2/c0
    assert fit[0] == pytest.approx(rm.OMEGA_N2_CONTINUUM, rel=1e-8)
    assert fit[2] / fit[0] == pytest.approx(-29 * math.pi**2 / 30, rel=1e-5)


@pytest.mark.parametrize("n", [8, 12, 40])
def test_quadrupole_per_amplitude_is_the_inextensible_fourier_mode_in_closed_form(n):
    """By the ring's C_N symmetry the n = 2 mode's displacement (complex, in the local radial/tangential frame)
    is exactly ``P e^{2 i theta} + Q e^{-2 i theta}``, whatever the energy, and first-order inextensibility fixes
    ``Q/P = -c_+ / conj(c_-)`` with ``c_+- = (z^{1 +- 2} - 1) conj(z - 1)`` (``z = e^{2 pi i/N}``; derived in
    :func:`discrete_elastic_omega`). With radial amplitude ``A = P + Q`` and tangential ``B = P - Q`` the quadrupole
    per pinch is ``kappa = (A - B)/A``, ``= 1 + cos(2 pi/N) / (2 cos^2(pi/N))``: 1.5 in the continuum, 1.464 at 12."""
    from omm_magnets.theory import assay
    z = np.exp(2j * np.pi / n)
    c_plus, c_minus = (z**3 - 1) * np.conj(z - 1), (z**-1 - 1) * np.conj(z - 1)
    ratio = -c_plus / np.conj(c_minus)
    assert abs(ratio.imag) < 1e-14                                     # a real ratio: the mode is consistent
    a, b = 1 + ratio.real, 1 - ratio.real
    kappa = (a - b) / a
    assert kappa == pytest.approx(1 + math.cos(2 * math.pi / n) / (2 * math.cos(math.pi / n) ** 2), rel=1e-13)
    # the model's mode vector from a float64 eigensolver of the magnetic ring: round-off only
    assert assay.quadrupole_per_amplitude(n) == pytest.approx(kappa, rel=1e-12)   # measured 4e-16
