"""Walls as planes with their own friction (issue 30): a wall is the table's granular law on any plane."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from omm_magnets.engine import EngineOptions, create_simulation
from omm_magnets.errors import InputError
from omm_magnets.systems.spheres import SpheresScene

START = dict(velocities=[[0.3, 0.1, -0.2]], angular_velocities=[[5.0, -3.0, 10.0]])


def sphere(position, velocity, spin, **options):
    return SpheresScene([position], [[1.0, 0, 0]], 3e-3, 1.195, 7500, [velocity], [spin], contact="granular",
                        youngs_modulus=1e9, restitution=0.6, friction=0.3, **options)


def run(scene, steps=400):
    simulation = create_simulation(scene.build(EngineOptions()), dt=1e-6)
    simulation.step(steps)
    return simulation.magnet_system.read_state(simulation.context), simulation.energies()


def test_a_wall_in_the_table_plane_is_the_table_bit_for_bit():
    """A sphere thrown at the table with spin (it hits, slides, bounces: 400 steps of 1 us), once on the table
    (mu 0.4) and once on a wall z = 0 with normal +z and mu 0.4: the wall's distance (x - p).n is z exactly, so every
    number is the same."""
    position, velocity, spin = [0, 0, 3.05e-3], START["velocities"][0], START["angular_velocities"][0]
    table, table_energy = run(sphere(position, velocity, spin, table_friction=0.4))
    wall, wall_energy = run(sphere(position, velocity, spin, walls=((0, 0, 0, 0, 0, 1, 0.4),)))
    for name in ("positions", "velocities", "angular_velocities", "directions"):
        assert np.array_equal(getattr(table, name), getattr(wall, name)), name
    assert wall_energy["wall"] == table_energy["table"]
    assert table.velocities[0, 2] > 0 and wall_energy["dissipated_table_tangential"] > 0    # bounced, with slip


def test_a_tilted_wall_is_the_table_turned():
    """The same throw against a wall through an arbitrary point with an arbitrary normal, every vector of the start
    turned by the rotation that takes +z to that normal: the trajectory is the table's turned, to round-off (the
    law is isotropic; positions 2 cm from the origin carry round-off of 1e-16 of that, measured 5e-14 after 400
    steps: bound 1e-12 of it); a wall of another friction is off by far more."""
    rotation = Rotation.from_euler("xyz", [0.7, -0.4, 1.9])
    turn = rotation.as_matrix()
    point = np.array([0.01, -0.02, 0.005])
    normal = turn @ [0, 0, 1]
    position, velocity, spin = np.array([0, 0, 3.05e-3]), np.array(START["velocities"][0]), np.array(START["angular_velocities"][0])
    table, _ = run(sphere(position, velocity, spin, table_friction=0.4))
    for mu, close in ((0.4, True), (0.1, False)):
        wall, _ = run(sphere(point + turn @ position, turn @ velocity, turn @ spin,
                             walls=((*point, *normal, mu),)))
        motion = np.abs(table.positions[0] - position).max()
        difference = np.abs(wall.positions[0] - (point + turn @ table.positions[0])).max()
        spin_difference = np.abs(wall.angular_velocities[0] - turn @ table.angular_velocities[0]).max()
        if close:
            assert difference < 1e-12 * np.abs(point).max()
            assert spin_difference < 1e-10 * np.abs(table.angular_velocities).max()
        else:
            assert difference > 1e-4 * motion


def test_walls_refuse_spheres_behind_them_and_friction_without_the_granular_law():
    with pytest.raises(InputError, match="--wall 1: sphere 0 starts inside it"):
        sphere([0, 0, 1e-3], [0, 0, 0], [0, 0, 0], walls=((0, 0, 0, 0, 0, 1, 0.4),))
    with pytest.raises(InputError, match="--wall 1: a wall's friction .* is the granular law's"):
        SpheresScene([[0, 0, 0.01]], [[1, 0, 0]], walls=((0, 0, 0, 0, 0, 1, 0.4),))
    with pytest.raises(InputError, match="--wall 1: give PX PY PZ NX NY NZ MU"):
        sphere([0, 0, 0.01], [0, 0, 0], [0, 0, 0], walls=((0, 0, 0, 0, 0, 0, 0.4),))


def test_a_checkpoint_carries_the_walls_contacts_and_the_fields_time():
    """A sphere sliding on a tilted wall under gravity in a rotating field, checkpointed after 200 steps: the
    run resumed from the checkpoint in a new simulation steps on exactly as the one that went on (the wall's
    tangential springs and the field's time travel in the checkpoint)."""
    turn = Rotation.from_euler("xyz", [0.3, 0.2, 0.0]).as_matrix()
    normal = turn @ [0, 0, 1]
    scene = SpheresScene([turn @ [0, 0, 3.0e-3]], [[1.0, 0, 0]], 3e-3, 1.195, 7500, [turn @ [0.3, 0.1, 0.0]],
                         [[5.0, -3.0, 10.0]], contact="granular", youngs_modulus=1e9, restitution=0.6, friction=0.3,
                         gravity=9.81,
                         walls=((0, 0, 0, *normal, 0.4),), field_rotating=(0.01, 20.0, 0.0, 0.0, 1.0),
                         allowed_overlap=1e-6)
    first = create_simulation(scene.build(EngineOptions()), dt=1e-6)
    first.step(200)
    checkpoint = first.context.createCheckpoint()
    first.step(200)
    second = create_simulation(scene.build(EngineOptions()), dt=1e-6)
    second.context.loadCheckpoint(checkpoint)
    second.step(200)
    a, b = (s.magnet_system.read_state(s.context) for s in (first, second))
    energies = second.energies()
    assert energies["wall"] > 0 and energies["tangential_spring"] > 0          # mid-contact, the spring loaded
    for name in ("positions", "velocities", "angular_velocities", "directions"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
