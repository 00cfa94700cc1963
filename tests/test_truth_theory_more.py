"""More of the exact theory against references that do not share its code: the solved elastica's mirror symmetry,
arc length and clamp curvature (its first integral), its bending energy by scipy's ``quad``; the ring excess's
asymptotic coefficients against an mpmath sum written here; the relaxed helix pitch as a stationary point by
central differences of the energy; the triangular sheet by a brute-force sum written here; the ring's normal modes
in the mass metric, by the ring's rotation symmetry and as Rayleigh quotients from finite differences of the energy
written here; the compressed Hertz ring from Hertz's law; the column's planar pair energy from the vector dipole
formula and its buckling mode against Greenhill's Bessel-function mode (scipy)."""
from __future__ import annotations

import math
from types import SimpleNamespace

import mpmath
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.interpolate import CubicSpline
from scipy.linalg import block_diag, null_space
from scipy.optimize import brentq
from scipy.special import gamma, jv

from omm_magnets.dipolar import dipole_energy
from omm_magnets.theory import buckling as bk
from omm_magnets.theory import energetics as en
from omm_magnets.theory import ring_modes as rm
from omm_magnets.theory.elastica import clamped_elastica, clamped_elastica_exact

K_DIPOLE = 4 * math.pi / 9          # mu0 |m|^2 / 4 pi in E0 a^3 (natural units)
MASS = 4 * math.pi / 3              # a sphere of radius 1 and density 1
INERTIA = 0.4 * MASS                # (2/5) m a^2
COMPRESSION = 0.1                   # two continuation steps of the solver (~0.3 s each)


@pytest.fixture(scope="module")
def shape():
    return clamped_elastica([COMPRESSION], n_points=801)[0]


# ------------------------------------------------------------------------------------------------ elastica
def test_elastica_first_mode_is_mirror_symmetric_about_the_midpoint(shape):
    """The first symmetric mode (``Q = 0``, a full period of the elastica wave) is even about ``s = L/2``:
    ``theta(L - s) = -theta(s)``, ``y(L - s) = y(s)``, ``x(L - s) = x(L) - x(s)``; the symmetry is not imposed by
    the solver (it integrates from one clamp), so its residual is the collocation error (tol 1e-8)."""
    assert np.abs(shape.theta + shape.theta[::-1]).max() < 1e-7
    assert np.abs(shape.y - shape.y[::-1]).max() < 1e-7
    assert np.abs(shape.x + shape.x[::-1] - shape.x[-1]).max() < 1e-7


def test_elastica_keeps_its_arc_length(shape):
    """The rod is inextensible: the polygon through the 801 solved points (``h = 1/800``) has length ``L = 1``
    less the chords' shortfall, ``sum kappa^2 h^3 / 24 = (h^2 / 24) int kappa^2 ds = h^2 E / 12`` (5e-7 here) with
    ``E`` the first integral's closed-form bending energy; and ``x(L) = L - dL``."""
    length = np.sum(np.hypot(np.diff(shape.x), np.diff(shape.y)))
    force, theta_max = clamped_elastica_exact(COMPRESSION)
    shortfall = (1 / 800) ** 2 * force * (1 - COMPRESSION - math.cos(theta_max)) / 12
    assert length + shortfall == pytest.approx(1.0, abs=1e-10)  # measured 2.5e-12: the chords' h^4 order, collocation
    assert shape.x[-1] == pytest.approx(1.0 - COMPRESSION, abs=1e-10)


def test_elastica_bending_energy_by_quad_of_the_splined_curvature(shape):
    """``E = (1/2) int theta'^2 ds`` by scipy's adaptive ``quad`` of the squared derivative of a cubic spline of
    ``theta`` against the package's gradient-and-trapezoid value, and against the first integral's closed form
    ``E L / K = P (1 - dL/L - cos theta_max)``: all three within the grid's O(h^2) error (h = 1/800)."""
    curvature = CubicSpline(shape.s, shape.theta).derivative()
    energy, _ = quad(lambda s: 0.5 * curvature(s) ** 2, 0.0, 1.0, limit=400)
    force, theta_max = clamped_elastica_exact(COMPRESSION)
    assert energy == pytest.approx(force * (1 - COMPRESSION - math.cos(theta_max)), rel=1e-6)
    assert shape.bending_energy() == pytest.approx(energy, rel=1e-4)   # np.gradient: second order, 801 points


def test_elastica_clamp_curvature_is_the_first_integral(shape):
    """``(K/2) theta'^2 = P (cos theta - cos theta_max)`` at a clamp (``theta = 0``) gives the clamp moment
    ``|theta'(0)| L = 2 k sqrt(P L^2 / K)``, ``k = sin(theta_max / 2)``; at the midpoint ``theta'`` has the same
    size and the opposite sign (one period of the wave), and it vanishes at the quarter points (inflections)."""
    force, theta_max = clamped_elastica_exact(COMPRESSION)
    expected = 2 * math.sin(0.5 * theta_max) * math.sqrt(force)
    curvature = np.gradient(shape.theta, shape.s, edge_order=2)
    middle, quarter = len(shape.s) // 2, len(shape.s) // 4
    assert curvature[0] == pytest.approx(expected, rel=1e-4)          # one-sided second-order difference, h^2
    assert curvature[-1] == pytest.approx(expected, rel=1e-4)
    assert curvature[middle] == pytest.approx(-expected, rel=1e-4)
    assert abs(curvature[quarter]) < 1e-4 * expected and abs(curvature[3 * quarter]) < 1e-4 * expected


# --------------------------------------------------------------------------------------------- energetics
def ring_excess_mp(n):
    """``dU_N = U_ring + N pi zeta(3) / 9`` (E0) with eq. 2.13's sum written here in mpmath at 40 digits."""
    with mpmath.workdps(40):
        y = [mpmath.pi * j / n for j in range(1, n)]
        total = mpmath.fsum((1 + mpmath.cos(t) ** 2) / mpmath.sin(t) ** 3 for t in y)
        return -mpmath.pi / 36 * n * mpmath.sin(mpmath.pi / n) ** 3 * total + n * mpmath.pi * mpmath.zeta(3) / 9


def test_ring_excess_asymptotic_coefficients_are_the_limits_of_an_mpmath_sum():
    """``A_1 = lim N dU_N`` and ``A_3 = lim N^3 (dU_N - A_1 / N)``: at N = 400 and 800 the next terms leave
    ``A_3 / N^2 ~ 1e-5`` relative in the first and ``A_5 / (A_3 N^2)`` in the second; Richardson in ``1/N^2``
    removes them, leaving ``O(N^-4)``."""
    a1, a3, a5 = en.RING_EXCESS_COEFFICIENTS
    first = {n: float(n * ring_excess_mp(n)) for n in (400, 800)}
    # what Richardson leaves is the N^-4 term: (4/16 - 1)/3 A5 / (A1 400^4) = -3e-11 relative (measured)
    assert (4 * first[800] - first[400]) / 3 == pytest.approx(a1, rel=1e-10)
    third = {n: float(n**3 * (ring_excess_mp(n) - mpmath.mpf(a1) / n)) for n in (400, 800)}
    assert (4 * third[800] - third[400]) / 3 == pytest.approx(a3, rel=1e-6)     # A1's float64 rounding x N^2
    assert third[400] == pytest.approx(a3 + a5 / 400**2, rel=1e-6)
    assert en.ring_excess_asymptotic(800, 3) == pytest.approx(float(ring_excess_mp(800)), rel=1e-15)


def test_relaxed_helix_pitch_is_a_minimum_by_central_differences_of_the_energy():
    """``u(psi) = X c^2 + Y s^2 + Z c s`` is a quadratic form in ``(cos psi, sin psi)``: at its minimum
    ``psi*``, ``u'(psi*) = 0`` and ``u''(psi*) = 2 [u(psi* + pi/2) - u(psi*)]`` (the gap between its eigenvalues),
    both checked by central differences of the package's energy ``infinite_helix_energy``."""
    n, h = 6, 1e-3
    psi, u_min = en.relaxed_helix_pitch(n)

    def u(p):
        return en.infinite_helix_energy(n, p).value
    plus, minus = u(psi + h), u(psi - h)
    assert abs((plus - minus) / (2 * h)) < 1e-9          # rounding 1e-15 / h and the tail's 1e-13, relative u
    second = (plus + minus - 2 * u_min) / h**2
    assert second == pytest.approx(2 * (u(psi + 0.5 * math.pi) - u_min), rel=1e-5)   # h^2 u''''/12 / u''


def test_sheet_energy_against_a_brute_force_disc_sum_written_here():
    """The triangular sheet (spacing 2, dipoles along a row) summed directly over the sites within ``R = 120``
    written here, ``(1/2) sum k (1 - 3 cos^2 phi) / r^3``, plus the continuum tail beyond ``R``,
    ``-pi k / (2 A R)`` with ``A = 2 sqrt 3`` the cell: the Bessel-K row sum of the package within the disc edge's
    discreteness (measured 4e-6 relative at R = 120)."""
    radius = 120.0
    rows = np.arange(-int(radius / math.sqrt(3)) - 1, int(radius / math.sqrt(3)) + 2)
    columns = np.arange(-int(radius / 2) - 2, int(radius / 2) + 3)
    x = (2 * columns[None, :] + (rows[:, None] % 2)).ravel().astype(float)
    y = np.broadcast_to(math.sqrt(3) * rows[:, None], (len(rows), len(columns))).ravel()
    r2 = x * x + y * y
    keep = (r2 > 0) & (r2 < radius**2)
    pair = K_DIPOLE * (1 - 3 * x[keep] ** 2 / r2[keep]) / r2[keep] ** 1.5
    total = 0.5 * math.fsum(pair) - math.pi * K_DIPOLE / (2 * 2 * math.sqrt(3) * radius)
    assert en.lattice_energy_per_sphere() == pytest.approx(total, rel=3e-5)     # edge noise, varies with R
    # the leading alpha of the paper: -pi zeta(3) (2 + alpha) / 18 with alpha = 0.295 to its three digits
    assert en.alpha_from_energy(total) == pytest.approx(0.295, abs=1e-3)


# ------------------------------------------------------------------------------------------------ ring modes
def mass_inner(a, b):
    """``u^T M v`` of two modes with the masses written here (centres ``4 pi / 3``, rotations ``(2/5) m``)."""
    return MASS * np.sum(a.displacement * b.displacement) + INERTIA * np.sum(a.rotation * b.rotation)


@pytest.mark.parametrize("contact, stiffness", [("constraint", None), ("hertz", 1e4)])
def test_ring_modes_are_orthonormal_in_the_mass_metric(contact, stiffness):
    """Normal modes of ``K w = omega^2 M w`` are M-orthogonal (distinct frequencies; degenerate pairs chosen so),
    and the package normalises them to ``w^T M w = 1``; here with the sphere's mass and moment of inertia written
    from their definitions (natural units ``a = rho = 1``)."""
    modes = rm.ring_normal_modes(9, contact=contact, contact_stiffness=stiffness).modes
    gram = np.array([[mass_inner(a, b) for b in modes] for a in modes])
    np.testing.assert_allclose(gram, np.eye(len(modes)), atol=1e-10)    # eigh's orthogonality, rounding


@pytest.mark.parametrize("n_spheres", [8, 9])
def test_nondegenerate_ring_modes_follow_the_rings_rotation_symmetry(n_spheres):
    """Rotating the ring by one site, ``2 pi / N``, maps a nondegenerate mode onto itself up to sign: harmonic 0
    to itself, harmonic ``N/2`` to minus itself (``cos(n theta)`` shifted by ``2 pi n / N``): displacement
    ``d_{k+1} = +-R d_k`` and rotation ``phi_{k+1} = +-phi_k``. The symmetry is exercised on each mode."""
    ring = rm.ring_normal_modes(n_spheres)
    turn = 2 * math.pi / n_spheres
    rotation = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]])
    checked = 0
    for mode in ring.modes:
        if mode.kind == "rigid" or not (mode.n == 0 or 2 * mode.n == n_spheres):
            continue
        sign = 1.0 if mode.n == 0 else -1.0
        np.testing.assert_allclose(np.roll(mode.displacement, -1, axis=0), sign * mode.displacement @ rotation.T,
                                   atol=1e-9)                              # eigh's rounding, modes of norm ~0.3
        np.testing.assert_allclose(np.roll(mode.rotation, -1), sign * mode.rotation, atol=1e-9)
        checked += 1
    assert checked >= (2 if n_spheres % 2 == 0 else 1)


def hertz_ring_energy(positions, angles, stiffness):
    """Dipole energy (the exact 3-D pair sum) plus Hertz's ``(2/5) k delta^{5/2}`` for each touching neighbour."""
    directions = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
    points = np.c_[positions, np.zeros(len(positions))]
    gaps = np.linalg.norm(positions - np.roll(positions, -1, axis=0), axis=1)
    return dipole_energy(points, directions) + math.fsum(0.4 * stiffness * np.clip(2 - gaps, 0, None) ** 2.5)


def hessian_times(energy, q, w, eps=1e-4, h=1e-4):
    """``H w`` of ``energy`` at ``q`` by mixed central differences, one coordinate ``a`` at a time:
    ``[E(q + eps w + h e_a) - E(q + eps w - h e_a) - E(q - eps w + h e_a) + E(q - eps w - h e_a)] / (4 eps h)``."""
    out = np.empty(len(q))
    for a in range(len(q)):
        step = np.zeros(len(q))
        step[a] = h
        out[a] = (energy(q + eps * w + step) - energy(q + eps * w - step) - energy(q - eps * w + step)
                  + energy(q - eps * w - step)) / (4 * eps * h)
    return out


def flat(mode):
    return np.r_[mode.displacement.ravel(), mode.rotation]


@pytest.mark.parametrize("inertia", [True, False])
def test_hertz_ring_modes_solve_the_eigenproblem_of_the_energy_written_here(inertia):
    """With springy contacts every coordinate is free, so a mode ``w`` of frequency ``omega`` solves
    ``H w = omega^2 M w``: ``H w`` by mixed central differences of the energy written here (the dipoles' exact
    pair sum and Hertz's ``(2/5) k delta^{5/2}``), the mass ``4 pi / 3`` on the centres and ``(2/5) m`` on the
    rotations; without rotational inertia the dipoles sit at the energy's minimum, so the rotations' rows of
    ``H w`` vanish. This checks the mode's shape, not only its frequency (the eigenvalues alone are compared
    with a ring built by hand in tests/test_truth_ring_modes.py)."""
    stiffness, n = 1e4, 8
    ring = rm.ring_normal_modes(n, contact="hertz", contact_stiffness=stiffness, rotational_inertia=inertia)
    positions, angles, _ = rm.regular_ring(n, ring.spacing)
    q = np.r_[positions.ravel(), angles]

    def energy(p):
        return hertz_ring_energy(p[: 2 * n].reshape(n, 2), p[2 * n:], stiffness)
    mass = np.r_[np.full(2 * n, MASS), np.full(n, INERTIA if inertia else 0.0)]
    modes = [ring.mode(2), ring.mode(3), ring.of_kind("stretch")[-1]] + ring.of_kind("tilt")[:1]   # no tilt
    for mode in modes:                                                                      # without inertia
        w = flat(mode)
        expected = mode.Omega**2 * mass * w
        # h = 1e-5 against the contacts' delta0 = 1.6e-3: their anharmonic error, ~ (h / delta0)^2 of the contact
        # part (measured 5e-5 at h = 1e-4, 2e-6 at 2e-5), does not cancel in the soft modes; rounding
        # 1e-16 U / (eps h) ~ 3e-7
        np.testing.assert_allclose(hessian_times(energy, q, w, eps=1e-4, h=1e-5), expected,
                                   atol=1e-4 * np.abs(expected).max() + 1e-6)


def test_compressed_hertz_ring_spacing_to_first_order_from_hertz_law():
    """The regular ring's dipole energy at spacing ``s`` is ``U(s) = U_2 (2/s)^3`` (``U_2``: eq. 2.13, the exact
    sum of ``energetics.ring_energy``), so by the virial the contact force is ``F(s) = -3 U(s) / (N s) ~ s^-4``
    and Hertz's ``F = k delta^{3/2}`` gives ``delta = (F(2 - delta)/k)^{2/3} = delta_0 (1 + 4 delta_0 / 3 + ...)``
    with ``delta_0 = (F(2)/k)^{2/3}`` (the balance itself is solved by hand in tests/test_truth_ring_modes.py)."""
    n = 20
    force = -3 * en.ring_energy(n) / (2 * n)
    for stiffness in (1e4, 1e6):
        delta = 2 - rm.ring_normal_modes(n, contact="hertz", contact_stiffness=stiffness).spacing
        delta0 = (force / stiffness) ** (2 / 3)
        # the next order is O(delta0^2): measured 3 delta0^2 against the 4 delta0^2 allowed
        assert delta / delta0 - 1 == pytest.approx(4 * delta0 / 3, rel=3 * delta0)


# --------------------------------------------------------------------------------------------------- buckling
def test_column_pair_energy_is_the_vector_dipole_formula():
    """``U = k [m_i . m_j / r^3 - 3 (m_i . r)(m_j . r) / r^5]`` with ``m = (sin phi, cos phi)`` (angles from the
    vertical) written with vectors here, at random separations and angles, against the package's angle form."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        x, z = rng.uniform(-4, 4, 2)
        x += 2.5 * np.sign(x)                                                # keep r >= 2.5
        phi_i, phi_j = rng.uniform(-math.pi, math.pi, 2)
        r = np.array([x, z])
        mi, mj = np.array([math.sin(phi_i), math.cos(phi_i)]), np.array([math.sin(phi_j), math.cos(phi_j)])
        norm = np.linalg.norm(r)
        vector = K_DIPOLE * (mi @ mj / norm**3 - 3 * (mi @ r) * (mj @ r) / norm**5)
        assert bk.pair_energy(x, z, phi_i, phi_j) == pytest.approx(vector, rel=1e-12, abs=1e-15)


def test_column_buckling_mode_is_greenhills_bessel_mode_and_has_no_node():
    """Greenhill's heavy column ``K theta'' + rho_l g (L - s) theta = 0``, clamped at ``s = 0`` and free at the top,
    has the mode ``theta(zeta) / theta(0) = Gamma(2/3) (x/2)^{1/3} J_{-1/3}(x)``, ``x = j (zeta / L)^{3/2}``,
    ``zeta = L - s`` the depth below the top and ``j = 1.8664`` the first zero of ``J_{-1/3}`` (scipy). The
    magnetic column's first mode (bond angles at the bonds' midpoints, ``L = N - 1`` bonds) has no node, grows
    monotonically upwards and is that shape to 5 %: its dipolar bending energy is non-local (a pair ``n`` apart
    couples the curvature over its whole span, docs/buckling.md), not the local ``K theta'^2 / 2`` of the elastica,
    a difference that does not shrink with N (measured 5.0, 4.7, 4.5 % at
    N = 20, 40, 80), against 30 % for a straight-line shape."""
    n = 40
    theta = bk.critical_g(n).mode_theta
    j = brentq(lambda x: jv(-1 / 3, x), 1.0, 3.0)
    depth = (n - 1 - (np.arange(n - 1) + 0.5)) / (n - 1)
    x = j * depth**1.5
    greenhill = gamma(2 / 3) * (x / 2) ** (1 / 3) * jv(-1 / 3, x)
    assert np.all(theta > 0) and np.all(np.diff(theta) > 0)
    assert np.abs(theta - greenhill).max() < 0.05
    assert np.abs(theta - (np.arange(n - 1) + 0.5) / (n - 1)).max() > 0.25   # the check can tell shapes apart


# ------------------------------------------------------------------------------------- more elastica, geometry
def test_elastica_wave_is_even_about_its_quarter_points(shape):
    """``theta'(L/4) = 0`` and the equation ``K theta'' = -P sin theta`` is even in ``s - L/4``, so
    ``theta(L/4 + u) = theta(L/4 - u)``; integrating ``y' = sin theta`` then gives ``y(L/2) = 2 y(L/4)`` (each
    quarter period rises the same): a symmetry of the solution the solver does not impose."""
    quarter, middle = len(shape.s) // 4, len(shape.s) // 2
    np.testing.assert_allclose(shape.theta[quarter:middle + 1], shape.theta[quarter::-1], atol=1e-7)  # tol 1e-8
    assert shape.y[middle] == pytest.approx(2 * shape.y[quarter], rel=1e-7)


def irregular_ring(n, seed=3):
    """A regular ring of spacing 2 with every centre moved by up to 0.1 (a)."""
    positions, _, _ = rm.regular_ring(n)
    return positions + np.random.default_rng(seed).uniform(-0.1, 0.1, positions.shape)


def bond_lengths(positions):
    return np.linalg.norm(np.roll(positions, -1, axis=0) - positions, axis=1)


def bisector_angles(positions):
    """``(alpha_{i-1} + alpha_i) / 2`` with ``alpha_k`` the direction of bond ``k`` (unwrapped around the ring)."""
    d = np.roll(positions, -1, axis=0) - positions
    alpha = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    return 0.5 * (alpha + np.roll(alpha, 1))


def test_contact_jacobian_is_the_central_difference_of_the_bond_lengths():
    """Row ``k`` of ``constraint_jacobian`` is ``d |r_{k+1} - r_k| / dr``: its product with a random displacement
    against the central difference of the bond lengths written here, on an irregular ring (error ``h^2``)."""
    positions = irregular_ring(7)
    step = np.random.default_rng(4).normal(size=positions.shape)
    h = 1e-6
    difference = (bond_lengths(positions + h * step) - bond_lengths(positions - h * step)) / (2 * h)
    np.testing.assert_allclose(rm.constraint_jacobian(positions) @ step.ravel(), difference, atol=1e-8)


def test_contact_curvature_is_the_second_difference_of_the_weighted_bond_lengths():
    """``constraint_curvature(r, lambda) = d^2 (sum_k lambda_k |d_k|) / dr^2``: its quadratic form on a random
    displacement against the central second difference of that sum (error ``h^2``, rounding ``1e-16 / h^2``)."""
    positions = irregular_ring(7)
    rng = np.random.default_rng(5)
    step, weights = rng.normal(size=positions.shape), rng.uniform(0.5, 1.5, 7)
    h = 1e-4

    def weighted(p):
        return float(weights @ bond_lengths(p))
    second = (weighted(positions + h * step) + weighted(positions - h * step) - 2 * weighted(positions)) / h**2
    quadratic = step.ravel() @ rm.constraint_curvature(positions, weights) @ step.ravel()
    assert quadratic == pytest.approx(second, rel=1e-5, abs=1e-6)


def test_tangent_angle_jacobian_is_the_central_difference_of_the_bisector_angles():
    """Row ``i`` of ``tangent_angle_jacobian`` is the gradient of the bisector ``(alpha_{i-1} + alpha_i) / 2``,
    against the central difference of the angles written here (atan2), on an irregular ring."""
    positions = irregular_ring(9)
    step = np.random.default_rng(6).normal(size=positions.shape)
    h = 1e-6
    difference = (bisector_angles(positions + h * step) - bisector_angles(positions - h * step)) / (2 * h)
    np.testing.assert_allclose(rm.tangent_angle_jacobian(positions) @ step.ravel(), difference, atol=1e-8)


def test_rigid_motions_keep_the_contacts_and_breathing_stretches_each_by_two_sin_pi_over_n():
    """Translations and the rigid rotation keep every bond length (a symmetry: the kernel of the contacts), and
    rotate every tangent by the rotation's angle; a radial expansion by ``u`` stretches every bond by
    ``2 u sin(pi/N)`` (the polygon's side ``2 R sin(pi/N)``) and turns no tangent."""
    n = 9
    positions, _, theta = rm.regular_ring(n)
    jac, tangent = rm.constraint_jacobian(positions), rm.tangent_angle_jacobian(positions)
    translation = np.tile([0.3, -0.7], n)
    rotation = np.stack([-positions[:, 1], positions[:, 0]], axis=1).ravel()
    radial = np.stack([np.cos(theta), np.sin(theta)], axis=1).ravel()
    assert np.abs(jac @ translation).max() < 1e-14 and np.abs(jac @ rotation).max() < 1e-13
    np.testing.assert_allclose(tangent @ rotation, 1.0, rtol=1e-13)
    np.testing.assert_allclose(tangent @ translation, 0.0, atol=1e-14)
    np.testing.assert_allclose(jac @ radial, 2 * math.sin(math.pi / n), rtol=1e-13)
    np.testing.assert_allclose(tangent @ radial, 0.0, atol=1e-14)



# --------------------------------------------------------------------------------------------- more buckling
def gravity_curvature(theta, n):
    """``-v^T H_grav v / G`` on the bond angles, written here: ``E_grav = (4 pi/3) G sum_k z_k`` with
    ``z_k = 2 sum_{l <= k} cos theta_l``; bond ``l`` carries the ``n - l`` spheres above it, so
    ``d^2 E / d theta_l^2 = -(8 pi/3) G (n - l)`` at the straight column."""
    return 8 * math.pi / 3 * float(np.sum((n - np.arange(1, n)) * theta**2))


def test_growth_rate_just_past_threshold_is_the_hellmann_feynman_slope():
    """At ``G_c`` the mode ``v`` solves ``H(G_c) v = 0``; past it ``mu = sigma^2`` grows by Hellmann-Feynman as
    ``d mu / dG = (-v^T H_grav v) / (v^T M v)``, with the kinetic metric written here (sphere ``k`` moves sideways
    by ``2 sum_{l <= k} theta_l``, mass ``4 pi / 3``; rotations ``(2/5) m phi^2``) and the gravity curvature above:
    ``sigma^2 = (G - G_c) dmu/dG + O((G - G_c)^2)``."""
    n = 8
    result = bk.critical_g(n)
    theta, phi = result.mode_theta, result.mode_phi
    sideways = 2 * np.cumsum(theta)
    kinetic = MASS * float(np.sum(sideways**2)) + INERTIA * float(np.sum(phi**2))
    slope = gravity_curvature(theta, n) / kinetic
    eps = 1e-3
    sigma = bk.growth_rate(n, result.g_c * (1 + eps))
    assert sigma**2 / (eps * result.g_c) == pytest.approx(slope, rel=1e-4)   # O(eps): measured 5e-6 at 1e-3


def test_soft_base_lowers_the_threshold_by_first_order_perturbation_theory():
    """A base dipole held by a spring ``k_b`` instead of clamped adds the coordinate ``phi_0``; condensing it out
    lowers the stiffness on the clamped mode ``v`` by ``(h . v)^2 / k_b`` to first order, ``h`` the magnetic
    coupling of ``phi_0`` to the other coordinates, so ``G_c(inf) - G_c(k_b) = (h . v)^2 / (k_b D)`` with
    ``D = -v^T H_grav v / G`` written here: the deficit times ``k_b`` tends to that constant as ``1 / k_b``."""
    n = 8
    clamped = bk.critical_g(n)
    v = np.r_[clamped.mode_theta, clamped.mode_phi]
    hessian = bk.column_derivatives(n, np.zeros(2 * n - 1), base_stiffness=1.0).magnetic_hessian
    base = n - 1                                                   # q = theta_1..theta_{n-1}, phi_0..phi_{n-1}
    coupling = np.delete(hessian[base], base)
    predicted = (coupling @ v) ** 2 / gravity_curvature(clamped.mode_theta, n)
    for stiffness in (1e3, 1e4):
        deficit = (clamped.g_c - bk.critical_g(n, base_stiffness=stiffness).g_c) * stiffness
        assert deficit == pytest.approx(predicted, rel=0.1 / stiffness)     # next order: measured 0.027 / k_b


def test_tangent_map_is_the_tangent_of_the_circle_through_three_spheres():
    """Three touching spheres on a circle (bond angles ``t`` and ``t + delta``): the circle's tangent at the middle
    sphere, perpendicular to its radius (computed here from the circumcentre), is the mean of the two bond
    angles, which is what ``tangent_map`` assigns; the top sphere takes its own bond's angle."""
    t, delta = 0.2, 0.3
    positions, _ = bk.column_geometry(3, [t, t + delta, 0.0, 0.0])
    (ax, az), (bx, bz), (cx, cz) = positions
    d = 2 * (ax * (bz - cz) + bx * (cz - az) + cx * (az - bz))                 # the circumcentre's formula
    ux = ((ax**2 + az**2) * (bz - cz) + (bx**2 + bz**2) * (cz - az) + (cx**2 + cz**2) * (az - bz)) / d
    uz = ((ax**2 + az**2) * (cx - bx) + (bx**2 + bz**2) * (ax - cx) + (cx**2 + cz**2) * (bx - ax)) / d
    radius = np.array([bx - ux, bz - uz])
    tangent = np.array([-radius[1], radius[0]])
    tangent *= np.sign(tangent @ (positions[2] - positions[0]))             # oriented along the chain
    angle_from_vertical = math.atan2(tangent[0], tangent[1])
    mapped = bk.tangent_map(3) @ np.array([t, t + delta])
    assert mapped[0] == pytest.approx(angle_from_vertical, rel=1e-12)
    assert mapped[1] == pytest.approx(t + delta, rel=1e-15)


def test_column_geometry_keeps_neighbours_touching_and_bends_a_uniform_arc_onto_a_circle():
    """Bond angles ``theta_l = l delta`` put the centres on a circle of radius ``1 / sin(delta / 2)`` (chords of
    length 2 subtending ``delta``), all neighbours 2 apart: the geometry's closed form."""
    n, delta = 7, 0.15
    positions, _ = bk.column_geometry(n, np.r_[delta * np.arange(1, n), np.zeros(n - 1)])
    np.testing.assert_allclose(np.linalg.norm(np.diff(positions, axis=0), axis=1), 2.0, rtol=1e-14)
    radius = 1 / math.sin(delta / 2)
    # the circle's centre: perpendicular to the first bond's mid-chord direction (angle delta/2 from the vertical)
    centre = np.array([radius * math.cos(delta / 2), -radius * math.sin(delta / 2)])
    np.testing.assert_allclose(np.linalg.norm(positions - centre, axis=1), radius, rtol=1e-13)


# ------------------------------------------------------------------------------------------------ and more
def test_elastica_bending_moment_balances_the_end_force_along_the_rod(shape):
    """Integrating ``K theta'' = -P sin theta = -P y'`` once: ``K theta'(s) + P y(s) = K theta'(0)`` all along
    the rod (the moment balance of the part ``[0, s]``, a conserved first integral), with the solver's own ``P``;
    ``theta'`` by second-order differences on 801 points (error ``h^2 theta''' ~ 1e-4`` of ``theta'(0)``)."""
    curvature = np.gradient(shape.theta, shape.s, edge_order=2)
    moment = curvature + shape.force * shape.y
    np.testing.assert_allclose(moment, curvature[0], atol=1e-4 * abs(curvature[0]))


def test_constrained_ring_modes_solve_the_eigenproblem_of_the_lagrangian_written_here():
    """With rigid contacts the modes solve ``P (H_L w - omega^2 M w) = 0`` on the constraint's tangent space
    (``P`` its projector), ``H_L`` the Hessian of the Lagrangian ``U - lambda sum_k (|d_k| - 2)``,
    ``lambda = -3 U_2 / 2N`` the contact force (the virial of the exact ring energy): ``H_L w`` by mixed central
    differences of the energy written here, the tangent space from the central-difference Jacobian of the bond
    lengths (the frequencies alone are compared with a stiff-spring ring in tests/test_truth_ring_modes.py; here
    the shapes are checked too)."""
    n = 9
    ring = rm.ring_normal_modes(n)
    positions, angles, _ = rm.regular_ring(n)
    q = np.r_[positions.ravel(), angles]
    force = -3 * en.ring_energy(n) / (2 * n)

    def lagrangian(p):
        centres = p[: 2 * n].reshape(n, 2)
        return hertz_ring_energy(centres, p[2 * n:], 0.0) - force * float(np.sum(bond_lengths(centres) - 2))
    h = 1e-6
    jacobian = np.stack([(bond_lengths(positions + h * e.reshape(n, 2))
                          - bond_lengths(positions - h * e.reshape(n, 2))) / (2 * h) for e in np.eye(2 * n)], axis=1)
    tangent = block_diag(null_space(jacobian, rcond=1e-6), np.eye(n))
    mass = np.r_[np.full(2 * n, MASS), np.full(n, INERTIA)]
    for mode in (ring.mode(2), ring.mode(3), ring.of_kind("tilt")[0]):
        w = flat(mode)
        assert np.abs(jacobian @ w[: 2 * n]).max() < 1e-8                   # the mode keeps the contacts
        expected = mode.Omega**2 * mass * w
        residual = tangent.T @ (hessian_times(lagrangian, q, w) - expected)
        assert np.abs(residual).max() < 2e-5 * np.abs(expected).max() + 1e-6   # as for the Hertz ring


def test_clamped_dipoles_turn_with_the_bisector_tangent_by_central_differences():
    """``dipoles="clamped"`` holds each dipole on the bisector of its two bonds: every mode's rotation is the
    change of that angle under its displacement, checked by the central difference of the atan2 angles written
    here (the mode's own normalisation, ``|d| ~ 0.2``)."""
    n = 8
    positions, _, _ = rm.regular_ring(n)
    h = 1e-6
    for mode in rm.ring_normal_modes(n, dipoles="clamped").modes:
        turn = (bisector_angles(positions + h * mode.displacement)
                - bisector_angles(positions - h * mode.displacement)) / (2 * h)
        np.testing.assert_allclose(mode.rotation, turn, atol=1e-8)                # h^2 and rounding / h


def test_degenerate_mode_pairs_span_a_subspace_the_rings_rotation_keeps():
    """A harmonic ``0 < n < N/2`` comes as a degenerate pair; rotating the ring by one site maps each mode of the
    pair into their span (the pair is an invariant subspace of the rotation symmetry): the rotated mode's
    component outside the span vanishes, and its M-norm is kept."""
    n_spheres = 9
    ring = rm.ring_normal_modes(n_spheres)
    turn = 2 * math.pi / n_spheres
    rotation = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]])
    pairs = 0
    for kind in ("bending", "tilt"):
        for harmonic in range(1, (n_spheres + 1) // 2):
            pair = [m for m in ring.modes if m.kind == kind and m.n == harmonic]
            if len(pair) != 2:
                continue
            for mode in pair:
                moved = SimpleNamespace(displacement=np.roll(mode.displacement @ rotation.T, 1, axis=0),
                                        rotation=np.roll(mode.rotation, 1))
                coefficients = [mass_inner(moved, other) for other in pair]
                assert sum(c**2 for c in coefficients) == pytest.approx(1.0, abs=1e-9)   # M-orthonormal pair
            pairs += 1
    assert pairs >= 5


def test_gravity_hessian_is_minus_eight_pi_thirds_times_the_spheres_above_each_bond():
    """``E_grav = (4 pi / 3) G sum_k z_k``, ``z_k = 2 sum_{l <= k} cos theta_l``: at the straight column its
    Hessian in the bond angles is diagonal, ``-(8 pi / 3)(n - l)`` per unit G for bond ``l`` (the spheres above
    it), and it does not touch the dipole angles (closed form)."""
    n = 6
    hessian = bk.column_derivatives(n, np.zeros(2 * (n - 1))).gravity_hessian
    expected = np.zeros((2 * (n - 1), 2 * (n - 1)))
    expected[: n - 1, : n - 1] = np.diag(-8 * math.pi / 3 * (n - np.arange(1, n)))
    np.testing.assert_allclose(hessian, expected, atol=1e-13)


def test_discrete_elastica_threshold_approaches_greenhill_as_one_over_n_squared():
    """Point masses on links with angular springs ``K / 2a``: ``G_c N^3`` tends to Greenhill's
    ``[0.5 (7.8373 (zeta(3) + 1/6) / 12)^{1/3}]^3`` (``9 j^2 / 4`` with ``j`` the first zero of ``J_{-1/3}``,
    from scipy here) with a ``1/N^2`` discreteness error (midpoint-rule like: the error quarters as N doubles),
    so Richardson in ``1/N^2`` from N = 20 and 40 lands within 1e-6 relative (measured 4e-7)."""
    j = brentq(lambda x: jv(-1 / 3, x), 1.0, 3.0)
    greenhill = (0.5 * (9 * j**2 / 4 * (en.ZETA3 + 1 / 6) / 12) ** (1 / 3)) ** 3
    value = {n: bk.discrete_elastica_critical_g(n) * n**3 for n in (20, 40, 80)}
    assert (value[20] - greenhill) / (value[40] - greenhill) == pytest.approx(4.0, rel=0.02)   # O(1/N) next
    assert (value[40] - greenhill) / (value[80] - greenhill) == pytest.approx(4.0, rel=0.01)
    assert (4 * value[40] - value[20]) / 3 == pytest.approx(greenhill, rel=1e-6)


def test_column_buckles_in_a_supercritical_pitchfork_with_amplitude_root_of_g_minus_g_c():
    """Past ``G_c`` the straight column's lowest mode turns unstable and the normal form of the (symmetric,
    ``E(-q) = E(q)``) bifurcation, ``E = -a (G - G_c) A^2 + b A^4``, has the analytic minimum
    ``A = sqrt(a (G - G_c) / 2 b)``: the relaxed tip deflection doubles in square when ``G - G_c`` doubles
    (corrections ``O(G - G_c)``: measured 2e-4 at 1e-4 above), and below ``G_c`` the column stays straight."""
    n = 6
    g_c = bk.critical_g(n).g_c
    tips = [bk.relax_column(n, g_c * (1 + e)).tip_deflection for e in (1e-4, 2e-4)]
    assert tips[1] / tips[0] == pytest.approx(math.sqrt(2), rel=1e-3)
    assert bk.relax_column(n, g_c * (1 - 1e-3)).tip_deflection < 1e-12


def test_rigid_contact_bending_modes_are_the_polygons_inextensible_fourier_modes():
    """A bond of the regular N-gon keeps its length when ``sin(pi/N)(u_r,k+1 + u_r,k) + cos(pi/N)(u_t,k+1 -
    u_t,k) = 0`` (its direction against the two ends' radial and tangential unit vectors); for
    ``u_r = A cos n theta``, ``u_t = B sin n theta`` that gives ``B / A = -tan(pi/N) / tan(n pi/N)`` (the
    continuum's ``-1/n``), so the bending modes' tangential over radial rms is ``tan(pi/N) / tan(n pi/N)``."""
    n_spheres = 12
    ring = rm.ring_normal_modes(n_spheres)
    for harmonic in (2, 3, 4, 5):
        mode = ring.mode(harmonic)
        expected = math.tan(math.pi / n_spheres) / math.tan(harmonic * math.pi / n_spheres)
        assert mode.tangential_rms / mode.radial_rms == pytest.approx(expected, rel=1e-9)   # eigh's rounding


def test_fastest_stretch_mode_is_the_alternating_spring_mode_of_hertz_contacts():
    """The highest stretch mode (harmonic ``N/2``) moves neighbours tangentially in opposite directions by ``B``:
    each bond, at ``pi/N`` to the tangents, stretches by ``2 B cos(pi/N)`` and the radial parts cancel. With the
    contact's linear stiffness ``k_lin = (3/2) k delta0^{1/2}`` (Hertz, ``delta0 = 2 - s``) less the head-to-tail
    neighbours' magnetic stiffness ``d^2(-2 k_d / r^3)/dr^2 = -24 k_d / s^5``, the energy
    ``(1/2) N (k_lin - 24 k_d / s^5) (2 B cos(pi/N))^2`` over the kinetic norm ``m N B^2`` gives
    ``omega^2 = 4 (k_lin - 24 k_d / s^5) cos^2(pi/N) / m``; what it leaves (the pre-stress, farther neighbours,
    the dipoles' coupling) is of relative order ``F / (k_lin s) ~ 5e-4`` at ``k = 1e4`` (measured 1.6e-4)."""
    for n_spheres in (8, 12):
        ring = rm.ring_normal_modes(n_spheres, contact="hertz", contact_stiffness=1e4)
        s = ring.spacing
        stiffness = 1.5 * 1e4 * math.sqrt(2 - s) - 24 * K_DIPOLE / s**5
        fastest = ring.of_kind("stretch")[-1]
        assert fastest.n == n_spheres // 2
        assert fastest.Omega**2 == pytest.approx(4 * stiffness * math.cos(math.pi / n_spheres) ** 2 / MASS, rel=5e-4)
