"""``omm-magnets analyze DIR``: recompute a run's summary from its ``trajectory.h5`` alone."""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from ..checkpoint import checkpoint_path, read_checkpoint, restart_advice, run_options_of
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
    try:
        with MagnetTrajectoryFile(path, "r") as trajectory:
            scene = trajectory.scene
            parameters = trajectory.parameters
            frames = trajectory.n_frames
            status = run_status(trajectory)
    except InputError:
        raise
    except (Exception, MemoryError) as error:     # noqa: BLE001 - a damaged or hand-edited file, not a bug here
        raise InputError(f"DIR: {path} is not a readable omm-magnets trajectory ({_why(error)}); it is damaged or "
                         f"was edited: run it again with --overwrite") from None
    module = scene_modules().get(scene)
    if module is None or not hasattr(module, "analyze"):
        known = ", ".join(sorted(name for name, m in scene_modules().items() if hasattr(m, "analyze")))
        raise InputError(f"DIR: {path} records scene {scene[:60]!r} (its 'scene' attribute), which has no analysis "
                         f"(known: {known})")
    _check_parameters(path, scene, parameters)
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
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, ArithmeticError, OSError) as error:
        # the header checked out, yet its values do not describe the frames (an attribute edited by hand)
        raise InputError(f"DIR: {path}: its recorded parameters do not fit its frames ({_why(error)}); the file "
                         f"was damaged or edited: run it again with --overwrite") from None
    if isinstance(summary, dict):
        summary["status"] = status
    return summary


def _why(error: BaseException) -> str:
    """``Type: first line`` of an exception, short enough for a one-line refusal."""
    first = (str(error).strip().splitlines() or [""])[0][:160]
    return f"{type(error).__name__}: {first}" if first else type(error).__name__


def _check_parameters(path: Path, scene: str, parameters) -> None:
    """The header's ``parameters`` must be a JSON object from which the recorded scene rebuilds: an
    :class:`InputError` naming the attribute otherwise (it was edited, or the file is foreign)."""
    from ..systems.scene import scene_of_trajectory
    if not isinstance(parameters, dict):
        raise InputError(f"DIR: {path}: its 'parameters' attribute is {type(parameters).__name__}, not the JSON "
                         f"object a run writes; the file was edited: run it again with --overwrite")
    try:
        scene_of_trajectory(parameters)
    except InputError as error:
        raise InputError(f"DIR: {path}: its 'parameters' attribute does not rebuild the scene ({error}); the file "
                         f"was edited: run it again with --overwrite") from None
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, ArithmeticError) as error:
        raise InputError(f"DIR: {path}: its 'parameters' attribute does not rebuild the scene ({_why(error)}); the "
                         f"file was edited: run it again with --overwrite") from None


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
    if run_options_of(args).validate_only:       # the fuzzer's check: analysed, nothing written
        return 0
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
