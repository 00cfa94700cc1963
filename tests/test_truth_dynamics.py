r"""Tiny OpenMM runs of one or two magnets whose motion has a closed form the other tests do not use.

* Two free dipoles head to tail on the x axis, released from rest at ``d0``: the torques vanish by symmetry (each
  sits on the other's axis, where its field is along x), so the separation ``r`` obeys the one-dimensional energy law
  ``(mu/2) r'^2 = U(d0) - U(r)`` with ``U = -2 k / r^3``, ``k = mu0 m^2 / 4 pi``, ``mu = M/2`` the reduced mass. The
  time to close from ``d0`` to ``r`` is the quadrature ``t(r) = int_r^d0 dr' / sqrt((4k/mu)(1/r'^3 - 1/d0^3))``; with
  ``r' = d0 - u^2`` the integrand ``2u / sqrt(...)`` is smooth at the start (scipy's ``quad``).
* A dipole in a uniform field ``B`` with the global drag (angular velocity decaying at ``rate``): the small-angle
  libration obeys ``theta'' + rate theta' + w0^2 theta = 0``, ``w0^2 = m B / I``, so it rings at
  ``sqrt(w0^2 - rate^2/4)`` and decays at ``rate/2``.
* A dipole in a uniform field ``B z`` precessing steadily (a "magnetic top"): with ``u`` the dipole and
  ``omega = Omega z + w_par u``, ``u' = omega x u = Omega z x u`` turns ``u`` about z at ``Omega`` and
  ``I omega' = I w_par Omega z x u`` equals the torque ``m u x B = -m B z x u`` when ``w_par = -m B / (I Omega)``: for
  any tilt and any ``Omega``, the closed form of a steady precession. The spin about the dipole's own axis, ``omega.u``,
  is conserved in any motion (the torque is normal to ``u`` and ``omega.(omega x u) = 0``).
* With no spin along ``u`` (``omega = u x u'``) the dipole in ``B z`` is a spherical pendulum of ``I = m l^2`` and
  ``g/l = m B / I``: a small elliptical swing of semi-axes ``alpha, beta`` precesses at ``(3/8) alpha beta w0`` in
  the sense of the motion (Landau and Lifshitz, Mechanics, section 32, problem 1: the closed form of the spherical
  pendulum's apsidal precession).
* A dipole librating in a field raised slowly from ``B0`` to ``B1``: the action ``E / omega`` of a harmonic
  oscillator is an adiabatic invariant, and with ``E = I omega^2 theta^2 / 2``, ``omega ~ sqrt(B)``, the amplitude
  goes as ``B^{-1/4}``: it falls by ``(B1/B0)^{-1/4}`` (closed form; the ramp's non-adiabatic part is exponentially
  small for a ramp as smooth as ``sin^2`` over many periods).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from omm_magnets.analysis.ring_frequency import fit_frequency
from omm_magnets.assembly import SphereAssembly
from omm_magnets.engine import EngineOptions, build_system, create_simulation
from omm_magnets.terms import Dipoles, Drag, TabulatedField, UniformField

A, REMANENCE = 3e-3, 1.2


def closing_time(r, d0, k, reduced_mass):
    """``t(r)`` of the module docstring, s (scipy's quad of the smooth substituted integrand)."""
    def integrand(u):
        s = d0 - u * u
        return 2 * u / math.sqrt(4 * k / reduced_mass * (1 / s**3 - 1 / d0**3))
    return integrate.quad(integrand, 0.0, math.sqrt(d0 - r), epsabs=0.0, epsrel=1e-12)[0]


def test_two_dipoles_head_to_tail_close_in_the_time_of_their_energy_integral():
    """Released from rest 2a apart (centres at 4a), the pair reaches 2.2a (before touching: no contact term) at
    the quadrature's time: the simulated separation at that time is 2.2a to 5e-7 (velocity Verlet's second-order
    error with 4000 steps over the fall: measured 7.5e-8, and 1.9e-8 at half the step), the centre of mass stays put
    (momentum conservation: round-off) and the dipoles stay on the axis (no torque by symmetry)."""
    d0, target = 4 * A, 2.2 * A
    assembly = SphereAssembly(np.array([[-d0 / 2, 0, 0], [d0 / 2, 0, 0]]), np.array([[1.0, 0, 0], [1.0, 0, 0]]), A,
                              REMANENCE)
    msys = build_system(assembly, [Dipoles()], EngineOptions(platform="Reference"))
    sphere = msys.units
    k = sphere.dipole_moment**2 * 1e-7                               # mu0 / 4 pi = 1e-7 (SI), exact enough
    duration = closing_time(target, d0, k, sphere.mass / 2)
    steps = 4000
    simulation = create_simulation(msys, dt=duration / steps)
    simulation.step(steps)
    state = msys.read_state(simulation.context)
    separation = state.positions[1, 0] - state.positions[0, 0]
    assert separation == pytest.approx(target, rel=5e-7)
    assert np.abs(state.positions.mean(axis=0)).max() < 1e-15
    np.testing.assert_allclose(state.directions, [[1, 0, 0], [1, 0, 0]], atol=1e-12)
    assert np.abs(state.positions[:, 1:]).max() < 1e-15


def libration_angles(terms, theta0, dt, steps, every):
    """Angles (rad) of one dipole started at rest ``theta0`` from x in the xy plane, sampled every ``every`` steps."""
    assembly = SphereAssembly(np.zeros((1, 3)), np.array([[math.cos(theta0), math.sin(theta0), 0.0]]), A, REMANENCE)
    msys = build_system(assembly, [Dipoles(), *terms], EngineOptions(platform="Reference"))
    simulation = create_simulation(msys, dt=dt)
    angles, spins = [], []
    for _ in range(steps // every):
        simulation.step(every)
        state = msys.read_state(simulation.context)
        angles.append(math.atan2(state.directions[0, 1], state.directions[0, 0]))
        spins.append(state.angular_velocities[0, 2])
    return msys.units, np.array(angles), np.array(spins)


def test_a_dragged_dipole_in_a_field_rings_at_the_damped_frequency_and_decays_at_half_the_drag_rate():
    """The closed form of the damped libration (module docstring): B = 0.01 T, drag 40 /s against ``w0`` ~ 595
    rad/s; the angle's fit gives ``sqrt(w_dt^2 - rate^2/4)`` to 1e-5, with ``w_dt = (2/dt) asin(w0 dt / 2)`` the
    frequency velocity Verlet gives a harmonic oscillator (1.8e-5 above ``w0`` at 300 steps a period: the closed
    form of test_truth_integrators), the pendulum's ``theta0^2/16`` = 6e-6 at 0.01 rad and the drag's splitting,
    ``(rate dt)^2`` = 2e-6, left inside the tolerance (measured 2e-6 below); and the decay ``rate/2`` to 1e-5 (the
    splitting's 2e-6 again; measured 2e-8)."""
    field, rate = 0.01, 40.0
    assembly = SphereAssembly(np.zeros((1, 3)), np.array([[1.0, 0, 0]]), A, REMANENCE)
    units = assembly.units
    w0 = math.sqrt(units.dipole_moment * field / units.moment_of_inertia)
    period = 2 * math.pi / w0
    dt = period / 300
    _, angles, _ = libration_angles([UniformField((field, 0, 0)), Drag(rate)], 0.01, dt, 2400, 4)
    t = dt * 4 * np.arange(1, len(angles) + 1)
    fit = fit_frequency(t, angles)
    w_dt = 2 / dt * math.asin(w0 * dt / 2)
    assert fit.omega == pytest.approx(math.sqrt(w_dt**2 - rate**2 / 4), rel=1e-5)
    assert fit.decay_rate == pytest.approx(rate / 2, rel=1e-5)


def test_the_libration_amplitude_of_a_slowly_strengthened_field_falls_as_its_quarter_power():
    """The adiabatic invariant's closed form (module docstring): the field is raised from 0.01 T to 0.04 T along
    ``B0 (1 + 3 sin^2(pi t / 2T))`` over ``T`` = 40 periods (a tabulated field, 400 samples), then held; the
    amplitude ``sqrt(theta^2 + (theta'/w1)^2)`` of the held libration must be ``4^{-1/4} theta0`` to 1e-3 (the
    pendulum's correction of the invariant, ``~theta0^2/16`` = 1.6e-4: measured 1.4e-4 below; a ramp of 10 periods
    leaves 3.7e-4), and steady to 2e-3 over the held periods (the pendulum's ripple of that harmonic estimate:
    measured 5.2e-4)."""
    b0, b1, theta0 = 0.01, 0.04, 0.05
    assembly = SphereAssembly(np.zeros((1, 3)), np.array([[1.0, 0, 0]]), A, REMANENCE)
    units = assembly.units
    w0 = math.sqrt(units.dipole_moment * b0 / units.moment_of_inertia)
    w1 = math.sqrt(units.dipole_moment * b1 / units.moment_of_inertia)
    ramp = 40 * 2 * math.pi / w0
    hold = 5 * 2 * math.pi / w1
    times = np.linspace(0.0, ramp + hold + 1e-3, 400)
    strength = np.where(times < ramp, b0 * (1 + 3 * np.sin(np.pi * times / (2 * ramp)) ** 2), b1)
    table = TabulatedField(times=tuple(times), fields=tuple((b, 0.0, 0.0) for b in strength))
    dt = 2 * math.pi / w1 / 100
    steps = int((ramp + hold) / dt)
    _, angles, spins = libration_angles([table], theta0, dt, steps, 10)
    held = slice(-int(hold / dt / 10), None)
    amplitude = np.sqrt(angles[held] ** 2 + (spins[held] / w1) ** 2)
    assert amplitude.mean() == pytest.approx(theta0 * (b1 / b0) ** -0.25, rel=1e-3)
    assert np.ptp(amplitude) < 2e-3 * amplitude.mean()


def numpy_dipole_energy(positions, moments):
    """``sum_{i<j} (mu0/4pi) (m_i.m_j - 3 (m_i.r)(m_j.r)/r^2) / r^3``, J (the exact pair sum, written here)."""
    total = 0.0
    for i in range(len(positions)):
        for j in range(i + 1, len(positions)):
            r = positions[j] - positions[i]
            d = np.linalg.norm(r)
            total += 1e-7 * (moments[i] @ moments[j] - 3 * (moments[i] @ r) * (moments[j] @ r) / d**2) / d**3
    return total


def test_the_energies_stored_in_a_trajectory_are_the_exact_sums_of_its_stored_frames(tmp_path):
    """Three magnets in a uniform field written by the trajectory reporter: from each stored frame alone the test
    recomputes the dipole energy (the exact pair sum in numpy, written here), the field's ``-sum m.B``, and the
    kinetic energies ``sum M v^2 / 2`` and ``sum I w^2 / 2`` with ``I = 2 M a^2 / 5``; each must be the energy the
    file stores for that frame (1e-10: the frames' positions are stored in float64; the engine sums in OpenMM's
    units, a conversion's round-off), and the total their sum."""
    from omm_magnets.reporters import HDF5Reporter
    from omm_magnets.trajectory import load_trajectory
    field = np.array([0.0, 0.004, 0.002])
    assembly = SphereAssembly(np.array([[0, 0, 0], [2.5 * A, 0.4 * A, 0], [0.3 * A, 2.6 * A, 0.5 * A]]),
                              np.array([[1.0, 0, 0], [0, 1.0, 0], [0.6, 0, 0.8]]), A, REMANENCE,
                              velocities=np.array([[0.01, 0, 0], [0, -0.02, 0.005], [0, 0, 0]]),
                              angular_velocities=np.array([[0, 0, 5.0], [1.0, 2.0, 0], [0, -3.0, 0]]))
    msys = build_system(assembly, [Dipoles(), UniformField(tuple(field))], EngineOptions(platform="Reference"))
    simulation = create_simulation(msys, dt=2e-6)
    path = tmp_path / "three.h5"
    with HDF5Reporter(path, 50, magnet_system=msys) as reporter:
        simulation.reporters.append(reporter)
        simulation.step(200)
    trajectory = load_trajectory(path)
    sphere = trajectory.units
    m = sphere.dipole_moment
    assert trajectory.n_frames == 4
    for f in range(trajectory.n_frames):
        x, u = trajectory.positions[f], trajectory.directions[f]
        dipole = numpy_dipole_energy(x, m * u)
        kinetic_t = 0.5 * sphere.mass * np.sum(trajectory.velocities[f] ** 2)
        kinetic_r = 0.5 * 0.4 * sphere.mass * A**2 * np.sum(trajectory.angular_velocities[f] ** 2)
        energies = {name: values[f] for name, values in trajectory.energies.items()}
        assert energies["dipole"] == pytest.approx(dipole, rel=1e-10)
        assert energies["field"] == pytest.approx(-m * np.sum(u @ field), rel=1e-10)
        assert energies["kinetic_translational"] == pytest.approx(kinetic_t, rel=1e-10)
        assert energies["kinetic_rotational"] == pytest.approx(kinetic_r, rel=1e-10)
        assert energies["total"] == pytest.approx(dipole - m * np.sum(u @ field) + kinetic_t + kinetic_r, rel=1e-10)


def precessing_dipole(tilt, precession, field, spin_extra=0.0, steps=3000, periods=3):
    """Run a dipole in ``B z`` from the steady-precession state of the module docstring (``spin_extra`` added along
    ``u``): the closed-form ``u0`` and the directions and angular velocities sampled every 10 steps."""
    u0 = np.array([math.sin(tilt), 0.0, math.cos(tilt)])
    assembly = SphereAssembly(np.zeros((1, 3)), u0[None], A, REMANENCE)
    units = assembly.units
    w_par = -units.dipole_moment * field / (units.moment_of_inertia * precession) + spin_extra
    omega = precession * np.array([0.0, 0.0, 1.0]) + w_par * u0
    assembly = SphereAssembly(np.zeros((1, 3)), u0[None], A, REMANENCE, angular_velocities=omega[None])
    msys = build_system(assembly, [Dipoles(), UniformField((0.0, 0.0, field))], EngineOptions(platform="Reference"))
    dt = periods * 2 * math.pi / abs(precession) / steps
    simulation = create_simulation(msys, dt=dt)
    directions, spins = [], []
    for _ in range(steps // 10):
        simulation.step(10)
        state = msys.read_state(simulation.context)
        directions.append(state.directions[0])
        spins.append(state.angular_velocities[0])
    return u0, dt * 10 * np.arange(1, steps // 10 + 1), np.array(directions), np.array(spins)


@pytest.mark.parametrize("tilt, factor", [(0.6, 2.0), (2.2, -0.7)])
def test_a_dipole_started_as_a_magnetic_top_precesses_steadily_at_the_closed_form_rate(tilt, factor):
    """The steady precession of the module docstring, at ``Omega = 2 w0`` and ``-0.7 w0`` (``w0^2 = m B / I``), tilted
    0.6 and 2.2 rad from the field: after three turns the dipole is ``u0`` turned about z by ``Omega t`` at every
    sample, to 1e-4 (velocity Verlet's phase error ``(Omega dt)^2 / 24`` per radian, 1000 steps a turn: 3e-6 rad a
    turn; the kick-drift splitting's own ``(w dt)^2`` of the fast spin ``w_par``, up to 1.4 w0 at the slower turn:
    measured 1.6e-6 and 6.6e-5) and its tilt constant."""
    field = 0.01
    units = SphereAssembly(np.zeros((1, 3)), np.array([[1.0, 0, 0]]), A, REMANENCE).units
    w0 = math.sqrt(units.dipole_moment * field / units.moment_of_inertia)
    u0, t, directions, _ = precessing_dipole(tilt, factor * w0, field)
    phase = factor * w0 * t
    expected = np.column_stack([u0[0] * np.cos(phase), u0[0] * np.sin(phase), np.full_like(t, u0[2])])
    np.testing.assert_allclose(directions, expected, atol=1e-4)


def test_the_spin_about_the_dipole_axis_is_conserved_in_any_motion_in_a_field():
    """A dipole started off the steady precession (an extra spin 3 w0 along ``u``, so it nutates): the conservation
    law of the module docstring, ``omega . u`` constant, to 1e-12 of ``|omega|`` (the rotation of ``u`` in the drift is
    exact, the kick normal to ``u``: what is left is round-off, measured 4e-15), and the field's share of the
    angular momentum, ``omega_z`` (the torque ``m u x B`` has no z part), conserved alike."""
    field = 0.01
    units = SphereAssembly(np.zeros((1, 3)), np.array([[1.0, 0, 0]]), A, REMANENCE).units
    w0 = math.sqrt(units.dipole_moment * field / units.moment_of_inertia)
    u0, _, directions, spins = precessing_dipole(0.9, 1.3 * w0, field, spin_extra=3 * w0, steps=2000)
    along = np.einsum("fi,fi->f", directions, spins)
    scale = np.linalg.norm(spins, axis=1).max()
    assert np.ptp(along) < 1e-12 * scale
    assert np.ptp(spins[:, 2]) < 1e-12 * scale
    assert np.ptp(directions[:, 2]) > 1e-3                      # it does nutate: the test exercises a real motion


def test_two_antiparallel_dipoles_side_by_side_close_in_the_time_of_their_energy_integral():
    """Side by side, antiparallel (dipoles along +-z, centres on x): the pair energy is ``k (m1.m2) / r^3 = -k/r^3``,
    half the head-to-tail constant, and each dipole sits where the other's field ``-m/r^3`` is along itself, so no
    torque (symmetry); the quadrature of the module docstring with ``k`` for ``2k``: the separation at that time is
    2.2a to 5e-7 (velocity Verlet's second-order error, 4000 steps: the same step count per fall as head to tail),
    the dipoles stay put."""
    d0, target = 4 * A, 2.2 * A
    assembly = SphereAssembly(np.array([[-d0 / 2, 0, 0], [d0 / 2, 0, 0]]), np.array([[0, 0, 1.0], [0, 0, -1.0]]), A,
                              REMANENCE)
    msys = build_system(assembly, [Dipoles()], EngineOptions(platform="Reference"))
    sphere = msys.units
    duration = closing_time(target, d0, 0.5 * sphere.dipole_moment**2 * 1e-7, sphere.mass / 2)
    simulation = create_simulation(msys, dt=duration / 4000)
    simulation.step(4000)
    state = msys.read_state(simulation.context)
    assert state.positions[1, 0] - state.positions[0, 0] == pytest.approx(target, rel=5e-7)
    np.testing.assert_allclose(state.directions, [[0, 0, 1], [0, 0, -1]], atol=1e-12)


def test_the_contact_energy_stored_in_a_trajectory_is_the_hertz_integral_of_its_stored_overlaps(tmp_path):
    """Two spheres meeting at 0.04 m/s (Hertz contact ``F = k delta^{3/2}``, no dipoles): from each stored
    frame the test recomputes the contact energy, the integral ``int_0^delta k s^{3/2} ds = (2/5) k delta^{5/2}`` of the
    overlap ``delta = 2a - r`` read from the stored centres (closed form), and the kinetic energy; each must be what
    the file stores (1e-9: the overlap, 1e-4 of the centre distance, is read from float64 centres: 1e-12 relative,
    raised to the 5/2 power), and the total energy (the contact conserves it; velocity Verlet's second-order error
    with some 500 steps through the contact of ~50 us) is kept to 5e-5 (measured: the contact energy to 5e-12, the
    total to 9e-6)."""
    from omm_magnets.reporters import HDF5Reporter
    from omm_magnets.terms import HertzContact
    from omm_magnets.trajectory import load_trajectory
    stiffness = 2e9
    assembly = SphereAssembly(np.array([[0, 0, 0], [2 * A, 0, 0]]), np.array([[0, 0, 1.0], [0, 0, 1.0]]), A,
                              REMANENCE, velocities=np.array([[0.02, 0, 0], [-0.02, 0, 0]]))
    msys = build_system(assembly, [HertzContact(stiffness)], EngineOptions(platform="Reference"))
    simulation = create_simulation(msys, dt=1e-7)
    path = tmp_path / "contact.h5"
    with HDF5Reporter(path, 30, magnet_system=msys) as reporter:
        simulation.reporters.append(reporter)
        simulation.step(300)
    trajectory = load_trajectory(path)
    overlaps = 2 * A - np.linalg.norm(trajectory.positions[:, 1] - trajectory.positions[:, 0], axis=1)
    assert overlaps.min() > 0                                            # the frames are inside the contact
    contact = 0.4 * stiffness * overlaps**2.5
    kinetic = 0.5 * trajectory.units.mass * np.sum(trajectory.velocities**2, axis=(1, 2))
    np.testing.assert_allclose(trajectory.energies["contact"], contact, rtol=1e-9)
    np.testing.assert_allclose(trajectory.energies["kinetic_translational"], kinetic, rtol=1e-10)
    total = contact + kinetic
    assert np.ptp(total) < 5e-5 * total.max()


def test_the_elliptic_swing_of_a_dipole_in_a_field_precesses_at_the_spherical_pendulums_rate():
    """The spherical pendulum's closed form (module docstring): the dipole tilted 0.2 rad along x and set swinging
    across at ``0.1 w0`` (an ellipse of semi-axes 0.2 and 0.1); the major axis of the swing, from the second moments
    of ``(u_x, u_y)`` over each period, turns at ``(3/8) alpha beta w0`` to 2 % (the next order is relative
    ``alpha^2``: measured 0.53 % off, and 0.13 % at half the amplitudes; the orientation of each window is exact for a
    closed ellipse, 200 steps a period)."""
    field, alpha, beta = 0.01, 0.2, 0.1
    u0 = np.array([math.sin(alpha), 0.0, math.cos(alpha)])
    units = SphereAssembly(np.zeros((1, 3)), u0[None], A, REMANENCE).units
    w0 = math.sqrt(units.dipole_moment * field / units.moment_of_inertia)
    spin = beta * w0 * np.array([-math.cos(alpha), 0.0, math.sin(alpha)])            # u0 x (beta w0 y)
    assembly = SphereAssembly(np.zeros((1, 3)), u0[None], A, REMANENCE, angular_velocities=spin[None])
    msys = build_system(assembly, [Dipoles(), UniformField((0.0, 0.0, field))], EngineOptions(platform="Reference"))
    period, per_period, periods = 2 * math.pi / w0, 200, 12
    simulation = create_simulation(msys, dt=period / per_period)
    swing = []
    for _ in range(periods * per_period // 2):
        simulation.step(2)
        swing.append(msys.read_state(simulation.context).directions[0, :2])
    swing = np.array(swing).reshape(periods, per_period // 2, 2)         # one window a period (the ellipse twice)
    x, y = swing[..., 0], swing[..., 1]
    orientation = 0.5 * np.unwrap(np.arctan2(2 * np.mean(x * y, axis=1), np.mean(x * x - y * y, axis=1)))
    rate = np.polyfit(period * np.arange(periods), orientation, 1)[0]
    assert rate == pytest.approx(3 / 8 * alpha * beta * w0, rel=0.02)


def test_a_head_to_tail_pair_in_hertz_contact_vibrates_at_its_linearised_frequency():
    """Two dipoles head to tail held by their attraction ``6K/r^4`` (``K = mu0 m^2 / 4 pi``) against the Hertz contact
    ``k delta^{3/2}``: the rest overlap solves ``k delta0^{3/2} = 6K/(2a - delta0)^4`` (scipy's brentq), and the
    relative coordinate vibrates at ``w^2 = (1.5 k delta0^{1/2} - 24K/(2a - delta0)^5) / (M/2)`` (the closed form of
    the linearised balance; no torque by symmetry). Raised by 1e-3 of the overlap (the Hertz law's anharmonic shift is
    second order in that: 4e-6 at 1e-2 of the overlap, so 4e-8 here), stepped at 100 steps a period, the frequency
    fitted to the overlap's relative change is velocity Verlet's ``(2/dt) asin(w dt/2)`` to 1e-6 (measured 2e-8 at
    100 and at 200 steps a period). The fit is given the overlap's relative change, not the separation itself: a
    cosine 2e-7 of its offset is beyond curve_fit's relative tolerances (the separation's fit is off by 6e-5)."""
    from scipy.optimize import brentq
    from omm_magnets.terms import HertzContact, default_pair_stiffness
    stiffness = default_pair_stiffness(A)
    units = SphereAssembly(np.zeros((1, 3)), np.array([[1.0, 0, 0]]), A, REMANENCE).units
    k_dip = units.dipole_moment**2 * 1e-7
    rest = brentq(lambda d: stiffness * d**1.5 - 6 * k_dip / (2 * A - d) ** 4, 0.0, 0.1 * A, xtol=1e-22, rtol=1e-15)
    omega = math.sqrt((1.5 * stiffness * math.sqrt(rest) - 24 * k_dip / (2 * A - rest) ** 5) / (units.mass / 2))
    separation0 = 2 * A - rest * (1 - 1e-3)
    assembly = SphereAssembly(np.array([[-separation0 / 2, 0, 0], [separation0 / 2, 0, 0]]),
                              np.array([[1.0, 0, 0], [1.0, 0, 0]]), A, REMANENCE, allowed_overlap=2 * rest)
    msys = build_system(assembly, [Dipoles(), HertzContact(stiffness)], EngineOptions(platform="Reference"))
    dt = 2 * math.pi / omega / 100
    simulation = create_simulation(msys, dt=dt)
    separations = []
    for _ in range(1000):
        simulation.step(2)
        positions = msys.read_state(simulation.context).positions
        separations.append(positions[1, 0] - positions[0, 0])
    overlap_change = (2 * A - np.array(separations)) / rest - 1
    fit = fit_frequency(2 * dt * np.arange(1, 1001), overlap_change)
    assert fit.omega == pytest.approx(2 / dt * math.asin(omega * dt / 2), rel=1e-6)
