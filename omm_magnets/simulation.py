"""Run an engine simulation to a trajectory: reporters attached, progress shown, divergence turned into a clear error."""
from __future__ import annotations

import json
import math
import os
import tempfile
import time
from pathlib import Path

import openmm

from . import units
from .errors import InputError, SimulationDiverged
from .reporters import HDF5Reporter, ProgressReporter

DIVERGENCE_ADVICE = "reduce the time step (--dt) or soften the contact (--contact-stiffness)"


def _energy_scale(energies) -> float:
    return sum(abs(energies[name]) for name in energies if name not in ("potential", "kinetic", "total")) or 1.0


def integrate(simulation, n_steps: int, trajectory=None, report_interval: int = 100, progress: bool = True,
              overwrite: bool = False, description: str = "steps", energy_rise_limit: float = 0.1) -> dict:
    """Advance ``simulation`` by ``n_steps``, writing frames (the initial state included) to ``trajectory``.

    The total energy can only fall (every force is conservative or dissipative), so a rise by more than
    ``energy_rise_limit`` of the initial energy scale (the sum of the magnitudes of its terms) means the
    integration is unstable. On that, or on a NaN that OpenMM or the reporter finds, this raises
    :class:`SimulationDiverged` saying what diverged and what to change; frames written before it stay in the
    file. Returns the timing: wall seconds, steps and steps per second.
    """
    if not (isinstance(n_steps, int) and n_steps >= 1):
        raise InputError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    msys = simulation.magnet_system
    reporters = []
    if trajectory is not None:
        writer = HDF5Reporter(trajectory, report_interval, msys, overwrite=overwrite)
        writer.report(simulation, simulation.context.getState(getPositions=True, getVelocities=True))
        reporters.append(writer)
    if progress:
        reporters.append(ProgressReporter(n_steps, max(1, n_steps // 200), description=description))
    simulation.reporters.extend(reporters)
    initial = msys.energies(simulation.context)
    limit = energy_rise_limit * _energy_scale(initial)
    chunk = max(report_interval, n_steps // 50, 1)
    start = time.perf_counter()
    try:
        done = 0
        while done < n_steps:
            steps = min(chunk, n_steps - done)
            simulation.step(steps)
            done += steps
            total = msys.energies(simulation.context)["total"]
            if not math.isfinite(total) or total - initial["total"] > limit:
                t = simulation.context.getTime()._value * units.OMM_TIME
                raise SimulationDiverged(
                    f"the integration diverged at t = {t:.6g} s (step {done}): the total energy rose from "
                    f"{initial['total']:.6g} J to {total:.6g} J; {DIVERGENCE_ADVICE} (dt now "
                    f"{msys.parameters.get('dt')} s); frames written so far are kept")
    except openmm.OpenMMException as error:
        t = simulation.context.getTime()._value * units.OMM_TIME
        raise SimulationDiverged(f"the integration diverged at t = {t:.6g} s ({error}); {DIVERGENCE_ADVICE}; "
                                 f"frames written so far are kept") from error
    finally:
        for reporter in reporters:
            reporter.close()
            simulation.reporters.remove(reporter)
    wall = time.perf_counter() - start
    return {"wall_seconds": wall, "steps": n_steps, "steps_per_second": n_steps / wall if wall > 0 else math.inf}


def write_json(path, data) -> None:
    """Write ``data`` as JSON atomically (a crash never leaves half a file)."""
    path = Path(path)
    handle, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)            # mkstemp makes the file private; a summary is an ordinary file
    with os.fdopen(handle, "w") as stream:
        json.dump(data, stream, indent=2, default=float)
        stream.write("\n")
    os.replace(tmp, path)


def prepare_output_directory(directory, overwrite: bool = False) -> Path:
    """Create ``directory``; refuse to clobber an earlier run's trajectories (any ``.h5`` below it) unless
    ``overwrite``."""
    directory = Path(directory)
    earlier = sorted(directory.rglob("*.h5")) if directory.is_dir() else []
    if earlier and not overwrite:
        raise InputError(f"--out: {directory} already holds a run ({earlier[0].relative_to(directory)}); choose "
                         f"another directory or pass --overwrite")
    directory.mkdir(parents=True, exist_ok=True)
    return directory
