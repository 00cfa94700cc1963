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

from .checkpoint import Checkpoint, RunOptions, Validated, checkpoint_path, read_checkpoint, restart_advice
from .errors import InputError, OmmMagnetsError, SimulationDiverged
from .reporters import (CheckpointReporter, EnergyRiseReporter, HDF5Reporter, ProgressReporter,
                        StopRuleReporter)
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
              stop=None, metadata: dict | None = None, checkpoint=None, resume: bool | None = None,
              options: RunOptions | None = None) -> dict:
    """Advance ``simulation`` (a :class:`~omm_magnets.engine.MagnetSimulation`) by ``n_steps``, writing frames
    (the initial state included) to ``trajectory``: every run goes through here.

    The run is OpenMM's step loop with reporters (:mod:`omm_magnets.reporters`), in this order at a step they share:
    the trajectory (a frame every ``report_interval`` steps), the energy check, the stop rule, the checkpoint (after
    every frame) and the progress bar. Between chunks of steps (at the checks) SIGINT and SIGTERM stop it cleanly.

    The total energy can only fall (every force is conservative or dissipative), so a rise by more than
    ``energy_rise_limit`` of the initial energy scale (the sum of the magnitudes of its terms) means the
    integration is unstable. On that, or on a NaN that OpenMM or the reporter finds, this raises
    :class:`SimulationDiverged` saying what diverged and what to change; frames written before it stay in the
    file. ``stop(simulation) -> bool``, asked every ``report_interval`` steps, ends the run early (a column that
    buckled, a cylinder that reached its clamp); its plain attributes (numbers, strings: a stall clock) are kept in
    checkpoints and restored on resume. ``metadata`` is written to the file's header beside the simulation's own
    parameters.

    Checkpoints (:mod:`omm_magnets.checkpoint`): with a ``trajectory``, the context and the run's place in the
    file are saved to ``checkpoint`` (default: the trajectory's ``.checkpoint`` beside it; ``False``: none) after
    every frame (at most one per ``options.checkpoint_interval`` wall seconds), at the end and when SIGINT or
    SIGTERM stops the run (which then raises :class:`RunInterrupted`), so a run killed at any moment after its
    first frame resumes. ``resume=True`` (default: when ``options.resume`` covers ``trajectory``) continues from
    the checkpoint: the trajectory is cut back to the frames written up to it and the run goes on to ``n_steps``;
    the result equals an uninterrupted run bit for bit on Reference and CPU.

    ``options`` (a :class:`~omm_magnets.checkpoint.RunOptions`, default: none asked) carries what the command line
    asked: ``--resume``, ``--checkpoint-interval``, ``--force`` and the command recorded in the checkpoints.

    Returns the timing (wall seconds, steps done, steps per second, ``stopped_early``), also recorded in the
    trajectory file (:attr:`MagnetTrajectoryFile.run_timing`) beside its ending (``run_status``).
    """
    if not (isinstance(n_steps, int) and n_steps >= 1):
        raise InputError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    options = options if options is not None else RunOptions()
    run = _Run(simulation, n_steps, trajectory, report_interval, stop, metadata, checkpoint, options)
    if resume is None:
        resume = trajectory is not None and options.covers(trajectory)
    if resume and run.chk_path is None:
        raise InputError("resume: a run resumes from the checkpoint of its trajectory; give trajectory= and keep "
                         "checkpoints on")
    if not resume:                                   # before anything is written
        work("the run's length", n_steps, run.msys.n_spheres, simulation.dt, options.force)
    if resume:
        run.resume()                                 # the reference energy and limit come back with it
    elif trajectory is not None:
        run.start(overwrite)
    options.announce_now()                           # every check passed (--dt auto says what it chose)
    if run.initial_total is None:
        initial = run.msys.energies(simulation.context)
        run.initial_total, run.limit = initial["total"], energy_rise_limit * _energy_scale(initial)
    reporters = run.reporters(progress, description, energy_rise_limit)
    if not resume and run.checkpointer is not None:
        run.checkpointer.save(simulation)            # with the first frame: a kill from now on resumes
    simulation.reporters.extend(reporters)
    catcher = _SignalCatcher()
    try:
        with catcher:
            try:
                while run.done < n_steps and not run.stopped and catcher.received is None:
                    simulation.step(min(run.chunk - run.done % run.chunk, n_steps - run.done))
            except openmm.OpenMMException as error:
                raise SimulationDiverged(
                    f"the integration diverged at t = {simulation.time:.6g} s ({error}); {DIVERGENCE_ADVICE}; "
                    f"{_diagnosis(simulation, run.initial_total, run.limit, energy_rise_limit, error)}; "
                    f"frames written so far are kept") from error
            if catcher.received is not None and run.done < n_steps and not run.stopped:
                run.interrupted(catcher.received)
            run.finish()
    except SimulationDiverged as error:
        run.record("diverged", str(error))
        raise
    finally:
        for reporter in reporters:
            reporter.close()
            if reporter in simulation.reporters:
                simulation.reporters.remove(reporter)
    return run.timing()


def verify_resume(chk_path, trajectory, n_steps: int, report_interval: int, parameters: dict, n_spheres: int,
                  scene: str | None = None) -> tuple[Checkpoint, int | None]:
    """The checkpoint ``chk_path`` of the run about to resume into ``trajectory``, checked against that run and
    that file by reading only (nothing is opened for writing), and the step of the trajectory's first frame (the
    context's step count at the run's step 0; None for a file without steps): an :class:`InputError` of one line
    otherwise.

    ``n_steps`` and ``report_interval`` are the resuming command's, ``parameters`` its JSON-normal run
    parameters (those in the trajectory's header), ``n_spheres`` and ``scene`` its system's.
    """
    chk_path, trajectory = Path(chk_path), Path(trajectory)
    where = trajectory.parent
    if not chk_path.exists():
        raise InputError(f"--resume: {where} has no checkpoint ({chk_path.name}); {restart_advice(where)}")
    chk = read_checkpoint(chk_path)
    if chk.n_spheres != n_spheres or (scene is not None and chk.scene is not None and chk.scene != scene):
        raise InputError(f"--resume: checkpoint {chk_path} is of another run ({chk.n_spheres} spheres, scene "
                         f"{chk.scene!r}; this run has {n_spheres}, scene {scene!r}); start the run again with "
                         f"--overwrite")
    if not trajectory.exists():
        raise InputError(f"--resume: {where} has a checkpoint but no {trajectory.name}; {restart_advice(where)}")
    if (chk.n_steps, chk.report_interval) != (n_steps, report_interval):
        raise InputError(f"--resume: the run in {where} was started for {chk.n_steps} steps with a frame every "
                         f"{chk.report_interval}; this command asks for {n_steps} every {report_interval}")
    if chk.parameters != parameters:
        keys = sorted(k for k in set(chk.parameters) | set(parameters) if chk.parameters.get(k) != parameters.get(k))
        raise InputError(f"--resume: the run in {where} was started with other parameters ({', '.join(keys)}); "
                         f"resume it with the command that started it")
    with MagnetTrajectoryFile(trajectory, "r") as file:
        if not file.has_header:
            raise InputError(f"--resume: {trajectory} has no header: it cannot be the trajectory of checkpoint "
                             f"{chk_path.name}; start the run again with --overwrite")
        if file.n_spheres != n_spheres:
            raise InputError(f"--resume: checkpoint {chk_path} is not of the run in {trajectory}: the trajectory "
                             f"holds {file.n_spheres} spheres, the checkpoint's run {n_spheres}; start the run "
                             f"again with --overwrite")
        if file.parameters != chk.parameters:
            held = file.parameters
            keys = sorted(k for k in set(held) | set(chk.parameters) if held.get(k) != chk.parameters.get(k))
            raise InputError(f"--resume: checkpoint {chk_path} is not of the run in {trajectory}: their "
                             f"parameters differ ({', '.join(keys)}); start the run again with --overwrite")
        if file.n_frames < chk.frames:
            raise InputError(f"--resume: {trajectory} holds {file.n_frames} frames, fewer than the {chk.frames} "
                             f"of its checkpoint; the run cannot be resumed: start it again with --overwrite")
        steps = file.frame_steps()
        first = None if steps is None else int(steps[0])
        if steps is not None:
            last = int(steps[chk.frames - 1] - steps[0])
            if not last <= chk.step < last + report_interval:
                raise InputError(f"--resume: checkpoint {chk_path} is at step {chk.step}, but frame "
                                 f"{chk.frames - 1} of {trajectory} is at step {last}: they are not of one run; "
                                 f"start the run again with --overwrite")
        if file.frame_digest(chk.frames - 1) != chk.frame_digest:
            raise InputError(f"--resume: frame {chk.frames - 1} of {trajectory} is not the one its checkpoint "
                             f"{chk_path.name} counts (another run's, or changed since); start the run again with "
                             f"--overwrite")
    return chk, first


def restore_finished(simulation, trajectory, n_steps: int, report_interval: int = 100,
                     metadata: dict | None = None) -> Checkpoint:
    """Put ``simulation`` in the final state of the finished run of :func:`integrate` into ``trajectory`` (same
    ``n_steps``, ``report_interval`` and ``metadata``), from its checkpoint, writing nothing: what a run of several
    integrations (column-growth's stages) does on ``--resume`` with the ones that finished before the stop.

    The checkpoint is verified as by a resume (:func:`verify_resume`) and must be of a
    finished run (status ``complete`` or ``stopped_early``); an :class:`InputError` otherwise.
    """
    run = _Run(simulation, n_steps, trajectory, report_interval, None, metadata, None, RunOptions())
    chk = run.load()
    if not chk.complete:
        raise InputError(f"--resume: the run of {trajectory} stopped at step {chk.step} of {chk.n_steps} "
                         f"({chk.status}), yet a later one began after it: the directory is not one run's; "
                         f"start it again with --overwrite")
    return chk


class _Run:
    """One call of :func:`integrate`: the run's place (steps done, frames on disk, the stop rule's history) and
    its reporters; what a checkpoint saves and a resume restores."""

    def __init__(self, simulation, n_steps, trajectory, report_interval, stop, metadata, checkpoint, options):
        self.simulation, self.n_steps, self.trajectory = simulation, n_steps, trajectory
        self.report_interval, self.stop_rule, self.options = report_interval, stop, options
        self.msys = simulation.magnet_system
        self.parameters = {**simulation.run_parameters(), **(metadata or {})}
        self.chk_path = None
        if trajectory is not None and checkpoint is not False:
            self.chk_path = (Path(checkpoint) if isinstance(checkpoint, (str, os.PathLike))
                             else checkpoint_path(trajectory))
        self.origin = simulation.currentStep          # the context's step count at the run's step 0
        self.writer, self.stopper, self.checkpointer = None, None, None
        self.stopped, self.previous_wall, self.first_step = False, 0.0, 0
        self.initial_total, self.limit, self.restored_stop_state = None, None, {}
        #: steps between the energy checks (and the stop rule, asked with every frame)
        self.chunk = max(1, min(max(report_interval, n_steps // 50), report_interval if stop else n_steps))
        self.clock = time.perf_counter()

    @property
    def done(self) -> int:
        return self.simulation.currentStep - self.origin

    # ------------------------------------------------------------------ start, resume
    def start(self, overwrite: bool) -> None:
        """A new trajectory with the initial frame; a replaced run's checkpoint removed (it is not this run's)."""
        self.writer = HDF5Reporter(self.trajectory, self.report_interval, self.msys, overwrite=overwrite,
                                   parameters=self.parameters)
        self.writer.report(self.simulation, self.simulation.context.getState(getPositions=True,
                                                                             getVelocities=True))
        if self.chk_path is not None and self.chk_path.exists():
            self.chk_path.unlink()

    def load(self) -> Checkpoint:
        """The verified checkpoint, its state loaded into the context; no file opened for writing."""
        parameters = _json_normal(self.parameters)
        chk, first_step = verify_resume(self.chk_path, self.trajectory, self.n_steps, self.report_interval,
                                        parameters, int(self.msys.n_spheres), parameters.get("scene"))
        try:
            self.simulation.context.loadCheckpoint(chk.state)
        except openmm.OpenMMException as error:
            first = (str(error).strip().splitlines() or [type(error).__name__])[0]
            raise InputError(f"--resume: the state in {self.chk_path} does not load into this run's system "
                             f"({first}); start the run again with --overwrite") from None
        # The state keeps its own step count and time: they must be the checkpoint's (time_s is the state's time
        # as a float through JSON, exact; the tolerance only absorbs a different unit conversion order).
        state_step = self.simulation.currentStep - (first_step or 0)
        if (first_step is not None and state_step != chk.step) or not math.isclose(self.simulation.time, chk.time_s,
                                                                                    rel_tol=1e-12, abs_tol=1e-300):
            raise InputError(f"--resume: checkpoint {self.chk_path} says step {chk.step} at t = {chk.time_s:.6g} s, "
                             f"its state is at step {state_step}, t = {self.simulation.time:.6g} s; start the run "
                             f"again with --overwrite")
        return chk

    def resume(self) -> None:
        """Load the checkpoint into the simulation and cut the file back to it, once every check passed.

        Every check reads only (:func:`verify_resume`: the checkpoint's checksum, this
        run's spheres, length and parameters, the trajectory's frames and the last frame's digest), and the state
        goes into the context before the trajectory is opened for writing: a refused resume changes no file.
        """
        chk = self.load()
        file = MagnetTrajectoryFile(self.trajectory, "a")
        try:
            file.truncate(chk.frames)                 # frames written after the checkpoint are written again
            self.writer = HDF5Reporter(file, self.report_interval, self.msys, parameters=self.parameters)
        except BaseException:
            file.close()
            raise
        extra = dict(chk.extra or {})
        self.origin = self.simulation.currentStep - chk.step
        self.first_step, self.stopped, self.previous_wall = chk.step, chk.status == "stopped_early", chk.wall_seconds
        self.initial_total, self.limit = extra.get("initial_total"), extra.get("energy_limit")
        for name, value in (extra.get("stop_state") or {}).items():
            if self.stop_rule is not None:
                setattr(self.stop_rule, name, value)  # a stop rule's history (the cylinder's stall clock) goes on

    # ------------------------------------------------------------------ the reporters
    def reporters(self, progress, description, energy_rise_limit) -> list:
        end = self.simulation.currentStep + (self.n_steps - self.done)
        energy_limit = self.limit

        def diverged(simulation, total):
            return (f"the integration diverged at t = {simulation.time:.6g} s (step {self.done}): the total energy "
                    f"rose from {self.initial_total:.6g} J to {total:.6g} J; {DIVERGENCE_ADVICE} (dt now "
                    f"{simulation.dt} s); "
                    f"{_diagnosis(simulation, self.initial_total, energy_limit, energy_rise_limit)}; "
                    f"frames written so far are kept")

        reporters = [] if self.writer is None else [self.writer]
        reporters.append(EnergyRiseReporter(self.chunk, end, self.initial_total, self.limit, diverged))
        if self.stop_rule is not None:
            self.stopper = StopRuleReporter(self.stop_rule, self.chunk, end)
            self.stopper.stopped = self.stopped
            reporters.append(self.stopper)
        if self.chk_path is not None and self.writer is not None:
            self.checkpointer = CheckpointReporter(self.chk_path, self.report_interval, self.snapshot,
                                                   self.options.checkpoint_interval, self.options.checkpoint_written)
            reporters.append(self.checkpointer)
        if progress and self.done < self.n_steps and not self.stopped:
            reporters.append(ProgressReporter(self.n_steps - self.done, max(1, self.n_steps // 200),
                                              description=description))
        return reporters

    @property
    def stopped(self) -> bool:
        return self._stopped or (self.stopper is not None and self.stopper.stopped)

    @stopped.setter
    def stopped(self, value: bool) -> None:
        self._stopped = bool(value)

    # ------------------------------------------------------------------ checkpoints and endings
    def snapshot(self, simulation, status: str) -> Checkpoint:
        """The run's place now, for a checkpoint."""
        extra = {"initial_total": self.initial_total, "energy_limit": self.limit,
                 "cwd": self.options.cwd or os.getcwd()}
        if self.stop_rule is not None:
            extra["stop_state"] = _plain_state(self.stop_rule)
        if status == "running" and self.stopped:
            status = "stopped_early"
        parameters = _json_normal(self.parameters)
        frames = self.writer.frames_on_disk
        return Checkpoint(step=self.done, frames=frames, n_steps=self.n_steps,
                          report_interval=self.report_interval, time_s=simulation.time, status=status,
                          parameters=parameters, command=self.options.command,
                          wall_seconds=self.wall(), state=simulation.context.createCheckpoint(), extra=extra,
                          n_spheres=int(self.msys.n_spheres), scene=parameters.get("scene"),
                          frame_digest=self.writer.frame_digest(frames - 1))

    def save(self, status: str) -> None:
        if self.checkpointer is not None:
            self.checkpointer.save(self.simulation, status, sync=True)

    def record(self, status: str, message: str) -> None:
        if self.writer is not None and self.writer.is_open:
            self.writer.record_status({"status": status, "step": self.done, "n_steps": self.n_steps,
                                       "message": message})

    def interrupted(self, signum) -> None:
        """SIGINT or SIGTERM: checkpoint, record, raise :class:`RunInterrupted`."""
        self.save("interrupted")
        message = f"interrupted at step {self.done} of {self.n_steps} by {signal.Signals(signum).name}"
        self.record("interrupted", message)
        directory = Path(self.trajectory).parent if self.trajectory is not None else None
        raise RunInterrupted(message, signum, self.done, self.n_steps, directory)

    def finish(self) -> None:
        status = "stopped_early" if self.stopped else "complete"
        self.save(status)
        self.record(status, f"{'stopped early' if self.stopped else 'complete'} at step {self.done} of "
                            f"{self.n_steps}")

    def wall(self) -> float:
        return self.previous_wall + time.perf_counter() - self.clock

    def timing(self) -> dict:
        wall = self.wall()
        timing = {"wall_seconds": wall, "steps": self.done,
                  "steps_per_second": self.done / wall if wall > 0 else math.inf, "stopped_early": self.stopped}
        if self.first_step:
            timing["resumed_at_step"] = self.first_step
        if self.writer is not None:
            with MagnetTrajectoryFile(self.writer.path, "a") as file:
                file.write_run_timing(timing)
        return timing


def _plain_state(stop) -> dict:
    """The plain attributes (numbers, strings, booleans, None) of a stop rule: its history, for a checkpoint."""
    return {name: value for name, value in getattr(stop, "__dict__", {}).items()
            if isinstance(value, (bool, int, float, str, type(None))) and not name.startswith("__")}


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


def prepare_output_directory(directory, overwrite: bool = False, options: RunOptions | None = None) -> Path:
    """Create ``directory``; refuse to clobber an earlier run's trajectories (any ``.h5`` below it) unless
    ``overwrite``.

    A directory that ``options.resume`` (the command line's ``--resume``) names is returned as it is. With
    ``overwrite`` from the command line (``options.command`` set), the earlier run is moved aside (``.NAME.replaced-PID`` beside it) and put back if the new run
    fails before its first checkpoint (:class:`~omm_magnets.checkpoint.RunOptions`); it is deleted once the new
    run has one.
    """
    text = os.fspath(directory)
    if not text.strip():
        raise InputError("--out must be a directory name, got ''")
    directory = Path(directory)
    options = options if options is not None else RunOptions()
    if options.validate_only:
        raise Validated(directory)
    if options.covers(directory):
        if not directory.is_dir():
            raise InputError(f"--resume: {directory} is not a directory")
        return directory
    if directory.exists() and not directory.is_dir():
        raise InputError(f"--out: {directory} exists and is not a directory; choose a directory name")
    earlier = sorted(directory.rglob("*.h5")) if directory.is_dir() else []
    if earlier and not overwrite:
        scene = options.command[1] if options.command and len(options.command) > 1 else None
        advice = restart_advice(directory, scene)
        replace = "; or replace it with --overwrite" if advice.startswith("resume") else ""
        raise InputError(f"--out: {directory} already holds a run ({earlier[0].relative_to(directory)}): "
                         f"{advice}{replace}, or choose another directory")
    try:
        if earlier and options.command is not None and not _holds_cwd(directory):
            aside = directory.parent / f".{directory.name}.replaced-{os.getpid()}"
            shutil.rmtree(aside, ignore_errors=True)
            os.replace(directory, aside)
            options.aside = (aside, directory)
        writable_directory("--out", directory, options.created if options.aside is None else None)
    except InputError:
        if options.aside is not None:
            options.restore_aside()
        raise
    return directory


def writable_directory(option: str, directory, created: list | None = None) -> Path:
    """Make ``directory`` (and its parents) and check that a file can be written in it; an :class:`InputError`
    naming ``option`` otherwise. The topmost directory it made is appended to ``created``."""
    directory = Path(directory)
    top = None
    if not directory.exists():
        top = directory
        while top.parent != top and not top.parent.exists():
            top = top.parent
    try:
        directory.mkdir(parents=True, exist_ok=True)
        if top is not None and created is not None:
            created.append(top)
        probe = tempfile.NamedTemporaryFile(dir=directory, prefix=".write-test.")
        probe.close()
    except OSError as error:
        if top is not None and top.exists():
            shutil.rmtree(top, ignore_errors=True)
        raise InputError(f"{option}: cannot write to {directory}: {error.strerror or error}") from None
    return directory


def _holds_cwd(directory: Path) -> bool:
    """Whether ``directory`` is the working directory or one above it (which cannot be moved aside)."""
    try:
        Path.cwd().resolve().relative_to(directory.resolve())
    except ValueError:
        return False
    return True
