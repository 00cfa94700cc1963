"""OpenMM reporters: an HDF5 trajectory writer that stops a diverged run cleanly, a checkpoint with every frame, the
energy check that catches a divergence, a stop rule's check and a progress bar.

Both follow OpenMM's reporter protocol: ``simulation.reporters.append(reporter)``; OpenMM calls
``describeNextReport(simulation)`` (answered in the dict form of OpenMM >= 8.1: ``steps``, ``periodic``,
``include``) and then ``report(simulation, state)`` every ``reportInterval`` steps.

The particle layout read from the simulation is the engine's: sphere centres at ``magnet_system.centre_indices``
(position in mm, velocity in mm/ms = m/s) and orientation particles at ``magnet_system.orientation_indices``
(position = unit dipole vector, velocity slot = angular velocity in rad/ms); any further particles are ignored.
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np
from openmm import unit
from tqdm import tqdm

from .checkpoint import write_checkpoint
from .errors import InputError, SimulationDiverged
from .trajectory import MagnetTrajectoryFile
from .units import OMM_LENGTH, OMM_TIME, OMM_VELOCITY

__all__ = ["HDF5Reporter", "CheckpointReporter", "EnergyRiseReporter", "StopRuleReporter", "ProgressReporter"]


def _check_interval(report_interval) -> int:
    if not (isinstance(report_interval, (int, np.integer)) and report_interval >= 1):
        raise InputError(f"reportInterval must be an integer >= 1 (steps), got {report_interval!r}")
    return int(report_interval)


def _steps_to_next_report(simulation, interval: int) -> int:
    return interval - simulation.currentStep % interval


def _steps_to_check(simulation, interval: int, end_step: int) -> int:
    """Steps to the next multiple of ``interval`` or to ``end_step``, whichever comes first (a large number past
    the end: no more reports)."""
    step = simulation.currentStep
    if step >= end_step:
        return 2**62
    return min(interval - step % interval, end_step - step)


def _no_state(steps: int) -> dict:
    return {"steps": steps, "periodic": False, "include": []}


class HDF5Reporter:
    """Write sphere centres, dipoles, velocities, spins and energies to an omm-magnets trajectory file.

    Parameters
    ----------
    file : str, path-like or MagnetTrajectoryFile
        Output ``.h5`` path, or a :class:`MagnetTrajectoryFile` opened for writing (the reporter then owns it
        and closes it).
    reportInterval : int
        Steps between frames (>= 1).
    magnet_system : MagnetSystem, optional
        The engine's description of the system; defaults to ``simulation.magnet_system`` at the first report.
    mode : {"w", "a"}
        ``"w"`` starts a new file; ``"a"`` appends to an existing trajectory of the same spheres (resumed run).
    overwrite : bool
        In mode ``"w"``, replace an existing file.
    compress : bool
        zlib-compress the datasets (see :class:`MagnetTrajectoryFile`).
    parameters : dict, optional
        The run's parameters for the file's header (default: ``magnet_system.parameters``).

    Notes
    -----
    Each frame is flushed to disk as it is written (about 0.4 ms a frame for 25 to 400 spheres, uncompressed). When a reported position, velocity, dipole or energy is not
    finite, the reporter closes the file (keeping every earlier frame) and raises
    :class:`~omm_magnets.errors.SimulationDiverged` naming the quantity, the sphere, the time and what to change.
    """

    def __init__(self, file, reportInterval, magnet_system=None, mode: str = "w", overwrite: bool = False,
                 compress: bool = False, parameters: dict | None = None):
        self._interval = _check_interval(reportInterval)
        if isinstance(file, MagnetTrajectoryFile):
            if file.mode not in ("w", "a"):
                raise InputError(f"HDF5Reporter needs a trajectory file opened with mode 'w' or 'a', "
                                 f"got mode={file.mode!r}")
            self._file = file
        else:
            if mode not in ("w", "a"):
                raise InputError(f"mode must be 'w' or 'a', got {mode!r}")
            self._file = MagnetTrajectoryFile(file, mode, overwrite=overwrite, compress=compress)
        self.path = self._file.path
        self._magnet_system = None
        self._parameters = parameters
        self._frames_written = 0
        if magnet_system is not None:   # header now, so even a run that fails before its first frame leaves one
            try:
                self._use_system(magnet_system)
            except Exception:
                self._file.close()
                raise

    # ------------------------------------------------------------------ OpenMM reporter protocol
    def describeNextReport(self, simulation):
        """Steps to the next frame and what the State must contain (OpenMM's dict form)."""
        return {
            "steps": _steps_to_next_report(simulation, self._interval),
            # never wrap: orientation particles live near the origin and must stay unit vectors
            "periodic": False,
            # no "energy": the State's energy sums every force group, the auxiliary dissipation groups included
            # (their "energies" are not physical), and would cost a force evaluation; physical energies come from
            # magnet_system.energies, one group at a time
            "include": ["positions", "velocities"],
        }

    def report(self, simulation, state) -> None:
        """Write one frame from ``state``; raise :class:`SimulationDiverged` on a non-finite value."""
        if not self._file.is_open:
            raise InputError(f"HDF5Reporter for {self.path!r} is closed")
        system = self._system(simulation)
        frame = self._frame_from_state(simulation, state, system)
        problem = _first_non_finite(frame)
        if problem is not None:
            self._diverged(simulation, frame, problem)
        self._file.write(**frame)
        self._frames_written += 1

    # ------------------------------------------------------------------ helpers
    def _system(self, simulation):
        if self._magnet_system is None:
            system = getattr(simulation, "magnet_system", None)
            if system is None:
                raise InputError("HDF5Reporter needs magnet_system (or a simulation with .magnet_system)")
            if self._parameters is None and hasattr(simulation, "run_parameters"):
                self._parameters = simulation.run_parameters()        # the system's parameters and dt
            self._use_system(system)
        return self._magnet_system

    def _use_system(self, system) -> None:
        """Adopt ``system``: write the file's header, or check that an appended file holds the same spheres."""
        if not self._file.has_header:
            parameters = dict(self._parameters if self._parameters is not None
                              else getattr(system, "parameters", {}) or {})
            self._file.write_header(int(system.n_spheres), system.units, parameters)
        elif self._file.n_spheres != int(system.n_spheres):
            raise InputError(f"cannot append a system of {system.n_spheres} spheres to {self.path!r}, "
                             f"which holds {self._file.n_spheres}")
        self._magnet_system = system

    @staticmethod
    def _frame_from_state(simulation, state, system) -> dict:
        centres = np.asarray(system.centre_indices, dtype=int)
        orientations = np.asarray(system.orientation_indices, dtype=int)
        positions = state.getPositions(asNumpy=True).value_in_unit(unit.nanometer)   # internal mm
        velocities = state.getVelocities(asNumpy=True).value_in_unit(unit.nanometer / unit.picosecond)
        energies = {name: float(value) for name, value in system.energies(simulation.context).items()}
        return {
            "time": state.getTime().value_in_unit(unit.picosecond) * OMM_TIME,        # ms -> s
            "positions": positions[centres] * OMM_LENGTH,                               # mm -> m
            "directions": positions[orientations],
            "velocities": velocities[centres] * OMM_VELOCITY,                          # mm/ms -> m/s
            "angular_velocities": velocities[orientations] / OMM_TIME,                 # rad/ms -> rad/s
            "energies": energies,
            "step": int(simulation.currentStep),
        }

    def _diverged(self, simulation, frame: dict, problem: str):
        time = frame["time"]
        dt_s = simulation.integrator.getStepSize().value_in_unit(unit.picosecond) * OMM_TIME
        n_saved = self._file.n_frames
        last = ""
        if n_saved:
            last = f", the last at t = {self._file.last_time:.6g} s"
        self.close()
        raise SimulationDiverged(
            f"simulation diverged: {problem} at t = {time:.6g} s (step {frame['step']}). "
            f"{n_saved} frame(s) before it are saved in {self.path}{last}. "
            f"Use a smaller time step (now {dt_s:.3g} s) or a softer contact stiffness."
        )

    def close(self) -> None:
        """Flush and close the trajectory file (safe to call twice)."""
        self._file.close()

    @property
    def frames_written(self) -> int:
        """Frames written by this reporter."""
        return self._frames_written

    def frame_digest(self, index: int) -> str:
        """SHA-256 of frame ``index`` of the file (:meth:`MagnetTrajectoryFile.frame_digest`)."""
        return self._file.frame_digest(index)

    @property
    def frames_on_disk(self) -> int:
        """Frames in the file (a resumed run's earlier frames included)."""
        return self._file.n_frames

    @property
    def is_open(self) -> bool:
        return self._file.is_open

    def record_status(self, status: dict) -> None:
        """Record how the run ended in the file (``MagnetTrajectoryFile.run_status``) and flush."""
        self._file.write_run_status(status)

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()


def _first_non_finite(frame: dict) -> str | None:
    """Describe the first non-finite value of a frame ("position of sphere 3 is nan"), or None."""
    labels = {
        "positions": "position (m)",
        "directions": "dipole direction",
        "velocities": "velocity (m/s)",
        "angular_velocities": "angular velocity (rad/s)",
    }
    for name, label in labels.items():
        values = frame[name]
        bad = ~np.all(np.isfinite(values), axis=1)
        if bad.any():
            sphere = int(np.flatnonzero(bad)[0])
            return (f"the {label} of sphere {sphere} (of {values.shape[0]}) is {values[sphere].tolist()}"
                    + (f" and {int(bad.sum()) - 1} more sphere(s)" if bad.sum() > 1 else ""))
    for name, value in frame["energies"].items():
        if not math.isfinite(value):
            return f"the {name} energy is {value} J"
    return None


class CheckpointReporter:
    """Write a checkpoint after every frame: ``snapshot(simulation) -> Checkpoint`` (the run's place, made by
    :func:`~omm_magnets.simulation.integrate`) goes to ``path`` atomically.

    Listed after the :class:`HDF5Reporter` of the same interval, so the checkpoint counts the frame of its step;
    a process killed between the two leaves the previous checkpoint, and the resumed run cuts the extra frame.

    Parameters
    ----------
    path : path-like
        The checkpoint file (:func:`~omm_magnets.checkpoint.checkpoint_path` of the trajectory).
    reportInterval : int
        Steps between checkpoints (the trajectory's frame interval).
    snapshot : callable
        ``snapshot(simulation) -> Checkpoint``.
    min_wall_seconds : float
        Skip a checkpoint until this many wall seconds have passed since the last one (0: every frame).
    on_written : callable, optional
        Called after each checkpoint (the command line discards an old run moved aside by ``--overwrite``).
    """

    def __init__(self, path, reportInterval, snapshot, min_wall_seconds: float = 0.0, on_written=None):
        self.path = path
        self._interval = _check_interval(reportInterval)
        self._snapshot = snapshot
        self._min_wall = float(min_wall_seconds)
        self._on_written = on_written
        self._last = None
        self.written = 0

    def describeNextReport(self, simulation):
        return _no_state(_steps_to_next_report(simulation, self._interval))

    def report(self, simulation, state) -> None:
        now = time.perf_counter()
        if self._last is not None and now - self._last < self._min_wall:
            return
        self.save(simulation)

    def save(self, simulation, status: str = "running", sync: bool = False) -> None:
        """Write a checkpoint now (``sync``: fsync it, for the last one of a run)."""
        write_checkpoint(self.path, self._snapshot(simulation, status), sync=sync)
        self._last = time.perf_counter()
        self.written += 1
        if self._on_written is not None:
            self._on_written()

    def close(self) -> None:
        pass


class EnergyRiseReporter:
    """Raise :class:`~omm_magnets.errors.SimulationDiverged` when the total energy is not finite or rose by more
    than ``limit`` above ``initial_total`` (J): every force is conservative or dissipative, so the total can only
    fall, and a rise means the integration is unstable.

    Checked every ``reportInterval`` steps and at ``end_step``; ``message(simulation, total) -> str`` says what
    diverged and what to change (the run's diagnosis).
    """

    def __init__(self, reportInterval, end_step: int, initial_total: float, limit: float, message):
        self._interval = _check_interval(reportInterval)
        self._end = int(end_step)
        self.initial_total, self.limit = float(initial_total), float(limit)
        self._message = message

    def describeNextReport(self, simulation):
        return _no_state(_steps_to_check(simulation, self._interval, self._end))

    def report(self, simulation, state) -> None:
        total = simulation.magnet_system.energies(simulation.context)["total"]
        if not math.isfinite(total) or total - self.initial_total > self.limit:
            raise SimulationDiverged(self._message(simulation, total))

    def close(self) -> None:
        pass


class StopRuleReporter:
    """Ask a stop rule ``rule(simulation) -> bool`` every ``reportInterval`` steps and at ``end_step``; once it
    says True, :attr:`stopped` is set and :func:`~omm_magnets.simulation.integrate` ends the run there."""

    def __init__(self, rule, reportInterval, end_step: int):
        self.rule = rule
        self._interval = _check_interval(reportInterval)
        self._end = int(end_step)
        self.stopped = False

    def describeNextReport(self, simulation):
        if self.stopped:
            return _no_state(2**62)
        return _no_state(_steps_to_check(simulation, self._interval, self._end))

    def report(self, simulation, state) -> None:
        self.stopped = bool(self.rule(simulation))

    def close(self) -> None:
        pass


class ProgressReporter:
    """A tqdm progress bar (steps, rate, time left) driven by OpenMM's reporter protocol.

    Parameters
    ----------
    total_steps : int
        Steps the run will take (>= 1); the bar's 100 %.
    reportInterval : int
        Steps between updates (>= 1).
    file : text stream
        Where the bar goes (standard error by default).
    force : bool
        Show the bar even when ``file`` is not a terminal (it is hidden there by default, e.g. in logs).
    description : str
        Label in front of the bar.
    """

    def __init__(self, total_steps, reportInterval, file=None, force: bool = False, description: str = "steps"):

        if not (isinstance(total_steps, (int, np.integer)) and total_steps >= 1):
            raise InputError(f"total_steps must be an integer >= 1, got {total_steps!r}")
        self._interval = _check_interval(reportInterval)
        stream = sys.stderr if file is None else file
        is_tty = bool(getattr(stream, "isatty", lambda: False)())
        self._bar = tqdm(total=int(total_steps), desc=description, unit="step", file=stream,
                         disable=not (force or is_tty), dynamic_ncols=True, smoothing=0.1)
        self._total = int(total_steps)
        self._first_step = None
        self._done = 0

    @property
    def disabled(self) -> bool:
        return bool(self._bar.disable)

    @property
    def n(self) -> int:
        """Steps counted so far (also when the bar is hidden)."""
        return self._done

    def describeNextReport(self, simulation):
        if self._first_step is None:
            self._first_step = simulation.currentStep
        return {"steps": _steps_to_next_report(simulation, self._interval), "periodic": False, "include": []}

    def report(self, simulation, state) -> None:
        done = min(simulation.currentStep - self._first_step, self._total)
        self._bar.update(done - self._done)
        self._done = done
        simulated = state.getTime().value_in_unit(unit.picosecond) * OMM_TIME
        self._bar.set_postfix_str(f"t = {simulated:.4g} s", refresh=False)
        if done >= self._total:
            self.close()

    def close(self) -> None:
        self._bar.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()
