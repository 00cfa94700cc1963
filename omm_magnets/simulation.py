"""Run an engine simulation to a trajectory: reporters attached, progress shown, divergence turned into a clear error."""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import tempfile
import threading
import time
from pathlib import Path

import openmm

from .checkpoint import Checkpoint, checkpoint_path, current_run_options, read_checkpoint, write_checkpoint
from .errors import InputError, OmmMagnetsError, SimulationDiverged
from .reporters import HDF5Reporter, ProgressReporter
from .stability import diagnose_divergence
from .trajectory import MagnetTrajectoryFile, _parameters_to_json
from .validation import work

DIVERGENCE_ADVICE = "reduce the time step (--dt) or soften the contact (--contact-stiffness)"


def _energy_scale(energies) -> float:
    return sum(abs(energies[name]) for name in energies if name not in ("potential", "kinetic", "total")) or 1.0


class RunInterrupted(OmmMagnetsError, RuntimeError):
    """SIGINT or SIGTERM stopped a run cleanly: frames flushed, checkpoint written, the file says where it stopped.

    ``signal_number``, ``step`` (done), ``n_steps`` (requested), ``directory`` (the run's, for ``--resume``) and
    ``exit_code`` (128 + signal: 130 for SIGINT, 143 for SIGTERM).
    """

    def __init__(self, message, signal_number, step, n_steps, directory):
        super().__init__(message)
        self.signal_number, self.step, self.n_steps, self.directory = signal_number, step, n_steps, directory
        self.exit_code = 128 + int(signal_number)


class _SignalCatcher:
    """Turn SIGINT and SIGTERM into a flag checked between chunks of steps (main thread only; a second signal
    of the same kind raises KeyboardInterrupt at once, for a user who insists)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.received = None
        self._previous = {}

    def _handle(self, signum, frame):
        if self.received is not None:
            raise KeyboardInterrupt
        self.received = signum

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for signum in self.SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc_info):
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


def _json_normal(data):
    return json.loads(_parameters_to_json(data))


def _diagnosis(simulation, initial_total, limit, energy_rise_limit, error=None) -> str:
    """What diverged, from :func:`omm_magnets.stability.diagnose_divergence` (never raises: a failed diagnosis is
    reported as such, the divergence error itself must get out)."""
    try:
        return diagnose_divergence(simulation.magnet_system, simulation, initial_energy=initial_total,
                                   energy_scale=limit / energy_rise_limit if energy_rise_limit else None,
                                   error=error)
    except Exception as failure:                 # noqa: BLE001 - the diagnosis must not hide the divergence
        return f"(no diagnosis: {type(failure).__name__}: {failure})"


def integrate(simulation, n_steps: int, trajectory=None, report_interval: int = 100, progress: bool = True,
              overwrite: bool = False, description: str = "steps", energy_rise_limit: float = 0.1,
              stop=None, metadata: dict | None = None, checkpoint=None, checkpoint_interval: float | None = None,
              resume: bool | None = None) -> dict:
    """Advance ``simulation`` (a :class:`~omm_magnets.engine.MagnetSimulation`) by ``n_steps``, writing frames
    (the initial state included) to ``trajectory``: every run goes through here.

    The total energy can only fall (every force is conservative or dissipative), so a rise by more than
    ``energy_rise_limit`` of the initial energy scale (the sum of the magnitudes of its terms) means the
    integration is unstable. On that, or on a NaN that OpenMM or the reporter finds, this raises
    :class:`SimulationDiverged` saying what diverged and what to change; frames written before it stay in the
    file. ``stop(simulation) -> bool``, checked between chunks of steps (at least every ``report_interval``
    steps), ends the run early (a column that buckled, a cylinder that reached its clamp); its plain attributes
    (numbers, strings: a stall clock) are kept in checkpoints and restored on resume. ``metadata`` is
    written to the file's header beside the simulation's own parameters.

    Checkpoints (:mod:`omm_magnets.checkpoint`): with a ``trajectory``, the context and the run's place in the
    file are saved to ``checkpoint`` (default: the trajectory's ``.checkpoint`` beside it; ``False``: none) every
    ``checkpoint_interval`` wall seconds (default from the command line's ``--checkpoint-interval``, 60 s), at
    the end and when SIGINT or SIGTERM stops the run (which then raises :class:`RunInterrupted`). ``resume=True``
    (default: when the command line's ``--resume DIR`` covers ``trajectory``) continues from the checkpoint: the
    trajectory is cut back to the frames written up to it and the run goes on to ``n_steps``; the result equals
    an uninterrupted run bit for bit on Reference and CPU (chunks of steps are aligned to the same steps).

    Returns the timing (wall seconds, steps done, steps per second, ``stopped_early``), also recorded in the
    trajectory file (:attr:`MagnetTrajectoryFile.run_timing`) beside its ending (``run_status``).
    """
    if not (isinstance(n_steps, int) and n_steps >= 1):
        raise InputError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    options = current_run_options()
    msys = simulation.magnet_system
    parameters = {**simulation.run_parameters(), **(metadata or {})}
    chk_path = None
    if trajectory is not None and checkpoint is not False:
        chk_path = Path(checkpoint) if isinstance(checkpoint, (str, os.PathLike)) else checkpoint_path(trajectory)
    if resume is None:
        resume = trajectory is not None and options.covers(trajectory)
    if resume and chk_path is None:
        raise InputError("resume: a run resumes from the checkpoint of its trajectory; give trajectory= and keep "
                         "checkpoints on")
    interval_s = float(checkpoint_interval if checkpoint_interval is not None else options.checkpoint_interval)
    if not resume:                                   # before anything is written
        work("the run's length", n_steps, msys.n_spheres, simulation.dt, options.force)
    reporters = []
    writer = None
    done, stopped, previous_wall, extra = 0, False, 0.0, {}
    if resume:
        done, stopped, previous_wall, extra, writer = _resume(simulation, trajectory, chk_path, n_steps,
                                                              report_interval, parameters, msys)
    elif trajectory is not None:
        writer = HDF5Reporter(trajectory, report_interval, msys, overwrite=overwrite, parameters=parameters)
        writer.report(simulation, simulation.context.getState(getPositions=True, getVelocities=True))
        if chk_path is not None and chk_path.exists():
            chk_path.unlink()                       # a replaced run's checkpoint is not this run's
    if writer is not None:
        reporters.append(writer)
    if progress and done < n_steps and not stopped:
        reporters.append(ProgressReporter(n_steps - done, max(1, n_steps // 200), description=description))
    simulation.reporters.extend(reporters)
    if resume and "initial_total" in extra:
        initial_total, limit = extra["initial_total"], extra["energy_limit"]
    else:
        initial = msys.energies(simulation.context)
        initial_total, limit = initial["total"], energy_rise_limit * _energy_scale(initial)
    if resume and stop is not None:
        for name, value in (extra.get("stop_state") or {}).items():
            setattr(stop, name, value)              # a stop rule's history (the cylinder's stall clock) goes on
    extra = {"initial_total": initial_total, "energy_limit": limit, "cwd": options.cwd or os.getcwd()}
    chunk = max(1, min(max(report_interval, n_steps // 50), report_interval if stop else n_steps))
    start = time.perf_counter()
    first_step = done
    last_checkpoint = start

    def save(status):
        if chk_path is None or writer is None:
            return
        if stop is not None:
            extra["stop_state"] = _plain_state(stop)
        write_checkpoint(chk_path, Checkpoint(
            step=done, frames=writer.frames_on_disk, n_steps=n_steps, report_interval=report_interval,
            time_s=simulation.time, status=status, parameters=_json_normal(parameters), command=options.command,
            wall_seconds=previous_wall + time.perf_counter() - start, state=simulation.context.createCheckpoint(),
            extra=extra))
        options.discard_aside()

    def record(status, message):
        if writer is not None and writer.is_open:
            writer.record_status({"status": status, "step": done, "n_steps": n_steps, "message": message})

    catcher = _SignalCatcher()
    try:
        with catcher:
            try:
                while done < n_steps and not stopped:
                    steps = min(chunk - done % chunk, n_steps - done)      # aligned: a resumed run steps alike
                    simulation.step(steps)
                    done += steps
                    total = msys.energies(simulation.context)["total"]
                    if not math.isfinite(total) or total - initial_total > limit:
                        raise SimulationDiverged(
                            f"the integration diverged at t = {simulation.time:.6g} s (step {done}): the total energy "
                            f"rose from {initial_total:.6g} J to {total:.6g} J; {DIVERGENCE_ADVICE} (dt now "
                            f"{simulation.dt} s); {_diagnosis(simulation, initial_total, limit, energy_rise_limit)}; "
                            f"frames written so far are kept")
                    stopped = bool(stop and stop(simulation))
                    if catcher.received is not None:
                        break
                    if done < n_steps and not stopped and time.perf_counter() - last_checkpoint >= interval_s:
                        save("running")
                        last_checkpoint = time.perf_counter()
            except openmm.OpenMMException as error:
                raise SimulationDiverged(f"the integration diverged at t = {simulation.time:.6g} s ({error}); "
                                         f"{DIVERGENCE_ADVICE}; "
                                         f"{_diagnosis(simulation, initial_total, limit, energy_rise_limit, error)}; "
                                         f"frames written so far are kept") from error
            if catcher.received is not None and done < n_steps and not stopped:
                name = signal.Signals(catcher.received).name
                save("interrupted")
                message = f"interrupted at step {done} of {n_steps} by {name}"
                record("interrupted", message)
                directory = Path(trajectory).parent if trajectory is not None else None
                raise RunInterrupted(message, catcher.received, done, n_steps, directory)
            save("stopped_early" if stopped else "complete")
            record("stopped_early" if stopped else "complete",
                   f"{'stopped early' if stopped else 'complete'} at step {done} of {n_steps}")
    except SimulationDiverged as error:
        record("diverged", str(error))
        raise
    finally:
        for reporter in reporters:
            reporter.close()
            if reporter in simulation.reporters:
                simulation.reporters.remove(reporter)
    wall = previous_wall + time.perf_counter() - start
    timing = {"wall_seconds": wall, "steps": done, "steps_per_second": done / wall if wall > 0 else math.inf,
              "stopped_early": stopped}
    if first_step:
        timing["resumed_at_step"] = first_step
    if writer is not None:
        with MagnetTrajectoryFile(writer.path, "a") as file:
            file.write_run_timing(timing)
    return timing


def _plain_state(stop) -> dict:
    """The plain attributes (numbers, strings, booleans, None) of a stop rule: its history, for a checkpoint."""
    return {name: value for name, value in getattr(stop, "__dict__", {}).items()
            if isinstance(value, (bool, int, float, str, type(None))) and not name.startswith("__")}


def _resume(simulation, trajectory, chk_path, n_steps, report_interval, parameters, msys):
    """Load the checkpoint of ``trajectory`` into ``simulation`` and cut the file back to it; check it is this run."""
    where = Path(trajectory).parent
    if not chk_path.exists():
        raise InputError(f"--resume: {where} has no checkpoint ({chk_path.name}): the run stopped before its first "
                         f"checkpoint; start it again with --overwrite")
    chk = read_checkpoint(chk_path)
    if (chk.n_steps, chk.report_interval) != (n_steps, report_interval):
        raise InputError(f"--resume: the run in {where} was started for {chk.n_steps} steps with a frame every "
                         f"{chk.report_interval}; this command asks for {n_steps} every {report_interval}")
    wanted = _json_normal(parameters)
    if chk.parameters != wanted:
        keys = sorted(k for k in set(chk.parameters) | set(wanted) if chk.parameters.get(k) != wanted.get(k))
        raise InputError(f"--resume: the run in {where} was started with other parameters ({', '.join(keys)}); "
                         f"resume it with the command that started it")
    file = MagnetTrajectoryFile(trajectory, "a")
    try:
        if file.n_frames < chk.frames:
            raise InputError(f"--resume: {trajectory} holds {file.n_frames} frames, fewer than the {chk.frames} of "
                             f"its checkpoint; the run cannot be resumed: start it again with --overwrite")
        file.truncate(chk.frames)                     # frames written after the checkpoint are written again
        simulation.context.loadCheckpoint(chk.state)
        writer = HDF5Reporter(file, report_interval, msys, parameters=parameters)
    except BaseException:
        file.close()
        raise
    return chk.step, chk.status == "stopped_early", chk.wall_seconds, dict(chk.extra or {}), writer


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


#: Lines a run prints once its output directory is ready, i.e. once every check has passed (``--dt auto``'s
#: choice): bad input prints its one error line and nothing else.
_ANNOUNCEMENTS: list = []


def announce_when_ready(message: str) -> None:
    """Print ``message`` when :func:`prepare_output_directory` next succeeds."""
    _ANNOUNCEMENTS.append(message)


def _announce() -> None:
    while _ANNOUNCEMENTS:
        print(_ANNOUNCEMENTS.pop(0), flush=True)


def prepare_output_directory(directory, overwrite: bool = False) -> Path:
    """Create ``directory``; refuse to clobber an earlier run's trajectories (any ``.h5`` below it) unless
    ``overwrite``.

    A directory that the command line's ``--resume`` names is returned as it is. With ``overwrite`` from the
    command line, the earlier run is moved aside (``.NAME.replaced-PID`` beside it) and put back if the new run
    fails before its first checkpoint (:class:`~omm_magnets.checkpoint.RunOptions`); it is deleted once the new
    run has one.
    """
    text = os.fspath(directory)
    if not text.strip():
        raise InputError("--out must be a directory name, got ''")
    directory = Path(directory)
    options = current_run_options()
    if options.covers(directory):
        if not directory.is_dir():
            raise InputError(f"--resume: {directory} is not a directory")
        _announce()
        return directory
    if directory.exists() and not directory.is_dir():
        raise InputError(f"--out: {directory} exists and is not a directory; choose a directory name")
    earlier = sorted(directory.rglob("*.h5")) if directory.is_dir() else []
    if earlier and not overwrite:
        raise InputError(f"--out: {directory} already holds a run ({earlier[0].relative_to(directory)}); choose "
                         f"another directory, pass --overwrite, or --resume {directory} to continue it")
    try:
        if earlier and options.command is not None and not _holds_cwd(directory):
            aside = directory.parent / f".{directory.name}.replaced-{os.getpid()}"
            shutil.rmtree(aside, ignore_errors=True)
            os.replace(directory, aside)
            options.aside = (aside, directory)
        directory.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=directory, prefix=".write-test.")
        probe.close()
    except OSError as error:
        if options.aside is not None:
            options.restore_aside()
        raise InputError(f"--out: cannot write to {directory}: {error.strerror or error}") from None
    _announce()
    return directory


def _holds_cwd(directory: Path) -> bool:
    """Whether ``directory`` is the working directory or one above it (which cannot be moved aside)."""
    try:
        Path.cwd().resolve().relative_to(directory.resolve())
    except ValueError:
        return False
    return True
