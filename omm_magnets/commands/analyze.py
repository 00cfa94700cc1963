"""``omm-magnets analyze DIR``: recompute a run's summary from its ``trajectory.h5`` alone."""
from __future__ import annotations

import json
from pathlib import Path

from ..errors import InputError
from ..trajectory import MagnetTrajectoryFile
from .run import scene_modules


def analyze_directory(directory) -> dict:
    directory = Path(directory)
    path = directory / "trajectory.h5"
    if not path.exists():
        raise InputError(f"DIR: {directory} has no trajectory.h5")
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
