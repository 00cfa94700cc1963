"""External fields in the engine (uniform, rotating, tabulated) against closed forms: the energy ``-m . B``, the torque
``m x B``, no force on a centre in a uniform field, the rotating field's right-handed turn, the tabulated field as the
natural cubic spline of its samples (scipy's, an independent implementation), and the torque as minus the angular
derivative of the engine's own field energy (central differences). SI throughout; ``|m| = 4 pi a^3 B_r / (3 mu0)``
with scipy's ``mu_0``."""
from __future__ import annotations

import math

import numpy as np
import openmm
import pytest
from scipy.constants import mu_0
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from omm_magnets import units
from omm_magnets.assembly import SphereAssembly
from omm_magnets.engine import EngineOptions, build_system
from omm_magnets.forces import FIELD_TIME
from omm_magnets.terms import RotatingField, TabulatedField, UniformField

RADIUS, REMANENCE = 3e-3, 1.195
MOMENT = 4 * math.pi * RADIUS**3 * REMANENCE / (3 * mu_0)     # A m^2, the uniformly magnetised sphere's


def spheres(directions, remanences=None, radii=None):
    """Spheres 10 a apart along x (far enough that the tests read the field term alone) with these dipoles."""
    n = len(directions)
    positions = [[10.0 * RADIUS * i, 0, 0] for i in range(n)]
    return SphereAssembly(positions, directions, RADIUS, REMANENCE, remanences=remanences, radii=radii)


def field_context(assembly, term):
    msys = build_system(assembly, [term], EngineOptions(platform="Reference", dipole_engine="custom",
                                                        integrator="custom"))
    context = openmm.Context(msys.system, openmm.VerletIntegrator(1e-9), openmm.Platform.getPlatformByName("Reference"))
    msys.set_state(context)
    return msys, context


def field_state(msys, context, time=None):
    """Field energy (J), forces on the centres (N) and torques ``m x (-dU/dm)`` (N m) at ``time`` (s)."""
    if time is not None:
        context.setParameter(FIELD_TIME, units.time_to_omm(time))
    state = context.getState(getEnergy=True, getForces=True, getPositions=True, groups={msys.force_groups["field"]})
    f = state.getForces(asNumpy=True)._value
    x = state.getPositions(asNumpy=True)._value
    n = msys.n_spheres
    energy = units.energy_from_omm(state.getPotentialEnergy().value_in_unit(openmm.unit.kilojoule_per_mole))
    return energy, f[:n] * units.OMM_FORCE, np.cross(x[n:2 * n], f[n:2 * n]) * units.OMM_ENERGY


def random_directions(seed, n):
    m = np.random.default_rng(seed).normal(size=(n, 3))
    return m / np.linalg.norm(m, axis=1)[:, None]


def test_uniform_field_energy_is_minus_m_dot_b_and_torque_is_m_cross_b_with_no_force():
    """Four dipoles in 25 mT along a skew direction: each carries ``-|m| m^.B`` and ``|m| m^ x B`` (closed forms,
    ``|m|`` from scipy's ``mu_0``), and a uniform field pushes no centre."""
    field = np.array([0.01, -0.02, 0.005])
    directions = random_directions(1, 4)
    msys, context = field_context(spheres(directions), UniformField(tuple(field)))
    energy, forces, torques = field_state(msys, context)
    # rel 1e-12: the engine's double-precision sum; CODATA mu_0 is the one constant both sides use
    assert energy == pytest.approx(-MOMENT * float(np.sum(directions @ field)), rel=1e-12)
    np.testing.assert_allclose(torques, MOMENT * np.cross(directions, field), rtol=1e-12, atol=1e-18)
    assert np.abs(forces).max() == 0.0


def test_each_sphere_feels_the_field_with_its_own_moment():
    """Per-sphere remanence and radius: ``|m_i| = 4 pi a_i^3 B_i / (3 mu0)``; a sphere of half the remanence and one
    of 1.5 times the radius (3.375 times the moment) carry ``|m_i| B sin(angle)`` each; a non-magnetic one none."""
    field = np.array([0.0, 0.0, 0.03])
    directions = np.array([[1.0, 0, 0], [0, 1.0, 0], [1.0, 0, 1.0], [0, 1.0, 0]]) / [[1], [1], [math.sqrt(2)], [1]]
    remanences = [REMANENCE, REMANENCE / 2, REMANENCE, 0.0]
    radii = [RADIUS, RADIUS, 1.5 * RADIUS, RADIUS]
    msys, context = field_context(spheres(directions, remanences, radii), UniformField(tuple(field)))
    energy, _, torques = field_state(msys, context)
    moments = np.array([4 * math.pi * a**3 * b / (3 * mu_0) for a, b in zip(radii, remanences)])
    np.testing.assert_allclose(torques, moments[:, None] * np.cross(directions, field), rtol=1e-12, atol=1e-18)
    assert energy == pytest.approx(-float(np.sum(moments * (directions @ field))), rel=1e-12)
    assert moments[2] / moments[0] == pytest.approx(3.375, rel=1e-15)


def test_rotating_field_turns_right_handed_about_its_axis_at_the_set_frequency():
    """The closed form of the field ``B(t) = B (cos wt e1 + sin wt e2)``, ``e1 x e2 = axis``: a dipole along ``e1``
    has ``U = -|m| B cos wt`` and torque ``|m| B sin(wt) axis`` (``e1 x e2``); one along the axis has no energy at
    any time (``m`` is perpendicular to ``B``) and the largest torque, ``|m| B (cos wt e2 - sin wt e1)``; the
    field's basis is orthonormal and right-handed for a skew axis."""
    axis = np.array([1.0, 2.0, -0.5])
    axis_hat = axis / np.linalg.norm(axis)
    term = RotatingField(amplitude=0.02, frequency=7.0, axis=tuple(axis))
    e1 = np.asarray(term.field) / 0.02
    quarter = term.field_at(1 / 28.0) / 0.02                       # a quarter period later: e2
    np.testing.assert_allclose([e1 @ e1, quarter @ quarter, e1 @ quarter, e1 @ axis_hat], [1, 1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(np.cross(e1, quarter), axis_hat, atol=1e-15)   # right-handed about the axis
    msys, context = field_context(spheres([e1, axis_hat]), term)
    omega = 2 * math.pi * 7.0
    for t in (0.0, 0.013, 0.05, 0.31):
        energy, forces, torques = field_state(msys, context, t)
        assert energy == pytest.approx(-MOMENT * 0.02 * math.cos(omega * t), rel=1e-12, abs=1e-15 * MOMENT * 0.02)
        np.testing.assert_allclose(torques[0], MOMENT * 0.02 * math.sin(omega * t) * axis_hat, rtol=1e-12,
                                   atol=1e-12 * MOMENT * 0.02)
        np.testing.assert_allclose(torques[1], MOMENT * 0.02 * (math.cos(omega * t) * quarter
                                                                - math.sin(omega * t) * e1), rtol=1e-12,
                                   atol=1e-12 * MOMENT * 0.02)
        assert np.abs(forces).max() == 0.0


def test_tabulated_field_is_the_natural_cubic_spline_of_its_samples():
    """A table of 12 irregular samples: between them the engine's field is the natural cubic spline (OpenMM's
    ``Continuous1DFunction``), compared with scipy's ``CubicSpline(bc_type='natural')`` through the same samples,
    read through ``U = -m . B(t)`` of three dipoles along x, y and z."""
    times = np.linspace(0.0, 0.011, 12)
    samples = np.random.default_rng(4).uniform(-0.03, 0.03, (12, 3))
    term = TabulatedField(times=tuple(times), fields=tuple(map(tuple, samples)))
    msys, context = field_context(spheres(np.eye(3)), term)
    spline = CubicSpline(times, samples, bc_type="natural")
    for t in np.linspace(0.0002, 0.0108, 9):
        energy, _, torques = field_state(msys, context, t)
        b = spline(t)
        # rel 1e-10: two float64 spline solvers (OpenMM's tridiagonal and scipy's banded) on the same knots
        assert energy == pytest.approx(-MOMENT * b.sum(), rel=1e-10, abs=1e-12 * MOMENT * 0.03)
        np.testing.assert_allclose(torques, MOMENT * np.cross(np.eye(3), b), rtol=1e-10, atol=1e-12 * MOMENT * 0.03)


def test_a_linear_field_table_is_reproduced_exactly_between_its_samples():
    """A field ramped linearly in time: its natural cubic spline is the straight line itself (zero second
    derivative satisfies the end conditions), so between samples the field is the closed form
    ``B0 + (B1 - B0) t / T`` (to round-off), where a table held piecewise constant would be off by up to half a step."""
    times = np.linspace(0.0, 0.01, 6)
    start, end = np.array([0.02, 0.0, -0.01]), np.array([-0.01, 0.03, 0.02])
    samples = start + np.outer(times / 0.01, end - start)
    term = TabulatedField(times=tuple(times), fields=tuple(map(tuple, samples)))
    msys, context = field_context(spheres(np.eye(3)), term)
    for t in (0.0013, 0.0041, 0.0099):
        energy, _, _ = field_state(msys, context, t)
        assert energy == pytest.approx(-MOMENT * float(np.sum(start + (end - start) * t / 0.01)), rel=1e-12,
                                       abs=1e-13 * MOMENT)


def test_rotating_field_torque_is_minus_the_angular_derivative_of_its_energy():
    """At a time in the turn the engine's torque on each of three dipoles equals ``-dU/d alpha`` of its own field
    energy under a rotation of that dipole (Rodrigues, exact rotation), by central differences with step 1e-6 rad."""
    term = RotatingField(amplitude=0.05, frequency=3.0, axis=(0.3, -1.0, 0.8))
    directions = random_directions(5, 3)
    msys, context = field_context(spheres(directions), term)
    _, _, torques = field_state(msys, context, 0.021)
    positions = context.getState(getPositions=True).getPositions(asNumpy=True)._value
    group = {msys.force_groups["field"]}
    h, n = 1e-6, 3
    numeric = np.zeros((n, 3))
    for i in range(n):
        for c in range(3):
            energies = []
            for angle in (h, -h):
                moved = positions.copy()
                moved[n + i] = Rotation.from_rotvec(angle * np.eye(3)[c]).apply(positions[n + i])
                context.setPositions(moved)
                energies.append(context.getState(getEnergy=True, groups=group).getPotentialEnergy()._value)
            numeric[i, c] = -(energies[0] - energies[1]) / (2 * h) * units.OMM_ENERGY
    # the energy is linear in m, so truncation is h^2/6 |tau| ~ 2e-13; round-off eps |U| / h ~ 1e-10 |tau|
    np.testing.assert_allclose(torques, numeric, rtol=0, atol=1e-8 * np.abs(torques).max())


def _dipoles():
    from omm_magnets.terms import Dipoles
    return Dipoles()


def run_one_sphere(terms, start, steps, dt, every, read=None, integrator="custom"):
    """Step the spheres with the CustomIntegrator (or ``integrator``) on Reference; the first sphere's dipole and
    angular velocity every ``every`` steps (with the times, s), or what ``read(state)`` returns as a pair."""
    from omm_magnets.engine import create_simulation
    msys = build_system(start, terms, EngineOptions(platform="Reference", dipole_engine="custom",
                                                    integrator=integrator))
    simulation = create_simulation(msys, dt=dt)
    times, dipoles, spins = [], [], []
    for k in range(steps // every):
        simulation.step(every)
        state = msys.read_state(simulation.context)
        times.append((k + 1) * every * dt)
        first, second = read(state) if read else (state.directions[0], state.angular_velocities[0])
        dipoles.append(first)
        spins.append(second)
    return np.array(times), np.array(dipoles), np.array(spins)


INERTIA = 0.4 * (4 / 3 * math.pi * RADIUS**3 * 7500.0) * RADIUS**2      # kg m^2, rho = 7500 kg/m^3
SWING_FIELD = 1e6 * INERTIA / MOMENT                                    # T: omega_0 = sqrt(|m| B / I) = 1000 / s


@pytest.fixture(scope="module")
def large_swing():
    """A sphere released at rest with its dipole 150 degrees from a uniform field: 12000 steps of 2 us (2.3
    periods), the dipole and spin every 5 steps."""
    theta0 = math.radians(150)
    start = SphereAssembly([[0, 0, 0]], [[math.cos(theta0), math.sin(theta0), 0]], RADIUS, REMANENCE, 7500.0)
    return theta0, run_one_sphere([UniformField((SWING_FIELD, 0.0, 0.0))], start, 12000, 2e-6, 5)


def test_large_swing_of_a_dipole_in_a_field_has_the_pendulum_period_with_its_elliptic_integral(large_swing):
    """The swing is a pendulum, ``I theta'' = -|m| B sin theta``: the period is ``4 K(sin^2(theta_0/2)) / omega_0``
    with ``omega_0 = sqrt(|m| B / I)`` (the complete elliptic integral from scipy), 1.76 times the small-swing
    period. Zero crossings of the angle (linear interpolation where the angle is straightest) three half periods
    apart."""
    from scipy.special import ellipk
    theta0, (times, dipoles, _) = large_swing
    angle = np.arctan2(dipoles[:, 1], dipoles[:, 0])
    sign = np.flatnonzero(np.sign(angle[1:]) != np.sign(angle[:-1]))
    crossings = [times[i] - angle[i] * (times[i + 1] - times[i]) / (angle[i + 1] - angle[i]) for i in sign]
    period = crossings[2] - crossings[0]
    expected = 4 * ellipk(math.sin(theta0 / 2) ** 2) / 1000.0
    assert expected / (2 * math.pi / 1000.0) == pytest.approx(1.762, abs=1e-3)    # far from the small swing
    # the step's phase error (omega_0 dt)^2 / 24 ~ 2e-7 per unit phase; interpolation error O(dt^3 omega^3)
    assert period == pytest.approx(expected, rel=1e-5)
    assert np.abs(dipoles[:, 2]).max() < 1e-12                       # the swing stays in its plane


def test_large_swing_conserves_its_energy_to_second_order_in_the_step(large_swing):
    """Energy conservation: ``I omega^2 / 2 - |m| m^ . B`` stays at its starting value ``-|m| B cos theta_0``
    (a conservation law of the static field) within the velocity-Verlet splitting's bounded oscillation,
    ``~ (omega_0 dt)^2 |m| B`` (4e-6 here; measured 1.3e-6), read at full steps."""
    theta0, (times, dipoles, spins) = large_swing
    energy = 0.5 * INERTIA * np.einsum("ij,ij->i", spins, spins) - MOMENT * SWING_FIELD * dipoles[:, 0]
    start = -MOMENT * SWING_FIELD * math.cos(theta0)
    scale = MOMENT * SWING_FIELD
    assert np.abs(energy - start).max() < 4 * (1000.0 * 2e-6) ** 2 * scale
    assert np.abs(energy - start).max() > 0                           # the step is not exact: a real bound


@pytest.mark.parametrize("integrator", ["custom", "native"])
def test_dipole_dragged_by_a_rotating_field_lags_by_the_torque_balance_angle(integrator):
    """A sphere with drag (angular velocities decay at rate gamma) in a field turning at ``Omega``: once the start
    has died out it turns with the field, lagging by ``delta``, where the field's torque pays for the drag,
    ``|m| B sin delta = I gamma Omega`` (steady state). ``Omega`` is chosen for ``sin delta = 1/2``."""
    field = SWING_FIELD                                  # |m| B / I = 1e6 / s^2
    gamma = 2000.0
    omega = 0.5 * 1e6 / gamma                          # sin(delta) = I gamma Omega / (|m| B) = 1/2
    from omm_magnets.terms import Drag
    term = RotatingField(amplitude=field, frequency=omega / (2 * math.pi), axis=(0.0, 0.0, 1.0))
    start = SphereAssembly([[0, 0, 0]], [[1.0, 0, 0]], RADIUS, REMANENCE, 7500.0)
    dt = 5e-6
    times, dipoles, spins = run_one_sphere([term, Drag(gamma)], start, 6000, dt, 1000, integrator=integrator)
    # the slow relaxation rate is (|m| B / I) cos(delta) / gamma = 430 / s: after 30 ms the start is e^-13 away
    lag = omega * times[-1] - math.atan2(dipoles[-1, 1], dipoles[-1, 0])
    lag = (lag + math.pi) % (2 * math.pi) - math.pi
    # the splitting's drag-kick balance is off by (gamma dt)^2 / 12 ~ 1e-5 relative (measured 0.4999958); before
    # the drag moved to mid-step (drag after the full drift) it was 0.49751, off by gamma dt / 2 = 5e-3
    assert math.sin(lag) == pytest.approx(0.5, rel=1e-4)
    assert spins[-1, 2] == pytest.approx(omega, rel=1e-4)


def test_work_done_by_a_rotating_field_is_the_change_of_the_spheres_energy():
    """A time-dependent field does work: ``d/dt (I omega^2 / 2 - m . B(t)) = -m . dB/dt`` (the energy balance of a
    Hamiltonian with explicit time dependence). A sphere released in a field turning at 300 rad/s (below its
    libration, so it swings after the field): the change of its energy against the integral of ``-m . dB/dt``
    along its own recorded path (trapezoidal rule, ``O(dt^2)``)."""
    omega = 300.0
    term = RotatingField(amplitude=SWING_FIELD, frequency=omega / (2 * math.pi), axis=(0.0, 0.0, 1.0))
    start = SphereAssembly([[0, 0, 0]], [[1.0, 0, 0]], RADIUS, REMANENCE, 7500.0)
    dt = 2e-6
    times, dipoles, spins = run_one_sphere([term], start, 3000, dt, 1)
    times, dipoles = np.r_[0.0, times], np.vstack([[1.0, 0, 0], dipoles])
    spins = np.vstack([[0.0, 0, 0], spins])
    b = SWING_FIELD * np.stack([np.cos(omega * times), np.sin(omega * times), np.zeros_like(times)], axis=1)
    b_dot = SWING_FIELD * omega * np.stack([-np.sin(omega * times), np.cos(omega * times), np.zeros_like(times)], 1)
    energy = 0.5 * INERTIA * np.einsum("ij,ij->i", spins, spins) - MOMENT * np.einsum("ij,ij->i", dipoles, b)
    work = -MOMENT * np.concatenate([[0.0], np.cumsum(0.5 * dt * (np.einsum("ij,ij->i", dipoles, b_dot)[1:]
                                                                   + np.einsum("ij,ij->i", dipoles, b_dot)[:-1]))])
    scale = MOMENT * SWING_FIELD
    assert np.abs(energy - energy[0]).max() > 0.1 * scale             # the field really pumps energy in and out
    # the step's energy error is bounded by ~ (omega_0 dt)^2 |m| B = 4e-6 and mostly cancels against the rule's
    # O(dt^2) (measured 4.5e-8 of |m| B over 0.18 of |m| B pumped)
    assert np.abs((energy - energy[0]) - work).max() < 1e-6 * scale


def test_dynamics_in_natural_units_are_the_same_for_any_radius_remanence_and_density():
    """Scale invariance, a symmetry of the equations of motion: with lengths in ``a``, time in
    ``a sqrt(mu0 rho) / B_r`` and an external field in units of ``B_r``, three free magnets (and a field of
    0.02 B_r) move identically whatever ``a``, ``B_r`` and ``rho`` are: the engine's SI inputs, its mm/ms/g
    internal units and back must cancel to round-off."""
    from omm_magnets.units import SphereUnits
    positions = np.array([[0.0, 0, 0], [2.6, 0.4, 0], [1.1, 2.7, 0.5]])
    directions = np.array([[1.0, 0, 0], [0.2, 1, 0], [0, 0.3, -1]])
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    finals = []
    for a, b_r, rho in ((3e-3, 1.195, 7500.0), (1e-2, 0.4, 2000.0), (5e-4, 1.4, 9000.0)):
        t0 = SphereUnits(a, b_r, rho).time
        start = SphereAssembly.from_natural(positions, directions, a, b_r, rho)

        def natural(state, a=a, t0=t0):
            return np.r_[state.positions.ravel() / a, state.directions.ravel()], state.angular_velocities.ravel() * t0
        _, places, spins = run_one_sphere([UniformField((0.0, 0.02 * b_r, 0.0)), _dipoles()], start, 400,
                                          0.01 * t0, 400, read=natural)
        finals.append(np.r_[places[-1], spins[-1]])
    motion = np.abs(finals[0][:18] - np.r_[positions.ravel(), directions.ravel()]).max()
    assert motion > 1e-3                                               # they moved and turned
    for other in finals[1:]:
        np.testing.assert_allclose(other, finals[0], rtol=0, atol=1e-13)   # round-off of 400 steps (5e-15)


def test_interacting_cluster_in_a_uniform_field_feels_no_net_force_and_the_field_torque_sum_m_x_b():
    """Five magnets at random (interacting) in 30 mT: the internal dipole forces cancel pairwise and a uniform
    field pushes no centre, so the total force vanishes; internal torques and the moments of internal forces
    cancel (angular momentum), so the total torque about the origin, ``sum (r_i x F_i + tau_i)``, is the field's
    ``sum |m| m^_i x B`` alone (closed form) - all read from the engine with every force group together."""
    from omm_magnets.terms import Dipoles
    natural = np.array([[0.0, 0, 0], [2.3, 0.5, 0.1], [-0.4, 2.4, 0.3], [1.2, -1.0, 2.2], [3.0, 2.5, -1.5]])
    directions = random_directions(22, 5)
    assembly = SphereAssembly.from_natural(natural, directions, RADIUS, REMANENCE)
    field = np.array([0.01, 0.02, -0.02])
    msys = build_system(assembly, [Dipoles(), UniformField(tuple(field))],
                        EngineOptions(platform="Reference", dipole_engine="custom", integrator="custom"))
    context = openmm.Context(msys.system, openmm.VerletIntegrator(1e-9), openmm.Platform.getPlatformByName("Reference"))
    msys.set_state(context)
    state = context.getState(getForces=True, getPositions=True)
    f = state.getForces(asNumpy=True)._value
    x = state.getPositions(asNumpy=True)._value
    forces = f[:5] * units.OMM_FORCE
    torques = np.cross(x[5:10], f[5:10]) * units.OMM_ENERGY
    centres = x[:5] * units.OMM_LENGTH
    scale = np.abs(forces).max()
    assert scale > 1e-3                                               # the magnets do pull on each other
    assert np.abs(forces.sum(axis=0)).max() < 1e-12 * scale           # round-off of the pair sums
    total = np.cross(centres, forces).sum(axis=0) + torques.sum(axis=0)
    field_torque = MOMENT * np.cross(directions, field).sum(axis=0)
    np.testing.assert_allclose(total, field_torque, rtol=0, atol=1e-10 * np.abs(torques).max())


def test_rotating_and_tabulated_fields_turn_each_sphere_with_its_own_moment():
    """Per-sphere moments in the time-dependent fields (their one-particle bonds carry ``|m_i|/|m|``): spheres of
    the reference moment, of half the remanence, of 1.5 times the radius, and a non-magnetic one, in a rotating
    field and in a constant table, each with the torque ``|m_i| m^_i x B(t)`` of its own moment (closed form)."""
    directions = np.array([[0.0, 1, 0], [1.0, 0, 0], [0, 0, 1.0], [0, 1.0, 0]])
    remanences = [REMANENCE, REMANENCE / 2, REMANENCE, 0.0]
    radii = [RADIUS, RADIUS, 1.5 * RADIUS, RADIUS]
    moments = np.array([4 * math.pi * a**3 * b / (3 * mu_0) for a, b in zip(radii, remanences)])
    rotating = RotatingField(amplitude=0.02, frequency=11.0, axis=(0.0, 0.0, 1.0))
    table = TabulatedField(times=(0.0, 0.01), fields=((0.0, 0.01, 0.03), (0.0, 0.01, 0.03)))
    for term, time, field in ((rotating, 0.004, rotating.field_at(0.004)), (table, 0.006, np.array([0, 0.01, 0.03]))):
        msys, context = field_context(spheres(directions, remanences, radii), term)
        energy, _, torques = field_state(msys, context, time)
        np.testing.assert_allclose(torques, moments[:, None] * np.cross(directions, field), rtol=1e-12,
                                   atol=1e-15 * moments.max() * 0.03)
        assert energy == pytest.approx(-float(np.sum(moments * (directions @ field))), rel=1e-12)
