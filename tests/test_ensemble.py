"""Perturbed starts and ensembles: the random start is the benchmark's and reproducible to the bit, the statistics
agree with independent truth (Wilson intervals with Newcombe's table, the bootstrap's coverage on synthetic data
with a known line), and ``omm-magnets ensemble`` runs, resumes and refuses bad input like ``sweep``."""
from __future__ import annotations

import csv
import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import norm

from omm_magnets.analysis.cylinder import v2_line
from omm_magnets.analysis.ensemble import (bootstrap_v2_line, describe, proportion, resampled_lines,
                                           wilson_interval)
from omm_magnets.analysis.report import missing_uncertainty
from omm_magnets.assembly import perturbed
from omm_magnets.cli import main
from omm_magnets.errors import InputError
from omm_magnets.systems.cylinder import CylinderScene
from omm_magnets.trajectory import load_trajectory

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "lammps_cylinder.py"
#: The cheap ring of tests/test_sweep.py: one period at a soft contact (well under a second a run).
FAST_RING = ["--set", "periods=1", "--set", "no_pictures=true", "--set", "dt=2e-5", "--set", "contact_stiffness=4.4e6"]
#: A cylinder that builds and runs in about a second: N = 4, a chain of 8, 20 ms.
TINY_CYLINDER = ["--n", "4", "--straight", "8", "--duration", "0.02", "--no-pictures", "--no-progress",
                 "--threads", "1"]


# ------------------------------------------------------------------------------------------- perturbed starts
def test_perturbed_start_is_numpys_stream_k_on_the_free_spheres():
    scene = CylinderScene(4, straight=8)
    assembly = scene.assembly()
    start = perturbed(assembly, 1e-3, 5, jitter=1e-5)
    # the definition spelled out independently: default_rng(K), velocities first (every sphere, xyz), then positions
    rng = np.random.default_rng(5)
    dv = rng.normal(0.0, 1e-3, assembly.positions.shape)
    dx = rng.normal(0.0, 1e-5, assembly.positions.shape)
    clamped = list(assembly.clamped)
    dv[clamped], dx[clamped] = 0.0, 0.0
    assert np.array_equal(start.velocities, dv)
    assert np.array_equal(start.positions, assembly.positions + dx)
    assert np.array_equal(start.positions[clamped], assembly.positions[clamped])
    assert np.array_equal(start.angular_velocities, assembly.angular_velocities)
    assert np.array_equal(perturbed(assembly, 1e-3, 5, jitter=1e-5).velocities, start.velocities)
    assert not np.array_equal(perturbed(assembly, 1e-3, 6).velocities, start.velocities)
    # in-plane: no component along the normal, the in-plane draws unchanged
    planar = perturbed(assembly, 1e-3, 5, plane_normal=(0, 0, 1))
    assert np.all(planar.velocities[:, 2] == 0) and np.array_equal(planar.velocities[:, :2], dv[:, :2])
    assert perturbed(assembly, 0.0, 3) is assembly
    for bad in ({"speed": -1.0, "start": 1}, {"speed": 1e-3, "start": -1}, {"speed": 1e-3, "start": 1.5},
                {"speed": float("nan"), "start": 1}):
        with pytest.raises(InputError):
            perturbed(assembly, bad["speed"], bad["start"])


def test_the_benchmarks_starts_are_the_packages():
    spec = importlib.util.spec_from_file_location("lammps_cylinder", BENCHMARK)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    scene = bench.make_scene(6, straight=12)
    for k in (1, 2, 3):
        start = bench.perturbed_assembly(scene, k)
        rng = np.random.default_rng(k)            # issue 20's definition, as the benchmark wrote it
        expected = rng.normal(0.0, bench.PERTURBATION_SPEED, start.positions.shape)
        expected[list(start.clamped)] = 0.0
        assert np.array_equal(start.velocities, expected)
        assert np.array_equal(start.positions, scene.assembly().positions)


def _run(tmp_path, name, *extra):
    assert main(["run", "cylinder", *TINY_CYLINDER, *extra, "--out", str(tmp_path / name)]) == 0
    return load_trajectory(tmp_path / name / "trajectory.h5")


def test_a_perturbed_cylinder_run_is_reproducible_to_the_bit_and_recorded(tmp_path):
    first = _run(tmp_path, "a", "--perturbation", "1e-3", "--start", "3")
    again = _run(tmp_path, "b", "--perturbation", "1e-3", "--start", "3")
    other = _run(tmp_path, "c", "--perturbation", "1e-3", "--start", "4")
    assert first.n_frames > 2
    assert np.array_equal(first.positions, again.positions)          # same K, same thread count: every bit
    assert np.array_equal(first.directions, again.directions)
    assert not np.array_equal(first.positions[-1], other.positions[-1])
    recorded = first.parameters["perturbation"]
    assert recorded["speed_m_s"] == 1e-3 and recorded["start"] == 3 and recorded["position_jitter_m"] == 0.0
    assert "default_rng" in recorded["stream"]
    assert first.parameters["threads"] == 1
    # two threads (the native kernels' reductions have a fixed order): again the same to the bit
    two = [_run(tmp_path, name, "--perturbation", "1e-3", "--start", "3", "--threads", "2") for name in ("d", "e")]
    assert two[0].parameters["threads"] == 2 and np.array_equal(two[0].positions, two[1].positions)


def test_an_unrelaxed_perturbed_run_starts_from_the_benchmarks_state(tmp_path):
    spec = importlib.util.spec_from_file_location("lammps_cylinder", BENCHMARK)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    run = _run(tmp_path, "u", "--no-relaxation", "--perturbation", "1e-3", "--start", "2")
    scene = CylinderScene(4, straight=8)
    start = bench.perturbed_assembly(scene, 2)
    # the first frame is the start (positions in float32 on file: to its resolution, 3e-8 of a 3 mm sphere's place)
    assert np.allclose(run.positions[0], start.positions, rtol=0, atol=1e-9)
    assert run.parameters["relaxation_s"] == 0.0
    relaxed = _run(tmp_path, "r", "--perturbation", "1e-3", "--start", "2")
    assert relaxed.parameters["relaxation_s"] > 0
    assert not np.allclose(relaxed.positions[0], start.positions, rtol=0, atol=1e-9)


def _status(argv) -> int:
    """``main(argv)``'s exit status, argparse's rejection (SystemExit) included."""
    try:
        return main(argv)
    except SystemExit as exit_:
        return exit_.code


@pytest.mark.parametrize("extra, message", [
    (["--start", "2"], "--start: the number of a random stream needs a perturbation"),
    (["--perturbation", "2"], "--perturbation: must be >= 0 and <= 1.0 m/s"),
    (["--perturbation", "1e-3", "--start", "-1"], "--start: must be >= 0"),
    (["--perturbation", "1e-3", "--position-jitter", "1e-3"], "--position-jitter: must be in"),
])
def test_bad_perturbations_are_refused_and_write_nothing(tmp_path, capsys, extra, message):
    out = tmp_path / "bad"
    assert _status(["run", "cylinder", *TINY_CYLINDER, *extra, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_ring_column_and_spheres_take_a_perturbed_start(tmp_path, capsys):
    from omm_magnets.runs import scene_parser
    for scene in ("ring", "column", "cylinder", "spheres"):
        dests = {a.dest for a in scene_parser(scene)._actions}
        assert {"perturbation", "position_jitter", "start"} <= dests
    assert main(["run", "ring", "--n", "8", "--periods", "1", "--dt", "2e-5", "--contact-stiffness", "4.4e6",
                 "--no-pictures", "--no-progress", "--perturbation", "1e-4", "--start", "1",
                 "--out", str(tmp_path / "ring")]) == 0
    ring = load_trajectory(tmp_path / "ring" / "trajectory.h5")
    assert ring.parameters["perturbation"]["start"] == 1
    assert np.all(ring.positions[:, :, 2] == 0)             # the in-plane ring stays in its plane
    assert main(["run", "column", "--n", "4", "--perturbation", "1e-3", "--out", str(tmp_path / "col")]) == 2
    assert "needs --method dynamics" in capsys.readouterr().err
    assert not (tmp_path / "col").exists()
    csv_path = tmp_path / "two.csv"
    csv_path.write_text("x,y,z,mx,my,mz\n0,0,0,1,0,0\n0.0061,0,0,1,0,0\n")
    for name, extra in (("s1", ["--perturbation", "1e-2", "--start", "4"]),
                        ("s2", ["--perturbation", "1e-2", "--start", "4"]), ("s0", [])):
        assert main(["run", "spheres", "--input", str(csv_path), "--duration", "1e-4", *extra, "--no-pictures",
                     "--no-progress", "--threads", "1", "--out", str(tmp_path / name)]) == 0
    first, again, still = (load_trajectory(tmp_path / name / "trajectory.h5") for name in ("s1", "s2", "s0"))
    assert first.parameters["perturbation"]["start"] == 4 and still.parameters["perturbation"]["start"] is None
    assert np.array_equal(first.positions, again.positions)
    assert not np.array_equal(first.positions[-1], still.positions[-1])


# ------------------------------------------------------------------------------------------------ statistics
def test_wilson_interval_against_newcombes_table():
    # Newcombe, Statistics in Medicine 17, 857 (1998), table I, method 3 (score interval without continuity
    # correction), printed to 4 decimals: hence the 5e-5 tolerance.
    table = {(81, 263): (0.2553, 0.3662), (15, 148): (0.0624, 0.1605), (0, 20): (0.0, 0.1611),
             (1, 29): (0.0061, 0.1718)}
    for (k, n), (low, high) in table.items():
        assert wilson_interval(k, n) == pytest.approx((low, high), abs=5e-5)
    # and the closed form at another level, with z from the normal quantile
    k, n, z = 7, 9, norm.ppf(0.95)
    p = k / n
    centre, half = (p + z * z / (2 * n)) / (1 + z * z / n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (
        1 + z * z / n)
    assert wilson_interval(k, n, 0.9) == pytest.approx((centre - half, centre + half), rel=1e-12)
    result = proportion([True, False, None, True])
    assert (result["successes"], result["trials"], result["p"]) == (2, 3, 2 / 3)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_describe_gives_mean_standard_error_and_spread():
    """The mean, the sd (ddof 1) and the standard error against the textbook formulas written out by hand."""
    d = describe([1.0, 2.0, None, 4.0, float("nan")])
    assert d["count"] == 3 and d["mean"] == pytest.approx(7 / 3)
    sd = math.sqrt(((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2 + (4 - 7 / 3) ** 2) / 2)
    assert d["sd"] == pytest.approx(sd) and d["standard_error"] == pytest.approx(sd / math.sqrt(3))
    assert describe([5.0])["standard_error"] is None and describe([])["mean"] is None


def test_bootstrap_intervals_cover_a_known_line():
    """Synthetic ensembles of a known line V2 = A + B N^-2 (8 starts at each of N = 8..16, normal scatter of 10 %
    of the mean level, as the side by side's starts scatter): the 90 % bootstrap intervals of A, B and N_0 must
    cover the exact answer (the generating line's A, B and sqrt(-B/A)) in about 90 % of the ensembles."""
    a, b = 0.003, -0.19
    truth = {"intercept": a, "slope": b, "zero_crossing": math.sqrt(-b / a)}
    ns = range(8, 17)
    rng = np.random.default_rng(7)
    trials, covered = 400, {name: 0 for name in truth}
    for _ in range(trials):
        samples = {n: list(a + b / n**2 + rng.normal(0, 2e-4, 8)) for n in ns}
        fit = bootstrap_v2_line(samples, resamples=500, confidence=0.9, seed=int(rng.integers(1 << 30)))
        for name, value in truth.items():
            low, high = fit[f"{name}_interval"]
            covered[name] += low <= value <= high
    # 400 ensembles: the count of covering intervals is binomial(400, 0.9), sd 1.5 % of 400; a percentile bootstrap
    # of a fit from 8 starts a point under-covers slightly: its resamples' spread is (K-1)/K of the true variance,
    # so its 90 % interval is a 87.6 % one (z = 1.645 sqrt(7/8)). 0.84..0.95 is that within 3 sd (0.83..0.92) and
    # the nominal 0.9 within 3 sd (0.855..0.945), joined. Keeping the full ensemble's weights instead covers 75 %.
    for name, count in covered.items():
        assert 0.84 <= count / trials <= 0.95, (name, count)


def test_the_resamples_fit_the_line_v2_line_fits():
    """The bootstrap's closed-form fit of many resamples at once equals v2_line on each resample (its means weighted
    by its standard errors; a mean of fewer than two distinct starts given the largest other error; an N without a
    value left out)."""
    rng = np.random.default_rng(3)
    ns = [7, 8, 10, 12, 16]
    samples = [np.where(rng.random(6) < 0.7, 0.003 - 0.19 / n**2 + rng.normal(0, 3e-4, 6), np.nan) for n in ns]
    samples[0][:] = [np.nan] * 4 + [1e-4, 2e-4]          # N = 7: two starts rolled
    indices = [rng.integers(0, 6, (80, 6)) for _ in ns]
    lines = resampled_lines(ns, samples, indices)
    checked = 0
    for r in range(80):
        keep, means, errors = [], [], []
        for n, sample, index in zip(ns, samples, indices):
            drawn = index[r][np.isfinite(sample[index[r]])]
            if not len(drawn):
                continue
            d = describe(sample[drawn])
            keep.append(n)
            means.append(d["mean"])
            errors.append(d["standard_error"] if len(set(drawn.tolist())) >= 2 else None)
        expected = v2_line(keep, means, errors)
        if expected is None:
            assert np.isnan(lines["intercept"][r])
            continue
        checked += 1
        # the same least squares by two routes (numpy.polyfit's QR, the normal equations here): to rounding
        assert lines["intercept"][r] == pytest.approx(expected["intercept"], rel=1e-7, abs=1e-14)
        assert lines["slope"][r] == pytest.approx(expected["slope"], rel=1e-7, abs=1e-12)
    assert checked > 40


def test_bootstrap_line_of_an_exact_line_is_that_line():
    """Starts that all lie on V2 = A + B N^-2: the fit is the exact answer, A, B and N_0 = sqrt(-B/A), an N without
    a rolled start is left out, and fewer than three Ns give none."""
    samples = {n: [0.003 - 0.19 / n**2] * 4 + [None] for n in (8, 10, 12, 16)}
    samples[8] = [None] * 5                           # no start rolled at 8: it is left out of the fit
    fit = bootstrap_v2_line({**samples, 9: [0.003 - 0.19 / 81, 0.003 - 0.19 / 81]}, resamples=200)
    assert fit["intercept"] == pytest.approx(0.003, rel=1e-9) and fit["slope"] == pytest.approx(-0.19, rel=1e-9)
    assert fit["ns"] == [9, 10, 12, 16]
    assert fit["zero_crossing_interval"] == pytest.approx([math.sqrt(0.19 / 0.003)] * 2, rel=1e-9)
    assert bootstrap_v2_line({8: [0.001], 9: [0.002]}) is None


# ---------------------------------------------------------------------------------------------- the command
def test_ensemble_runs_reduces_and_resumes(tmp_path, capsys):
    out = tmp_path / "ens"
    argv = ["ensemble", "ring", "--param", "n=8,10", *FAST_RING, "--starts", "3", "--perturbation", "1e-4",
            "--workers", "0", "--no-progress", "--bootstrap", "100", "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "3 starts" in printed and "6 runs (0 failed)" in printed
    reduction = json.loads((out / "ensemble.json").read_text())
    assert [p["options"]["n"] for p in reduction["points"]] == [8, 10]
    point = reduction["points"][0]
    assert point["starts"] == [1, 2, 3]
    omega = point["quantities"]["Omega_N2"]
    assert omega["count"] == 3 and omega["standard_error"] > 0      # three different starts: three frequencies
    assert omega["standard_error"] == pytest.approx(np.std(omega["values"], ddof=1) / math.sqrt(3))
    rows = list(csv.DictReader(open(out / "ensemble.csv")))
    assert len(rows) == 2 and "Omega_N2.standard_error" in rows[0]
    assert (out / "ensemble.png").stat().st_size > 0
    # each run is an ordinary perturbed run, recorded as such
    summaries = sorted((out / "points").glob("*/summary.json"))
    assert len(summaries) == 6
    starts = sorted(json.loads(s.read_text())["parameters"]["perturbation"]["start"] for s in summaries)
    assert starts == [1, 1, 2, 2, 3, 3]
    # resumable: run again, nothing reruns (the sweep skips finished points), the same reduction
    stamps = {s: s.stat().st_mtime_ns for s in summaries}
    assert main(argv) == 0
    assert {s: s.stat().st_mtime_ns for s in summaries} == stamps
    assert json.loads((out / "ensemble.json").read_text())["points"] == reduction["points"]


@pytest.mark.parametrize("argv, message", [
    (["ensemble", "confinement", "--starts", "3"], "has no perturbed start"),
    (["ensemble", "ring", "--starts", "3", "--set", "start=2"], "start is set by the ensemble itself"),
    (["ensemble", "ring", "--starts", "3", "--param", "perturbation=1e-3,2e-3"],
     "perturbation is set by the ensemble itself"),
    (["ensemble", "rings", "--starts", "3"], "unknown scene"),
    (["ensemble", "ring", "--starts", "3", "--set", "amplitude=0.9"], "amplitude"),
])
def test_bad_ensembles_are_refused_before_anything_runs(tmp_path, capsys, argv, message):
    out = tmp_path / "bad"
    assert main([*argv, "--workers", "0", "--no-progress", "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_starts_out_of_range_exit_2(tmp_path, capsys):
    assert _status(["ensemble", "ring", "--starts", "1", "--out", str(tmp_path / "x")]) == 2
    assert "--starts" in capsys.readouterr().err and not (tmp_path / "x").exists()


# ------------------------------------------------------------------------------------------------ the report
def test_the_report_runs_the_cylinder_as_an_ensemble_and_the_quick_one_stays_cheap():
    from omm_magnets.reproduce import CYLINDER_CHECKED_SET, cylinder_plan, cylinder_plan_work
    full = cylinder_plan(quick=False)
    assert full["ns"] == list(range(6, 17)) and full["starts"] >= 8
    assert {k: full["fixed"][k] for k in CYLINDER_CHECKED_SET} == CYLINDER_CHECKED_SET
    assert float(full["fixed"]["dt"]) == 1e-5 and float(full["fixed"]["duration"]) == 2.5
    quick = cylinder_plan(quick=True)
    assert quick["starts"] >= 2 and len(quick["ns"]) * quick["starts"] <= 4
    # the quick report before the ensemble: N = 8 and 12, one run each, a 30-sphere chain for 1 s. The quick
    # ensemble asks for no more simulated sphere-seconds (the cost, whatever the machine's speed).
    before = {"ns": [8, 12], "starts": 1, "fixed": {"straight": "30", "duration": "1.0"}}
    assert cylinder_plan_work(quick) <= cylinder_plan_work(before)
    assert cylinder_plan_work(full) > 20 * cylinder_plan_work(quick)


def test_the_cylinder_section_states_every_uncertainty(tmp_path, monkeypatch):
    """The report's cylinder section on a tiny ensemble (N = 4..6, 2 starts, 20 ms: nothing rolls, the section's
    every path but the fit runs): the rolling claim gives k/K with its Wilson interval at every N, the quick note
    names the smaller ensemble, figure 8 is drawn, the ensemble's reduction lies beside it. The roll-up animation
    and stills of figure 2c are replaced by empty files (their drawing is tested with the report)."""
    from omm_magnets import reproduce as report
    from omm_magnets.analysis import animation
    monkeypatch.setitem(report.CYLINDER_PLANS, "quick", {
        "ns": [4, 5, 6], "starts": 2, "perturbation": 1e-3,
        "fixed": {"straight": "8", "no_pictures": "true", "duration": "0.02", "threads": "1"}})
    monkeypatch.setattr(animation, "animate_trajectory", lambda trajectory, path, **_: Path(path).write_bytes(b""))
    monkeypatch.setattr(animation, "snapshot_figure", lambda trajectory, times, path, **_: Path(path).write_bytes(b""))
    monkeypatch.setattr(report, "_draw_tube", lambda fig, trajectory: None)
    section = report.cylinder_section(tmp_path, tmp_path, True, {"workers": 0})
    rolling = next(c for c in section.all_claims() if "rolls only" in c.claim)
    for n in (4, 5, 6):
        low, high = wilson_interval(0, 2)
        assert f"N = {n}: 0/2 [{low:.2f}, {high:.2f}]" in rolling.simulated
    assert "Wilson" in rolling.simulated
    # every row states its uncertainty: the rolling threshold its Wilson intervals and the whole N that bracket it
    # (here no start rolled), and the exact energetics' bracket N = 4 / 5 of the helix (docs/energetics.md)
    assert missing_uncertainty(section.all_claims()) == []
    kinds = dict(rolling.uncertainty[:2])
    assert "Wilson" in kinds["statistical"] and kinds["interval"] == "no start rolled at N <= 6"
    assert "between N = 4 (-0.00129) and N = 5 (+0.0034)" in rolling.uncertainty[2][1]
    fig8 = section.figures[0]
    assert "2 perturbed starts a point" in fig8.quick_note and "mean little" in fig8.quick_note
    assert (tmp_path / "fig8_cylinder.png").stat().st_size > 0
    reduction = json.loads((tmp_path / "cylinder" / "ensemble.json").read_text())
    assert [len(p["starts"]) for p in reduction["points"]] == [2, 2, 2]
    data = json.loads((tmp_path / "fig8_data.json").read_text())
    assert [r["p_rolled_interval"][1] for r in data["records"]] == pytest.approx([high] * 3)


def test_a_start_can_roll_without_a_v2_and_the_v2_row_says_so():
    """The full report's N = 8 (docs/cylinder.md): the V2 row counted 6 of 8 starts, the threshold 7. Rolled is
    one turn wound (analysis.cylinder.rolled); a V2 needs the steady window, a quarter of the chain wound
    (steady_window). Start 5 wound 12 of the 80-sphere chain (N = 8, seed 24) by 0.85 s and stopped: rolled, no V2.
    The row gives both counts and names that start."""
    from omm_magnets.analysis.cylinder import rolled, steady_window
    from omm_magnets.reproduce import _mean_text, _short_rolls_text
    times = np.arange(0.0, 2.5, 0.0025)
    count = 24 + np.minimum(np.floor(times / 0.07), 12)          # a turn by 0.56 s, 12 by 0.84 s, then no more
    assert rolled(count, 24, 8) and steady_window(times, count, 24, 80) is None
    point = {"v2_scaled": 1.28e-4, "v2_scaled_error": 6.9e-6, "v2_scaled_sd": 1.7e-5, "v2_count": 6, "starts": 8,
             "rolled_starts": 7}
    text = _mean_text(point)
    assert "6 of 8 starts gave a V2 (a quarter of the chain wound), 7 rolled (one turn wound)" in text
    runs = [({"options": {"start": 5}, "summary": {"results": {"rolled": True, "v2_scaled": None,
                                                               "spheres_wound": 12, "ending": "duration reached"}}},
             None),
            ({"options": {"start": 2}, "summary": {"results": {"rolled": False, "v2_scaled": None,
                                                               "spheres_wound": 7, "ending": "stalled"}}}, None)]
    assert _short_rolls_text(runs) == "; rolled without a V2: start 5 (12 wound, duration reached)"


def test_the_v2_line_claim_states_its_bootstrap_intervals():
    from omm_magnets.reproduce import _v2_line_claim
    samples = {n: [0.003 - 0.19 / n**2 + d for d in (-2e-4, 0.0, 2e-4, 1e-4)] for n in (8, 10, 12, 14, 16)}
    line = bootstrap_v2_line(samples, resamples=200)
    claim = _v2_line_claim(line, None)
    low, high = line["zero_crossing_interval"]
    assert f"N_0 = {line['zero_crossing_n']:.2f} [{low:.2f}, {high:.2f}]" in claim.simulated
    assert "95 % bootstrap over starts" in claim.simulated
    assert claim.uncertainty[0][0] == "statistical" and "percentile bootstrap" in claim.uncertainty[0][1]


def test_an_ensembles_runs_are_the_equivalent_sweeps_points():
    """``ensemble SCENE --starts K --perturbation 0.001`` runs the points of ``sweep SCENE --param start=1:K:1
    --set perturbation=0.001``: the same keys, so either finds the other's finished runs."""
    from omm_magnets.ensemble import ensemble_fixed
    from omm_magnets.sweep import parse_values, sweep_points
    ensemble = sweep_points("ring", {"n": [8, 10], "start": list(range(1, 4))}, ensemble_fixed({"periods": "1"}, 1e-3, 0))
    sweep = sweep_points("ring", {"n": parse_values("8,10"), "start": parse_values("1:3:1")},
                         {"periods": "1", "perturbation": "0.001"})
    assert [p.key for p in ensemble] == [p.key for p in sweep]
