"""Energetics of chains, rings, sheets and helices (:mod:`omm_magnets.theory.energetics`) against truth that does
not share their code: the finite chain's energy in Hurwitz zeta functions (mpmath) at every length and its
Euler-Maclaurin series to ``N^-3``, the ring of two by hand, the infinite helix by a brute-force sum of the pair
energy written here with a bounded tail, the paper's cylinder formulas at their own root, and the small numerical
helpers on inputs whose answer is known in closed form."""
from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest

from omm_magnets.theory import energetics as en
from omm_magnets.systems.helix import contact_helix
from omm_magnets.units import SphereUnits

K = 4 * math.pi / 9


@pytest.mark.parametrize("n", [1, 2, 3, 17, 1000, 100000])
def test_finite_chain_energy_in_hurwitz_zeta_functions(n):
    """``sum_{j<n} (n - j)/j^3 = n H^(3)_{n-1} - H^(2)_{n-1}`` and ``H^(s)_{n-1} = zeta(s) - zeta(s, n)`` (Hurwitz),
    so ``U_n = -(pi/9) [n (zeta(3) - zeta(3, n)) - zeta(2) + zeta(2, n)]`` exactly: mpmath at 30 digits for every
    ``n`` (``n = 1``: no pair, ``n = 2``: ``-pi/9``, ``n = 3``: ``-17 pi/72``)."""
    with mpmath.workdps(30):
        exact = -mpmath.pi / 9 * (n * (mpmath.zeta(3) - mpmath.zeta(3, n)) - mpmath.zeta(2) + mpmath.zeta(2, n))
    # float64 fsum of n terms: a few ulps of the total (1e-15 relative); abs for n = 1 (U = 0)
    assert en.chain_energy(n) == pytest.approx(float(exact), rel=1e-14, abs=1e-15)
    if n in (2, 3):
        assert en.chain_energy(n) == pytest.approx({2: -math.pi / 9, 3: -17 * math.pi / 72}[n], rel=1e-15)


def test_finite_chain_end_correction_to_third_order():
    """Euler-Maclaurin for the Hurwitz tails, ``zeta(3, n) = 1/2n^2 + 1/2n^3 + 1/4n^4 + ...`` and ``zeta(2, n) =
    1/n + 1/2n^2 + 1/6n^3 - ...``, gives ``U_n - n u_inf = pi^3/54 - pi/(18 n) + pi/(108 n^3) + O(n^-5)``: no
    ``n^-2`` term. What the three terms leave, times ``n^3``, must vanish like ``n^-2``."""
    for n in (50, 100, 200, 400):
        excess = en.chain_energy(n) - n * en.infinite_chain_energy_per_sphere()
        residual = excess - (math.pi**3 / 54 - math.pi / (18 * n))
        # the n^-5 term over the n^-3 one is ~ 1/n^2; float64 cancellation in excess ~ n eps ~ 1e-13
        assert residual * n**3 == pytest.approx(math.pi / 108, rel=2.0 / n**2 + 1e-13 * n**4)


def test_ring_of_two_is_an_antiparallel_side_by_side_pair():
    """N = 2: the 'polygon' is two touching spheres whose tangent dipoles are antiparallel and perpendicular to
    the bond, ``U = -k / 2^3 = -pi/18`` (closed form); the ring then lies above the chain of two by ``pi/18``."""
    assert en.ring_energy(2) == pytest.approx(-math.pi / 18, rel=1e-15)
    assert en.ring_excess_over_finite_chain(2) == pytest.approx(math.pi / 18, rel=1e-14)


def test_ring_excess_leading_coefficient_is_the_papers_and_ftilde_variants_differ_by_the_polygon_factor():
    """``A_1 = (pi^3/18)(zeta(3) + 1/6)`` as printed in eq. (2.14) (zeta(3) from mpmath); the circumradius variant
    of the stiffness differs from ``ftilde`` by exactly ``(pi/N)^2 / sin^2(pi/N)``: ``K = dU L / (2 pi^2)`` with
    ``R = N/pi`` against ``R = csc(pi/N)``."""
    zeta3 = float(mpmath.zeta(3))
    assert en.RING_EXCESS_COEFFICIENTS[0] == pytest.approx(math.pi**3 / 18 * (zeta3 + 1 / 6), rel=1e-15)
    for n in (5, 12, 100):
        ratio = en.ftilde_circumradius(n) / en.ftilde(n)
        assert ratio == pytest.approx((math.pi / n) ** 2 / math.sin(math.pi / n) ** 2, rel=1e-13)


def brute_force_helix_energy(n_per_turn, big_m=200_000):
    """Per-sphere energy of the infinite contact helix with tangent dipoles, summed here by brute force: the pair
    energy of spheres ``0`` and ``m`` from their positions ``(R cos m theta, R sin m theta, m h)`` and dipoles
    ``c e_phi + s e_z`` to ``m = M`` (pairs ``(0, -m)`` equal ``(0, m)`` by screw symmetry, so the per-sphere energy
    is the one-sided sum), plus the smooth part of the tail. Beyond ``M``, ``d -> m h`` and ``m_0 . d -> s m h``, so
    ``U(m) -> (k / (m h)^3)(c^2 cos m theta - 2 s^2)``: the smooth tail ``-2 s^2 (k/h^3) zeta(3, M + 1)`` (mpmath)
    is added; the oscillating tail is at most ``k c^2 / (h^3 M^3 sin(theta/2))`` (summation by parts), returned
    as the bound, the corrections of relative order ``(R / h M)^2`` being far below it."""
    helix = contact_helix(n_per_turn)
    psi = helix.tangent_pitch
    c, s = math.cos(psi), math.sin(psi)
    m = np.arange(1, big_m + 1, dtype=float)
    angle = m * helix.twist
    r = np.stack([helix.radius * (np.cos(angle) - 1), helix.radius * np.sin(angle), m * helix.rise], axis=1)
    m0 = np.array([0.0, c, s])
    mm = np.stack([-c * np.sin(angle), c * np.cos(angle), np.full_like(m, s)], axis=1)
    d2 = np.einsum("ij,ij->i", r, r)
    pair = K * ((mm @ m0) / d2**1.5 - 3 * (r @ m0) * np.einsum("ij,ij->i", mm, r) / d2**2.5)
    with mpmath.workdps(30):
        smooth_tail = float(-2 * s * s * K / helix.rise**3 * mpmath.zeta(3, big_m + 1))
    bound = K * c * c / (helix.rise**3 * big_m**3 * abs(math.sin(0.5 * helix.twist)))
    return math.fsum(pair) + smooth_tail, bound


@pytest.mark.parametrize("n_per_turn", [3, 8])
def test_infinite_helix_against_a_brute_force_sum_with_a_bounded_tail(n_per_turn):
    """:func:`infinite_helix_energy` (8192 terms and a Lerch-function tail) against
    :func:`brute_force_helix_energy` (2e5 terms written here), within the latter's tail bound."""
    direct, oscillating = brute_force_helix_energy(n_per_turn)
    result = en.infinite_helix_energy(n_per_turn)
    assert abs(result.tail) > 1e3 * (oscillating + 1e-13)          # the package's tail is really being tested
    # fsum of 2e5 pair energies: rounding 1e-15 relative of u ~ 1; plus the oscillating tail's bound
    assert result.value == pytest.approx(direct, abs=oscillating + 1e-13)


def test_exact_energetics_let_a_cylinder_of_five_a_turn_roll_not_seven():
    """The paper's claim that rolling needs ``N >= 7`` (eq. 4.5), checked with helix energies summed here by brute
    force: the energy gained per sphere rolled from the infinite chain, ``u_chain - u_helix(N)``, is negative at
    N = 4 and positive from N = 5 (docs/energetics.md claim 10), and the threshold interpolated linearly in
    ``N^-2`` is the package's ``N_c = 4.21``, not 6.17."""
    gains = {}
    for n in range(3, 8):
        energy, bound = brute_force_helix_energy(n, big_m=50_000)
        gains[n] = en.infinite_chain_energy_per_sphere() - energy
        assert abs(gains[n]) > 1e3 * bound                          # the signs are far above the tail's bound
    assert gains[4] < 0 < gains[5]
    exact = en.critical_turn(gains)
    assert exact == pytest.approx(4.21, abs=5e-3)
    package = en.critical_turn({n: en.infinite_chain_energy_per_sphere() - en.infinite_helix_energy(n).value
                                for n in range(3, 8)})
    assert exact == pytest.approx(package, rel=1e-9)                  # the two sums agree to 4e-13 in u


def test_paper_terminal_velocity_vanishes_at_its_critical_turn_and_is_linear_in_n_minus_two():
    """Eq. (4.5) ``v^2 mu0 rho / B^2 = (1/144)[6 alpha zeta(3) - pi^2 (6 zeta(3) + 1)/N^2]`` is zero at
    ``N_c = pi sqrt((6 zeta(3) + 1)/(6 alpha zeta(3)))`` (6.17 for alpha = 0.295, the paper's) and linear in
    ``N^-2`` with slope ``-pi^2 (6 zeta(3) + 1)/144``; the intercept is ``alpha zeta(3)/24``."""
    zeta3 = float(mpmath.zeta(3))
    n_c = en.paper_critical_turn()
    assert abs(en.paper_terminal_velocity_squared(n_c)) < 1e-16
    assert n_c == pytest.approx(6.17, abs=5e-3)
    ns = np.array([7.0, 9.0, 15.0, 40.0])
    slope = np.polyfit(ns**-2.0, en.paper_terminal_velocity_squared(ns), 1)
    np.testing.assert_allclose(slope, [-math.pi**2 * (6 * zeta3 + 1) / 144, 0.295 * zeta3 / 24], rtol=1e-12)


def test_terminal_velocity_is_the_si_energy_balance_of_a_rolling_cylinder():
    """Each sphere rolled up carries ``m v^2`` (a thin rolling shell: half translation, half rotation) paid by
    its energy gain ``dU``: in SI ``v^2 = dU / m``, so ``v^2 mu0 rho / B^2`` from :class:`SphereUnits` (scipy's
    ``mu_0``) must equal :func:`terminal_velocity_squared` of the gain in ``E0``."""
    units = SphereUnits(2.5e-3, 1.3, 7400.0)
    for gain in (0.01, 0.2, 1.5):
        v2 = gain * units.energy / units.mass
        assert v2 * units.density * 4e-7 * math.pi / units.remanence**2 == pytest.approx(
            float(en.terminal_velocity_squared(gain)), rel=1e-8)   # CODATA mu_0 vs 4 pi 1e-7: 5e-10 apart


def test_critical_turn_is_exact_for_a_gain_linear_in_n_minus_two():
    """A gain ``A - B / N^2`` (the form of eq. 4.5) changes sign at ``sqrt(B / A)``: interpolating linearly in
    ``N^-2`` must return it exactly, whichever pair of integers brackets it."""
    for a, b in ((0.02, 0.9), (1.0, 70.0), (0.3, 3.1)):
        gains = {n: a - b / n**2 for n in range(2, 40)}
        assert en.critical_turn(gains) == pytest.approx(math.sqrt(b / a), rel=1e-12)
    assert en.critical_turn({n: 1.0 + n for n in range(3, 9)}) is None      # never negative: no threshold


def test_power_law_exponent_recovers_an_exact_power_law_and_alpha_inverts_the_sheet_formula():
    """``c n^-p`` returns ``(p, c)``; ``alpha_from_energy`` inverts ``u = -pi zeta(3)(2 + alpha)/18``, and the
    chain alone (``u = -pi zeta(3)/9``) is ``alpha = 0``: the sheet formula reduces to the chain without rows."""
    n = np.array([10, 20, 40, 80, 160])
    p, c = en.power_law_exponent(n, -0.7 * n**-3.0)
    assert p == pytest.approx(3.0, rel=1e-12) and c == pytest.approx(0.7, rel=1e-11)
    zeta3 = float(mpmath.zeta(3))
    for alpha in (0.0, 0.295, 1.3):
        assert en.alpha_from_energy(-math.pi * zeta3 * (2 + alpha) / 18) == pytest.approx(alpha, abs=1e-14)
    assert en.alpha_from_energy(en.infinite_chain_energy_per_sphere()) == pytest.approx(0.0, abs=1e-15)


def test_finite_helix_grows_by_the_infinite_helix_energy_per_sphere():
    """``E(p) = p u + c + O(1/p)`` for ``p`` spheres on the helix (two ends of fixed cost), so
    ``(E(2p) - E(p)) / p`` tends to the per-sphere energy of the infinite helix: the finite screw sum against the
    infinite sum with its Lerch-function tail, two independent routes, to ``O(p^-2)``."""
    for n_per_turn in (3, 7):
        u = en.infinite_helix_energy(n_per_turn).value
        p = 4000
        slope = (en.finite_helix_energy(n_per_turn, 2 * p) - en.finite_helix_energy(n_per_turn, p)) / p
        # the ends' O(1/p) terms leave O(1/p^2) ~ 1e-7 of u in the slope (measured below 1e-7)
        assert slope == pytest.approx(u, rel=1e-6)


def test_ring_falls_below_the_finite_chain_by_pi_cubed_over_54_with_its_one_over_n_term():
    """From the two series, ``U_ring = N u + A_1/N + O(N^-3)`` and ``U_chain = N u + pi^3/54 - pi/(18 N) +
    O(N^-3)``: ``U_ring - U_chain = -pi^3/54 + (A_1 + pi/18)/N + O(N^-3)``, so the product with ``N`` of what the
    constant leaves tends to ``A_1 + pi/18`` (``A_1 = (pi^3/18)(zeta(3) + 1/6)``, mpmath's zeta(3))."""
    a1 = math.pi**3 / 18 * (float(mpmath.zeta(3)) + 1 / 6)
    for n in (100, 200, 400):
        gap = en.ring_excess_over_finite_chain(n)
        # the O(N^-3) terms leave O(N^-2) in the product (measured -5.71 / N^2)
        assert (gap + math.pi**3 / 54) * n == pytest.approx(a1 + math.pi / 18, abs=30.0 / n**2)


def test_sheet_rows_fall_off_as_the_bessel_function_asymptotics():
    """Row ``j`` of the sheet costs ``2k (pi q)^2 K_0(pi q sqrt(3) j) (-1)^{q j}`` summed over ``q``; the ``q = 1``
    term dominates and ``K_0(x) ~ sqrt(pi / 2x) e^{-x}``, so successive rows alternate in sign and shrink by
    ``e^{pi sqrt 3} sqrt((j+1)/j)`` (1 + O(1/x) from the Bessel series, ``x = pi sqrt(3) j``)."""
    for j in (3, 4, 5):
        ratio = en.lattice_row_energy(j) / en.lattice_row_energy(j + 1)
        expected = -math.exp(math.pi * math.sqrt(3)) * math.sqrt((j + 1) / j)
        # K_0's next factor (1 - 1/8x) differs between the rows by (1/j - 1/(j+1)) / (8 pi sqrt 3): 1.9e-3 at
        # j = 3 (measured 1.8e-3); twice that bounds it
        assert ratio == pytest.approx(expected, rel=2 * (1 / j - 1 / (j + 1)) / (8 * math.pi * math.sqrt(3)))


def test_paper_cylinder_energy_is_the_sheet_plus_the_chain_bending_energy_of_its_circumference():
    """Eq. (4.4) read term by term: ``-(pi/18) zeta(3)(2 + alpha)`` is the flat sheet's energy per sphere (the
    sheet formula of section 4b) and the ``N^-2`` term is the bending energy of a chain of stiffness ``K_eff``
    rolled to the cylinder's radius ``R = N a / pi`` (circumference ``2 a N``): ``(K/2R^2)`` per unit length times
    ``2a`` per sphere, ``pi^2 K_eff / N^2``."""
    zeta3 = float(mpmath.zeta(3))
    sheet = -math.pi * zeta3 * (2 + 0.295) / 18
    for n in (5, 9, 40):
        bending = (en.K_EFF_NATURAL / (2 * (n / math.pi) ** 2)) * 2
        assert float(en.paper_helix_energy_per_sphere(n)) == pytest.approx(sheet + bending, rel=1e-14)
    assert en.alpha_from_energy(float(en.paper_helix_energy_per_sphere(1e9))) == pytest.approx(0.295, abs=1e-12)


def test_chain_energy_per_sphere_in_harmonic_numbers_of_each_end():
    """Sphere ``i`` of a head-to-tail chain of ``n`` feels ``-k/(4 d^3)`` from each sphere ``d`` away, half of it
    its own: ``u_i = -(k/8) [H^(3)_i + H^(3)_{n-1-i}]`` with generalized harmonic numbers (Hurwitz zeta, mpmath);
    the end spheres carry ``-(k/8) H^(3)_{n-1}``, the middle nearly the infinite chain's ``-(k/4) zeta(3)``."""
    from omm_magnets.dipolar import dipole_energy
    from omm_magnets.systems.geometry import straight_chain
    n = 41
    x, m = straight_chain(n)
    per_sphere = dipole_energy(x, m, per_sphere=True)
    with mpmath.workdps(30):
        h3 = [mpmath.zeta(3) - mpmath.zeta(3, i + 1) for i in range(n)]     # H^(3)_i, H_0 = 0
        exact = [float(-K / 8 * (h3[i] + h3[n - 1 - i])) for i in range(n)]
    np.testing.assert_allclose(per_sphere, exact, rtol=1e-13)              # float64 sums of 40 terms
    assert per_sphere.sum() == pytest.approx(en.chain_energy(n), rel=1e-13)


def test_contact_helix_wraps_the_sheet_one_sphere_per_primitive_cell():
    """Rolling the triangular sheet into the contact helix keeps its density: each sphere takes ``2 pi R h`` of
    the cylinder through the centres, which must tend to its analytic limit, the flat cell ``2 sqrt 3``, with
    curvature corrections ``O(N^-2)`` (measured 1.1e-2, 2.9e-3, 7.5e-4 at N = 10, 20, 40)."""
    misses = []
    for n_per_turn in (10, 20, 40):
        helix = contact_helix(n_per_turn)
        misses.append(2 * math.pi * helix.radius * helix.rise / (2 * math.sqrt(3)) - 1)
    assert abs(misses[2]) < 1e-3
    assert abs(misses[2]) < abs(misses[1]) < abs(misses[0])               # converging as N^-2
    assert abs(misses[1] / misses[2]) == pytest.approx(4.0, rel=0.15)


def test_lattice_disc_holds_its_area_over_the_cell_of_sites():
    """Gauss's circle problem on the triangular lattice: the sites within ``r_c`` number the analytic
    ``pi r_c^2 / (2 sqrt 3)`` (area over the primitive cell) up to the boundary's ``O(r_c)`` (bounded here by the
    annulus of one lattice spacing, ``2 pi r_c * 2 / (2 sqrt 3)``), and every site is a lattice vector
    ``n (2, 0) + j (1, sqrt 3)``."""
    from omm_magnets.systems.lattice import lattice_disc
    for cutoff in (20.0, 80.0):
        sites = lattice_disc(cutoff, include_origin=True)
        area = math.pi * cutoff**2 / (2 * math.sqrt(3))
        assert abs(len(sites) - area) < 2 * math.pi * cutoff * 2 / (2 * math.sqrt(3))
        j = sites[:, 1] / math.sqrt(3)
        n = (sites[:, 0] - j) / 2
        assert np.abs(j - np.round(j)).max() < 1e-12 and np.abs(n - np.round(n)).max() < 1e-12
        assert np.linalg.norm(sites[:, :2], axis=1).max() <= cutoff + 1e-12


def test_helix_pair_energy_is_screw_symmetric_and_is_the_pair_formula():
    """Screw symmetry, the basis of the finite and infinite helix sums: the pair ``(k, k + m)`` of the contact helix
    (positions and dipoles from :func:`helix_positions`, :func:`helix_directions`) has the same energy for every
    ``k``, equal to :func:`helix_pair_energy` ``U(m)``, for the tangent pitch and for a pitch of the relaxed kind; the
    pair energy is written here from the vectors."""
    from omm_magnets.systems.helix import helix_directions, helix_positions
    helix = contact_helix(6)
    x = helix_positions(helix, 40)
    for pitch in (None, 0.3):
        m = helix_directions(helix, 40, pitch)
        for step in (1, 5, 6, 7, 13):
            energies = []
            for k in (0, 9, 20):
                r = x[k + step] - x[k]
                d = np.linalg.norm(r)
                energies.append(K * (m[k] @ m[k + step] / d**3 - 3 * (m[k] @ r) * (m[k + step] @ r) / d**5))
            # float64 rotations of the same geometry: round-off only
            np.testing.assert_allclose(energies, energies[0], rtol=1e-12)
            assert float(en.helix_pair_energy(helix, step, pitch)) == pytest.approx(energies[0], rel=1e-12)
