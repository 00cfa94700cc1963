"""The classical elastica, the clamped magnetic chain's Euler load, the natural units and the assay's scalings against
truth that does not share their code: the elastica's first integral (its bending energy, tip angle and height in
closed form, complete elliptic integrals from mpmath), its small-compression series, the clamped chain of three and
five spheres from an energy written here and differentiated by mpmath at 30 digits, the dimensional analysis of the
natural units (scipy's ``mu_0``), and the assay's exact scalings in ``f``, ``a`` and ``rho``."""
from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest
from scipy.constants import mu_0

from omm_magnets.theory import assay
from omm_magnets.theory.chain_statics import euler_load
from omm_magnets.theory.elastica import EULER_CLAMPED, clamped_elastica, clamped_elastica_exact
from omm_magnets.units import DIPOLE_PREFACTOR_NATURAL, SphereUnits, hertz_stiffness, natural_contact_stiffness

COMPRESSIONS = (0.1, 0.3)     # few continuation steps: the solver costs ~0.3 s a step


@pytest.fixture(scope="module")
def shapes():
    return clamped_elastica(COMPRESSIONS, n_points=801)


def modulus_of(compression):
    """``m = k^2`` of the first symmetric mode at ``dL/L`` from ``dL/L = 2 - 2 E(m)/K(m)``, mpmath at 30 digits."""
    with mpmath.workdps(30):
        return mpmath.findroot(lambda m: 2 - 2 * mpmath.ellipe(m) / mpmath.ellipk(m) - compression,
                               (mpmath.mpf("1e-12"), 1 - mpmath.mpf("1e-12")), solver="anderson")


def test_exact_elastica_against_mpmath_elliptic_integrals():
    """``clamped_elastica_exact`` (scipy's ``ellipk``, ``ellipe``, brentq) against the same closed form solved by
    mpmath at 30 digits: ``P L^2 / K = 16 K(m)^2`` and ``theta_max = 2 asin(sqrt m)``."""
    for compression in (0.01, 0.3, 0.8, 1.5):
        m = modulus_of(compression)
        force, theta_max = clamped_elastica_exact(compression)
        assert force == pytest.approx(float(16 * mpmath.ellipk(m) ** 2), rel=1e-12)      # brentq xtol 1e-15
        assert theta_max == pytest.approx(float(2 * mpmath.asin(mpmath.sqrt(m))), rel=1e-10)


def test_small_compression_load_rises_as_euler_times_one_plus_half_the_compression():
    """``K(m) = (pi/2)(1 + m/4 + ...)`` and ``E(m) = (pi/2)(1 - m/4 - ...)`` give ``dL/L = m + O(m^2)`` and
    ``P L^2 / K = 4 pi^2 (1 + m/2 + ...)``: ``(P / P_Euler - 1) / (dL/L) -> 1/2``, linearly in ``dL/L``."""
    slopes = [(clamped_elastica_exact(c)[0] / EULER_CLAMPED - 1) / c for c in (1e-3, 2e-3)]
    richardson = 2 * slopes[0] - slopes[1]                  # removes the O(dL/L) term
    assert richardson == pytest.approx(0.5, abs=1e-5)
    assert slopes[0] == pytest.approx(0.5, abs=1e-3)


def test_solver_bending_energy_is_the_first_integral(shapes):
    """First integral of ``K theta'' = -P sin theta``: ``(K/2) theta'^2 = P (cos theta - cos theta_max)``, so the
    bending energy is ``P int (cos theta - cos theta_max) ds = P [x(L) - L cos theta_max]``, i.e.
    ``E L / K = (P L^2 / K)(1 - dL/L - cos theta_max)`` with the closed-form ``P`` and ``theta_max``."""
    for shape, compression in zip(shapes, COMPRESSIONS):
        force, theta_max = clamped_elastica_exact(compression)
        expected = force * (1 - compression - math.cos(theta_max))
        # the energy's second-order numerical gradient on 801 points: 2e-5 relative (measured); solve_bvp's 1e-8
        assert shape.bending_energy() == pytest.approx(expected, rel=1e-4)


def test_solver_tip_angle_and_height_are_the_closed_forms(shapes):
    """The largest tangent angle is ``theta_max = 2 asin k``; each quarter period, where ``theta`` runs between 0
    and ``theta_max``, rises by ``int sin theta ds = 2 k / lambda`` (``lambda = sqrt(P / K)``, from the first
    integral), and the midpoint is two quarters up: ``y(L/2) = 4 k / lambda = k L / K(m)``."""
    for shape, compression in zip(shapes, COMPRESSIONS):
        m = modulus_of(compression)
        k = float(mpmath.sqrt(m))
        # solve_bvp's collocation solution at tol 1e-8 (measured 5e-11 and 1e-10); the grid's 801 points include
        # s = 1/4 and 1/2, where theta and y peak
        assert np.abs(shape.theta).max() == pytest.approx(2 * math.asin(k), rel=1e-8)
        assert shape.y[len(shape.s) // 2] == pytest.approx(k / float(mpmath.ellipk(m)), rel=1e-8)


def clamped_chain_energy_mp(theta, phi, pair_range=None):
    """Dipole energy (E0) of the planar chain clamped at both ends, written here in mpmath: sphere 0 at the
    origin, bonds of length 2 at angles ``theta`` from x, dipole angles ``(0, phi_1 .. phi_{N-2}, 0)``."""
    k = 4 * mpmath.pi / 9
    x, y = [mpmath.mpf(0)], [mpmath.mpf(0)]
    for t in theta:
        x.append(x[-1] + 2 * mpmath.cos(t))
        y.append(y[-1] + 2 * mpmath.sin(t))
    angles = [mpmath.mpf(0)] + list(phi) + [mpmath.mpf(0)]
    energy = mpmath.mpf(0)
    for i in range(len(x)):
        for j in range(i + 1, len(x)):
            if pair_range is not None and j - i > pair_range:
                continue
            rx, ry = x[j] - x[i], y[j] - y[i]
            r2 = rx * rx + ry * ry
            mi, mj = (mpmath.cos(angles[i]), mpmath.sin(angles[i])), (mpmath.cos(angles[j]), mpmath.sin(angles[j]))
            energy += k * ((mi[0] * mj[0] + mi[1] * mj[1]) / r2**1.5
                           - 3 * (mi[0] * rx + mi[1] * ry) * (mj[0] * rx + mj[1] * ry) / r2**2.5)
    return energy


@pytest.mark.parametrize("n, pair_range", [(3, None), (5, None), (5, 1), (5, 2)])
def test_clamped_chain_euler_load_from_an_energy_differentiated_at_30_digits(n, pair_range):
    """Linear stability of the straight chain clamped at both ends: the Hessian of :func:`clamped_chain_energy_mp`
    by mpmath's differentiation, the free dipoles eliminated (Schur complement), restricted to ``sum theta = 0``
    (the far clamp's transverse position). The end shortening is ``sum 2 (1 - cos theta) ~ sum theta^2``, so the
    load is half the lowest eigenvalue on that subspace. ``pair_range`` keeps pairs at most that many neighbours
    apart (the clamped end pair included), in both."""
    nb, nf = n - 1, n - 2
    with mpmath.workdps(30):
        def energy(*q):
            return clamped_chain_energy_mp(q[:nb], q[nb:], pair_range)
        dim = nb + nf
        h = mpmath.matrix(dim, dim)
        for a in range(dim):
            for b in range(a, dim):
                order = [0] * dim
                order[a] += 1
                order[b] += 1
                h[a, b] = h[b, a] = mpmath.diff(energy, [0] * dim, order)
        h_tt, h_tp, h_pp = h[:nb, :nb], h[:nb, nb:], h[nb:, nb:]
        s = h_tt - h_tp * mpmath.inverse(h_pp) * h_tp.T
        # orthonormal basis of sum theta = 0: differences of neighbours, Gram-Schmidt
        basis = []
        for c in range(nb - 1):
            v = mpmath.matrix([1 if i == c else (-1 if i == c + 1 else 0) for i in range(nb)])
            for u in basis:
                v -= (u.T * v)[0] * u
            basis.append(v / mpmath.norm(v))
        z = mpmath.matrix(nb, nb - 1)
        for c, u in enumerate(basis):
            for i in range(nb):
                z[i, c] = u[i]
        lowest = min(mpmath.eigsy(z.T * s * z)[0])
    load, _ = euler_load(n, pair_range)
    # the package's hyper-dual Hessian and float64 eigensolver against 30 digits: rounding only
    assert load == pytest.approx(float(lowest / 2), rel=1e-11)


def test_natural_units_are_dimensionally_consistent():
    """For any radius, remanence and density, with ``E0 = B^2 a^3 / mu0`` (scipy's ``mu_0``): the sphere's mass
    times the natural velocity squared is ``(4 pi/3) E0`` (mass ``4 pi/3`` in units ``rho a^3``), the natural
    time is length over velocity, ``mu0 |m|^2 / 4 pi = (4 pi/9) E0 a^3`` (the dipole prefactor ``k``), and
    ``G`` is the sphere's weight over the natural force times ``3 / 4 pi``."""
    rng = np.random.default_rng(0)
    for _ in range(4):
        a, b, rho = rng.uniform(5e-4, 2e-2), rng.uniform(0.1, 1.5), rng.uniform(1e3, 2e4)
        units = SphereUnits(a, b, rho)
        e0 = b * b * a**3 / mu_0
        assert units.energy == pytest.approx(e0, rel=1e-12)
        assert units.mass * units.velocity**2 / e0 == pytest.approx(4 * math.pi / 3, rel=1e-12)
        assert units.time == pytest.approx(units.length / units.velocity, rel=1e-14)
        assert units.dipole_prefactor / (e0 * a**3) == pytest.approx(DIPOLE_PREFACTOR_NATURAL, rel=1e-12)
        weight = units.mass * 9.80665
        assert units.magneto_gravitational_number() == pytest.approx(weight / units.force * 3 / (4 * math.pi),
                                                                      rel=1e-12)


def test_hertz_constant_in_closed_form_and_its_natural_value_is_scale_free():
    """``k = (4/3) E* sqrt(R*)`` with ``E* = E / (2 (1 - nu^2))`` and ``R* = a/2`` (two equal spheres): 4.4e9
    N/m^1.5 for NdFeB at a = 3 mm; in natural units ``k a^{3/2} / (E0/a)`` it depends on ``a`` only as
    ``E* mu0 / B^2`` (the ``sqrt(a)`` cancels), so spheres of any size with the same ``B`` share it."""
    e_star = 160e9 / (2 * (1 - 0.24**2))
    assert hertz_stiffness(3e-3) == pytest.approx(4 / 3 * e_star * math.sqrt(1.5e-3), rel=1e-14)
    assert hertz_stiffness(3e-3) == pytest.approx(4.4e9, rel=0.01)
    natural = [natural_contact_stiffness(hertz_stiffness(a), a, 1.195) for a in (1e-3, 3e-3, 1e-2)]
    np.testing.assert_allclose(natural, 4 / 3 * e_star * math.sqrt(0.5) * mu_0 / 1.195**2, rtol=1e-12)
    units = SphereUnits(3e-3, 1.195)
    assert natural[1] == pytest.approx(hertz_stiffness(3e-3) * (3e-3) ** 1.5 / units.force, rel=1e-12)
    from omm_magnets.theory.ring_modes import ndfeb_contact_stiffness_natural
    assert ndfeb_contact_stiffness_natural() == pytest.approx(natural[1], rel=1e-12)     # "about 7e4"
    assert ndfeb_contact_stiffness_natural() == pytest.approx(7e4, rel=0.05)


def test_ring_assay_scales_as_the_definition_of_omega():
    """``Omega = sqrt(mu0 rho) a omega / B`` fixes ``B`` at given ``N``: doubling the frequency or the radius
    doubles it, quadrupling the density doubles it (exact scalings; no amplitude shift)."""
    base = assay.ring_remanence(12, 3e-3, 25.0).remanence
    assert assay.ring_remanence(12, 3e-3, 50.0).remanence == pytest.approx(2 * base, rel=1e-13)
    assert assay.ring_remanence(12, 6e-3, 25.0).remanence == pytest.approx(2 * base, rel=1e-13)
    rho = assay.DEFAULT_DENSITY
    assert assay.ring_remanence(12, 3e-3, 25.0, density=4 * rho).remanence == pytest.approx(2 * base, rel=1e-13)
    omega_n2 = assay.ring_remanence(12, 3e-3, 25.0).Omega_N2_modes
    assert base == pytest.approx(math.sqrt(mu_0 * rho) * 3e-3 * 2 * math.pi * 25.0 * 144 / omega_n2, rel=1e-9)


def test_column_assay_bounds_grow_as_n_to_the_three_halves_for_long_columns():
    """``B^2 = mu0 rho g a / G`` and ``G_c N^3 -> const``: the bound from a standing column grows like
    ``N^{3/2}`` (the paper's 'grows like B^(2/3)' read the other way), so ``B(2N) / B(N) -> 2^{3/2}`` with the
    discreteness correction of ``G_c N^3``, ``O(1/N)`` (measured 3.1 % from N = 10 to 20, 1.3 % from 20 to 40)."""
    low = {n: assay.column_remanence(2.5e-3, stands=n, base_stiffnesses=()).low for n in (10, 20, 40)}
    misses = [abs(low[20] / low[10] / 2**1.5 - 1), abs(low[40] / low[20] / 2**1.5 - 1)]
    assert misses[1] < 0.6 * misses[0] < 0.03          # halving with N: an O(1/N) correction
    assert misses[1] < 0.02


def test_gravity_energy_read_through_the_internal_units_is_m_g_z():
    """OpenMM's energy of the gravity term, read through the package's internal units (its kJ/mol taken as mJ,
    nm as mm), is the closed form ``m g z`` in J for spheres at several heights, with ``m = (4/3) pi a^3 rho``."""
    import openmm
    from omm_magnets.assembly import SphereAssembly
    from omm_magnets.engine import EngineOptions, build_system
    from omm_magnets.terms import Gravity
    heights = np.array([0.01, 0.05, 0.2])
    a, rho = 2e-3, 7500.0
    assembly = SphereAssembly([[0, 0, z] for z in heights], [[1, 0, 0]] * 3, a, 1.2, rho)
    msys = build_system(assembly, [Gravity(9.81)], EngineOptions(platform="Reference", dipole_engine="custom",
                                                                 integrator="custom"))
    context = openmm.Context(msys.system, openmm.VerletIntegrator(1e-9), openmm.Platform.getPlatformByName("Reference"))
    msys.set_state(context)
    mass = 4 / 3 * math.pi * a**3 * rho
    assert msys.energies(context)["gravity"] == pytest.approx(mass * 9.81 * heights.sum(), rel=1e-13)


def test_solver_shape_is_the_jacobi_elliptic_solution(shapes):
    """The clamped-clamped first mode in closed form (``L = 1``, ``lambda = sqrt(P/K) = 4 K(m)``, ``u = lambda s``):
    ``theta = 2 asin(k sn(u | m))`` solves ``theta'' = -lambda^2 sin theta`` with ``theta(0) = theta(1) = 0``; then
    ``y = (2k/lambda)(1 - cn(u | m))`` and ``x = 2 E(am(u) | m)/lambda - s`` (incomplete elliptic integral). Every
    grid point of the solver's shape against mpmath's Jacobi functions."""
    for shape, compression in zip(shapes, COMPRESSIONS):
        m = modulus_of(compression)
        every = slice(None, None, 20)                      # 41 of the 801 grid points: mpmath is slow
        grid = shape.s[every]
        with mpmath.workdps(20):
            k, lam = mpmath.sqrt(m), 4 * mpmath.ellipk(m)
            sn = np.array([float(mpmath.ellipfun("sn", lam * s, m=m)) for s in grid])
            cn = np.array([float(mpmath.ellipfun("cn", lam * s, m=m)) for s in grid])
            amplitude = np.unwrap(np.arctan2(sn, cn))
            x = np.array([float(2 * mpmath.ellipe(a, m) / lam) for a in amplitude]) - grid
        k, lam = float(k), float(lam)
        # solve_bvp's collocation at tol 1e-8 (measured 6e-11 at most)
        np.testing.assert_allclose(shape.theta[every], 2 * np.arcsin(k * sn), rtol=0, atol=1e-7)
        np.testing.assert_allclose(shape.y[every], 2 * k / lam * (1 - cn), rtol=0, atol=1e-7)
        np.testing.assert_allclose(shape.x[every], x, rtol=0, atol=1e-7)


@pytest.mark.parametrize("pair_range", [None, 2])
def test_clamped_chain_energy_and_gradient_at_a_bent_state_from_the_energy_written_here(pair_range):
    """Away from the straight chain (random bond and dipole angles, N = 6) the confinement solver's energy and
    its gradient (:class:`ChainModel`, the numpy planar dipole forces and the chain rule to the bond angles)
    against :func:`clamped_chain_energy_mp` and mpmath's derivatives of it at 30 digits."""
    from omm_magnets.theory.chain_statics import ChainModel
    n = 6
    q = np.random.default_rng(8).normal(scale=0.25, size=2 * n - 3)
    model = ChainModel(n, pair_range)
    energy, gradient = model.energy_gradient(q)
    with mpmath.workdps(30):
        def f(*x):
            return clamped_chain_energy_mp(x[: n - 1], x[n - 1:], pair_range)
        exact = f(*q)
        exact_gradient = [mpmath.diff(f, list(q), [int(i == c) for i in range(len(q))]) for c in range(len(q))]
    # float64 pair sums and chain rule against 30 digits: rounding only
    assert energy == pytest.approx(float(exact), rel=1e-13)
    np.testing.assert_allclose(gradient, [float(g) for g in exact_gradient], rtol=0, atol=1e-12)
