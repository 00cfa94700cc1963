"""``omm-magnets analyze DIR``: recompute a run's summary from its ``trajectory.h5`` alone."""
from __future__ import annotations

import json
from pathlib import Path

from ..errors import InputError
from ..trajectory import MagnetTrajectoryFile
from .run import scene_modules


def _a_trajectory_of(directory: Path) -> Path:
    """``DIR/trajectory.h5``, or the first trajectory below DIR (multi-stage runs keep one file per stage)."""
    path = directory / "trajectory.h5"
    if path.exists():
        return path
    found = sorted(directory.rglob("*.h5"))
    if not found:
        raise InputError(f"DIR: {directory} holds no trajectory (.h5) of an omm-magnets run")
    return found[0]


def analyze_directory(directory) -> dict:
    """The summary of the run in ``directory``, recomputed by its scene's ``analyze`` from the trajectories."""
    directory = Path(directory)
    if not directory.is_dir():
        raise InputError(f"DIR: {directory} is not a directory")
    path = _a_trajectory_of(directory)
    with MagnetTrajectoryFile(path, "r") as trajectory:
        scene = trajectory.scene
    module = scene_modules().get(scene)
    if module is None or not hasattr(module, "analyze"):
        raise InputError(f"DIR: no analysis is defined for scene {scene!r} (trajectory {path})")
    return module.analyze(directory)


def handle(args) -> int:
    summary = analyze_directory(args.directory)
    print(json.dumps(summary, indent=2, default=float))
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser("analyze", help="recompute DIR/summary.json from DIR/trajectory.h5")
    parser.add_argument("directory", help="a run's output directory")
    parser.set_defaults(func=handle)
