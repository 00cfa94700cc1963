"""``omm-magnets analyze DIR``: recompute a run's summary from its ``trajectory.h5`` alone."""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from ..checkpoint import checkpoint_path, read_checkpoint, restart_advice
from ..errors import InputError
from ..simulation import write_json
from ..trajectory import MagnetTrajectoryFile
from .run import scene_modules

#: Endings of a run that reached its end: its requested length, or a stop rule of the scene (a column that
#: buckled, a cylinder that reached its clamp).
FINISHED = ("complete", "stopped_early")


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
        frames = trajectory.n_frames
        status = run_status(trajectory)
    module = scene_modules().get(scene)
    if module is None or not hasattr(module, "analyze"):
        raise InputError(f"DIR: no analysis is defined for scene {scene!r} (trajectory {path})")
    if frames < 2:
        advice = restart_advice(directory, scene) if not status["complete"] else "run it again with --overwrite"
        raise InputError(f"DIR: {path} holds {frames} frame(s); an analysis needs at least 2: {advice}")
    try:
        summary = module.analyze(directory)
    except InputError as error:
        if status["complete"]:
            raise
        raise InputError(f"{error}; the run did not reach its requested length ({status['message']}): "
                         f"{restart_advice(directory, scene)}") from None
    if isinstance(summary, dict):
        summary["status"] = status
    return summary


def run_status(trajectory: MagnetTrajectoryFile) -> dict:
    """How the run of ``trajectory`` ended: ``complete`` (bool), ``status``, ``step``, ``n_steps``, ``message``.

    From the file's ``run_status``; a run killed without one (SIGKILL, a crash, a power cut) is described from
    its checkpoint, or, without a checkpoint either, from its last frame. Runs that record no status (written
    before checkpoints, or not by integrate, as the column's minimiser) count as complete.
    """
    recorded = trajectory.run_status
    requested = trajectory.parameters.get("n_steps")
    if recorded is not None:
        status = dict(recorded)
    else:
        chk_path = checkpoint_path(trajectory.path)
        last_step = None
        if trajectory.n_frames and "/step" in trajectory._handle:
            last_step = int(trajectory._handle.root.step[trajectory.n_frames - 1])
        if chk_path.exists():
            try:
                chk = read_checkpoint(chk_path)
            except InputError:
                chk = None
            if chk is not None:
                status = {"status": "killed", "step": last_step, "n_steps": chk.n_steps,
                          "message": f"stopped without a word (killed?) after step {last_step}; last checkpoint at "
                                     f"step {chk.step} of {chk.n_steps}"}
            else:
                status = {"status": "killed", "step": last_step, "n_steps": requested,
                          "message": f"stopped without a word after step {last_step}; its checkpoint is unreadable"}
        elif trajectory.run_timing is None and last_step is not None:
            status = {"status": "killed", "step": last_step, "n_steps": requested,
                      "message": f"stopped without a word (killed?) after step {last_step} and before its first "
                                 f"checkpoint"}
        else:
            status = {"status": "complete", "step": last_step, "n_steps": requested,
                      "message": "no ending recorded (a run without checkpoints); taken as complete"}
    status["complete"] = status.get("status") in FINISHED
    return status


def handle(args) -> int:
    directory = Path(args.directory)
    if directory.is_dir() and not os.access(directory, os.W_OK | os.X_OK):     # say so before the analysis
        raise InputError(f"DIR: cannot write {directory / 'summary.json'}: {directory} is read-only")
    summary = analyze_directory(args.directory)
    try:
        write_json(directory / "summary.json", summary)
    except OSError as error:
        raise InputError(f"DIR: cannot write {directory / 'summary.json'}: {error.strerror or error}") from None
    print(json.dumps(summary, indent=2, default=float))
    status = summary.get("status") if isinstance(summary, dict) else None
    if status and not status["complete"]:
        print(f"omm-magnets analyze: warning: the run in {directory} did not reach its requested length: "
              f"{status['message']}; summary.json says so under 'status'; "
              f"{restart_advice(directory, summary.get('scene'))}", file=sys.stderr)
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser("analyze", help="recompute DIR/summary.json from DIR/trajectory.h5 (and say whether the run is complete)")
    parser.add_argument("directory", help="a run's output directory")
    parser.set_defaults(func=handle)
