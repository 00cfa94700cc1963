"""The scenes' own predictions (their contact loads, overlaps, stiffnesses, frequencies and speeds) against references
written here that share none of the package's code: pair forces and energies summed over the spheres as vectors in
SI (scipy's ``mu_0``), Hertz's law as Johnson's *Contact Mechanics* states it, the paper's equations written out,
mpmath's elliptic integrals and zeta function, and a Runge-Kutta integration of the elastica written in the test.

Everything here is arithmetic on a few hundred spheres at most: the file runs in well under a second.
"""
from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest
from scipy.constants import mu_0

from omm_magnets.theory.elastica import clamped_elastica_exact
from omm_magnets.systems.column import MagneticColumn
from omm_magnets.systems.cylinder import CylinderScene, chain_contact_force_natural
from omm_magnets.systems.cylinder import theory as cylinder_theory
from omm_magnets.systems.ring import RingScene

RADIUS, REMANENCE, DENSITY = 3e-3, 1.195, 7500.0


def moment(radius=RADIUS, remanence=REMANENCE):
    """``|m| = (4 pi a^3 / 3) B / mu0``, A m^2 (a uniformly magnetised sphere)."""
    return 4 * math.pi * radius**3 * remanence / (3 * mu_0)


def dipole_energy_si(positions, moments):
    """``U = (mu0 / 4 pi) sum_{i<j} [m_i.m_j - 3 (m_i.r)(m_j.r) / r^2] / r^3``, J, summed pair by pair."""
    total = 0.0
    for i in range(len(positions)):
        r = positions[i + 1:] - positions[i]
        d = np.linalg.norm(r, axis=1)
        mi_r, mj_r = r @ moments[i], np.sum(moments[i + 1:] * r, axis=1)
        total += np.sum((moments[i + 1:] @ moments[i] - 3 * mi_r * mj_r / d**2) / d**3)
    return mu_0 / (4 * math.pi) * total


def dipole_forces_si(r, mi, mj):
    """Forces on dipole ``j`` from dipole ``i`` at separations ``r = x_j - x_i`` (rows), N: the gradient of the pair
    energy written out, ``(3 mu0 / 4 pi r^5) [(mi.r) mj + (mj.r) mi + (mi.mj) r - 5 (mi.r)(mj.r) r / r^2]``."""
    d = np.linalg.norm(r, axis=1)[:, None]
    mi_r, mj_r = (r @ mi)[:, None], (r @ mj)[:, None]
    return 3 * mu_0 / (4 * math.pi * d**5) * (mi_r * mj + mj_r * mi + (mi @ mj) * r - 5 * mi_r * mj_r * r / d**2)


def hertz_constant(young, poisson, reduced_radius):
    """Hertz: ``F = (4/3) E* sqrt(R*) delta^(3/2)`` with ``1/E* = 2 (1 - nu^2) / E`` for two bodies of one material
    (Johnson, Contact Mechanics, eq. 4.22-4.23), N/m^1.5."""
    return 4 / 3 * young / (2 * (1 - poisson**2)) * math.sqrt(reduced_radius)


def regular_ring(n, spacing):
    """Centres of a regular polygon of ``n`` spheres, neighbours ``spacing`` apart (m), and tangent moments."""
    theta = 2 * math.pi * np.arange(n) / n
    big_r = spacing / (2 * math.sin(math.pi / n))
    positions = big_r * np.column_stack([np.cos(theta), np.sin(theta), np.zeros(n)])
    moments = moment() * np.column_stack([-np.sin(theta), np.cos(theta), np.zeros(n)])
    return positions, moments


# ---------------------------------------------------------------------------------------------------- the ring
@pytest.mark.parametrize("n", [8, 12, 20])
def test_ring_static_overlap_carries_the_virial_load_of_the_summed_ring(n):
    """The ring's contact load from its energy summed here: under a uniform stretch every bond grows by ``ds``
    and ``U ~ s^-3``, so each of the ``n`` contacts carries ``lambda = dU/ds / n = -3 U / (n s)``; Hertz's
    ``delta0 = (lambda / k)^(2/3)`` with ``k`` from Johnson's formula is the scene's static overlap. Both sides are
    sums of a few hundred terms and two powers: 1e-12 for their round-off."""
    scene = RingScene(n, radius=RADIUS, remanence=REMANENCE, density=DENSITY)
    positions, moments = regular_ring(n, 2 * RADIUS)
    load = -3 * dipole_energy_si(positions, moments) / (n * 2 * RADIUS)
    k = hertz_constant(160e9, 0.24, RADIUS / 2)
    assert scene.contact_stiffness == pytest.approx(k, rel=1e-14)
    assert scene.static_overlap == pytest.approx((load / k) ** (2 / 3), rel=1e-12)


def test_ring_plain_contact_spacing_is_the_minimum_of_the_summed_energy():
    """A ring with the plain (unshifted) Hertz contact sits where ``U_dip(s) + n (2/5) k (2a - s)^(5/2)`` is
    smallest, both written here: its central difference at the scene's spacing vanishes. The step ``h`` is 1e-3 of
    the overlap (4e-4 a): the difference's truncation ``h^2 E'''/6`` from the contact's steep curvature is about
    1e-7 of the dipoles' pull (measured 1.3e-7), its round-off 1e-11; the bound, 1e-5, is far below the 1e-3 that
    a spacing off by a thousandth of the overlap would give."""
    n = 12
    scene = RingScene(n, radius=RADIUS, remanence=REMANENCE, density=DENSITY, contact_offset="none")
    k = hertz_constant(160e9, 0.24, RADIUS / 2)

    def energy(s):
        return dipole_energy_si(*regular_ring(n, s)) + n * 0.4 * k * max(2 * RADIUS - s, 0.0) ** 2.5
    spacing = scene.loaded_spacing * RADIUS
    overlap = 2 * RADIUS - spacing
    assert 0 < overlap < 1e-2 * RADIUS                      # NdFeB: a loaded contact overlaps by microns
    h = 1e-3 * overlap
    slope = (energy(spacing + h) - energy(spacing - h)) / (2 * h)
    dipole_slope = -3 * dipole_energy_si(*regular_ring(n, spacing)) / spacing
    assert abs(slope) < 1e-5 * dipole_slope
    # and it is a minimum, not a maximum: the energy rises on both sides
    assert energy(spacing + 10 * h) > energy(spacing) < energy(spacing - 10 * h)


@pytest.mark.parametrize("n", [8, 16])
def test_ring_continuum_frequency_is_the_papers_eq_4_3(n):
    """Eq. (4.3) as the paper prints it, ``omega = 8.944 B / (sqrt(mu0 rho) a N^2)``, in SI: the scene's value
    uses the unrounded constant ``pi^2 sqrt((3/5)(zeta(3) + 1/6))`` (mpmath here), which the paper rounds to four
    figures (5e-5)."""
    scene = RingScene(n, radius=RADIUS, remanence=REMANENCE, density=DENSITY)
    paper = 8.944 * REMANENCE / (math.sqrt(mu_0 * DENSITY) * RADIUS * n**2)
    assert scene.omega_continuum() == pytest.approx(paper, rel=5e-5)
    exact = mpmath.pi**2 * mpmath.sqrt(mpmath.mpf(3) / 5 * (mpmath.zeta(3) + mpmath.mpf(1) / 6))
    assert scene.Omega_N2_continuum == pytest.approx(float(exact), rel=1e-15)


# ------------------------------------------------------------------------------------------------ the cylinder
def test_cylinder_chain_load_and_overlap_from_the_forces_on_half_a_long_chain():
    """The contact deep in a straight head-to-tail chain carries the pull of every sphere on one side on every
    sphere of the other: summed here as vector forces between the halves of a chain of 2 x 200 spheres. Pairs
    ``d`` diameters apart pull with ``f_d = 3 mu0 m^2 / (2 pi (2 a d)^4)`` and ``d`` of them straddle a contact of the
    infinite chain, ``min(d, 400 - d)`` of the finite one: the pairs it lacks are added, the last as mpmath's
    Hurwitz zeta ``zeta(3, 400)`` (exact, not fitted). The scene's natural load and its Hertz overlap
    ``(F/k)^(2/3)`` (a sphere pair: ``R* = a/2``) follow; 1e-12 for the round-off of 40 000 terms."""
    half = 200
    scene = CylinderScene(12)
    m = moment(scene.radius, scene.remanence) * np.array([0.0, 0.0, 1.0])
    z = 2 * scene.radius * np.arange(-half, half)
    left, right = z[z < 0], z[z >= 0]
    separations = (right[None, :] - left[:, None]).ravel()
    r = separations[:, None] * np.array([0.0, 0.0, 1.0])
    pull = -np.sum(dipole_forces_si(r, m, m)[:, 2])          # the right half is pulled towards -z
    first = 3 * mu_0 * (m @ m) / (2 * math.pi * (2 * scene.radius) ** 4)
    d = np.arange(1, 2 * half)
    lacking = first * np.sum((d - np.minimum(d, 2 * half - d)) / d.astype(float) ** 4) \
        + first * float(mpmath.zeta(3, 2 * half))
    force = pull + lacking
    unit_force = scene.remanence**2 * scene.radius**2 / mu_0
    assert chain_contact_force_natural() * unit_force == pytest.approx(force, rel=1e-12)
    k = hertz_constant(scene.youngs_modulus, scene.poisson_ratio, scene.radius / 2)
    assert scene.contact_stiffness == pytest.approx(k, rel=1e-14)
    assert scene.chain_overlap == pytest.approx((force / k) ** (2 / 3), rel=1e-12)


def test_cylinder_table_is_hertz_on_a_flat():
    """Sphere on a flat of its own material: Hertz's closed form with ``R* = a`` where a pair has ``a/2`` and the
    same ``E*`` (Johnson, eq. 4.22-4.23, written in :func:`hertz_constant`): the table constant, to round-off."""
    scene = CylinderScene(9, radius=2e-3, youngs_modulus=1e9, poisson_ratio=0.3)
    assert scene.table_stiffness == pytest.approx(hertz_constant(1e9, 0.3, 2e-3), rel=1e-14)


@pytest.mark.parametrize("n", [7, 9, 12])
def test_cylinder_paper_speed_is_eq_4_5_written_out(n):
    """Eq. (4.5): ``v^2 mu0 rho / B^2 = (1/144) [6 alpha zeta(3) - pi^2 (6 zeta(3) + 1) / N^2]``, ``alpha = 0.295``,
    written here with mpmath's zeta(3) and scipy's mu_0: the scene's SI speed to 1e-13 (round-off of a square
    root of a difference of terms of order 1e-2)."""
    zeta3 = float(mpmath.zeta(3))
    v2 = (6 * 0.295 * zeta3 - math.pi**2 * (6 * zeta3 + 1) / n**2) / 144
    predicted = cylinder_theory(n, REMANENCE, DENSITY)
    assert predicted["v2_scaled_paper"] == pytest.approx(v2, rel=1e-13)
    assert predicted["v_inf_paper_m_s"] == pytest.approx(math.sqrt(v2) * REMANENCE / math.sqrt(mu_0 * DENSITY),
                                                         rel=1e-13)


# -------------------------------------------------------------------------------------------------- the column
@pytest.mark.parametrize("n, gravity", [(6, 9.81), (9, 0.0)])
def test_column_overlap_carries_every_pull_across_each_contact_and_the_weight_above(n, gravity):
    """Each contact ``l`` of the straight column carries the z-force of the spheres above it on those below (vector
    pair forces summed here, head-to-tail along z) and the weight of the ``n - l`` spheres above; the scene's overlap
    is the mean of Hertz's ``(F_l / k)^(2/3)``. Sums of at most 36 pair forces: 1e-12."""
    scene = MagneticColumn(n, radius=RADIUS, remanence=REMANENCE, density=DENSITY, gravity=gravity)
    m = moment() * np.array([0.0, 0.0, 1.0])
    z = 2 * RADIUS * np.arange(n)
    mass = 4 / 3 * math.pi * RADIUS**3 * DENSITY
    loads = []
    for contact in range(1, n):
        r = (z[contact:][None, :] - z[:contact][:, None]).ravel()[:, None] * np.array([0.0, 0.0, 1.0])
        pull = -np.sum(dipole_forces_si(r, m, m)[:, 2])
        loads.append(pull + (n - contact) * mass * gravity)
    k = scene.contact_stiffness
    expected = float(np.mean((np.array(loads) / k) ** (2 / 3)))
    assert scene.static_contact_overlap(k) == pytest.approx(expected, rel=1e-12)


def test_column_magneto_gravitational_number_and_the_papers_n_c():
    """``G = mu0 rho g a / B^2`` in SI and the paper's ``N_c = 0.4817 G^(-1/3)`` written out (round-off: 1e-14); for
    a = 2.5 mm, 1.195 T NdFeB spheres the paper's formula gives 8.83, between the 8 that stand and the 9 that
    buckle (docs/buckling.md)."""
    scene = MagneticColumn(9, radius=2.5e-3, remanence=1.195, density=7500.0, gravity=9.81)
    g_number = mu_0 * 7500.0 * 9.81 * 2.5e-3 / 1.195**2
    assert scene.G == pytest.approx(g_number, rel=1e-14)
    assert scene.paper_critical_n() == pytest.approx(0.4817 * g_number ** (-1 / 3), rel=1e-14)
    assert scene.theory()["paper_G_c"] == pytest.approx((0.4817 / 9) ** 3, rel=1e-14)
    assert 8 < scene.paper_critical_n() < 9


# ------------------------------------------------------------------------------------------------ the elastica
def mpmath_elastica(compression):
    """``(P L^2 / K, k)`` of the clamped-clamped first mode at ``dL/L``, from ``dL/L = 2 - 2 E(k)/K(k)`` solved in
    mpmath at 30 digits (parameter ``m = k^2``) and ``P L^2 / K = 16 K(k)^2``."""
    with mpmath.workdps(30):
        m = mpmath.findroot(lambda m: 2 - 2 * mpmath.ellipe(m) / mpmath.ellipk(m) - compression,
                            (mpmath.mpf("1e-25"), 1 - mpmath.mpf("1e-25")), solver="anderson")
        return float(16 * mpmath.ellipk(m) ** 2), float(mpmath.sqrt(m))


def rk4_elastica(force, modulus, steps=4000):
    """The elastica ``theta'' = -P sin(theta)``, ``x' = cos``, ``y' = sin`` on ``[0, 1]`` by classical RK4 with
    ``theta(0) = 0`` and ``theta'(0) = 2 k sqrt(P)`` (the pendulum's energy at the inflection): the end state."""
    def rate(state):
        theta, kappa, _, _ = state
        return np.array([kappa, -force * math.sin(theta), math.cos(theta), math.sin(theta)])
    state, h = np.array([0.0, 2 * modulus * math.sqrt(force), 0.0, 0.0]), 1.0 / steps
    for _ in range(steps):
        k1 = rate(state)
        k2 = rate(state + 0.5 * h * k1)
        k3 = rate(state + 0.5 * h * k2)
        k4 = rate(state + h * k3)
        state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return state


@pytest.mark.parametrize("compression", [0.05, 0.3, 0.7])
def test_elastica_closed_form_against_mpmath_and_a_runge_kutta_shooting(compression):
    """The package's closed form (scipy's elliptic integrals, brentq) against mpmath's at 30 digits (1e-10: brentq's
    ``xtol`` 1e-15 on ``m`` amplified by ``dK/dm``), and the mpmath solution shot through the ODE by RK4 written
    here: it returns to ``theta = 0`` at ``s = L`` with ``y = 0`` and ``x = L - dL`` (4000 steps: RK4's ``h^4``
    error is ~1e-12 of the turning, bound 1e-8 covers the stiffer 0.7 case)."""
    force, modulus = mpmath_elastica(compression)
    package_force, theta_max = clamped_elastica_exact(compression)
    assert package_force == pytest.approx(force, rel=1e-10)
    assert theta_max == pytest.approx(2 * math.asin(modulus), rel=1e-10)
    theta, kappa, x, y = rk4_elastica(force, modulus)
    assert abs(theta) < 1e-8 and abs(y) < 1e-8
    assert x == pytest.approx(1 - compression, abs=1e-8)
    assert kappa == pytest.approx(2 * modulus * math.sqrt(force), rel=1e-8)   # a full period: the same moment


def test_elastica_small_compression_is_euler_with_its_first_two_corrections():
    """For small ``dL/L = c`` and ``m = k^2``: ``K = (pi/2)(1 + m/4 + 9m^2/64)`` and ``E = (pi/2)(1 - m/4 - 3m^2/64)``
    give ``c = m + m^2/8`` and ``P L^2/K = 16 K^2 = 4 pi^2 (1 + c/2 + 9 c^2/32 + O(c^3))``, derived by hand. At
    c = 1e-3 the closed form matches to ``O(c^3)`` (3e-9 allows a coefficient of 3); without the ``c^2`` term it
    misses by 2.8e-7, so the bound tests that term too."""
    c = 1e-3
    force, _ = clamped_elastica_exact(c)
    assert force == pytest.approx(4 * math.pi**2 * (1 + c / 2 + 9 * c**2 / 32), rel=3e-9)
    assert abs(force / (4 * math.pi**2 * (1 + c / 2)) - 1) > 1e-7


# --------------------------------------------------------------------------------------------- the confinement
def chain_energy_si(angles, n, pair_range=None):
    """Dipole energy (J) of a planar chain of ``n`` touching spheres: bond angles ``theta_1..theta_{n-1}`` and the
    free dipoles' angles ``phi_1..phi_{n-2}`` (the two clamped end dipoles along the axis); pairs at most
    ``pair_range`` neighbours apart, or all."""
    theta, phi = angles[: n - 1], np.concatenate([[0.0], angles[n - 1:], [0.0]])
    centres = np.vstack([np.zeros(2), np.cumsum(2 * RADIUS * np.column_stack([np.cos(theta), np.sin(theta)]), 0)])
    moments = moment() * np.column_stack([np.cos(phi), np.sin(phi), np.zeros(n)])[:, :2]
    i, j = np.triu_indices(n, 1)
    if pair_range is not None:
        i, j = i[j - i <= pair_range], j[j - i <= pair_range]
    r = centres[j] - centres[i]
    d = np.linalg.norm(r, axis=1)
    mi, mj = moments[i], moments[j]
    pairs = (np.sum(mi * mj, 1) - 3 * np.sum(mi * r, 1) * np.sum(mj * r, 1) / d**2) / d**3
    return mu_0 / (4 * math.pi) * np.sum(pairs)


@pytest.mark.parametrize("n, pair_range", [(5, None), (9, None), (9, 1)])
def test_confinement_euler_load_from_central_differences_of_the_summed_chain(n, pair_range):
    """The clamped chain's buckling load from its energy summed here in SI: the Hessian in the bond and free dipole
    angles by central second differences, the free dipoles eliminated (Schur complement), restricted to
    ``sum theta = 0`` (the far clamp's transverse position); a dead load ``P`` does work ``P 2a sum (1 - cos theta)``,
    so the straight chain fails at ``P_c = lambda_min / (2a)``. The lowest eigenvalue is small beside the Hessian's
    entries, so both errors of the differences are amplified; measured at N = 9: truncation -1.1e-6 at ``h = 1e-3``
    (falling as ``h^2``), round-off 1.7e-6 at ``h = 1e-4`` (growing as ``h^-2``). At ``h = 3e-4`` each is about
    2e-7 (measured 7e-9): bound 1e-6."""
    from omm_magnets.systems.confinement import ConfinementScene

    size = 2 * n - 3
    h = 3e-4
    hessian = np.zeros((size, size))
    steps = np.eye(size) * h

    def energy(angles):
        return chain_energy_si(angles, n, pair_range)
    for i in range(size):
        for j in range(i, size):
            hessian[i, j] = hessian[j, i] = (energy(steps[i] + steps[j]) - energy(steps[i] - steps[j])
                                             - energy(steps[j] - steps[i]) + energy(-steps[i] - steps[j])) / (4 * h * h)
    bonds = n - 1
    h_tt, h_tp, h_pp = hessian[:bonds, :bonds], hessian[:bonds, bonds:], hessian[bonds:, bonds:]
    stiffness = h_tt - h_tp @ np.linalg.solve(h_pp, h_tp.T)
    # an orthonormal basis of sum theta = 0, from numpy's QR of (1, 1, ..)^T completed to a square
    basis = np.linalg.qr(np.column_stack([np.ones(bonds), np.eye(bonds)[:, : bonds - 1]]))[0][:, 1:]
    lowest = np.linalg.eigvalsh(basis.T @ stiffness @ basis)[0]
    scene = ConfinementScene(n, radius=RADIUS, remanence=REMANENCE, density=DENSITY, compressions=(0.2,),
                             pair_range=pair_range)
    assert scene.euler_load() == pytest.approx(lowest / (2 * RADIUS), rel=1e-6)


# ------------------------------------------------------------------------------------ the column's threshold
def column_energy_si(angles, n):
    """Dipole energy (J) of a column of ``n`` touching spheres standing on sphere 0 (its dipole held along the
    axis): bond angles ``theta_1..theta_{n-1}`` from the vertical, then every other sphere's dipole angle."""
    theta, phi = angles[: n - 1], np.concatenate([[0.0], angles[n - 1:]])
    centres = np.vstack([np.zeros(2), np.cumsum(2 * RADIUS * np.column_stack([np.sin(theta), np.cos(theta)]), 0)])
    moments = moment() * np.column_stack([np.sin(phi), np.cos(phi)])
    i, j = np.triu_indices(n, 1)
    r = centres[j] - centres[i]
    d = np.linalg.norm(r, axis=1)
    mi, mj = moments[i], moments[j]
    return mu_0 / (4 * math.pi) * np.sum((np.sum(mi * mj, 1) - 3 * np.sum(mi * r, 1) * np.sum(mj * r, 1) / d**2)
                                         / d**3)


@pytest.mark.parametrize("n", [4, 7])
def test_column_threshold_from_central_differences_of_the_summed_column(n):
    """The scene's exact ``G_c`` from the column's energy written here: the dipole Hessian in bond and dipole
    angles by central differences (free dipoles eliminated), against the weight's ``d^2/dtheta_l^2`` of
    ``sum m g z``, ``z_k = sum_{l<=k} 2a cos(theta_l)``: ``-2 m g a (n - l)`` (the spheres above bond ``l``). The
    straight column fails at the lowest ``g`` of ``S v = g W v``, ``G_c = mu0 rho g_c a / B^2``. ``G_c`` is small
    beside the Hessian's entries (3e-4 at N = 7), which amplifies the differences' errors: measured at N = 7 with
    plain differences, -1.1e-6 at ``h = 1e-3`` (truncation, ``~h^2``) and -8.8e-6 at ``1e-4`` (round-off, ``~h^-2``).
    Richardson's ``(4 H(h) - H(2h)) / 3`` at ``h = 1e-3`` removes the ``h^2`` term and keeps the round-off of
    ``h = 1e-3``, about 1e-7 (measured 2e-8 at N = 4, 1.4e-7 at N = 7): bound 1e-6."""
    size, bonds = 2 * (n - 1), n - 1

    def differences(h):
        steps = np.eye(size) * h
        out = np.zeros((size, size))
        for i in range(size):
            for j in range(i, size):
                plus, minus = steps[i] + steps[j], steps[i] - steps[j]
                out[i, j] = out[j, i] = (column_energy_si(plus, n) - column_energy_si(minus, n)
                                         - column_energy_si(-minus, n) + column_energy_si(-plus, n)) / (4 * h * h)
        return out
    hessian = (4 * differences(1e-3) - differences(2e-3)) / 3
    h_tt, h_tp, h_pp = hessian[:bonds, :bonds], hessian[:bonds, bonds:], hessian[bonds:, bonds:]
    stiffness = h_tt - h_tp @ np.linalg.solve(h_pp, h_tp.T)
    mass = 4 / 3 * math.pi * RADIUS**3 * DENSITY
    weight = 2 * mass * RADIUS * (n - np.arange(1, n))                  # the diagonal of W
    scaled = stiffness / np.sqrt(np.outer(weight, weight))              # W^(-1/2) S W^(-1/2)
    g_c = np.linalg.eigvalsh(0.5 * (scaled + scaled.T))[0]
    scene = MagneticColumn(n, radius=RADIUS, remanence=REMANENCE, density=DENSITY)
    assert scene.theory()["exact_G_c"] == pytest.approx(mu_0 * DENSITY * g_c * RADIUS / REMANENCE**2, rel=1e-6)
