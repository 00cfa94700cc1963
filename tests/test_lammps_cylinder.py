"""The LAMMPS input writer of benchmarks/lammps_cylinder.py writes the cylinder scene's geometry and parameters
(checked against the scene itself and against SI formulas computed here), and LAMMPS, given that input, computes the
same dipole and gravity forces and torques as omm-magnets on the same state (a second code as the independent check).
The full comparison (18 runs a code) is the benchmark script itself, not a test."""
from __future__ import annotations

import importlib.util
import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.constants import mu_0

from omm_magnets import units

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "lammps_cylinder.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("lammps_cylinder", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def small_scene(bench, **overrides):
    # N = 6, P = 18, M = 12: every feature of the scene (seed, chain, clamp) at a size that builds in a second.
    return bench.make_scene(6, straight=12, **overrides)


def lammps_and_package(bench, tmp_path, seed):
    """The small scene, its perturbed start ``seed``, and both codes on it: LAMMPS and the package (skipped where
    LAMMPS is not installed)."""
    reason = bench.lammps_unavailable()
    if reason:
        pytest.skip(reason)
    scene = small_scene(bench)
    assembly = bench.perturbed_assembly(scene, seed)
    return scene, assembly, bench.LammpsCylinder(scene, assembly, tmp_path), bench.OmmCylinder(scene, assembly)


def parse_atoms(data: str) -> np.ndarray:
    block = data.split("Atoms # hybrid sphere dipole")[1].split("Velocities")[0]
    return np.array([[float(v) for v in line.split()] for line in block.strip().splitlines()])


def test_input_writer_carries_the_scene(bench, tmp_path):
    scene = small_scene(bench, friction=0.4, restitution=0.6)
    assembly = bench.perturbed_assembly(scene, 2)
    data, commands = bench.lammps_input(scene, assembly, tmp_path / "x.data")
    atoms = parse_atoms(data)
    n = scene.n_spheres
    assert atoms.shape == (n, 11)
    assert np.array_equal(atoms[:, 0], np.arange(1, n + 1))
    # Written with repr: the positions are the scene's to the last bit.
    assert np.array_equal(atoms[:, 2:5], assembly.positions)
    a = scene.radius
    assert np.all(atoms[:, 5] == 2 * a)
    moment = scene.remanence / mu_0 * (4.0 / 3.0) * math.pi * a**3      # M V, M = B / mu0 (CODATA mu0)
    assert np.allclose(atoms[:, 8:11], moment * assembly.directions, rtol=1e-12, atol=0)
    types = atoms[:, 1].astype(int)
    assert set(np.flatnonzero(types == 2)) == set(assembly.clamped) == {n - 1}
    velocities = np.array([[float(v) for v in line.split()]
                           for line in data.split("Velocities")[1].strip().splitlines()])
    assert np.array_equal(velocities[:, 1:4], assembly.velocities)
    assert np.all(velocities[n - 1, 1:] == 0) and np.any(velocities[:-1, 1:4] != 0)
    text = "\n".join(commands)
    mass = scene.density * 4.0 / 3.0 * math.pi * a**3
    assert float(re.search(r"set atom \* mass (\S+)", text).group(1)) == pytest.approx(mass, rel=1e-14)
    law = (f"hertz/material {scene.youngs_modulus!r} 0.6 {units.NDFEB_POISSON_RATIO!r} damping coeff_restitution "
           f"tangential mindlin NULL 1.0 0.4")
    assert f"pair_coeff * * granular {law}" in text
    assert f"fix table free wall/gran granular {law} zplane 0.0 NULL" in text
    assert float(re.search(r"addforce 0.0 0.0 (\S+)", text).group(1)) == pytest.approx(-mass * scene.gravity,
                                                                                      rel=1e-14)
    assert "fix integrate free nve/sphere update dipole" in text
    assert f"timestep {bench.DT!r}" in text
    # the dipole cutoff reaches every pair
    cutoff = float(re.search(r"lj/cut/dipole/cut 1e-3 (\S+) granular", text).group(1))
    span = np.ptp(assembly.positions, axis=0)
    assert cutoff > np.linalg.norm(span)
    # the same hertz constant as the package's: (4/3) E/(2(1-nu^2)) sqrt(a/2)
    nu = units.NDFEB_POISSON_RATIO
    assert scene.contact_stiffness == pytest.approx(4 / 3 * scene.youngs_modulus / (2 * (1 - nu**2))
                                                    * math.sqrt(a / 2), rel=1e-12)
    # no gravity: no addforce
    _, commands = bench.lammps_input(small_scene(bench, gravity=0.0), assembly, tmp_path / "y.data")
    assert not any("addforce" in c for c in commands)


def test_lammps_and_package_forces_agree(bench, tmp_path):
    import openmm

    scene, assembly, lmp, omm = lammps_and_package(bench, tmp_path, 0)
    n = scene.n_spheres
    free = np.arange(n - 1)
    # At the start every contact is at zero overlap (no force in LAMMPS's law), so the force on each sphere is
    # the dipoles' plus its weight; compare with the package's dipole and gravity terms alone (its contact law
    # may be shifted by an offset, which is a model choice, not geometry).
    groups = {omm.msys.force_groups["dipole"], omm.msys.force_groups["gravity"]}
    state = omm.simulation.context.getState(getForces=True, groups=groups).getForces(asNumpy=True)._value
    force = state[:n] * units.OMM_FORCE
    torque = units.energy_from_omm(np.cross(assembly.directions, state[n:2 * n]))
    # Both are exact pair sums in double precision; only the summation order differs (round-off ~1e-14 of the
    # largest force); a wrong prefactor, moment or mass would show at 1e-3 or more.
    scale = np.abs(force[free]).max()
    assert np.abs(lmp.forces()[free] - force[free]).max() < 1e-9 * scale
    assert np.abs(lmp.torques()[free] - torque[free]).max() < 1e-9 * np.abs(torque[free]).max()
    dipole_energy = omm.msys.energies(omm.simulation.context)["dipole"]
    lmp.lmp.command("run 0 post no")
    assert lmp.lmp.get_thermo("pe") == pytest.approx(dipole_energy, rel=1e-10)
    # The clamped sphere keeps position and dipole; the others move.
    x0, mu0 = lmp.positions(), lmp.dipoles()
    lmp.step(50)
    assert np.array_equal(lmp.positions()[n - 1], x0[n - 1]) and np.array_equal(lmp.dipoles()[n - 1], mu0[n - 1])
    assert np.all(np.linalg.norm(lmp.positions()[free] - x0[free], axis=1) > 0)
    lmp.close()
    del openmm


def test_the_two_codes_step_the_same_contact_law(bench, tmp_path):
    """LAMMPS's hertz/material + coeff_restitution + mindlin (pair and wall/gran) and the package's GranularContact,
    on a perturbed start whose contacts close at once: after 100 steps (1 ms, every seed contact loaded and
    sliding or sticking) the two trajectories differ far less than the package's own trajectory does from its run
    at dt/2. Both are velocity Verlet with the contact force at the same points, so they differ by the dipole
    rotation update and round-off only, not by the truncation error that halving dt exposes; a law that differs
    (here: the same scene without friction) is off by a sizeable fraction of the motion itself."""
    scene, assembly, lmp, omm = lammps_and_package(bench, tmp_path, 1)
    half = bench.OmmCylinder(scene, assembly, dt=bench.DT / 2)
    frictionless = bench.OmmCylinder(small_scene(bench, friction=0.0), assembly)
    for code in (lmp, omm, frictionless):
        code.step(100)
    half.step(200)
    x = lmp.positions()
    motion = np.abs(x - assembly.positions).max()
    between_codes = np.abs(x - omm.positions()).max()
    truncation = np.abs(half.positions() - omm.positions()).max()
    # measured here: between_codes = 1.4e-2 truncation, truncation = 1.3e-3 motion; frictionless 0.5 motion
    assert between_codes < 0.1 * truncation
    assert np.abs(x - frictionless.positions()).max() > 0.1 * motion
    lmp.close()


def test_an_installed_lammps_that_does_not_load_fails_and_only_a_missing_one_skips(bench, monkeypatch):
    """lammps is a declared test dependency: where it is installed but does not load (here: its libmpi not found)
    the tests that need it fail with the cause; a skip is only for a platform where it is not installed."""
    def broken_loader():
        raise OSError("libmpi.so.12: cannot open shared object file")
    monkeypatch.setattr(bench, "lammps_installed", lambda: True)
    monkeypatch.setattr(bench, "import_lammps", broken_loader)
    with pytest.raises(RuntimeError, match="installed but does not load.*libmpi.so.12"):
        bench.lammps_unavailable()
    monkeypatch.setattr(bench, "lammps_installed", lambda: False)
    assert "not installed" in bench.lammps_unavailable()


def test_the_mpi_library_is_found_in_the_environment_that_has_mpich(bench):
    """The mpich wheel's libmpi is located from the distribution's own file list (a venv's lib/, not the base
    interpreter's), so no LD_LIBRARY_PATH is needed."""
    import sys
    from importlib import metadata
    try:
        metadata.distribution("mpich")
    except metadata.PackageNotFoundError:
        pytest.skip("mpich is not installed on this platform (not in the [test] extra on Windows)")
    path = Path(bench.mpi_library())
    assert path.exists() and path.name.startswith("libmpi")
    assert Path(sys.prefix).resolve() in path.parents
