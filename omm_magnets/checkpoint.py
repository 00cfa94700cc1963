"""Checkpoints of a run: the OpenMM context (integrator state included) and the run's place in its trajectory.

A checkpoint is one file beside the trajectory, ``trajectory.h5`` -> ``trajectory.checkpoint``: a first line of
JSON (the step, the frames written up to it, the requested length, the report interval, the run's parameters, the
command line that started it) and then the bytes of ``Context.createCheckpoint()``. It is written atomically (a
temporary file in the same directory, fsync, rename), so a run killed at any moment leaves the previous checkpoint
or the new one, never half of one.

``Context.createCheckpoint`` carries positions, velocities, time, step count, context parameters and the
integrator's own state: the CustomIntegrator's global and per-DOF variables, and for the native
``MagnetRigidDipoleIntegrator`` (which keeps no state between steps beyond positions and velocities) the same
particle state; both round-trip bit for bit on Reference and CPU (tests/test_robustness.py).

The process-wide :data:`run_options` (a :class:`RunOptions`) carry what the command line asked for (resume a
directory, checkpoint interval, the command itself, an old run moved aside by ``--overwrite``) to
:func:`~omm_magnets.simulation.integrate` and :func:`~omm_magnets.simulation.prepare_output_directory`, so every
run script that goes through them gets checkpoints and ``--resume`` without passing anything itself.

This module imports nothing of the package above :mod:`omm_magnets.errors`, so it sits in the I/O layer or below.
"""
from __future__ import annotations

import contextvars
import dataclasses
import json
import os
import shutil
import tempfile
from pathlib import Path

from .errors import InputError
from .jsontypes import plain

__all__ = ["CHECKPOINT_SUFFIX", "Checkpoint", "RunOptions", "checkpoint_path", "read_checkpoint",
           "write_checkpoint", "run_options", "current_run_options"]

CHECKPOINT_SUFFIX = ".checkpoint"
CHECKPOINT_FORMAT = "omm-magnets-checkpoint"
CHECKPOINT_VERSION = 1
#: Default wall-clock seconds between checkpoints (and one at the end of every run, and on SIGINT/SIGTERM).
DEFAULT_CHECKPOINT_INTERVAL = 60.0


@dataclasses.dataclass
class Checkpoint:
    """The run's place: ``step`` done of ``n_steps``, ``frames`` frames in the trajectory up to and including it."""

    step: int
    frames: int
    n_steps: int
    report_interval: int
    time_s: float
    status: str                    # "running", "interrupted", "stopped_early", "complete"
    parameters: dict
    command: list | None
    wall_seconds: float
    state: bytes                   # Context.createCheckpoint()
    extra: dict = dataclasses.field(default_factory=dict)   # the divergence test's reference energy and limit

    @property
    def complete(self) -> bool:
        return self.status in ("complete", "stopped_early")


def checkpoint_path(trajectory) -> Path:
    """The checkpoint file of a trajectory: ``run/trajectory.h5`` -> ``run/trajectory.checkpoint``."""
    return Path(trajectory).with_suffix(CHECKPOINT_SUFFIX)


def write_checkpoint(path, checkpoint: Checkpoint) -> None:
    """Write ``checkpoint`` to ``path`` atomically (temporary file in the same directory, fsync, rename)."""
    path = Path(path)
    meta = {key: value for key, value in dataclasses.asdict(checkpoint).items() if key != "state"}
    meta.update(format=CHECKPOINT_FORMAT, version=CHECKPOINT_VERSION, state_bytes=len(checkpoint.state))
    header = json.dumps(plain(meta), sort_keys=True, default=str).encode("utf-8")
    handle, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(header + b"\n")
            stream.write(checkpoint.state)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_checkpoint(path) -> Checkpoint:
    """Read a checkpoint written by :func:`write_checkpoint`; an :class:`InputError` naming the file otherwise."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as error:
        raise InputError(f"--resume: cannot read checkpoint {path}: {error.strerror or error}") from None
    line, _, state = data.partition(b"\n")
    try:
        meta = json.loads(line)
    except ValueError:
        meta = None
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        raise InputError(f"--resume: {path} is not an omm-magnets checkpoint")
    if meta.get("state_bytes") != len(state):
        raise InputError(f"--resume: checkpoint {path} is truncated ({len(state)} of {meta.get('state_bytes')} "
                         f"bytes)")
    fields = {f.name for f in dataclasses.fields(Checkpoint)} - {"state"}
    return Checkpoint(state=state, **{key: meta[key] for key in fields if key in meta})


# ---------------------------------------------------------------------------------------------------- run options
@dataclasses.dataclass
class RunOptions:
    """What the command line asked of the runs of this process.

    ``resume``: the directory being resumed (None for a new run). ``checkpoint_interval``: wall seconds between
    checkpoints. ``command``: the (config-expanded) command line, kept in every checkpoint so that
    ``--resume DIR`` alone can rebuild the run. ``aside``: (moved-aside old run, its original path) while a run
    started with ``--overwrite`` has not yet written its first checkpoint.
    """

    resume: Path | None = None
    checkpoint_interval: float = DEFAULT_CHECKPOINT_INTERVAL
    command: list | None = None
    aside: tuple | None = None
    force: bool = False
    cwd: str | None = None

    def covers(self, path) -> bool:
        """Whether ``path`` lies in the directory being resumed."""
        if self.resume is None:
            return False
        try:
            Path(path).resolve().relative_to(Path(self.resume).resolve())
        except ValueError:
            return False
        return True

    def discard_aside(self) -> None:
        """The new run has a checkpoint (or finished): delete the old run moved aside by ``--overwrite``."""
        if self.aside is not None:
            shutil.rmtree(self.aside[0], ignore_errors=True)
            self.aside = None

    def restore_aside(self) -> bool:
        """The new run failed before its first checkpoint: put the old run back where it was."""
        if self.aside is None:
            return False
        old, original = self.aside
        shutil.rmtree(original, ignore_errors=True)
        os.replace(old, original)
        self.aside = None
        return True


_RUN_OPTIONS: contextvars.ContextVar = contextvars.ContextVar("omm_magnets_run_options", default=None)


def current_run_options() -> RunOptions:
    """The run options in force (defaults when no command line set any)."""
    options = _RUN_OPTIONS.get()
    if options is None:
        options = RunOptions()
        _RUN_OPTIONS.set(options)
    return options


class run_options:
    """Context manager setting the :class:`RunOptions` of the runs inside it (used by the command line)."""

    def __init__(self, options: RunOptions):
        self.options = options
        self._token = None

    def __enter__(self) -> RunOptions:
        self._token = _RUN_OPTIONS.set(self.options)
        return self.options

    def __exit__(self, *exc_info):
        _RUN_OPTIONS.reset(self._token)
