"""``omm-magnets assay``: B from a ring's frequency (given or tracked) and from a column's stand/buckle counts.

Checked against independent truth: the normal modes' frequency at a known B inverted back (exact), the column's
interval against theory.buckling's G_c and the closed form G_c(2) = 1/32, the imperfect base's Hessian against
finite differences of its energy, the quadrupole-per-amplitude against the scene's own pinched ring, and the
round trip: a ring simulated at B = 1.195 T, tracked as a camera would, recovers B within its stated error.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from figure_layout import recording_layouts
from omm_magnets.cli import main
from omm_magnets.theory import assay
from omm_magnets.theory.buckling import column_derivatives, column_energy, critical_g
from omm_magnets.theory.constants import OMEGA_N2_CONTINUUM
from omm_magnets.theory.ring_modes import ring_normal_modes
from omm_magnets.units import DEFAULT_DENSITY, MU0, STANDARD_GRAVITY, SphereUnits


def ring_frequency_hz(n, radius, remanence, density=DEFAULT_DENSITY):
    """The n = 2 normal mode's frequency (Hz) of a ring of spheres of known B."""
    return ring_normal_modes(n).Omega_N2 / n**2 / SphereUnits(radius, remanence, density).time / (2 * math.pi)


def run_json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


# ------------------------------------------------------------------------------------------------- ring, theory
@pytest.mark.parametrize("n", [8, 12, 40])
def test_ring_frequency_inverts_to_the_remanence(n):
    f = ring_frequency_hz(n, 2.5e-3, 1.195)
    result = assay.ring_remanence(n, 2.5e-3, f, 0.01 * f)
    assert result.remanence == pytest.approx(1.195, rel=1e-12)          # B is linear in f: exact inversion
    assert result.budget["frequency"] == pytest.approx(0.01, rel=1e-12)
    # the paper's formula reads the same frequency with Omega N^2 = 8.944 instead of the modes'
    assert result.continuum_relative_difference == pytest.approx(result.Omega_N2_modes / OMEGA_N2_CONTINUUM - 1,
                                                                 rel=1e-12)
    # NdFeB contacts against rigid ones: 2.5 delta0/2a ~ +0.05 % (docs/ring_dynamics.md), independent of N
    assert 3e-4 < result.budget["contact_elasticity"] < 8e-4


def test_the_continuum_formula_is_8_to_18_percent_off_at_n_8_to_12():
    """The issue's numbers: a finite ring is slower than 8.944 N^-2, so the paper's formula reads B low."""
    off = {n: -assay.ring_remanence(n, 3e-3, 30.0).continuum_relative_difference for n in (8, 12)}
    assert 0.145 < off[8] < 0.16 and 0.07 < off[12] < 0.08


def test_amplitude_shift_table_is_reproduced_at_its_rows_and_bounded_beyond():
    for n, (c, d) in assay.AMPLITUDE_SHIFT.items():
        assert assay.amplitude_shift(n, 0.1) == pytest.approx(c * 0.01 + d * 1e-4, rel=1e-12)
    largest = max(assay.AMPLITUDE_SHIFT)
    # extrapolated in 1/N^2 towards the elastic ring's constant: between the two largest rows' values and finite
    far = assay.amplitude_shift(10 * largest, 0.1)
    assert math.isfinite(far) and far < 0
    # the shift lowers the frequency, so the same frequency means a larger B
    f = ring_frequency_hz(12, 3e-3, 1.2)
    assert assay.ring_remanence(12, 3e-3, f, amplitude=0.1).remanence > 1.2


def test_quadrupole_per_amplitude_matches_the_scenes_pinched_ring():
    from omm_magnets.analysis.ring_frequency import quadrupole
    from omm_magnets.systems.ring import RingScene

    for n in (8, 12, 20):
        eps = 1e-3
        positions, _ = RingScene(n, amplitude=eps).natural_configuration()
        measured = abs(quadrupole(positions[None])[0]) / eps
        # first order in eps: the scene's projection onto touching contacts changes q at O(eps^2), 1e-3 relative
        assert measured == pytest.approx(assay.quadrupole_per_amplitude(n), rel=5e-3)
    assert assay.quadrupole_per_amplitude(100) == pytest.approx(1.5, rel=1e-3)   # continuum: 3/2 (1.4969 at 40)


# ----------------------------------------------------------------------------------------------- column, theory
def test_column_interval_is_theory_buckling_inverted():
    a, rho = 2.5e-3, 7500.0
    result = assay.column_remanence(a, stands=8, buckles=9, density=rho)
    weight = MU0 * rho * STANDARD_GRAVITY * a
    assert result.low == pytest.approx(math.sqrt(weight / critical_g(8).g_c), rel=1e-12)
    assert result.high == pytest.approx(math.sqrt(weight / critical_g(9).g_c), rel=1e-12)
    # docs/buckling.md: a = 2.5 mm, 1.195 T spheres stand at 8 and buckle at 9
    assert result.low < 1.195 < result.high
    # the exact G_c is above the paper's (0.4817/N)^3 at N = 8 (+5.2 %, docs/buckling.md): the paper reads B higher
    assert result.paper_low / result.low == pytest.approx(math.sqrt(critical_g(8).g_c_n3 / 0.4817**3), rel=1e-9)
    assert result.paper_low > result.low and result.paper_high > result.high
    # one count alone bounds one side
    assert assay.column_remanence(a, stands=8).high is None and assay.column_remanence(a, buckles=9).low is None


def test_column_of_two_against_the_closed_form():
    """G_c(2) = 1/32 (docs/buckling.md): a column of 2 that stands needs B^2 > 32 mu0 rho g a."""
    result = assay.column_remanence(1e-3, stands=2, density=7500.0)
    assert result.low == pytest.approx(math.sqrt(32 * MU0 * 7500.0 * STANDARD_GRAVITY * 1e-3), rel=1e-9)


def test_imperfect_base_hessian_against_finite_differences():
    """The base's dipole free against a spring k_b: the exact Hessian equals central differences of the energy."""
    n, k_b, g = 5, 0.7, 3e-4
    rng = np.random.default_rng(3)
    q = 0.05 * rng.standard_normal(2 * n - 1)
    der = column_derivatives(n, q, base_stiffness=k_b)

    def energy(x):
        return column_energy(n, x, g) + 0.5 * k_b * x[n - 1] ** 2

    h = 1e-4
    eye = np.eye(len(q)) * h
    numeric = np.array([[(energy(q + eye[i] + eye[j]) - energy(q + eye[i] - eye[j]) - energy(q - eye[i] + eye[j])
                          + energy(q - eye[i] - eye[j])) / (4 * h * h) for j in range(len(q))]
                        for i in range(len(q))])
    # central differences: truncation ~ h^2 E'''' ~ 1e-8, rounding ~ 1e-16 E / h^2 ~ 1e-8 (E ~ 10 E0)
    assert np.max(np.abs(der.hessian(g) - numeric)) < 1e-6
    gradient = np.array([(energy(q + eye[i]) - energy(q - eye[i])) / (2 * h) for i in range(len(q))])
    assert np.max(np.abs(der.gradient(g) - gradient)) < 1e-7


def test_imperfect_base_lowers_every_threshold_towards_the_inverted_pendulum():
    n = 9
    clamped = critical_g(n).g_c
    values = [critical_g(n, base_stiffness=k).g_c for k in (1e9, 10.0, 1.0, 0.1, 0.0)]
    assert values[0] == pytest.approx(clamped, rel=1e-6)              # k_b -> infinity is the clamp
    assert all(a > b for a, b in zip(values, values[1:]))             # a softer base buckles earlier
    assert abs(values[-1]) < 1e-9 * clamped                          # a free pivot: G_c = 0
    result = assay.column_remanence(2.5e-3, stands=8, buckles=9)
    for k, low, high in result.imperfect_base:
        assert low > result.low and high > result.high                 # the same counts mean stronger magnets


# ------------------------------------------------------------------------------------------------------- CLI
def test_cli_ring_frequency_text_and_json(capsys):
    f = ring_frequency_hz(12, 3e-3, 1.195)
    assert main(["assay", "ring", "--n", "12", "--radius", "3e-3", "--frequency", str(f),
                 "--frequency-error", str(0.002 * f)]) == 0
    text = capsys.readouterr().out
    assert "B = 1.195" in text and "paper's continuum formula" in text
    out = run_json(capsys, ["assay", "ring", "--n", "12", "--radius", "3e-3", "--frequency", str(f),
                            "--frequency-error", str(0.002 * f), "--amplitude", "0.05", "--json"])
    assert out["remanence"] > 1.195 and out["amplitude"] == 0.05
    assert out["remanence_error"] / out["remanence"] >= 0.002


def test_cli_column_text_and_json(capsys):
    assert main(["assay", "column", "--radius", "2.5e-3", "--stands", "8", "--buckles", "9"]) == 0
    text = capsys.readouterr().out
    assert "B in [" in text and "k_b = 1" in text
    out = run_json(capsys, ["assay", "column", "--radius", "2.5e-3", "--stands", "8", "--buckles", "9", "--json"])
    assert out["low"] < 1.195 < out["high"] and len(out["imperfect_base"]) == len(assay.BASE_STIFFNESSES)


def exit_status(argv) -> int:
    """``main``'s status, or argparse's exit code for an option refused while parsing."""
    try:
        return main(argv)
    except SystemExit as stopped:
        return stopped.code


@pytest.mark.parametrize("argv,names", [
    (["ring", "--n", "5", "--radius", "3e-3", "--frequency", "30"], "--n"),
    (["ring", "--n", "12", "--radius", "-1", "--frequency", "30"], "--radius"),
    (["ring", "--n", "12", "--radius", "3e-3", "--frequency", "0"], "--frequency"),
    (["ring", "--n", "12", "--radius", "3e-3", "--frequency", "30", "--amplitude", "0.5"], "--amplitude"),
    (["ring", "--n", "12", "--radius", "3e-3", "--frequency", "30", "--frequency-error", "40"], "--frequency-error"),
    (["ring", "--n", "12", "--radius", "3e-3", "--frequency", "3000"], "--frequency"),      # B = 95 T: rad/s?
    (["ring", "--n", "12", "--radius", "3e-3"], "--frequency"),
    (["ring", "--n", "12", "--radius", "3e-3", "--frequency", "30", "--frame-rate", "240"], "--frame-rate"),
    (["column", "--radius", "2.5e-3", "--stands", "9", "--buckles", "8"], "--buckles"),
    (["column", "--radius", "2.5e-3"], "--stands"),
    (["column", "--radius", "2.5e-3", "--stands", "1"], "--stands"),
    (["column", "--radius", "2.5e-3", "--stands", "8", "--density", "1e6"], "--density"),
])
def test_cli_refuses_bad_input_naming_the_parameter(capsys, argv, names):
    assert exit_status(["assay", *argv]) == 2
    err = capsys.readouterr().err
    assert names in err and len(err.strip().splitlines()) == 1, err


# ----------------------------------------------------------------------------------------------------- track
def tracked_ring(tmp_path, n=11, radius=3e-3, remanence=1.195, amplitude=0.12, frame_rate=240.0, pixel=5e-5,
                 noise_px=0.2, periods=12.0, stiffness_factor=1e-2):
    """Simulate a ring, record it as a camera would (``frame_rate``, pixels of ``pixel`` m with Gaussian noise of
    ``noise_px``) and write the CSV; the path and the run's summary."""
    from omm_magnets.analysis.ring_track import camera_frames, write_track_csv
    from omm_magnets.runs.ring import run_ring
    from omm_magnets.systems.ring import RingScene
    from omm_magnets.trajectory import load_trajectory
    from omm_magnets.units import hertz_stiffness

    scene = RingScene(n, radius, remanence, contact_stiffness=stiffness_factor * hertz_stiffness(radius),
                      amplitude=amplitude)
    summary = run_ring(scene, tmp_path / "run", periods=periods, dt=0.4 * scene.contact_time, progress=False,
                       report_interval=2, threads=1)
    trajectory = load_trajectory(tmp_path / "run" / "trajectory.h5")
    frames, positions = camera_frames(trajectory.time, trajectory.positions[..., :2], frame_rate)
    pixels = positions / pixel + np.random.default_rng(11).normal(0.0, noise_px, positions.shape)
    return write_track_csv(tmp_path / "track.csv", frames, pixels), summary


@pytest.mark.parametrize("n,frame_rate,periods,stiffness_factor", [
    pytest.param(8, 960.0, 8.0, 1e-2, id="N8-960fps"),
    pytest.param(11, 240.0, 12.0, 1.0, id="N11-240fps-NdFeB", marks=pytest.mark.slow),
])
def test_round_trip_a_simulated_ring_recovers_its_remanence(tmp_path, capsys, n, frame_rate, periods,
                                                            stiffness_factor):
    """B = 1.195 T, eps = 0.12, filmed with 0.2 px noise (a phone's 960 fps slow motion; the paper's 240 fps
    camera in the slow case): the assay recovers B within its stated error. The shift table was measured with
    contacts 1e-3 x NdFeB; these rings have 1e-2 x NdFeB (default, 20 s under a load average of 15) and NdFeB
    itself (slow: 48 s on a quieter minute, 11 min under that load). Measured: N = 11 NdFeB gives B = 1.19504 +- 0.00062 T, eps read back 0.1203."""
    csv, summary = tracked_ring(tmp_path, n=n, frame_rate=frame_rate, periods=periods,
                                stiffness_factor=stiffness_factor)
    picture = tmp_path / "assay.png"
    with recording_layouts() as layouts:
        out = run_json(capsys, ["assay", "ring", "--n", str(n), "--radius", "3e-3", "--track", str(csv),
                                "--frame-rate", f"{frame_rate:g}", "--scale", "5e-5", "--picture", str(picture),
                                "--json"])
    assert layouts == {str(picture): []}                              # nothing of the picture cut or overlapping
    error = out["remanence_error"]
    assert abs(out["remanence"] - 1.195) <= error                      # within its stated (1 sigma) error
    assert error / 1.195 < 2e-3                                        # and that error is small
    # the pinch matters: without the finite-amplitude shift B would be off by more than the error
    uncorrected = out["remanence"] * (1 + out["amplitude_shift"])
    assert abs(uncorrected - 1.195) > 3 * error
    # the pinch read back from the quadrupole (the fit's first harmonic against the start's pinch: 1 %)
    assert out["amplitude_eps"] == pytest.approx(0.12, rel=0.01)
    # the fit agrees with the run's own fit of every frame, to the camera fit's error (3 sigma)
    assert out["fit"]["omega"] == pytest.approx(summary["results"]["omega_rad_s"], abs=3 * out["fit"]["omega_error"])
    assert picture.stat().st_size > 0
    assert out["frames"] > 50 and out["dropped_frames"] == 0


def test_track_file_errors_name_the_problem(tmp_path, capsys):
    from omm_magnets.systems.ring import RingScene

    base = ["assay", "ring", "--n", "8", "--radius", "3e-3", "--track"]
    cases = {
        "missing.csv": (None, "no such file"),
        "header.csv": ("t,px,py\n0,1,2\n", "header"),
        "text.csv": ("time,x,y\n0,a,b\n", "row 2"),
        "count.csv": ("time,x,y\n" + "".join(f"{k / 100},{s},{s}\n" for k in range(20) for s in range(5)),
                      "--n 8"),
        "frames.csv": ("frame,x,y\n" + "".join(f"{k},{s},{s}\n" for k in range(20) for s in range(8)),
                       "--frame-rate"),
    }
    # a record shorter than half a period: refused with the video's advice, not run ring's
    positions, _ = RingScene(8, 3e-3, amplitude=0.05).natural_configuration()
    short = "".join(f"{k * 1e-4},{x * 3e-3},{y * 3e-3}\n" for k in range(10)
                    for x, y in positions[:, :2] * (1 + 0.05 * np.cos(k / 40) * np.array([1, -1])))
    cases["short.csv"] = ("time,x,y\n" + short, "film more")
    for name, (text, expected) in cases.items():
        path = tmp_path / name
        if text is not None:
            path.write_text(text)
        picture = tmp_path / f"{name}.png"
        assert main([*base, str(path), "--picture", str(picture)]) == 2
        err = capsys.readouterr().err
        assert expected in err and len(err.strip().splitlines()) == 1, err
        assert not picture.exists()                                    # a refused command writes nothing


def test_track_in_pixels_without_a_scale_is_refused(tmp_path, capsys):
    from omm_magnets.analysis.ring_track import write_track_csv
    from omm_magnets.systems.ring import RingScene

    positions, _ = RingScene(8, 3e-3, amplitude=0.05).natural_configuration()     # natural units: spacing 2
    frames = np.arange(30)
    wobble = 1 + 0.05 * np.cos(2 * np.pi * frames / 10)[:, None, None] * np.array([1, -1])
    pixels = positions[None, :, :2] * wobble * 3e-3 / 1e-4                       # 0.1 mm per pixel
    csv = write_track_csv(tmp_path / "px.csv", frames, pixels)
    assert main(["assay", "ring", "--n", "8", "--radius", "3e-3", "--track", str(csv), "--frame-rate", "100"]) == 2
    assert "--scale" in capsys.readouterr().err
