"""Heavy magneto-elastica: exact buckling threshold of a clamped vertical column (issue 4)."""
from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from omm_magnets.theory import buckling as bk
from omm_magnets.dipolar import dipole_energy
from omm_magnets.errors import InputError
from omm_magnets.systems.column import MagneticColumn
from omm_magnets.units import STANDARD_GRAVITY, SphereUnits


def _random_state(n, seed=1, scale=0.2):
    return np.random.default_rng(seed).normal(scale=scale, size=2 * (n - 1))


def _cartesian(n, q):
    centres, phi = bk.column_geometry(n, q)
    positions = np.column_stack([centres[:, 0], np.zeros(n), centres[:, 1]])
    directions = np.column_stack([np.sin(phi), np.zeros(n), np.cos(phi)])
    return positions, directions


def test_angle_energy_matches_cartesian_dipole_sum():
    n, q = 7, _random_state(7)
    positions, directions = _cartesian(n, q)
    # Same physics, independent formulas (angles vs vectors): agreement to rounding.
    assert bk.column_energy(n, q, 0.0) == pytest.approx(dipole_energy(positions, directions), rel=1e-13)


def test_gravity_term_is_m_g_z_over_e0():
    units = SphereUnits(3e-3, 1.3, 7500.0)
    z_natural = 5.0
    energy_si = units.mass * STANDARD_GRAVITY * z_natural * units.radius
    # (4 pi / 3) G z is m g a z / E0 exactly; only rounding differs.
    assert bk.GRAVITY_COEFFICIENT * units.magneto_gravitational_number() * z_natural == pytest.approx(
        energy_si / units.energy, rel=1e-13)


@pytest.mark.parametrize("straight", [False, True])
def test_gradient_and_hessian_match_finite_differences(straight):
    n, g = 6, 3e-3
    q = np.zeros(2 * (n - 1)) if straight else _random_state(n, seed=4)
    der = bk.column_derivatives(n, q)
    f = lambda x: bk.column_energy(n, x, g)  # noqa: E731
    m, h = len(q), 1e-3
    eye = np.eye(m) * h
    grad = np.array([(-f(q + 2 * e) + 8 * f(q + e) - 8 * f(q - e) + f(q - 2 * e)) / (12 * h) for e in eye])
    hess = np.array([[(f(q + e1 + e2) - f(q + e1 - e2) - f(q - e1 + e2) + f(q - e1 - e2)) / (4 * h * h)
                      for e2 in eye] for e1 in eye])
    # 4th-order gradient: error ~ h^4 E^(5) ~ 1e-12; 2nd-order Hessian: error ~ h^2 E^(4) ~ 1e-6 of |H| ~ 1.
    assert np.abs(grad - der.gradient(g)).max() < 1e-9
    assert np.abs(hess - der.hessian(g)).max() < 1e-5 * np.abs(der.hessian(g)).max()


def test_two_spheres_closed_form():
    # One bond theta and one dipole phi: E2 = (k/32)[phi^2 + 3 (phi - 2 theta)^2] - (4 pi/3) G theta^2;
    # phi relaxes to 3 theta / 2, leaving (3k/32) theta^2, so G_c = 9 k / (128 pi) = 1/32 for k = 4 pi / 9.
    result = bk.critical_g(2)
    assert result.g_c == pytest.approx(1.0 / 32.0, rel=1e-13)   # exact up to rounding
    assert result.mode_phi[0] / result.mode_theta[0] == pytest.approx(1.5, rel=1e-12)


def test_discrete_elastica_tends_to_greenhill():
    # Point masses on links with angular springs K/(2a) converge to Greenhill's 7.8373 as 1/N: at N = 400 the
    # discreteness left is ~1e-4 (it is 4e-4 at N = 40), well below the 1e-3 asked.
    n = 400
    assert n * bk.discrete_elastica_critical_g(n) ** (1 / 3) == pytest.approx(bk.paper_prefactor_from_theory(),
                                                                               rel=1e-3)
    assert bk.paper_prefactor_from_theory() == pytest.approx(bk.PAPER_PREFACTOR, abs=1e-4)  # paper rounds


def test_threshold_is_a_true_singularity_of_the_hessian():
    n = 9
    result = bk.critical_g(n)
    h = bk.column_derivatives(n, np.zeros(2 * (n - 1)))
    eig = lambda g: np.linalg.eigvalsh(h.hessian(g))[0]  # noqa: E731
    # The full Hessian (dipole angles included) is positive just below G_c and negative just above.
    assert eig(result.g_c * (1 - 1e-6)) > 0 > eig(result.g_c * (1 + 1e-6))
    mode = np.concatenate([result.mode_theta, result.mode_phi])
    residual = h.hessian(result.g_c) @ mode
    assert np.abs(residual).max() < 1e-10 * np.abs(h.magnetic_hessian).max()   # null vector up to rounding


def test_short_column_stands_long_column_buckles():
    short = MagneticColumn(6)          # a = 2.5 mm, B = 1.195 T: the paper's N_c is 8.8
    tall = MagneticColumn(14)
    assert not bk.relax_column(short.n, short.G).buckled
    relaxed = bk.relax_column(tall.n, tall.G)
    assert relaxed.buckled and relaxed.converged and relaxed.min_eigenvalue > 0
    assert relaxed.tip_deflection > 1.0                 # a real post-buckled shape, not a residual tilt
    assert relaxed.min_nonneighbour_gap >= 0.0         # no sphere passes through another


@pytest.mark.parametrize("n", [6, 12])
def test_linear_stability_and_minimisation_agree(n):
    exact = bk.critical_g(n).g_c
    low, high = bk.critical_g_by_minimisation(n, 0.9 * exact, 1.1 * exact, rtol=1e-5)
    # The bisection bracket (width 1e-5 relative) must contain the eigenvalue threshold.
    assert low <= exact <= high


def test_a_column_of_two_folds_over_its_base_and_minimisation_still_brackets_the_exact_threshold():
    """Above G_c = 1/32 (the two-sphere Hessian, derived above) the free sphere rolls round the clamped one and
    hangs straight below it: its tip deflection is 0 there, so 'buckled' must also count a tip that went down.
    Found by the slow CLI fuzzer (``buckling --n 2 --check-minimisation`` was an internal error)."""
    hanging = bk.relax_column(2, 1.1 / 32)
    assert hanging.converged and hanging.buckled
    assert hanging.centres[-1] == pytest.approx([0.0, -2.0], abs=1e-9)    # straight below the base, one contact
    assert not bk.relax_column(2, 0.9 / 32).buckled
    low, high = bk.critical_g_by_minimisation(2, 0.9 / 32, 1.1 / 32, rtol=1e-6)
    assert low <= 1 / 32 <= high


@pytest.mark.parametrize("radius, remanence", [(1.5e-3, 1.4), (4e-3, 1.195)])
def test_threshold_depends_on_a_and_b_only_through_g(radius, remanence):
    n = 10
    exact = bk.critical_g(n).g_c
    units = SphereUnits(radius, remanence)
    for factor, buckles in ((0.999, False), (1.001, True)):
        # Pick g so that this sphere's G sits 0.1 % below / above the dimensionless threshold.
        gravity = factor * exact / units.magneto_gravitational_number(1.0)
        column = MagneticColumn(n, radius, remanence, gravity=gravity)
        relaxed = bk.relax_column(n, column.G)
        assert relaxed.buckled is buckles
        # The SI energy of the relaxed shape, summed directly in SI, is E0 times the natural-unit energy.
        positions, directions = _cartesian(n, relaxed.q)
        energy_si = (dipole_energy(positions * radius, directions, prefactor=units.dipole_prefactor)
                     + units.mass * gravity * radius * positions[:, 2].sum())
        assert energy_si / units.energy == pytest.approx(relaxed.energy, rel=1e-12)   # rounding only


def test_out_of_plane_modes_are_the_planar_ones_twice():
    n = 4
    planar = bk.critical_g(n)
    thresholds_3d = bk.critical_g_3d(n)
    expected = np.repeat([planar.g_c, planar.higher_g[0]], 2)
    # Finite-difference 3D Hessian (4th order, step 1e-3): ~1e-8 relative.
    np.testing.assert_allclose(thresholds_3d[:4], expected, rtol=1e-6)


def test_scene_rejects_bad_input():
    for kwargs, name in (({"n": 1}, "n"), ({"n": 5, "radius": 0.0}, "radius"),
                         ({"n": 5, "remanence": -1.0}, "remanence"), ({"n": 5, "density": math.nan}, "density"),
                         ({"n": 5, "gravity": -9.81}, "gravity")):
        with pytest.raises(InputError, match=name):
            MagneticColumn(**kwargs)


def test_scene_geometry_and_paper_numbers():
    column = MagneticColumn(5, radius=2.5e-3, remanence=1.195, density=7500.0, gravity=9.81)
    assert column.G == pytest.approx(4e-7 * math.pi * 7500 * 9.81 * 2.5e-3 / 1.195**2, rel=1e-8)  # CODATA mu0
    assert column.paper_critical_n() == pytest.approx(0.4817 * column.G ** (-1 / 3), rel=1e-12)
    gaps = np.diff(column.positions[:, 2])
    np.testing.assert_allclose(gaps, 2 * column.radius, rtol=1e-14)
    assert column.clamped == (0,)


def test_cli_buckling_json(capsys):
    from omm_magnets.cli import main

    assert main(["buckling", "--n", "8", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["G_c"] == pytest.approx(bk.critical_g(8).g_c, rel=1e-14)
    assert out["G_c_N3"] == pytest.approx(out["G_c"] * 8**3, rel=1e-14)
    assert out["paper_G_c_N3"] == pytest.approx(0.4817**3, rel=1e-12)
    with pytest.raises(SystemExit) as refused:       # --n is checked by argparse now: its exit, status 2
        main(["buckling", "--n", "1"])
    assert refused.value.code == 2


def test_run_column_writes_summary_and_picture(tmp_path):
    from omm_magnets.runs import column as scene

    parser = argparse.ArgumentParser()
    scene.add_arguments(parser)
    args = parser.parse_args(["--n", "12", "--radius", "2.5e-3", "--remanence", "1.195", "--density", "7500",
                              "--out", str(tmp_path)])
    assert scene.main(args) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["outcome"] == "buckles" == summary["linear_stability_predicts"]
    assert (tmp_path / "shape.png").stat().st_size > 0
    # The summary is the analysis of the trajectory (the minimiser's path, ending at the relaxed shape).
    rebuilt = scene.analyze(tmp_path)
    assert rebuilt["tip_deflection_a"] == summary["tip_deflection_a"] and rebuilt["frames"] > 2
    import mdtraj
    assert mdtraj.load(str(tmp_path / "trajectory.h5")).n_atoms == 12


def test_run_column_refuses_bad_input_before_writing(tmp_path):
    from omm_magnets.cli import main

    out = tmp_path / "column"
    for bad in (["--n", "1"], ["--n", "5", "--radius", "-1"], ["--n", "5", "--tilt", "2"]):
        with pytest.raises(SystemExit) as exit_info:
            main(["run", "column", *bad, "--out", str(out)])
        assert exit_info.value.code == 2
    assert not out.exists()


@pytest.mark.slow
def test_column_relaxed_by_dynamics_agrees_with_linear_stability(tmp_path):
    # a = 2.5 mm, B = 1.195 T: G = 1.62e-4 lies between G_c(9) = 1.58e-4 and G_c(8) = 2.30e-4.
    from omm_magnets.cli import main

    for n, expected in ((8, "stands"), (9, "buckles")):
        out = tmp_path / f"n{n}"
        assert main(["run", "column", "--n", str(n), "--method", "dynamics", "--duration", "1.5", "--no-progress",
                     "--out", str(out)]) == 0
        summary = json.loads((out / "summary.json").read_text())
        assert summary["outcome"] == expected == summary["linear_stability_predicts"]


@pytest.mark.slow
def test_growing_column_buckles_where_linear_stability_says(tmp_path):
    # a = 4 mm, B = 1.195 T: G = 2.59e-4, exact G_c(7) = 3.52e-4 > G > G_c(8) = 2.30e-4, so 7 stands, 8 falls.
    from omm_magnets.runs import column_growth as scene

    parser = argparse.ArgumentParser()
    scene.add_arguments(parser)
    args = parser.parse_args(["--start", "7", "--max-n", "9", "--time-per-sphere", "1.5", "--out", str(tmp_path)])
    assert scene.main(args) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["buckled_at_n"] == summary["exact_largest_standing_n"] + 1 == 8
    # The summary is the analysis of the stage trajectories: rebuilt from the files alone, it is the same.
    rebuilt = scene.analyze(tmp_path)
    assert rebuilt["history"] == summary["history"] and rebuilt["buckled_at_n"] == 8
    assert (tmp_path / "growth.gif").stat().st_size > 0


def test_the_reports_precision_of_g_c_and_the_growth_rates_standard_error():
    """The report's uncertainties of figure 5 and 2a (omm_magnets.reproduce): G_c's eigenpair solves its
    eigenproblem to float64 rounding, and the fitted growth rate's standard error is the spread of the fit: on a
    tip ``exp(sigma t)`` with 1 % multiplicative noise, sigma lies within one standard error of the truth in about
    68 % of 200 repeats (the least-squares slope is normal with that deviation)."""
    from omm_magnets.runs.column_growth import fitted_growth_rate, growth_rate_standard_error
    for n in (2, 5, 9, 20):
        assert bk.critical_g_residual(n) < 1e-12      # rounding of a 20 x 20 symmetric-definite solve (~1e-15)
    rng = np.random.default_rng(7)
    times = np.linspace(0.0, 1.5, 51)
    inside = 0
    for _ in range(200):
        tip = 0.01 * np.exp(2.0 * times) * np.exp(0.01 * rng.standard_normal(times.size))
        sigma, _, _ = fitted_growth_rate(times, tip)
        inside += abs(sigma - 2.0) < growth_rate_standard_error(times, tip)
    # 200 repeats: the binomial sd of the fraction is 0.033, so 0.68 +- 0.10 is three of them
    assert 0.58 < inside / 200 < 0.78
