r"""The collision itself: a head-on impact of two spheres and of a sphere on the table, run by the package (the
native integrator with the DEM contact, omm_magnets.granular), against the analytic Hertz collision, over three
decades of impact speed (0.01 to 10 m/s).

Elastic (``e = 1``): the contact lasts

.. math:: t_c = 2 \frac{\delta_m}{v} \int_0^1 \frac{dx}{\sqrt{1 - x^{5/2}}}
          = \tfrac45 B(\tfrac25, \tfrac12)\,\Big(\tfrac{15}{16}\Big)^{2/5}
            \Big(\frac{m^{*2}}{R^* E^{*2} v}\Big)^{1/5} = 2.868\ldots \Big(\frac{m^{*2}}{R^* E^{*2} v}\Big)^{1/5},

``delta_m = (15 m* v^2 / (16 E* sqrt(R*)))^{2/5}`` the largest overlap (energy conservation), the textbook's
``2.87``; the spheres leave at the speed they came (``e = 1``).

Damped (``e = 0.5``, the Tsuji damping LAMMPS's ``coeff_restitution`` sets): the overlap obeys
``m* delta'' = -k delta^{3/2} - d sqrt(m* k) delta^{1/4} delta'``; in the scaled variables ``x = delta / delta_*``,
``tau = t v / delta_*`` (``delta_* = (m* v^2/k)^{2/5}``) that is ``x'' = -x^{3/2} - d x^{1/4} x'``, the same
equation at every speed: the restitution is ``e`` at every speed, and the contact lasts ``tau_c(d) delta_*/v``,
with ``tau_c`` from scipy's ``solve_ivp`` here (written in this file, not the package's omm_magnets.restitution).

Reduced mass and radius: ``m* = m/2``, ``R* = a/2`` for two equal spheres, ``m* = m``, ``R* = a`` on the table;
``E* = 3 k / (4 sqrt(R*))`` from the Hertz constant ``k`` the scene uses (omm_magnets.granular).

Tolerances: each run has ``dt = t_c / 400`` (``t_c``: the elastic time at that speed); the contact's start and end
fall between steps and are found by linear interpolation of the gap (error ``O(dt^2)``). Elastic: velocity Verlet
is second order; measured 3.2e-6 on the time and 2e-9 on the rebound speed at every speed (halving dt divides the
time's error by 4), bounded by 1e-4. Damped: the damping force is evaluated from the half-step velocities (as
LAMMPS's fix nve/sphere does), which is first order in ``dt``: measured 7.2e-4 on the time (3.5e-4 at dt/2) and
2e-4 on the restitution at every speed, bounded by 2e-3. A wrong exponent, stiffness or damping coefficient moves
them by 1e-2 or more.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.special import beta

from omm_magnets import granular
from omm_magnets.assembly import SphereAssembly
from omm_magnets.engine import EngineOptions, build_system, create_simulation
from omm_magnets.terms import HertzContact, Table

A = 3e-3
RHO = 7500.0
E = 1e9
NU = 0.24
MASS = 4.0 / 3.0 * math.pi * A**3 * RHO
SPEEDS = (0.01, 0.1, 1.0, 10.0)          # m/s: three decades
STEPS_PER_CONTACT = 400
#: Integration error of a contact resolved by 400 steps (module docstring): elastic, second order (measured 3e-6);
#: damped, first order through the half-step velocities (measured 7e-4).
ELASTIC_TOLERANCE, DAMPED_TOLERANCE = 1e-4, 2e-3
#: The exact constant of t_c (module docstring): 2.868...; the textbook rounds it to 2.87.
HERTZ_TIME_CONSTANT = 0.8 * beta(0.4, 0.5) * (15.0 / 16.0) ** 0.4


def reduced(geometry):
    """``(m*, R*, k)``: reduced mass, kg, reduced radius, m, and the Hertz constant ``k`` (``F = k delta^{3/2}``),
    N/m^1.5, of the scene's contact."""
    if geometry == "sphere":
        return MASS / 2, A / 2, granular.pair_hertz_constant(A, E, NU)
    return MASS, A, granular.table_hertz_constant(A, E, NU)


def hertz_contact_time(geometry, speed):
    """The elastic ``t_c = 2.868 (m*^2 / (R* E*^2 v))^{1/5}``, s."""
    m, r, k = reduced(geometry)
    e_star = 3.0 * k / (4.0 * math.sqrt(r))
    return HERTZ_TIME_CONSTANT * (m**2 / (r * e_star**2 * speed)) ** 0.2


def scaled_collision(damping):
    """``(restitution, tau_c)`` of ``x'' = -x^{3/2} - d x^{1/4} x'``, ``x(0) = 0``, ``x'(0) = 1`` (scipy)."""
    def rhs(_, y):
        x = max(y[0], 0.0)
        return [y[1], -x**1.5 - damping * x**0.25 * y[1]]

    def separated(_, y):
        return y[0]
    separated.terminal, separated.direction = True, -1
    solution = solve_ivp(rhs, (0.0, 20.0), [0.0, 1.0], events=separated, rtol=1e-12, atol=1e-14,
                         first_step=1e-6)
    return -solution.y_events[0][0][1], solution.t_events[0][0]


def collide(geometry, speed, restitution):
    """The package's head-on impact at ``speed``: ``(contact time, s; restitution)`` measured from every step."""
    t_c = hertz_contact_time(geometry, speed)
    dt = t_c / STEPS_PER_CONTACT
    approach = 5 * dt * speed                       # start 5 steps before contact
    if geometry == "sphere":
        positions = [[0.0, 0.0, 0.0], [2 * A + approach, 0.0, 0.0]]
        velocities = [[speed / 2, 0.0, 0.0], [-speed / 2, 0.0, 0.0]]
        terms = [HertzContact(granular.pair_hertz_constant(A, E, NU))]
    else:
        positions, velocities = [[0.0, 0.0, A + approach]], [[0.0, 0.0, -speed]]
        terms = [Table(granular.table_hertz_constant(A, E, NU))]
    n = len(positions)
    terms.append(granular.GranularContact(E, restitution, 0.3, poisson_ratio=NU, table=geometry == "table"))
    assembly = SphereAssembly(np.array(positions), np.tile([0.0, 0.0, 1.0], (n, 1)), A, 1.195, RHO,
                              velocities=np.array(velocities))
    msys = build_system(assembly, terms, EngineOptions(platform="Reference", integrator="native"))
    simulation = create_simulation(msys, dt=dt)
    gaps, normal_speed = [], []
    for step in range(int(1.6 * STEPS_PER_CONTACT)):
        state = msys.read_state(simulation.context)
        if geometry == "sphere":
            gaps.append(state.positions[1, 0] - state.positions[0, 0] - 2 * A)
            normal_speed.append(state.velocities[1, 0] - state.velocities[0, 0])
        else:
            gaps.append(state.positions[0, 2] - A)
            normal_speed.append(state.velocities[0, 2])
        simulation.step(1)
    gaps = np.array(gaps)
    inside = np.flatnonzero(gaps < 0)
    assert inside.size and inside[-1] < len(gaps) - 5, "the contact did not end within the run"
    first, last = inside[0], inside[-1]

    def crossing(k):                                # the zero of the gap between steps k and k + 1 (linear)
        return (k + gaps[k] / (gaps[k] - gaps[k + 1])) * dt
    duration = crossing(last) - crossing(first - 1)
    return duration, normal_speed[-1] / speed


@pytest.mark.parametrize("geometry", ["sphere", "table"])
@pytest.mark.parametrize("speed", SPEEDS)
def test_an_elastic_impact_lasts_the_hertz_time_and_keeps_its_speed(geometry, speed):
    duration, rebound = collide(geometry, speed, 1.0)
    assert duration == pytest.approx(hertz_contact_time(geometry, speed), rel=ELASTIC_TOLERANCE)
    assert rebound == pytest.approx(1.0, rel=ELASTIC_TOLERANCE)


@pytest.mark.parametrize("geometry", ["sphere", "table"])
@pytest.mark.parametrize("speed", SPEEDS)
def test_a_damped_impact_has_the_requested_restitution_at_every_speed(geometry, speed):
    """e = 0.5 from 0.01 to 10 m/s (the damped Hertz law's restitution is independent of the speed), and the
    contact time is the scaled collision's ``tau_c delta_*/v``."""
    restitution, tau = scaled_collision(granular.damping_from_restitution(0.5))
    assert restitution == pytest.approx(0.5, abs=1e-6)       # LAMMPS's coefficient is exact (scipy: 1e-6)
    duration, rebound = collide(geometry, speed, 0.5)
    m, _, k = reduced(geometry)
    delta_star = (m * speed**2 / k) ** 0.4
    assert duration == pytest.approx(tau * delta_star / speed, rel=DAMPED_TOLERANCE)
    assert rebound == pytest.approx(0.5, rel=DAMPED_TOLERANCE)


def test_the_hertz_time_constant_is_the_textbook_one():
    """(4/5) B(2/5, 1/2) (15/16)^{2/5} = 2.868, the 2.87 of t_c = 2.87 (m*^2/(R* E*^2 v))^{1/5}; and it is the
    elastic scaled collision's tau_c in the other scaling (t = tau delta_*/v)."""
    assert HERTZ_TIME_CONSTANT == pytest.approx(2.87, abs=5e-3)
    _, tau = scaled_collision(0.0)
    # tau_c delta_*/v with delta_* = (m* v^2 / k)^{2/5}, k = (4/3) E* sqrt(R*): the constant is tau_c (3/4)^{2/5}
    assert tau * 0.75**0.4 == pytest.approx(HERTZ_TIME_CONSTANT, rel=1e-9)
