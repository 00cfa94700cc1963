"""The GPU code path on OpenCL (POCL on a CPU, or any OpenCL GPU) against the Reference platform.

What runs here that the other tests never run: the custom forces and the rigid-dipole ``CustomIntegrator``
compiled to OpenCL kernels, in single, mixed and double precision. Skipped when OpenMM lists no OpenCL platform.

Tolerances come from what each precision can resolve (``eps`` the unit round-off: 2^-24 = 6e-8 in float32,
2^-53 = 1.1e-16 in float64):

* single and mixed both evaluate forces in float32 from float32 positions; mixed integrates in float64;
* OpenCL sums forces in 64-bit fixed point with a resolution of 2^-32 internal force units (N) in *every*
  precision, double included (measured: an 8 mN weight comes back to 3e-8 relative in double);
* the Hertz overlap delta is computed as ``d0 - r`` from rounded coordinates, so its absolute error is about
  ``(2 sqrt(3) X + 4 d0) eps`` for coordinates up to X: a loaded NdFeB contact (delta ~ 2e-4 of the diameter)
  is resolved only to ~1e-3 in float32 near the origin, worse further out.

OpenCL contexts are costly to create (POCL compiles every kernel, 2-40 s on this machine; cached in
``~/.cache/pocl``), so the static checks share one context per precision (module-scoped fixtures).
"""
from __future__ import annotations

import math

import numpy as np
import openmm
import pytest

from omm_magnets import units
from omm_magnets.engine import EngineOptions, SphereAssembly, build_system, create_simulation
from omm_magnets.terms import (ContactDamping, Dipoles, Gravity, HertzContact, Table, TableFriction, UniformField,
                               default_table_stiffness)
from omm_magnets.errors import InputError
from omm_magnets.simulation import integrate


def _platforms():
    return [openmm.Platform.getPlatform(i).getName() for i in range(openmm.Platform.getNumPlatforms())]


pytestmark = pytest.mark.skipif(
    "OpenCL" not in _platforms(),
    reason="OpenMM lists no OpenCL platform here, so the GPU code path cannot be exercised: install an OpenCL "
           "driver (on a CPU: apt-get install pocl-opencl-icd ocl-icd-libopencl1, as .ci/run does)")

PRECISIONS = ["single", "mixed", "double"]
#: Unit round-off of the arithmetic each precision computes forces in.
EPS = {"single": 2.0**-24, "mixed": 2.0**-24, "double": 2.0**-53}
#: Resolution of OpenCL's fixed-point force sums, internal force units (N), whatever the precision.
FIXED_POINT = 2.0**-32
#: Round-off of evaluating one term, in eps of its magnitude (a dipole pair is ~20 operations; 50 leaves room for
#: the library's pow/sqrt). The rounding of the coordinates comes on top: see :func:`coordinate_error`.
OPS = 50
RADIUS, REMANENCE = 3e-3, 1.195
N_STATIC = 6


@pytest.fixture(scope="module")
def opencl():
    """Skip (with the reason) where the OpenCL platform is listed but has no usable device."""
    system = openmm.System()
    system.addParticle(1.0)
    try:
        context = openmm.Context(system, openmm.VerletIntegrator(1e-3), openmm.Platform.getPlatformByName("OpenCL"))
    except openmm.OpenMMException as error:
        pytest.skip(f"OpenCL platform listed but no usable device: {error}")
    name = context.getPlatform().getPropertyValue(context, "DeviceName")
    del context
    return name


def simulation_on(msys, platform, precision=None, dt=1e-6):
    return create_simulation(msys, dt=dt, platform=platform, precision=precision)


# ------------------------------------------------------------------------------------------ static: E, F, torque
def static_system():
    """Every conservative term on N_STATIC spheres; the state is set per configuration."""
    x = np.array([[3.0 * i, 10.0, 5.0] for i in range(N_STATIC)])
    assembly = SphereAssembly.from_natural(x, np.tile([1.0, 0, 0], (N_STATIC, 1)), RADIUS, REMANENCE)
    return build_system(assembly, [Dipoles(), HertzContact(), Gravity(9.81), UniformField((0.01, -0.02, 0.005)),
                                   Table()], EngineOptions(dipole_engine="custom", integrator="custom"))


@pytest.fixture(scope="module")
def static_simulations(opencl):
    msys = static_system()
    sims = {"Reference": simulation_on(msys, "Reference")}
    for precision in PRECISIONS:
        sims[precision] = simulation_on(msys, "OpenCL", precision)
    return sims


def random_configuration(rng, n, spread=6.0, min_distance=2.2):
    """``n`` non-overlapping spheres (natural units) with random dipoles, clear of the table."""
    positions = []
    while len(positions) < n:
        trial = rng.uniform(-spread, spread, 3)
        if all(np.linalg.norm(trial - p) > min_distance for p in positions):
            positions.append(trial)
    directions = rng.normal(size=(n, 3))
    return np.array(positions) + [0, 0, spread + 2], directions / np.linalg.norm(directions, axis=1)[:, None]


#: Sphere-sphere overlaps (fractions of the diameter) of the three isolated pairs of the contact configuration:
#: a loaded NdFeB contact (the ring's static overlap), ten times that, and a 1.5 % collision.
PAIR_OVERLAPS = (2e-4, 2e-3, 1.5e-2)


def contact_configuration(rng):
    """Three isolated touching pairs, each sphere pressed 1-3 % of a radius into the table."""
    x = []
    for k, overlap in enumerate(PAIR_OVERLAPS):
        x += [[0.0, 4.0 * k, 0.0], [2.0 * (1 - overlap), 4.0 * k, 0.0]]
    x = np.array(x)
    x[:, 2] = 0.97 + rng.uniform(0, 0.02, N_STATIC)
    x[1::2, 2] = x[0::2, 2]                       # each pair level, so its overlap is exactly the one above
    directions = rng.normal(size=(N_STATIC, 3))
    return x, directions / np.linalg.norm(directions, axis=1)[:, None]


#: "contacts-far": the same pairs 300 a (0.9 m) from the origin, where float32 resolves a loaded NdFeB overlap to
#: only ~1e-1 (measured contact-force error 2.6e-2 in single and mixed, 3e-11 in double).
CONFIGURATIONS = ["random0", "random1", "random2", "contacts", "contacts-far"]


def configuration(name):
    if name.startswith("contacts"):
        x, m = contact_configuration(np.random.default_rng(5))
        return (x + [300.0, 0, 0] if name == "contacts-far" else x), m
    return random_configuration(np.random.default_rng(int(name[-1])), N_STATIC)


def group_state(simulation, name):
    """Energy (mJ), forces on the centres (N) and torques (mJ) of one physical force group."""
    msys = simulation.magnet_system
    state = simulation.context.getState(getEnergy=True, getForces=True, getPositions=True,
                                        groups={msys.force_groups[name]})
    f = state.getForces(asNumpy=True)._value
    x = state.getPositions(asNumpy=True)._value
    n = msys.n_spheres
    return state.getPotentialEnergy()._value, f[:n], np.cross(x[n:2 * n], f[n:2 * n])


def coordinate_error(coordinate, eps):
    """Bound on the error of a distance computed from two rounded points with coordinates up to ``coordinate``."""
    return 2 * math.sqrt(3) * coordinate * eps


def hertz_error(delta, coordinate, diameter, eps):
    """Relative error of an overlap ``d0 - r`` from coordinates up to ``coordinate`` (all mm): the rounded points,
    and ``r`` and ``d0`` themselves rounded (4 d0 eps)."""
    return (coordinate_error(coordinate, eps) + 4 * diameter * eps) / delta


def tolerances(term, precision, x_nat, m_nat, reference, sphere):
    """Bounds on |E - E_ref| (mJ), |F_i - F_ref,i| (N, per sphere) and |T_i - T_ref,i| (mJ, per sphere).

    ``sphere`` is the system's :class:`~omm_magnets.units.SphereUnits` (natural units of the numpy pair sums).
    """
    from omm_magnets.dipolar import dipole_energy, dipole_forces, dipole_torques
    eps = EPS[precision]
    energy, force, torque = reference
    n = len(x_nat)
    arith = OPS * eps
    fixed = FIXED_POINT * n                      # at most n contributions per particle, each rounded to 2^-32
    e_scale = units.energy_to_omm(sphere.energy)  # E0 in mJ
    f_scale = e_scale / units.length_to_omm(RADIUS)   # E0 / a in N
    x_mm = units.length_to_omm(x_nat * RADIUS)
    coordinate = np.abs(x_mm).max()
    diameter = units.length_to_omm(2 * RADIUS)
    if term == "dipole":
        # Each pair's energy, force and torque is computed to `rel` of its own magnitude (a net sum may cancel well
        # below the pair terms, so the bound sums them): the evaluation, plus the distance's rounding, which enters
        # r^-3 (energy, torque) and r^-4 (force) and turns r_hat: at most 5 times its relative size.
        e_tol, f_tol, t_tol = 0.0, np.full(n, fixed), np.full(n, fixed)
        for i in range(n):
            for j in range(i + 1, n):
                r = units.length_to_omm(RADIUS * np.linalg.norm(x_nat[i] - x_nat[j]))
                rel = arith + 5 * coordinate_error(coordinate, eps) / r
                pair = [i, j]
                e_tol += rel * abs(dipole_energy(x_nat[pair], m_nat[pair])) * e_scale
                f_tol[pair] += rel * np.linalg.norm(dipole_forces(x_nat[pair], m_nat[pair]), axis=1) * f_scale
                t_tol[pair] += rel * np.linalg.norm(dipole_torques(x_nat[pair], m_nat[pair]), axis=1) * e_scale
        return e_tol, f_tol, t_tol
    if term in ("contact", "table"):
        # Hertz: F ~ delta^1.5, U ~ delta^2.5, so the overlap's resolution enters 1.5 (2.5) times
        if term == "contact":
            deltas = np.repeat([o * diameter for o in PAIR_OVERLAPS], 2) if energy > 0 else np.full(n, np.inf)
        else:
            deltas = np.maximum(units.length_to_omm(RADIUS) - x_mm[:, 2], 0)
            deltas[deltas == 0] = np.inf
        relative = hertz_error(deltas, coordinate, diameter, eps) + arith
        return (2.5 * relative[np.isfinite(deltas)].max(initial=0) * abs(energy) + fixed,
                1.5 * relative * np.linalg.norm(force, axis=1) + fixed, np.full(n, fixed))
    # gravity (m g z per sphere) and field (-m.B per sphere): one product per sphere, summed
    e_terms = abs(energy) + (np.abs(force).sum() * np.abs(x_mm).max() if term == "gravity" else
                             np.linalg.norm(torque, axis=1).sum())
    return (arith * e_terms, arith * np.linalg.norm(force, axis=1) + fixed,
            arith * np.linalg.norm(torque, axis=1) + fixed)


@pytest.mark.parametrize("name", CONFIGURATIONS)
@pytest.mark.parametrize("precision", PRECISIONS)
def test_energies_forces_torques_match_reference(static_simulations, precision, name):
    x, m = configuration(name)
    assembly = SphereAssembly.from_natural(x, m, RADIUS, REMANENCE, allowed_overlap=0.05 * RADIUS)
    for key in ("Reference", precision):
        simulation = static_simulations[key]
        simulation.magnet_system.set_state(simulation.context, assembly)
    terms = static_simulations["Reference"].magnet_system.force_groups
    assert set(terms) == {"dipole", "contact", "gravity", "field", "table"}
    touching = name.startswith("contacts")
    for term in terms:
        reference = group_state(static_simulations["Reference"], term)
        energy, force, torque = group_state(static_simulations[precision], term)
        e_tol, f_tol, t_tol = tolerances(term, precision, x, m, reference,
                                         static_simulations['Reference'].magnet_system.units)
        if term in ("contact", "table") and not touching:
            assert reference[0] == 0 and energy == 0 and np.all(force == 0)   # no overlap: exactly nothing
            continue
        assert abs(energy - reference[0]) <= e_tol, (term, energy, reference[0], e_tol)
        assert np.all(np.linalg.norm(force - reference[1], axis=1) <= f_tol), (term, force - reference[1], f_tol)
        assert np.all(np.linalg.norm(torque - reference[2], axis=1) <= t_tol), (term, torque - reference[2], t_tol)


# ------------------------------------------------------------------------------------------ ring run
RING_N, RING_PERIODS = 8, 2.0
#: |Omega N^2 / Omega N^2 (Reference) - 1| and the run's relative energy drift, per precision, with the measured
#: values (N = 8, NdFeB contacts, eps = 0.02, two periods, benchmarks/opencl_precision.py):
RING_BOUNDS = {
    # only OpenCL's fixed-point force sums (2^-32 N, ~1e-10 of the 5 N contact forces) differ from Reference:
    # measured 2e-9 and a drift of 2.6e-10 as on Reference; the drift bound is the engine's dt^2 bound (1e-6)
    "double": (1e-7, 1e-6),
    # float32 forces (~1e-6 relative) integrated in float64: measured 2e-7 (4e-7 at N = 20); the energies read back
    # are float32 sums of the 28 pair terms, resolved to ~1e-6: measured drift 3e-7
    "mixed": (1e-5, 1e-5),
    # float32 integration rounds every x + v dt: measured 7e-7 here, growing about as N^3 (2e-5 at N = 20, which is
    # why omm_magnets.precision refuses single for the ring); bound: half the scene's 2e-4 accuracy. Drift 1.3e-6
    "single": (1e-4, 1e-5),
}
#: The ring scene's acceptance band against its normal modes (tests/test_ring_dynamics.py).
MODES_TOLERANCE = 5e-3


def ring_run(out, platform, precision=None):
    from omm_magnets.runs.ring import run_ring
    from omm_magnets.systems.ring import RingScene
    scene = RingScene(RING_N, amplitude=0.02)
    # precision_policy=False: single is refused for the ring by default (omm_magnets.precision); here its error is
    # measured, which is what the policy rests on
    return run_ring(scene, out, periods=RING_PERIODS, dt=0.4 * scene.contact_time, platform=platform,
                    precision=precision, progress=False, dipole_engine="custom", precision_policy=False)


@pytest.fixture(scope="module")
def ring_reference(tmp_path_factory):
    return ring_run(tmp_path_factory.mktemp("ring-reference"), "Reference")


# mixed (the policy's default) in the default run; double is also covered there by the fallback test's ring
@pytest.mark.parametrize("precision", [pytest.param("single", marks=pytest.mark.slow), "mixed",
                                       pytest.param("double", marks=pytest.mark.slow)])
def test_ring_run_on_opencl_matches_the_reference_run(opencl, ring_reference, tmp_path, precision):
    summary = ring_run(tmp_path, "OpenCL", precision)
    assert summary["parameters"]["platform"] == "OpenCL" and summary["parameters"]["precision"] == precision
    result, reference = summary["results"], ring_reference["results"]
    frequency_bound, drift_bound = RING_BOUNDS[precision]
    assert result["Omega_N2"] == pytest.approx(reference["Omega_N2"], rel=frequency_bound)
    assert result["relative_energy_drift"] < drift_bound
    assert abs(result["relative_difference_modes"]) < MODES_TOLERANCE


# ------------------------------------------------------------------------------------------ dissipative run
MU, V_SLIDE, V_CLOSE, G, RESTITUTION = 0.3, 0.1, 0.1, 9.81, 0.5
SOFT = 1e-3                                      # contact 1e-3 x NdFeB: dt 1e-5 resolves the collision (~60 steps)
DT_DISSIPATIVE = 1e-5
#: Per precision: bound on |v / (5/7 v0) - 1| of the rolling sphere and on |v - v_ref| / v0 of every sphere.
DISSIPATIVE_BOUNDS = {
    # the friction impulse passes the fixed-point sums (2^-32 N of a 2.5 mN friction force: 1e-7); float32 forces
    # (mixed) are 1e-6 of the impulses; measured at dt 2e-6: 9e-9 (double), 8e-8 (mixed) and 7e-8 / 1e-6 vs Reference
    "double": (1e-6, 1e-5),
    "mixed": (1e-6, 1e-5),
    # float32 velocities and positions, rounded at each of the ~1500 steps (1500 eps = 1e-4 if they all added up);
    # measured 4e-5 and 1.6e-4 at dt 2e-6 (7300 steps)
    "single": (1e-3, 1e-3),
}


def dissipative_system():
    """Three spheres resting on a frictional table under gravity, no dipoles: sphere 0 slides alone (it must end
    rolling at 5/7 of its speed), spheres 1 and 2 close on each other at 0.1 m/s and collide with restitution 0.5."""
    k = SOFT * units.hertz_stiffness(RADIUS)
    probe = SphereAssembly([[0, 0, RADIUS]], [[0, 0, 1]], RADIUS, REMANENCE)
    rest = RADIUS - (probe.units.mass * G / (math.sqrt(2) * k)) ** (2 / 3)   # static overlap: no bouncing
    positions = [[0, 20 * RADIUS, rest], [-1.02 * RADIUS, 0, rest], [1.02 * RADIUS, 0, rest]]
    velocities = [[V_SLIDE, 0, 0], [V_CLOSE / 2, 0, 0], [-V_CLOSE / 2, 0, 0]]
    assembly = SphereAssembly(positions, [[0, 0, 1]] * 3, RADIUS, REMANENCE, velocities=velocities)
    k_table = default_table_stiffness(RADIUS, k)
    return build_system(assembly, [HertzContact(k), Gravity(G), Table(k_table), TableFriction(MU, k_table),
                                   ContactDamping(RESTITUTION, k)],
                        EngineOptions(dipole_engine="custom", integrator="custom"))


def dissipative_run(platform, precision=None):
    """Final state, energies sampled 10 times, and the initial energy of 1.5 slip times (Coulomb: 2 v0 / 7 mu g)."""
    simulation = simulation_on(dissipative_system(), platform, precision, dt=DT_DISSIPATIVE)
    msys = simulation.magnet_system
    if platform == "OpenCL":
        assert msys.dissipative          # the CustomIntegrator's Rayleigh groups and slot particles are in use
    steps = int(1.5 * 2 * V_SLIDE / (7 * MU * G) / DT_DISSIPATIVE)
    energies = [msys.energies(simulation.context)["total"]]
    for _ in range(10):
        simulation.step(steps // 10)
        energies.append(msys.energies(simulation.context)["total"])
    return msys.read_state(simulation.context), np.array(energies), msys


@pytest.fixture(scope="module")
def dissipative_reference():
    return dissipative_run("Reference")


@pytest.mark.parametrize("precision", [pytest.param("single", marks=pytest.mark.slow), "mixed",
                                       pytest.param("double", marks=pytest.mark.slow)])
def test_dissipative_run_on_opencl(opencl, dissipative_reference, precision):
    state, energies, msys = dissipative_run("OpenCL", precision)
    reference, reference_energies, _ = dissipative_reference
    rolling_bound, state_bound = DISSIPATIVE_BOUNDS[precision]
    # the sliding sphere ends rolling without slip at 5/7 of its speed (exact stick-slip impulse)
    assert state.velocities[0, 0] == pytest.approx(5 / 7 * V_SLIDE, rel=rolling_bound)
    assert state.angular_velocities[0, 1] * RADIUS == pytest.approx(5 / 7 * V_SLIDE, rel=rolling_bound)
    # every sphere where the Reference run puts it, collision included
    np.testing.assert_allclose(state.velocities, reference.velocities, rtol=0, atol=state_bound * V_SLIDE)
    np.testing.assert_allclose(state.angular_velocities * RADIUS, reference.angular_velocities * RADIUS, rtol=0,
                               atol=state_bound * V_SLIDE)
    assert state.velocities[2, 0] - state.velocities[1, 0] > 0          # the pair has bounced apart
    # the energy only falls (beyond the float32 resolution of the energies read back, 1e-6 of them) ...
    assert np.all(np.diff(energies) <= 1e-6 * abs(energies[0]))
    # ... by at least the sliding sphere's 2/7 of its kinetic energy, and as on Reference
    lost, lost_reference = energies[0] - energies[-1], reference_energies[0] - reference_energies[-1]
    assert lost > (2 / 7) * 0.5 * msys.units.mass * V_SLIDE**2
    assert lost == pytest.approx(lost_reference, rel=state_bound)


# ------------------------------------------------------------------------------------------ native-force fallback
def fallback_system(dipole_engine, **options):
    """The ring of the ring run through the public builder (the same kernels as its double run)."""
    from omm_magnets.systems.ring import RingScene
    scene = RingScene(RING_N, amplitude=0.02)
    return build_system(scene.assembly(), scene.terms(),
                        EngineOptions(dipole_engine=dipole_engine, integrator="custom", **options), scene="ring")


def test_auto_engine_runs_the_custom_forces_on_opencl(opencl):
    msys = fallback_system("auto")
    simulation = create_simulation(msys, dt=2e-6, platform="OpenCL", precision="double")
    used = simulation.magnet_system
    assert used.dipole_engine == "custom"
    names = {force.getName(): force for force in used.system.getForces()}
    assert isinstance(names["dipole"], openmm.CustomCompoundBondForce)
    assert isinstance(names["contact"], openmm.CustomBondForce)
    integrate(simulation, 400, progress=False)
    reference = create_simulation(fallback_system("auto"), dt=2e-6, platform="Reference")
    integrate(reference, 400, progress=False)
    moved = used.read_state(simulation.context)
    expected = reference.magnet_system.read_state(reference.context)
    assert np.abs(moved.velocities).max() > 1e-3          # the pinched ring moves
    # double precision on both; OpenCL's fixed-point force sums (2^-32 N of ~1 N) and the native forces (equal to
    # the custom ones to 1e-12) are all that differ: 1e-8 of the motion bounds it
    np.testing.assert_allclose(moved.positions, expected.positions, rtol=0, atol=1e-8 * RADIUS)
    np.testing.assert_allclose(moved.velocities, expected.velocities, rtol=0,
                               atol=1e-8 * np.abs(expected.velocities).max())


def test_native_engine_on_opencl_is_a_clear_error(opencl):
    from omm_magnets.native import native_available
    available, reason = native_available()
    if not available:
        pytest.skip(f"the native forces do not build here ({reason}): there is nothing for OpenCL to refuse")
    msys = fallback_system("native", platform="CPU")
    assert msys.dipole_engine == "native"
    with pytest.raises(InputError, match=r"native[\s\S]*OpenCL"):
        create_simulation(msys, dt=2e-6, platform="OpenCL")
    with pytest.raises(InputError, match=r"native[\s\S]*OpenCL"):
        fallback_system("native", platform="OpenCL")
