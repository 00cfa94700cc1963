"""The heavy column's exact thresholds (:mod:`omm_magnets.theory.buckling`) against truth that does not share their
code: the column of three spheres from an energy written here and differentiated by mpmath at 30 digits, the
local-bending (discrete elastica) chain of two and three links in closed form, the growth rate of two spheres from
their hand-derived 2 x 2 problem, Greenhill's constant from the first zero of ``J_{-1/3}`` (scipy), the variational
bound of held dipoles, the mirror symmetry of the energy and the straight column's energy as the exact chain sum
plus ``m g z``."""
from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import brentq
from scipy.special import jv

from omm_magnets.theory import buckling as bk
from omm_magnets.theory.constants import GREENHILL_CONSTANT, K_EFF_NATURAL, PAPER_PREFACTOR, ZETA3

K = 4 * math.pi / 9


def column_energy_mp(theta, phi, g):
    """Energy (E0) of the clamped column written from scratch in mpmath: centres from the bond angles, Cartesian
    point-dipole pairs ``k [m_i.m_j - 3 (m_i.r^)(m_j.r^)] / r^3``, gravity ``(4 pi/3) G sum z``; base dipole up."""
    k = 4 * mpmath.pi / 9
    x, z = [mpmath.mpf(0)], [mpmath.mpf(0)]
    for t in theta:
        x.append(x[-1] + 2 * mpmath.sin(t))
        z.append(z[-1] + 2 * mpmath.cos(t))
    m = [(mpmath.mpf(0), mpmath.mpf(1))] + [(mpmath.sin(p), mpmath.cos(p)) for p in phi]
    energy = mpmath.mpf(0)
    for i in range(len(x)):
        for j in range(i + 1, len(x)):
            rx, rz = x[j] - x[i], z[j] - z[i]
            r = mpmath.sqrt(rx * rx + rz * rz)
            mi_r, mj_r = m[i][0] * rx + m[i][1] * rz, m[j][0] * rx + m[j][1] * rz
            energy += k * ((m[i][0] * m[j][0] + m[i][1] * m[j][1]) / r**3 - 3 * mi_r * mj_r / r**5)
    return energy + 4 * mpmath.pi / 3 * g * mpmath.fsum(z)


def three_sphere_threshold_mp(energy):
    """``G_c`` of a column of three from its magnetic ``energy(t1, t2, p1, p2)`` (mpmath): the 4 x 4 Hessian at the
    straight column by mpmath's numerical differentiation at 30 digits, the dipoles eliminated (Schur complement),
    then ``det(S - G D) = 0`` with ``D = (8 pi/3) diag(2, 1)`` solved as a quadratic (its smaller root)."""
    with mpmath.workdps(30):
        h = mpmath.matrix(4, 4)
        for a in range(4):
            for b in range(4):
                order = [0, 0, 0, 0]
                order[a] += 1
                order[b] += 1
                h[a, b] = mpmath.diff(energy, (0, 0, 0, 0), tuple(order))
        s = h[0:2, 0:2] - h[0:2, 2:4] * mpmath.inverse(h[2:4, 2:4]) * h[0:2, 2:4].T
        w = 8 * mpmath.pi / 3
        # det([[s00 - 2 w G, s01], [s01, s11 - w G]]) = 2 w^2 G^2 - w (s00 + 2 s11) G + (s00 s11 - s01^2)
        a2, a1, a0 = 2 * w * w, -w * (s[0, 0] + 2 * s[1, 1]), s[0, 0] * s[1, 1] - s[0, 1] ** 2
        return float((-a1 - mpmath.sqrt(a1 * a1 - 4 * a2 * a0)) / (2 * a2))


def three_sphere_energy(t1, t2, p1, p2):
    return column_energy_mp((t1, t2), (p1, p2), 0)


def test_three_spheres_threshold_from_an_energy_differentiated_at_30_digits():
    """N = 3 by :func:`three_sphere_threshold_mp` of the energy written here: nothing shared with the hyper-dual
    code."""
    # 1e-12: the package's float64 eigenproblem; mpmath's Hessian is good to ~1e-25
    assert bk.critical_g(3).g_c == pytest.approx(three_sphere_threshold_mp(three_sphere_energy), rel=1e-12)


def test_minimisation_brackets_the_three_sphere_threshold_derived_here():
    """The paper's method, energy minimisation from a tilted start bisected on ``G``, brackets the independent
    threshold of three spheres (mpmath) within its ``rtol``: linear stability is not needed to find it."""
    exact = three_sphere_threshold_mp(three_sphere_energy)
    low, high = bk.critical_g_by_minimisation(3, 0.5 * exact, 2.0 * exact, rtol=1e-5)
    # the straight column's softest mode stiffens as sqrt(G_c - G): the bracket sits at the threshold to 1e-5
    assert low <= exact * (1 + 1e-9) and high >= exact * (1 - 1e-9)
    assert high - low <= 1e-5 * high


def test_column_assay_of_three_inverts_the_threshold_derived_here():
    """A column that stands at 3 spheres bounds the remanence from below by ``B^2 = mu0 rho g a / G_c(3)``, with
    ``G_c(3)`` from mpmath here and scipy's ``mu_0``: the assay's analytic inversion."""
    from scipy.constants import g as gravity
    from scipy.constants import mu_0
    from omm_magnets.theory import assay
    result = assay.column_remanence(2e-3, stands=3, density=7400.0, gravity=gravity, base_stiffnesses=())
    exact = math.sqrt(mu_0 * 7400.0 * gravity * 2e-3 / three_sphere_threshold_mp(three_sphere_energy))
    assert result.low == pytest.approx(exact, rel=1e-12)


def test_two_spheres_threshold_and_mode_from_the_energy_written_here():
    """N = 2 from :func:`column_energy_mp` too: ``E = (pi/18)[cos phi - 3 cos theta cos(phi - theta)] +
    (8 pi/3) G cos theta``, Hessian ``(pi/18)[[6, -3], [-3, 2]] - diag(8 pi G/3, 0)``; the Schur complement
    ``pi/12`` gives ``G_c = 1/32`` and the mode ``phi = (3/2) theta``, here from mpmath's derivatives."""
    with mpmath.workdps(30):
        def energy(t, p):
            return column_energy_mp((t,), (p,), 0)
        h_tt = mpmath.diff(energy, (0, 0), (2, 0))
        h_tp = mpmath.diff(energy, (0, 0), (1, 1))
        h_pp = mpmath.diff(energy, (0, 0), (0, 2))
        assert float(h_tt) == pytest.approx(6 * math.pi / 18, rel=1e-20)
        assert float(h_tp) == pytest.approx(-3 * math.pi / 18, rel=1e-20)
        assert float(h_pp) == pytest.approx(2 * math.pi / 18, rel=1e-20)
        g_c = (h_tt - h_tp**2 / h_pp) / (8 * mpmath.pi / 3)
    result = bk.critical_g(2)
    assert float(g_c) == pytest.approx(1 / 32, rel=1e-25)
    assert result.g_c == pytest.approx(float(g_c), rel=1e-13)                      # float64 eigenproblem
    assert result.mode_phi[0] / result.mode_theta[0] == pytest.approx(float(-h_tp / h_pp), rel=1e-12)


def test_column_energy_is_even_under_the_mirror_and_the_straight_column_is_an_equilibrium():
    """``x -> -x`` maps the column at ``q`` onto the one at ``-q``: ``E(q) = E(-q)`` for random tilts, so the
    gradient vanishes at ``q = 0`` for every ``G`` (the straight column is an equilibrium)."""
    rng = np.random.default_rng(3)
    for n in (3, 6):
        for _ in range(3):
            q = rng.normal(scale=0.3, size=2 * (n - 1))
            g = rng.uniform(0, 0.01)
            assert bk.column_energy(n, q, g) == pytest.approx(bk.column_energy(n, -q, g), rel=1e-14)
        der = bk.column_derivatives(n, np.zeros(2 * (n - 1)))
        assert np.abs(der.gradient(0.007)).max() < 1e-14


def test_straight_column_energy_is_the_chain_sum_plus_the_weight_of_each_sphere():
    """At ``q = 0`` the column is a head-to-tail chain: ``-(pi/9) sum_j (n - j)/j^3`` (the exact sum, written here)
    plus ``(4 pi/3) G sum_k 2k = (4 pi/3) G n (n - 1)``."""
    for n in (2, 5, 12):
        j = np.arange(1, n)
        chain = -math.pi / 9 * np.sum((n - j) / j**3)
        for g in (0.0, 0.004):
            expected = chain + 4 * math.pi / 3 * g * n * (n - 1)
            assert bk.column_energy(n, np.zeros(2 * (n - 1)), g) == pytest.approx(expected, rel=1e-13)


@pytest.mark.parametrize("n, closed_form", [
    (2, 3.0 / (16 * math.pi)),                                   # kappa / (8 pi / 3), kappa = K / 2
    (3, 3.0 * (1 - 1 / math.sqrt(2)) / (16 * math.pi)),          # 2 (1 - x)^2 = 1, x = w G / kappa
    (3.5, 3.0 * (1 + 1 / math.sqrt(2)) / (16 * math.pi)),        # N = 3's second root, x = 1 + 1/sqrt 2
])
def test_discrete_elastica_threshold_of_two_and_three_spheres_in_closed_form(n, closed_form):
    """The local-bending chain (joint springs ``kappa = K/2``, clamp at the base): N = 2 has one joint,
    ``kappa theta^2 / 2`` against ``(8 pi/3) G theta^2 / 2``, so ``G_c = 3 K / (16 pi)``; N = 3 has
    ``S = kappa [[2, -1], [-1, 1]]``, ``D = (8 pi/3) diag(2, 1)`` and ``det(S - G D) = 0`` gives
    ``G_c = 3 K (1 - 1/sqrt 2) / (16 pi)`` and a second threshold at ``1 + 1/sqrt 2`` (the row ``n = 3.5``: N = 3's
    second eigenvalue, from the same eigenproblem written here with scipy; parametrised per unit ``K``)."""
    for stiffness in (1.0, K_EFF_NATURAL):
        if n == 3.5:
            kappa, w = stiffness / 2, 8 * math.pi / 3
            values = scipy.linalg.eigh(kappa * np.array([[2.0, -1.0], [-1.0, 1.0]]), w * np.diag([2.0, 1.0]),
                                       eigvals_only=True)
            assert bk.discrete_elastica_critical_g(3, stiffness) == pytest.approx(values[0], rel=1e-13)
            assert values[1] == pytest.approx(closed_form * stiffness, rel=1e-13)
        else:
            assert bk.discrete_elastica_critical_g(n, stiffness) == pytest.approx(closed_form * stiffness,
                                                                                   rel=1e-13)


def test_growth_rate_of_two_spheres_solves_their_hand_derived_quadratic():
    """N = 2 linearised: ``M q'' + gamma M q' + H q = 0`` with ``M = diag(4 m, (2/5) m)``, ``m = 4 pi/3`` and
    ``H = (pi/18)[[6, -3], [-3, 2]] - diag(8 pi G/3, 0)`` (hand-derived; see the test above). The largest root
    ``mu`` of ``det(-H - mu M) = 0`` gives ``sigma = (-gamma + sqrt(gamma^2 + 4 mu)) / 2`` past the threshold
    (``mu > 0``) and below it while ``gamma^2 + 4 mu >= 0`` (overdamped decay); an underdamped mode decays at
    ``gamma / 2``."""
    m = 4 * math.pi / 3
    m1, m2 = 4 * m, 0.4 * m
    for g in (0.01, 0.025, 0.04, 0.1, 0.5):            # G_c = 1/32 = 0.03125
        for drag in (0.0, 0.05, 0.5, 1.0):
            a11, a12, a22 = -(6 * math.pi / 18 - 8 * math.pi * g / 3), 3 * math.pi / 18, -2 * math.pi / 18
            b, c = -(a11 * m2 + a22 * m1), a11 * a22 - a12**2
            mu = (-b + math.sqrt(b * b - 4 * m1 * m2 * c)) / (2 * m1 * m2)
            assert (mu > 0) == (g > 1 / 32)
            sigma = (-drag + math.sqrt(drag**2 + 4 * mu)) / 2 if drag**2 + 4 * mu >= 0 else -drag / 2
            # float64 eigh against the quadratic's root; abs for the sigma = 0 of an undamped stable column
            assert bk.growth_rate(2, g, drag) == pytest.approx(sigma, rel=1e-10, abs=1e-14)


def test_greenhill_constant_is_nine_quarters_of_the_first_zero_of_bessel_j_minus_one_third_squared():
    """The heavy clamped-free column buckles at ``rho_l g L^3 / K = (9/4) j^2`` with ``j`` the first zero of
    ``J_{-1/3}`` (Greenhill 1881), found here with scipy's Bessel function and brentq."""
    j = brentq(lambda x: jv(-1.0 / 3.0, x), 1.0, 2.5, xtol=1e-15)
    assert 2.25 * j**2 == pytest.approx(GREENHILL_CONSTANT, rel=1e-6)      # the constant is quoted to 7 digits


def test_paper_prefactor_follows_from_greenhill_and_the_effective_stiffness():
    """With ``L = 2 a N``, ``rho_l = 2 pi rho a^2 / 3`` and ``K = K_eff B^2 a^4 / mu0``, Greenhill's condition reads
    ``(16 pi / 3) G N^3 = 7.8373 K_eff``, so ``N_c G^(1/3) = (3 * 7.8373 K_eff / (16 pi))^(1/3) = 0.481657``: the
    paper's 0.4817 is this rounded to four places."""
    derived = (3 * GREENHILL_CONSTANT * (math.pi / 18 * (ZETA3 + 1 / 6)) / (16 * math.pi)) ** (1 / 3)
    assert bk.paper_prefactor_from_theory() == pytest.approx(derived, rel=1e-14)
    assert derived == pytest.approx(0.481657, abs=1e-6)
    assert round(derived, 4) == PAPER_PREFACTOR


@pytest.mark.parametrize("n", [3, 6, 12])
def test_holding_the_dipoles_on_the_tangent_can_only_raise_the_threshold(n):
    """Variational bound: the free dipoles minimise the energy over their angles for given bonds, so the
    stiffness with dipoles held on the tangent dominates the relaxed one (Loewner order: ``S_tangent - S_free``
    positive semi-definite, checked) and each generalized eigenvalue, ``G_c`` first, can only rise."""
    s_free, _, _ = bk.bending_stiffness_matrix(n, "free")
    s_tangent, _, _ = bk.bending_stiffness_matrix(n, "tangent")
    assert np.linalg.eigvalsh(s_tangent - s_free).min() > -1e-13 * np.abs(s_free).max()
    free, tangent = bk.critical_g(n, "free"), bk.critical_g(n, "tangent")
    assert tangent.g_c >= free.g_c
    assert np.all(tangent.higher_g[: n - 2] >= free.higher_g[: n - 2] * (1 - 1e-12))


def test_two_spheres_on_a_base_of_finite_stiffness_buckle_at_the_series_spring_threshold():
    """N = 2 with the base's dipole held by ``(k_b/2) phi_0^2``: to second order, with ``a = phi_0 - theta`` and
    ``b = phi_1 - theta``, the pair energy is ``(pi/18)(a^2 + b^2 + a b)`` (hand expansion of
    ``(k/8)[cos(a - b) - 3 cos a cos b]``). The top dipole relaxes to ``b = -a/2``, leaving ``(pi/24) a^2``: a spring
    ``pi/12`` in series with ``k_b``, so ``G_c = k_b / (32 (k_b + pi/12))`` (1/32 for the clamp, 0 for a pivot)."""
    for k_b in (0.0, 0.01, 0.2617, 1.0, 50.0):
        expected = k_b / (32 * (k_b + math.pi / 12))
        assert bk.critical_g(2, base_stiffness=k_b).g_c == pytest.approx(expected, rel=1e-12, abs=1e-15)


def test_nearest_neighbour_column_of_three_from_the_energy_written_here():
    """``max_separation = 1`` keeps only touching pairs: the column of three without its (0, 2) pair, from
    :func:`column_energy_mp` with that pair subtracted, by :func:`three_sphere_threshold_mp`. The far pair stiffens
    the column: the full ``G_c(3)`` lies above the nearest-neighbour one (8.6 %)."""
    def energy(t1, t2, p1, p2):
        k = 4 * mpmath.pi / 9                        # at the working precision of the differentiation
        full = column_energy_mp((t1, t2), (p1, p2), 0)
        # the (0, 2) pair: base dipole up at the origin, sphere 2 at the end of both bonds
        rx, rz = 2 * mpmath.sin(t1) + 2 * mpmath.sin(t2), 2 * mpmath.cos(t1) + 2 * mpmath.cos(t2)
        r = mpmath.sqrt(rx * rx + rz * rz)
        far = k * (mpmath.cos(p2) / r**3 - 3 * rz * (mpmath.sin(p2) * rx + mpmath.cos(p2) * rz) / r**5)
        return full - far
    g_c = three_sphere_threshold_mp(energy)
    assert bk.critical_g(3, max_separation=1).g_c == pytest.approx(float(g_c), rel=1e-12)   # float64 eigh
    assert bk.critical_g(3).g_c > float(g_c)          # the far pair stiffens (measured 8.6 %)


def test_buckled_column_is_a_true_minimum_below_the_straight_one():
    """Past the threshold (G = 1.5 G_c, N = 6) the relaxed column satisfies the second-order sufficient conditions
    by central differences of :func:`column_energy` (not the hyper-dual derivatives the minimiser used): zero
    gradient, positive definite Hessian; its energy lies below the straight column's, and below the threshold
    (G = 0.7 G_c) it relaxes back to the straight column with the energy of the exact chain sum plus ``m g z``."""
    n = 6
    g_c = bk.critical_g(n).g_c
    buckled = bk.relax_column(n, 1.5 * g_c)
    assert buckled.buckled and buckled.converged
    f = lambda q: bk.column_energy(n, q, 1.5 * g_c)  # noqa: E731
    q, h = buckled.q, 1e-4
    eye = np.eye(len(q)) * h
    gradient = np.array([(f(q + e) - f(q - e)) / (2 * h) for e in eye])
    hessian = np.array([[(f(q + a + b) - f(q + a - b) - f(q - a + b) + f(q - a - b)) / (4 * h * h) for b in eye]
                        for a in eye])
    # central differences: truncation h^2 |E'''| ~ 1e-8, round-off eps |E| / h ~ 1e-11 (gradient)
    assert np.abs(gradient).max() < 1e-7
    assert np.linalg.eigvalsh(0.5 * (hessian + hessian.T)).min() > 1e-4
    straight = bk.column_energy(n, np.zeros_like(q), 1.5 * g_c)
    assert buckled.energy < straight - 1e-6
    standing = bk.relax_column(n, 0.7 * g_c)
    j = np.arange(1, n)
    exact = -math.pi / 9 * np.sum((n - j) / j**3) + 4 * math.pi / 3 * 0.7 * g_c * n * (n - 1)
    assert not standing.buckled and standing.energy == pytest.approx(exact, rel=1e-12)


def test_growth_rate_of_three_spheres_from_the_energy_and_kinetic_energy_written_here():
    """N = 3 linearised from scratch: the full 4 x 4 Hessian of :func:`column_energy_mp` (mpmath, gravity
    included), the kinetic energy ``(m/2) sum_k x_k'^2 + (I/2) sum phi'^2`` with ``x_k = 2 sum_{l<=k} theta_l``
    (the heights change at second order), so ``M = diag(4 m L^T L, (2/5) m)``; the largest ``mu`` of
    ``-H v = mu M v`` (mpmath's symmetric eigensolver on ``M^-1/2 (-H) M^-1/2``) gives the growth rate."""
    m = 4 * mpmath.pi / 3
    for g in (0.004, 0.009, 0.03):                       # G_c(3) = 0.00635: one below, two above
        with mpmath.workdps(30):
            def energy(t1, t2, p1, p2, g=g):
                return column_energy_mp((t1, t2), (p1, p2), g)
            h = mpmath.matrix(4, 4)
            for a in range(4):
                for b in range(4):
                    order = [0, 0, 0, 0]
                    order[a] += 1
                    order[b] += 1
                    h[a, b] = mpmath.diff(energy, (0, 0, 0, 0), tuple(order))
            lower = mpmath.matrix([[1, 0], [1, 1]])
            mass_theta = 4 * m * lower.T * lower
            scale = mpmath.matrix(4, 4)                    # M^-1/2, block by block
            values, vectors = mpmath.eigsy(mass_theta)
            root = vectors * mpmath.diag([1 / mpmath.sqrt(v) for v in values]) * vectors.T
            for a in range(2):
                for b in range(2):
                    scale[a, b] = root[a, b]
            scale[2, 2] = scale[3, 3] = 1 / mpmath.sqrt(0.4 * m)
            mu = max(mpmath.eigsy(scale * (-h) * scale)[0])
        for drag in (0.0, 0.3):
            sigma = (-drag + math.sqrt(drag**2 + 4 * float(mu))) / 2 if drag**2 + 4 * mu >= 0 else -drag / 2
            # the package's float64 eigh against 30 digits; abs for the undamped stable column's sigma = 0
            assert bk.growth_rate(3, g, drag) == pytest.approx(sigma, rel=1e-9, abs=1e-12)


def test_column_assay_on_an_imperfect_base_of_two_spheres_in_closed_form():
    """The assay's rows for bases of finite stiffness, N = 2 standing: ``B^2 = mu0 rho g a / G_c(k_b)`` with the
    series-spring threshold ``G_c = k_b / (32 (k_b + pi/12))`` derived above, and scipy's ``mu_0``."""
    from scipy.constants import g as gravity
    from scipy.constants import mu_0
    from omm_magnets.theory import assay
    result = assay.column_remanence(2.5e-3, stands=2, density=7500.0, gravity=gravity, base_stiffnesses=(5.0, 0.3))
    weight = mu_0 * 7500.0 * gravity * 2.5e-3
    for k_b, low, high in result.imperfect_base:
        assert high is None
        assert low == pytest.approx(math.sqrt(weight * 32 * (k_b + math.pi / 12) / k_b), rel=1e-12)
    assert result.low == pytest.approx(math.sqrt(32 * weight), rel=1e-12)
