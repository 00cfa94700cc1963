"""``run spheres --input`` reads a LAMMPS data file (atom_style hybrid sphere dipole, SI or cgs) and an extended XYZ
file (issue 30): each gives back the state that wrote it (positions, dipoles, velocities, spins, radius, remanence,
density), and a run from an exported frame continues it."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.constants import mu_0

from omm_magnets.cli import main as cli_main
from omm_magnets.errors import InputError
from omm_magnets.runs.sphere_files import read_lammps_data
from omm_magnets.runs.spheres import read_spheres
from omm_magnets.trajectory import load_trajectory

#: Two magnets of 3 and 2 mm and a steel ball, as ``atom_style hybrid sphere dipole`` in SI: id type x y z
#: diameter density q mux muy muz (mu in A m^2), written out of order (ids 3, 1, 2).
RADII = np.array([3e-3, 2e-3, 2.5e-3])
DENSITIES = np.array([7500.0, 7600.0, 7850.0])
REMANENCES = np.array([1.195, 0.8, 0.0])
DIRECTIONS = np.array([[1.0, 0, 0], [0, 0.6, 0.8], [0, 0, 1.0]])      # the steel ball's: +z, as the reader's
POSITIONS = np.array([[0, 0, 3e-3], [5.1e-3, 0.4e-3, 2e-3], [0, 6e-3, 2.5e-3]])
VELOCITIES = np.array([[0.05, 0.02, 0], [-0.08, 0.01, 0], [0, 0, 0]])
SPINS = np.array([[0.0, 10, 20], [5, -3, 0], [0, 0, 1]])


def data_file(path, units="si"):
    length, density, velocity, moment = {"si": (1, 1, 1, 1), "cgs": (1e-2, 1e3, 1e-2, 1e-3)}[units]
    moments = DIRECTIONS * (REMANENCES * 4 / 3 * math.pi * RADII**3 / mu_0)[:, None]
    lines = [f"three spheres, units {units}", "", "3 atoms", "2 atom types", "", "-1 1 xlo xhi", "-1 1 ylo yhi",
             "-1 1 zlo zhi", "", "Atoms # hybrid sphere dipole", ""]
    for i in (2, 0, 1):
        x, mu = (POSITIONS[i] / length).tolist(), (moments[i] / moment).tolist()
        lines.append(f"{i + 1} 1 {x[0]!r} {x[1]!r} {x[2]!r} {float(2 * RADII[i] / length)!r} "
                     f"{float(DENSITIES[i] / density)!r} 0.0 {mu[0]!r} {mu[1]!r} {mu[2]!r} 0 0 0")
    lines += ["", "Velocities", ""]
    for i in (1, 2, 0):
        v, w = (VELOCITIES[i] / velocity).tolist(), SPINS[i].tolist()
        lines.append(f"{i + 1} {v[0]!r} {v[1]!r} {v[2]!r} {w[0]!r} {w[1]!r} {w[2]!r}")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("units", ["si", "cgs"])
def test_lammps_data_file_gives_the_state_that_wrote_it(tmp_path, units):
    spheres = read_spheres(data_file(tmp_path / "three.data", units), 3e-3, 7500)
    # SI: the numbers themselves; cgs: one scaling each way, round-off only
    rtol = 0 if units == "si" else 1e-15
    for name, expected in (("positions", POSITIONS), ("velocities", VELOCITIES), ("spins", SPINS),
                           ("radii", RADII), ("densities", DENSITIES)):
        assert np.allclose(getattr(spheres, name), expected, rtol=rtol, atol=1e-300), name
    # direction and remanence from mu: a normalisation and B = mu0 |mu| / V, round-off of 1e-15
    assert np.allclose(spheres.directions, DIRECTIONS, rtol=1e-14, atol=1e-16)
    assert np.allclose(spheres.remanences, REMANENCES, rtol=1e-14, atol=0)


def test_lammps_data_file_refusals(tmp_path):
    path = data_file(tmp_path / "x.data")
    text = path.read_text()
    for changed, message in ((text.replace("units si", "units metal"), "names the LAMMPS units 'metal'"),
                             (text.replace("# hybrid sphere dipole", "# sphere"), "Atoms # sphere is not read"),
                             (text.replace("Atoms # hybrid sphere dipole", "Nothing"), "has no Atoms section"),
                             (text.replace("\n2 1 ", "\n2 1 nan ", 1), "not a finite number|not numeric|11 values")):
        path.write_text(changed)
        with pytest.raises(InputError, match=message):
            read_lammps_data(path)


def test_a_run_continues_from_its_exported_extended_xyz_and_from_a_lammps_data_file(tmp_path):
    pytest.importorskip("ase.io")
    data = data_file(tmp_path / "three.data")
    first = tmp_path / "first"
    common = ["--duration", "5e-5", "--dt", "1e-6", "--gravity", "9.81", "--table-friction", "0.4", "--contact",
              "granular", "--youngs-modulus", "1e9", "--no-pictures", "--no-progress"]
    assert cli_main(["run", "spheres", "--input", str(data), *common, "--out", str(first)]) == 0
    start = load_trajectory(first / "trajectory.h5")
    assert np.array_equal(start.positions[0], POSITIONS) and np.array_equal(start.velocities[0], VELOCITIES)
    assert start.parameters["sphere_remanences"][2] == 0.0
    assert cli_main(["export", str(first), "--format", "extxyz"]) == 0
    second = tmp_path / "second"
    # the last frame rests on the table and in contact, pressed by ~1 um: allowed explicitly
    assert cli_main(["run", "spheres", "--input", str(first / "trajectory.extxyz"), *common, "--allowed-overlap",
                     "2e-5", "--out", str(second)]) == 0
    again = load_trajectory(second / "trajectory.h5")
    # the second run starts where the first ended: the file's numbers (repr, exact) and the moments recomputed
    assert np.array_equal(again.positions[0], start.positions[-1])
    assert np.array_equal(again.velocities[0], start.velocities[-1])
    assert np.array_equal(again.angular_velocities[0], start.angular_velocities[-1])
    assert np.allclose(again.directions[0], start.directions[-1], rtol=0, atol=1e-15)
    assert np.allclose(again.parameters["sphere_remanences"], REMANENCES, rtol=1e-14, atol=0)
    assert np.array_equal(again.parameters["sphere_radii"], RADII)
