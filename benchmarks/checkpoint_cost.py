"""Cost of a checkpoint with every frame (docs/robustness.md).

Runs the default ``run ring`` and ``run cylinder --n 12`` with ``--checkpoint-interval 1`` (the default: at most one
checkpoint a wall second, taken with a frame), ``0`` (one with every frame) and ``1e9`` (only the first and the
last), alternating them in one script so that all see the same machine load, and prints the medians of the
integration's wall time (the trajectory's ``run_timing``) and of the whole command, with each one's extra cost over
``1e9``. It also times one checkpoint (snapshot and atomic write, in this process) against the steps of one frame.

    python benchmarks/checkpoint_cost.py [--repeats 3] [--json benchmarks/checkpoint_cost.json]
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from omm_magnets.checkpoint import read_checkpoint
from omm_magnets.trajectory import MagnetTrajectoryFile

SCENES = {
    "ring": ["run", "ring", "--no-pictures", "--no-progress"],
    "cylinder --n 12": ["run", "cylinder", "--n", "12", "--no-pictures", "--no-progress"],
}
INTERVALS = {"default (1 s)": "1", "every frame": "0", "first and last only": "1e9"}


def one_run(argv, interval, out: Path) -> dict:
    clock = time.perf_counter()
    subprocess.run([sys.executable, "-m", "omm_magnets.cli", *argv, "--checkpoint-interval", interval,
                    "--out", str(out)], check=True, stdout=subprocess.DEVNULL)
    command = time.perf_counter() - clock
    with MagnetTrajectoryFile(out / "trajectory.h5", "r") as file:
        timing, n_frames = file.run_timing, file.n_frames
    size = (out / "trajectory.checkpoint").stat().st_size
    read_checkpoint(out / "trajectory.checkpoint")
    return {"integration_s": timing["wall_seconds"], "command_s": command, "steps": timing["steps"],
            "frames": n_frames, "checkpoint_bytes": size}


def one_checkpoint(repeats: int = 200) -> dict:
    """Median wall time of one checkpoint of the default ring (snapshot of the context, atomic write) and of the
    100 steps between two of its frames, microseconds."""
    from omm_magnets.checkpoint import Checkpoint, write_checkpoint
    from omm_magnets.engine import EngineOptions, create_simulation
    from omm_magnets.systems.ring import RingScene
    scene = RingScene(12, 3e-3, 1.195, 7500.0, None, "auto", 0.05, 0.0, "mode")
    simulation = create_simulation(scene.build(EngineOptions("auto")), dt=scene.suggested_dt())
    parameters = simulation.run_parameters()

    def checkpoint(path):
        write_checkpoint(path, Checkpoint(step=1, frames=1, n_steps=10, report_interval=1, time_s=0.0,
                                          status="running", parameters=parameters, command=["run", "ring"],
                                          wall_seconds=0.0, state=simulation.context.createCheckpoint()))

    def timed(action):
        samples = []
        for _ in range(repeats):
            clock = time.perf_counter()
            action()
            samples.append(time.perf_counter() - clock)
        return 1e6 * statistics.median(samples)

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "t.checkpoint"
        return {"checkpoint_us": timed(lambda: checkpoint(path)), "frame_steps_us": timed(lambda: simulation.step(100))}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    results = {scene: {label: [] for label in INTERVALS} for scene in SCENES}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeats):
            for scene, argv in SCENES.items():
                for label, interval in INTERVALS.items():      # alternated: the same load for both
                    out = Path(tmp) / f"{scene.split()[0]}-{interval}-{k}"
                    results[scene][label].append(one_run(argv, interval, out))
    report = {}
    for scene, by_label in results.items():
        medians = {label: {key: statistics.median(r[key] for r in runs) for key in ("integration_s", "command_s")}
                   for label, runs in by_label.items()}
        rare = medians["first and last only"]
        first = by_label["every frame"][0]
        report[scene] = {
            "frames": first["frames"], "steps": first["steps"], "checkpoint_bytes": first["checkpoint_bytes"],
            "integration_s": {label: [r["integration_s"] for r in runs] for label, runs in by_label.items()},
            "command_s": {label: [r["command_s"] for r in runs] for label, runs in by_label.items()},
            "integration_cost_percent": {label: 100 * (m["integration_s"] / rare["integration_s"] - 1)
                                         for label, m in medians.items()},
            "command_cost_percent": {label: 100 * (m["command_s"] / rare["command_s"] - 1)
                                     for label, m in medians.items()},
        }
        print(f"{scene}: {first['frames']} frames, {first['steps']} steps, checkpoint {first['checkpoint_bytes']} "
              f"bytes; median integration / command, s:")
        for label, m in medians.items():
            print(f"  {label:20s} {m['integration_s']:8.3f} ({report[scene]['integration_cost_percent'][label]:+6.1f} %)"
                  f" {m['command_s']:8.2f} ({report[scene]['command_cost_percent'][label]:+6.1f} %)")
    report["one checkpoint"] = one_checkpoint()
    print(f"one checkpoint of the default ring: {report['one checkpoint']['checkpoint_us']:.0f} us; the 100 steps of "
          f"one of its frames: {report['one checkpoint']['frame_steps_us']:.0f} us")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
