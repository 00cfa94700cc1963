r"""A tracked ring (a video's sphere centres) reduced to its n = 2 frequency, its amplitude and then ``B``.

The file is CSV with a header row, ``#`` comments allowed, one row per sphere per frame:

``frame,x,y`` (frame numbers, with a frame rate) or ``time,x,y`` (seconds); an extra ``sphere`` (or ``id``)
column is allowed and not needed. ``x, y`` are in any length unit (pixels, mm, m) with ``scale`` metres per
unit. Every frame must hold the ring's N centres; frames with another count (a sphere lost by the tracker) are
dropped and counted.

The oscillation is fitted exactly as ``run ring`` fits its own trajectory
(:func:`omm_magnets.analysis.ring_frequency.fit_frequency` of the signed quadrupole, which needs no sphere
identities): ``q(t) = A e^{-gamma t} cos(omega t + phi) + c``. A viscously damped mode oscillates at
``sqrt(omega_0^2 - gamma^2)``, so the natural frequency is ``omega_0 = sqrt(omega^2 + gamma^2)``. The pinch
amplitude over the record is the ``eps`` whose pinched ring (``run ring``'s pinch) has the quadrupole ``A_rms``
(:func:`pinch_of_quadrupole`; ``A_rms^2`` the mean of ``(A e^{-gamma t})^2``; to first order ``A_rms / kappa(N)``,
:func:`omm_magnets.theory.assay.quadrupole_per_amplitude`); both go to
:func:`omm_magnets.theory.assay.ring_remanence`.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from scipy.optimize import brentq

from omm_magnets.analysis.ring_frequency import FrequencyFit, _damped_cosine, fit_frequency, quadrupole
from omm_magnets.errors import InputError
from omm_magnets.systems.ring import RingScene
from omm_magnets.theory.assay import MAX_AMPLITUDE, RingAssay, quadrupole_per_amplitude, ring_remanence
from omm_magnets.units import DEFAULT_DENSITY

#: Tracked nearest-neighbour spacing over the touching spheres' 2a that is accepted as consistent with
#: ``--radius`` and ``--scale``: a wrong scale (pixels read as metres) is off by orders of magnitude, a tracker's
#: centroid bias by a few per cent.
SPACING_TOLERANCE = 0.2
#: At least this share of the frames must hold every sphere.
MIN_COMPLETE_FRAMES = 0.5


@dataclass
class TrackedRing:
    """Frames of a tracked ring: ``time`` (frames,) s, ``positions`` (frames, n, 2) m, ``dropped`` frames."""

    time: np.ndarray
    positions: np.ndarray
    dropped: int


def read_track(path, n: int, frame_rate: float | None = None, scale: float = 1.0, option: str = "--track"
               ) -> TrackedRing:
    """Read a tracked ring's CSV (module docstring); every problem is an :class:`InputError` naming ``option``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{option} must be a readable CSV file of tracked centres, got {str(path)!r} (no such file)")
    try:
        with path.open(newline="") as stream:
            lines = [line for line in stream if line.strip() and not line.lstrip().startswith("#")]
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"{option} must be a readable CSV text file, got {str(path)!r} ({error})") from None
    if not lines:
        raise InputError(f"{option}: {path} holds no rows (expected a header 'frame,x,y' or 'time,x,y')")
    reader = csv.reader(lines)
    header = [name.strip().lower() for name in next(reader)]
    clock = "time" if "time" in header else "frame" if "frame" in header else None
    if clock is None or "x" not in header or "y" not in header:
        raise InputError(f"{option}: {path}'s header must name the columns 'frame' or 'time', 'x' and 'y' "
                         f"(and optionally 'sphere'), got {','.join(header)!r}")
    if clock == "frame" and frame_rate is None:
        raise InputError(f"--frame-rate is required for {path}: its rows are numbered by 'frame' (give the "
                         f"camera's frames per second, > 0)")
    if clock == "time" and frame_rate is not None:
        raise InputError(f"--frame-rate must not be given for {path}: its rows carry their 'time' (s)")
    columns = [header.index(name) for name in (clock, "x", "y")]
    rows = []
    for number, row in enumerate(reader, start=2):
        try:
            values = [float(row[k]) for k in columns]
        except (IndexError, ValueError):
            raise InputError(f"{option}: {path}, data row {number}: expected numbers in columns {clock}, x, y, got "
                             f"{','.join(row)!r}") from None
        if not all(math.isfinite(v) for v in values):
            raise InputError(f"{option}: {path}, data row {number}: values must be finite, got {','.join(row)!r}")
        rows.append(values)
    data = np.array(rows, dtype=float).reshape(-1, 3)
    stamps, inverse = np.unique(data[:, 0], return_inverse=True)
    counts = np.bincount(inverse, minlength=len(stamps))
    complete = np.flatnonzero(counts == n)
    if len(complete) < max(8, MIN_COMPLETE_FRAMES * len(stamps)):
        raise InputError(f"{option}: {path} has {len(complete)} of {len(stamps)} frames with all --n {n} centres "
                         f"(counts per frame: {sorted(set(counts.tolist()))}); at least 8 and half of them are "
                         f"needed: check --n")
    order = np.argsort(inverse, kind="stable")
    starts = np.concatenate([[0], np.cumsum(counts)])
    positions = np.stack([data[order[starts[k]:starts[k + 1]], 1:] for k in complete]) * scale
    time = stamps[complete] / frame_rate if clock == "frame" else stamps[complete]
    return TrackedRing(time, positions, int(len(stamps) - len(complete)))


def pinch_quadrupole(n: int, amplitude: float) -> float:
    """``|q|`` of the ring of ``n`` pinched by ``amplitude`` (eps) as ``run ring`` pinches it (the scene's n = 2
    mode shape projected onto touching contacts): ``kappa eps (1 - 0.98 eps^2 + ...)`` for N >= 8."""
    positions, _ = RingScene(n, amplitude=amplitude).natural_configuration()
    return float(abs(quadrupole(positions[None])[0]))


def pinch_of_quadrupole(n: int, q_amplitude: float) -> float:
    """The pinch ``eps`` whose ring has quadrupole ``q_amplitude`` (:func:`pinch_quadrupole` inverted; above
    :data:`~omm_magnets.theory.assay.MAX_AMPLITUDE` the first-order ``q / kappa`` is returned, to be refused)."""
    linear = q_amplitude / quadrupole_per_amplitude(n)
    if not 0.0 < linear < MAX_AMPLITUDE:
        return linear
    return float(brentq(lambda eps: pinch_quadrupole(n, eps) - q_amplitude, 0.5 * linear,
                        min(1.5 * linear, 0.5), xtol=1e-6))


def neighbour_spacing(positions) -> float:
    """Median nearest-neighbour distance of one frame's centres (n, 2), in their units."""
    d = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return float(np.median(d.min(axis=1)))


@dataclass
class TrackAssay:
    """A tracked ring reduced to ``B``: the read frames, the fit and the :class:`RingAssay`."""

    track: TrackedRing
    fit: FrequencyFit
    natural_omega: float
    amplitude: float
    spacing_over_2a: float
    assay: RingAssay

    def as_dict(self) -> dict:
        return {"frames": int(len(self.track.time)), "dropped_frames": self.track.dropped,
                "duration_s": float(self.track.time[-1] - self.track.time[0]), "fit": self.fit.as_dict(),
                "natural_omega_rad_s": self.natural_omega, "amplitude_eps": self.amplitude,
                "spacing_over_2a": self.spacing_over_2a, **self.assay.as_dict()}


def assay_track(path, n: int, radius: float, frame_rate: float | None = None, scale: float = 1.0,
                density: float = DEFAULT_DENSITY) -> TrackAssay:
    """``B`` from the tracked ring in ``path`` (CSV, module docstring): ``n`` spheres of ``radius`` (m),
    ``frame_rate`` (1/s, for 'frame' rows), ``scale`` (m per file unit), ``density`` (kg/m^3)."""
    track = read_track(path, n, frame_rate, scale)
    spacing = neighbour_spacing(track.positions[0]) / (2.0 * radius)
    if abs(spacing - 1.0) > SPACING_TOLERANCE:
        raise InputError(f"--scale: the tracked neighbours are {spacing * 2 * radius:.3g} m apart with --scale "
                         f"{scale:g} m per unit, but touching spheres of --radius {radius:g} m are {2 * radius:.3g} m "
                         f"apart: give --scale in metres per pixel (or per file unit), within "
                         f"{100 * SPACING_TOLERANCE:.0f} %")
    try:
        fit = fit_frequency(track.time, quadrupole(track.positions))
    except InputError as error:                  # its advice is run ring's (--periods); a video is filmed longer
        raise InputError(f"--track: {path}: {str(error).split(' (run longer')[0]}; film more of the "
                         f"oscillation") from None
    if not math.isfinite(fit.omega_error):
        raise InputError(f"--track: the oscillation in {path} could not be fitted (no error estimate): is it a "
                         f"ring oscillating in its prolate-oblate mode?")
    gamma = max(fit.decay_rate, 0.0)
    natural = math.sqrt(fit.omega**2 + gamma**2)
    t = track.time - track.time[0]
    amplitude_rms = fit.amplitude * math.sqrt(float(np.mean(np.exp(-2.0 * gamma * t))))
    eps = pinch_of_quadrupole(n, amplitude_rms)
    if eps > MAX_AMPLITUDE:
        raise InputError(f"--track: the ring in {path} is pinched by eps = {eps:.3g}; the finite-amplitude shift is "
                         f"known for eps in [0, {MAX_AMPLITUDE:g}]: pinch it less")
    assay = ring_remanence(n, radius, natural / (2 * math.pi), fit.omega_error / (2 * math.pi), eps, density)
    return TrackAssay(track, fit, natural, eps, spacing, assay)


def camera_frames(time, positions, frame_rate: float):
    """What a camera at ``frame_rate`` (1/s) records of a trajectory: frame numbers and the centres at
    ``k / frame_rate`` (linear interpolation between the trajectory's frames; ``positions`` (frames, n, d))."""
    time = np.asarray(time, float) - float(time[0])
    frames = np.arange(int(math.floor(time[-1] * frame_rate)) + 1)
    flat = np.asarray(positions, float).reshape(len(time), -1)
    sampled = np.stack([np.interp(frames / frame_rate, time, column) for column in flat.T], axis=1)
    return frames, sampled.reshape(len(frames), *np.shape(positions)[1:])


def write_track_csv(path, frames, positions) -> Path:
    """Write tracked centres (frames, n, 2) as ``frame,sphere,x,y`` rows (the format :func:`read_track` reads)."""
    path = Path(path)
    with path.open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["frame", "sphere", "x", "y"])
        for frame, centres in zip(frames, positions):
            for sphere, (x, y) in enumerate(centres):
                writer.writerow([int(frame), sphere, f"{x:.6g}", f"{y:.6g}"])
    return path


def track_figure(result: TrackAssay, out_png, title: str = "") -> None:
    """The tracked shapes at the extremes, the quadrupole with its fit and residual, and ``B`` (PNG)."""
    track, fit, assay = result.track, result.fit, result.assay
    t = track.time - track.time[0]
    q = quadrupole(track.positions)
    fig = Figure(figsize=(9.0, 4.2), dpi=110)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 2, width_ratios=(1, 2), height_ratios=(3, 1))
    shapes, top, bottom = fig.add_subplot(grid[:, 0]), fig.add_subplot(grid[0, 1]), fig.add_subplot(grid[1, 1])
    for k, label in ((int(np.argmax(q)), "prolate"), (int(np.argmin(q)), "oblate")):
        xy = (track.positions[k] - track.positions[k].mean(axis=0)) * 1e3
        shapes.plot(*np.vstack([xy, xy[:1]]).T, "o-", ms=4, lw=0.8, label=f"{label}, t = {1e3 * t[k]:.0f} ms")
    shapes.set_aspect("equal")
    shapes.set_xlabel("x (mm)")
    shapes.set_ylabel("y (mm)")
    shapes.legend(fontsize=7, loc="center")                 # inside the ring, clear of its spheres
    shapes.set_title("tracked centres", fontsize=9)
    model = _damped_cosine(t, fit.amplitude, fit.omega, fit.phase, fit.decay_rate, fit.offset)
    top.plot(t * 1e3, q, ".", ms=3, label="tracked quadrupole")
    top.plot(t * 1e3, model, "-", lw=1, label=f"fit: f = {fit.omega / (2 * math.pi):.4f} "
                                              f"+- {fit.omega_error / (2 * math.pi):.1g} Hz")
    top.set_ylabel("signed quadrupole")
    top.legend(fontsize=7, loc="upper right")
    top.set_title(f"B = {assay.remanence:.4f} +- {assay.remanence_error:.4f} T (exact n = 2 mode, eps = "
                  f"{result.amplitude:.3f})\nthe paper's continuum formula: {assay.remanence_continuum:.4f} T",
                  fontsize=9)
    bottom.plot(t * 1e3, q - model, ".", ms=2, color="0.4")
    bottom.set_xlabel("time (ms)")
    bottom.set_ylabel("residual")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out_png)
