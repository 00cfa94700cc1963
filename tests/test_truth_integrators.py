r"""The rigid-dipole integrators (the native step and the CustomIntegrator) against what any correct integrator of
these equations must do, whatever its code:

* converge at second order onto the solution of the same equations of motion integrated by scipy's ``solve_ivp``
  (written here: ``m dv/dt = F``, ``dm_hat/dt = omega x m_hat``, ``I domega/dt = m_hat x B``, the forces and fields
  from the exact numpy pair sums of omm_magnets.dipolar);
* be time reversible: velocity Verlet with the exact rotation is a symmetric splitting, so stepping ``N`` steps,
  reversing every velocity and angular velocity and stepping ``N`` more returns to the start to round-off;
* be covariant under the symmetries of the laws: a rotation of the whole scene (about z for a scene on the table),
  and a Galilean boost (the DEM contact reads relative velocities only);
* conserve energy to O(dt^2) through a Hertz impact (the error divided by 4 when dt is halved);
* integrate the drag and gravity to the closed-form approach to the terminal velocity ``g / rate``;
* keep a planar scene planar: the lock of ``PlanarMotion`` removes nothing but round-off, by the mirror symmetry
  ``z -> -z`` of a planar start.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from omm_magnets import dipolar, granular, units
from omm_magnets.assembly import SphereAssembly
from omm_magnets.engine import EngineOptions, build_system, create_simulation
from omm_magnets.terms import Dipoles, Drag, Gravity, HertzContact, PlanarMotion, Table, TableFriction

A, B, RHO, E, NU = 3e-3, 1.195, 7500.0, 1e9, 0.24
MASS = 4.0 / 3.0 * math.pi * A**3 * RHO
INERTIA = 0.4 * MASS * A**2
MOMENT = B * 4.0 / 3.0 * math.pi * A**3 / units.MU0          # |m| = B_r V / mu0, A m^2
PREFACTOR = units.MU0 * MOMENT**2 / (4 * math.pi)             # J m^3
INTEGRATORS = ["native", "custom"]


def run(assembly, terms, dt, steps, integrator="native", energies=False):
    """The state after ``steps`` steps of ``dt`` (s) on the Reference platform (and its energies, J)."""
    msys = build_system(assembly, terms, EngineOptions(platform="Reference", integrator=integrator))
    simulation = create_simulation(msys, dt=dt)
    simulation.step(steps)
    state = msys.read_state(simulation.context)
    return (state, msys.energies(simulation.context)) if energies else state


def magnets(seed=1, spacing=3.2):
    """Three magnets on a triangle of side ``spacing`` a (apart: no contact within the runs), random moments and
    spins, small velocities."""
    rng = np.random.default_rng(seed)
    centres = spacing * A * np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, math.sqrt(3) / 2, 0.2]])
    directions = rng.normal(size=(3, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    return SphereAssembly(centres, directions, A, B, RHO, velocities=rng.normal(0.0, 0.02, (3, 3)),
                          angular_velocities=rng.normal(0.0, 30.0, (3, 3)))


def equations_of_motion(_, y):
    """The rigid dipolar spheres' ODE, state ``(x, v, m_hat, omega)`` flattened, SI."""
    x, v, m, w = y.reshape(4, -1, 3)
    force = dipolar.dipole_forces(x, m, PREFACTOR)
    torque = dipolar.dipole_torques(x, m, PREFACTOR)
    return np.concatenate([v, force / MASS, np.cross(w, m), torque / INERTIA]).ravel()


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_three_magnets_converge_at_second_order_onto_scipys_solution(integrator):
    """Three free magnets for 1.2 ms (the moments turn by up to 0.6 rad, the centres move by 0.2 a and stay 2.98 a
    apart or more): the state after 300 steps and after 600 half steps against solve_ivp (DOP853, rtol 1e-12: its
    error far below the integrator's); the error must fall by 4 (3.5 to 4.5: second order, the next term
    O(dt^3); measured 4.0) and be below 1e-5 of each quantity's change at the coarse step (measured 3e-6)."""
    assembly = magnets()
    y0 = np.concatenate([assembly.positions, assembly.velocities, assembly.directions,
                         assembly.angular_velocities]).ravel()
    duration = 1.2e-3
    exact = solve_ivp(equations_of_motion, (0.0, duration), y0, method="DOP853", rtol=1e-12, atol=1e-15).y[:, -1]
    x, v, m, w = exact.reshape(4, -1, 3)
    assert np.abs(m - assembly.directions).max() > 0.3                # the dipoles turned
    errors = []
    for steps in (300, 600):
        state = run(assembly, [Dipoles()], duration / steps, steps, integrator)
        errors.append([np.abs(state.positions - x).max() / np.abs(x - assembly.positions).max(),
                       np.abs(state.velocities - v).max() / np.abs(v - assembly.velocities).max(),
                       np.abs(state.directions - m).max() / np.abs(m - assembly.directions).max(),
                       np.abs(state.angular_velocities - w).max() / np.abs(w - assembly.angular_velocities).max()])
    coarse, fine = np.array(errors)
    assert np.all(coarse < 1e-5), coarse
    assert np.all((3.5 < coarse / fine) & (coarse / fine < 4.5)), coarse / fine


def cluster(seed=3):
    """Four magnets with the DEM contact's Hertz term, touching or nearly: contacts close and slide."""
    rng = np.random.default_rng(seed)
    centres = np.array([[0, 0, 0], [2.01, 0, 0], [1.0, 1.76, 0.1], [0.9, -1.8, 0.3]]) * A
    directions = rng.normal(size=(4, 3))
    velocities = -0.05 * (centres - centres.mean(axis=0)) / A + rng.normal(0.0, 0.01, (4, 3))
    return SphereAssembly(centres, directions / np.linalg.norm(directions, axis=1)[:, None], A, B, RHO,
                          velocities=velocities, angular_velocities=rng.normal(0.0, 20.0, (4, 3)),
                          allowed_overlap=0.01 * A)


def contact_terms(friction=True, table=False, gravity=False):
    terms = [Dipoles(), HertzContact(granular.pair_hertz_constant(A, E, NU))]
    if table:
        terms.append(Table(granular.table_hertz_constant(A, E, NU)))
    if gravity:
        terms.append(Gravity(9.81))
    if friction:
        terms.append(granular.GranularContact(E, 0.5, 0.3, poisson_ratio=NU, table=table))
    return terms


@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("scene", ["free", "table"])
def test_the_conservative_step_is_time_reversible(integrator, scene):
    """Dipoles and Hertz contacts (conservative: no friction), in free space and dropped on the table under
    gravity: 400 steps forward, every velocity and angular velocity reversed, 400 more: back at the start with the
    velocities reversed. Symmetry of the splitting (kick, drift with the exact rotation, kick); to 1e-9 of the
    motion's scale (round-off of 800 steps grown by the contacts' sensitivity; an asymmetric step, such as a
    first-order rotation, is not reversible)."""
    assembly = cluster()
    terms = contact_terms(friction=False, table=scene == "table", gravity=scene == "table")
    if scene == "table":
        assembly = assembly.with_state(assembly.positions + [0.0, 0.0, A + 1e-6 - assembly.positions[:, 2].min()],
                                       assembly.directions, assembly.velocities - [0.0, 0.0, 0.05],
                                       assembly.angular_velocities)
    dt = 1e-6
    forward = run(assembly, terms, dt, 400, integrator)
    reversed_start = forward.with_state(forward.positions, forward.directions, -forward.velocities,
                                        -forward.angular_velocities)
    back = run(reversed_start, terms, dt, 400, integrator)
    moved = np.abs(forward.positions - assembly.positions).max()
    turned = np.abs(forward.directions - assembly.directions).max()
    assert moved > 1e-6 and turned > 1e-3                                       # it went somewhere
    assert np.abs(back.positions - assembly.positions).max() < 1e-9 * moved
    assert np.abs(back.directions - assembly.directions).max() < 1e-9 * turned
    assert np.abs(back.velocities + assembly.velocities).max() < 1e-9 * np.abs(assembly.velocities).max()
    assert np.abs(back.angular_velocities + assembly.angular_velocities).max() < \
        1e-9 * np.abs(assembly.angular_velocities).max()


def turned(assembly, rotation, shift=np.zeros(3)):
    """The assembly turned by ``rotation`` (a matrix) about the origin and shifted: centres, moments (axial
    vectors turn as vectors under a proper rotation), velocities and spins."""
    return assembly.with_state(assembly.positions @ rotation.T + shift, assembly.directions @ rotation.T,
                               assembly.velocities @ rotation.T, assembly.angular_velocities @ rotation.T)


def test_a_turned_cluster_moves_as_the_cluster_turned():
    """Dipoles, Hertz and the DEM contact (sticking and sliding) in free space: the same run with every vector of
    the start turned by an arbitrary rotation is the first run turned, to 1e-10 of the motion (rotational
    symmetry of every law; round-off of 500 steps: a law that singles out an axis would not be covariant)."""
    assembly = cluster()
    rotation = Rotation.from_euler("zxz", [0.4, 1.1, -2.3]).as_matrix()
    first = run(assembly, contact_terms(), 1e-6, 500)
    second = run(turned(assembly, rotation), contact_terms(), 1e-6, 500)
    expected = turned(first, rotation)
    scale = np.abs(first.positions - assembly.positions).max()
    assert np.abs(second.positions - expected.positions).max() < 1e-10 * max(scale, 1e-9) + 1e-12 * A
    assert np.abs(second.velocities - expected.velocities).max() < 1e-9 * np.abs(first.velocities).max()
    assert np.abs(second.angular_velocities - expected.angular_velocities).max() < \
        1e-9 * np.abs(first.angular_velocities).max()


def test_a_cluster_on_the_table_turned_about_the_vertical_moves_as_the_cluster_turned():
    """Four magnets dropped onto the table with gravity, the DEM contact at the pairs and the table: a rotation
    about z (the table's normal) and a shift along the table are symmetries, so the run turned by 1.2 rad and
    shifted is the first one turned and shifted (1e-9: round-off of 600 steps; the table friction's direction
    computed per component wrongly would break it)."""
    assembly = cluster()
    lifted = assembly.with_state(assembly.positions + [0.0, 0.0, A + 2e-6 - assembly.positions[:, 2].min()],
                                 assembly.directions, assembly.velocities - [0.0, 0.0, 0.05],
                                 assembly.angular_velocities)
    terms = contact_terms(table=True, gravity=True)
    rotation = Rotation.from_rotvec([0.0, 0.0, 1.2]).as_matrix()
    shift = np.array([0.004, -0.002, 0.0])
    first, energies = run(lifted, terms, 1e-6, 600, energies=True)
    second = run(turned(lifted, rotation, shift), terms, 1e-6, 600)
    expected = turned(first, rotation, shift)
    assert energies["dissipated_table_tangential"] > 0                          # it hit the table, sliding
    assert np.abs(second.positions - expected.positions).max() < 1e-9 * np.abs(first.positions - lifted.positions).max()
    assert np.abs(second.velocities - expected.velocities).max() < 1e-9 * np.abs(first.velocities).max()
    assert np.abs(second.angular_velocities - expected.angular_velocities).max() < \
        1e-9 * np.abs(first.angular_velocities).max()


def test_a_boosted_cluster_moves_as_the_cluster_carried_along():
    """Galilean invariance (a symmetry of the laws): every sphere given an extra 0.3 m/s (ten times the
    cluster's own speeds) moves as the
    unboosted cluster carried along at that speed, ``x'(t) = x(t) + u t`` and ``v' = v + u``: the DEM contact's
    damping and friction read relative velocities only. 1e-9 of the relative motion (round-off of positions that
    move 0.15 mm; a law reading an absolute velocity misses by far more)."""
    assembly = cluster()
    boost = np.array([0.3, -0.2, 0.1])
    first = run(assembly, contact_terms(), 1e-6, 500)
    boosted = assembly.with_state(assembly.positions, assembly.directions, assembly.velocities + boost,
                                  assembly.angular_velocities)
    second = run(boosted, contact_terms(), 1e-6, 500)
    t = 500 * 1e-6
    scale = np.abs(first.positions - assembly.positions).max()
    assert np.abs(second.positions - (first.positions + boost * t)).max() < 1e-9 * scale + 1e-14
    assert np.abs(second.velocities - (first.velocities + boost)).max() < 1e-9 * np.abs(first.velocities).max()
    assert np.abs(second.angular_velocities - first.angular_velocities).max() < \
        1e-9 * np.abs(first.angular_velocities).max()


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_the_energy_error_through_a_hertz_impact_is_second_order(integrator):
    """Two spheres meeting head-on at 0.1 m/s (Hertz only): the largest excursion of the total energy from its
    initial value during the contact, at 100 and at 200 steps a contact, falls by 4 (3.2 to 4.8: velocity
    Verlet's modified energy differs from the true one by O(dt^2); the force's curvature is singular at the
    contact's opening, which slows the approach to 4), and is below 3e-4 of the impact energy at 100 steps
    (measured 1.4e-4)."""
    speed = 0.1
    t_c = 2.868 * ((MASS / 2) ** 2 / (A / 2 * granular.effective_modulus(E, NU) ** 2 * speed)) ** 0.2
    excursions = []
    for per_contact in (100, 200):
        dt = t_c / per_contact
        assembly = SphereAssembly(np.array([[0.0, 0.0, 0.0], [2 * A + 3 * dt * speed, 0.0, 0.0]]),
                                  np.tile([0.0, 0.0, 1.0], (2, 1)), A, B, RHO,
                                  velocities=np.array([[speed / 2, 0, 0], [-speed / 2, 0, 0]]))
        msys = build_system(assembly, [HertzContact(granular.pair_hertz_constant(A, E, NU))],
                            EngineOptions(platform="Reference", integrator=integrator))
        simulation = create_simulation(msys, dt=dt)
        start = msys.energies(simulation.context)["total"]
        totals = []
        for _ in range(int(1.3 * per_contact)):
            simulation.step(1)
            totals.append(msys.energies(simulation.context)["total"])
        excursions.append(np.abs(np.array(totals) - start).max() / (0.25 * MASS * speed**2))
    coarse, fine = excursions
    assert coarse < 3e-4
    assert 3.2 < coarse / fine < 4.8, coarse / fine


@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("splitting", ["conservative", "dissipative"])
def test_drag_and_gravity_approach_the_terminal_velocity_exponentially(integrator, splitting):
    """``dv/dt = -g - rate v``: ``v(t) = -g/rate + (v0 + g/rate) e^{-rate t}``, and the spin decays alone. After
    2000 steps with ``rate h = 2e-3``: the velocities to 1e-6 relative (the fixed point of the step's map is
    ``(g/rate)(rate h/2) coth(rate h/2)``, 1 + 3e-7 of the terminal velocity; a drag applied as a first-order
    factor ``1 - rate h`` would be off by 1e-3).

    The positions: with or without a dissipative term (``dissipative``: a TableFriction term, the sphere far above
    the table) the drag sits between two half drifts, a symmetric splitting, so the positions are second order, the
    excess below 1e-6 of the distance (measured 1.7e-7 with the dissipative term, a quarter of it at h/2). Before
    the conservative branch split its drift too (it applied the drag after the full drift) each step moved
    ``(rate h / 2) h v`` too far: the position was ``x0 + (1 + rate h / 2)(x(t) - x0)``, 1e-3 off here."""
    rate, dt = 20.0, 1e-4
    assembly = SphereAssembly(np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]), A, B, RHO,
                              velocities=np.array([[0.2, 0.0, 0.5]]), angular_velocities=np.array([[0.0, 3.0, 0.0]]))
    terms = [Gravity(9.81), Drag(rate)]
    if splitting == "dissipative":
        terms.append(TableFriction(0.3, granular.table_hertz_constant(A, E, NU)))
    state = run(assembly, terms, dt, 2000, integrator)
    t = 2000 * dt
    decay = math.exp(-rate * t)
    terminal = -9.81 / rate
    np.testing.assert_allclose(state.velocities[0], [0.2 * decay, 0.0, terminal + (0.5 - terminal) * decay],
                               rtol=1e-6, atol=1e-12)
    assert state.angular_velocities[0, 1] == pytest.approx(3.0 * decay, rel=1e-6)
    # the position: the integral of v(t), to the splitting's second order (docstring)
    travelled = np.array([0.2 * (1 - decay) / rate, 0.0, terminal * t + (0.5 - terminal) * (1 - decay) / rate])
    moved = state.positions[0] - [0.0, 0.0, 1.0]
    np.testing.assert_allclose(moved, travelled, rtol=1e-6, atol=1e-15)


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_the_planar_lock_removes_nothing_but_round_off_from_a_planar_start(integrator):
    """A ring of six magnets in the xy plane with in-plane moments, in-plane velocities and spins about z: the
    mirror symmetry z -> -z keeps the free run planar, so it equals the run with the PlanarMotion lock to 1e-10
    of the motion (what the lock removes is round-off drift out of the plane, as set_particle_masks says)."""
    n = 6
    angle = 2 * math.pi * np.arange(n) / n
    radius = A / math.sin(math.pi / n) * 1.01
    centres = radius * np.column_stack([np.cos(angle), np.sin(angle), np.zeros(n)])
    directions = np.column_stack([-np.sin(angle + 0.1), np.cos(angle + 0.1), np.zeros(n)])
    rng = np.random.default_rng(4)
    velocities = np.column_stack([rng.normal(0, 0.01, (n, 2)), np.zeros(n)])
    spins = np.column_stack([np.zeros((n, 2)), rng.normal(0, 10.0, n)])
    assembly = SphereAssembly(centres, directions, A, B, RHO, velocities=velocities, angular_velocities=spins)
    terms = [Dipoles(), HertzContact(granular.pair_hertz_constant(A, E, NU))]
    free = run(assembly, terms, 1e-6, 400, integrator)
    locked = run(assembly, terms + [PlanarMotion()], 1e-6, 400, integrator)
    scale = np.abs(free.positions - centres).max()
    assert scale > 1e-7
    assert np.abs(free.positions[:, 2]).max() < 1e-10 * scale
    assert np.abs(free.positions - locked.positions).max() < 1e-10 * scale
    assert np.abs(free.angular_velocities - locked.angular_velocities).max() < 1e-9 * np.abs(spins).max()


def resting_on_the_table(raised):
    """A sphere resting on the table at the overlap that carries its weight, its centre raised by the fraction
    ``raised`` of that overlap."""
    k_table = granular.table_hertz_constant(A, E, NU)
    rest = (MASS * 9.81 / k_table) ** (2 / 3)
    assembly = SphereAssembly(np.array([[0.0, 0.0, A - rest + raised * rest]]), np.array([[1.0, 0.0, 0.0]]), A, B,
                              RHO)
    # the vertical vibration's angular frequency: k_lin = (3/2) k delta^{1/2} (stability.rules), mass m
    omega = math.sqrt(1.5 * k_table * math.sqrt(rest) / MASS)
    return assembly, [Table(k_table), Gravity(9.81)], rest, omega


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_velocity_verlet_vibrates_at_its_own_discrete_frequency(integrator):
    """A sphere resting on the table, raised by 1e-4 of its overlap (a linear vibration: the Hertz law's
    anharmonic shift is second order in the amplitude, 1e-8) and stepped at ``omega dt = 1``: velocity Verlet's map
    of a harmonic oscillator turns by ``Omega dt = arccos(1 - (omega dt)^2 / 2) = pi/3`` a step, so the vibration
    repeats every 6 steps exactly, not every 2 pi (4.7 % longer: the continuous period). Zero crossings over 40
    periods: the period to 1e-4."""
    assembly, terms, rest, omega = resting_on_the_table(1e-4)
    dt = 1.0 / omega
    msys = build_system(assembly, terms, EngineOptions(platform="Reference", integrator=integrator))
    simulation = create_simulation(msys, dt=dt)
    heights = []
    for _ in range(241):
        heights.append(msys.read_state(simulation.context).positions[0, 2] - (A - rest))
        simulation.step(1)
    heights = np.array(heights)
    crossings = [k + heights[k] / (heights[k] - heights[k + 1])
                 for k in range(len(heights) - 1) if heights[k] > 0 >= heights[k + 1]]
    period = (crossings[-1] - crossings[0]) / (len(crossings) - 1)
    assert period == pytest.approx(2 * math.pi / math.acos(1 - 0.5), rel=1e-4)     # = 6 steps
    assert abs(period - 2 * math.pi) > 0.2


def test_velocity_verlet_beyond_its_limit_grows_at_the_closed_form_rate():
    """The same sphere at ``omega dt = 2.2``, past the limit ``omega dt = 2`` (stability.rules' ``2 t_c`` of a
    sphere on the table): the step's map has the eigenvalue ``lambda = 1 - s/2 - sqrt((1 - s/2)^2 - 1)``,
    ``s = (omega dt)^2``, here -2.43, and the raised centre's offset is multiplied by it every step while it stays
    linear (from 1e-6 of the overlap, 4e-13 m, a thousand times the centre's round-off, to 1e-2 of it after 10
    steps); at ``omega dt = 1.9`` it stays bounded (below 5 times the start; the discrete oscillation's amplitude
    is ``1/sqrt(1 - (omega dt/2)^2)`` = 3.2 times it). The ratio of successive offsets to 1e-3 from the fifth step
    (the decaying eigenvalue's share falls as lambda^-2n, 0.17 a step)."""
    ratios = {}
    for omega_dt in (1.9, 2.2):
        assembly, terms, rest, omega = resting_on_the_table(1e-6)
        msys = build_system(assembly, terms, EngineOptions(platform="Reference", integrator="native"))
        simulation = create_simulation(msys, dt=omega_dt / omega)
        offsets = []
        for _ in range(11):
            offsets.append(msys.read_state(simulation.context).positions[0, 2] - (A - rest))
            simulation.step(1)
        ratios[omega_dt] = np.array(offsets[1:]) / np.array(offsets[:-1])
        if omega_dt < 2:
            assert np.abs(offsets).max() < 5 * abs(offsets[0])
    s = 2.2**2
    growth = 1 - s / 2 - math.sqrt((1 - s / 2) ** 2 - 1)
    np.testing.assert_allclose(ratios[2.2][4:], growth, rtol=1e-3)


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_a_thrown_spinning_magnet_follows_the_parabola_and_turns_at_its_spin(integrator):
    """A lone magnet thrown under gravity with spin: the closed forms ``x = x0 + v0 t - g t^2 z / 2`` (a constant
    force is integrated exactly) and ``m(t) = R(omega t) m0`` (Rodrigues about the constant spin: the drift's
    exact rotation), after 3000 steps, to 1e-12 (round-off: ~1 ulp a step)."""
    spin = np.array([30.0, -12.0, 55.0])
    m0 = np.array([0.6, 0.0, 0.8])
    assembly = SphereAssembly(np.array([[0.0, 0.0, 0.1]]), m0[None], A, B, RHO, velocities=np.array([[0.3, -0.1, 1.0]]),
                              angular_velocities=spin[None])
    state = run(assembly, [Dipoles(), Gravity(9.81)], 1e-5, 3000, integrator)
    t = 3000 * 1e-5
    np.testing.assert_allclose(state.positions[0], [0.3 * t, -0.1 * t, 0.1 + t - 0.5 * 9.81 * t**2], atol=1e-13)
    np.testing.assert_allclose(state.directions[0], Rotation.from_rotvec(spin * t).apply(m0), atol=1e-12)
    np.testing.assert_allclose(state.angular_velocities[0], spin, rtol=1e-14)


def hertz_forces(x, k):
    """``k delta^{3/2}`` along the line of centres of every overlapping pair (``delta = 2a - r``), N."""
    forces = np.zeros_like(x)
    for i in range(len(x)):
        for j in range(i + 1, len(x)):
            d = x[i] - x[j]
            r = np.linalg.norm(d)
            if r < 2 * A:
                f = k * (2 * A - r) ** 1.5 * d / r
                forces[i] += f
                forces[j] -= f
    return forces


def test_multiple_time_stepping_converges_at_second_order_onto_scipys_solution():
    """r-RESPA on the native step: the dipoles (group 0) evaluated every 4 steps, the Hertz contact every step,
    three magnets of which two touch head to tail, pulled to a 1 % overlap (the contact vibration, 0.26 ms, resolved
    by the inner step of 1.25 us), for 1 ms, against solve_ivp of the same ODE (dipoles from the exact numpy sums,
    the Hertz force written here; the contact stays closed, so the force is smooth). The error at the outer step
    ``4h`` and at ``2h`` falls by 4 (3.3 to 4.7: impulse r-RESPA is second order in the outer step; measured
    4.000), below 2e-3 of each quantity's change (measured 6e-5 on the positions, 7e-4 on the velocities: the
    contact vibration's phase error over four periods, 5e-6 on the moments and spins)."""
    k = granular.pair_hertz_constant(A, E, NU)
    moment_pull = 6 * PREFACTOR / (2 * A) ** 4
    rest = (moment_pull / k) ** (2 / 3)
    centres = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 2 * A - rest], [3.3 * A, 0.4 * A, A]])
    directions = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [1.0, 0.3, 0.2]])
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    rng = np.random.default_rng(6)
    assembly = SphereAssembly(centres, directions, A, B, RHO, velocities=rng.normal(0, 0.005, (3, 3)),
                              angular_velocities=rng.normal(0, 10.0, (3, 3)), allowed_overlap=0.02 * A)

    def rhs(t, y):
        x, v, m, w = y.reshape(4, -1, 3)
        force = dipolar.dipole_forces(x, m, PREFACTOR) + hertz_forces(x, k)
        torque = dipolar.dipole_torques(x, m, PREFACTOR)
        return np.concatenate([v, force / MASS, np.cross(w, m), torque / INERTIA]).ravel()
    y0 = np.concatenate([centres, assembly.velocities, directions, assembly.angular_velocities]).ravel()
    duration = 1e-3
    exact = solve_ivp(rhs, (0.0, duration), y0, method="DOP853", rtol=1e-11, atol=1e-14).y[:, -1]
    x, v, m, w = exact.reshape(4, -1, 3)
    assert np.linalg.norm(x[1] - x[0]) < 2 * A                        # the contact stayed closed
    errors = []
    for outer in (200, 400):
        msys = build_system(assembly, [Dipoles(), HertzContact(k)], EngineOptions(platform="Reference",
                                                                                   integrator="native"))
        inner = duration / outer / 4
        simulation = create_simulation(msys, dt=inner, slow_groups=(msys.force_groups["dipole"],), slow_interval=4)
        simulation.step(4 * outer)
        state = msys.read_state(simulation.context)
        errors.append([np.abs(state.positions - x).max() / np.abs(x - centres).max(),
                       np.abs(state.velocities - v).max() / np.abs(v - assembly.velocities).max(),
                       np.abs(state.directions - m).max() / np.abs(m - directions).max(),
                       np.abs(state.angular_velocities - w).max() / np.abs(w - assembly.angular_velocities).max()])
    coarse, fine = np.array(errors)
    assert np.all(coarse < 2e-3), coarse
    assert np.all((3.3 < coarse / fine) & (coarse / fine < 4.7)), coarse / fine


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_a_falling_cluster_s_centre_of_mass_falls_freely_whatever_its_contacts(integrator):
    """Four magnets with Hertz contacts falling under gravity (no table): the internal forces cancel pair by pair,
    so the centre of mass follows the free parabola ``x_c0 + v_c0 t - g t^2 z / 2`` exactly (to 1e-12 of the
    fall: round-off), and uniform gravity exerts no torque about it, so the angular momentum about the centre of
    mass is conserved (to 1e-10 of its scale: round-off of 1000 steps of sums), while the spheres collide."""
    assembly = cluster()
    terms = contact_terms(friction=integrator == "native", gravity=True)
    state = run(assembly, terms, 1e-6, 1000, integrator)
    t = 1000 * 1e-6
    centre0, velocity0 = assembly.positions.mean(axis=0), assembly.velocities.mean(axis=0)
    fall = 0.5 * 9.81 * t**2
    np.testing.assert_allclose(state.positions.mean(axis=0), centre0 + velocity0 * t - [0, 0, fall],
                               atol=1e-12 * fall + 1e-15)

    def angular_momentum(s):
        r, p = s.positions - s.positions.mean(axis=0), MASS * (s.velocities - s.velocities.mean(axis=0))
        return np.cross(r, p).sum(axis=0) + INERTIA * s.angular_velocities.sum(axis=0)
    scale = INERTIA * np.abs(assembly.angular_velocities).max() + 3 * A * MASS * np.abs(assembly.velocities).max()
    assert np.abs(angular_momentum(state) - angular_momentum(assembly)).max() < 1e-10 * scale


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_under_drag_a_cluster_s_momentum_decays_exponentially_whatever_its_contacts(integrator):
    """Magnets with Hertz contacts and a global drag: the internal forces cancel in the total momentum, so
    ``P(t) = P0 e^{-rate t}`` (the drag's exact factor each step: 1e-12 relative, round-off) while the spheres
    collide."""
    assembly = cluster()
    rate = 500.0
    state = run(assembly, [Dipoles(), HertzContact(granular.pair_hertz_constant(A, E, NU)), Drag(rate)], 1e-6, 1000,
                integrator)
    momentum0 = assembly.velocities.sum(axis=0)
    np.testing.assert_allclose(state.velocities.sum(axis=0), momentum0 * math.exp(-rate * 1e-3),
                               rtol=1e-12, atol=1e-12 * np.abs(momentum0).max())


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_a_magnet_beside_a_clamped_one_follows_scipys_solution_and_keeps_its_energy(integrator):
    """A free magnet 3.2 a from a clamped one (its position and moment held): the free sphere's ODE with the
    clamped one's fixed field (the exact numpy sums, solve_ivp here) is followed to 1e-5 of each quantity's change
    after 0.8 ms at 400 steps (second order; measured 2e-7 at most), the clamped sphere does not move at all, and
    the total energy is conserved (the clamp does no work) to 1e-6 of the kinetic energy gained (measured 7e-8)."""
    directions = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]])
    assembly = SphereAssembly(np.array([[0.0, 0.0, 0.0], [3.2 * A, 0.0, 0.5 * A]]), directions, A, B, RHO,
                              velocities=np.array([[0.0, 0.0, 0.0], [0.0, 0.01, 0.0]]),
                              angular_velocities=np.array([[0.0, 0.0, 0.0], [5.0, -20.0, 3.0]]), clamped=(0,))

    def rhs(_, y):
        x1, v1, m1, w1 = y.reshape(4, 3)
        x, m = np.array([assembly.positions[0], x1]), np.array([directions[0], m1])
        force = dipolar.dipole_forces(x, m, PREFACTOR)[1]
        torque = dipolar.dipole_torques(x, m, PREFACTOR)[1]
        return np.concatenate([v1, force / MASS, np.cross(w1, m1), torque / INERTIA])
    y0 = np.concatenate([assembly.positions[1], assembly.velocities[1], directions[1], assembly.angular_velocities[1]])
    duration = 8e-4
    x1, v1, m1, w1 = solve_ivp(rhs, (0.0, duration), y0, method="DOP853", rtol=1e-12, atol=1e-15).y[:, -1].reshape(4, 3)
    msys = build_system(assembly, [Dipoles()], EngineOptions(platform="Reference", integrator=integrator))
    simulation = create_simulation(msys, dt=duration / 400)
    start = msys.energies(simulation.context)
    simulation.step(400)
    state = msys.read_state(simulation.context)
    for got, expected, initial in ((state.positions[1], x1, assembly.positions[1]),
                                   (state.velocities[1], v1, assembly.velocities[1]),
                                   (state.directions[1], m1, directions[1]),
                                   (state.angular_velocities[1], w1, assembly.angular_velocities[1])):
        assert np.abs(got - expected).max() < 1e-5 * np.abs(expected - initial).max()
    assert np.all(state.positions[0] == assembly.positions[0]) and np.all(state.directions[0] == directions[0])
    end = msys.energies(simulation.context)
    assert abs(end["total"] - start["total"]) < 1e-6 * abs(end["kinetic"] - start["kinetic"])
