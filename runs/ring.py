"""Scene ``ring``: a pinched ring of N touching spheres oscillates; measure its n = 2 frequency (paper fig. 6).

``omm-magnets run ring --n N [--radius M] [--remanence T] [--density KG_M3] [--amplitude EPS] [--periods P]
[--dt S] [--contact-stiffness K] [--platform NAME] --out DIR`` pinches the ring into its prolate-oblate shape,
integrates in-plane rigid-sphere dynamics on the OpenMM engine, writes ``DIR/trajectory.h5`` and
``DIR/summary.json`` and prints the measured ``Omega N^2`` next to the normal-mode prediction and the paper's 8.944.
``omm-magnets analyze DIR`` recomputes the summary from ``trajectory.h5`` alone.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from omm_magnets.analysis.animation import animate_trajectory
from omm_magnets.analysis.ring_frequency import aspect_ratio, frequency_figure, quadrupole, ring_frequency
from omm_magnets.arguments import (add_engine_arguments, add_output_arguments, add_perturbation_arguments,
                                   add_sphere_arguments, bounded, perturb_start, perturbation_of, resolve_time_step)
from omm_magnets.engine import EngineOptions, create_simulation
from omm_magnets.errors import InputError
from omm_magnets.checkpoint import run_options_of
from omm_magnets.simulation import integrate, prepare_output_directory, write_json
from omm_magnets.runs import load_run
from omm_magnets.systems.ring import RingScene
from omm_magnets.theory.assay import AMPLITUDE_SHIFT, amplitude_shift, shift_coefficients
from omm_magnets.theory.constants import OMEGA_N2_CONTINUUM
from omm_magnets.trajectory import load_trajectory
from omm_magnets.units import SphereUnits
from omm_magnets.validation import (RING_MODES_BYTES_PER_N2, damping_rate, job_estimate,
                                   report_interval as check_report_interval, ring_modes_seconds, ring_sphere_count,
                                   work)

SCENE = "ring"
#: The finite pinch lowers the frequency by ``c eps^2 + d eps^4`` relative to the normal modes, with (c, d) measured
#: at each N (``theory.assay.AMPLITUDE_SHIFT``: c = -0.60 at N = 8, -0.28 at 12, -0.21 at 20); the single -0.24 eps^2
#: of docs/ring_dynamics.md's "Pinch amplitude" is N = 12's fit, 2.5x too small at N = 8.
#: What else separates the simulated frequency from the modes at small amplitude (contact compliance and the fit;
#: docs/ring_dynamics.md: within 0.02 % at eps = 0.02 for every contact stiffness measured).
RESIDUAL_TOLERANCE = 2e-4
DEFAULTS = {"n": 12, "periods": 3.0, "dt": 5e-6, "frames_per_period": 100}


def add_arguments(parser) -> None:
    parser.add_argument("--n", type=bounded(int, 4, low_inclusive=True), default=DEFAULTS["n"],
                        help=f"number of spheres (>= 4; default {DEFAULTS['n']})")
    add_sphere_arguments(parser, radius=3e-3)
    parser.add_argument("--amplitude", type=bounded(float, 0, 0.5), default=0.05,
                        help="pinch amplitude eps: relative n = 2 radial amplitude, in (0, 0.5] (default 0.05)")
    # >= 1, not 0.5: the fit needs half a period of the measured frequency, which the finite pinch puts up to 6 %
    # below the normal modes' prediction that sets the run length (at eps = 0.5), so 0.5 predicted periods fail
    parser.add_argument("--periods", type=bounded(float, 1, 1000, low_inclusive=True),
                        default=DEFAULTS["periods"], help="run length in predicted periods, in [1, 1000] (default 3)")
    parser.add_argument("--damping", type=bounded(float, 0, low_inclusive=True), default=0.0,
                        help="global viscous damping rate, 1/s (default 0)")
    parser.add_argument("--contact-offset", choices=("auto", "none"), default="auto",
                        help="'auto' shifts the Hertz law by the static overlap so the loaded spacing is exactly 2a "
                             "(default); 'none' is the plain Hertz contact")
    parser.add_argument("--shape", choices=("mode", "inextensible"), default="mode",
                        help="initial pinch: the n = 2 normal mode (default) or the inextensible continuum shape")
    add_perturbation_arguments(parser)
    add_engine_arguments(parser)
    add_output_arguments(parser, pictures="DIR/frequency.png and the animation DIR/ring.gif")


def analyze(directory) -> dict:
    """Rebuild the run's summary from ``directory/trajectory.h5`` alone."""
    trajectory, scene, timing = load_run(directory)
    parameters = trajectory.parameters
    predicted = scene.theory()
    n, unit = scene.n, scene.frequency_unit
    fit = ring_frequency(trajectory, "quadrupole", omega_guess=predicted["omega_modes_rad_s"])
    fourier = ring_frequency(trajectory, "fourier", omega_guess=predicted["omega_modes_rad_s"])
    total = trajectory.energies.get("total")
    drift = float(np.max(np.abs(total - total[0])) / abs(total[0])) if total is not None else None
    omega_n2 = fit.omega / unit * n**2
    results = {
        "omega_rad_s": fit.omega,
        "omega_error_rad_s": fit.omega_error,
        "frequency_hz": fit.omega / (2 * math.pi),
        "period_s": 2 * math.pi / fit.omega,
        "Omega": fit.omega / unit,
        "Omega_error": fit.omega_error / unit,
        "Omega_N2": omega_n2,
        "Omega_N2_error": fit.omega_error / unit * n**2,
        "Omega_N2_fourier_descriptor": fourier.omega / unit * n**2,
        "Omega_N2_fft": fit.omega_fft / unit * n**2,
        "fft_relative_difference": fit.fft_relative_difference,
        "fft_resolution_relative": fit.fft_resolution / fit.omega,
        "relative_difference_modes": omega_n2 / predicted["Omega_N2_modes"] - 1.0,
        "relative_difference_continuum": omega_n2 / predicted["Omega_N2_continuum"] - 1.0,
        "quadrupole_amplitude": fit.amplitude,
        "decay_rate_per_s": fit.decay_rate,
        "fit_residual_rms": fit.residual_rms,
        "periods_observed": fit.periods_observed,
        "max_aspect_ratio": float(np.max(aspect_ratio(trajectory.positions))),
        "initial_quadrupole": float(quadrupole(trajectory.positions)[0]),
        "relative_energy_drift": drift,
        "descriptor": "signed quadrupole of the second-moment tensor along the pinch axis (oscillates at omega)",
        "fit": "A exp(-gamma t) cos(omega t + phi) + c, scipy curve_fit; error = sqrt(cov) (residual-scaled)",
    }
    return {
        "scene": SCENE,
        "parameters": parameters,
        "frames": trajectory.n_frames,
        "duration_s": float(trajectory.time[-1] - trajectory.time[0]),
        "results": results,
        "theory": predicted,
        "timing": timing,
    }


def run_ring(scene, out, periods=DEFAULTS["periods"], dt=DEFAULTS["dt"], platform="auto", precision=None,
             report_interval=None, progress=True, overwrite=False, threads=None, dipole_engine="auto",
             pictures=False, integrator="auto", precision_policy=True, run_options=None, perturbation=None) -> dict:
    """Integrate ``scene`` for ``periods`` predicted periods into ``out/trajectory.h5``; return the summary.

    ``perturbation`` (:func:`omm_magnets.arguments.perturbation_of`; none by default) adds random in-plane velocities
    and displacements to the pinched start, recorded in the run's parameters. The simulation is built before
    ``out`` is touched, so bad input leaves no file behind.
    """
    period = scene.predicted_period()
    n_steps = max(1, int(math.ceil(periods * period / dt)))
    if report_interval is not None:
        check_report_interval("--report-interval", report_interval, n_steps)
    interval = report_interval or max(1, int(round(period / (DEFAULTS["frames_per_period"] * dt))))
    options = EngineOptions(platform, precision, dipole_engine, threads, integrator, precision_policy)
    perturbation = perturbation or {"speed_m_s": 0.0, "position_jitter_m": 0.0, "start": None, "stream": None}
    start = perturb_start(scene.assembly(), perturbation, plane_normal=(0.0, 0.0, 1.0))   # the ring's plane is xy
    simulation = create_simulation(scene.build(options, metadata={"perturbation": perturbation}, assembly=start),
                                   dt=dt)
    out = prepare_output_directory(out, overwrite, run_options)
    integrate(simulation, n_steps, trajectory=out / "trajectory.h5", report_interval=interval, progress=progress,
              overwrite=overwrite, description=f"ring N={scene.n}", options=run_options,
              metadata={"periods": periods, "report_interval": interval, "n_steps": n_steps})
    summary = analyze(out)
    write_json(out / "summary.json", summary)
    if pictures:
        draw_pictures(out, scene, summary)
    return summary


def draw_pictures(out, scene, summary) -> None:
    """``out/frequency.png`` (descriptor and fit) and ``out/ring.gif`` (the oscillation, top view)."""
    trajectory = load_trajectory(Path(out) / "trajectory.h5")
    fit = ring_frequency(trajectory, "quadrupole", omega_guess=summary["theory"]["omega_modes_rad_s"])
    r = summary["results"]
    frequency_figure(trajectory, fit, Path(out) / "frequency.png",
                     title=f"ring N = {scene.n}: Omega N^2 = {r['Omega_N2']:.5f} "
                           f"(modes {summary['theory']['Omega_N2_modes']:.5f}, paper 8.94403)")
    animate_trajectory(trajectory, Path(out) / "ring.gif", plane="xy", max_frames=120, title="ring")


def expected_shift(n: int, amplitude: float) -> float:
    """The relative frequency shift of an ``n``-sphere ring pinched by ``amplitude`` from its normal modes:
    ``c eps^2 + d eps^4`` with the (c, d) measured at each N (:func:`omm_magnets.theory.assay.amplitude_shift`;
    below the table's smallest N, its first row)."""
    return amplitude_shift(n, amplitude)


def result_lines(summary, scene) -> list:
    """The printed result: each number named, with how close it should be and why.

    The simulation should sit :func:`expected_shift` below the normal modes (finite amplitude), to
    within :data:`RESIDUAL_TOLERANCE`; the paper's 8.944 is the continuum limit (``8.944 (1 - 11.5/N^2)``); the
    FFT peak is a cross-check good only to its frequency resolution ``2 pi / duration``.
    """
    r, t = summary["results"], summary["theory"]
    amplitude = scene.amplitude
    expected = expected_shift(scene.n, amplitude)
    c, d = shift_coefficients(scene.n)
    measured_at = "" if scene.n >= min(AMPLITUDE_SHIFT) else f", N = {min(AMPLITUDE_SHIFT)}'s coefficients: none below"
    return [
        f"Omega N^2 = {r['Omega_N2']:.5f} +- {r['Omega_N2_error']:.5f} (fit of the ring's quadrupole)",
        f"  vs the discrete normal modes {t['Omega_N2_modes']:.5f}: {100 * r['relative_difference_modes']:+.3f} %; "
        f"expected {100 * expected:+.3f} % +- {100 * RESIDUAL_TOLERANCE:.2f} % (the pinch's finite-amplitude shift "
        f"{c:.3g} eps^2 {d:+.3g} eps^4 at N = {scene.n}, eps = {amplitude:g}{measured_at}; theory.assay; "
        f"docs/ring_dynamics.md)",
        f"  vs the paper's continuum 8.944: {100 * r['relative_difference_continuum']:+.2f} % (expected: the modes' "
        f"{100 * (t['Omega_N2_modes'] / t['Omega_N2_continuum'] - 1):+.2f} % at N = {scene.n}"
        f", 8.944 (1 - 11.5/N^2); docs/ring.md)",
        f"  FFT peak {r['Omega_N2_fft']:.4f}: {100 * r['fft_relative_difference']:+.2f} % from the fit, a cross-check "
        f"only: its resolution (one bin, 2 pi / run length) is {100 * r['fft_resolution_relative']:.0f} % of omega",
    ]


def check_arguments(args) -> None:
    """Refuse, before anything is built or written, what the run could not do: more spheres than the memory
    holds, a damping the time step cannot resolve, a run beyond the work limit (estimated from the paper's
    continuum period, which is within 20 % of the modes' for N >= 4; integrate() checks again with the exact
    length), a report interval longer than the run."""
    ring_sphere_count("--n", args.n)
    damping_rate("--damping", args.damping, args.dt)
    period = 2 * math.pi * args.n**2 / OMEGA_N2_CONTINUUM * SphereUnits(args.radius, args.remanence,
                                                                         args.density).time
    n_steps = max(1, int(math.ceil(args.periods * period / args.dt)))
    seconds = work("--periods/--dt", n_steps, args.n, args.dt, getattr(args, "force", False))
    job_estimate("--periods/--dt", f"{n_steps} steps of the ring of N = {args.n}", seconds, 0.0,
                 force=getattr(args, "force", False), validate_only=run_options_of(args).validate_only)
    if args.report_interval is not None and args.report_interval > n_steps:
        check_report_interval("--report-interval", args.report_interval, n_steps)


def check_time_step(scene, dt) -> None:
    """The explicit step is stable for the ring's fastest stretch mode (omega = 2 sqrt(k_lin/m)) only for
    ``dt < sqrt(m / k_lin)`` (:attr:`RingScene.contact_time`): refuse a larger one, naming both options."""
    if dt > scene.contact_time:
        raise InputError(f"--dt must be <= {scene.contact_time:.3g} s for --contact-stiffness "
                         f"{scene.contact_stiffness:.3g} N/m^1.5 (the loaded contact's sqrt(m/k_lin); the explicit "
                         f"step is unstable above it; suggested {scene.suggested_dt():.3g} s), got {dt:g}")


def main(args) -> int:
    ring_sphere_count("--n", args.n)                 # before anything of that size is built
    # the normal modes (the initial shape, --dt auto, the prediction) come first and dominate at large N
    job_estimate("--n", f"the normal modes of the ring of N = {args.n}", ring_modes_seconds(args.n),
                 RING_MODES_BYTES_PER_N2 * float(args.n) ** 2, force=getattr(args, "force", False),
                 validate_only=run_options_of(args).validate_only)
    scene = RingScene(args.n, args.radius, args.remanence, args.density, args.contact_stiffness,
                      args.contact_offset, args.amplitude, args.damping, args.shape)
    resolve_time_step(args, scene)
    check_arguments(args)
    check_time_step(scene, args.dt)
    summary = run_ring(scene, args.out, args.periods, args.dt, args.platform, args.precision, args.report_interval,
                       progress=not args.no_progress, overwrite=args.overwrite, dipole_engine=args.dipole_engine,
                       pictures=not args.no_pictures, integrator=args.integrator, threads=args.threads,
                       run_options=run_options_of(args), perturbation=perturbation_of(args, scene.radius))
    r, timing = summary["results"], summary["timing"]
    print(f"ring of N = {scene.n} (a = {scene.radius * 1e3:g} mm, B = {scene.remanence:g} T, "
          f"rho = {scene.density:g} kg/m^3, eps = {scene.amplitude:g}): "
          f"omega = {r['omega_rad_s']:.6g} +- {r['omega_error_rad_s']:.2g} rad/s ({r['frequency_hz']:.5g} Hz)")
    for line in result_lines(summary, scene):
        print(line)
    print(f"{timing['steps']} steps in {timing['wall_seconds']:.1f} s ({timing['steps_per_second']:.0f} steps/s); "
          f"energy drift {r['relative_energy_drift']:.1e}; wrote {Path(args.out) / 'trajectory.h5'}, "
          f"{Path(args.out) / 'summary.json'}" + ("" if args.no_pictures else ", frequency.png and ring.gif"))
    return 0
