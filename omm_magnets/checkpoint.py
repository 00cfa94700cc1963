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

A :class:`RunOptions` carries what the command line asked for (resume a directory, checkpoint interval, the
command itself, an old run moved aside by ``--overwrite``, lines to print once the output is ready); the command line
makes one per command and hands it to the run script as ``args.run_options``, which passes it on to
:func:`~omm_magnets.simulation.prepare_output_directory` and :func:`~omm_magnets.simulation.integrate`.

This module imports nothing of the package above :mod:`omm_magnets.errors`, so it sits in the I/O layer or below.
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
from pathlib import Path

from .errors import InputError
from .jsontypes import plain

__all__ = ["CHECKPOINT_SUFFIX", "Checkpoint", "RunOptions", "checkpoint_path", "read_checkpoint",
           "write_checkpoint", "restart_advice", "run_options_of", "Validated"]

CHECKPOINT_SUFFIX = ".checkpoint"
CHECKPOINT_FORMAT = "omm-magnets-checkpoint"
CHECKPOINT_VERSION = 1
#: Default least wall-clock seconds between two checkpoints: 1 s. A checkpoint is always written with the first frame,
#: then with the first frame at least this long after the previous one, at the end and on SIGINT/SIGTERM, so a run
#: killed at any moment after its first frame resumes, redoing at most about a second. One with every frame (0)
#: costs a file rename each (0.8-3 ms on this machine, as much as 100 steps of the default ring: +90 % on its
#: integration); one a second bounds the cost by 0.3 % whatever the frame rate (docs/robustness.md).
DEFAULT_CHECKPOINT_INTERVAL = 1.0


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


def write_checkpoint(path, checkpoint: Checkpoint, sync: bool = True) -> None:
    """Write ``checkpoint`` to ``path`` atomically (temporary file in the same directory, fsync, rename).

    ``sync=False`` skips the fsync: the rename alone is atomic against the death of the process (SIGKILL, a
    crash), whose written data the operating system keeps; only a crash of the machine itself needs the fsync
    (the frames' own HDF5 flushes are not synced either).
    """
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
            if sync:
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


def restart_advice(directory, scene: str | None = None) -> str:
    """What to do with the stopped run in ``directory``, said alike by ``run --resume``, ``analyze`` and a plain
    rerun: resume it when it holds a readable checkpoint beside its trajectory, else start it again."""
    directory = Path(directory)
    found = sorted(directory.rglob(f"*{CHECKPOINT_SUFFIX}")) if directory.is_dir() else []
    usable = False
    for path in found:
        try:
            read_checkpoint(path)
        except InputError:
            continue
        usable = path.with_suffix(".h5").exists()
        break
    if usable:
        return f"resume it with: omm-magnets run {scene or 'SCENE'} --resume {directory}"
    why = "its checkpoint has no trajectory beside it" if found else "it stopped before its first frame"
    return f"it cannot be resumed ({why}): start it again with --overwrite"


# ---------------------------------------------------------------------------------------------------- run options
@dataclasses.dataclass
class RunOptions:
    """What the command line asked of one command's runs, passed to the run script as ``args.run_options``.

    ``resume``: the directory being resumed (None for a new run). ``checkpoint_interval``: least wall seconds
    between two checkpoints (0: one with every frame). ``command``: the (config-expanded) command line, kept in
    every checkpoint so that ``--resume DIR`` alone can rebuild the run. ``aside``: (moved-aside old run, its
    original path) while a run started with ``--overwrite`` has not yet written its first checkpoint. ``force``:
    run beyond the work limit. ``cwd``: the working directory relative inputs resolve in. ``announcements``: lines
    to print once every check passed, so bad input prints only its error. ``validate_only``: check the input and
    stop (:class:`Validated`) where the output directory would be made (a sweep checks every point first).
    ``created``: directories made for the output, removed when bad input is found after them (before a checkpoint).
    """

    resume: Path | None = None
    checkpoint_interval: float = DEFAULT_CHECKPOINT_INTERVAL
    command: list | None = None
    aside: tuple | None = None
    force: bool = False
    cwd: str | None = None
    announcements: list = dataclasses.field(default_factory=list)
    validate_only: bool = False
    created: list = dataclasses.field(default_factory=list)
    checkpointed: bool = False

    def checkpoint_written(self) -> None:
        """A checkpoint of the new run exists: the old run moved aside goes, and the output is kept on failure."""
        self.checkpointed = True
        self.discard_aside()

    def remove_created(self) -> list:
        """Bad input found after the output directory was made (a work limit checked late): remove the
        directories this command created, unless a run in them has a checkpoint; the removed paths."""
        removed = []
        if not self.checkpointed:
            for path in self.created:
                shutil.rmtree(path, ignore_errors=True)
                removed.append(path)
        self.created = []
        return removed

    def covers(self, path) -> bool:
        """Whether ``path`` lies in the directory being resumed."""
        if self.resume is None:
            return False
        try:
            Path(path).resolve().relative_to(Path(self.resume).resolve())
        except ValueError:
            return False
        return True

    def announce(self, message: str) -> None:
        """Print ``message`` once the output directory is ready (:meth:`announce_now`)."""
        self.announcements.append(message)

    def announce_now(self) -> None:
        while self.announcements:
            print(self.announcements.pop(0), flush=True)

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


class Validated(Exception):
    """Raised where the output directory would be made when ``RunOptions.validate_only``: every check passed."""


def run_options_of(args) -> RunOptions:
    """The :class:`RunOptions` the command line attached to parsed ``args`` (fresh defaults when called from Python
    with arguments of its own); made once and kept on ``args``, so every stage of a command shares them."""
    options = getattr(args, "run_options", None)
    if options is None:
        options = RunOptions()
        try:
            args.run_options = options
        except AttributeError:
            pass
    return options
