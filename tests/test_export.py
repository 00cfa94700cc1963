"""``omm-magnets export DIR --format extxyz|lammps-dump`` (issue 30), read back by the tools the formats are for:
ASE (extended XYZ, and the dump's positions and velocities) and OVITO's Python module (both, headless), each
checked for the particle count, the dipole moment vectors, the frames and their times against the trajectory."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.constants import mu_0

from omm_magnets.cli import main as cli_main
from omm_magnets.trajectory import load_trajectory

ase_io = pytest.importorskip("ase.io")
from ase.calculators.lammps import convert  # noqa: E402


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """Two magnets and a smaller steel sphere (remanence 0) for 100 steps, 5 frames; both exports written."""
    root = tmp_path_factory.mktemp("export")
    (root / "s.csv").write_text("x,y,z,mx,my,mz,vx,vy,vz,radius,remanence\n0,0,0.003,1,0,0,0,0,0,3e-3,1.195\n"
                                "0.006,0,0.003,0,1,0,0,0.01,0,3e-3,1.195\n0,0.0055,0.0025,1,0,0,0,0,0,2.5e-3,0\n")
    out = root / "run"
    assert cli_main(["run", "spheres", "--input", str(root / "s.csv"), "--duration", "1e-4", "--dt", "1e-6",
                     "--report-interval", "25", "--no-pictures", "--no-progress", "--out", str(out)]) == 0
    for fmt in ("extxyz", "lammps-dump"):
        assert cli_main(["export", str(out), "--format", fmt]) == 0
    trajectory = load_trajectory(out / "trajectory.h5")
    radii = np.array([3e-3, 3e-3, 2.5e-3])
    moments = 4 / 3 * math.pi * radii**3 * np.array([1.195, 1.195, 0.0]) / mu_0       # A m^2
    return out, trajectory, moments[None, :, None] * trajectory.directions, radii


def test_extended_xyz_reads_back_in_ase(run):
    out, trajectory, dipoles, radii = run
    frames = ase_io.read(out / "trajectory.extxyz", index=":")
    assert len(frames) == trajectory.n_frames == 5
    for k, atoms in enumerate(frames):
        assert len(atoms) == 3
        # written with repr: every number is the file's to the last bit
        assert np.array_equal(atoms.positions, trajectory.positions[k])
        # the moment is |m_i| m_hat_i, one product: equal to the expected one to round-off
        assert np.allclose(atoms.arrays["dipoles"], dipoles[k], rtol=1e-14, atol=0)
        assert np.array_equal(atoms.arrays["velo"], trajectory.velocities[k])
        assert np.array_equal(atoms.arrays["omega"], trajectory.angular_velocities[k])
        assert np.array_equal(atoms.arrays["radius"], radii)
        assert atoms.info["Time"] == trajectory.time[k]
        assert "dipoles=A*m^2" in atoms.info["Units"]
    assert list(frames[0].get_chemical_symbols()) == ["Nd", "Nd", "X"]        # the steel sphere is not a magnet


def test_lammps_dump_reads_back_in_ase(run):
    out, trajectory, _, _ = run
    frames = ase_io.read(out / "trajectory.lammpstrj", index=":", format="lammps-dump-text")
    assert len(frames) == 5
    for k, atoms in enumerate(frames):
        assert np.array_equal(atoms.positions, trajectory.positions[k])
        # ASE reads a dump in LAMMPS 'metal' units by default (positions in Angstrom: the numbers are kept) and
        # converts the velocities into its own units; undo that conversion to compare the numbers written
        to_metal = convert(1.0, "velocity", "ASE", "metal")
        assert np.allclose(atoms.get_velocities() * to_metal, trajectory.velocities[k], rtol=1e-12, atol=0)
        assert atoms.info["timestep"] == trajectory.step[k]


@pytest.mark.parametrize("name", ["trajectory.extxyz", "trajectory.lammpstrj"])
def test_both_formats_read_back_in_ovito(run, name):
    ovito_io = pytest.importorskip("ovito.io")
    out, trajectory, dipoles, radii = run
    pipeline = ovito_io.import_file(str(out / name), multiple_frames=True)
    assert pipeline.source.num_frames == trajectory.n_frames
    for k in range(trajectory.n_frames):
        data = pipeline.compute(k)
        particles = data.particles
        assert particles.count == 3
        # OVITO's number parser is not correctly rounded (the last bit differs from Python's): 1e-14 relative
        assert np.allclose(np.asarray(particles.positions), trajectory.positions[k], rtol=1e-14, atol=1e-20)
        assert np.allclose(np.asarray(particles["Dipole Orientation"]), dipoles[k], rtol=1e-14, atol=0)
        assert np.allclose(np.asarray(particles["Angular Velocity"]), trajectory.angular_velocities[k], rtol=1e-14,
                           atol=1e-20)
        assert np.allclose(np.asarray(particles["Radius"]), radii, rtol=1e-7, atol=0)   # OVITO keeps float32
        assert data.attributes["Time"] == trajectory.time[k]


def test_export_refuses_a_directory_without_a_run(tmp_path, capsys):
    assert cli_main(["export", str(tmp_path), "--format", "extxyz"]) == 2
    assert "DIR" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_export_to_a_name_too_long_for_the_file_system_is_refused(run, tmp_path, capsys):
    """``--output`` of 300 bytes: the writer's ENAMETOOLONG was caught, but removing the partial file of the same
    name raised it again, an internal error (found by the slow fuzzer with fresh draws). One line naming --output,
    nothing written."""
    out = run[0]
    before = sorted(p.name for p in out.iterdir())
    assert cli_main(["export", str(out), "--format", "extxyz", "--output", str(tmp_path / ("a" * 300))]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--output" in err[0] and "File name too long" in err[0]
    assert sorted(p.name for p in out.iterdir()) == before and not any(tmp_path.iterdir())
