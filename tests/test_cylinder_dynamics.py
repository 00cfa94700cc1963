"""Dynamics of the granular terms one mechanism at a time, and of the cylinder scene (omm_magnets.granular,
systems/cylinder.py, runs/cylinder.py).

Textbook answers: a sphere on an incline rolls at (5/7) g sin(theta) when mu >= (2/7) tan(theta) and slides at
g (sin(theta) - mu cos(theta)) otherwise; a sphere pressed on a fixed sphere and driven tangentially rolls around it
while the friction it needs, (2/7) F_t, is below mu F_n, and slips at mu F_n above; a sphere thrown at the table or
at another sphere rebounds with the requested restitution. Soft contacts (1e6 N/m^1.5) keep each run short; the
answers do not depend on the stiffness.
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
from omm_magnets.terms import Clamp, ForceTerm, HertzContact, Table

A = 3e-3
B = 1.195
RHO = 7500.0
K = 1e6                       # N/m^1.5, soft
K_TABLE = math.sqrt(2) * K
G = 9.81
OPTIONS = EngineOptions(platform="Reference", dipole_engine="custom")


@dataclass(frozen=True)
class UniformForce(ForceTerm):
    """A constant force (N) on the centres of ``spheres``: tilted gravity, a press, a tangential drive."""

    force: tuple = (0.0, 0.0, 0.0)
    spheres: tuple = (0,)
    name: ClassVar[str] = "test_uniform_force"
    group: ClassVar[int] = 20

    def forces(self, context):
        f = openmm.CustomExternalForce("-(fx*x + fy*y + fz*z)")
        for name, value in zip(("fx", "fy", "fz"), self.force):
            f.addGlobalParameter(name, float(value))   # N = internal units
        for i in self.spheres:
            f.addParticle(int(i), [])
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


# ------------------------------------------------------------------------------------------------ incline
@pytest.mark.parametrize("theta_deg, mu, rolls", [(20.0, 0.3, True), (20.0, 0.05, False)])
def test_sphere_on_an_incline_rolls_at_five_sevenths_below_the_friction_limit_and_slides_above(theta_deg, mu,
                                                                                              rolls):
    theta = math.radians(theta_deg)
    assert (mu >= 2 / 7 * math.tan(theta)) == rolls        # the friction limit mu_c = 0.104 at 20 degrees
    m = mass()
    # The incline is the table with gravity tilted: g cos(theta) into it, g sin(theta) along +x.
    h = A - (m * G * math.cos(theta) / K_TABLE) ** (2 / 3)
    terms = [Table(K_TABLE), granular.RelaxedTableFriction(mu, K_TABLE),
             UniformForce((m * G * math.sin(theta), 0.0, -m * G * math.cos(theta)))]
    dt, steps = 2e-5, 2000                                  # 40 ms: the sphere moves ~5 mm
    t, x, v, w = simulate([[0.0, 0.0, h]], terms, dt, steps, every=100)
    acceleration = np.polyfit(t, v[:, 0, 0], 1)[0]
    expected = 5 / 7 * G * math.sin(theta) if rolls else G * (math.sin(theta) - mu * math.cos(theta))
    # The sliding branch is exact; in rolling the stick impulse removes 1/zeta of the slip a step, so the contact
    # creeps at the constant slip (zeta - 1) g sin(theta) dt (below); the table contact starts in equilibrium:
    # 1e-3 is far above what either changes in the acceleration.
    assert acceleration == pytest.approx(expected, rel=1e-3)
    slip = v[:, 0, 0] - A * w[:, 0, 1]                   # v + omega x (-a z), x component
    if rolls:
        creep = (granular.DEFAULT_RELAXATION - 1) * G * math.sin(theta) * dt
        assert np.abs(slip[1:]).max() < 1.5 * creep      # a constant creep (not growing): rolling
        assert abs(slip[-1]) < 3e-3 * v[-1, 0, 0]
    else:
        assert slip[-1] > 0.3 * v[-1, 0, 0]


# ------------------------------------------------------------------------------------ two spheres in contact
def pressed_pair(f_press, f_tangential, mu, steps=100, dt=2e-5):
    """Sphere 1 pressed against the clamped sphere 0 by ``f_press`` (N, along -x) and driven by ``f_tangential``
    along +y at its centre. Returns the friction force on it (N), from its spin: the only torque is the friction's,
    ``I d omega / dt = (r/2) f``, and the final slip of the contact point (m/s)."""
    m = mass()
    overlap = (f_press / K) ** (2 / 3)
    positions = [[0.0, 0.0, 0.0], [2 * A - overlap, 0.0, 0.0]]
    terms = [HertzContact(K), Clamp((0,)), granular.PairFriction(mu, K, band=(1,)),
             UniformForce((-f_press, f_tangential, 0.0), (1,))]
    t, x, v, w = simulate(positions, terms, dt, steps, clamped=(0,), every=5)
    # Steps 20 to 100 (2 ms): after the stick has set in (the relaxed impulse needs a few steps) and before the
    # sphere has turned more than ~0.1 rad around sphere 0.
    spin_rate = np.polyfit(t[4:], w[4:, 1, 2], 1)[0]
    inertia = 0.4 * m * A**2
    lever = 0.5 * np.linalg.norm(x[4:, 1] - x[4:, 0], axis=1).mean()
    slip = granular.pair_slip(v[-1, 0], v[-1, 1], w[-1, 0], w[-1, 1], x[-1, 0], x[-1, 1])
    # The fixed forces' component along the path (it turns by the angle phi around sphere 0), and the friction
    # that rolling without slip needs for it: m a = F - f, I a / l^2 = f.
    phi = np.arctan2(x[4:, 1, 1], x[4:, 1, 0]).mean()
    drive = f_tangential * math.cos(phi) + f_press * math.sin(phi)
    rolling_friction = drive * (inertia / lever**2) / (m + inertia / lever**2)
    # The normal load is the Hertz force, below the press once the sphere moves (centripetal m v^2 / r).
    normal = (K * np.clip(2 * A - np.linalg.norm(x[4:, 1] - x[4:, 0], axis=1), 0, None) ** 1.5).mean()
    return inertia * spin_rate / lever, float(np.linalg.norm(slip)), rolling_friction, normal


def test_two_spheres_stick_below_mu_n_and_slip_above():
    m, mu, f_press, dt = mass(), 0.1, 0.5, 2e-5
    # Below: a free sphere driven at its centre rolls around the fixed one; sticking needs (2/7) F_t <= mu F_n.
    f_t = 0.5 * 3.5 * mu * f_press
    friction, slip, needed, normal = pressed_pair(f_press, f_t, mu, dt=dt)
    # (2/7) F_t up to the lever r/2 < a and the turn of the path (``needed``: 8 % more here); 3 %: the drive
    # grows by ~8 % across the window, and a line fitted to the spin and the mean angle weigh it differently.
    assert needed == pytest.approx(2 / 7 * f_t, rel=0.1)
    assert friction == pytest.approx(needed, rel=0.03)
    assert friction < mu * f_press
    # Sticking: the contact creeps at about (2 zeta - 1) (F_t / m) dt (1/(2 zeta) of the slip removed a step against
    # a fixed partner), small against the 0.6 m/s the sphere reaches.
    creep = (2 * granular.DEFAULT_RELAXATION - 1) * f_t / m * dt
    assert slip < 1.5 * creep
    # Above: the friction saturates at mu F_n and the contact slides.
    f_t = 2.0 * 3.5 * mu * f_press
    friction, slip, needed, normal = pressed_pair(f_press, f_t, mu, dt=dt)
    assert needed > mu * normal
    # mu times the Hertz load, averaged over the window (2 %: the load falls by ~15 % across it).
    assert friction == pytest.approx(mu * normal, rel=0.02)
    assert slip > 10 * creep


# --------------------------------------------------------------------------------------------- restitution
@pytest.mark.parametrize("restitution", [0.3, 0.7])
def test_sphere_thrown_at_the_table_rebounds_with_the_requested_restitution(restitution):
    v0 = 0.5
    terms = [Table(K_TABLE), granular.TableDamping(restitution, K_TABLE)]
    t, x, v, w = simulate([[0.0, 0.0, A + 1e-4]], terms, 2e-6, 3000, velocities=[[0.0, 0.0, -v0]], every=10)
    assert x[-1, 0, 2] > A                                 # separated again
    # No gravity: the speed after separation is constant; Tsuji damping gives e independent of v0 (to the
    # accuracy of the step: dt = 2 us against a contact time of ~170 us).
    assert v[-1, 0, 2] / v0 == pytest.approx(restitution, rel=0.01)


@pytest.mark.parametrize("restitution", [0.3, 0.7])
def test_two_spheres_collide_with_the_requested_restitution(restitution):
    v0 = 0.5
    positions = [[0.0, 0.0, 0.0], [2 * A + 1e-4, 0.0, 0.0]]
    terms = [HertzContact(K), granular.BandContactDamping(restitution, K, band=(1,))]
    t, x, v, w = simulate(positions, terms, 2e-6, 3000, velocities=[[v0, 0, 0], [-v0, 0, 0]], every=10)
    separation_speed = v[-1, 1, 0] - v[-1, 0, 0]
    assert separation_speed / (2 * v0) == pytest.approx(restitution, rel=0.01)
    assert v[-1, :, 0].sum() == pytest.approx(0.0, abs=1e-12)     # momentum conserved


# ------------------------------------------------------------------------------------------- the cylinder
def test_energy_budget_of_a_short_cylinder_run_closes_to_one_percent(tmp_path):
    from omm_magnets.runs import cylinder as run
    from omm_magnets.systems.cylinder import CylinderScene

    scene = CylinderScene(8, seed=12, straight=6, friction=0.3, restitution=0.5)
    summary = run.run_cylinder(scene, tmp_path / "short", duration=400 * scene.suggested_dt(), report_interval=1,
                               progress=False)
    budget = summary["results"]["energy_budget"]
    # Each mechanism's energy from its own impulse at every step; what they leave out (cross terms of mechanisms
    # acting on the same sphere in one step, and the trapezoid rule) must be below 1 % of the energy dissipated.
    assert budget["dissipated_total_J"] > 0
    assert abs(budget["unattributed_J"]) < 0.01 * budget["dissipated_total_J"]


@pytest.mark.slow
def test_regression_a_tight_seed_stalls(tmp_path):
    """N = 4 is below the exact energetics' threshold (4.21): winding costs energy, the seed cannot roll, and the
    run ends itself on the stall rule well before its duration."""
    from omm_magnets.runs import cylinder as run
    from omm_magnets.systems.cylinder import CylinderScene

    scene = CylinderScene(4, seed=12, straight=10)
    summary = run.run_cylinder(scene, tmp_path / "stall", duration=0.5, dt=2e-5, progress=False)
    r = summary["results"]
    assert not r["rolled"] and r["stalled"] and r["v_inf_m_s"] is None
    assert summary["duration_s"] < 0.5
