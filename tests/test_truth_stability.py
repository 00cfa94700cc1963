"""The time-step rules of :mod:`omm_magnets.stability.rules` against truth that does not share their code: the
linearised Hertz stiffness by a central difference of ``F = k delta^{3/2}``, the static overlap by Brent's root of
the load balance, impact and loaded-contact motion by scipy's ``solve_ivp`` of the same ODE, and the explicit step's
stability bound ``omega dt < 2`` by iterating the velocity-Verlet map written here on the linearised ring, pair,
table and dipole-in-a-field, just inside and just outside the limit each rule's docstring claims.

SI throughout (NdFeB sphere, a = 3 mm)."""
from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest
from scipy.constants import mu_0
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from omm_magnets import stability, units
from omm_magnets.theory.chain_statics import planar_dipole_forces

A, B, RHO = 3e-3, 1.195, 7500.0
MASS = 4.0 / 3.0 * math.pi * A**3 * RHO
K = units.hertz_stiffness(A)                      # pair Hertz constant, N/m^1.5
K_TABLE = math.sqrt(2.0) * K                      # sphere on the table of the same material


def _verlet_growth(stiffness_matrix, masses, dt, steps=4000, seed=0):
    """Largest ``|x|`` over ``steps`` velocity-Verlet steps of ``M x'' = -S x`` from a random start, over the
    start's: bounded (~1) inside the stability region, growing geometrically outside it."""
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(len(masses))
    v = np.zeros_like(x)
    accel = lambda y: -(stiffness_matrix @ y) / masses   # noqa: E731
    a = accel(x)
    start, largest = np.abs(x).max(), 0.0
    for _ in range(steps):
        v = v + 0.5 * dt * a
        x = x + dt * v
        a = accel(x)
        v = v + 0.5 * dt * a
        largest = max(largest, np.abs(x).max())
        if largest > 1e6 * start:
            break
    return largest / start


def test_linear_contact_stiffness_is_the_central_difference_of_the_hertz_force():
    """``k_lin = dF/d delta`` of ``F = k delta^{3/2}``, by a central difference of the force written here (step
    1e-4 delta: truncation ``(h/delta)^2 / 16 ~ 1e-9`` relative, rounding far below), from 10 nm to 10 um."""
    for delta in (1e-8, 3e-7, 1e-5):
        h = 1e-4 * delta
        difference = (K * (delta + h) ** 1.5 - K * (delta - h) ** 1.5) / (2 * h)
        assert stability.linear_contact_stiffness(K, delta) == pytest.approx(difference, rel=1e-8)


def test_static_overlap_is_brents_root_of_the_load_balance():
    """The overlap where the Hertz force carries the load, ``k delta^{3/2} = F``, found by Brent's method on that
    balance (xtol 1e-22 m against overlaps of 1e-9 to 1e-6 m), for the chain's magnetic load and the weight on the
    table."""
    loads = ((stability.chain_contact_load(A, B), K), (MASS * units.DEFAULT_GRAVITY, K_TABLE), (50.0, K))
    for load, k in loads:
        root = brentq(lambda d: k * d**1.5 - load, 0.0, 1e-3, xtol=1e-22, rtol=1e-14)
        assert stability.static_overlap(load, k) == pytest.approx(root, rel=1e-12)


def test_impact_overlap_is_the_deepest_point_of_the_integrated_hertz_collision():
    """An elastic Hertz impact ``m* delta'' = -k delta^{3/2}`` from ``delta' = v``, integrated by ``solve_ivp``
    (rtol 1e-12) to the turning point ``delta' = 0``: its overlap is :func:`impact_overlap`, for two spheres
    (``m* = m/2``, ``k``) and a sphere on the table (``m``, ``k_t``). 1e-9: the integrator's tolerance."""
    def turning(_, y):
        return y[1]
    turning.terminal = True
    turning.direction = -1
    for reduced_mass, k, speed in ((MASS / 2, K, 0.3), (MASS / 2, K, 1.0), (MASS, K_TABLE, 0.5)):
        expected = stability.impact_overlap(reduced_mass, k, speed)
        scale = expected / speed                                    # the collision's time scale
        sol = solve_ivp(lambda _, y: [y[1], -k * max(y[0], 0.0) ** 1.5 / reduced_mass], (0.0, 10 * scale),
                        [0.0, speed], events=turning, rtol=1e-12, atol=1e-12 * expected, max_step=scale / 20)
        assert sol.y_events[0][0][0] == pytest.approx(expected, rel=1e-9)


def test_loaded_pair_oscillates_at_the_frequency_of_its_linearised_contact():
    """Two spheres pressed together by the chain's load ``F`` oscillate about the static overlap; for a small
    amplitude the period is ``2 pi sqrt(m* / k_lin)`` with ``k_lin = (3/2) k delta^{1/2}``, i.e. ``2 pi`` times
    :func:`loaded_pair_contact_time`. The nonlinear ODE ``m* x'' = F - k x^{3/2}`` is integrated by ``solve_ivp``
    from ``x = delta (1 + 1e-3)`` and the period read from successive upward crossings of ``x = delta``; the
    anharmonic shift is ``O(amplitude^2) ~ 1e-6`` relative, hence 1e-5."""
    load = stability.chain_contact_load(A, B)
    delta = stability.static_overlap(load, K)
    reduced = MASS / 2
    period = 2 * math.pi * stability.loaded_pair_contact_time(MASS, K, delta)

    def crossing(_, y):
        return y[0] - delta
    crossing.direction = 1
    sol = solve_ivp(lambda _, y: [y[1], (load - K * y[0] ** 1.5) / reduced], (0.0, 5.2 * period),
                    [delta * (1 + 1e-3), 0.0], events=crossing, rtol=1e-12, atol=1e-16 * delta, max_step=period / 50)
    times = sol.t_events[0]
    assert len(times) >= 4
    assert np.mean(np.diff(times)) == pytest.approx(period, rel=1e-5)


def test_ring_contact_limit_is_one_contact_time_by_iterating_the_verlet_map():
    """The ring's claim ``dt < 1.0 t_c``: a closed ring of ``N`` spheres joined by contacts linearised to
    ``k_lin`` has the circulant stiffness matrix ``k_lin (2 I - S - S^T)`` (along the ring), whose largest
    eigenvalue (numpy, here) is ``4 k_lin`` at even ``N`` (the alternating stretch mode), so velocity Verlet is
    stable for ``dt < 2 / omega_max = sqrt(m / k_lin) =`` :func:`contact_time`. The map iterated 4000 steps at
    0.98 of it stays bounded (10: the modes' amplitudes, not growth), at 1.02 grows by more than 1e3."""
    n = 12
    delta = stability.static_overlap(stability.chain_contact_load(A, B), K)
    k_lin = 1.5 * K * math.sqrt(delta)
    shift = np.roll(np.eye(n), 1, axis=1)
    stiffness = k_lin * (2 * np.eye(n) - shift - shift.T)
    omega_max = math.sqrt(np.linalg.eigvalsh(stiffness).max() / MASS)
    t_c = stability.contact_time(MASS, K, delta)
    assert 2 / omega_max == pytest.approx(t_c, rel=1e-12)
    masses = np.full(n, MASS)
    assert _verlet_growth(stiffness, masses, 0.98 * t_c) < 10
    assert _verlet_growth(stiffness, masses, 1.02 * t_c) > 1e3
    # the rule keeps a factor 1 / CONTACT_FRACTION inside that limit
    assert stability.contact_time_step(MASS, K, delta) == pytest.approx(stability.CONTACT_FRACTION * t_c, rel=1e-14)


def test_pair_and_table_limits_are_root_two_and_two_contact_times_by_iteration():
    """The isolated pair (two masses ``m`` on one spring ``k_lin``: ``omega = sqrt(2 k_lin / m)``) is stable for
    ``dt < sqrt(2) t_c = 2`` :func:`loaded_pair_contact_time`, a sphere on the table (one mass on ``k_lin`` of
    ``k_t``) for ``dt < 2 sqrt(m / k_lin,t)``: the velocity-Verlet map written here, iterated at 0.98 and 1.02 of
    each limit (bounded below 10, grown past 1e3)."""
    delta = stability.static_overlap(stability.chain_contact_load(A, B), K)
    k_lin = stability.linear_contact_stiffness(K, delta)
    pair = k_lin * np.array([[1.0, -1.0], [-1.0, 1.0]])
    limit = 2 * stability.loaded_pair_contact_time(MASS, K, delta)
    assert limit == pytest.approx(math.sqrt(2) * stability.contact_time(MASS, K, delta), rel=1e-14)
    assert _verlet_growth(pair, np.full(2, MASS), 0.98 * limit) < 10
    assert _verlet_growth(pair, np.full(2, MASS), 1.02 * limit) > 1e3
    delta_t = stability.static_overlap(MASS * units.DEFAULT_GRAVITY, K_TABLE)
    table = np.array([[stability.linear_contact_stiffness(K_TABLE, delta_t)]])
    limit_t = 2 * stability.contact_time(MASS, K_TABLE, delta_t)
    assert _verlet_growth(table, np.array([MASS]), 0.98 * limit_t) < 10
    assert _verlet_growth(table, np.array([MASS]), 1.02 * limit_t) > 1e3


def test_velocity_verlet_transfer_matrix_has_unit_eigenvalues_exactly_below_omega_dt_two():
    """The analytic stability of the explicit step: one velocity-Verlet step of ``x'' = -omega^2 x`` is the
    matrix ``[[1 - w^2/2, dt], [-omega^2 dt (1 - w^2/4), 1 - w^2/2]]`` (``w = omega dt``; composed here from
    its three substeps), of determinant 1 and trace ``2 - w^2``: its eigenvalues lie on the unit circle iff
    ``|2 - w^2| <= 2``, i.e. ``w <= 2``. Checked on the composed matrix at ``w`` = 0.5, 1.9, 1.999 (modulus 1 to
    1e-12) and 2.001, 2.5 (modulus > 1); and the field rule's linear limit, ``2 sqrt(I / (|m| B))``, is
    :data:`FIELD_FRACTION` ``/ 2`` of it in :func:`field_time_step`."""
    omega = 1.0
    for w, stable in ((0.5, True), (1.9, True), (1.999, True), (2.001, False), (2.5, False)):
        dt = w / omega
        kick = np.array([[1.0, 0.0], [-0.5 * omega**2 * dt, 1.0]])
        drift = np.array([[1.0, dt], [0.0, 1.0]])
        step = kick @ drift @ kick
        assert np.linalg.det(step) == pytest.approx(1.0, abs=1e-12)
        assert np.trace(step) == pytest.approx(2 - w * w, abs=1e-12)
        moduli = np.abs(np.linalg.eigvals(step))
        if stable:
            assert moduli == pytest.approx([1.0, 1.0], abs=1e-12)
        else:
            assert moduli.max() > 1.0 + 1e-3
    sphere = units.SphereUnits(A, B, RHO)
    field = 0.02
    limit = 2 * math.sqrt(sphere.moment_of_inertia / (sphere.dipole_moment * field))
    assert stability.field_time_step(A, B, field, RHO) == pytest.approx(stability.FIELD_FRACTION / 2 * limit,
                                                                      rel=1e-12)


def test_dipole_in_a_field_librates_at_the_rules_frequency():
    """A dipole tilted by a small angle from a uniform field ``B_ext`` obeys ``I theta'' = -|m| B_ext sin theta``;
    integrated by ``solve_ivp`` from ``theta = 1e-3``, its period is ``2 pi sqrt(I / (|m| B_ext))``, which
    :func:`field_time_step` divides by ``2 pi / FIELD_FRACTION`` (anharmonic shift ``theta^2 / 16 ~ 1e-7``, so
    1e-6). The sphere's inertia and moment are written here from ``a``, ``B``, ``rho`` and scipy's ``mu_0``."""
    field = 0.05
    inertia = 0.4 * MASS * A**2
    moment = 4 * math.pi * A**3 / 3 * B / mu_0
    rate = moment * field / inertia
    period = 2 * math.pi / math.sqrt(rate)

    def upward(_, y):
        return y[1]
    upward.direction = 1
    sol = solve_ivp(lambda _, y: [y[1], -rate * math.sin(y[0])], (0.0, 4.3 * period), [1e-3, 0.0],
                    events=upward, rtol=1e-12, atol=1e-16, max_step=period / 50)
    measured = np.mean(np.diff(sol.t_events[0]))
    assert measured == pytest.approx(period, rel=1e-6)
    assert stability.field_time_step(A, B, field, RHO) == pytest.approx(
        stability.FIELD_FRACTION * measured / (2 * math.pi), rel=1e-6)


def test_magnetic_time_scales_by_dimensional_analysis():
    """``t_B = a sqrt(mu0 rho) / B`` is the only time made of ``a``, ``B / sqrt(mu0)`` (a pressure's square root)
    and ``rho``: its logarithmic derivatives, by central finite differences of ``ln t_B`` in ``ln a``, ``ln rho``
    and ``ln B`` (step 1e-4: exact for a power law up to rounding, 1e-9), are 1, 1/2 and -1; its value at the paper's
    sphere is the closed form with scipy's ``mu_0``."""
    def log_slope(which):
        base = {"radius": A, "remanence": B, "density": RHO}
        h = 1e-4
        up = dict(base, **{which: base[which] * math.exp(h)})
        down = dict(base, **{which: base[which] * math.exp(-h)})
        return (math.log(stability.magnetic_time(up["radius"], up["remanence"], up["density"]))
                - math.log(stability.magnetic_time(down["radius"], down["remanence"], down["density"]))) / (2 * h)
    assert log_slope("radius") == pytest.approx(1.0, abs=1e-9)
    assert log_slope("density") == pytest.approx(0.5, abs=1e-9)
    assert log_slope("remanence") == pytest.approx(-1.0, abs=1e-9)
    assert stability.magnetic_time(A, B, RHO) == pytest.approx(A * math.sqrt(mu_0 * RHO) / B, rel=1e-14)


def test_chain_contact_load_in_si_is_the_pair_force_summed_with_zeta_three():
    """The load of a contact deep in a long straight chain, in SI: the head-to-tail pair force of two point
    dipoles ``|m| = (4 pi a^3 / 3) B / mu0`` at ``r`` is ``3 mu0 |m|^2 / (2 pi r^4)``, and ``k`` pairs at
    ``r = 2 a k`` straddle a bond, so the load is the exact sum ``sum_k k F(2 a k)`` ``= 3 mu0 |m|^2 zeta(3) /
    (32 pi a^4)``, evaluated with mpmath's ``zeta(3)`` and scipy's ``mu_0`` (1e-13: rounding of the SI product)."""
    moment = 4 * math.pi * A**3 / 3 * B / mu_0
    load = 3 * mu_0 * moment**2 * float(mpmath.zeta(3)) / (32 * math.pi * A**4)
    assert stability.chain_contact_load(A, B) == pytest.approx(load, rel=1e-13)


def test_bond_loads_of_a_finite_straight_chain_are_the_exact_pair_sums():
    """The tension a bond of a straight chain of ``n`` touching spheres must carry is the magnetic pull of the
    spheres on one side by those on the other: from :func:`planar_dipole_forces` (chain statics' energy gradient)
    summed over the spheres past bond ``l``, against the exact sum written here, ``(pi/6) sum_{i < l <= j}
    (j - i)^{-4}`` in ``E0/a`` (the head-to-tail force ``(4 pi/9) 6 / r^4`` at ``r = 2 (j - i)``). 1e-13: rounding
    of the sum of ``n^2`` pair forces. The middle bond of a long chain approaches :data:`CHAIN_CONTACT_LOAD` from
    below, by the pairs the finite chain lacks."""
    n = 30
    centres = np.stack([2.0 * np.arange(n), np.zeros(n)], axis=1)
    _, grad_r, _ = planar_dipole_forces(centres, np.zeros(n))
    for bond in (1, 7, 15, 29):
        pull = grad_r[bond:, 0].sum()                      # dE/dx of the right part: it is pulled back (E rises)
        exact = math.pi / 6 * sum((j - i) ** -4.0 for i in range(bond) for j in range(bond, n))
        assert pull == pytest.approx(exact, rel=1e-13)
    middle = grad_r[n // 2:, 0].sum()
    assert 0.99 * stability.CHAIN_CONTACT_LOAD < middle < stability.CHAIN_CONTACT_LOAD


def test_a_damped_sphere_dropped_onto_the_table_settles_at_the_static_overlap():
    """A sphere set on the table (``z = a``, at rest) under gravity, with the table's Hertz law ``k_t o^{3/2}``
    (``o = a - z``) and a viscous damping at half the critical rate of the linearised contact, integrated by
    ``solve_ivp`` for ``400 / omega`` (200 decay times ``2 / omega``): it comes to rest where the contact carries
    the weight, the overlap :func:`static_overlap` ``(m g, k_t)`` gives (the rest point does not depend on the
    damping; what is left of the transient is ``exp(-200)``, so 1e-8 is the integrator's tolerance)."""
    weight = MASS * units.DEFAULT_GRAVITY
    expected = stability.static_overlap(weight, K_TABLE)
    omega = 1.0 / stability.contact_time(MASS, K_TABLE, expected)
    damping = MASS * omega                                         # zeta = 1/2

    def rhs(_, y):
        overlap = max(A - y[0], 0.0)
        return [y[1], (-weight + K_TABLE * overlap**1.5 - damping * y[1]) / MASS]
    sol = solve_ivp(rhs, (0.0, 400.0 / omega), [A, 0.0], rtol=1e-12, atol=1e-6 * expected, method="LSODA")
    assert A - sol.y[0, -1] == pytest.approx(expected, rel=1e-8)
    assert abs(sol.y[1, -1]) < 1e-8 * expected * omega
