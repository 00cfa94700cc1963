"""The native rigid-dipole integrator (omm_magnets.native.integrator) against the CustomIntegrator it replaces.

The native step performs the CustomIntegrator's operations on the same forces (one evaluation of the same force
groups at the same positions), equal to round-off, so on a near-integrable scene the two trajectories agree to
round-off; where a difference appears it comes only from how a few floating-point operations are done (the half
kicks multiply by K/m where the CustomIntegrator divides by m; the drift's rotation takes sin and cos from their
Taylor series below 0.05 rad, and libm's above, against Lepton's; the friction gradient written out by hand
against Lepton's derivative), and it grows at most like the round-off of the scheme itself over the steps taken.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import openmm
import pytest
from openmm import app

from omm_magnets import units
from omm_magnets.engine import EngineOptions, SphereAssembly, build_system, create_simulation
from omm_magnets.errors import InputError
from omm_magnets.native.integrator import (
    ContactDamping, Dissipation, TableFriction, fastest_platform, integrator_xml, native_rigid_dipole_integrator,
    ring_neighbour_constraints)
from omm_magnets.restitution import damping_for_restitution
from omm_magnets.systems.geometry import project_ring
from omm_magnets.terms import (ContactDamping as ContactDampingTerm, Dipoles, Drag, Gravity, HertzContact,
                               PlanarMotion, Table, TableFriction as TableFrictionTerm, default_table_stiffness)

RADIUS, REMANENCE = 3e-3, 1.195
SOFT = 4.4e6            # N/m^1.5: a contact ~300x softer than NdFeB, so dt = 2e-6 s resolves it well


@pytest.fixture(scope="module")
def plugin(native_plugin):
    """The loaded plugin; a skip only when the compiler or OpenMM's headers are missing, a failure otherwise."""
    return native_plugin


@dataclass(frozen=True)
class Model:
    """An assembly and its force terms: what both integrators are built from (``build_system``)."""

    assembly: SphereAssembly
    terms: tuple

    @property
    def n_spheres(self):
        return self.assembly.n_spheres

    def build(self, integrator="native", platform="Reference"):
        return build_system(self.assembly, self.terms,
                            EngineOptions(platform, dipole_engine="native", integrator=integrator))

    def energies(self, context):
        """The energies (J) in ``context``: read through one MagnetSystem of these terms, built once."""
        if "reader" not in self.__dict__:
            object.__setattr__(self, "reader", self.build())
        return self.__dict__["reader"].energies(context)


def custom_context(model, dt, platform):
    """The reference path: the package's CustomIntegrator (Rayleigh groups, slot particles), state loaded."""
    return create_simulation(model.build("custom", platform), dt).context


def native_context(model, dt, platform, **native_options):
    """The native step of the same terms (no slot particles), state loaded."""
    return create_simulation(model.build("native", platform), dt, **native_options).context


def state_of(context, n):
    """Centres, dipoles, velocities, angular velocities of the 2n sphere particles (internal units)."""
    state = context.getState(getPositions=True, getVelocities=True)
    x, v = state.getPositions(asNumpy=True)._value, state.getVelocities(asNumpy=True)._value
    return x[:n], x[n:2 * n], v[:n], v[n:2 * n]


def relative_difference(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


def assert_same_trajectory(model, dt, steps, platform, tolerance, chunks=10):
    """Run both integrators side by side; every ``steps/chunks`` steps each state array agrees to ``tolerance``
    (relative to the array's largest entry). Returns the final native and custom states."""
    native, custom = native_context(model, dt, platform), custom_context(model, dt, platform)
    n = model.n_spheres
    start = state_of(custom, n)
    for _ in range(chunks):
        native.getIntegrator().step(steps // chunks)
        custom.getIntegrator().step(steps // chunks)
        a, b = state_of(native, n), state_of(custom, n)
        for name, x, y in zip(("centres", "dipoles", "velocities", "spins"), a, b):
            if np.max(np.abs(y)) > 0:
                assert relative_difference(x, y) <= tolerance, name
    moved = np.max(np.abs(b[0] - start[0]))
    assert moved > 1e-6 * np.max(np.abs(start[0])), "the scene did not move: the test would prove nothing"
    e_native, e_custom = model.energies(native), model.energies(custom)
    assert e_native["total"] == pytest.approx(e_custom["total"], rel=tolerance, abs=tolerance * abs(e_custom["potential"]))
    return a, b


def pinched_ring(n, eps):
    """Centres (natural units, radius 1) on r = R (1 + eps cos 2 theta), equally spaced in arc length and scaled so
    the closest neighbours just touch; dipoles along the local tangent, head to tail."""
    theta = np.linspace(0, 2 * np.pi, 20000 * n, endpoint=False)
    curve = np.column_stack([(1 + eps * np.cos(2 * theta)) * np.cos(theta), (1 + eps * np.cos(2 * theta)) * np.sin(theta)])
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(curve, axis=0, append=curve[:1]), axis=1))])
    idx = np.searchsorted(arc, np.arange(n) * arc[-1] / n)
    xy = curve[np.minimum(idx, len(curve) - 1)]
    chords = np.linalg.norm(np.roll(xy, -1, axis=0) - xy, axis=1)
    xy *= 2.0 * (1 + 1e-9) / chords.min()
    tangent = np.roll(xy, -1, axis=0) - np.roll(xy, 1, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    return np.column_stack([xy, np.zeros(n)]), np.column_stack([tangent, np.zeros(n)])


def ring_system(n=12, eps=0.05, drag=None):
    """A pinched ring on the plane: dipoles + (soft) Hertz contacts, planar lock (and a drag)."""
    centres, directions = pinched_ring(n, eps)
    assembly = SphereAssembly.from_natural(centres, directions, RADIUS, REMANENCE)
    return Model(assembly, (Dipoles(), HertzContact(SOFT)) + ((Drag(drag),) if drag else ()) + (PlanarMotion(),))


def table_terms(mu=None, restitution=None):
    """Dipoles, soft contacts, gravity, the table (sqrt(2) times the pair constant), its friction, damping."""
    k_table = default_table_stiffness(RADIUS, SOFT)
    return ((Dipoles(), HertzContact(SOFT), Gravity(9.81), Table(k_table))
            + ((TableFrictionTerm(mu, k_table),) if mu else ())
            + ((ContactDampingTerm(restitution, SOFT),) if restitution is not None else ()))


def cluster_assembly(n, seed, clamped=(), spin=True):
    """Spheres jittered on a loose 3D lattice above a table (no two closer than 2.1 a), random dipoles and motion."""
    rng = np.random.default_rng(seed)
    side = math.ceil(n ** (1 / 3))
    grid = np.array([(i, j, k) for k in range(side) for j in range(side) for i in range(side)][:n], float)
    centres = 2.3 * grid + rng.uniform(-0.1, 0.1, (n, 3))
    centres[:, 2] += 1.05                                          # lowest layer just above the table
    directions = rng.normal(size=(n, 3))
    velocities = rng.normal(scale=0.05, size=(n, 3))               # m/s
    omegas = rng.normal(scale=20.0, size=(n, 3)) if spin else None  # rad/s
    return SphereAssembly.from_natural(centres, directions, RADIUS, REMANENCE, velocities=velocities,
                                       angular_velocities=omegas, clamped=clamped)


# ---- conservative path -------------------------------------------------------------------------------------

@pytest.mark.parametrize("platform", ["Reference", "CPU"])
def test_planar_ring_equals_custom_integrator(plugin, platform):
    # Same operations in the same order on the same forces: measured bit-identical over 1000 steps;
    # 1e-12 leaves room for a libm/Lepton difference in sin/cos grown over 1000 steps of a regular motion.
    assert_same_trajectory(ring_system(12), 2e-6, 1000, platform, 1e-12)


@pytest.mark.parametrize("platform", ["Reference", "CPU"])
def test_3d_cluster_with_gravity_and_table_equals_custom_integrator(plugin, platform):
    # 3D spins, collisions with each other and with the table under gravity: a chaotic scene, so any round-off
    # difference would grow exponentially; measured bit-identical over 1000 steps, 1e-9 leaves that growth room.
    assert_same_trajectory(Model(cluster_assembly(8, seed=3), table_terms()), 2e-6, 1000, platform, 1e-9)


def test_drag_equals_custom_integrator(plugin):
    # The drag factor exp(-rate dt) is the same number in both; only round-off differs.
    assert_same_trajectory(ring_system(10, drag=50.0), 2e-6, 1000, "Reference", 1e-12)


def test_clamped_spheres_hold_and_others_match_custom(plugin):
    assembly = cluster_assembly(8, seed=5, clamped=(0, 3))
    model = Model(assembly, table_terms())
    native = native_context(model, 2e-6, "Reference")
    x0, m0, _, _ = state_of(native, 8)
    a, b = assert_same_trajectory(model, 2e-6, 1000, "Reference", 1e-9)
    native.getIntegrator().step(1000)
    x, m, v, w = state_of(native, 8)
    for i in (0, 3):                      # kick mask 0 and zero velocity: exactly still, to the bit
        assert np.array_equal(x[i], x0[i]) and np.array_equal(m[i], m0[i])
        assert not v[i].any() and not w[i].any()
    assert np.max(np.abs(x[[1, 2, 4]] - x0[[1, 2, 4]])) > 1e-6


def test_planar_lock_keeps_motion_in_plane(plugin):
    context = native_context(ring_system(12), 2e-6, "CPU")
    context.getIntegrator().step(500)
    x, m, v, w = state_of(context, 12)
    assert not x[:, 2].any() and not v[:, 2].any() and not m[:, 2].any()   # exactly zero: never kicked
    assert not w[:, :2].any()


def max_drift(model, dt, steps, samples, **native_options):
    """``max |E - E0| / |U_dip(0)|`` over ``samples`` samples ``steps`` steps apart, native step at ``dt`` (s)."""
    context = native_context(model, dt, "Reference", **native_options)
    e0 = model.energies(context)
    drift = 0.0
    for _ in range(samples):
        context.getIntegrator().step(steps)
        drift = max(drift, abs(model.energies(context)["total"] - e0["total"]))
    return drift / abs(e0["dipole"])


def energy_drift(dt, duration=2e-3, samples=20):
    return max_drift(ring_system(20), dt, int(round(duration / dt / samples)), samples)


def test_energy_drift_is_second_order(plugin):
    coarse, fine = energy_drift(4e-6), energy_drift(2e-6)
    # Symplectic and second order: a bounded error (< 1e-5 of |U_dip|) that falls by 4 when dt halves
    # (3 to 5: the energy error oscillates, the maximum over 20 samples is not exactly the envelope).
    assert coarse < 1e-5
    assert 3.0 < coarse / fine < 5.0


# ---- OpenMM plumbing ---------------------------------------------------------------------------------------

def test_simulation_and_serialisation(plugin):
    msys = ring_system(8).build(platform="CPU")
    integrator = msys.create_integrator(2e-6)
    assert isinstance(integrator, openmm.Integrator)
    assert integrator.getStepSize()._value == pytest.approx(units.time_to_omm(2e-6), rel=1e-15)
    simulation = app.Simulation(msys.topology, msys.system, integrator, openmm.Platform.getPlatformByName("CPU"))
    msys.set_state(simulation.context)
    simulation.step(10)
    assert simulation.currentStep == 10
    assert simulation.context.getState().getTime()._value == pytest.approx(10 * units.time_to_omm(2e-6))
    xml = openmm.XmlSerializer.serialize(integrator)
    copy = openmm.XmlSerializer.deserialize(xml)
    assert openmm.XmlSerializer.serialize(copy) == xml
    # Kinetic energy: translational + rotational, velocities synchronous with positions (velocity Verlet).
    state = simulation.context.getState(getEnergy=True, getVelocities=True)
    v = state.getVelocities(asNumpy=True)._value
    masses = np.array([msys.system.getParticleMass(i)._value for i in range(16)])
    assert state.getKineticEnergy()._value == pytest.approx(0.5 * np.sum(masses[:, None] * v[:16] ** 2), rel=1e-12)


def test_new_positions_invalidate_the_kept_forces(plugin):
    # The integrator keeps the last forces for the next step: setting positions must drop them.
    model = ring_system(8)
    a = native_context(model, 2e-6, "Reference")
    a.getIntegrator().step(50)
    model.build().set_state(a)                      # back to the start
    a.getIntegrator().step(50)
    b = native_context(model, 2e-6, "Reference")
    b.getIntegrator().step(50)
    for x, y in zip(state_of(a, 8), state_of(b, 8)):
        assert np.array_equal(x, y)


def test_step_size_change_is_followed(plugin):
    msys = ring_system(8)
    a, b = native_context(msys, 2e-6, "Reference"), native_context(msys, 1e-6, "Reference")
    a.getIntegrator().setStepSize(units.time_to_omm(1e-6))
    a.getIntegrator().step(20)
    b.getIntegrator().step(20)
    for x, y in zip(state_of(a, 8), state_of(b, 8)):
        assert np.array_equal(x, y)


def test_bad_input(plugin):
    with pytest.raises(InputError, match="timestep"):
        native_rigid_dipole_integrator(0.0, 4)
    with pytest.raises(InputError, match="clamped"):
        native_rigid_dipole_integrator(1e-3, 4, clamped=(4,))
    with pytest.raises(InputError, match="drag_rate"):
        native_rigid_dipole_integrator(1e-3, 4, drag_rate=-1.0)
    with pytest.raises(InputError, match="groups"):
        native_rigid_dipole_integrator(1e-3, 4, groups=(32,))
    with pytest.raises(InputError, match="coefficient"):
        TableFriction(0.0, 1.0, 1.0, 1.0)
    system = openmm.System()
    system.addParticle(1.0)
    with pytest.raises(openmm.OpenMMException, match="2 n particles"):
        openmm.Context(system, native_rigid_dipole_integrator(1e-3, 1), openmm.Platform.getPlatformByName("Reference"))


def test_group_mask_and_xml(plugin):
    xml = integrator_xml(1e-3, 2, groups=(0, 1, 31))
    assert f'integrationForceGroups="{(1 | 2 | (1 << 31)) - (1 << 32)}"' in xml
    integrator = native_rigid_dipole_integrator(1e-3, 2, groups=(0, 4))
    assert integrator.getIntegrationForceGroups() == 0b10001


def test_fastest_platform_is_reference_for_the_native_kernels():
    # The native kernels thread themselves on both platforms, so the rule does not depend on N or the thread count
    # (omm_magnets.native.platforms); the custom forces go to the CPU platform.
    for n, threads in ((10, None), (10 ** 5, 1), (4000, 2)):
        assert fastest_platform(n, threads) == "Reference"
        assert fastest_platform(n, threads, native=False) == "CPU"
    with pytest.raises(InputError):
        fastest_platform(-1)


# ---- dissipation -------------------------------------------------------------------------------------------

def table_friction_system(n=9, seed=11, mu=0.4, restitution=None, clamped=()):
    """A layer of spheres pressed slightly into a frictional table under gravity, sliding and spinning, dipoles
    nearly in the plane (so the magnets pull them together sideways, not off the table)."""
    rng = np.random.default_rng(seed)
    side = math.ceil(math.sqrt(n))
    grid = np.array([(i, j) for j in range(side) for i in range(side)][:n], float)
    centres = np.column_stack([2.4 * grid + rng.uniform(-0.1, 0.1, (n, 2)), np.full(n, 0.999)])
    directions = np.column_stack([rng.normal(size=(n, 2)), 0.1 * rng.normal(size=n)])
    velocities = np.column_stack([rng.normal(scale=0.2, size=(n, 2)), np.zeros(n)])       # m/s
    omegas = rng.normal(scale=50.0, size=(n, 3))                                          # rad/s
    assembly = SphereAssembly.from_natural(centres, directions, RADIUS, REMANENCE, velocities=velocities,
                                           angular_velocities=omegas, clamped=clamped)
    return Model(assembly, table_terms(mu, restitution))


def assert_dissipates_on_the_table(msys, steps, chunks=10):
    """The scene exercises the dissipation: spheres touch the table during the run (the magnets' snapping makes
    them hop) and lose over 1 % of the largest kinetic energy, far above the conservative scheme's energy
    error at this dt (~1e-5 of it)."""
    context = native_context(msys, 2e-6, "Reference")
    e0 = msys.energies(context)
    touched, kinetic = False, e0["kinetic"]
    for _ in range(chunks):
        context.getIntegrator().step(steps // chunks)
        e = msys.energies(context)
        touched |= e["table"] > 0
        kinetic = max(kinetic, e["kinetic"])
    assert touched
    assert e0["total"] - e["total"] > 1e-2 * kinetic


@pytest.mark.parametrize("platform", ["Reference", "CPU"])
def test_table_friction_equals_custom_baoab(plugin, platform):
    msys = table_friction_system()
    assert_dissipates_on_the_table(msys, 2000)
    # The friction force differs from the Lepton-differentiated Rayleigh function by round-off only (one ulp
    # per evaluation); the scene (sliding, sticking, colliding spheres) is chaotic and 2000 steps grow that to
    # 1e-14 (measured): 1e-9 is round-off with five decades of room, far below any modelling difference.
    a, b = assert_same_trajectory(msys, 2e-6, 2000, platform, 1e-9)


@pytest.mark.parametrize("platform", ["Reference", "CPU"])
def test_contact_damping_and_friction_equal_custom_baoab(plugin, platform):
    msys = table_friction_system(restitution=0.5, clamped=(2,))
    assert_dissipates_on_the_table(msys, 2000)
    assert_same_trajectory(msys, 2e-6, 2000, platform, 1e-9)


def test_contact_damping_alone_equals_custom_baoab(plugin):
    # Two spheres colliding head on with restitution 0.5 (no table): the Tsuji damping acts during the contact.
    assembly = SphereAssembly([[-1.02 * RADIUS, 0, 0], [1.02 * RADIUS, 0.1 * RADIUS, 0]], [[0, 0, 1], [1, 0, 0]],
                              RADIUS, REMANENCE, velocities=[[0.5, 0, 0], [-0.5, 0, 0]])
    model = Model(assembly, (Dipoles(), HertzContact(SOFT), ContactDampingTerm(0.5, SOFT)))
    assert_same_trajectory(model, 2e-6, 2000, "Reference", 1e-9)


def test_sliding_sphere_ends_rolling_at_five_sevenths(plugin):
    # The exact stick-slip impulse in the kernel: a sphere launched sliding rolls at 5/7 v0 with no residual slip.
    mu, v0, g = 0.3, 0.5, 9.81
    probe = SphereAssembly([[0, 0, RADIUS]], [[0, 0, 1]], RADIUS, REMANENCE)
    k_table = math.sqrt(2) * units.hertz_stiffness(RADIUS)
    rest = RADIUS - (probe.units.mass * g / k_table) ** (2 / 3)
    assembly = SphereAssembly([[0, 0, rest]], [[0, 0, 1]], RADIUS, REMANENCE, velocities=[[v0, 0, 0]])
    model = Model(assembly, (Dipoles(), Gravity(g), Table(k_table), TableFrictionTerm(mu, k_table)))
    context = native_context(model, 1e-5, "Reference")
    context.getIntegrator().step(int(1.5 * 2 * v0 / (7 * mu * g) / 1e-5))
    _, _, v, w = state_of(context, 1)
    velocity = v[0, 0] * units.OMM_VELOCITY
    # Sticking exactly: only round-off (the normal load varies, hence 1e-9 as in the custom path's test).
    assert velocity == pytest.approx(5 / 7 * v0, rel=1e-9)
    assert w[0, 1] / units.OMM_TIME * RADIUS == pytest.approx(5 / 7 * v0, rel=1e-9)


@pytest.mark.parametrize("angle_per_step", [1e-4, 0.01, 0.3])
def test_free_sphere_turns_its_dipole_by_the_exact_rotation(plugin, angle_per_step):
    # A lone sphere feels no torque, so its angular velocity stays put and after K steps its dipole is the exact
    # rotation of the start by |omega| K dt about omega (Rodrigues, composed K times about one axis). The drift
    # takes sin/cos from their Taylor series below 0.05 rad a step (1e-4, 0.01) and from libm above (0.3); both
    # must be the rotation to round-off: ~1 ulp a step, so 300 steps stay well inside 1e-12.
    dt, steps = 1e-5, 300
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    omega = axis * angle_per_step / dt
    m0 = np.array([0.3, 0.4, np.sqrt(0.75)])
    assembly = SphereAssembly([[0, 0, 0]], [m0], RADIUS, REMANENCE, angular_velocities=[omega])
    context = native_context(Model(assembly, (Dipoles(),)), dt, "Reference")
    context.getIntegrator().step(steps)
    _, m, _, w = state_of(context, 1)
    angle = angle_per_step * steps
    exact = (m0 * np.cos(angle) + np.cross(axis, m0) * np.sin(angle)
             + axis * axis.dot(m0) * (1 - np.cos(angle)))
    assert np.max(np.abs(m[0] - exact)) < 1e-12
    assert np.allclose(w[0] / units.OMM_TIME, omega, rtol=1e-15)    # no torque: the spin never changes


def test_explicit_dissipation_api(plugin):
    # The low-level API with hand-made constants equals the integrator a term-built MagnetSystem makes itself:
    # friction mu = 0.4 on the table sqrt(2) k, damping c = alpha(e) sqrt(m k / 2), the clamp, the groups.
    msys = table_friction_system(restitution=0.5, clamped=(2,)).build()
    mass = units.mass_to_omm(msys.units.mass)
    k = units.hertz_stiffness_to_omm(SOFT)
    xml = openmm.XmlSerializer.serialize(msys.create_integrator(2e-6))
    assert '<TableFriction coefficient="0.4"' in xml
    manual = native_rigid_dipole_integrator(
        units.time_to_omm(2e-6), msys.n_spheres, clamped=(2,), groups=msys.conservative_groups,
        dissipation=Dissipation(TableFriction(0.4, units.hertz_stiffness_to_omm(math.sqrt(2) * SOFT),
                                              units.length_to_omm(RADIUS), mass),
                                ContactDamping(damping_for_restitution(0.5) * math.sqrt(0.5 * mass * k),
                                               units.length_to_omm(2 * RADIUS))))
    assert openmm.XmlSerializer.serialize(manual) == xml


# ---- distance constraints (RATTLE) -------------------------------------------------------------------------

def constrained_ring(n=12, eps=0.05):
    centres, directions = pinched_ring(n, eps)
    centres = project_ring(centres)
    assembly = SphereAssembly.from_natural(centres, directions, RADIUS, REMANENCE)
    model = Model(assembly, (Dipoles(), HertzContact(), PlanarMotion()))   # NdFeB Hertz: nothing at d = 2a
    return model, ring_neighbour_constraints(n, units.length_to_omm(2 * RADIUS))


def constrained_context(model, constraints, dt, platform="Reference", tolerance=1e-10):
    return native_context(model, dt, platform, distance_constraints=constraints, constraint_tolerance=tolerance)


def test_ring_constraints_hold_neighbour_distances(plugin):
    msys, constraints = constrained_ring()
    dt = 2e-5      # 10x the step the NdFeB Hertz contact allows: the constraint carries the contact
    context = constrained_context(msys, constraints, dt)
    e0 = msys.energies(context)
    x_start = state_of(context, 12)[0]
    context.getIntegrator().step(2000)
    x, _, v, _ = state_of(context, 12)
    r = np.roll(x, -1, axis=0) - x
    # SHAKE iterates to 1e-10 relative (the tolerance); velocity stage removes the normal relative speed
    assert np.max(np.abs(np.linalg.norm(r, axis=1) / units.length_to_omm(2 * RADIUS) - 1)) < 1e-9
    vn = np.sum(r * (np.roll(v, -1, axis=0) - v), axis=1) / np.linalg.norm(r, axis=1)
    assert np.max(np.abs(vn)) < 1e-8 * np.max(np.abs(v))
    assert np.max(np.abs(x - x_start)) > 1e-3                 # mm: the ring oscillates
    e = msys.energies(context)
    # the Hertz contact engages only within the SHAKE tolerance (overlap <= 1e-10 d): 0.4 k delta^2.5 ~ 1e-21 J
    assert e["contact"] < 1e-15 * abs(e["dipole"])
    assert abs(e["total"] - e0["total"]) < 1e-5 * abs(e0["dipole"])
    # momentum: constraint impulses act in equal and opposite pairs
    m = units.mass_to_omm(msys.assembly.units.mass)                   # every centre has the same mass
    masses = np.full(12, m)
    assert np.max(np.abs(np.sum(masses[:, None] * v, axis=0))) < 1e-12 * np.sum(masses) * np.max(np.abs(v))


def constrained_drift(dt, duration=4e-3, samples=20):
    model, constraints = constrained_ring(20)
    return max_drift(model, dt, int(round(duration / dt / samples)), samples, distance_constraints=constraints,
                     constraint_tolerance=1e-10)


def test_constrained_energy_error_is_second_order(plugin):
    coarse, fine = constrained_drift(4e-5), constrained_drift(2e-5)
    # RATTLE is symplectic and second order: bounded error that falls 4x when dt halves (3 to 5, as above)
    assert coarse < 1e-4
    assert 3.0 < coarse / fine < 5.0


def test_constraints_serialise_and_check_input(plugin):
    integrator = native_rigid_dipole_integrator(1e-3, 3, distance_constraints=[(0, 1, 6.0), (1, 2, 6.0)])
    xml = openmm.XmlSerializer.serialize(integrator)
    assert xml.count("<Pair") == 2
    assert openmm.XmlSerializer.serialize(openmm.XmlSerializer.deserialize(xml)) == xml
    with pytest.raises(InputError, match="distance_constraints"):
        native_rigid_dipole_integrator(1e-3, 3, distance_constraints=[(0, 0, 6.0)])


def test_constraints_out_of_chain_order_use_shake_and_agree(plugin):
    # Listed out of ring order, the constraints are not a chain of links in order: the kernel falls back to
    # over-relaxed SHAKE sweeps instead of the tridiagonal Newton solve. Both stop within the tolerance (1e-13
    # here) of the same exact constrained step, whose difference, divided by dt in the velocity correction and
    # summed over 200 steps, stays below ~1e-10 (measured 1.5e-8 at tolerance 1e-10, which scales with it).
    msys, constraints = constrained_ring(12)
    shuffled = [constraints[k] for k in (0, 6, 3, 9, 1, 7, 4, 10, 2, 8, 5, 11)]
    a = constrained_context(msys, constraints, 2e-5, tolerance=1e-13)
    b = constrained_context(msys, shuffled, 2e-5, tolerance=1e-13)
    a.getIntegrator().step(200)
    b.getIntegrator().step(200)
    for x, y in zip(state_of(a, 12), state_of(b, 12)):
        if np.max(np.abs(y)) > 0:
            assert relative_difference(x, y) < 1e-9


# ---- multiple time stepping (impulse r-RESPA) --------------------------------------------------------------

def mts_context(model, dt, interval, platform="Reference"):
    return native_context(model, dt, platform, slow_groups=(Dipoles.group,), slow_interval=interval)


def test_mts_with_interval_one_is_the_plain_step(plugin):
    # K = 1: the slow and fast kicks are the plain kick split in two sums (an ulp per step); a regular motion
    # keeps that at round-off over 500 steps (measured 3e-13 at most, in the small spins).
    msys = ring_system(12)
    a, b = mts_context(msys, 2e-6, 1), native_context(msys, 2e-6, "Reference")
    a.getIntegrator().step(500)
    b.getIntegrator().step(500)
    for x, y in zip(state_of(a, 12), state_of(b, 12)):
        if np.max(np.abs(y)) > 0:
            assert relative_difference(x, y) < 1e-11


def mts_drift(dt, interval, duration=2e-3, samples=10):
    steps = int(round(duration / dt / samples / interval)) * interval    # sample at cycle ends only
    return max_drift(ring_system(20), dt, steps, samples, slow_groups=(Dipoles.group,), slow_interval=interval)


def test_mts_energy_error_is_bounded_and_second_order(plugin):
    # r-RESPA is symplectic and second order in the outer step K dt: at K = 4 the energy error (read at cycle
    # ends, where velocities are synchronous) stays small and falls ~4x when dt halves (3 to 5, as above).
    coarse, fine = mts_drift(4e-6, 4), mts_drift(2e-6, 4)
    assert coarse < 1e-4
    assert 3.0 < coarse / fine < 5.0


def test_mts_serialises_and_checks_input(plugin):
    integrator = native_rigid_dipole_integrator(1e-3, 3, slow_groups=(0,), slow_interval=5)
    xml = openmm.XmlSerializer.serialize(integrator)
    assert 'slowInterval="5"' in xml and 'slowGroups="1"' in xml
    with pytest.raises(InputError, match="slow_interval"):
        native_rigid_dipole_integrator(1e-3, 3, slow_groups=(0,), slow_interval=0)


PORTABLE_CHECK = r"""
import sys, numpy as np, openmm
sys.path.insert(0, sys.argv[1])
import test_native_integrator as t
from omm_magnets import forces
from omm_magnets.native import native_contact_force, native_dipole_force
rng = np.random.default_rng(7)
def evaluate(force, positions):
    system = openmm.System()
    for _ in range(len(positions)):
        system.addParticle(1.0)
    system.addForce(force)
    context = openmm.Context(system, openmm.VerletIntegrator(1e-6), openmm.Platform.getPlatformByName("Reference"))
    context.setPositions(positions)
    state = context.getState(getEnergy=True, getForces=True)
    return state.getPotentialEnergy()._value, state.getForces(asNumpy=True)._value
worst = 0.0
for n in (61, 20):                       # all-pairs contact path, ragged SIMD tails (see the test)
    centres = np.cumsum(rng.uniform(1.8, 2.1, (n, 3)) * [1, 0.2, 0.1], axis=0)
    directions = rng.normal(size=(n, 3))
    positions = np.vstack([centres, directions / np.linalg.norm(directions, axis=1)[:, None]])
    for native, custom in ((native_dipole_force(n, 3.0), forces.dipole_force(n, 3.0)),
                           (native_contact_force(n, 2.0, 5.0), forces.hertz_contact_force(n, 2.0, 5.0))):
        (e1, f1), (e2, f2) = evaluate(native, positions), evaluate(custom, positions)
        assert e2 != 0
        worst = max(worst, abs(e1 - e2) / abs(e2), t.relative_difference(f1, f2))
msys = t.table_friction_system(restitution=0.5, clamped=(2,))
a, b = t.native_context(msys, 2e-6, "Reference"), t.custom_context(msys, 2e-6, "Reference")
a.getIntegrator().step(300)
b.getIntegrator().step(300)
for x, y in zip(t.state_of(a, msys.n_spheres), t.state_of(b, msys.n_spheres)):
    worst = max(worst, t.relative_difference(x, y))
print(worst)
"""


@pytest.mark.parametrize("variable,level", [("OMM_MAGNETS_NO_AVX512", "1"), ("OMM_MAGNETS_SIMD", "portable"),
                                            ("OMM_MAGNETS_SIMD", "avx2"), ("OMM_MAGNETS_SIMD", "avx512")])
def test_portable_kernels_without_avx512(plugin, tmp_path, variable, level):
    # $OMM_MAGNETS_SIMD picks the kernels' path (native/simd_path.h): "avx512" the 8 x 8 tiles and 8 contact pairs
    # at a time (native AVX-512, or SIMDe's emulation of it on a CPU without: so an AVX2-only CPU and CI run this
    # path too), "avx2" the 4 x 4 tiles and 4 pairs at a time, "portable" (or the older OMM_MAGNETS_NO_AVX512)
    # plain C++, one pair at a time: same closed forms, so the custom forces and the CustomIntegrator are matched
    # to round-off (1e-12 for the forces as in test_native.py; the 300 dissipative steps stay far below 1e-9, as
    # in the tests above). n = 61 = 7 x 8 + 5 (8 lanes: a padded last block) = 15 x 4 + 1 (4 lanes: a half block)
    # and n = 20 = 2 x 8 + 4 (8 lanes: a half block) = 5 x 4, so both tile widths meet both kinds of tail.
    import os
    import subprocess
    import sys

    script = tmp_path / "portable.py"
    script.write_text(PORTABLE_CHECK)
    env = dict(os.environ, **{variable: level})
    result = subprocess.run([sys.executable, str(script), str(Path(__file__).resolve().parent)], env=env,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert float(result.stdout.strip().splitlines()[-1]) < 1e-9
