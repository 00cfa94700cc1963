"""The engine against independent truth: hand-derived dipole pairs, numpy sums, magpylib, finite differences,
conservation laws and the textbook results of rolling and restitution."""
import json
import math
from pathlib import Path

import numpy as np
import openmm
import pytest

from omm_magnets import units
from omm_magnets.dipolar import dipole_energy
from omm_magnets.engine import EngineOptions, SphereAssembly, build_system, create_simulation
from omm_magnets.errors import InputError
from omm_magnets.systems.geometry import ring_of_spheres, straight_chain
from omm_magnets.terms import (ContactDamping, Dipoles, Gravity, HertzContact, Table, TableFriction, UniformField,
                               default_table_stiffness)

#: Both integrators run every dynamics test: the native one-call step and the CustomIntegrator (its reference).
#: "native" needs the plugin (conftest.native_plugin: a skip without a toolchain, a failure if it does not build).
INTEGRATOR_KINDS = ("native", "custom")
RADIUS, REMANENCE = 3e-3, 1.195
REFERENCE = json.loads((Path(__file__).parent / "data" / "two_dipole_reference.json").read_text())
DOUBLE_PLATFORMS = ["Reference", "CPU"]   # both evaluate the compound-bond dipole force in double precision


def context_of(msys, platform="Reference"):
    context = openmm.Context(msys.system, openmm.VerletIntegrator(1e-9), openmm.Platform.getPlatformByName(platform))
    msys.set_state(context)
    return context


def group_state(msys, context, name):
    """Energy (mJ), forces on centres (N) and torques (mJ) of one physical force group."""
    state = context.getState(getEnergy=True, getForces=True, getPositions=True, groups={msys.force_groups[name]})
    f = state.getForces(asNumpy=True)._value
    x = state.getPositions(asNumpy=True)._value
    n = msys.n_spheres
    torque = np.cross(x[n:2 * n], f[n:2 * n])
    return state.getPotentialEnergy()._value, f[:n], torque


def magnet_system(assembly, terms, dipole_engine="auto", integrator="custom"):
    """``build_system`` on the default platform; the CustomIntegrator unless a test runs both."""
    return build_system(assembly, terms, EngineOptions(dipole_engine=dipole_engine, integrator=integrator))


def pair_system(m1, m2, distance, dipole_engine="auto"):
    assembly = SphereAssembly([[0, 0, 0], [distance, 0, 0]], [m1, m2], RADIUS, REMANENCE)
    return magnet_system(assembly, [Dipoles()], dipole_engine)


DIPOLE_ENGINES = ["custom", "native"]


@pytest.mark.parametrize("engine", DIPOLE_ENGINES)
@pytest.mark.parametrize("platform", DOUBLE_PLATFORMS)
@pytest.mark.parametrize("separation", [2.0, 2.5, 4.0, 10.0])
@pytest.mark.parametrize("case", REFERENCE["cases"], ids=[c["name"] for c in REFERENCE["cases"]])
def test_two_spheres_match_hand_derived_pairs(case, separation, platform, engine):
    r = separation * RADIUS
    msys = pair_system(case["m1"], case["m2"], r, dipole_engine=engine)
    energy, force, torque = group_state(msys, context_of(msys, platform), "dipole")
    k = units.energy_to_omm(msys.units.dipole_prefactor) / units.OMM_LENGTH**3
    r_mm = units.length_to_omm(r)
    scale_e, scale_f = k / r_mm**3, k / r_mm**4
    # rtol 1e-10: exact formulas evaluated in double precision; atol covers the exact zeros.
    assert energy == pytest.approx(case["energy"] * scale_e, rel=1e-10, abs=1e-12 * scale_e)
    np.testing.assert_allclose(force[1], np.array(case["force_on_2"]) * scale_f, rtol=1e-10, atol=1e-12 * scale_f)
    np.testing.assert_allclose(force[0], -force[1], rtol=1e-10, atol=1e-12 * scale_f)
    np.testing.assert_allclose(torque[0], np.array(case["torque_on_1"]) * scale_e, rtol=1e-10, atol=1e-12 * scale_e)
    np.testing.assert_allclose(torque[1], np.array(case["torque_on_2"]) * scale_e, rtol=1e-10, atol=1e-12 * scale_e)


@pytest.mark.parametrize("engine", DIPOLE_ENGINES)
@pytest.mark.parametrize("platform", DOUBLE_PLATFORMS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_configurations_match_numpy_sums(seed, platform, engine, random_configuration):
    from omm_magnets.dipolar import dipole_forces, dipole_torques
    x, m = random_configuration(np.random.default_rng(seed), 6)
    assembly = SphereAssembly.from_natural(x, m, RADIUS, REMANENCE)
    msys = magnet_system(assembly, [Dipoles()], engine)
    energy, force, torque = group_state(msys, context_of(msys, platform), "dipole")
    sphere = msys.units
    e_scale = units.energy_to_omm(sphere.energy)
    f_scale = e_scale / units.length_to_omm(RADIUS)
    # rtol 1e-10: both sides are exact double-precision sums of the same formula, written independently.
    assert energy == pytest.approx(dipole_energy(x, m) * e_scale, rel=1e-10)
    np.testing.assert_allclose(force, dipole_forces(x, m) * f_scale, rtol=1e-10, atol=1e-10 * np.abs(force).max())
    np.testing.assert_allclose(torque, dipole_torques(x, m) * e_scale, rtol=1e-10, atol=1e-10 * np.abs(torque).max())


def test_two_uniform_spheres_match_magpylib(random_configuration):
    import magpylib as magpy     # a declared test dependency: missing, this fails (never skips the only magpylib check)
    rng = np.random.default_rng(7)
    for _ in range(3):
        x, m = random_configuration(rng, 2, -3.0, 3.0)
        assembly = SphereAssembly.from_natural(x, m, RADIUS, REMANENCE)
        msys = magnet_system(assembly, [Dipoles()])
        _, force, torque = group_state(msys, context_of(msys), "dipole")
        spheres = [magpy.magnet.Sphere(diameter=2 * RADIUS, polarization=REMANENCE * m[i], position=x[i] * RADIUS)
                   for i in range(2)]
        f_magpy, t_magpy = magpy.getFT(spheres[0], spheres[1], eps=1e-5 * RADIUS)
        # rtol 1e-6: magpylib takes the field gradient by central differences with step 1e-5 a.
        np.testing.assert_allclose(force[1] * units.OMM_FORCE, f_magpy, rtol=1e-6, atol=1e-6 * np.abs(f_magpy).max())
        np.testing.assert_allclose(torque[1] * units.OMM_ENERGY, t_magpy, rtol=1e-6,
                                   atol=1e-6 * np.abs(t_magpy).max())


def all_terms_system(seed):
    """Spheres resting slightly into a table, one pair overlapping, with every conservative term switched on."""
    rng = np.random.default_rng(seed)
    x = np.array([[0.0, 0.0, 0.0], [1.97, 0.0, 0.0], [2.0, 3.0, 0.0], [-3.0, 1.0, 0.0], [5.0, -2.0, 0.0]])
    x[:, 2] = 0.97 + rng.uniform(0, 0.02, 5)
    x[1, 2] = x[0, 2]                                # spheres 0 and 1 overlap by 1.5 % of a diameter
    m = rng.normal(size=(5, 3))
    assembly = SphereAssembly.from_natural(x + [[0, 0, 0], [0.1, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]], m,
                                           RADIUS, REMANENCE)
    assembly.positions = x * RADIUS                  # the overlap is deliberate: set after the initial-state check
    k = 1e8
    return magnet_system(assembly, [Dipoles(), HertzContact(k), Gravity(9.81), UniformField((0.01, -0.02, 0.005)),
                                    Table(default_table_stiffness(RADIUS, k))])


def finite_difference_check(msys, term, h=1e-6):
    """Engine forces and torques of one group against central differences of its energy (moves and rotations)."""
    context = context_of(msys)
    energy, force, torque = group_state(msys, context, term)
    positions = context.getState(getPositions=True).getPositions(asNumpy=True)._value
    n = msys.n_spheres
    group = {msys.force_groups[term]}

    def energy_at(new_positions):
        context.setPositions(new_positions)
        return context.getState(getEnergy=True, groups=group).getPotentialEnergy()._value

    fd_force, fd_torque = np.zeros((n, 3)), np.zeros((n, 3))
    for i in range(n):
        for k in range(3):
            shifted = [positions.copy() for _ in range(2)]
            shifted[0][i, k] += h
            shifted[1][i, k] -= h
            fd_force[i, k] = -(energy_at(shifted[0]) - energy_at(shifted[1])) / (2 * h)
            axis = np.eye(3)[k]
            rotated = [positions.copy() for _ in range(2)]
            for sign, copy in zip((1, -1), rotated):   # rotate the dipole by +-h about axis k (Rodrigues, exact)
                u = positions[n + i]
                copy[n + i] = (u * math.cos(h) + np.cross(sign * axis, u) * math.sin(h)
                               + axis * np.dot(axis, u) * (1 - math.cos(h)))
            fd_torque[i, k] = -(energy_at(rotated[0]) - energy_at(rotated[1])) / (2 * h)
    # Central differences with h = 1e-6 mm (rad): truncation ~ h^2 U''' and round-off ~ eps U / h, both < 1e-6.
    np.testing.assert_allclose(force, fd_force, atol=1e-6 * max(np.abs(force).max(), 1e-300))
    np.testing.assert_allclose(torque, fd_torque, atol=1e-6 * max(np.abs(torque).max(), 1e-300))
    return force, torque


@pytest.mark.parametrize("term", ["dipole", "contact", "gravity", "field", "table"])
def test_forces_and_torques_are_minus_energy_gradients(term):
    force, torque = finite_difference_check(all_terms_system(3), term)   # dipole "auto": native where it builds
    assert np.abs(force).max() > 0 or term == "field"                    # every term but the field pushes
    assert np.abs(torque).max() > 0 or term in ("contact", "gravity", "table")


@pytest.mark.parametrize("engine", DIPOLE_ENGINES)
@pytest.mark.parametrize("seed", [10, 11, 12])
def test_dipole_forces_and_torques_match_finite_differences_on_random_configurations(seed, engine,
                                                                                   random_configuration):
    x, m = random_configuration(np.random.default_rng(seed), 7, -5.0, 5.0)
    msys = magnet_system(SphereAssembly.from_natural(x, m, RADIUS, REMANENCE), [Dipoles()], engine)
    finite_difference_check(msys, "dipole")


@pytest.mark.parametrize("platform", DOUBLE_PLATFORMS)
@pytest.mark.parametrize("shape,n", [("ring", 20), ("ring", 7), ("chain", 30)])
def test_ring_and_chain_energies_equal_exact_sums(shape, n, platform):
    x, m = ring_of_spheres(n) if shape == "ring" else straight_chain(n)
    assembly = SphereAssembly.from_natural(x, m, RADIUS, REMANENCE)
    msys = magnet_system(assembly, [Dipoles(), HertzContact()])
    energies = msys.energies(context_of(msys, platform))
    # Touching spheres: round-off overlaps of 1e-16 a leave at most ~1e-30 of contact energy;
    # the dipole energy is the exact sum (rtol 1e-10).
    assert abs(energies["contact"]) < 1e-12 * abs(energies["dipole"])
    assert energies["dipole"] / msys.units.energy == pytest.approx(dipole_energy(x, m), rel=1e-10)


def perturbed_ring(n=20):
    x, m = ring_of_spheres(n)
    phi = np.arctan2(x[:, 1], x[:, 0])
    x[:, :2] *= 1.03 * (1 + 0.02 * np.cos(2 * phi))[:, None]      # pinched and slightly opened: no overlap
    return SphereAssembly.from_natural(x, m, RADIUS, REMANENCE)


def max_energy_drift(msys, dt, duration=2e-3, samples=20):
    """``max |E(t) - E(0)| / |U_dip(0)|`` over ``duration`` (s) at step ``dt``, sampled ``samples`` times."""
    simulation = create_simulation(msys, dt=dt, platform="CPU")
    e0 = msys.energies(simulation.context)
    drift = 0.0
    for _ in range(samples):
        simulation.step(int(round(duration / dt / samples)))
        drift = max(drift, abs(msys.energies(simulation.context)["total"] - e0["total"]))
    return drift / abs(e0["dipole"])


def energy_drift(dt, integrator="custom"):
    msys = magnet_system(perturbed_ring(), [Dipoles(), HertzContact(4.4e6)], integrator=integrator)
    return max_energy_drift(msys, dt)


@pytest.mark.parametrize("integrator", INTEGRATOR_KINDS)
def test_energy_conservation_is_second_order(integrator):
    assert_second_order(energy_drift(2e-6, integrator), energy_drift(1e-6, integrator))


def assert_second_order(coarse, fine):
    """A symplectic second-order scheme: bounded drift (<1e-5 of |U|) that falls by 4 when dt halves (3 to 5 leaves
    room for the oscillating, not monotone, energy error)."""
    assert coarse < 1e-5
    assert 3.0 < coarse / fine < 5.0


@pytest.mark.parametrize("integrator", INTEGRATOR_KINDS)
def test_free_sphere_spins_at_constant_omega(integrator):
    omega = np.array([30.0, -40.0, 120.0])
    assembly = SphereAssembly([[0, 0, 0]], [[1, 0, 0]], RADIUS, REMANENCE, angular_velocities=[omega])
    msys = magnet_system(assembly, [Dipoles()], integrator=integrator)
    simulation = create_simulation(msys, dt=1e-5, platform="Reference")
    simulation.step(1000)
    state = msys.read_state(simulation.context)
    t = 1e-2
    w = np.linalg.norm(omega)
    axis = omega / w
    u0 = np.array([1.0, 0.0, 0.0])
    expected = (u0 * math.cos(w * t) + np.cross(axis, u0) * math.sin(w * t)
                + axis * axis.dot(u0) * (1 - math.cos(w * t)))
    # The drift is an exact rotation; only round-off accumulates over 1000 steps.
    np.testing.assert_allclose(state.angular_velocities[0], omega, rtol=1e-12)
    np.testing.assert_allclose(state.directions[0], expected, atol=1e-10)


@pytest.mark.parametrize("integrator", INTEGRATOR_KINDS)
def test_dipole_in_uniform_field_oscillates_at_sqrt_mB_over_I(integrator):
    theta0, field = 0.01, 0.01
    assembly = SphereAssembly([[0, 0, 0]], [[math.cos(theta0), math.sin(theta0), 0]], RADIUS, REMANENCE)
    msys = magnet_system(assembly, [Dipoles(), UniformField((field, 0, 0))], integrator=integrator)
    sphere = msys.units
    omega = math.sqrt(sphere.dipole_moment * field / sphere.moment_of_inertia)
    period = 2 * math.pi / omega
    dt = period / 2000
    simulation = create_simulation(msys, dt=dt, platform="Reference")
    angles = []
    for _ in range(3000):                                    # 1.5 periods, sampled every step
        simulation.step(1)
        d = msys.read_state(simulation.context).directions[0]
        angles.append(math.atan2(d[1], d[0]))
    angles = np.array(angles)
    crossings = np.flatnonzero(np.sign(angles[:-1]) != np.sign(angles[1:]))
    # Linear interpolation of the zero crossings: the half period to ~1e-6; the small-angle
    # (sin theta ~ theta) correction is theta0^2/16 ~ 6e-6, hence rtol 1e-4.
    t_cross = [(i + 1 + angles[i] / (angles[i] - angles[i + 1])) * dt for i in crossings]
    assert 2 * (t_cross[1] - t_cross[0]) == pytest.approx(period, rel=1e-4)


@pytest.mark.parametrize("integrator", INTEGRATOR_KINDS)
def test_sliding_sphere_ends_rolling_at_five_sevenths(integrator):
    mu, v0, g = 0.3, 0.5, 9.81
    probe = SphereAssembly([[0, 0, RADIUS]], [[0, 0, 1]], RADIUS, REMANENCE)
    k_table = math.sqrt(2) * units.hertz_stiffness(RADIUS)
    rest = RADIUS - (probe.units.mass * g / k_table) ** (2 / 3)      # static overlap: no bouncing
    assembly = SphereAssembly([[0, 0, rest]], [[0, 0, 1]], RADIUS, REMANENCE, velocities=[[v0, 0, 0]])
    msys = magnet_system(assembly, [Dipoles(), Gravity(g), Table(k_table), TableFriction(mu, k_table)],
                         integrator=integrator)
    dt = 1e-5
    simulation = create_simulation(msys, dt=dt, platform="CPU")
    slip_time = 2 * v0 / (7 * mu * g)            # Coulomb: slip decelerates at (7/2) mu g
    slips, times = [], []
    for step in range(int(1.5 * slip_time / dt / 10)):
        simulation.step(10)
        state = msys.read_state(simulation.context)
        slips.append(state.velocities[0, 0] - RADIUS * state.angular_velocities[0, 1])
        times.append((step + 1) * 10 * dt)
    state = msys.read_state(simulation.context)
    # Rolling without slip at 5/7 v0: the stick-slip kick sticks exactly, so only round-off remains
    # (the table's normal force varies, hence 1e-9 rather than 1e-15).
    assert state.velocities[0, 0] == pytest.approx(5 / 7 * v0, rel=1e-9)
    assert state.angular_velocities[0, 1] * RADIUS == pytest.approx(5 / 7 * v0, rel=1e-9)
    measured = times[int(np.argmax(np.array(slips) < 1e-3 * v0))]
    # The slip falls linearly; sampling every 1e-4 s of a 0.049 s slip resolves the time to 0.5 %.
    assert measured == pytest.approx(slip_time * (1 - 1e-3), rel=5e-3)


@pytest.mark.parametrize("restitution", [0.9, 0.5, 0.2])
@pytest.mark.parametrize("integrator", INTEGRATOR_KINDS)
def test_damped_collision_has_the_requested_restitution(restitution, integrator):
    v0 = 1.0
    assembly = SphereAssembly([[-1.05 * RADIUS, 0, 0], [1.05 * RADIUS, 0, 0]], [[0, 0, 1], [0, 0, 1]],
                              RADIUS, REMANENCE, velocities=[[v0 / 2, 0, 0], [-v0 / 2, 0, 0]])
    msys = magnet_system(assembly, [HertzContact(), ContactDamping(restitution)], integrator=integrator)
    simulation = create_simulation(msys, dt=2e-8, platform="CPU")
    simulation.step(25000)
    state = msys.read_state(simulation.context)
    separation_speed = state.velocities[1, 0] - state.velocities[0, 0]
    # The bound is 2 %; the damped-Hertz map is exact up to the time step (~1e-4 measured).
    assert separation_speed / v0 == pytest.approx(restitution, rel=0.02)
    np.testing.assert_allclose(state.velocities.sum(axis=0), 0.0, atol=1e-12)   # momentum conserved exactly


@pytest.mark.parametrize("integrator", INTEGRATOR_KINDS)
def test_clamped_sphere_holds_position_and_dipole(integrator):
    x, m = straight_chain(3, axis=(0, 0, 1))
    m[2] = [1.0, 0.0, 0.0]                                  # a torque on everything
    assembly = SphereAssembly.from_natural(x, m, RADIUS, REMANENCE, clamped=(0,))
    msys = magnet_system(assembly, [Dipoles(), HertzContact(4.4e7), Gravity(9.81)], integrator=integrator)
    simulation = create_simulation(msys, dt=1e-6, platform="CPU")
    simulation.step(2000)
    state = msys.read_state(simulation.context)
    assert np.array_equal(state.positions[0], assembly.positions[0])
    assert np.array_equal(state.directions[0], assembly.directions[0])
    assert not np.allclose(state.directions[2], assembly.directions[2])


@pytest.mark.parametrize("kwargs,parameter", [
    ({"radius": -1e-3}, "radius"),
    ({"density": -5.0}, "density"),
    ({"remanence": 0.0}, "remanence"),
    ({"positions": np.zeros((0, 3)), "directions": np.zeros((0, 3))}, "positions"),
    ({"positions": [[0, 0, 0], [4e-3, 0, 0]]}, "overlap"),
    ({"positions": [[0, 0, 0], [np.nan, 0, 0]]}, "positions"),
    ({"directions": [[0, 0, 0], [1, 0, 0]]}, "directions"),
])
def test_bad_assembly_input_names_the_parameter(kwargs, parameter):
    arguments = {"positions": [[0, 0, 0], [7e-3, 0, 0]], "directions": [[1, 0, 0], [1, 0, 0]],
                 "radius": RADIUS, "remanence": REMANENCE, "density": 7500.0}
    arguments.update(kwargs)
    with pytest.raises(InputError, match=parameter):
        SphereAssembly(**arguments)


def test_auto_engine_on_a_gpu_platform_builds_the_custom_force_with_equal_energy():
    x, m = ring_of_spheres(9)
    msys = magnet_system(SphereAssembly.from_natural(x, m, RADIUS, REMANENCE), [Dipoles(), HertzContact()])
    before = msys.energies(context_of(msys))["dipole"]
    # what create_simulation does for a GPU platform: a new system from the same terms, the first one untouched
    gpu = msys.with_options(EngineOptions("OpenCL", dipole_engine="auto"))
    assert gpu.dipole_engine == "custom" and msys.dipole_engine in ("native", "custom")
    names = [f.getName() for f in gpu.system.getForces()]
    assert names.count("dipole") == 1 and isinstance(gpu.system.getForce(names.index("dipole")),
                                                     openmm.CustomCompoundBondForce)
    # Same formula, same double-precision sums: equal to 1e-12.
    assert gpu.energies(context_of(gpu))["dipole"] == pytest.approx(before, rel=1e-12)


def test_unknown_platform_is_a_clear_error():
    msys = pair_system([1, 0, 0], [1, 0, 0], 3 * RADIUS)
    with pytest.raises(InputError, match="platform"):
        create_simulation(msys, platform="Quantum")


@pytest.mark.parametrize("integrator", INTEGRATOR_KINDS)
def test_blow_up_stops_with_advice_and_keeps_frames(tmp_path, integrator):
    from omm_magnets.errors import SimulationDiverged
    from omm_magnets.simulation import integrate
    from omm_magnets.trajectory import load_trajectory
    assembly = SphereAssembly([[0, 0, 0], [2.2 * RADIUS, 0, 0]], [[1, 0, 0], [1, 0, 0]], RADIUS, REMANENCE)
    msys = magnet_system(assembly, [Dipoles(), HertzContact()], integrator=integrator)
    simulation = create_simulation(msys, dt=2e-4, platform="CPU")   # far above the contact's stable step
    path = tmp_path / "trajectory.h5"
    with pytest.raises(SimulationDiverged, match="time step"):
        integrate(simulation, 2000, path, report_interval=1, progress=False)
    frames = load_trajectory(path)
    assert frames.positions.shape[0] >= 1 and np.all(np.isfinite(frames.positions))


def drift_with_idle_dissipation(dt, integrator="custom"):
    """The perturbed ring floating 1 a above a frictional table (no gravity): the dissipative machinery runs every
    step (copy, overwrite, Rayleigh kick, BAOAB order) but the friction's normal load is zero."""
    assembly = perturbed_ring()
    assembly.positions[:, 2] = 2 * RADIUS
    k_table = default_table_stiffness(RADIUS, 4.4e6)
    msys = magnet_system(assembly, [Dipoles(), HertzContact(4.4e6), Table(k_table), TableFriction(0.5, k_table)],
                         integrator=integrator)
    # the friction machinery runs: Rayleigh groups and slot particles, or the native step's friction kernel
    assert msys.dissipative if integrator == "custom" else \
        "friction" in openmm.XmlSerializer.serialize(msys.create_integrator(dt)).lower()
    return max_energy_drift(msys, dt)


@pytest.mark.parametrize("integrator", INTEGRATOR_KINDS)
def test_dissipative_scheme_stays_second_order_when_dissipation_vanishes(integrator):
    coarse, fine = drift_with_idle_dissipation(2e-6, integrator), drift_with_idle_dissipation(1e-6, integrator)
    # The same bounds as the purely conservative scheme: splitting the drift around the dissipative kick keeps it
    # symmetric, so the energy error is still O(dt^2).
    assert_second_order(coarse, fine)
    assert coarse == pytest.approx(energy_drift(2e-6, integrator), rel=0.2)   # and as small as without it


def test_allowed_overlap_admits_loaded_contacts_only():
    close = [[0, 0, 0], [1.99 * RADIUS, 0, 0]]                      # overlap 0.01 a
    with pytest.raises(InputError, match="overlap"):
        SphereAssembly(close, [[1, 0, 0]] * 2, RADIUS, REMANENCE)
    SphereAssembly(close, [[1, 0, 0]] * 2, RADIUS, REMANENCE, allowed_overlap=0.011 * RADIUS)
    with pytest.raises(InputError, match="overlap"):
        SphereAssembly(close, [[1, 0, 0]] * 2, RADIUS, REMANENCE, allowed_overlap=0.009 * RADIUS)
    with pytest.raises(InputError, match="allowed_overlap"):
        SphereAssembly(close, [[1, 0, 0]] * 2, RADIUS, REMANENCE, allowed_overlap=-1.0)


def momenta(msys, simulation):
    """Total linear momentum and angular momentum (orbital + spin) about the origin, SI."""
    state = msys.read_state(simulation.context)
    m, inertia = msys.units.mass, msys.units.moment_of_inertia
    linear = m * state.velocities.sum(axis=0)
    angular = m * np.cross(state.positions, state.velocities).sum(axis=0) + inertia * state.angular_velocities.sum(0)
    return linear, angular


@pytest.mark.parametrize("engine", DIPOLE_ENGINES)
@pytest.mark.parametrize("integrator", INTEGRATOR_KINDS)
def test_linear_and_angular_momentum_are_conserved_by_the_scheme(engine, integrator, random_configuration):
    # Kicks conserve both (the forces and torques of a rotation-invariant energy balance at fixed positions), the
    # drift moves each centre along its own velocity and turns dipoles without changing omega: exact to round-off,
    # through collisions included.
    x, m = random_configuration(np.random.default_rng(5), 6, -3.0, 3.0)
    spin = np.random.default_rng(6).normal(scale=50.0, size=(6, 3))
    assembly = SphereAssembly.from_natural(x, m, RADIUS, REMANENCE, angular_velocities=spin)
    msys = magnet_system(assembly, [Dipoles(), HertzContact(4.4e7)], engine, integrator)
    simulation = create_simulation(msys, dt=1e-6, platform="CPU")
    p0, l0 = momenta(msys, simulation)
    simulation.step(3000)
    p1, l1 = momenta(msys, simulation)
    state = msys.read_state(simulation.context)
    assert np.abs(state.velocities).max() > 0.1          # the spheres really moved (they snap together)
    scale_p = msys.units.mass * np.abs(state.velocities).max()
    scale_l = scale_p * np.abs(state.positions).max() + msys.units.moment_of_inertia * np.abs(spin).max()
    # measured ~1e-14 of the scales after 3000 steps; 1e-12 leaves room for round-off growth, not for a physics error
    np.testing.assert_allclose(p1, p0, atol=1e-12 * scale_p)
    np.testing.assert_allclose(l1, l0, atol=1e-12 * scale_l)
