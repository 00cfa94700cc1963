"""Oscillating ring (paper section 4a): scene geometry, frequency analysis, engine runs against the normal modes."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from omm_magnets import cli
from omm_magnets.analysis.ring_frequency import aspect_ratio, fft_peak, fit_frequency, pinch_axis, quadrupole, radial_fourier2
from omm_magnets.theory.ring_modes import hertz_equilibrium_spacing, ring_normal_modes
from omm_magnets.dipolar import dipole_energy
from omm_magnets.errors import InputError
from omm_magnets.runs.ring import analyze, run_ring
from omm_magnets.systems.geometry import ring_of_spheres
from omm_magnets.systems.ring import OMEGA_N2_CONTINUUM, RingScene, ring_contact_force
from omm_magnets.units import hertz_stiffness

#: The issue's acceptance band for simulated vs normal-mode Omega N^2 at small amplitude.
MODES_TOLERANCE = 5e-3


def bonds(positions):
    return np.linalg.norm(np.roll(positions, -1, axis=0) - positions, axis=1)


# ---------------------------------------------------------------------------------------------- scene
def test_paper_constant():
    # pi^2 sqrt((3/5)(zeta(3) + 1/6)) evaluated independently with mpmath's zeta
    import mpmath
    assert OMEGA_N2_CONTINUUM == pytest.approx(float(mpmath.pi**2 * mpmath.sqrt(0.6 * (mpmath.zeta(3) + 1 / 6.0))),
                                               rel=1e-15)


@pytest.mark.parametrize("shape", ["mode", "inextensible"])
@pytest.mark.parametrize("n", [5, 12])
def test_pinched_ring_touches_everywhere(n, shape):
    positions, directions = RingScene(n, amplitude=0.1, shape=shape).natural_configuration()
    # every neighbour contact exactly touching (Gauss-Newton projection converges to round-off)
    assert np.allclose(bonds(positions), 2.0, rtol=0, atol=1e-12)
    distances = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    non_neighbours = [distances[i, j] for i in range(n) for j in range(i + 2, n) if (i, j) != (0, n - 1)]
    assert min(non_neighbours) > 2.0
    assert np.allclose(np.linalg.norm(directions, axis=1), 1.0, atol=1e-15)
    assert np.allclose(positions.mean(axis=0), 0.0, atol=1e-12)
    # pinched along x: prolate axis on x, the second-moment tensor's major axis at 0 rad (measured 3e-6 rad for
    # the mode shape: the projection onto touching contacts adds O(eps^2) displacements; 1e-4 rad is invisible)
    assert np.ptp(positions[:, 0]) > np.ptp(positions[:, 1])
    assert abs(pinch_axis(positions)) < 1e-4


def test_inextensible_pinch_quadrupole():
    # Analytic, to first order: u_r = A cos 2theta, u_theta = B sin 2theta gives q = (A - B)/R. The continuum shape has
    # B = -A/2 (q = 1.5 eps); first-order inextensibility of the 12-gon needs B = -A cos(2h)/(2 cos^2 h), h = pi/12
    # (q = 1.464 eps); the projection onto touching contacts lands between the two, hence the 3 % band
    eps = 1e-3
    positions, _ = RingScene(12, amplitude=eps, shape="inextensible").natural_configuration()
    h = math.pi / 12
    q0 = quadrupole(positions[None])[0]
    assert eps * (1 + math.cos(2 * h) / (2 * math.cos(h) ** 2)) * (1 - 1e-2) < q0 < 1.5 * eps * (1 + 1e-2)
    # pinch axis is x: the prolate axis is longer along x than along y
    assert np.ptp(positions[:, 0]) > np.ptp(positions[:, 1])


def test_contact_force_is_minus_the_energy_derivative():
    # lambda = (dU_ring/ds) / N at s = 2 (the attraction that the N contacts resist), here by central differences of the exact dipole sum (step 1e-4: error ~1e-8)
    n, h = 10, 1e-4
    energy = [dipole_energy(*ring_of_spheres(n, spacing=2.0 + d)) for d in (-h, h)]
    assert ring_contact_force(n) == pytest.approx((energy[1] - energy[0]) / (2 * h) / n, rel=1e-6)


def test_offset_equals_static_overlap():
    scene = RingScene(12, contact_stiffness=1e-3 * hertz_stiffness(3e-3))
    # Hertz law k delta^1.5 carrying the contact force lambda (natural units), converted back to metres
    lam = ring_contact_force(12)
    assert scene.contact_offset == pytest.approx((lam / scene.contact_stiffness_natural) ** (2 / 3) * 3e-3, rel=1e-12)
    assert RingScene(12, contact_offset="none").contact_offset == 0.0


@pytest.mark.parametrize("kwargs, parameter", [
    (dict(n=3), "n"), (dict(n=0), "n"), (dict(n=12.5), "n"), (dict(n=12, radius=-1e-3), "radius"),
    (dict(n=12, density=0.0), "density"), (dict(n=12, remanence=float("nan")), "remanence"),
    (dict(n=12, amplitude=0.0), "amplitude"), (dict(n=12, damping=-1.0), "damping"),
    (dict(n=12, contact_offset="big"), "contact_offset"), (dict(n=12, shape="square"), "shape"),
])
def test_scene_rejects_bad_input(kwargs, parameter):
    with pytest.raises(InputError, match=parameter):
        RingScene(**kwargs)


# ---------------------------------------------------------------------------------------------- analysis
def synthetic_ring(n, times, omega, eps):
    """A ring r = R (1 + eps cos(omega t) cos 2 theta) rotated by 30 degrees (exact kinematics, no dynamics)."""
    theta = 2 * np.pi * np.arange(n) / n + np.pi / 6
    radius = 5.0 * (1 + eps * np.cos(omega * times)[:, None] * np.cos(2 * (theta - np.pi / 6)))
    return np.stack([radius * np.cos(theta), radius * np.sin(theta), np.zeros_like(radius)], axis=-1)


def test_descriptors_oscillate_at_the_right_multiple():
    omega, times = 237.0, np.linspace(0, 0.1, 800)
    positions = synthetic_ring(16, times, omega, 0.05)
    q = quadrupole(positions)
    # the signed quadrupole follows the mode (frequency omega), the aspect ratio peaks twice a period (2 omega);
    # q carries O(eps^2) = 2.5e-3 harmonics at 2 omega, which bias a single-cosine fit by ~1e-6: tolerance 1e-5
    assert fit_frequency(times, q).omega == pytest.approx(omega, rel=1e-5)
    assert fit_frequency(times, radial_fourier2(positions)).omega == pytest.approx(omega, rel=1e-5)
    # FFT of a 3.8-period record: peak within a tenth of a bin (2 pi / T = 63 rad/s)
    assert abs(fft_peak(times, aspect_ratio(positions)) - 2 * omega) < 0.1 * 2 * np.pi / times[-1]
    assert abs(fft_peak(times, q) - omega) < 0.1 * 2 * np.pi / times[-1]
    assert q[0] == pytest.approx(0.05, rel=0.01)   # q = eps + O(eps^2) for a purely radial n = 2 shape


def test_fit_recovers_damped_sinusoid_with_honest_error():
    rng = np.random.default_rng(3)
    times = np.linspace(0, 0.08, 400)
    omega, gamma = 236.0, 4.0
    estimates = []
    for _ in range(20):
        y = 0.07 * np.exp(-gamma * times) * np.cos(omega * times + 0.3) + 1e-3 + rng.normal(0, 2e-3, times.size)
        fit = fit_frequency(times, y)
        estimates.append((fit.omega, fit.omega_error))
    values, errors = np.array(estimates).T
    # 20 noisy realisations: the spread matches the reported covariance error within a factor 2 (chi-square
    # with 19 dof), and the mean is unbiased within 3 standard errors
    assert 0.5 < np.std(values) / np.mean(errors) < 2.0
    assert abs(np.mean(values) - omega) < 3 * np.mean(errors) / math.sqrt(20)


def test_fit_needs_half_a_period():
    times = np.linspace(0, 1e-3, 50)
    with pytest.raises(InputError, match="period"):
        fit_frequency(times, np.cos(236.0 * times))


# ---------------------------------------------------------------------------------------------- dynamics
@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """N = 8, NdFeB contact with the offset, eps = 0.02, two periods: about 6000 steps."""
    out = tmp_path_factory.mktemp("ring8")
    scene = RingScene(8, amplitude=0.02)
    summary = run_ring(scene, out, periods=2.0, dt=0.4 * scene.contact_time, progress=False)
    return out, summary


def test_short_run_matches_normal_modes(short_run):
    _, summary = short_run
    results, theory = summary["results"], summary["theory"]
    modes = ring_normal_modes(8).Omega_N2          # independent prediction: linear modes of the discrete ring
    assert theory["Omega_N2_modes"] == pytest.approx(modes, rel=1e-12)
    assert results["Omega_N2"] == pytest.approx(modes, rel=MODES_TOLERANCE)
    # the FFT peak of a 2-period record agrees within a tenth of its bin (leakage of the negative frequency)
    assert abs(results["Omega_N2_fft"] / results["Omega_N2"] - 1) < 0.1 * results["fft_resolution_relative"]
    # the mode-shaped pinch excites one mode: a single damped cosine leaves < 1 % of the amplitude unexplained
    assert results["fit_residual_rms"] < 1e-2 * results["quadrupole_amplitude"]
    # the second descriptor (n = 2 radial Fourier amplitude) sees the same frequency (same signal, 1e-4)
    assert results["Omega_N2_fourier_descriptor"] == pytest.approx(results["Omega_N2"], rel=1e-4)
    # the symplectic integrator conserves energy (measured 1e-9 at this step; 1e-6 is the engine's dt^2 bound)
    assert results["relative_energy_drift"] < 1e-6
    # SI and natural units agree: Omega = sqrt(mu0 rho) a omega / B
    unit = RingScene(8).frequency_unit
    assert results["Omega"] == pytest.approx(results["omega_rad_s"] / unit, rel=1e-12)
    assert results["Omega_N2"] == pytest.approx(results["Omega"] * 64, rel=1e-12)


def test_analyze_recomputes_the_written_summary(short_run):
    out, summary = short_run
    written = json.loads((out / "summary.json").read_text())
    assert written == json.loads(json.dumps(analyze(out), default=float))
    assert set(written["timing"]) >= {"wall_seconds", "steps", "steps_per_second"}
    assert written["theory"]["Omega_N2_continuum"] == pytest.approx(8.944, abs=5e-4)


def test_soft_contact_with_offset_keeps_the_frequency():
    # a contact 1000x softer than NdFeB, shifted so the loaded spacing is 2a, still meets the modes' band
    scene = RingScene(8, amplitude=0.02, contact_stiffness=1e-3 * hertz_stiffness(3e-3))
    import tempfile
    with tempfile.TemporaryDirectory() as out:
        summary = run_ring(scene, out, periods=2.0, dt=0.4 * scene.contact_time, progress=False)
    assert summary["results"]["Omega_N2"] == pytest.approx(ring_normal_modes(8).Omega_N2, rel=MODES_TOLERANCE)


def test_cli_run_and_analyze_round_trip(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli.main(["run", "ring", "--n", "6", "--periods", "1", "--amplitude", "0.05", "--dt", "4e-6",
                     "--no-progress", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "Omega N^2" in printed and "normal modes" in printed
    written = json.loads((out / "summary.json").read_text())
    for key in ("omega_rad_s", "Omega", "Omega_N2"):
        assert math.isfinite(written["results"][key])
    assert {"Omega_N2_continuum", "Omega_N2_modes"} <= set(written["theory"])
    assert (out / "frequency.png").stat().st_size > 0 and (out / "ring.gif").stat().st_size > 0
    assert cli.main(["analyze", str(out)]) == 0
    analyzed = json.loads(capsys.readouterr().out)
    # analyze adds how the run ended (issue 12); the rest is the run's own summary, recomputed from the file alone
    assert analyzed.pop("status")["complete"] is True
    assert analyzed == written
    rewritten = json.loads((out / "summary.json").read_text())     # analyze writes summary.json again
    # a second run into the same directory is refused and leaves the first intact
    assert cli.main(["run", "ring", "--n", "6", "--no-progress", "--out", str(out)]) == 2
    assert json.loads((out / "summary.json").read_text()) == rewritten


@pytest.mark.parametrize("argv, parameter", [
    (["--n", "3"], "--n"), (["--n", "0"], "--n"), (["--radius", "-0.003"], "--radius"),
    (["--density", "-7500"], "--density"), (["--platform", "Foo"], "--platform"),
    (["--amplitude", "0.8"], "--amplitude"), (["--dt", "0"], "--dt"),
])
def test_cli_rejects_bad_input(tmp_path, capsys, argv, parameter):
    out = tmp_path / "bad"
    try:   # argparse exits on a malformed option; the scene/engine checks return 2 via InputError
        status = cli.main(["run", "ring", *argv, "--no-progress", "--out", str(out)])
    except SystemExit as error:
        status = error.code
    assert status == 2
    assert parameter in capsys.readouterr().err
    assert not out.exists()


def test_cli_unavailable_platform_leaves_nothing(tmp_path, capsys):
    import openmm
    available = {openmm.Platform.getPlatform(i).getName() for i in range(openmm.Platform.getNumPlatforms())}
    missing = next((p for p in ("CUDA", "OpenCL") if p not in available), None)
    if missing is None:
        pytest.skip("every platform is available here")
    out = tmp_path / "bad"
    assert cli.main(["run", "ring", "--platform", missing, "--no-progress", "--out", str(out)]) == 2
    assert "platform" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.parametrize("n", [8, 12, 20, 40])
def test_full_comparison_with_normal_modes(tmp_path, n):
    """NdFeB contacts with the offset, eps = 0.02, three periods (N = 40: ~190k steps, a few minutes)."""
    scene = RingScene(n, amplitude=0.02)
    summary = run_ring(scene, tmp_path, periods=3.0, dt=0.4 * scene.contact_time, progress=False)
    modes = ring_normal_modes(n).Omega_N2
    assert summary["results"]["Omega_N2"] == pytest.approx(modes, rel=MODES_TOLERANCE)
    # finite rings are slower than the paper's formula, and the gap closes as N grows (modes: -15 % at N = 8,
    # -0.7 % at N = 40)
    assert summary["results"]["Omega_N2"] < OMEGA_N2_CONTINUUM


def test_speed_accuracy_points_cost_and_error():
    from omm_magnets.analysis.speed_accuracy import settings_points
    runs = {"a": {"n": 12, "amplitude": 0.02, "steps": 1200, "periods": 3.0, "relative_difference_modes": -2e-4,
                  "stiffness_factor": 1e-3, "dt_fraction": 0.4, "offset": "auto"},
            "b": {"n": 20, "amplitude": 0.02, "steps": 10, "periods": 1.0, "relative_difference_modes": 0.1,
                  "stiffness_factor": 1.0, "dt_fraction": 0.4, "offset": "none"}}
    # only the N = 12 run is kept; its cost is steps per period and its error the magnitude
    assert settings_points(runs) == [(400.0, 2e-4, "k x 0.001, dt 0.4 t_c", "auto")]


def test_plain_soft_contact_starts_compressed_and_matches_hertz_modes():
    # Without the offset a 1000x softer contact shortens the ring by 2.2 %; starting at the loaded spacing (the
    # assembly accepts that overlap) the simulation must follow the Hertz-contact normal modes, not the rigid ones.
    scene = RingScene(8, amplitude=0.02, contact_stiffness=1e-3 * hertz_stiffness(3e-3), contact_offset="none")
    assert scene.loaded_spacing == pytest.approx(
        hertz_equilibrium_spacing(8, scene.contact_stiffness_natural), rel=1e-12)   # two independent solves
    import tempfile
    with tempfile.TemporaryDirectory() as out:
        summary = run_ring(scene, out, periods=2.0, dt=0.4 * scene.contact_time, progress=False)
    hertz_modes = summary["theory"]["Omega_N2_modes_hertz_no_offset"]
    # 1e-3: the finite amplitude lowers the frequency by 0.24 eps^2 ~ 1e-4; an uncompressed start was 0.3 % off
    assert summary["results"]["Omega_N2"] == pytest.approx(hertz_modes, rel=1e-3)
    assert hertz_modes / ring_normal_modes(8).Omega_N2 - 1 > 0.04                       # the softening is real
