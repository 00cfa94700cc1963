"""The native plugin forces against the custom forces they replace: MagnetDipoleForce against the
CustomCompoundBondForce (and the numpy sums), MagnetHertzContactForce against the all-pairs CustomBondForce.

Every comparison is between two double-precision evaluations of the same closed form that differ only in the
order of the floating-point operations, so they agree to a few hundred ulps: hence the 1e-12 relative tolerances.
"""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import openmm
import pytest

from omm_magnets import dipolar, forces
from omm_magnets.engine import EngineOptions, SphereAssembly, build_system, create_simulation
from omm_magnets.terms import Dipoles, HertzContact
from omm_magnets.errors import InputError
from omm_magnets.native import build, native_contact_force, native_dipole_force
from omm_magnets.systems.geometry import ring_of_spheres

ROUND_OFF = 1e-12   # two orderings of the same double-precision sum over <= 1e4 pairs


def _toolchain_or_skip():
    try:
        return build.find_toolchain()
    except build.NativeBuildError as error:
        pytest.skip(f"native plugin cannot be built here: {error}")


@pytest.fixture(scope="module")
def plugin(native_plugin):
    """The loaded plugin; a skip only when the compiler or OpenMM's headers are missing, a failure otherwise
    (tests/conftest.py)."""
    return native_plugin


def evaluate(force, positions, platform="CPU", parameters=None, properties=None):
    """Energy and forces of ``force`` alone for particle positions ``positions`` (2n x 3)."""
    system = openmm.System()
    for _ in range(len(positions)):
        system.addParticle(1.0)
    system.addForce(force)
    context = openmm.Context(system, openmm.VerletIntegrator(1e-6), openmm.Platform.getPlatformByName(platform),
                             properties or {})
    context.setPositions(positions)
    for name, value in (parameters or {}).items():
        context.setParameter(name, value)
    state = context.getState(getEnergy=True, getForces=True)
    return state.getPotentialEnergy()._value, state.getForces(asNumpy=True)._value


def native_configuration(random_configuration, n, seed, unit=True, box=None):
    """Centres uniform in a cube of side ``3 n^(1/3)`` with no two closer than 2, directions random."""
    return random_configuration(np.random.default_rng(seed), n, 0.0, box or 3.0 * n ** (1 / 3), 2.0, unit)


def relative_error(a, b, scale=None):
    """max |a - b| over ``scale`` (default max |b|)."""
    scale = np.max(np.abs(b)) if scale is None else scale
    return np.max(np.abs(np.asarray(a) - np.asarray(b))) / scale


def torque_scale(directions, orientation_forces):
    """max|m| max|f_m|: the size of the products in m x f_m, hence of its round-off (a ring's torques are ~0)."""
    return np.max(np.linalg.norm(directions, axis=1)) * np.max(np.linalg.norm(orientation_forces, axis=1))


def assert_same_as_custom(centres, directions, prefactor, platform="CPU"):
    n = len(centres)
    positions = np.vstack([centres, directions])
    e_native, f_native = evaluate(native_dipole_force(n, prefactor), positions, platform)
    e_custom, f_custom = evaluate(forces.dipole_force(n, prefactor), positions, platform)
    assert abs(e_native - e_custom) <= ROUND_OFF * abs(e_custom)
    assert relative_error(f_native[:n], f_custom[:n]) <= ROUND_OFF
    assert relative_error(f_native[n:], f_custom[n:]) <= ROUND_OFF
    torque_native = np.cross(directions, f_native[n:])
    torque_custom = np.cross(directions, f_custom[n:])
    scale = torque_scale(directions, f_custom[n:])
    assert relative_error(torque_native, torque_custom, scale) <= ROUND_OFF
    # Independent truth: the exact numpy pair sums of omm_magnets.dipolar (no OpenMM, no C++), same prefactor;
    # a third ordering of the same sums, so the same round-off bound.
    assert abs(e_native - dipolar.dipole_energy(centres, directions, prefactor)) <= ROUND_OFF * abs(e_custom)
    assert relative_error(f_native[:n], dipolar.dipole_forces(centres, directions, prefactor),
                          np.max(np.abs(f_custom[:n]))) <= ROUND_OFF
    assert relative_error(torque_native, dipolar.dipole_torques(centres, directions, prefactor), scale) <= ROUND_OFF
    return e_native, f_native


@pytest.mark.parametrize("platform", ["CPU", "Reference"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_configurations_match_custom_force(plugin, platform, seed, random_configuration):
    centres, directions = native_configuration(random_configuration, 15, seed)
    assert_same_as_custom(centres, directions, prefactor=1.7, platform=platform)


@pytest.mark.parametrize("n", [2, 3, 4, 5, 7, 8, 9, 12, 13, 16, 17, 20, 21, 24, 27, 28, 29])
def test_every_block_layout_matches_custom_force(plugin, random_configuration, n):
    # The AVX-512 tiles deal the spheres into blocks of 8, the last 1-4 into a half block held twice in a vector
    # (n = 20: 8 + 8 + 4), the last 5-7 into a padded block: every remainder mod 8, with and without full blocks
    # before it, must give the custom force's sums (and the AVX2/portable rows elsewhere the same).
    centres, directions = native_configuration(random_configuration, n, seed=100 + n)
    assert_same_as_custom(centres, directions, prefactor=0.9)


def test_non_unit_orientation_vectors_match_custom_force(plugin, random_configuration):
    # Off the unit sphere the m-derivative is tested in every direction, not only the tangential one.
    centres, directions = native_configuration(random_configuration, 10, seed=7, unit=False)
    assert_same_as_custom(centres, directions, prefactor=0.3)


@pytest.mark.parametrize("platform", ["CPU", "Reference"])
def test_multithreaded_sizes_match_custom_force(plugin, random_configuration, platform):
    # 150 spheres = 11175 pairs: above the kernel's one-thread threshold (10000 pairs), so the rows are split over
    # the kernel's own threads on either platform.
    centres, directions = native_configuration(random_configuration, 150, seed=11)
    assert_same_as_custom(centres, directions, prefactor=4 * np.pi / 9)
    _, reference = evaluate(forces.dipole_force(150, 1.0), np.vstack([centres, directions]))
    for threads in (1, 2, 3):
        _, split = evaluate(native_dipole_force(150, 1.0, threads=threads), np.vstack([centres, directions]),
                            platform)
        assert relative_error(split, reference) <= ROUND_OFF


@pytest.mark.parametrize("n", [12, 100])
def test_ring_matches_custom_force_and_numpy_sums(plugin, n):
    centres, directions = ring_of_spheres(n)
    k = 4 * np.pi / 9
    energy, force = assert_same_as_custom(centres, directions, prefactor=k)
    # Independent truth: the exact numpy sums of omm_magnets.dipolar (natural units, same prefactor).
    assert energy == pytest.approx(dipolar.dipole_energy(centres, directions, k), rel=ROUND_OFF)
    assert relative_error(force[:n], dipolar.dipole_forces(centres, directions, k)) <= ROUND_OFF
    torque = np.cross(directions, force[n:])
    scale = torque_scale(directions, force[n:])
    assert relative_error(torque, dipolar.dipole_torques(centres, directions, k), scale) <= ROUND_OFF


def test_prefactor_is_a_settable_global_parameter(plugin, random_configuration):
    centres, directions = native_configuration(random_configuration, 8, seed=5)
    positions = np.vstack([centres, directions])
    e1, f1 = evaluate(native_dipole_force(8, 1.0), positions)
    e3, f3 = evaluate(native_dipole_force(8, 1.0), positions, parameters={"k_dip": 3.0})
    assert e3 == pytest.approx(3 * e1, rel=1e-15)         # linear in k: one multiplication, exact to an ulp
    assert relative_error(f3, 3 * f1) <= 1e-15


def test_force_group_and_system_serialisation(plugin, random_configuration):
    centres, directions = native_configuration(random_configuration, 6, seed=9)
    n = len(centres)
    system = openmm.System()
    for _ in range(2 * n):
        system.addParticle(1.0)
    force = native_dipole_force(n, 2.0)
    force.setForceGroup(5)
    system.addForce(force)
    clone = openmm.XmlSerializer.deserialize(openmm.XmlSerializer.serialize(system))
    context = openmm.Context(clone, openmm.VerletIntegrator(1e-6), openmm.Platform.getPlatformByName("CPU"))
    context.setPositions(np.vstack([centres, directions]))
    in_group = context.getState(getEnergy=True, groups={5}).getPotentialEnergy()._value
    other = context.getState(getEnergy=True, groups={0}).getPotentialEnergy()._value
    assert other == 0.0
    assert in_group == pytest.approx(dipolar.dipole_energy(centres, directions, 2.0), rel=ROUND_OFF)


def test_bad_input(plugin):
    with pytest.raises(InputError, match="n must be"):
        native_dipole_force(-1, 1.0)
    with pytest.raises(InputError, match="prefactor"):
        native_dipole_force(3, float("nan"))
    system = openmm.System()
    system.addParticle(1.0)
    system.addForce(native_dipole_force(3, 1.0))
    with pytest.raises(openmm.OpenMMException, match="at least 2 n particles"):
        openmm.Context(system, openmm.VerletIntegrator(1e-6), openmm.Platform.getPlatformByName("CPU"))


def test_rigid_dipole_dynamics_same_trajectory(plugin):
    # A pinched ring with Hertz contacts: the dipole torques and forces drive a nontrivial motion in 100 steps.
    centres, directions = ring_of_spheres(16)
    phi = np.arctan2(centres[:, 1], centres[:, 0])
    centres[:, :2] *= 1.02 * (1 + 0.02 * np.cos(2 * phi))[:, None]
    directions[:, 2] += 0.1 * np.sin(3 * phi)     # out of the plane, so all three torque components act
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    states = []
    for engine in ("custom", "native"):
        msys = build_system(SphereAssembly.from_natural(centres, directions, 3e-3, 1.195),
                            [Dipoles(), HertzContact(4.4e6)], EngineOptions(dipole_engine=engine, integrator="custom"))
        assert msys.parameters["dipole_engine"] == engine
        simulation = create_simulation(msys, dt=2e-6, platform="CPU")
        simulation.step(100)
        state = simulation.context.getState(getPositions=True, getVelocities=True)
        states.append((state.getPositions(asNumpy=True)._value, state.getVelocities(asNumpy=True)._value))
    (x_custom, v_custom), (x_native, v_native) = states
    moved = np.max(np.abs(x_custom - np.vstack([centres * 3.0, directions])))
    assert moved > 1e-6                                   # the comparison is about a real motion
    assert relative_error(x_native, x_custom) <= 1e-10    # round-off grown over 100 steps stays far below 1e-10
    assert relative_error(v_native[:16], v_custom[:16]) <= 1e-10
    assert relative_error(v_native[16:32], v_custom[16:32]) <= 1e-10


BUILD_SCRIPT = textwrap.dedent("""
    import sys, time
    time.sleep(float(sys.argv[1]))
    from omm_magnets.native.build import ensure_built
    path, built = ensure_built()
    print(path, built)
""")


def test_build_cache_is_locked_and_reused(tmp_path):
    _toolchain_or_skip()
    env = dict(os.environ, OMM_MAGNETS_CACHE=str(tmp_path))
    # Two processes race on an empty cache: the lock lets exactly one compile, the other reuses its library.
    racers = [subprocess.Popen([sys.executable, "-c", BUILD_SCRIPT, delay], env=env, text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE) for delay in ("0", "0.5")]
    results = [racer.communicate(timeout=300) for racer in racers]
    assert all(racer.returncode == 0 for racer in racers), [err for _, err in results]
    lines = [out.split() for out, _ in results]
    assert lines[0][0] == lines[1][0]
    assert sorted(line[1] for line in lines) == ["False", "True"]
    library = lines[0][0]
    mtime = os.stat(library).st_mtime_ns
    # A third build in this process finds it: no compiler run, the file untouched.
    old = os.environ.get("OMM_MAGNETS_CACHE")
    os.environ["OMM_MAGNETS_CACHE"] = str(tmp_path)
    try:
        path, built = build.ensure_built()
    finally:
        if old is None:
            del os.environ["OMM_MAGNETS_CACHE"]
        else:
            os.environ["OMM_MAGNETS_CACHE"] = old
    assert (str(path), built) == (library, False)
    assert os.stat(library).st_mtime_ns == mtime


def test_build_key_follows_source_and_openmm_version(monkeypatch, tmp_path):
    toolchain = _toolchain_or_skip()
    key = build.build_key(toolchain)
    for source in build.source_files():
        (tmp_path / source.name).write_bytes(source.read_bytes() + b"// edited\n")
    monkeypatch.setattr(build, "SOURCE_DIR", tmp_path)
    assert build.build_key(toolchain) != key
    monkeypatch.undo()
    monkeypatch.setattr(openmm.version, "full_version", openmm.version.full_version + "-other")
    assert build.build_key(toolchain) != key
    monkeypatch.undo()
    assert build.build_key(toolchain) == key
    monkeypatch.setattr(build, "CXX_FLAGS", build.CXX_FLAGS + ("-g",))
    assert build.build_key(toolchain) != key


def test_missing_compiler_gives_reason(monkeypatch):
    monkeypatch.setenv("CXX", "no-such-compiler-xyz")
    with pytest.raises(build.NativeBuildError, match="no C\\+\\+ compiler"):
        build.find_toolchain()


def test_single_sphere_has_no_pairs(plugin):
    energy, force = evaluate(native_dipole_force(1, 1.0), np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    assert energy == 0.0 and not np.any(force)


def test_unavailable_reports_reason_in_fresh_process(tmp_path):
    # With no compiler and an empty cache the caller gets (False, reason) and no exception.
    env = dict(os.environ, OMM_MAGNETS_CACHE=str(tmp_path), CXX="no-such-compiler-xyz")
    script = "from omm_magnets.native import native_available; print(native_available())"
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("(False, ") and "no C++ compiler" in out.stdout


# --- MagnetHertzContactForce against the CustomBondForce it replaces -------------------------------------------

def overlapping_configuration(n, seed, clamped_fraction=0.3):
    """Centres uniform in a cube packed so that about one sphere in two overlaps a neighbour (diameter 2), some
    clamped; orientation particles placed on top of the centres, so a force that wrongly used them would show."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0, 1.9 * n ** (1 / 3), (n, 3))
    clamped = sorted(rng.choice(n, int(clamped_fraction * n), replace=False).tolist())
    orientations = centres + rng.normal(scale=0.1, size=(n, 3))
    return np.vstack([centres, orientations]), clamped


def overlapping_pairs(centres, d0, clamped=()):
    """(all overlapping pairs, overlapping pairs with both spheres clamped), by brute force."""
    i, j = np.triu_indices(len(centres), 1)
    close = np.linalg.norm(centres[j] - centres[i], axis=1) < d0
    both = np.isin(i, clamped) & np.isin(j, clamped)
    return int(np.sum(close)), int(np.sum(close & both))


def assert_contact_same_as_custom(positions, n, diameter, stiffness, clamped=(), offset=0.0, platform="CPU",
                                  parameters=None, properties=None, **search):
    native = native_contact_force(n, diameter, stiffness, clamped, offset, **search)
    e_native, f_native = evaluate(native, positions, platform, parameters, properties)
    custom = forces.hertz_contact_force(n, diameter, stiffness, clamped, offset)
    e_custom, f_custom = evaluate(custom, positions, platform, parameters)
    assert e_custom > 0                                        # the comparison is about real contacts
    assert abs(e_native - e_custom) <= ROUND_OFF * abs(e_custom)
    assert relative_error(f_native[:n], f_custom[:n]) <= ROUND_OFF
    assert not np.any(f_native[n:])                            # orientation (and other) particles untouched
    # Independent truth: the closed form by brute force in numpy, U = (2/5) k delta^{5/2} and F = k delta^{3/2} r_hat
    # over every pair but clamped-clamped ones, delta = diameter + offset - r (the same round-off bound).
    d0 = diameter + offset
    if parameters:
        d0 = parameters.get("d0", d0)                          # the forces' global parameters, set per Context
        stiffness = parameters.get("k_hertz", stiffness)
    energy, force = hertz_sums(positions[:n], d0, stiffness, clamped)
    assert abs(e_native - energy) <= ROUND_OFF * abs(e_custom)
    assert relative_error(f_native[:n], force, np.max(np.abs(f_custom[:n]))) <= ROUND_OFF
    return e_native, f_native


def hertz_sums(centres, d0, stiffness, clamped=()):
    """Energy and forces of the Hertz contact by brute force over all pairs (numpy)."""
    i, j = np.triu_indices(len(centres), 1)
    keep = ~(np.isin(i, clamped) & np.isin(j, clamped))
    i, j = i[keep], j[keep]
    r = centres[j] - centres[i]
    distance = np.linalg.norm(r, axis=1)
    delta = np.clip(d0 - distance, 0.0, None)
    energy = 0.4 * stiffness * np.sum(delta**2.5)
    pair = (stiffness * delta**1.5 / np.where(distance > 0, distance, 1.0))[:, None] * r
    force = np.zeros_like(centres)
    np.add.at(force, j, pair)
    np.add.at(force, i, -pair)
    return energy, force


@pytest.mark.parametrize("platform", ["CPU", "Reference"])
@pytest.mark.parametrize("n,seed", [(10, 1), (60, 2), (150, 3)])
def test_contact_random_overlaps_match_custom_force(plugin, platform, n, seed):
    # n = 10 and 60 build the pair list from all pairs (< 200 spheres), 150 too; the cell-built list is tested
    # below (all_pairs_below=0).
    positions, clamped = overlapping_configuration(n, seed)
    total, both_clamped = overlapping_pairs(positions[:n], 2.0, clamped)
    assert total >= n // 4 and (n < 60 or both_clamped > 0)   # overlaps present, and the clamped exclusion matters
    assert_contact_same_as_custom(positions, n, 2.0, 3.7, clamped, offset=0.05, platform=platform)


@pytest.mark.parametrize("threads", [1, 2, 3])
@pytest.mark.parametrize("all_pairs_below", [0, 10**9])
def test_contact_threaded_search_matches_custom_force(plugin, threads, all_pairs_below):
    # threads_above=0 splits the pair list of 200 spheres over the threads (the default starts above 20,000): the
    # list built from a cell list (all_pairs_below=0) or from all pairs (all_pairs_below=10**9).
    positions, clamped = overlapping_configuration(200, seed=4)
    assert_contact_same_as_custom(positions, 200, 2.0, 1.3, clamped, threads_above=0, threads=threads,
                                  all_pairs_below=all_pairs_below)


@pytest.mark.parametrize("n,seed", [(80, 5), (300, 7)])
def test_contact_all_pairs_and_cell_list_agree_to_the_bit(plugin, n, seed):
    # The Verlet list is kept in the order of the all-pairs loop however it was built, so the two builds must make
    # the same sums, not merely close ones.
    positions, clamped = overlapping_configuration(n, seed)
    e_cells, f_cells = evaluate(native_contact_force(n, 2.0, 1.0, clamped, all_pairs_below=0), positions)
    e_all, f_all = evaluate(native_contact_force(n, 2.0, 1.0, clamped, all_pairs_below=10**9), positions)
    assert e_cells > 0 and e_cells == e_all
    assert np.array_equal(f_cells, f_all)


_CONTACT_SUMS = """
import sys, numpy as np
sys.path.insert(0, {tests!r})
from test_native import overlapping_configuration, evaluate
from omm_magnets.native import native_contact_force
for n, seed in [(20, 1), (150, 2), (400, 3)]:
    positions, clamped = overlapping_configuration(n, seed)
    energy, force = evaluate(native_contact_force(n, 2.0, 1.3, clamped), positions)
    print(repr(energy), *map(repr, force[:n].ravel()))
"""


def test_unknown_simd_level_is_refused_naming_the_variable(monkeypatch):
    monkeypatch.setenv("OMM_MAGNETS_SIMD", "sse9")
    with pytest.raises(InputError, match="OMM_MAGNETS_SIMD.*avx512, avx2, portable"):
        native_contact_force(3, 2.0, 1.0)


def test_contact_vector_and_scalar_pairs_agree_to_the_bit(plugin):
    # On the 8-lane path ("avx512": native AVX-512, or SIMDe's emulation where the CPU lacks it) the pairs' square
    # roots and division run 8 at a time (correctly rounded, as the scalar ones, no fused multiply-adds) and the
    # sums are still taken pair by pair: the same numbers as the scalar pairs' that "avx2" and "portable" run
    # (measured faster on an AVX2 CPU, contact_pairs.cpp), to the bit.
    script = _CONTACT_SUMS.format(tests=str(Path(__file__).resolve().parent))
    runs = []
    for extra in ({}, {"OMM_MAGNETS_NO_AVX512": "1"}, {"OMM_MAGNETS_SIMD": "avx512"}, {"OMM_MAGNETS_SIMD": "avx2"}):
        env = dict(os.environ, **extra)
        out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr
        runs.append(out.stdout)
    assert runs[0] == runs[1] == runs[2] == runs[3] and len(runs[0].split()) == sum(1 + 3 * n for n in (20, 150, 400))


class ContactProbe:
    """One context holding a native and a custom Hertz contact (force groups 1 and 2), so that the native
    kernel's pair list lives from one setPositions to the next, as it does while a run steps."""

    def __init__(self, n, diameter, stiffness, clamped, **search):
        system = openmm.System()
        for _ in range(2 * n):
            system.addParticle(1.0)
        for group, force in ((1, native_contact_force(n, diameter, stiffness, clamped, **search)),
                             (2, forces.hertz_contact_force(n, diameter, stiffness, clamped))):
            force.setForceGroup(group)
            system.addForce(force)
        self.context = openmm.Context(system, openmm.VerletIntegrator(1e-6), openmm.Platform.getPlatformByName("CPU"))
        self.n = n

    def assert_agree(self, positions):
        self.context.setPositions(positions)
        native, custom = (self.context.getState(getEnergy=True, getForces=True, groups={g}) for g in (1, 2))
        e_native, e_custom = native.getPotentialEnergy()._value, custom.getPotentialEnergy()._value
        f_native, f_custom = native.getForces(asNumpy=True)._value, custom.getForces(asNumpy=True)._value
        assert abs(e_native - e_custom) <= ROUND_OFF * max(abs(e_custom), 1e-300)
        scale = max(np.max(np.abs(f_custom)), 1e-300)
        assert relative_error(f_native, f_custom, scale) <= ROUND_OFF
        return e_custom


def test_contact_pair_list_sees_two_spheres_closing_from_both_sides(plugin):
    # Two spheres 1.15 d0 apart (outside the list's 1.1 d0) close in on each other by 0.03 d0 each per call. Each
    # moves 0.09 d0 in all, under the skin (0.1 d0) but past half of it: the list must be rebuilt on the half skin
    # (a rule that waited for a full skin would miss the contact at 0.97 d0).
    d0 = 2.0
    probe = ContactProbe(2, d0, 1.0, [])
    positions = np.array([[0.0, 0.0, 0.0], [1.15 * d0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    energies = [probe.assert_agree(positions)]                      # the list is built here
    for _ in range(3):
        positions[0, 0] += 0.03 * d0
        positions[1, 0] -= 0.03 * d0
        energies.append(probe.assert_agree(positions))
    assert energies[:3] == [0.0, 0.0, 0.0] and energies[3] > 0


@pytest.mark.parametrize("all_pairs_below", [0, 10**9])
def test_contact_pair_list_follows_spheres_that_move(plugin, all_pairs_below):
    # The list holds the pairs closer than 1.1 d0 when built and is rebuilt once a sphere has moved 0.05 d0 from
    # where it was then. Three ways a wrong staleness rule would miss a contact, each checked against the custom
    # force (which tests every pair at every call): (1) many moves of 0.03 d0, each below the rebuild distance,
    # that add up to 0.45 d0 and close a gap that started at 0.3 d0; (2) a sphere teleported from far away onto
    # another; (3) d0 raised by 20 % through the context parameter.
    n, d0 = 60, 2.0
    positions, clamped = overlapping_configuration(n, seed=11, clamped_fraction=0.1)
    centres = positions[:n]
    free = [i for i in range(n) if i not in clamped]
    mover = free[0]
    gaps = np.linalg.norm(centres - centres[mover], axis=1)
    gaps[mover] = np.inf
    target = int(np.argmin(np.where(gaps > 1.3 * d0, gaps, np.inf)))
    start = centres[target] + (centres[mover] - centres[target]) / gaps[target] * 1.3 * d0
    positions[mover] = start
    probe = ContactProbe(n, d0, 1.7, clamped, all_pairs_below=all_pairs_below)
    probe.assert_agree(positions)
    direction = (centres[target] - start) / np.linalg.norm(centres[target] - start)
    for step in range(1, 16):                                       # (1) 15 x 0.03 d0 towards `target`
        positions[mover] = start + step * 0.03 * d0 * direction
        energy = probe.assert_agree(positions)
    assert np.linalg.norm(positions[mover] - centres[target]) < 0.9 * d0 and energy > 0
    far = free[1]
    positions[far] = [1e4, 1e4, 1e4]
    away = probe.assert_agree(positions)
    positions[far] = centres[free[2]] + [0.5 * d0, 0.0, 0.0]       # (2) from far away onto another sphere
    assert probe.assert_agree(positions) > away
    probe.context.setParameter("d0", 1.2 * d0)                      # (3) a larger contact distance
    wider = probe.assert_agree(positions)
    probe.context.setParameter("d0", d0)
    assert wider > probe.assert_agree(positions)
    assert overlapping_pairs(positions[:n], 1.2 * d0)[0] > overlapping_pairs(positions[:n], d0)[0]   # new pairs in


def test_contact_spread_out_spheres_use_wider_cells(plugin):
    # One sphere 1e6 diameters away would need ~1e18 cells of width d0: the grid widens its cells instead and must
    # still find every overlapping pair of the cluster.
    positions, clamped = overlapping_configuration(100, seed=6)
    positions[99] = [2e6, -1e6, 3e6]
    assert_contact_same_as_custom(positions, 100, 2.0, 2.0, clamped)


@pytest.mark.parametrize("n", [12, 200])
def test_contact_compressed_ring_matches_custom_force_and_closed_form(plugin, n):
    centres, directions = ring_of_spheres(n)
    centres *= 0.99                                           # every neighbour pair overlaps by 1 % of 2a
    positions = np.vstack([centres, directions])
    k, d0 = 2.5, 2.0
    energy, force = assert_contact_same_as_custom(positions, n, d0, k, clamped=[0, 1])
    # Independent truth: n - 1 equal neighbour overlaps (the clamped pair 0-1 is skipped), closed form.
    spacing = np.linalg.norm(centres[1] - centres[0])
    assert energy == pytest.approx((n - 1) * 0.4 * k * (d0 - spacing) ** 2.5, rel=ROUND_OFF)
    assert np.sum(force[:n], axis=0) == pytest.approx(np.zeros(3), abs=ROUND_OFF * np.max(np.abs(force)))


def test_contact_parameters_are_settable_global_parameters(plugin):
    # A larger d0 brings new pairs into contact: the search must use the context's d0, not the default.
    positions, clamped = overlapping_configuration(70, seed=8)
    before, _ = overlapping_pairs(positions[:70], 2.0)
    after, _ = overlapping_pairs(positions[:70], 2.6)
    assert after > before
    assert_contact_same_as_custom(positions, 70, 2.0, 1.0, clamped, parameters={"k_hertz": 4.5, "d0": 2.6})
    e1, f1 = evaluate(native_contact_force(70, 2.0, 1.0, clamped), positions)
    e3, f3 = evaluate(native_contact_force(70, 2.0, 1.0, clamped), positions, parameters={"k_hertz": 3.0})
    assert e3 == pytest.approx(3 * e1, rel=1e-15)             # linear in k: one multiplication, exact to an ulp
    assert relative_error(f3, 3 * f1) <= 1e-15


def test_contact_system_serialisation_keeps_clamps_and_group(plugin):
    positions, clamped = overlapping_configuration(40, seed=9)
    system = openmm.System()
    for _ in range(80):
        system.addParticle(1.0)
    force = native_contact_force(40, 2.0, 1.5, clamped, offset=0.1)
    force.setForceGroup(3)
    system.addForce(force)
    clone = openmm.XmlSerializer.deserialize(openmm.XmlSerializer.serialize(system))
    context = openmm.Context(clone, openmm.VerletIntegrator(1e-6), openmm.Platform.getPlatformByName("CPU"))
    context.setPositions(positions)
    assert context.getState(getEnergy=True, groups={0}).getPotentialEnergy()._value == 0.0
    in_group = context.getState(getEnergy=True, groups={3}).getPotentialEnergy()._value
    expected, _ = evaluate(forces.hertz_contact_force(40, 2.0, 1.5, clamped, 0.1), positions)
    assert in_group == pytest.approx(expected, rel=ROUND_OFF)


def test_contact_bad_input(plugin):
    with pytest.raises(InputError, match="clamped"):
        native_contact_force(3, 2.0, 1.0, clamped=[3])
    with pytest.raises(InputError, match="stiffness"):
        native_contact_force(3, 2.0, -1.0)
    with pytest.raises(InputError, match="diameter"):
        native_contact_force(3, float("inf"), 1.0)
    system = openmm.System()
    system.addParticle(1.0)
    system.addForce(native_contact_force(3, 2.0, 1.0))
    with pytest.raises(openmm.OpenMMException, match="at least n particles"):
        openmm.Context(system, openmm.VerletIntegrator(1e-6), openmm.Platform.getPlatformByName("CPU"))


CONTACT_OFFSET = 1.5e-4    # m: d0 = 2a + 5 % of a = 3 mm, so the (non-overlapping) pinched ring's contacts are loaded


def compressed_ring_assembly(n=16, stretch=1.011):
    """A ring pinched by 1 %, all centres >= 2a apart, dipoles tilted out of the plane; two spheres clamped."""
    centres, directions = ring_of_spheres(n)
    phi = np.arctan2(centres[:, 1], centres[:, 0])
    centres[:, :2] *= stretch * (1 + 0.01 * np.cos(2 * phi))[:, None]
    directions[:, 2] += 0.1 * np.sin(3 * phi)
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    return SphereAssembly.from_natural(centres, directions, 3e-3, 1.195, clamped=(0, 1)), centres, directions


def test_engine_fallback_builds_both_custom_forces_with_equal_energies(plugin):
    assembly, _, _ = compressed_ring_assembly()
    msys = build_system(assembly, [Dipoles(), HertzContact(4.4e6, CONTACT_OFFSET)],
                        EngineOptions(integrator="custom"))
    assert msys.dipole_engine == "native"
    native_types = {f.getName(): type(f) for f in msys.system.getForces()}
    assert native_types["dipole"] is openmm.Force and native_types["contact"] is openmm.Force
    before = msys.energies(_ctx(msys))
    gpu = msys.with_options(EngineOptions("CUDA", dipole_engine="auto"))   # what create_simulation does on a GPU
    assert gpu.dipole_engine == "custom" and msys.dipole_engine == "native"   # a new system; the first is untouched
    swapped = {f.getName(): f for f in gpu.system.getForces()}
    assert isinstance(swapped["dipole"], openmm.CustomCompoundBondForce)
    assert isinstance(swapped["contact"], openmm.CustomBondForce)
    assert swapped["contact"].getForceGroup() == gpu.force_groups["contact"] == msys.force_groups["contact"]
    after = gpu.energies(_ctx(gpu))
    assert before["contact"] > 0
    for term in ("dipole", "contact"):           # same closed forms, double precision: equal to round-off
        assert after[term] == pytest.approx(before[term], rel=ROUND_OFF)


def _ctx(msys):
    context = openmm.Context(msys.system, openmm.VerletIntegrator(1e-9), openmm.Platform.getPlatformByName("CPU"))
    msys.set_state(context)
    return context


def test_dynamics_with_both_native_forces_same_trajectory(plugin):
    # Loaded contacts (d0 > 2a), a clamped pair and out-of-plane dipoles: 100 steps move every term.
    assembly, centres, directions = compressed_ring_assembly()
    states = []
    for engine in ("custom", "native"):
        msys = build_system(assembly, [Dipoles(), HertzContact(4.4e6, CONTACT_OFFSET)],
                            EngineOptions(dipole_engine=engine, integrator="custom"))
        contact = next(f for f in msys.system.getForces() if f.getName() == "contact")
        assert (type(contact) is openmm.Force) == (engine == "native")
        simulation = create_simulation(msys, dt=2e-6, platform="CPU")
        assert msys.energies(simulation.context)["contact"] > 0
        simulation.step(100)
        state = simulation.context.getState(getPositions=True, getVelocities=True)
        states.append((state.getPositions(asNumpy=True)._value, state.getVelocities(asNumpy=True)._value))
    (x_custom, v_custom), (x_native, v_native) = states
    assert np.max(np.abs(x_custom - np.vstack([centres * 3.0, directions]))) > 1e-6
    assert relative_error(x_native, x_custom) <= 1e-10    # round-off grown over 100 steps stays far below 1e-10
    assert relative_error(v_native[:16], v_custom[:16]) <= 1e-10
    assert relative_error(v_native[16:32], v_custom[16:32]) <= 1e-10


# ---- threads of the native kernels (issue 21) ----------------------------------------------------------------
#
# A thread count only changes how the pair terms are grouped into partial sums (each pair's terms are computed by
# the same code whatever the count): results for 1, 2, 3 threads differ by the reordering of a double-precision sum,
# a few ulps of the largest partial sum per force component, hence ROUND_OFF; for a given count the rows each thread
# owns and the order its buffers are added in are fixed, so two evaluations must agree to the bit.

def _evaluate_twice(make_force, positions, platform):
    """Energy and forces from two evaluations in one context and one in a fresh context."""
    results = []
    for _ in range(2):
        system = openmm.System()
        for _ in range(len(positions)):
            system.addParticle(1.0)
        system.addForce(make_force())
        context = openmm.Context(system, openmm.VerletIntegrator(1e-6), openmm.Platform.getPlatformByName(platform))
        context.setPositions(positions)
        for _ in range(2 if not results else 1):
            state = context.getState(getEnergy=True, getForces=True)
            results.append((state.getPotentialEnergy()._value, state.getForces(asNumpy=True)._value))
    return results


def assert_thread_counts_agree(make_force, positions, platform, n_centres):
    by_count = {}
    for threads in (1, 2, 3):
        runs = _evaluate_twice(lambda: make_force(threads), positions, platform)
        for energy, force in runs[1:]:
            assert energy == runs[0][0] and np.array_equal(force, runs[0][1])    # bit for bit, run to run
        by_count[threads] = runs[0]
    e_one, f_one = by_count[1]
    for threads in (2, 3):
        energy, force = by_count[threads]
        assert abs(energy - e_one) <= ROUND_OFF * abs(e_one)
        assert relative_error(force[:n_centres], f_one[:n_centres]) <= ROUND_OFF
    return by_count


@pytest.mark.parametrize("platform", ["Reference", "CPU"])
def test_dipole_thread_counts_agree_and_repeat_bit_for_bit(plugin, random_configuration, platform):
    # 150 spheres = 11175 pairs, above the kernel's one-thread threshold (10000 pairs): every count splits the rows.
    centres, directions = native_configuration(random_configuration, 150, seed=12)
    positions = np.vstack([centres, directions])
    by_count = assert_thread_counts_agree(lambda t: native_dipole_force(150, 0.7, threads=t), positions, platform,
                                          2 * 150)
    assert np.max(np.abs(by_count[1][1])) > 0                    # a real force field, not zeros compared


@pytest.mark.parametrize("all_pairs_below", [0, 10**9])
def test_contact_thread_counts_agree_and_repeat_bit_for_bit(plugin, all_pairs_below):
    # threads_above=0: 200 spheres through the threaded cell search (all_pairs_below=0) or the threaded rows.
    positions, clamped = overlapping_configuration(200, seed=6)
    make = lambda t: native_contact_force(200, 2.0, 1.3, clamped, threads=t, threads_above=0,  # noqa: E731
                                          all_pairs_below=all_pairs_below)
    by_count = assert_thread_counts_agree(make, positions, "Reference", 200)
    assert by_count[1][0] > 0                                     # overlaps present


def _threaded_dipole_energy(positions):
    return evaluate(native_dipole_force(len(positions) // 2, 0.7, threads=2), positions, "Reference")[0]


def _energy_in_child(positions, queue):
    queue.put(_threaded_dipole_energy(positions))


def test_threaded_kernel_after_fork_and_from_two_python_threads(plugin, random_configuration):
    # The worker threads are shared by the process's kernels and spin between jobs. Two hazards: a child forked
    # after the parent used them has none of them (it must make its own, not wait forever for the parent's), and
    # two Python threads stepping two contexts at once share one team (their jobs must not mix). Both must give
    # the parent's energy to the bit: same thread count, same rows, same order of sums.
    import multiprocessing
    import threading
    centres, directions = native_configuration(random_configuration, 150, seed=13)
    positions = np.vstack([centres, directions])
    parent = _threaded_dipole_energy(positions)
    system = openmm.System()
    for _ in range(len(positions)):
        system.addParticle(1.0)
    system.addForce(native_dipole_force(150, 0.7, threads=2))
    held = openmm.Context(system, openmm.VerletIntegrator(1e-6), openmm.Platform.getPlatformByName("Reference"))
    held.setPositions(positions)
    assert held.getState(getEnergy=True).getPotentialEnergy()._value == parent   # its team is alive at the fork
    queue = multiprocessing.get_context("fork").Queue()
    child = multiprocessing.get_context("fork").Process(target=_energy_in_child, args=(positions, queue))
    child.start()
    child.join(120)                   # a hang (waiting on the parent's threads) fails here, not at the CI limit
    if child.is_alive():
        child.kill()
    assert child.exitcode == 0
    assert queue.get(timeout=10) == parent
    energies = []
    threads = [threading.Thread(target=lambda: energies.extend(_threaded_dipole_energy(positions) for _ in range(5)))
               for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(120)
    assert energies == [parent] * 10
    assert held.getState(getEnergy=True).getPotentialEnergy()._value == parent


def test_trajectory_with_one_two_three_threads(plugin):
    # The native integrator over a loaded 150-sphere ring (11175 dipole pairs: threaded) for 100 steps on Reference:
    # the counts agree to grown round-off (far below 1e-10 of the positions in 100 steps, as the custom/native
    # comparisons above) and each count reproduces itself bit for bit.
    from omm_magnets.engine import EngineOptions, build_system, create_simulation
    from omm_magnets.terms import Dipoles, HertzContact
    assembly, centres, directions = compressed_ring_assembly(150)
    terms = [Dipoles(), HertzContact(4.4e6, CONTACT_OFFSET)]
    finals = {}
    for threads in (1, 2, 3, 2):
        msys = build_system(assembly, terms, EngineOptions("Reference", threads=threads, integrator="native"))
        assert msys.parameters["threads"] == threads
        context = create_simulation(msys, 2e-6).context
        context.getIntegrator().step(100)
        state = context.getState(getPositions=True, getVelocities=True)
        final = np.hstack([state.getPositions(asNumpy=True)._value, state.getVelocities(asNumpy=True)._value])
        if threads in finals:
            assert np.array_equal(final, finals[threads])         # the second run with 2 threads: to the bit
        finals[threads] = final
    start = np.vstack([centres * 3.0, directions])
    assert np.max(np.abs(finals[1][:, :3] - start)) > 1e-6       # a real motion
    for threads in (2, 3):
        assert relative_error(finals[threads][:, :3], finals[1][:, :3]) <= 1e-10
        assert relative_error(finals[threads][:150, 3:], finals[1][:150, 3:]) <= 1e-10


def test_threads_option_is_validated_and_defaults_to_every_core(plugin):
    from omm_magnets.engine import EngineOptions, build_system
    from omm_magnets.terms import Dipoles, HertzContact
    from omm_magnets.native.platforms import MAX_THREADS, available_cores
    for bad in (0, -1, MAX_THREADS + 1, 2.0, True, "2"):
        with pytest.raises(InputError, match="threads"):
            EngineOptions(threads=bad)
    for bad in (0, -1, 2.0, True, "2"):                           # the kernels take any count >= 1
        with pytest.raises(InputError, match="threads"):
            native_dipole_force(4, 1.0, threads=bad)
        with pytest.raises(InputError, match="threads"):
            native_contact_force(4, 2.0, 1.0, threads=bad)
    assembly, _, _ = compressed_ring_assembly(16)
    terms = [Dipoles(), HertzContact(4.4e6)]
    default = build_system(assembly, terms, EngineOptions("Reference"))
    assert default.parameters["threads"] == available_cores()
    # None reaches the kernels as 0, "every core the process may run on", counted by the kernel itself
    xml = {f.getName(): openmm.XmlSerializer.serialize(f) for f in default.system.getForces()}
    assert 'threads="0"' in xml["dipole"] and 'threads="0"' in xml["contact"]
    two = build_system(assembly, terms, EngineOptions("Reference", threads=2))
    xml = {f.getName(): openmm.XmlSerializer.serialize(f) for f in two.system.getForces()}
    assert two.parameters["threads"] == 2 and 'threads="2"' in xml["dipole"] and 'threads="2"' in xml["contact"]


@pytest.mark.parametrize("value,says", [("0", "must be >= 1 and <= 1024"), ("1025", "must be >= 1 and <= 1024"),
                                        ("two", "must be an integer")])
def test_threads_flag_out_of_range_exits_2_with_one_line(plugin, value, says, tmp_path):
    result = subprocess.run([sys.executable, "-m", "omm_magnets.cli", "bench", "ring", "--n", "20", "--steps", "10",
                             "--threads", value], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert result.returncode == 2 and result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "--threads" in lines[0] and says in lines[0]
    assert list(tmp_path.iterdir()) == []                         # nothing written


def test_auto_platform_rule_and_its_reason_in_the_parameters(plugin):
    # The rule involves no timing (so it holds idle and under load): Reference wherever the native kernels run, since
    # they split their pairs over their own threads on either platform and the CPU platform only adds its fixed cost
    # per evaluation; CPU for the custom forces. The reason is recorded with the run's parameters.
    from omm_magnets.engine import EngineOptions, build_system
    from omm_magnets.terms import Dipoles, HertzContact
    from omm_magnets.native.platforms import choose_platform
    for n in (0, 20, 400, 4000, 10**5):
        for threads in (None, 1, 2, 16):
            native, custom = choose_platform(n, True, threads), choose_platform(n, False, threads)
            assert native.platform == "Reference" and custom.platform == "CPU"
            assert f"N = {n}" in native.reason and f"N = {n}" in custom.reason
    assembly, _, _ = compressed_ring_assembly(16)
    terms = [Dipoles(), HertzContact(4.4e6)]
    auto = build_system(assembly, terms, EngineOptions(threads=2))
    assert auto.options.platform == "Reference"
    assert auto.parameters["platform_choice"].startswith("auto: Reference") and "2 thread" in auto.parameters[
        "platform_choice"]
    named = build_system(assembly, terms, EngineOptions("CPU"))
    assert named.options.platform == "CPU" and "named" in named.parameters["platform_choice"]
    custom = build_system(assembly, terms, EngineOptions(dipole_engine="custom"))
    assert custom.options.platform == "CPU" and custom.parameters["platform_choice"].startswith("auto: CPU")
