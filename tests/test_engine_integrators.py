"""The engine's choice of integrator: the native one-call step against the CustomIntegrator, through
:class:`omm_magnets.engine.EngineOptions`, on the force sets the scenes use.

Both integrators perform the same operations in the same order in double precision, so their trajectories agree to
round-off that grows slowly with the number of steps (a few 1e-12 of the motion after 1000 steps here).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

from omm_magnets.assembly import SphereAssembly
from omm_magnets.engine import EngineOptions, build_system, create_simulation
from omm_magnets.errors import InputError
from omm_magnets.systems.geometry import ring_of_spheres
from omm_magnets.systems.ring import RingScene
from omm_magnets.terms import (Clamp, ContactDamping, Dipoles, Drag, ForceTerm, Gravity, HertzContact, Table,
                               TableFriction, UniformField)

pytestmark = pytest.mark.usefixtures("native_plugin")      # skip without a toolchain, fail if the build fails
#: Round-off after 1000 steps, relative to the largest displacement or velocity: measured ~1e-13.
ROUND_OFF = 1e-10


def falling_cluster():
    """Eight spheres over a table, two of them touching it, one clamped: every 3D term at once."""
    centres, directions = ring_of_spheres(8)
    centres = centres * 1.05
    centres[:, 2] = 1.0 + 0.1 * np.arange(8)       # natural units: sphere 0 just touches the table
    spins = np.zeros((8, 3))
    spins[3] = (0.0, 40.0, 10.0)
    assembly = SphereAssembly.from_natural(centres, directions, 3e-3, 1.195, angular_velocities=spins,
                                           velocities=np.tile([0.05, 0.0, -0.1], (8, 1)))
    k = 4.4e6
    return assembly, [Dipoles(), HertzContact(k), Gravity(9.81), UniformField((0.0, 0.0, 0.002)), Table(k),
                      TableFriction(0.4, k), ContactDamping(0.6, k), Clamp((5,)), Drag(3.0)]


def trajectories(assembly, terms, dt, steps, platform="CPU"):
    result = {}
    for integrator in ("native", "custom"):
        msys = build_system(assembly, terms, EngineOptions(platform, integrator=integrator))
        assert msys.parameters["integrator"] == integrator
        simulation = create_simulation(msys, dt=dt)
        simulation.step(steps)
        state = msys.read_state(simulation.context)
        result[integrator] = (state, msys.energies(simulation.context))
    return result


def assert_same_motion(result, start):
    native, custom = result["native"][0], result["custom"][0]
    scale = np.abs(native.positions - start.positions).max()
    assert scale > 0, "nothing moved: the comparison would prove nothing"
    np.testing.assert_allclose(native.positions, custom.positions, rtol=0, atol=ROUND_OFF * scale)
    np.testing.assert_allclose(native.directions, custom.directions, rtol=0, atol=ROUND_OFF)
    v = np.abs(custom.velocities).max()
    np.testing.assert_allclose(native.velocities, custom.velocities, rtol=0, atol=ROUND_OFF * v)
    w = np.abs(custom.angular_velocities).max()
    np.testing.assert_allclose(native.angular_velocities, custom.angular_velocities, rtol=0, atol=ROUND_OFF * w)


@pytest.mark.parametrize("platform", ["Reference", "CPU"])
def test_ring_scene_moves_alike_on_both_integrators(platform):
    scene = RingScene(12, contact_stiffness=4.4e6)
    result = trajectories(scene.assembly(), scene.terms(), 2e-5, 1000, platform)
    assert_same_motion(result, scene.assembly())
    assert result["native"][1]["total"] == pytest.approx(result["custom"][1]["total"], rel=1e-10)


def test_every_3d_term_with_dissipation_moves_alike_on_both_integrators():
    assembly, terms = falling_cluster()
    result = trajectories(assembly, terms, 2e-6, 1000)
    assert_same_motion(result, assembly)
    native = result["native"][0]
    np.testing.assert_array_equal(native.positions[5], assembly.positions[5])        # the clamp holds
    # every energy term (each conservative term, the two kinetic ones) the same on both integrators: the same
    # operations in the same order, so round-off of the largest term (ROUND_OFF as for the motion)
    native_energies, custom_energies = result["native"][1], result["custom"][1]
    terms = [name for name in custom_energies if name in native_energies]
    scale = max(abs(custom_energies[name]) for name in terms)
    assert {"dipole", "contact", "gravity", "table", "kinetic_translational", "kinetic_rotational"} <= set(terms)
    for name in terms:
        assert native_energies[name] == pytest.approx(custom_energies[name], rel=0, abs=ROUND_OFF * scale), name


def test_auto_takes_the_native_step_where_it_carries_every_term():
    assembly, terms = falling_cluster()
    assert build_system(assembly, terms, EngineOptions("CPU")).native_integrator
    native = build_system(assembly, terms, EngineOptions("CPU"))
    custom = build_system(assembly, terms, EngineOptions("CPU", integrator="custom"))
    # the native step computes friction and damping itself: no slot particles, no Rayleigh groups
    assert native.system.getNumParticles() == 2 * assembly.n_spheres and not native.dissipative
    assert custom.system.getNumParticles() == 3 * assembly.n_spheres and custom.dissipative


@dataclass(frozen=True)
class ViscousSlip(ForceTerm):
    """A dissipative term the native kernel does not know (as a new granular law would be)."""

    rate: float = 1.0
    name: ClassVar[str] = "viscous_slip"
    kind: ClassVar[str] = "dissipative"

    def forces(self, context):
        return []


def test_a_term_the_native_step_does_not_carry_falls_back_or_is_refused():
    assembly, terms = falling_cluster()
    terms = terms + [ViscousSlip()]
    assert not build_system(assembly, terms, EngineOptions("CPU")).native_integrator
    with pytest.raises(InputError, match="integrator"):
        build_system(assembly, terms, EngineOptions("CPU", integrator="native"))


def test_native_integrator_on_a_gpu_platform_is_a_clear_error():
    with pytest.raises(InputError, match="integrator"):
        EngineOptions("OpenCL", integrator="native")
    with pytest.raises(InputError, match="integrator"):
        EngineOptions("CPU", integrator="leapfrog")


def test_native_step_of_a_term_built_system_holds_the_clamp_and_feels_the_table_friction():
    # The clamp and the friction reach the native step from the terms themselves (MagnetSystem.create_integrator):
    # a Clamp term (the assembly clamps nothing) and a TableFriction term, no flag anywhere. Independent truth:
    # the clamped sphere never moves (kick mask 0, to the bit); a sphere sliding on the table decelerates at
    # mu g while it slips (Coulomb friction mu m g at the contact) and then rolls at 5/7 of its initial speed.
    import math

    from omm_magnets import units
    mu, v0, g, radius = 0.3, 0.5, 9.81, 3e-3
    k_table = math.sqrt(2) * units.hertz_stiffness(radius)
    mass = SphereAssembly([[0, 0, radius]], [[0, 0, 1]], radius, 1.195).units.mass
    rest = radius - (mass * g / k_table) ** (2 / 3)            # the static overlap under the weight: no bounce
    assembly = SphereAssembly([[0, 0, rest], [10 * radius, 0, rest]], [[0, 0, 1], [0, 0, 1]], radius, 1.195,
                              velocities=[[v0, 0, 0], [v0, 0, 0]])
    assert assembly.clamped == ()
    terms = [Gravity(g), Table(k_table), TableFriction(mu, k_table), Clamp((0,))]
    msys = build_system(assembly, terms, EngineOptions("Reference", integrator="native"))
    assert msys.native_integrator and msys.clamped == (0,)
    dt = 1e-5
    simulation = create_simulation(msys, dt=dt)
    slip_time = 2 * v0 / (7 * mu * g)                         # slip v - a omega falls at (7/2) mu g
    steps = int(0.5 * slip_time / dt)
    simulation.step(steps)
    half = msys.read_state(simulation.context)
    # v(t) = v0 - mu g t while it slips: exact for the exact stick-slip impulse but for the normal load's
    # round-off variation about m g (the sphere rests at its static overlap), hence 1e-6
    assert half.velocities[1, 0] == pytest.approx(v0 - mu * g * steps * dt, rel=1e-6)
    simulation.step(steps + 200)                              # past the end of the slip
    state = msys.read_state(simulation.context)
    np.testing.assert_array_equal(state.positions[0], assembly.positions[0])      # the clamp holds, to the bit
    assert not state.velocities[0].any()
    # rolling without slip at 5/7 v0 (the stick impulse makes the slip exactly zero; 1e-9 for the load's round-off)
    assert state.velocities[1, 0] == pytest.approx(5 / 7 * v0, rel=1e-9)
    assert state.angular_velocities[1, 1] * radius == pytest.approx(5 / 7 * v0, rel=1e-9)
