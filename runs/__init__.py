"""One run script per scene, found by name: a module here that defines ``SCENE`` (its name on the command line),
``add_arguments(parser)`` and ``main(args) -> int`` (optionally ``analyze(directory) -> dict``) is a scene."""
from __future__ import annotations

import argparse
import importlib
import pkgutil
from pathlib import Path


def scene_modules() -> dict:
    """Scene name -> run-script module, for every run script in this package."""
    modules = {}
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(module, "SCENE") and hasattr(module, "main"):
            modules[module.SCENE] = module
    return modules


def load_run(directory):
    """``(trajectory, scene, timing)`` of the run in ``directory/trajectory.h5``: its frames, its scene rebuilt from
    the file's parameters, and its recorded wall-clock timing (None if the run recorded none)."""
    from omm_magnets.systems.scene import scene_of_trajectory
    from omm_magnets.trajectory import MagnetTrajectoryFile, load_trajectory

    path = Path(directory) / "trajectory.h5"
    with MagnetTrajectoryFile(path, "r") as file:
        timing = file.run_timing
    trajectory = load_trajectory(path)
    return trajectory, scene_of_trajectory(trajectory.parameters), timing


def scene_parser(name: str, module=None) -> argparse.ArgumentParser:
    """The argument parser of ``omm-magnets run NAME``."""
    module = module or scene_modules()[name]
    parser = argparse.ArgumentParser(prog=f"omm-magnets run {name}", description=module.__doc__)
    module.add_arguments(parser)
    parser.set_defaults(func=module.main)
    return parser
