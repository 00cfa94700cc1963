"""Conservation laws and closed forms the engine must obey whatever its implementation: the total momentum and
angular momentum of an isolated cluster of magnets with the DEM contact (dipoles, Hertz, damping, Mindlin friction),
free fall, the drag's exponential decay, a sphere resting on the table at the Hertz overlap, and the contact energies
against their forces by finite differences.

Why the conservation is exact here (to round-off): the dipole pair energy is invariant under a joint rotation of the
centres and the moments, so the forces and torques of every pair sum to zero total force and zero total moment; the
DEM contact puts ``F`` on ``i``, ``-F`` on ``j`` and the same torque ``-(n x F_s)(a - delta/2)`` on both, whose
moment ``(x_i - x_j) x F_s = r n x F_s`` cancels the two torques ``-2 (a - delta/2) n x F_s`` exactly
(``r = 2a - delta``); each kick of the step conserves both totals, and the drift (``x += h v``, the dipole turned
about omega) leaves ``x x m v`` and ``I omega`` unchanged.
"""
from __future__ import annotations

import math

import numpy as np
import openmm
import pytest

from omm_magnets import granular, units
from omm_magnets.assembly import SphereAssembly
from omm_magnets.engine import EngineOptions, build_system, create_simulation
from omm_magnets.terms import Dipoles, Drag, Gravity, HertzContact, Table

A, B, RHO, E, NU = 3e-3, 1.195, 7500.0, 1e9, 0.24
MASS = 4.0 / 3.0 * math.pi * A**3 * RHO
INERTIA = 0.4 * MASS * A**2


def cluster(seed=3):
    """Six magnets in a loose cluster, random moments, velocities towards the middle and spins: contacts close."""
    rng = np.random.default_rng(seed)
    centres = np.array([[0, 0, 0], [2.02, 0, 0], [1.0, 1.75, 0.1], [-1.0, 1.8, -0.1], [0.9, -1.8, 0.2],
                        [3.0, 1.8, -0.2]]) * A
    directions = rng.normal(size=(6, 3))
    velocities = -0.05 * (centres - centres.mean(axis=0)) / A + rng.normal(0.0, 0.01, (6, 3))
    spins = rng.normal(0.0, 20.0, (6, 3))
    return SphereAssembly(centres, directions, A, B, RHO, velocities=velocities, angular_velocities=spins)


def momenta(state):
    """Total momentum (kg m/s) and angular momentum about the origin (kg m^2/s) of the spheres."""
    p = MASS * state.velocities
    return p.sum(axis=0), np.cross(state.positions, p).sum(axis=0) + INERTIA * state.angular_velocities.sum(axis=0)


def test_an_isolated_cluster_with_friction_conserves_momentum_and_angular_momentum():
    """Dipoles, Hertz contacts and the DEM contact (e = 0.5, mu = 0.3), no table, no gravity: 2000 steps in which
    contacts close, stick and slide (the dissipated energy shows it). Total momentum and angular momentum stay at
    their initial values to 1e-10 of the largest single sphere's (round-off of 2000 steps of sums of 6 terms); a
    torque with the wrong sign or lever, or a force applied to one sphere only, breaks them at 1e-3 or more."""
    assembly = cluster()
    terms = [Dipoles(), HertzContact(granular.pair_hertz_constant(A, E, NU)),
             granular.GranularContact(E, 0.5, 0.3, poisson_ratio=NU, table=False)]
    msys = build_system(assembly, terms, EngineOptions(platform="Reference", integrator="native"))
    simulation = create_simulation(msys, dt=1e-6)
    p0, l0 = momenta(msys.read_state(simulation.context))
    p_scale = MASS * np.abs(assembly.velocities).max()
    l_scale = INERTIA * np.abs(assembly.angular_velocities).max() + 3 * A * p_scale
    for _ in range(20):
        simulation.step(100)
        p, angular = momenta(msys.read_state(simulation.context))
        assert np.abs(p - p0).max() < 1e-10 * p_scale
        assert np.abs(angular - l0).max() < 1e-10 * l_scale
    energies = msys.energies(simulation.context)
    tangential = energies["dissipated_sphere_tangential"]
    assert tangential != 0 and energies["dissipated_sphere_normal_damping"] > 0    # the contacts worked


def test_free_fall_is_exact_under_velocity_verlet():
    """A constant force is integrated exactly by velocity Verlet: the closed form z(t) = z0 + v0 t - g t^2 / 2 to
    round-off."""
    assembly = SphereAssembly(np.array([[0.0, 0.0, 0.05]]), np.array([[1.0, 0.0, 0.0]]), A, B, RHO,
                              velocities=np.array([[0.1, 0.0, 0.3]]))
    msys = build_system(assembly, [Gravity(9.81)], EngineOptions(platform="Reference"))
    simulation = create_simulation(msys, dt=1e-4)
    simulation.step(500)
    t = 500 * 1e-4
    state = msys.read_state(simulation.context)
    assert state.positions[0] == pytest.approx([0.1 * t, 0.0, 0.05 + 0.3 * t - 0.5 * 9.81 * t**2], abs=1e-14)
    assert state.velocities[0] == pytest.approx([0.1, 0.0, 0.3 - 9.81 * t], abs=1e-13)


def test_drag_decays_velocity_and_spin_exponentially():
    """Drag alone: v(t) = v0 exp(-rate t) and omega(t) = omega0 exp(-rate t) (the term's law); 1e-6 relative: the
    discrete decay per step is exp(-rate h) to second order or better (rate h = 1e-3 here)."""
    assembly = SphereAssembly(np.array([[0.0, 0.0, 0.05]]), np.array([[1.0, 0.0, 0.0]]), A, B, RHO,
                              velocities=np.array([[0.1, -0.2, 0.3]]), angular_velocities=np.array([[5.0, 0, 2]]))
    msys = build_system(assembly, [Drag(10.0)], EngineOptions(platform="Reference"))
    simulation = create_simulation(msys, dt=1e-4)
    simulation.step(1000)
    decay = math.exp(-10.0 * 0.1)
    state = msys.read_state(simulation.context)
    np.testing.assert_allclose(state.velocities[0], decay * np.array([0.1, -0.2, 0.3]), rtol=1e-6)
    np.testing.assert_allclose(state.angular_velocities[0], decay * np.array([5.0, 0.0, 2.0]), rtol=1e-6, atol=1e-12)


def test_a_sphere_comes_to_rest_on_the_table_at_the_hertz_overlap():
    """Dropped onto the table with the DEM damping (e = 0.3): it settles where the table's Hertz force carries
    its weight, the closed form delta = (m g / k_t)^{2/3}; 1e-6 of delta after 60 ms (the damped oscillation's amplitude has
    decayed by far more than that: its period is ~1 ms and each cycle keeps e^2 of the energy)."""
    k_table = granular.table_hertz_constant(A, E, NU)
    assembly = SphereAssembly(np.array([[0.0, 0.0, A + 1e-5]]), np.array([[1.0, 0.0, 0.0]]), A, B, RHO)
    terms = [Table(k_table), Gravity(9.81), granular.GranularContact(E, 0.3, 0.3, poisson_ratio=NU)]
    msys = build_system(assembly, terms, EngineOptions(platform="Reference", integrator="native"))
    simulation = create_simulation(msys, dt=5e-6)
    simulation.step(12000)
    delta = A - msys.read_state(simulation.context).positions[0, 2]
    assert delta == pytest.approx((MASS * 9.81 / k_table) ** (2 / 3), rel=1e-6)


@pytest.mark.parametrize("term", ["contact", "table"])
def test_contact_forces_are_minus_the_energy_gradient(term):
    """The Hertz energies U = (2/5) k delta^{5/2} (pair) and the table's, against their forces by central
    finite differences of the engine's own energy: 1e-6 relative (the difference's truncation, h^2 U''' / 6 with h = 1e-9 m
    against an overlap of 2e-5 m, and round-off)."""
    k = granular.pair_hertz_constant(A, E, NU)
    if term == "contact":
        centres, terms = np.array([[0.0, 0.0, 0.01], [2 * A - 2e-5, 1e-6, 0.01]]), [HertzContact(k)]
    else:
        centres, terms = np.array([[0.0, 0.0, A - 2e-5]]), [Table(math.sqrt(2) * k)]
    assembly = SphereAssembly(centres, np.tile([1.0, 0.0, 0.0], (len(centres), 1)), A, B, RHO,
                              allowed_overlap=1e-4)
    msys = build_system(assembly, terms, EngineOptions(platform="Reference"))
    context = openmm.Context(msys.system, openmm.VerletIntegrator(1e-9), openmm.Platform.getPlatformByName("Reference"))

    def energy_and_force(x):
        msys.set_state(context, assembly.with_state(x, assembly.directions, np.zeros_like(x), np.zeros_like(x)))
        state = context.getState(getEnergy=True, getForces=True, groups={msys.force_groups[term]})
        return (units.energy_from_omm(state.getPotentialEnergy().value_in_unit(openmm.unit.kilojoule_per_mole)),
                state.getForces(asNumpy=True)._value[:len(x)] * units.OMM_FORCE)

    _, force = energy_and_force(centres)
    h = 1e-9
    for axis in range(3):
        shifted = [centres.copy(), centres.copy()]
        shifted[0][0, axis] += h
        shifted[1][0, axis] -= h
        gradient = (energy_and_force(shifted[0])[0] - energy_and_force(shifted[1])[0]) / (2 * h)
        assert -gradient == pytest.approx(force[0, axis], rel=1e-6, abs=1e-6 * np.abs(force).max())
    assert np.abs(force).max() > 0
