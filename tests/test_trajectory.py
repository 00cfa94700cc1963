"""Trajectory file format, its OpenMM reporters and the animation helpers."""
from __future__ import annotations

import io
import os
import subprocess
import sys
import textwrap
import types

import mdtraj
import numpy as np
import openmm
import pytest
from openmm import app, unit

from omm_magnets.errors import InputError, SimulationDiverged
from omm_magnets.reporters import HDF5Reporter, ProgressReporter
from omm_magnets.trajectory import MagnetTrajectoryFile, load_trajectory
from omm_magnets.units import SphereUnits

UNITS = SphereUnits(radius=3e-3, remanence=1.2, density=7500.0)
# float32 keeps 24 significant bits: relative rounding <= 2^-24 = 6e-8, and the mm -> m product adds one float64 ulp
FLOAT32_RTOL = 1.2e-7


def random_frames(n_frames, n_spheres, seed=0):
    """Random but plausible frames: centres within 5 cm, unit dipoles, SI velocities, spins and energies."""
    rng = np.random.default_rng(seed)
    directions = rng.normal(size=(n_frames, n_spheres, 3))
    directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
    return {
        "time": np.cumsum(rng.uniform(1e-5, 1e-3, size=n_frames)),
        "positions": rng.uniform(-0.05, 0.05, size=(n_frames, n_spheres, 3)),
        "directions": directions,
        "velocities": rng.normal(size=(n_frames, n_spheres, 3)),
        "angular_velocities": rng.normal(scale=1e3, size=(n_frames, n_spheres, 3)),
        "energies": {"dipole": rng.normal(size=n_frames) * 1e-3, "total": rng.normal(size=n_frames) * 1e-3},
        "step": np.arange(n_frames) * 10,
    }


def write_file(path, frames, parameters=None, overwrite=False, compress=False):
    n_spheres = frames["positions"].shape[1]
    with MagnetTrajectoryFile(path, "w", overwrite=overwrite, compress=compress) as trajectory_file:
        trajectory_file.write_header(n_spheres, UNITS, parameters or {"scene": "test", "dt": 1e-5})
        for k in range(frames["positions"].shape[0]):
            trajectory_file.write(
                time=frames["time"][k], positions=frames["positions"][k], directions=frames["directions"][k],
                velocities=frames["velocities"][k], angular_velocities=frames["angular_velocities"][k],
                energies={name: values[k] for name, values in frames["energies"].items()}, step=frames["step"][k])


# ---------------------------------------------------------------------------------------------- the file format
@pytest.mark.parametrize("compress", [False, True])
def test_round_trip_is_exact_for_float64_data(tmp_path, compress):
    path = tmp_path / "run.h5"
    frames = random_frames(5, 4)
    parameters = {"scene": "test", "dt": 1e-5, "n": np.int64(4), "field": np.array([0.0, 0.0, 1e-3])}
    write_file(path, frames, parameters, compress=compress)
    trajectory = load_trajectory(path)

    assert trajectory.n_frames == 5 and trajectory.n_spheres == 4
    for name in ("positions", "directions", "velocities", "angular_velocities", "step"):
        np.testing.assert_array_equal(getattr(trajectory, name), frames[name])
    for name, values in frames["energies"].items():
        np.testing.assert_array_equal(trajectory.energies[name], values)
    # stored as ms, read back as s: two float64 roundings, <= 2 ulp
    np.testing.assert_allclose(trajectory.time, frames["time"], rtol=5e-16, atol=0)
    assert trajectory.parameters == {"scene": "test", "dt": 1e-5, "n": 4, "field": [0.0, 0.0, 1e-3]}
    assert trajectory.scene == "test"
    assert trajectory.units == UNITS


def test_mdtraj_loads_the_sphere_centres(tmp_path):
    path = tmp_path / "run.h5"
    frames = random_frames(3, 6)
    write_file(path, frames)
    md_trajectory = mdtraj.load(str(path))

    assert md_trajectory.n_frames == 3 and md_trajectory.n_atoms == 6 and md_trajectory.n_residues == 6
    # mdtraj's nm are this package's mm (OpenMM's nm read as mm)
    np.testing.assert_allclose(md_trajectory.xyz, frames["positions"] * 1e3, rtol=FLOAT32_RTOL)
    np.testing.assert_allclose(md_trajectory.time, frames["time"] * 1e3, rtol=1e-15)
    with MagnetTrajectoryFile(path) as trajectory_file:
        attrs = trajectory_file._handle.root._v_attrs
        assert (attrs.conventions, attrs.length_unit, attrs.time_unit) == ("Pande", "mm", "ms")
        assert (attrs.n_spheres, attrs.radius, attrs.remanence, attrs.density) == (6, 3e-3, 1.2, 7500.0)
        assert trajectory_file._handle.root.angular_velocities.attrs.units == "radians/second"


def test_append_mode_adds_frames(tmp_path):
    path = tmp_path / "run.h5"
    frames = random_frames(5, 3)
    first = {k: (v[:2] if not isinstance(v, dict) else {n: a[:2] for n, a in v.items()}) for k, v in frames.items()}
    write_file(path, first)
    with MagnetTrajectoryFile(path, "a") as trajectory_file:
        assert trajectory_file.n_frames == 2
        trajectory_file.write(  # a stack of three frames in one call
            time=frames["time"][2:], positions=frames["positions"][2:], directions=frames["directions"][2:],
            velocities=frames["velocities"][2:], angular_velocities=frames["angular_velocities"][2:],
            energies={name: values[2:] for name, values in frames["energies"].items()}, step=frames["step"][2:])
    trajectory = load_trajectory(path)
    np.testing.assert_array_equal(trajectory.positions, frames["positions"])
    np.testing.assert_array_equal(trajectory.energies["dipole"], frames["energies"]["dipole"])
    assert mdtraj.load(str(path)).n_frames == 5
    np.testing.assert_array_equal(load_trajectory(path, stride=2).step, frames["step"][::2])


def test_mode_and_input_errors(tmp_path):
    path = tmp_path / "run.h5"
    with pytest.raises(InputError, match="does not exist"):
        MagnetTrajectoryFile(path, "r")
    with pytest.raises(InputError, match="mode"):
        MagnetTrajectoryFile(path, "x")
    with pytest.raises(InputError, match="directory"):
        MagnetTrajectoryFile(tmp_path / "missing" / "run.h5", "w")
    write_file(path, random_frames(1, 2))
    with pytest.raises(InputError, match="already exists"):
        MagnetTrajectoryFile(path, "w")
    write_file(path, random_frames(2, 2), overwrite=True)
    assert load_trajectory(path).n_frames == 2
    frame = {"time": 1.0, "positions": np.zeros((2, 3)), "directions": np.eye(3)[:2]}
    with MagnetTrajectoryFile(path, "r") as trajectory_file, pytest.raises(InputError, match="mode='r'"):
        trajectory_file.write(**frame)
    with MagnetTrajectoryFile(path, "a") as trajectory_file:
        with pytest.raises(InputError, match="same quantities"):   # the file's frames carry velocities
            trajectory_file.write(**frame)
        with pytest.raises(InputError, match="shape"):
            trajectory_file.write(time=1.0, positions=np.zeros((3, 3)), directions=np.zeros((3, 3)))
        with pytest.raises(InputError, match="already has a header"):
            trajectory_file.write_header(2, UNITS)
    with MagnetTrajectoryFile(tmp_path / "new.h5", "w") as trajectory_file:
        with pytest.raises(InputError, match="header"):
            trajectory_file.write(**frame)
        with pytest.raises(InputError, match="mode='w'"):
            trajectory_file.read()
    not_hdf5 = tmp_path / "notes.h5"
    not_hdf5.write_text("not a trajectory")
    with pytest.raises(InputError, match="not an HDF5 file"):
        MagnetTrajectoryFile(not_hdf5, "r")
    foreign = tmp_path / "protein.h5"
    mdtraj.Trajectory(np.zeros((1, 1, 3)), mdtraj.load(str(path)).topology.subset([0])).save_hdf5(str(foreign))
    with pytest.raises(InputError, match="not an omm-magnets trajectory"):
        MagnetTrajectoryFile(foreign, "r")


def test_frames_survive_a_crash(tmp_path):
    """Frames are flushed one by one: a process killed without closing the file leaves them readable."""
    path = tmp_path / "crash.h5"
    script = textwrap.dedent(f"""
        import os, numpy as np
        from omm_magnets.trajectory import MagnetTrajectoryFile
        from omm_magnets.units import SphereUnits
        f = MagnetTrajectoryFile({str(path)!r}, "w")
        f.write_header(2, SphereUnits(3e-3, 1.2), {{"scene": "crash"}})
        for k in range(3):
            f.write(time=k * 1e-3, positions=np.full((2, 3), k * 1e-3), directions=np.eye(3)[:2])
        os._exit(1)   # no close, no atexit handlers: as abrupt as a crash
    """)
    completed = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert completed.returncode == 1, completed.stderr
    trajectory = load_trajectory(path)
    np.testing.assert_array_equal(trajectory.positions[:, 0, 0], [0.0, 1e-3, 2e-3])


# ---------------------------------------------------------------------------------------------- the reporters
N_SPHERES = 2
DT_MS = 1e-3  # 1 us, in OpenMM's (relabelled) ps


def stand_in_simulation(wall: bool = False):
    """Two free spheres in the engine's layout (centres 0-1, orientation particles 2-3) plus an auxiliary particle.

    With ``wall``, sphere 0 runs into ``U = -sqrt(x - 1 mm)`` (mJ), whose force is NaN once x < 1 mm: a blow-up.
    """
    mass = UNITS.mass * 1e3                                   # g
    inertia = UNITS.moment_of_inertia * 1e3 * 1e6            # g mm^2
    system = openmm.System()
    for particle_mass in (mass, mass, inertia, inertia, 1.0):
        system.addParticle(particle_mass)
    if wall:
        force = openmm.CustomExternalForce("-sqrt(x - 1)")
        force.addParticle(0, [])
        force.setForceGroup(1)
        system.addForce(force)
    topology = app.Topology()
    residue = topology.addResidue("MAG", topology.addChain())
    for _ in range(system.getNumParticles()):
        topology.addAtom("M", None, residue)
    simulation = app.Simulation(topology, system, openmm.VerletIntegrator(DT_MS),
                                openmm.Platform.getPlatformByName("Reference"))
    positions = np.array([[3.0, 0, 0], [-3.0, 1.0, 0], [1.0, 0, 0], [0, 0.6, 0.8], [0, 0, 0]])     # mm
    velocities = np.array([[-1.0, 0.5, 0], [0.2, 0, -0.3], [0, 0, 0], [0, 0, 0], [0, 0, 0]])      # mm/ms = m/s
    simulation.context.setPositions(positions)
    simulation.context.setVelocities(velocities)
    masses = np.array([mass, mass])

    def energies(context):
        v = context.getState(getVelocities=True).getVelocities(asNumpy=True)._value
        kinetic = 0.5 * np.sum(masses[:, None] * v[:2] ** 2) * 1e-3          # mJ -> J
        result = {"kinetic_translational": kinetic, "kinetic_rotational": 0.0}
        if wall:
            state = context.getState(getEnergy=True, groups={1})
            result["wall"] = state.getPotentialEnergy().value_in_unit(unit.kilojoule_per_mole) * 1e-3
        result["potential"] = result.get("wall", 0.0)
        result["total"] = result["potential"] + kinetic
        return result

    simulation.magnet_system = types.SimpleNamespace(
        n_spheres=N_SPHERES, centre_indices=np.arange(2), orientation_indices=np.arange(2, 4), units=UNITS,
        parameters={"scene": "stand-in", "dt": DT_MS * 1e-3}, force_groups={"wall": 1} if wall else {},
        energies=energies)
    return simulation, positions, velocities


def test_reporter_writes_free_motion_in_si(tmp_path):
    """Free spheres move on straight lines: x(t) = x0 + v t exactly, and the file must say so in SI."""
    simulation, x0, v0 = stand_in_simulation()
    path = tmp_path / "free.h5"
    reporter = HDF5Reporter(path, 5)
    simulation.reporters.append(reporter)
    simulation.step(20)
    reporter.close()
    trajectory = load_trajectory(path)

    np.testing.assert_array_equal(trajectory.step, [5, 10, 15, 20])
    t_ms = trajectory.step * DT_MS
    np.testing.assert_allclose(trajectory.time, t_ms * 1e-3, rtol=1e-14)       # rounding of step * dt only
    expected_mm = x0[:2] + v0[:2] * t_ms[:, None, None]
    np.testing.assert_allclose(trajectory.positions, expected_mm * 1e-3, rtol=1e-13)  # 20 leapfrog additions
    # Reference Verlet recomputes v = (x(t + dt) - x(t)) / dt: a 4e-16 mm rounding of x over dt = 1e-3 ms
    np.testing.assert_allclose(trajectory.velocities, np.broadcast_to(v0[:2], (4, 2, 3)), rtol=1e-12)
    # orientation particles: position slot = dipole direction, velocity slot = angular velocity (0 here)
    np.testing.assert_array_equal(trajectory.directions, np.broadcast_to(x0[2:4], (4, 2, 3)))
    kinetic = 0.5 * UNITS.mass * np.sum(v0[:2] ** 2)                                 # J, SI mass and m/s
    np.testing.assert_allclose(trajectory.energies["kinetic_translational"], kinetic, rtol=2e-12)  # from v
    assert trajectory.parameters["scene"] == "stand-in"
    assert mdtraj.load(str(path)).n_atoms == N_SPHERES        # the auxiliary particle is not a sphere


def test_reporter_converts_angular_velocity(tmp_path):
    simulation, _, _ = stand_in_simulation()
    omega_internal = np.array([[0.0, 0.0, 2.0], [1.0, -1.0, 0.0]])                       # rad/ms
    velocities = simulation.context.getState(getVelocities=True).getVelocities(asNumpy=True)._value
    velocities[2:4] = omega_internal
    simulation.context.setVelocities(velocities)
    with HDF5Reporter(tmp_path / "spin.h5", 1) as reporter:
        simulation.reporters.append(reporter)
        simulation.step(1)
    trajectory = load_trajectory(tmp_path / "spin.h5")
    np.testing.assert_allclose(trajectory.angular_velocities[0], omega_internal * 1e3, rtol=1e-15)   # rad/s


def test_divergence_raises_and_keeps_earlier_frames(tmp_path):
    simulation, _, _ = stand_in_simulation(wall=True)
    velocities = simulation.context.getState(getVelocities=True).getVelocities(asNumpy=True)._value
    velocities[0] = [-100.0, 0, 0]        # reaches x < 1 mm after about 20 steps of 1 us
    simulation.context.setVelocities(velocities)
    path = tmp_path / "blowup.h5"
    reporter = HDF5Reporter(path, 4)
    simulation.reporters.append(reporter)
    with pytest.raises(SimulationDiverged) as error:
        simulation.step(100)
    message = str(error.value)
    assert "sphere 0" in message and "t = " in message
    assert "smaller time step" in message and "softer contact stiffness" in message
    trajectory = load_trajectory(path)     # the file was closed cleanly and is readable
    assert 1 <= trajectory.n_frames < 25
    assert np.all(np.isfinite(trajectory.positions))
    assert np.all(trajectory.positions[:, 0, 0] > 1e-3)        # every saved frame is before the wall
    assert f"{trajectory.n_frames} frame(s)" in message


def test_reporter_appends_to_a_resumed_run_and_checks_the_sphere_count(tmp_path):
    path = tmp_path / "resume.h5"
    simulation, _, _ = stand_in_simulation()
    with HDF5Reporter(path, 2) as reporter:
        simulation.reporters.append(reporter)
        simulation.step(4)
    simulation.reporters.clear()
    with HDF5Reporter(path, 2, mode="a") as reporter:
        simulation.reporters.append(reporter)
        simulation.step(4)
    np.testing.assert_array_equal(load_trajectory(path).step, [2, 4, 6, 8])
    with pytest.raises(InputError, match="already exists"):
        HDF5Reporter(path, 2)
    three_spheres = types.SimpleNamespace(**vars(simulation.magnet_system))
    three_spheres.n_spheres = 3
    with pytest.raises(InputError, match="3 spheres"):
        HDF5Reporter(path, 2, magnet_system=three_spheres, mode="a")
    assert load_trajectory(path).n_frames == 4      # the refused reporter closed the file untouched
    with pytest.raises(InputError, match="reportInterval"):
        HDF5Reporter(tmp_path / "other.h5", 0)
    # given the system, the reporter writes the header at once: a run that dies before its first frame
    # still leaves a readable file with its parameters
    HDF5Reporter(tmp_path / "early.h5", 2, magnet_system=simulation.magnet_system).close()
    early = load_trajectory(tmp_path / "early.h5")
    assert early.n_frames == 0 and early.parameters["scene"] == "stand-in"


def test_reporter_on_the_engine(tmp_path):
    """The real engine: the last frame equals the engine's own reading of the context (its SI conversion)."""
    from omm_magnets.assembly import SphereAssembly
    from omm_magnets.engine import EngineOptions, build_system, create_simulation
    from omm_magnets.terms import Dipoles

    a = 3e-3
    assembly = SphereAssembly(positions=[[0, 0, 0], [3 * a, 0, 0]], directions=[[1, 0, 0], [0, 1, 0]],
                              radius=a, remanence=1.2, angular_velocities=[[0, 0, 50.0], [0, 0, 0]])
    msys = build_system(assembly, [Dipoles()], EngineOptions(integrator="custom"))
    simulation = create_simulation(msys, dt=1e-5, platform="Reference")
    path = tmp_path / "pair.h5"
    with HDF5Reporter(path, 10) as reporter:
        simulation.reporters.append(reporter)
        simulation.step(30)
    trajectory = load_trajectory(path)
    state = msys.read_state(simulation.context)
    np.testing.assert_array_equal(trajectory.positions[-1], state.positions)
    np.testing.assert_array_equal(trajectory.directions[-1], state.directions)
    np.testing.assert_allclose(trajectory.angular_velocities[-1], state.angular_velocities, rtol=1e-15)
    energies = msys.energies(simulation.context)
    assert set(trajectory.energies) == set(energies)
    assert trajectory.energies["total"][-1] == energies["total"]
    np.testing.assert_allclose(trajectory.time, [1e-4, 2e-4, 3e-4], rtol=1e-12)
    assert trajectory.parameters["dt"] == 1e-5 and trajectory.radius == a


def test_progress_reporter_counts_steps():
    simulation, _, _ = stand_in_simulation()
    stream = io.StringIO()
    progress = ProgressReporter(total_steps=40, reportInterval=10, file=stream, force=True)
    simulation.reporters.append(progress)
    simulation.step(40)
    assert progress.n == 40
    assert "40/40" in stream.getvalue()
    hidden = ProgressReporter(total_steps=40, reportInterval=10, file=io.StringIO())   # not a terminal
    assert hidden.disabled
    simulation.reporters[:] = [hidden]
    simulation.step(20)
    assert hidden.n == 20
    hidden.close()


# ---------------------------------------------------------------------------------------------- pictures
def test_animation_and_snapshots(tmp_path):
    from PIL import Image

    from omm_magnets.analysis.animation import animate_trajectory, snapshot_figure

    path = tmp_path / "ring.h5"
    write_file(path, random_frames(12, 5))
    gif = animate_trajectory(path, tmp_path / "ring.gif", plane="xz", max_frames=6, dpi=40)
    with Image.open(gif) as image:
        assert image.format == "GIF" and image.n_frames == 6
    trajectory = load_trajectory(path)
    overlay = snapshot_figure(trajectory, trajectory.time[[0, 5, 11]], tmp_path / "overlay.png", dpi=40)
    tiled = snapshot_figure(trajectory, [0, 4, 8, 11], tmp_path / "tiled.png", layout="tiled", dpi=40)
    assert os.path.getsize(overlay) > 0 and os.path.getsize(tiled) > 0
    with pytest.raises(InputError, match="plane"):
        animate_trajectory(trajectory, tmp_path / "bad.gif", plane="xx")
    with pytest.raises(InputError, match=".gif or .mp4"):
        animate_trajectory(trajectory, tmp_path / "bad.avi")
