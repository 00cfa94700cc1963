"""Contact materials and units (:mod:`omm_magnets.granular`, :mod:`omm_magnets.restitution`,
:mod:`omm_magnets.units`) against truth that does not share their code: the damped Hertz impact integrated in SI by
scipy's ``solve_ivp`` at several speeds and masses, the small-damping limit of the restitution by a first-order
energy-loss integral (scipy's ``quad``), the damped linear oscillator's closed-form restitution
``exp(-pi zeta / sqrt(1 - zeta^2))`` by ``solve_ivp`` of the same ODE, Mindlin's closed-form ratio of tangential to
normal stiffness, and the sphere's mass and inertia as integrals over discs."""
from __future__ import annotations

import math

import pytest
from scipy.integrate import quad, solve_ivp

from omm_magnets import granular, units
from omm_magnets.restitution import restitution_from_damping

A = 3e-3
E, NU = units.NDFEB_YOUNG_MODULUS, units.NDFEB_POISSON_RATIO


def _separated(_, y):
    return y[0]


_separated.terminal = True
_separated.direction = -1


def _hertz_impact_restitution(reduced_mass, k, d, speed):
    """Rebound speed over impact speed of ``m* x'' = -k x^{3/2} - d sqrt(m* k) x^{1/4} x'`` (SI), from contact
    (``x = 0``, ``x' = speed``) to separation, by ``solve_ivp`` (rtol 1e-11)."""
    scale = (reduced_mass * speed**2 / k) ** 0.4                 # the overlap's scale, m
    time = scale / speed

    def rhs(_, y):
        x = max(y[0], 0.0)
        return [y[1], -(k * x**1.5 + d * math.sqrt(reduced_mass * k) * x**0.25 * y[1]) / reduced_mass]
    # start a hair inside contact: x^{1/4} has an infinite derivative at 0
    sol = solve_ivp(rhs, (0.0, 50 * time), [1e-12 * scale, speed], events=_separated, rtol=1e-11,
                    atol=1e-13 * scale)
    return -sol.y_events[0][0][1] / speed


def test_tsuji_damping_gives_the_requested_restitution_at_every_speed_and_mass():
    """LAMMPS's ``coeff_restitution`` damping ``d(e)`` in the SI force law ``eta = d sqrt(m* k) delta^{1/4}``: the
    impact integrated here by ``solve_ivp`` in metres and seconds rebounds with the requested restitution at
    0.05-2 m/s, for a pair (``m* = m/2``, ``k``) and a sphere on the table (``m``, ``k_t``): speed- and
    mass-independence is what makes the Tsuji law a material constant. 1e-8: the integrator's tolerance and the
    start 1e-12 inside contact (measured 1e-9)."""
    mass = 4 / 3 * math.pi * A**3 * units.DEFAULT_DENSITY
    cases = ((mass / 2, granular.pair_hertz_constant(A, E, NU)), (mass, granular.table_hertz_constant(A, E, NU)))
    for e in (0.2, 0.6, 0.95):
        d = granular.damping_from_restitution(e)
        for reduced_mass, k in cases:
            for speed in (0.05, 2.0):
                assert _hertz_impact_restitution(reduced_mass, k, d, speed) == pytest.approx(e, abs=1e-8)


def test_weak_damping_loses_energy_at_the_first_order_rate_of_the_elastic_orbit():
    """Perturbation theory for ``x'' = -x^{3/2} - alpha x^{1/4} x'``: to first order in ``alpha`` the energy
    lost is ``alpha`` times the integral of ``x^{1/4} x'^2`` along the undamped orbit, ``x'^2 = 1 - (4/5) x^{5/2}``,
    i.e. ``Delta = 2 alpha int_0^{x_m} x^{1/4} sqrt(1 - (4/5) x^{5/2}) dx`` with ``x_m = (5/4)^{2/5}`` (scipy's
    ``quad``), and ``e = sqrt(1 - 2 Delta) ~ 1 - Delta``. At ``alpha = 1e-4`` the second-order remainder is
    ``O(alpha)`` relative to ``1 - e`` (measured -7.6e-5, and -7.0e-4 at 1e-3: linear in alpha): 5e-4. Without
    damping the collision conserves energy: ``e = 1`` to 1e-9."""
    x_max = 1.25**0.4
    integral, _ = quad(lambda x: x**0.25 * math.sqrt(max(1 - 0.8 * x**2.5, 0.0)), 0.0, x_max, epsabs=1e-13)
    alpha = 1e-4
    assert (1 - restitution_from_damping(alpha)) / alpha == pytest.approx(2 * integral, rel=5e-4)
    assert restitution_from_damping(0.0) == pytest.approx(1.0, abs=1e-9)


def test_hertz_damping_is_root_five_times_the_linear_oscillators_damping_ratio():
    """A damped linear contact ``x'' + 2 zeta x' + x = 0`` released from ``x = 0`` at unit speed separates after
    half a damped period with the closed-form restitution ``exp(-pi zeta / sqrt(1 - zeta^2))``, i.e.
    ``zeta(e) = -ln e / sqrt(pi^2 + ln^2 e)``; LAMMPS's Hertz coefficient is that ``zeta`` times ``sqrt 5``. Here
    ``solve_ivp`` integrates the linear ODE with ``zeta = d(e) / sqrt 5`` and recovers ``e`` (1e-8: the integrator's
    tolerance), and the closed form agrees with it."""
    for e in (0.1, 0.5, 0.9):
        zeta = granular.damping_from_restitution(e) / math.sqrt(5)
        sol = solve_ivp(lambda _, y: [y[1], -2 * zeta * y[1] - y[0]], (0.0, 20.0), [0.0, 1.0],
                        events=_separated_after_start, rtol=1e-12, atol=1e-14)
        rebound = -sol.y_events[0][0][1]
        assert rebound == pytest.approx(e, abs=1e-8)
        assert math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)) == pytest.approx(e, rel=1e-13)


def _separated_after_start(t, y):
    return y[0] if t > 1e-9 else 1.0


_separated_after_start.terminal = True
_separated_after_start.direction = -1


def test_tangential_to_normal_stiffness_is_mindlins_closed_form():
    """Mindlin (1949): for equal elastic spheres the tangential and normal contact stiffnesses at the same contact
    radius ``a_c`` are ``8 G* a_c`` and ``dF/d delta = 2 E* a_c``, in the ratio ``2 (1 - nu) / (2 - nu)`` whatever
    ``E`` (0.868 for NdFeB's nu = 0.24). The normal stiffness here is the central difference of the package's Hertz
    force ``k delta^{3/2}`` with ``a_c = sqrt(R* delta)`` (truncation 1e-10). 1e-8."""
    for nu in (0.0, 0.24, 0.45):
        k = granular.pair_hertz_constant(A, E, nu)
        delta = 1e-6
        h = 1e-5 * delta
        normal = (k * (delta + h) ** 1.5 - k * (delta - h) ** 1.5) / (2 * h)
        contact_radius = math.sqrt(A / 2 * delta)
        tangential = 8 * granular.effective_shear_modulus(E, nu) * contact_radius
        assert tangential / normal == pytest.approx(2 * (1 - nu) / (2 - nu), rel=1e-8)


def test_sphere_mass_and_inertia_are_the_integrals_over_its_discs():
    """The uniform sphere as a stack of discs of radius ``sqrt(a^2 - z^2)``: mass ``int pi rho (a^2 - z^2) dz``
    and moment of inertia about the axis ``int (pi/2) rho (a^2 - z^2)^2 dz``, by scipy's ``quad`` (1e-12: the
    polynomial integrands are exact under Gauss-Kronrod), against :class:`SphereUnits`."""
    for radius, density in ((3e-3, 7500.0), (1e-2, 2000.0)):
        sphere = units.SphereUnits(radius, 1.0, density)
        mass, _ = quad(lambda z: math.pi * density * (radius**2 - z * z), -radius, radius)
        inertia, _ = quad(lambda z: 0.5 * math.pi * density * (radius**2 - z * z) ** 2, -radius, radius)
        assert sphere.mass == pytest.approx(mass, rel=1e-12)
        assert sphere.moment_of_inertia == pytest.approx(inertia, rel=1e-12)


def test_hertz_constant_conversion_keeps_the_force_of_every_overlap():
    """Dimensional analysis: :func:`hertz_stiffness_to_omm` must give the same physical force in the internal
    units (mm, N) as the SI law in metres, ``k_omm (delta / 1 mm)^{3/2} N = k delta^{3/2}``, so the conversion factor
    is the closed form ``(1e-3)^{3/2}``; the sphere's weight reads back through :func:`acceleration_to_omm` and
    the internal mass unit (g) as the same newtons. 1e-14: rounding."""
    k = units.hertz_stiffness(A)
    for delta in (1e-8, 1e-6, 3e-5):
        internal = units.hertz_stiffness_to_omm(k) * units.length_to_omm(delta) ** 1.5 * units.OMM_FORCE
        assert internal == pytest.approx(k * delta**1.5, rel=1e-14)
    assert units.hertz_stiffness_to_omm(1.0) == pytest.approx(1e-3**1.5, rel=1e-15)
    mass = units.SphereUnits(A, 1.0).mass
    weight_internal = units.mass_to_omm(mass) * units.acceleration_to_omm(9.81)       # g mm/ms^2
    assert weight_internal * units.OMM_FORCE == pytest.approx(mass * 9.81, rel=1e-14)
