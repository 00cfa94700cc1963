"""Run an engine simulation to a trajectory: reporters attached, progress shown, divergence turned into a clear error."""
from __future__ import annotations

import json
import math
import os
import tempfile
import time
from pathlib import Path

import openmm

from .errors import InputError, SimulationDiverged
from .reporters import HDF5Reporter, ProgressReporter
from .trajectory import MagnetTrajectoryFile

DIVERGENCE_ADVICE = "reduce the time step (--dt) or soften the contact (--contact-stiffness)"


def _energy_scale(energies) -> float:
    return sum(abs(energies[name]) for name in energies if name not in ("potential", "kinetic", "total")) or 1.0


def integrate(simulation, n_steps: int, trajectory=None, report_interval: int = 100, progress: bool = True,
              overwrite: bool = False, description: str = "steps", energy_rise_limit: float = 0.1,
              stop=None, metadata: dict | None = None) -> dict:
    """Advance ``simulation`` (a :class:`~omm_magnets.engine.MagnetSimulation`) by ``n_steps``, writing frames
    (the initial state included) to ``trajectory``: every run goes through here.

    The total energy can only fall (every force is conservative or dissipative), so a rise by more than
    ``energy_rise_limit`` of the initial energy scale (the sum of the magnitudes of its terms) means the
    integration is unstable. On that, or on a NaN that OpenMM or the reporter finds, this raises
    :class:`SimulationDiverged` saying what diverged and what to change; frames written before it stay in the
    file. ``stop(simulation) -> bool``, checked between chunks of steps (at least every ``report_interval``
    steps), ends the run early (a column that buckled, a cylinder that reached its clamp). ``metadata`` is
    written to the file's header beside the simulation's own parameters.

    Returns the timing (wall seconds, steps done, steps per second, ``stopped_early``), also recorded in the
    trajectory file (:attr:`MagnetTrajectoryFile.run_timing`).
    """
    if not (isinstance(n_steps, int) and n_steps >= 1):
        raise InputError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    msys = simulation.magnet_system
    parameters = {**simulation.run_parameters(), **(metadata or {})}
    reporters = []
    writer = None
    if trajectory is not None:
        writer = HDF5Reporter(trajectory, report_interval, msys, overwrite=overwrite, parameters=parameters)
        writer.report(simulation, simulation.context.getState(getPositions=True, getVelocities=True))
        reporters.append(writer)
    if progress:
        reporters.append(ProgressReporter(n_steps, max(1, n_steps // 200), description=description))
    simulation.reporters.extend(reporters)
    initial = msys.energies(simulation.context)
    limit = energy_rise_limit * _energy_scale(initial)
    chunk = max(1, min(max(report_interval, n_steps // 50), report_interval if stop else n_steps))
    start = time.perf_counter()
    done, stopped = 0, False
    try:
        while done < n_steps and not stopped:
            steps = min(chunk, n_steps - done)
            simulation.step(steps)
            done += steps
            total = msys.energies(simulation.context)["total"]
            if not math.isfinite(total) or total - initial["total"] > limit:
                raise SimulationDiverged(
                    f"the integration diverged at t = {simulation.time:.6g} s (step {done}): the total energy rose "
                    f"from {initial['total']:.6g} J to {total:.6g} J; {DIVERGENCE_ADVICE} (dt now "
                    f"{simulation.dt} s); frames written so far are kept")
            stopped = bool(stop and stop(simulation))
    except openmm.OpenMMException as error:
        raise SimulationDiverged(f"the integration diverged at t = {simulation.time:.6g} s ({error}); "
                                 f"{DIVERGENCE_ADVICE}; frames written so far are kept") from error
    finally:
        for reporter in reporters:
            reporter.close()
            simulation.reporters.remove(reporter)
    wall = time.perf_counter() - start
    timing = {"wall_seconds": wall, "steps": done, "steps_per_second": done / wall if wall > 0 else math.inf,
              "stopped_early": stopped}
    if writer is not None:
        with MagnetTrajectoryFile(writer.path, "a") as file:
            file.write_run_timing(timing)
    return timing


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
