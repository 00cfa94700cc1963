"""The confinement scene (paper figure 1): the clamped chain's quasi-static path against independent truths.

Truths used: the numpy dipole sums (:mod:`omm_magnets.dipolar`), finite differences, the straight chain's exact
linear stability (hyper-dual Hessian, :func:`euler_load`), the nearest-neighbour chain's known continuum stiffness
``pi / 18``, mirror symmetry, the envelope theorem, and energy comparisons with perturbed states.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from omm_magnets.analysis.confinement import (chain_centreline, clamp_frame, compression_of, end_force_by_balance,
                                              self_contact, shape_distance)
from omm_magnets.cli import main as cli_main
from omm_magnets.dipolar import dipole_energy, dipole_forces
from omm_magnets.errors import InputError
from omm_magnets.systems.confinement import ConfinementScene
from omm_magnets.theory.chain_statics import (ChainModel, QuasiStaticSolver, chain_state, euler_load,
                                              planar_dipole_forces, quasi_static_path)
from omm_magnets.theory.constants import K_EFF_NATURAL

N = 25


def _dipoles(phi):
    return np.stack([np.cos(phi), np.sin(phi)], axis=1)


@pytest.fixture(scope="module")
def path19():
    """The path of N = 25 to dL/2aN = 0.19 in coarse steps (the equilibria do not depend on the step)."""
    return quasi_static_path(N, [0.19], step=0.05)


@pytest.fixture(scope="module")
def state19(path19):
    return path19[-1]


# ------------------------------------------------------------------------------------------------ the model
def test_planar_energy_and_forces_equal_the_numpy_dipole_sums():
    rng = np.random.default_rng(3)
    model = ChainModel(9)
    q = rng.normal(scale=0.3, size=model.size)
    centres, phi = chain_state(9, q)
    energy, grad_r, _ = planar_dipole_forces(centres, phi)
    # Same sums, different code: agreement to rounding (energies ~1 E0, forces ~1 E0/a).
    assert energy == pytest.approx(dipole_energy(centres, _dipoles(phi)), abs=1e-13)
    np.testing.assert_allclose(-grad_r, dipole_forces(centres, _dipoles(phi)), atol=1e-13)
    # Gradient in q against central differences (h = 1e-6: truncation h^2 E''' ~ 1e-12, rounding 1e-16/h ~ 1e-10).
    _, grad = model.energy_gradient(q)
    h = 1e-6
    numeric = [(model.energy(q + h * e) - model.energy(q - h * e)) / (2 * h) for e in np.eye(model.size)]
    np.testing.assert_allclose(grad, numeric, atol=1e-8)
    # The hyper-dual Hessian (through the column's coordinates) against differences of the analytic gradient.
    numeric_h = np.array([(model.energy_gradient(q + h * e)[1] - model.energy_gradient(q - h * e)[1]) / (2 * h)
                          for e in np.eye(model.size)])
    np.testing.assert_allclose(model.hessian(q), numeric_h, atol=1e-7)


def test_gap_derivatives_against_differences():
    rng = np.random.default_rng(4)
    model = ChainModel(8)
    q = rng.normal(scale=0.4, size=model.size)
    pairs = np.arange(len(model.contact_pairs))
    _, jac, hess = model.gap_derivatives(q, pairs)
    h = 1e-6
    numeric = np.array([(model.gaps(q + h * e) - model.gaps(q - h * e)) / (2 * h) for e in np.eye(model.size)]).T
    np.testing.assert_allclose(jac, numeric, atol=1e-8)
    numeric_h = np.array([(model.gap_derivatives(q + h * e, pairs)[1] - model.gap_derivatives(q - h * e, pairs)[1])
                          / (2 * h) for e in np.eye(model.size)])
    np.testing.assert_allclose(hess, np.moveaxis(numeric_h, 0, 1), atol=1e-7)


# ------------------------------------------------------------------------------------------------ small compression
def test_small_compression_end_force_is_the_discrete_euler_load():
    """P(c) on the path, extrapolated linearly to c = 0, equals the straight chain's exact buckling load.

    The path's first steps are c = 1e-4 and 1.78e-4; P = P_c (1 + b c + O(c^2)) with b ~ 1/2 (elastica), so linear
    extrapolation leaves O(c1 c2) ~ 2e-8 of P_c; the minimiser's KKT residual 1e-11 adds ~1e-9.
    """
    path = quasi_static_path(N, [1e-3], step=1e-3)
    (c1, p1), (c2, p2) = [(e.compression, e.end_force) for e in path[:2]]
    extrapolated = p1 - c1 * (p2 - p1) / (c2 - c1)
    p_c, _ = euler_load(N)
    assert extrapolated == pytest.approx(p_c, rel=2e-7)
    # The initial slope is the elastica's (P = P_c (1 + c/2)) to within the chain's discreteness and long range.
    slope = (p2 - p1) / (c2 - c1) / p_c
    assert 0.3 < slope < 0.7


def test_nearest_neighbour_chain_tends_to_its_continuum_euler_load():
    """With only neighbouring dipole pairs the continuum stiffness is known exactly: a ring of tangent dipoles
    ``k [cos d - 3 cos^2(d/2)] / 8`` per joint gives ``K = pi / 18`` (B^2 a^4 / mu0). The clamped chain's Euler load
    tends to ``4 pi^2 (pi/18) / L^2`` with an O(1/N) end correction (the clamped end dipoles stiffen the two end
    joints): ``r(N) = 1 + c/N + O(N^-2)``. Richardson extrapolation from N = 50, 100 removes the 1/N term; the
    O(N^-2) remainder, judged from r(25), r(50), r(100), is below 1e-3.
    """
    ratios = {}
    for n in (25, 50, 100):
        continuum = 4 * math.pi**2 * (math.pi / 18) / (2 * n) ** 2
        ratios[n] = euler_load(n, pair_range=1)[0] / continuum
    assert ratios[25] > ratios[50] > ratios[100] > 1.0
    assert 2 * ratios[100] - ratios[50] == pytest.approx(1.0, abs=3e-3)
    # The full chain at N = 25 (paper's figure 1): its Euler load is 3.20 % above 4 pi^2 K_eff / L^2, the
    # finite-N difference docs/confinement.md explains (end stiffening as above, against the non-local pairs'
    # deficit, which wins for N >~ 45). The hyper-dual Hessian behind euler_load is checked against an
    # independent one: central finite differences of the exact numpy pair sum (omm_magnets.dipolar) over the
    # chain's coordinates, reduced the same way (free dipoles eliminated, sum theta = 0); 1e-5: the extrapolated
    # differences' truncation h^4 and round-off eps E / h^2 (h = 1e-3 rad), amplified by the load being the
    # smallest eigenvalue of a stiffness whose entries are ~100 times larger (measured: 1.3e-6).
    p_c, mode = euler_load(N)
    p_fd = euler_load_by_finite_differences(N)
    assert p_c == pytest.approx(p_fd, rel=1e-5)
    assert p_fd / (4 * math.pi**2 * K_EFF_NATURAL / (2 * N) ** 2) == pytest.approx(1.0320, abs=5e-5)
    np.testing.assert_allclose(mode, -mode[::-1], atol=1e-10)        # theta odd about the middle: y symmetric


def euler_load_by_finite_differences(n, h=2e-3):
    """The straight clamped chain's buckling load from a finite-difference Hessian of the exact dipole sum
    (central differences at h and h/2, Richardson-extrapolated: truncation O(h^4), round-off ~eps E / h^2)."""
    size = 2 * n - 3
    nb = n - 1

    def energy(q):
        centres, phi = chain_state(n, q)
        return dipole_energy(centres, _dipoles(phi))

    def hessian(step):
        e0, shifts = energy(np.zeros(size)), np.eye(size) * step
        result = np.zeros((size, size))
        for a in range(size):
            for b in range(a, size):
                if a == b:
                    value = (energy(shifts[a]) - 2 * e0 + energy(-shifts[a])) / step**2
                else:
                    value = (energy(shifts[a] + shifts[b]) - energy(shifts[a] - shifts[b])
                             - energy(shifts[b] - shifts[a]) + energy(-shifts[a] - shifts[b])) / (4 * step**2)
                result[a, b] = result[b, a] = value
        return result
    hess = (4 * hessian(h / 2) - hessian(h)) / 3
    h_tt, h_tp, h_pp = hess[:nb, :nb], hess[:nb, nb:], hess[nb:, nb:]
    stiffness = h_tt - h_tp @ np.linalg.solve(h_pp, h_tp.T)
    # sum theta_l = 0 (the clamp's transverse position): an orthonormal basis of that plane
    basis = np.linalg.svd(np.ones((1, nb)))[2][1:].T
    return 0.5 * float(np.linalg.eigvalsh(basis.T @ stiffness @ basis)[0])


# ------------------------------------------------------------------------------------------------ the path
def test_path_energy_is_minimal(state19):
    """Feasible perturbations (clamp restored by Gauss-Newton) of the equilibrium at 0.19 raise its energy."""
    model = ChainModel(N)
    solver = QuasiStaticSolver(model)
    separation = 2.0 * (N - 1) - 2.0 * N * state19.compression
    rng = np.random.default_rng(5)
    assert state19.lowest_eigenvalue > 0
    for _ in range(30):
        q = state19.q + rng.normal(scale=1e-3, size=model.size)
        for _ in range(20):                            # project back onto the clamp constraints
            value, jac = model.clamp(q, separation)
            q = q - jac.T @ np.linalg.solve(jac @ jac.T, value)
        assert np.abs(model.clamp(q, separation)[0]).max() < 1e-13
        # Rise ~ lambda_min |dq|^2 / 2 ~ 5e-3 * 5e-5 / 2 ~ 1e-7 E0, rounding of E ~ 1e-14 E0.
        assert model.energy(q) - state19.energy > 1e-9
    assert solver.lowest_eigenvalue(state19.q, np.array([-state19.end_force, state19.transverse_force]), []) > 0


def test_first_mode_is_symmetric_and_picked_from_an_asymmetric_start(path19, state19):
    for equilibrium in path19:
        centres, phi = equilibrium.state(N)
        # Mirror about x = D/2: (x, y) -> (D - x, y) maps sphere k onto N-1-k, dipole angle phi -> -phi.
        separation = centres[-1, 0]
        np.testing.assert_allclose(centres[::-1, 0], separation - centres[:, 0], atol=1e-9)
        np.testing.assert_allclose(centres[::-1, 1], centres[:, 1], atol=1e-9)
        np.testing.assert_allclose(phi[::-1], -phi, atol=1e-9)
        assert abs(equilibrium.transverse_force) < 1e-12
    # Start with 30 % of the antisymmetric second mode: the minimiser still lands on the symmetric first mode.
    bonds = np.arange(1, N)
    start = np.concatenate([0.02 * (np.sin(2 * math.pi * bonds / N) + 0.3 * np.sin(4 * math.pi * bonds / N)),
                            np.zeros(N - 2)])
    other = quasi_static_path(N, [0.19], step=0.05, start=start)[-1]
    assert other.energy == pytest.approx(state19.energy, abs=1e-11)
    np.testing.assert_allclose(other.q, state19.q, atol=1e-7)


def test_end_force_two_ways_and_by_the_envelope_theorem(state19):
    centres, phi = state19.state(N)
    balance = end_force_by_balance(centres, _dipoles(phi))
    # Multiplier against the Cartesian balance of the clamped sphere: different code, agreement to the KKT residual.
    assert balance["end_force"] == pytest.approx(state19.end_force, rel=1e-8)
    assert balance["end_force_at_0"] == pytest.approx(state19.end_force, rel=1e-8)
    assert balance["balance_residual"] < 1e-10 and balance["torque_residual"] < 1e-10
    # -dE*/dD by central differences: h = 2e-4 in D (a), truncation h^2 P''/6 ~ 1e-10, rounding 1e-14/h ~ 1e-10.
    solver = QuasiStaticSolver(ChainModel(N))
    h = 2e-4 / (2 * N)
    energies = [solver.solve(state19.compression + sign * h, state19.q)[0].energy for sign in (-1, 1)]
    derivative = (energies[1] - energies[0]) / (2 * h * 2 * N)    # dE/d(dL) = -dE/dD
    assert derivative == pytest.approx(state19.end_force, rel=1e-6)


def test_decompression_returns_along_the_same_path(path19):
    """Reversibility where nothing touches: stepping back from 0.19 finds the compression path's states."""
    solver = QuasiStaticSolver(ChainModel(N))
    up = {round(e.compression, 12): e for e in path19}
    q = path19[-1].q
    for c in sorted(up, reverse=True)[1:]:
        down, _, _ = solver.solve(c, q)
        q = down.q
        np.testing.assert_allclose(down.q, up[c].q, atol=1e-8)
        assert not down.contacts
    # and the last is the nearly straight start: bonds within 0.03 rad of the axis
    assert np.abs(q[: N - 1]).max() < 0.03


def test_shape_distance_reductions():
    # A straight chain against a straight rod of the same length: zero; shifted by 0.1 a: 0.1 a / L.
    centres = np.column_stack([2.0 * np.arange(N), np.zeros(N)])
    vertices, arc = chain_centreline(centres, 1.0)
    assert arc[-1] == pytest.approx(2 * N)
    s = np.linspace(0, 2 * N, 101)
    assert shape_distance(centres, 1.0, s, s - 1.0, np.zeros_like(s)) == pytest.approx(0.0, abs=1e-15)
    assert shape_distance(centres, 1.0, s, s - 1.0, 0.1 + 0 * s) == pytest.approx(0.1 / (2 * N), rel=1e-12)
    # The clamp frame undoes any rotation and shift.
    angle = 0.7
    rotation = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    np.testing.assert_allclose(clamp_frame(centres @ rotation.T + 3.0), centres, atol=1e-12)
    assert compression_of(centres, 1.0) == pytest.approx(0.0, abs=1e-15)
    assert not self_contact(centres, 1.0)


def test_engine_sees_the_same_energy(state19):
    """The scene's OpenMM terms at a minimised state: the engine's dipole energy equals the planar sum over all
    pairs (the clamped pair included), and no contact overlaps."""
    from omm_magnets.engine import EngineOptions, create_simulation
    scene = ConfinementScene(n=N, compressions=(0.19,))
    msys = scene.build(EngineOptions(platform="Reference", dipole_engine="custom"),
                       assembly=scene.state_assembly(state19.q))
    energies = create_simulation(msys, dt=1e-6).energies()
    # Double precision on Reference; the sums differ in order only: ~1e-15 relative.
    assert energies["dipole"] == pytest.approx(state19.energy * scene.units.energy, rel=1e-12)
    assert abs(energies["contact"]) < 1e-15


# ------------------------------------------------------------------------------------------------ input and CLI
@pytest.mark.parametrize("argv,parameter", [
    (["--compression", "0.95"], "--compression"),
    (["--compression", "0"], "--compression"),
    (["--n", "2"], "--n"),
    (["--n", "3", "--compression", "0.5"], "compression"),       # (n - 2)/n = 1/3: the clamped spheres would overlap
    (["--perturbation", "0.5"], "--perturbation"),
])
def test_bad_input_exits_2_naming_the_parameter(tmp_path, capsys, argv, parameter):
    try:
        code = cli_main(["run", "confinement", *argv, "--out", str(tmp_path / "out"), "--no-progress"])
    except SystemExit as exit_:
        code = exit_.code
    assert code == 2
    assert parameter in capsys.readouterr().err
    assert not (tmp_path / "out" / "trajectory.h5").exists()


def test_scene_validation():
    with pytest.raises(InputError, match="n"):
        ConfinementScene(n=2)
    with pytest.raises(InputError, match="compression"):
        ConfinementScene(compressions=(0.19, 0.9))
    scene = ConfinementScene(compressions=[0.56, 0.19])
    assert scene.compressions == (0.19, 0.56)
    assert ConfinementScene.from_dict(json.loads(json.dumps(scene.to_dict()))) == scene


def test_run_writes_and_analyze_rebuilds(tmp_path):
    from omm_magnets.commands.analyze import analyze_directory
    out = tmp_path / "run"
    assert cli_main(["run", "confinement", "--n", "9", "--compression", "0.1", "--compression", "0.2", "--step",
                     "0.05", "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert [entry["compression"] for entry in summary["compressions"]] == [0.1, 0.2]
    for entry in summary["compressions"]:
        results = entry["results"]
        for key in ("shape_distance_over_length", "end_force_N", "elastica_end_force_N", "self_contact"):
            assert key in results
        assert results["end_force_N"] == pytest.approx(results["end_force_multiplier_N"], rel=1e-8)
        assert 0 < results["shape_distance_over_length"] < 0.1
        assert (out / f"confinement_{entry['compression']:g}.png").exists()
    rebuilt = analyze_directory(out)
    assert len(rebuilt["compressions"]) == len(summary["compressions"])
    for a, b in zip(rebuilt["compressions"], summary["compressions"]):
        assert_same_leaves(a["results"], b["results"])


def assert_same_leaves(rebuilt, written, where="results"):
    """``rebuilt`` equals ``written`` leaf by leaf: same keys and lengths, equal flags and names, numbers within
    pytest's default rel 1e-6 (the summary is this same analysis written through JSON, whose float repr is exact,
    so the tolerance only absorbs a different summation order should the analysis change; kept from before).
    Leaf by leaf because pytest >= 9 refuses ``approx`` of nested containers (the contact lists)."""
    if isinstance(written, dict):
        assert isinstance(rebuilt, dict) and sorted(rebuilt) == sorted(written), where
        for key in written:
            assert_same_leaves(rebuilt[key], written[key], f"{where}[{key!r}]")
    elif isinstance(written, (list, tuple)):
        assert isinstance(rebuilt, (list, tuple)) and len(rebuilt) == len(written), where
        for index, (a, b) in enumerate(zip(rebuilt, written)):
            assert_same_leaves(a, b, f"{where}[{index}]")
    elif isinstance(written, (bool, str)) or written is None:
        assert rebuilt == written, where
    else:
        assert rebuilt == pytest.approx(written, rel=1e-6), where


# ------------------------------------------------------------------------------------------------ slow: the figure
@pytest.mark.slow
def test_paper_path_self_contact_and_forces():
    """The full path of figure 1: self-contact appears between 0.72 and 0.73 and is held by positive contact
    forces; the end force two ways agrees with contacts too; every step is a strict local minimum."""
    path = quasi_static_path(N, [0.19, 0.56, 0.68, 0.80])
    first = next(e for e in path if e.contacts)
    assert 0.72 < first.compression <= 0.73
    for e in path:
        assert e.lowest_eigenvalue > 0
        assert all(f > 0 for f in e.contact_forces)
        centres, phi = e.state(N)
        balance = end_force_by_balance(centres, _dipoles(phi))
        assert balance["end_force"] == pytest.approx(e.end_force, rel=1e-7, abs=1e-12)
        assert self_contact(centres, 1.0) == bool(e.contacts)
    assert not any(e.contacts for e in path if e.compression < 0.72)
