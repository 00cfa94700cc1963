"""Dynamics of the DEM contact (omm_magnets.granular) one mechanism at a time, and of the cylinder scene
(systems/cylinder.py, runs/cylinder.py).

Textbook answers: a sphere held on the table by static friction under a steady tangential load below mu F_n sits
at the spring's displacement F / k_t and does not creep; above mu F_n it slides with friction mu F_n; a sphere on an
incline rolls at (5/7) g sin(theta) when mu >= (2/7) tan(theta) and slides at g (sin(theta) - mu cos(theta))
otherwise; a sphere thrown at the table or at another sphere rebounds with the requested restitution. Soft contacts
(E = 1e7 Pa) keep each run short; the answers do not depend on the stiffness.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import openmm
import pytest

from omm_magnets import granular, units
from omm_magnets.assembly import SphereAssembly
from omm_magnets.engine import EngineOptions, build_system, create_simulation
from omm_magnets.terms import ForceTerm, HertzContact, Table

A = 3e-3
B = 1.195
RHO = 7500.0
E_SOFT = 1e7                  # Pa, soft
K = granular.pair_hertz_constant(A, E_SOFT)
K_TABLE = granular.table_hertz_constant(A, E_SOFT)
G = 9.81
OPTIONS = EngineOptions(platform="Reference")


@dataclass(frozen=True)
class UniformForce(ForceTerm):
    """A constant force (N) on the centres of ``spheres``: tilted gravity, a press, a tangential drive."""

    force: tuple = (0.0, 0.0, 0.0)
    spheres: tuple = (0,)
    name: ClassVar[str] = "test_uniform_force"
    group: ClassVar[int] = 20

    def forces(self, context):
        f = openmm.CustomExternalForce("-(fx*x + fy*y + fz*z)")
        for name in ("fx", "fy", "fz"):
            f.addPerParticleParameter(name)
        for i in self.spheres:
            f.addParticle(int(i), [float(value) for value in self.force])   # N = internal units
        return [f]


def mass():
    return 4.0 / 3.0 * math.pi * A**3 * RHO


def simulate(positions, terms, dt, steps, velocities=None, spins=None, clamped=(), every=1):
    """Run and return (times, centre positions, centre velocities, angular velocities) SI every ``every`` steps."""
    n = len(positions)
    assembly = SphereAssembly(np.asarray(positions, float), np.tile([1.0, 0, 0], (n, 1)), A, B, RHO,
                              velocities=velocities, angular_velocities=spins, clamped=clamped,
                              allowed_overlap=0.5 * A)
    simulation = create_simulation(build_system(assembly, terms, OPTIONS), dt=dt)
    out = []
    for step in range(0, steps + 1, every):
        if step:
            simulation.step(every)
        state = simulation.context.getState(getPositions=True, getVelocities=True)
        x = state.getPositions(asNumpy=True)._value
        v = state.getVelocities(asNumpy=True)._value
        out.append((simulation.time, x[:n] * units.OMM_LENGTH, v[:n] * units.OMM_VELOCITY,
                    v[n:2 * n] / units.OMM_TIME))
    t, x, v, w = (np.array(column) for column in zip(*out))
    return t, x, v, w


def resting_height():
    """Centre height of a sphere resting on the table under its weight: a - (m g / k_t)^(2/3)."""
    return A - (mass() * G / K_TABLE) ** (2 / 3)


def dem(mu, restitution=0.5, table=True):
    return granular.GranularContact(E_SOFT, restitution, mu, table=table)


def shear_stiffness_at_rest():
    """k_t = 8 G* a_c of a sphere resting on the table under its weight, N/m."""
    depth = A - resting_height()
    return 8 * granular.effective_shear_modulus(E_SOFT) * math.sqrt(A * depth)


# ----------------------------------------------------------------------------------------- stick and slip
def held_sphere(load_fraction, mu, steps, dt=2e-5):
    """A sphere resting on the table under its weight, pulled along +x at its centre by ``load_fraction mu m g``
    and given the torque ``-a F y`` that makes the friction alone hold it (no rolling: the contact point must stick
    or slip). The torque is a force ``a F`` (N mm) along +z on the orientation particle (dipole along +x)."""
    m = mass()
    force = load_fraction * mu * m * G
    terms = [Table(K_TABLE), dem(mu), WeightForce((0.0, 0.0, -m * G), (0,)),
             UniformForce((force, 0.0, 0.0), (0,)), TorqueForce((0.0, 0.0, units.length_to_omm(A) * force), (1,))]
    return simulate([[0.0, 0.0, resting_height()]], terms, dt, steps, every=50), force


@dataclass(frozen=True)
class WeightForce(UniformForce):
    name: ClassVar[str] = "test_weight"
    group: ClassVar[int] = 21


@dataclass(frozen=True)
class TorqueForce(UniformForce):
    name: ClassVar[str] = "test_torque"
    group: ClassVar[int] = 22


def test_a_tangential_spring_sticks_below_mu_n_without_creeping():
    """Load 0.5 mu m g for 0.2 s (about 40 periods of the tangential spring): the contact point settles at the
    spring's stretch xi = F / k_t and stays there. Force and torque are both balanced by the friction alone, so
    m x + (I/a) theta = 0 and xi = x - a theta = (1 + m a^2 / I) x: the centre sits at the closed form
    F / (3.5 k_t). The
    history-free law this replaced crept at ~(zeta - 1) (F/m) dt = 9e-5 m/s here: its centre would move by 2e-5 m
    in the window below, 8e4 times what is allowed."""
    (t, x, v, w), force = held_sphere(0.5, 0.3, 10000)
    displacement = x[:, 0, 0] - x[0, 0, 0]
    rest = force / (3.5 * shear_stiffness_at_rest())
    # bounded by the spring: a damped oscillation about its rest, never beyond twice it
    assert np.max(np.abs(displacement)) < 2.0 * rest
    # not growing with time: the second half sits at the rest (1 %) and moves by < 5e-3 of it over 0.1 s. What it
    # does move is a residual acceleration of ~2e-8 F/m (not yet traced; 1e4 times below the old law's creep)
    late = t > 0.1
    assert np.mean(displacement[late]) == pytest.approx(rest, rel=0.01)
    assert np.ptp(displacement[late]) < 5e-3 * rest
    assert abs(v[-1, 0, 0]) < 5e-3 * rest / 0.1


def test_a_tangential_spring_slides_at_mu_n_above():
    """Load 2 mu m g: the contact slides and the friction is Coulomb's mu F_n, so the centre accelerates at
    (F - mu m g)/m = mu g (1 %: the normal damping's share of F_n while the contact vibrates)."""
    mu = 0.3
    (t, x, v, w), force = held_sphere(2.0, mu, 1000)
    late = t > 0.005
    acceleration = np.polyfit(t[late], v[late, 0, 0], 1)[0]
    assert acceleration == pytest.approx((force - mu * mass() * G) / mass(), rel=0.01)


# ------------------------------------------------------------------------------------------------ incline
@pytest.mark.parametrize("theta_deg, mu, rolls", [(20.0, 0.3, True), (20.0, 0.05, False)])
def test_sphere_on_an_incline_rolls_at_five_sevenths_below_the_friction_limit_and_slides_above(theta_deg, mu,
                                                                                              rolls):
    theta = math.radians(theta_deg)
    assert (mu >= 2 / 7 * math.tan(theta)) == rolls        # the friction limit mu_c = 0.104 at 20 degrees
    m = mass()
    # The incline is the table with gravity tilted: g cos(theta) into it, g sin(theta) along +x.
    h = A - (m * G * math.cos(theta) / K_TABLE) ** (2 / 3)
    terms = [Table(K_TABLE), dem(mu), UniformForce((m * G * math.sin(theta), 0.0, -m * G * math.cos(theta)))]
    dt, steps = 2e-5, 2000                                  # 40 ms: the sphere moves ~5 mm
    t, x, v, w = simulate([[0.0, 0.0, h]], terms, dt, steps, every=100)
    late = t > 0.005                                        # after the spring's first oscillations
    acceleration = np.polyfit(t[late], v[late, 0, 0], 1)[0]
    expected = 5 / 7 * G * math.sin(theta) if rolls else G * (math.sin(theta) - mu * math.cos(theta))
    # Rolling: the spring holds the static friction (2/7) m g sin(theta) at a constant stretch; sliding: mu F_n.
    # 2e-3: the residual tangential vibration over the fitted window.
    assert acceleration == pytest.approx(expected, rel=2e-3)
    slip = v[:, 0, 0] - A * w[:, 0, 1]                   # v + omega x (-a z), x component
    if rolls:
        assert abs(slip[-1]) < 1e-3 * v[-1, 0, 0]         # no creep: the contact point is at rest
    else:
        assert slip[-1] > 0.3 * v[-1, 0, 0]


# --------------------------------------------------------------------------------------------- restitution
@pytest.mark.parametrize("restitution", [0.3, 0.7])
def test_sphere_thrown_at_the_table_rebounds_with_the_requested_restitution(restitution):
    v0 = 0.5
    terms = [Table(K_TABLE), dem(0.3, restitution)]
    t, x, v, w = simulate([[0.0, 0.0, A + 1e-5]], terms, 1e-6, 3000, velocities=[[0.0, 0.0, -v0]], every=10)
    assert x[-1, 0, 2] > A                                 # separated again
    # No gravity: the speed after separation is constant; coeff_restitution's damping gives e at every speed (to
    # the accuracy of the step: 1 us against a contact time of ~0.5 ms).
    assert v[-1, 0, 2] / v0 == pytest.approx(restitution, rel=0.01)


@pytest.mark.parametrize("restitution", [0.3, 0.7])
def test_two_spheres_collide_with_the_requested_restitution(restitution):
    v0 = 0.5
    positions = [[0.0, 0.0, 0.0], [2 * A + 1e-5, 0.0, 0.0]]
    terms = [HertzContact(K), dem(0.3, restitution, table=False)]
    t, x, v, w = simulate(positions, terms, 1e-6, 3000, velocities=[[v0, 0, 0], [-v0, 0, 0]], every=10)
    separation_speed = v[-1, 1, 0] - v[-1, 0, 0]
    assert separation_speed / (2 * v0) == pytest.approx(restitution, rel=0.01)
    assert v[-1, :, 0].sum() == pytest.approx(0.0, abs=1e-12)     # momentum conserved


# ------------------------------------------------------------------------------------------- the cylinder
def test_energy_budget_of_a_short_cylinder_run_closes_to_the_integration_error(tmp_path):
    """magnetic + elastic + gravitational released = kinetic + dissipated, with the dissipated energy as the sum of
    the integrator's per-mechanism ledger: the closure is the integration error of the conservative part, second
    order in dt (measured: closure 5.0e-5 of the energy released at the scene's dt, 1.3e-5 at dt/2; the part of the
    dissipated energy no mechanism's ledger holds 1.4e-4 of it, 3.6e-5 at dt/2). Bounds of 3x the measured values:
    the run is deterministic, the margin is for the other platforms' and SIMD levels' round-off and the chaotic
    contacts amplifying it; a ledger that misses a mechanism or a force left out of the energy misses by 1e-2 or
    more."""
    from omm_magnets.runs import cylinder as run
    from omm_magnets.systems.cylinder import CylinderScene

    scene = CylinderScene(8, seed=12, straight=6, friction=0.3, restitution=0.5)
    summary = run.run_cylinder(scene, tmp_path / "short", duration=3000 * scene.suggested_dt(), report_interval=100,
                               progress=False)
    budget = summary["results"]["energy_budget"]
    mechanisms = {k: v for k, v in budget.items() if k.startswith("dissipated_") and k != "dissipated_total_J"}
    assert set(mechanisms) == {"dissipated_sphere_normal_damping_J", "dissipated_sphere_tangential_J",
                               "dissipated_table_normal_damping_J", "dissipated_table_tangential_J"}
    assert all(v >= 0 for v in mechanisms.values())
    assert budget["dissipated_total_J"] > 0
    assert budget["closure_relative"] < 1.5e-4
    assert abs(budget["unattributed_J"]) < 4e-4 * budget["dissipated_total_J"]


def test_the_contact_history_survives_a_checkpoint_bit_for_bit():
    """Run, checkpoint mid-run, resume in a new Context, compare with the uninterrupted run bit for bit; a Context
    given only the positions and velocities (no history) diverges, so the history is what the checkpoint kept."""
    from omm_magnets.systems.cylinder import CylinderScene

    scene = CylinderScene(8, seed=12, straight=6)
    msys = scene.build(EngineOptions(platform="Reference"))
    dt = scene.suggested_dt()
    first = create_simulation(msys, dt=dt)
    first.step(300)
    checkpoint = first.context.createCheckpoint()
    state = first.context.getState(getPositions=True, getVelocities=True)
    first.step(300)
    uninterrupted = first.context.getState(getPositions=True, getVelocities=True)
    ledger = first.energies()

    resumed = create_simulation(msys, dt=dt)
    resumed.context.loadCheckpoint(checkpoint)
    resumed.step(300)
    again = resumed.context.getState(getPositions=True, getVelocities=True)
    assert np.array_equal(again.getPositions(asNumpy=True)._value, uninterrupted.getPositions(asNumpy=True)._value)
    assert np.array_equal(again.getVelocities(asNumpy=True)._value,
                          uninterrupted.getVelocities(asNumpy=True)._value)
    assert resumed.energies() == ledger
    assert ledger["tangential_spring"] > 0 and ledger["dissipated_sphere_tangential"] > 0

    amnesic = create_simulation(msys, dt=dt)
    amnesic.context.setState(state)
    amnesic.step(300)
    lost = amnesic.context.getState(getVelocities=True).getVelocities(asNumpy=True)._value
    assert not np.array_equal(lost, uninterrupted.getVelocities(asNumpy=True)._value)


# ------------------------------------------------------------------------------------------- the stop rule
class _Scene:
    """The attributes StopRule reads."""

    def __init__(self, dissipation=True):
        self.n_spheres, self.dissipation = 100, dissipation   # the clamp (n - 2) beyond every count below

    def stall_time(self):
        return 0.2

    def rest_kinetic_energy(self):
        return 1e-6


def test_the_stall_rule_waits_for_a_seed_that_accelerates_from_rest_and_stops_one_at_rest():
    from omm_magnets.runs.cylinder import StopRule

    # a seed that winds 2 spheres and then waits 0.3 s (longer than stall_time) before rolling on: it is
    # accelerating from rest (kinetic energy rising through the rest level), so the rule must not stop it
    waiting = StopRule(_Scene())
    times = np.arange(0.0, 0.6, 0.0025)
    for now in times:
        count = 38 if now < 0.05 else (40 if now < 0.35 else 40 + int((now - 0.35) * 100))
        kinetic = 5e-6 if now < 0.05 else (1e-7 + 1e-4 * (now - 0.05) ** 2)
        assert not waiting.observe(count, now, kinetic), now
    # the same seed coming to rest instead: stopped once stall_time without winding and a quarter of it at rest
    resting = StopRule(_Scene())
    stopped = None
    for now in times:
        count = 38 if now < 0.05 else 40
        kinetic = 5e-6 if now < 0.1 else 1e-9
        if resting.observe(count, now, kinetic):
            stopped = now
            break
    assert stopped == pytest.approx(0.25, abs=0.003) and resting.reason == "stalled"
    # without dissipation nothing comes to rest: never stopped on a stall
    conservative = StopRule(_Scene(dissipation=False))
    assert not any(conservative.observe(40, now, 1e-9) for now in times)


@pytest.mark.slow
def test_regression_a_tight_seed_stalls(tmp_path):
    """N = 4 is below the exact energetics' threshold (4.21): winding costs energy, the seed cannot roll, and the
    run ends itself on the stall rule well before its duration. Under the DEM contact the seed rattles down slowly
    (translational kinetic energy still ~1e-7 J, the rest threshold, at 1 s; measured stop at 1.47 s, and at 2.30 s
    since the contact with the clamped chain end is damped with the free sphere's mass as m*, the clamped one being
    an infinite mass, omm_magnets.granular), so the run is given 4 s and must end itself a quarter of it before its
    end."""
    from omm_magnets.runs import cylinder as run
    from omm_magnets.systems.cylinder import CylinderScene

    scene = CylinderScene(4, seed=12, straight=10)
    summary = run.run_cylinder(scene, tmp_path / "stall", duration=4.0, progress=False)
    r = summary["results"]
    assert not r["rolled"] and r["stalled"] and r["v_inf_m_s"] is None
    assert r["stop_rule"] == "stalled" and r["ending"] == "stalled"
    assert summary["duration_s"] < 3.0


@pytest.mark.slow
def test_the_stall_rule_lets_the_default_seed_wait_and_roll(tmp_path):
    """The default scene (N = 12, P = 36, M = 80) waits with two spheres wound for about the stall time before it
    rolls (measured: 23 wound in 0.8 s): the stop rule must not end it. Run to 0.6 s, longer than stall_time (0.23 s)
    plus that wait, and require that it was not stopped and rolled."""
    from omm_magnets.runs import cylinder as run
    from omm_magnets.systems.cylinder import CylinderScene

    scene = CylinderScene(12)
    assert scene.stall_time() < 0.3
    summary = run.run_cylinder(scene, tmp_path / "wait", duration=0.6, progress=False)
    r = summary["results"]
    assert r["stop_rule"] == "duration reached" and not r["stalled"]
    assert r["rolled"]
