"""Pictures of trajectories: animations (GIF, or MP4 where ffmpeg exists) and snapshot figures.

Spheres are drawn as circles of their true radius projected on a coordinate plane, each with an arrow along its
dipole's in-plane component (length ``arrow_length`` radii for a dipole lying in the plane, shorter for one that
tilts out of it). Axes are in millimetres. Everything renders through matplotlib's Agg canvas, without pyplot, so
it works headless and never changes the caller's backend.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.animation import FFMpegWriter, PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from omm_magnets.errors import InputError
from omm_magnets.trajectory import MagnetTrajectory, MagnetTrajectoryFile

__all__ = ["animate_trajectory", "snapshot_figure", "plane_axes", "frame_title"]

_AXIS = {"x": 0, "y": 1, "z": 2}
_MM = 1e3  # m -> mm for display


def plane_axes(plane: str) -> tuple[int, int]:
    """Indices of the two coordinates spanned by ``plane`` ("xy", "xz", "yz", or reversed, e.g. "zx")."""
    if not (isinstance(plane, str) and len(plane) == 2 and set(plane) <= set(_AXIS) and plane[0] != plane[1]):
        raise InputError(f"plane must be two different letters of x, y, z such as 'xy' or 'xz', got {plane!r}")
    return _AXIS[plane[0]], _AXIS[plane[1]]


def _as_trajectory(traj_or_path, max_frames: int | None = None) -> MagnetTrajectory:
    """The trajectory itself, or read from its path (every k-th frame only, when ``max_frames`` is given)."""
    if isinstance(traj_or_path, MagnetTrajectory):
        return traj_or_path
    if isinstance(traj_or_path, (str, os.PathLike)):
        with MagnetTrajectoryFile(traj_or_path, "r") as trajectory_file:
            stride = max(1, -(-trajectory_file.n_frames // max_frames)) if max_frames else 1
            return trajectory_file.read(stride=stride)
    raise InputError(f"expected a MagnetTrajectory or a trajectory path, got {type(traj_or_path).__name__}")


def _limits(positions_mm: np.ndarray, axes: tuple[int, int], radius_mm: float, margin: float = 1.5):
    """Equal-aspect axis limits enclosing every sphere of every given frame, with ``margin`` radii to spare."""
    i, j = axes
    low = positions_mm[..., [i, j]].reshape(-1, 2).min(axis=0) - margin * radius_mm
    high = positions_mm[..., [i, j]].reshape(-1, 2).max(axis=0) + margin * radius_mm
    centre, half = (low + high) / 2, (high - low).max() / 2
    return (centre[0] - half, centre[0] + half), (centre[1] - half, centre[1] + half)


class _SpheresArtist:
    """Circles of the true radii and dipole arrows of one frame, updatable in place (fast animation)."""

    def __init__(self, ax, trajectory: MagnetTrajectory, axes, frame: int, colour="tab:grey",
                 arrow_colour="tab:red", arrow_length: float = 1.6, alpha: float = 0.6):
        self.ax, self.axes, self.trajectory = ax, axes, trajectory
        n = trajectory.n_spheres
        # spheres of their own radii (a polydisperse run's parameters) drawn at their size, a non-magnetic one
        # without an arrow
        parameters = trajectory.parameters or {}
        self.radii_mm = np.asarray(parameters.get("sphere_radii", [trajectory.radius] * n), float) * _MM
        magnetic = np.asarray(parameters.get("sphere_remanences", [trajectory.remanence] * n), float) > 0
        self.arrow_scale = (arrow_length * self.radii_mm * magnetic)[:, None]
        centres, arrows = self._geometry(frame)
        diameters = 2 * self.radii_mm
        # units="xy": widths in data units, so the circles keep the true radius at any zoom
        self.circles = EllipseCollection(diameters, diameters, np.zeros(n), units="xy", offsets=centres,
                                         offset_transform=ax.transData, facecolors=colour, edgecolors="black",
                                         linewidths=0.5, alpha=alpha)
        ax.add_collection(self.circles)
        self.quiver = ax.quiver(centres[:, 0] - arrows[:, 0] / 2, centres[:, 1] - arrows[:, 1] / 2,
                                arrows[:, 0], arrows[:, 1], angles="xy", scale_units="xy", scale=1,
                                color=arrow_colour, width=0.004, zorder=3)

    def _geometry(self, frame: int):
        i, j = self.axes
        centres = self.trajectory.positions[frame][:, [i, j]] * _MM
        arrows = self.trajectory.directions[frame][:, [i, j]] * self.arrow_scale
        return centres, arrows

    def remove(self) -> None:
        self.circles.remove()
        self.quiver.remove()

    def update(self, frame: int) -> None:
        centres, arrows = self._geometry(frame)
        self.circles.set_offsets(centres)
        self.quiver.set_offsets(centres - arrows / 2)
        self.quiver.set_UVC(arrows[:, 0], arrows[:, 1])


def _frame_indices(trajectory: MagnetTrajectory, max_frames: int) -> np.ndarray:
    """At most ``max_frames`` frame indices spread evenly from the first frame to the last."""
    if trajectory.n_frames == 0:
        raise InputError(f"trajectory {trajectory.path!r} has no frames to draw")
    count = min(trajectory.n_frames, int(max_frames))
    return np.unique(np.linspace(0, trajectory.n_frames - 1, count).round().astype(int))


def _writer(out_path: Path, fps: float):
    suffix = out_path.suffix.lower()
    if suffix == ".gif":
        return PillowWriter(fps=fps)
    if suffix == ".mp4":
        if shutil.which("ffmpeg") is None:
            raise InputError(f"writing {out_path.name} needs ffmpeg, which is not installed here; use a .gif path")
        return FFMpegWriter(fps=fps)
    raise InputError(f"out_path must end in .gif or .mp4, got {str(out_path)!r}")


def animate_trajectory(traj_or_path, out_path, plane: str = "xy", fps: float = 15, max_frames: int = 150,
                       dpi: int = 80, size_inches: float = 4.0, arrow_length: float = 1.6,
                       title: str | None = None) -> Path:
    """Animate the spheres of a trajectory, or of consecutive stages with different sphere counts, in one plane.

    Parameters
    ----------
    traj_or_path : MagnetTrajectory, path, or a sequence of them
        The trajectory, or the ``.h5`` file to read it from; a list plays its stages one after another (a column
        that grows by one sphere per stage, say), on common axes.
    out_path : path
        ``.gif`` (Pillow) or ``.mp4`` (needs ffmpeg).
    plane : str
        Projection plane: "xy" (top view of a table scene), "xz", "yz", ...
    fps : float
        Frames per second of the movie.
    max_frames : int
        At most this many frames in all, evenly spread over each stage (subsampling keeps the movie small and fast).
    dpi, size_inches : float
        Resolution and (square) figure size.
    arrow_length : float
        Dipole arrow length for an in-plane dipole, in sphere radii.
    title : str, optional
        Title prefix naming what is shown (not N: the sphere count and the frame's time in s follow it,
        :func:`frame_title`).

    Returns
    -------
    Path
        ``out_path``.
    """
    out_path = Path(out_path)
    axes = plane_axes(plane)
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be > 0, got {fps!r}")
    writer = _writer(out_path, fps)
    if not (isinstance(max_frames, (int, np.integer)) and max_frames >= 1):
        raise InputError(f"max_frames must be an integer >= 1, got {max_frames!r}")
    sources = list(traj_or_path) if isinstance(traj_or_path, (list, tuple)) else [traj_or_path]
    if not sources:
        raise InputError("traj_or_path: no trajectory to animate")
    per_stage = max(1, int(max_frames) // len(sources))
    stages = [_as_trajectory(source, per_stage) for source in sources]
    frames = [_frame_indices(stage, per_stage) for stage in stages]
    fig = Figure(figsize=(size_inches, size_inches), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    every_position = np.concatenate([stage.positions[f].reshape(-1, 3) for stage, f in zip(stages, frames)])
    _style_axes(ax, plane, *_limits(every_position * _MM, axes, stages[0].radius * _MM))
    label = title or (stages[0].scene or "omm-magnets")
    # laid out with the widest title any frame will show, in a font small enough for it to fit the canvas (a
    # frame's title is set after the layout and was cut at the right edge)
    longest = max((frame_title(label, stage.n_spheres, stage.time[f]) for stage, fs in zip(stages, frames)
                   for f in fs), key=len)
    text = ax.set_title(longest)
    _fit_title(fig, text)
    with writer.saving(fig, str(out_path), dpi):
        for stage, stage_frames in zip(stages, frames):
            spheres = _SpheresArtist(ax, stage, axes, stage_frames[0], arrow_length=arrow_length)
            for frame in stage_frames:
                spheres.update(frame)
                text.set_text(frame_title(label, stage.n_spheres, stage.time[frame]))
                writer.grab_frame()
            spheres.remove()
    return out_path


def _fit_title(fig, text, smallest: float = 5.0) -> None:
    """``tight_layout`` with ``text`` (an axes title) shrunk by 10 % steps until it lies inside the canvas."""
    renderer = fig.canvas.get_renderer()
    while True:
        fig.tight_layout()
        box = text.get_window_extent(renderer)
        if (box.x0 >= fig.bbox.x0 and box.x1 <= fig.bbox.x1) or text.get_fontsize() * 0.9 < smallest:
            return
        text.set_fontsize(text.get_fontsize() * 0.9)


def frame_title(label: str, n_spheres: int, time: float) -> str:
    """An animation frame's title: the caller's label (what is shown, without N), the sphere count, the time (s)."""
    return f"{label}   N = {n_spheres}   t = {time:.4f} s"


def _style_axes(ax, plane: str, xlim, ylim) -> None:
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_xlabel(f"{plane[0]} (mm)")
    ax.set_ylabel(f"{plane[1]} (mm)")


def _select_frames(trajectory: MagnetTrajectory, times_or_frames) -> np.ndarray:
    """Integers are frame indices; floats are times in s, each mapped to the nearest frame."""
    values = np.atleast_1d(np.asarray(times_or_frames))
    if values.size == 0:
        raise InputError("times_or_frames must name at least one frame or time")
    if np.issubdtype(values.dtype, np.integer):
        if values.min() < -trajectory.n_frames or values.max() >= trajectory.n_frames:
            raise InputError(f"frame indices must lie in [0, {trajectory.n_frames}), got {values.tolist()}")
        return values % trajectory.n_frames
    if not np.all(np.isfinite(values)):
        raise InputError(f"times must be finite numbers of seconds, got {values.tolist()}")
    return np.array([trajectory.frame_at(t) for t in values])


def snapshot_figure(traj, times_or_frames, out_png, plane: str = "xy", layout: str = "overlay",
                    columns: int | None = None, dpi: int = 150, arrows: bool = True, cmap: str = "viridis") -> Path:
    """Draw the spheres at several times, overlaid in one panel or tiled in a grid.

    For the paper's figure 2b (ring shapes at 0.021 s intervals) use
    ``snapshot_figure(traj, np.arange(0, traj.time[-1], 0.021), "ring.png", layout="overlay")``.

    Parameters
    ----------
    traj : MagnetTrajectory or path
    times_or_frames : sequence of float (times, s) or of int (frame indices)
        Float times map to the nearest frame.
    out_png : path
        Output image (any format matplotlib writes: png, pdf, svg).
    plane : str
        Projection plane, as for :func:`animate_trajectory`.
    layout : {"overlay", "tiled"}
        One panel with the shapes in colours of ``cmap``, or one panel per time on shared axes.
    columns : int, optional
        Panels per row when tiled (default: up to 4).
    dpi : int
    arrows : bool
        Draw the dipole arrows.
    cmap : str
        Colour map for the overlaid shapes (early -> late).

    Returns
    -------
    Path
        ``out_png``.
    """
    if layout not in ("overlay", "tiled"):
        raise InputError(f"layout must be 'overlay' or 'tiled', got {layout!r}")
    axes = plane_axes(plane)
    trajectory = _as_trajectory(traj)
    if trajectory.n_frames == 0:
        raise InputError(f"trajectory {trajectory.path!r} has no frames to draw")
    frames = _select_frames(trajectory, times_or_frames)
    radius_mm = trajectory.radius * _MM
    limits = _limits(trajectory.positions[frames] * _MM, axes, radius_mm)
    if layout == "overlay":
        fig = Figure(figsize=(5, 5), dpi=dpi)
        ax = fig.add_subplot()
        palette = colormaps[cmap](np.linspace(0.0, 1.0, len(frames)))
        handles = []
        for colour, frame in zip(palette, frames):
            artist = _SpheresArtist(ax, trajectory, axes, frame, colour=colour, arrow_colour=colour, alpha=0.35)
            artist.quiver.set_visible(arrows)
            # EllipseCollection has no legend handler: a patch of the same colour stands in for it
            handles.append(Patch(facecolor=colour, edgecolor="black", alpha=0.6,
                                 label=f"t = {trajectory.time[frame]:.3f} s"))
        _style_axes(ax, plane, *limits)
        if len(frames) <= 12:
            ax.legend(handles=handles, loc="upper right", fontsize="small", framealpha=0.8)
    else:
        n_columns = columns or min(4, len(frames))
        n_rows = -(-len(frames) // n_columns)
        fig = Figure(figsize=(3 * n_columns, 3 * n_rows), dpi=dpi)
        for k, frame in enumerate(frames):
            ax = fig.add_subplot(n_rows, n_columns, k + 1)
            artist = _SpheresArtist(ax, trajectory, axes, frame)
            artist.quiver.set_visible(arrows)
            _style_axes(ax, plane, *limits)
            ax.set_title(f"t = {trajectory.time[frame]:.3f} s", fontsize="small")
    FigureCanvasAgg(fig)
    fig.tight_layout()
    out_png = Path(out_png)
    fig.savefig(out_png)
    return out_png
