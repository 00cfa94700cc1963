r"""The ring assay's finite-amplitude shift measured over N, and the worked example of docs/assay.md.

``python -m omm_magnets.analysis.assay_study --out DIR [--only amplitude,example]``

* ``amplitude``: for each N of :data:`STUDY_N` the ring is pinched by each eps of :data:`STUDY_EPS` and run for
  three periods (contact 1e-3 x NdFeB with the offset, ``dt = 0.4 sqrt(m/k_lin)``: the settings of figure 6, which
  stay within 0.05 % of the rigid-contact modes at small amplitude; docs/ring_dynamics.md). Per N the relative
  difference from the normal modes is fitted with ``r0 + c eps^2 + d eps^4``: ``r0`` is the contact's small
  residual, ``c`` and ``d`` are the finite-amplitude shift that :mod:`omm_magnets.theory.assay` tabulates
  (:data:`~omm_magnets.theory.assay.AMPLITUDE_SHIFT`). Prints the table and draws ``DIR/assay_amplitude.png``.
  Points are cached in ``DIR/assay_amplitude.json`` (figure 6's cache format).
* ``example``: the worked example: a ring of 12 spheres (a = 2.5 mm, B = 1.195 T, NdFeB contacts, eps = 0.1)
  simulated for 10 periods and filmed as a phone's slow motion would (centres every 1/960 s in pixels of 0.1 mm with
  0.3 px of noise), written as ``DIR/ring_track.csv``, then assayed like any user's file: ``DIR/assay_ring.png``.
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from omm_magnets.analysis import figure6
from omm_magnets.analysis.ring_track import assay_track, camera_frames, track_figure, write_track_csv
from omm_magnets.runs.ring import run_ring
from omm_magnets.systems.ring import RingScene
from omm_magnets.trajectory import load_trajectory
from omm_magnets.units import hertz_stiffness

#: Every N up to 20 (the shift changes abruptly between 8 and 9: for N <= 8 the mode's second harmonic n = 4
#: reaches the ring's highest harmonic N/2), then a grid that is interpolated in 1/N^2.
STUDY_N = (*range(6, 21), 24, 30, 40, 50, 60, 80)
#: Pinches up to 0.2: beyond it the single-mode fit fails at some N (N = 40, eps = 0.3: -0.22 % where 0.2 gives
#: -0.57 %, energy shared with another mode).
STUDY_EPS = (0.02, 0.05, 0.1, 0.15, 0.2)
#: The same pinches with real NdFeB contacts at a few N: how much the soft contact changes the shift.
CONTACT_CHECK_N = (8, 12, 20)
CONTACT_CHECK_EPS = (0.02, 0.1, 0.2)
#: The settings of figure 6's sweep (docs/ring_dynamics.md): soft contact with offset, 3 periods.
STUDY_SETTINGS = {"stiffness_factor": 1e-3, "offset": "auto", "periods": 3.0, "dt_fraction": 0.4}


def amplitude_specs() -> list:
    return [figure6.point(n, 2.5e-3, 1.195, amplitude=eps, study="assay-amplitude", **STUDY_SETTINGS)
            for n in STUDY_N for eps in STUDY_EPS]


def contact_specs() -> list:
    settings = dict(STUDY_SETTINGS, stiffness_factor=1.0)
    return [figure6.point(n, 2.5e-3, 1.195, amplitude=eps, study="assay-contact", **settings)
            for n in CONTACT_CHECK_N for eps in CONTACT_CHECK_EPS]


def contact_dependence(soft: dict, points) -> dict:
    """Per N of the check: the NdFeB ring's shift at each eps over the soft one's (both less their r0)."""
    out = {}
    for n in sorted({p["n"] for p in points}):
        sel = sorted((p for p in points if p["n"] == n), key=lambda p: p["amplitude"])
        base = sel[0]["relative_difference_modes"]                # eps = 0.02: the contact's own residual
        f = soft[n]
        out[n] = {f"{p['amplitude']:g}": (p["relative_difference_modes"] - base)
                  / (f["c"] * (p["amplitude"]**2 - sel[0]["amplitude"]**2)
                     + f["d"] * (p["amplitude"]**4 - sel[0]["amplitude"]**4)) - 1.0 for p in sel[1:]}
    return out


def fit_shift(points) -> dict:
    """Per N: ``r0, c, d`` of ``relative difference = r0 + c eps^2 + d eps^4`` (least squares, exact for 3 of 4)."""
    out = {}
    for n in sorted({p["n"] for p in points}):
        sel = sorted((p for p in points if p["n"] == n), key=lambda p: p["amplitude"])
        eps = np.array([p["amplitude"] for p in sel])
        rel = np.array([p["relative_difference_modes"] for p in sel])
        design = np.column_stack([np.ones_like(eps), eps**2, eps**4])
        coefficients, *_ = np.linalg.lstsq(design, rel, rcond=None)
        residual = rel - design @ coefficients
        out[n] = {"r0": float(coefficients[0]), "c": float(coefficients[1]), "d": float(coefficients[2]),
                  "residual_rms": float(np.sqrt(np.mean(residual**2))), "eps": eps.tolist(), "rel": rel.tolist()}
    return out


def plot_amplitude(fits: dict, path: Path, shown=(6, 8, 9, 12, 20, 80)) -> None:
    """Left: the shift against eps for a few N (points simulated, lines the fits); right: c(N), every row of the
    table."""
    fig = Figure(figsize=(9.0, 3.8), dpi=110)
    FigureCanvasAgg(fig)
    left, right = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    grid = np.linspace(0, max(STUDY_EPS), 41)
    for n in [k for k in shown if k in fits]:
        f = fits[n]
        eps, rel = np.array(f["eps"]), np.array(f["rel"])
        line, = left.plot(eps, 100 * (rel - f["r0"]), "o", ms=4, label=f"N = {n}")
        left.plot(grid, 100 * (f["c"] * grid**2 + f["d"] * grid**4), "-", lw=0.8, color=line.get_color())
    left.set_xlabel(r"pinch amplitude $\varepsilon$ (relative n = 2 radial amplitude)")
    left.set_ylabel(r"$\Omega(\varepsilon)/\Omega_{modes} - 1 - r_0$  (%)")
    left.set_title(r"simulated (points), fit $c\,\varepsilon^2 + d\,\varepsilon^4$ (lines)", fontsize=9)
    left.legend(fontsize=7, loc="lower left")
    ns = np.array(sorted(fits))
    right.plot(ns, [fits[n]["c"] for n in ns], "o-", ms=3)
    right.set_ylabel(r"$c$: the shift is $c\,\varepsilon^2 + d\,\varepsilon^4$")
    right.set_xscale("log")
    right.set_xticks([6, 8, 10, 20, 40, 80], labels=["6", "8", "10", "20", "40", "80"])
    right.xaxis.set_minor_formatter(NullFormatter())
    right.set_xlabel("N (spheres in the ring)")
    right.set_title("every N to 20, then 24 .. 80 (interpolated in 1/N^2)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)


def example(out: Path, n: int = 12, radius: float = 2.5e-3, remanence: float = 1.195, amplitude: float = 0.1,
            frame_rate: float = 960.0, periods: float = 10.0, pixel: float = 1e-4, noise_px: float = 0.3,
            seed: int = 7) -> dict:
    """The worked example of docs/assay.md: a ring with NdFeB contacts simulated, filmed at ``frame_rate`` (a
    phone's slow motion) in pixels of ``pixel`` m with ``noise_px`` of tracking noise, written, assayed, drawn."""
    scene = RingScene(n, radius, remanence, amplitude=amplitude)
    directory = Path(tempfile.mkdtemp(prefix="assay_example_"))
    try:
        run_ring(scene, directory, periods=periods, dt=0.4 * scene.contact_time, progress=False, overwrite=True,
                 threads=1, report_interval=5)
        trajectory = load_trajectory(directory / "trajectory.h5")
    finally:
        shutil.rmtree(directory, ignore_errors=True)
    frames, positions = camera_frames(trajectory.time, trajectory.positions[..., :2], frame_rate)
    rng = np.random.default_rng(seed)
    pixels = positions / pixel + rng.normal(0.0, noise_px, positions.shape)
    csv = out / "ring_track.csv"
    write_track_csv(csv, frames, pixels)
    result = assay_track(csv, n, radius, frame_rate=frame_rate, scale=pixel)
    track_figure(result, out / "assay_ring.png",
                 title=f"simulated ring N = {n}, a = {radius * 1e3:g} mm, B = {remanence:g} T, filmed at "
                       f"{frame_rate:g} fps")
    return {"truth_T": remanence, **result.as_dict()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m omm_magnets.analysis.assay_study",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="output directory (figures and the cache)")
    parser.add_argument("--only", default="amplitude,example", help="comma-separated: amplitude, example")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    studies = [s.strip() for s in args.only.split(",") if s.strip()]
    if "amplitude" in studies:
        points = figure6.run_points(amplitude_specs(), None, args.out / "assay_amplitude.json")
        fits = fit_shift(points)
        plot_amplitude(fits, args.out / "assay_amplitude.png")
        print("  N      r0          c          d     residual rms")
        for n, f in fits.items():
            print(f"{n:3d} {f['r0']:+.2e} {f['c']:+.5f} {f['d']:+.4f} {f['residual_rms']:.1e}")
        print("AMPLITUDE_SHIFT = {" + ", ".join(f"{n}: ({f['c']:.4f}, {f['d']:.3f})" for n, f in fits.items()) + "}")
        contact = contact_dependence(fits, figure6.run_points(contact_specs(), None,
                                                              args.out / "assay_amplitude.json"))
        print("NdFeB contact's shift / the soft contact's - 1:", json.dumps(contact))
    if "example" in studies:
        print(json.dumps(example(args.out), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
