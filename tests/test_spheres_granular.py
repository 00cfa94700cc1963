"""``run spheres`` with per-sphere radius, remanence and density and the granular contact law (issue 30).

The granular law of the spheres scene is the cylinder scene's to the last bit on the same state; spheres of different
sizes follow the law's effective radius and mass, checked against LAMMPS ``pair granular`` and ``fix wall/gran``
(a second code) step by step, and their conservative energies against the exact sums written out here."""
from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.constants import mu_0

from omm_magnets import units
from omm_magnets.assembly import SphereAssembly
from omm_magnets.cli import main as cli_main
from omm_magnets.engine import EngineOptions, build_system, create_simulation
from omm_magnets.errors import InputError
from omm_magnets.runs.spheres import read_spheres_csv
from omm_magnets.systems.cylinder import CylinderScene
from omm_magnets.systems.spheres import SpheresScene
from omm_magnets.terms import ContactDamping, Dipoles, Gravity, HertzContact, Table, UniformField

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "lammps_cylinder.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("lammps_cylinder", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def state_of(simulation):
    return simulation.magnet_system.read_state(simulation.context)


# --------------------------------------------------------------------------------- the cylinder's law, bit for bit
def test_granular_spheres_are_the_cylinder_scene_bit_for_bit():
    """The cylinder scene (N = 6, P = 18, M = 12, E = 1 GPa) and a spheres scene given its state, radius, material,
    gravity, clamp and granular parameters: 100 native steps from a perturbed start (every seed contact closes and
    slides) give the same positions, dipoles, velocities and spins to the bit."""
    cylinder = CylinderScene(6, straight=12, youngs_modulus=1e9)
    start = cylinder.assembly()
    velocities = np.random.default_rng(1).normal(0.0, 1e-3, start.positions.shape)
    velocities[list(start.clamped)] = 0.0
    start = start.with_state(start.positions, start.directions, velocities, np.zeros_like(velocities))
    spheres = SpheresScene(start.positions, start.directions, cylinder.radius, cylinder.remanence, cylinder.density,
                           velocities, None, start.clamped, gravity=cylinder.gravity, table_friction=cylinder.friction,
                           restitution=cylinder.restitution, contact="granular",
                           youngs_modulus=cylinder.youngs_modulus, friction=cylinder.friction)
    states = []
    for scene in (cylinder, spheres):
        simulation = create_simulation(scene.build(EngineOptions(), assembly=start), dt=1e-5)
        assert simulation.magnet_system.integrator == "native"
        simulation.step(100)
        states.append(state_of(simulation))
    for name in ("positions", "directions", "velocities", "angular_velocities"):
        assert np.array_equal(getattr(states[0], name), getattr(states[1], name)), name
    assert np.abs(states[0].positions - start.positions).max() > 1e-6     # it moved: the comparison is not empty


# ------------------------------------------------------------------------------------- per-sphere properties
def test_assembly_per_sphere_masses_moments_and_overlap_rule():
    radii, remanences, densities = np.array([3e-3, 2e-3, 1e-3]), np.array([1.195, 0.0, 0.5]), np.array([7500, 7850, 2500])
    positions = [[0, 0, 0], [5e-3, 0, 0], [0, 4e-3, 0]]     # 0-1 touch (3 + 2 mm), 0-2 touch (3 + 1 mm)
    assembly = SphereAssembly(positions, [[1, 0, 0]] * 3, 3e-3, 1.195, 7500, radii=radii, remanences=remanences,
                              densities=densities)
    assert not assembly.uniform
    masses = 4 / 3 * math.pi * radii**3 * densities
    assert np.allclose(assembly.masses, masses, rtol=1e-15)
    assert np.allclose(assembly.moments_of_inertia, 0.4 * masses * radii**2, rtol=1e-15)
    assert np.allclose(assembly.dipole_moments, 4 / 3 * math.pi * radii**3 * remanences / mu_0, rtol=1e-14)
    assert assembly.dipole_moments[1] == 0.0
    with pytest.raises(InputError, match="spheres 0 and 1 overlap"):
        SphereAssembly([[0, 0, 0], [4.9e-3, 0, 0]], [[1, 0, 0]] * 2, 3e-3, 1.195, radii=[3e-3, 2e-3])
    with pytest.raises(InputError, match="remanences of sphere 1 must be a finite number >= 0"):
        SphereAssembly(positions, [[1, 0, 0]] * 3, 3e-3, 1.195, remanences=[1.0, -1.0, 1.0])
    with pytest.raises(InputError, match=r"radii must have one value per sphere, shape \(3,\)"):
        SphereAssembly(positions, [[1, 0, 0]] * 3, 3e-3, 1.195, radii=[1e-3, 1e-3])
    same = SphereAssembly([[0, 0, 0], [6e-3, 0, 0]], [[1, 0, 0]] * 2, 3e-3, 1.195, radii=[3e-3, 3e-3])
    assert same.uniform                                 # the reference's values everywhere: the identical-sphere code


def test_polydisperse_energies_are_the_exact_sums():
    """Three spheres of their own radius, remanence (one non-magnetic) and density, pressed together and into the
    table, in a field, under gravity, moving and spinning: every energy of the custom forces equals its sum written
    out here (Hertz constant (4/3) E* sqrt(R*) of the pair's effective radius, the table's of R* = a_i)."""
    radii, remanences, densities = np.array([3e-3, 2e-3, 1.5e-3]), np.array([1.195, 0.0, 0.8]), np.array([7500, 7850, 7000])
    directions = np.array([[1, 0, 0], [0, 0, 1], [0.6, 0.8, 0]])
    positions = np.array([[0, 0, 2.99e-3], [4.9e-3, 0, 2.0e-3], [-1e-3, 4.45e-3, 1.6e-3]])
    rng = np.random.default_rng(3)
    v, w = rng.normal(0, 0.1, (3, 3)), rng.normal(0, 10, (3, 3))
    assembly = SphereAssembly(positions, directions, 3e-3, 1.195, 7500, v, w, allowed_overlap=1e-4, radii=radii,
                              remanences=remanences, densities=densities)
    field, g = np.array([1e-3, -2e-3, 5e-3]), 9.81
    msys = build_system(assembly, [Dipoles(), HertzContact(), Gravity(g), UniformField(tuple(field)), Table()],
                        EngineOptions(platform="Reference"))
    assert msys.dipole_engine == "custom"
    simulation = create_simulation(msys, dt=1e-7)
    energies = simulation.energies()
    moments = assembly.dipole_moments[:, None] * directions
    dipole = 0.0
    for i in range(3):
        for j in range(i + 1, 3):
            r = positions[j] - positions[i]
            d = np.linalg.norm(r)
            dipole += mu_0 / (4 * math.pi) * (moments[i] @ moments[j] - 3 * (moments[i] @ r) * (moments[j] @ r)
                                              / d**2) / d**3
    e_star = units.NDFEB_YOUNG_MODULUS / (2 * (1 - units.NDFEB_POISSON_RATIO**2))
    contact = 0.0
    for i in range(3):
        for j in range(i + 1, 3):
            delta = radii[i] + radii[j] - np.linalg.norm(positions[j] - positions[i])
            if delta > 0:
                contact += 0.4 * 4 / 3 * e_star * math.sqrt(radii[i] * radii[j] / (radii[i] + radii[j])) * delta**2.5
    table = sum(0.4 * 4 / 3 * e_star * math.sqrt(a) * max(0.0, a - z)**2.5 for a, z in zip(radii, positions[:, 2]))
    masses = assembly.masses
    expected = {"dipole": dipole, "contact": contact, "table": table, "gravity": float(masses @ positions[:, 2]) * g,
                "field": -float(np.sum(moments @ field)),
                "kinetic_translational": 0.5 * float(masses @ np.sum(v**2, axis=1)),
                "kinetic_rotational": 0.5 * float(assembly.moments_of_inertia @ np.sum(w**2, axis=1))}
    assert contact > 0 and table > 0                 # both laws are loaded: a pair and two spheres on the table
    for name, value in expected.items():
        # the custom forces evaluate the same closed forms in double precision (Lepton); 1e-9 leaves room for
        # their order of operations, and a wrong effective radius (a/2 of the reference) is off by 10 % or more
        assert energies[name] == pytest.approx(value, rel=1e-9, abs=1e-15), name


@pytest.mark.parametrize("integrator", ["custom", "native"])
def test_unequal_spheres_collide_conserving_momentum_and_energy(integrator):
    """Two elastic Hertz spheres of 3 and 1.5 mm (masses 8:1 times their density ratio) collide head on and
    obliquely: momentum is conserved to round-off (the pair force is equal and opposite whatever the masses),
    energy to the Verlet step's error, and the light sphere bounces back, as an elastic collision of masses
    m1 > m2 must."""
    assembly = SphereAssembly([[0, 0, 0], [4.5e-3, 0.3e-3, 0]], [[0, 0, 1], [0, 0, 1]], 3e-3, 1.195, 7500,
                              [[0.1, 0, 0], [-0.5, 0, 0]], radii=[3e-3, 1.5e-3], remanences=[0.0, 0.0],
                              densities=[7500, 2500])
    msys = build_system(assembly, [Dipoles(), HertzContact()], EngineOptions(platform="Reference",
                                                                             integrator=integrator))
    simulation = create_simulation(msys, dt=2e-8)
    e0 = simulation.energies()["total"]
    p0 = assembly.masses @ assembly.velocities
    simulation.step(2000)
    state = state_of(simulation)
    assert np.abs(assembly.masses @ state.velocities - p0).max() < 1e-12 * np.abs(p0).max()
    # dt = 2e-8 s resolves the ~5 us contact with ~100 steps: the energy error of velocity Verlet is ~1e-5
    assert simulation.energies()["total"] == pytest.approx(e0, rel=1e-4)
    assert state.velocities[1, 0] > 0 and simulation.energies()["contact"] == 0.0    # bounced, apart again


def test_native_pair_kernels_refuse_spheres_of_their_own_sizes():
    assembly = SphereAssembly([[0, 0, 3e-3], [6e-3, 0, 2e-3]], [[1, 0, 0]] * 2, 3e-3, 1.195, radii=[3e-3, 2e-3])
    with pytest.raises(InputError, match="dipole_engine: the native dipole and contact kernels take spheres of one"):
        build_system(assembly, [Dipoles(), HertzContact()], EngineOptions(dipole_engine="native"))
    # the hertz law's damping node takes one size: 'auto' runs the CustomIntegrator, 'native' says why not
    terms = [Dipoles(), HertzContact(), ContactDamping(0.5)]
    assert build_system(assembly, terms, EngineOptions()).integrator == "custom"
    with pytest.raises(InputError, match="does not carry the term.*contact_damping"):
        build_system(assembly, terms, EngineOptions(integrator="native"))


# ------------------------------------------------------------------------------------------- against LAMMPS
def lammps_of(bench, scene: SpheresScene, dt: float, workdir: Path):
    """``scene`` (granular, table, gravity) in LAMMPS: per-atom diameter, mass and dipole moment; ``pair
    granular`` and ``fix wall/gran`` of the same ``hertz/material ... coeff_restitution ... mindlin`` law as
    benchmarks/lammps_cylinder.py, ``fix gravity``; returns the instance and a reader of per-atom arrays."""
    assembly = scene.assembly()
    n, a = assembly.n_spheres, assembly.sphere_radii.tolist()
    x = assembly.positions.tolist()
    mu = (assembly.directions * assembly.dipole_moments[:, None]).tolist()
    margin = 40 * max(a)
    low, high = (np.min(x, 0) - margin).tolist(), (np.max(x, 0) + margin).tolist()
    low[2] = -2 * max(a)
    lines = ["omm-magnets spheres", "", f"{n} atoms", "1 atom types", "",
             f"{low[0]!r} {high[0]!r} xlo xhi", f"{low[1]!r} {high[1]!r} ylo yhi", f"{low[2]!r} {high[2]!r} zlo zhi",
             "", "Atoms # hybrid sphere dipole", ""]
    for i in range(n):
        lines.append(f"{i + 1} 1 {x[i][0]!r} {x[i][1]!r} {x[i][2]!r} {2 * a[i]!r} "
                     f"{float(assembly.sphere_densities[i])!r} 0.0 {mu[i][0]!r} {mu[i][1]!r} {mu[i][2]!r}")
    lines += ["", "Velocities", ""]
    for i in range(n):
        v, w = assembly.velocities[i].tolist(), assembly.angular_velocities[i].tolist()
        lines.append(f"{i + 1} {v[0]!r} {v[1]!r} {v[2]!r} {w[0]!r} {w[1]!r} {w[2]!r}")
    data = workdir / "spheres.data"
    data.write_text("\n".join(lines) + "\n")
    law = (f"hertz/material {scene.granular_modulus!r} {scene.granular_restitution!r} "
           f"{scene.granular_poisson_ratio!r} damping coeff_restitution tangential mindlin NULL 1.0")
    commands = ["units si", "dimension 3", "boundary f f f", "atom_style hybrid sphere dipole",
                "atom_modify map array sort 0 0.0", "newton off", "comm_modify vel yes", f"read_data {data}"]
    commands += [f"set atom {i + 1} mass {m!r}" for i, m in enumerate(assembly.masses.tolist())]
    commands += [f"pair_style hybrid/overlay lj/cut/dipole/cut 1e-3 {3 * margin!r} granular",
                 "pair_coeff * * lj/cut/dipole/cut 0.0 1e-3",
                 f"pair_coeff * * granular {law} {scene.granular_friction!r}",
                 f"dielectric {bench.LAMMPS_QQR2E / (units.MU0 / (4 * math.pi))!r}",
                 f"neighbor {0.2 * max(a)!r} nsq", "neigh_modify every 1 delay 0 check yes",
                 "fix integrate all nve/sphere update dipole",
                 f"fix table all wall/gran granular {law} {scene.table_friction!r} zplane 0.0 NULL",
                 f"fix gravity all gravity {scene.gravity!r} vector 0.0 0.0 -1.0",
                 f"timestep {dt!r}", "thermo 0", "run 0"]
    lmp = bench.import_lammps()(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    for command in commands:
        lmp.command(command)

    def atoms(name):
        values, ids = np.array(lmp.numpy.extract_atom(name)), np.array(lmp.numpy.extract_atom("id"))
        return values[np.argsort(ids)][:, :3].copy()
    return lmp, atoms


def unequal_pair(remanences) -> SpheresScene:
    """A 3 mm and a 2 mm sphere (densities 7500 and 7850) on the table, 0.21 mm apart, closing obliquely at
    0.13 m/s and spinning: within 2 ms they collide (normal damping, tangential spring, Coulomb slip) and both
    roll and slide on the table."""
    return SpheresScene([[0, 0, 3e-3], [5.1e-3, 0.4e-3, 2e-3]], [[1, 0, 0], [0.8, 0.6, 0]], 3e-3, 1.195, 7500,
                        [[0.05, 0.02, 0], [-0.08, 0.01, 0]], [[0, 10, 20], [5, -3, 0]], (), gravity=9.81,
                        table_friction=0.4, restitution=0.7, contact="granular", youngs_modulus=1e9, friction=0.3,
                        radii=[3e-3, 2e-3], remanences=remanences, densities=[7500, 7850])


def test_steel_spheres_of_two_sizes_step_as_lammps_pair_granular(bench, tmp_path):
    """Two non-magnetic (steel) spheres of 3 and 2 mm: every 100 steps of 1000 (2 ms: the oblique impact, its
    stick and slip, the rolling on the table) LAMMPS and the package agree to round-off. Both are velocity Verlet
    with the contact force at the same points, and without dipoles nothing else differs (the dipole update is where
    the two codes part, test below), so the tolerance is round-off grown over the run: 1e-10 of the motion in
    position, 1e-9 of the speeds; a law with the reference's R* = a/2 or m* = m/2 for the unequal pair is off by
    1e-2 or more of them."""
    reason = bench.lammps_unavailable()
    if reason:
        pytest.skip(reason)
    scene, dt = unequal_pair([0.0, 0.0]), 2e-6
    start = scene.assembly()
    lmp, atoms = lammps_of(bench, scene, dt, tmp_path)
    simulation = create_simulation(scene.build(EngineOptions()), dt=dt)
    assert simulation.magnet_system.integrator == "native"
    for _ in range(10):
        lmp.command("run 100 pre no post no")
        simulation.step(100)
        state = state_of(simulation)
        motion = np.abs(state.positions - start.positions).max()
        assert np.abs(atoms("x") - state.positions).max() < 1e-10 * motion
        assert np.abs(atoms("v") - state.velocities).max() < 1e-9 * np.abs(state.velocities).max()
        assert np.abs(atoms("omega") - state.angular_velocities).max() < 1e-9 * np.abs(state.angular_velocities).max()
    # the impact happened: the spin changed by far more than round-off, and the pair separated again or rolls
    assert np.abs(state.angular_velocities - start.angular_velocities).max() > 1.0
    lmp.close()


def test_magnets_of_two_sizes_track_lammps_within_the_dipole_update(bench, tmp_path):
    """The same pair as magnets (1.195 T and 0.8 T): over 200 steps the two codes differ far less than the
    package's own run does from its run at dt/2 (as tests/test_lammps_cylinder.py: the codes share the law and the
    scheme and part only by the dipole update, LAMMPS's first-order step against the exact rotation, measured
    1e-3 of the truncation here); a wrong per-sphere moment or mass is off by a fraction of the motion."""
    reason = bench.lammps_unavailable()
    if reason:
        pytest.skip(reason)
    scene, dt = unequal_pair([1.195, 0.8]), 2e-6
    start = scene.assembly()
    lmp, atoms = lammps_of(bench, scene, dt, tmp_path)
    full = create_simulation(scene.build(EngineOptions()), dt=dt)
    half = create_simulation(scene.build(EngineOptions()), dt=dt / 2)
    for _ in range(2):
        lmp.command("run 100 pre no post no")
        full.step(100)
        half.step(200)
        x, x_half = state_of(full).positions, state_of(half).positions
        assert np.abs(atoms("x") - x).max() < 0.1 * np.abs(x_half - x).max()
    assert np.abs(x - start.positions).max() > 1e4 * np.abs(atoms("x") - x).max()
    lmp.close()


# ------------------------------------------------------------------------------------------------ the command
def test_csv_columns_by_name_with_per_sphere_properties(tmp_path):
    path = tmp_path / "s.csv"
    path.write_text("radius,x,y,z,mx,my,mz,remanence,density\n3e-3,0,0,0.003,1,0,0,1.195,7500\n"
                    "2e-3,0.005,0,0.002,1,0,0,0,7850\n")
    spheres = read_spheres_csv(path)
    assert np.array_equal(spheres.positions, [[0, 0, 0.003], [0.005, 0, 0.002]])
    assert np.array_equal(spheres.radii, [3e-3, 2e-3]) and np.array_equal(spheres.remanences, [1.195, 0])
    assert spheres.velocities is None and spheres.spins is None
    legacy = tmp_path / "legacy.csv"                       # any header names: read by position, as before
    legacy.write_text("a,b,c,d,e,f,g,h,i\n0,0,0.003,0,0,1,0.1,0,0\n")
    assert np.array_equal(read_spheres_csv(legacy).velocities, [[0.1, 0, 0]])
    for text, message in (("x,y,z,mx,my,mz,radius\n0,0,0,1,0,0,-1\n", "radius must be > 0 m, got -1"),
                          ("x,y,z,mx,my,mz,vx\n0,0,0,1,0,0,1\n", "gives vx without vy,vz"),
                          ("x,y,z,mx,my,mz,size\n0,0,0,1,0,0,1\n", "unknown: size"),
                          ("x,y,z,mx,my,radius\n0,0,0,1,0,1\n", "lacks the column")):
        path.write_text(text)
        with pytest.raises(InputError, match=message):
            read_spheres_csv(path)


def test_run_spheres_granular_with_steel_and_magnets(tmp_path, capsys):
    """``run spheres --contact granular`` on a CSV of a magnet and a smaller steel sphere on the table: it runs,
    records each sphere's values, and options of the other law are refused naming them (exit 2, nothing written)."""
    path = tmp_path / "s.csv"
    path.write_text("x,y,z,mx,my,mz,vx,vy,vz,radius,remanence\n0,0,0.003,1,0,0,0,0,0,3e-3,1.195\n"
                    "0.00491,0,0.002,1,0,0,-0.05,0,0,2e-3,0\n")
    out = tmp_path / "run"
    common = ["run", "spheres", "--input", str(path), "--duration", "5e-4", "--dt", "1e-6", "--gravity", "9.81",
              "--table-friction", "0.4", "--no-pictures", "--no-progress"]
    assert cli_main(common + ["--contact", "granular", "--youngs-modulus", "1e9", "--friction", "0.2",
                              "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    parameters = summary["parameters"]
    assert parameters["sphere_radii"] == [3e-3, 2e-3] and parameters["sphere_remanences"] == [1.195, 0.0]
    assert parameters["integrator"] == "native" and parameters["dipole_engine"] == "custom"
    terms = {t["term"]: t for t in parameters["terms"]}
    assert terms["granular_contact"]["friction"] == 0.2 and terms["granular_contact"]["table_friction"] == 0.4
    assert summary["energies_final_J"]["dissipated_sphere_normal_damping"] > 0      # the steel sphere hit the magnet
    for bad, option in ((["--contact", "granular", "--contact-stiffness", "1e9"], "--contact-stiffness"),
                        (["--friction", "0.2"], "--friction")):
        assert cli_main(common + bad + ["--out", str(tmp_path / "refused")]) == 2
        assert option in capsys.readouterr().err
        assert not (tmp_path / "refused").exists()


def test_the_animation_draws_each_sphere_at_its_size(tmp_path):
    """A run of a magnet and a smaller steel ball writes its animation with the steel ball at its radius and no
    arrow (the dipole of a non-magnetic sphere is no physical direction)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from omm_magnets.analysis.animation import _SpheresArtist
    from omm_magnets.trajectory import load_trajectory

    path = tmp_path / "s.csv"
    path.write_text("x,y,z,mx,my,mz,radius,remanence\n0,0,0,1,0,0,3e-3,1.195\n0.006,0,0,1,0,0,2e-3,0\n")
    assert cli_main(["run", "spheres", "--input", str(path), "--duration", "2e-5", "--dt", "1e-6", "--no-progress",
                     "--out", str(tmp_path / "run")]) == 0
    assert (tmp_path / "run" / "animation.gif").stat().st_size > 0
    figure, ax = plt.subplots()
    artist = _SpheresArtist(ax, load_trajectory(tmp_path / "run" / "trajectory.h5"), (0, 1), 0)
    assert np.allclose(artist.radii_mm, [3.0, 2.0]) and artist.arrow_scale[1, 0] == 0 < artist.arrow_scale[0, 0]
    plt.close(figure)
