"""Checkpoints of a run: the OpenMM context (integrator state included) and the run's place in its trajectory.

A checkpoint is one file beside the trajectory, ``trajectory.h5`` -> ``trajectory.checkpoint``: a first line of
JSON (the step, the frames written up to it, the requested length, the report interval, the run's parameters, the
command line that started it, the scene and sphere count, the SHA-256 of the last frame it counts) and then the
bytes of ``Context.createCheckpoint()``. It is written atomically (a temporary file in the same directory, fsync,
rename), so a run killed at any moment leaves the previous checkpoint or the new one, never half of one.

It is verified when read (:func:`read_checkpoint`): the JSON line carries ``sha256``, the SHA-256 of the rest of
that line (the canonical JSON of every other field) and of the state bytes, so one flipped or missing byte anywhere
is refused; every field is checked for its type and range (``0 <= step <= n_steps``, frames that the step can have
written). :func:`omm_magnets.simulation.verify_resume` then checks the checkpoint against the run about to resume
and its trajectory, reading only: the sphere count and scene, the length and report interval, the parameters, the
frames on disk, the step of the last frame it counts and that frame's SHA-256. A checkpoint of format 1 (before
checksums) is refused: it cannot be verified, and resuming it unverified could continue another run's state
without a word.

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
import hashlib
import json
import math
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
#: 2: with ``sha256``, ``n_spheres``, ``scene`` and ``frame_digest`` (format 1, without them, is refused)
CHECKPOINT_VERSION = 2
STATUSES = ("running", "interrupted", "stopped_early", "complete")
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
    n_spheres: int | None = None   # the run's spheres, and its scene: checked before its trajectory is opened
    scene: str | None = None
    frame_digest: str | None = None   # SHA-256 of frame ``frames - 1`` (MagnetTrajectoryFile.frame_digest)

    @property
    def complete(self) -> bool:
        return self.status in ("complete", "stopped_early")


def checkpoint_path(trajectory) -> Path:
    """The checkpoint file of a trajectory: ``run/trajectory.h5`` -> ``run/trajectory.checkpoint``."""
    return Path(trajectory).with_suffix(CHECKPOINT_SUFFIX)


def _canonical(meta: dict) -> bytes:
    """The JSON line of ``meta`` (without its ``sha256``), byte for byte as written and as re-made when read."""
    return json.dumps(meta, sort_keys=True, allow_nan=True).encode("utf-8")


def _digest(line: bytes, state: bytes) -> str:
    return hashlib.sha256(line + b"\n" + state).hexdigest()


def write_checkpoint(path, checkpoint: Checkpoint, sync: bool = True) -> None:
    """Write ``checkpoint`` to ``path`` atomically (temporary file in the same directory, fsync, rename), with the
    SHA-256 of its fields and state.

    ``sync=False`` skips the fsync: the rename alone is atomic against the death of the process (SIGKILL, a
    crash), whose written data the operating system keeps; only a crash of the machine itself needs the fsync
    (the frames' own HDF5 flushes are not synced either).
    """
    path = Path(path)
    meta = {key: value for key, value in dataclasses.asdict(checkpoint).items() if key != "state"}
    meta.update(format=CHECKPOINT_FORMAT, version=CHECKPOINT_VERSION, state_bytes=len(checkpoint.state))
    # through JSON once, so that the line hashed is the line a reader re-makes from what it parses
    meta = json.loads(json.dumps(plain(meta), sort_keys=True, default=str))
    meta["sha256"] = _digest(_canonical(meta), checkpoint.state)
    header = _canonical(meta)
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


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


#: Each field of the JSON line: (what it must be, the test).
_FIELDS = {
    "step": ("an integer >= 0", lambda v: _is_int(v) and v >= 0),
    "frames": ("an integer >= 1", lambda v: _is_int(v) and v >= 1),
    "n_steps": ("an integer >= 1", lambda v: _is_int(v) and v >= 1),
    "report_interval": ("an integer >= 1", lambda v: _is_int(v) and v >= 1),
    "time_s": ("a finite number", lambda v: _is_number(v) and math.isfinite(v)),
    "status": (f"one of {', '.join(STATUSES)}", lambda v: v in STATUSES),
    "parameters": ("an object", lambda v: isinstance(v, dict)),
    "command": ("a list of strings or null", lambda v: v is None or (isinstance(v, list)
                                                                     and all(isinstance(a, str) for a in v))),
    "wall_seconds": ("a finite number >= 0", lambda v: _is_number(v) and math.isfinite(v) and v >= 0),
    # the divergence test's reference (absent: measured again from the state), a stop rule's history, the cwd
    "extra": ("an object whose initial_total and energy_limit are finite numbers", lambda v: isinstance(v, dict)
              and all(v.get(k) is None or (_is_number(v[k]) and math.isfinite(v[k]))
                      for k in ("initial_total", "energy_limit"))
              and isinstance(v.get("stop_state") or {}, dict) and isinstance(v.get("cwd") or "", str)),
    # null only in a checkpoint written from Python without a run (verify_resume refuses it for a resume)
    "n_spheres": ("an integer >= 1 or null", lambda v: v is None or (_is_int(v) and v >= 1)),
    "scene": ("a string or null", lambda v: v is None or isinstance(v, str)),
    "frame_digest": ("a SHA-256 in hex or null", lambda v: v is None or (isinstance(v, str) and len(v) == 64
                                                                          and all(c in "0123456789abcdef"
                                                                                  for c in v))),
}


def read_checkpoint(path) -> Checkpoint:
    """Read and verify a checkpoint written by :func:`write_checkpoint`: its format, its SHA-256 over the fields
    and the state, each field's type and range; an :class:`InputError` of one line naming the file and what is
    wrong otherwise."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as error:
        raise InputError(f"--resume: cannot read checkpoint {path}: {error.strerror or error}") from None
    line, _, state = data.partition(b"\n")
    try:
        meta = json.loads(line)
    except (ValueError, RecursionError):
        meta = None
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        raise InputError(f"--resume: {path} is not an omm-magnets checkpoint (damaged, or another kind of file); "
                         f"start the run again with --overwrite")
    version = meta.get("version")
    if version != CHECKPOINT_VERSION:
        why = ("written by an older omm-magnets (checkpoint format 1, without a checksum) and cannot be verified"
               if version == 1 else f"of an unknown checkpoint format version {version!r} (this omm-magnets "
                                    f"reads version {CHECKPOINT_VERSION})")
        raise InputError(f"--resume: checkpoint {path} is {why}; start the run again with --overwrite (its "
                         f"trajectory stays readable by analyze)")
    recorded = meta.pop("sha256", None)
    if not isinstance(recorded, str) or recorded != _digest(_canonical(meta), state):
        size = meta.get("state_bytes")
        cut = (f" (truncated: {len(state)} of {size} state bytes)" if _is_int(size) and len(state) < size else "")
        raise InputError(f"--resume: checkpoint {path} is damaged: its SHA-256 does not match its contents{cut}; "
                         f"start the run again with --overwrite")
    for name, (allowed, valid) in _FIELDS.items():
        if name not in meta or not valid(meta[name]):
            raise InputError(f"--resume: checkpoint {path} is damaged: field {name!r} must be {allowed}, got "
                             f"{meta.get(name, 'nothing')!r:.80}; start the run again with --overwrite")
    if meta.get("state_bytes") != len(state):
        raise InputError(f"--resume: checkpoint {path} is damaged ({len(state)} state bytes, "
                         f"{meta.get('state_bytes')!r} recorded); start the run again with --overwrite")
    step, frames, interval = meta["step"], meta["frames"], meta["report_interval"]
    if step > meta["n_steps"]:
        raise InputError(f"--resume: checkpoint {path} is damaged: step {step} is beyond the run's "
                         f"{meta['n_steps']} steps; start the run again with --overwrite")
    if frames > step // interval + 2:
        raise InputError(f"--resume: checkpoint {path} is damaged: {frames} frames cannot have been written in "
                         f"{step} steps at a frame every {interval}; start the run again with --overwrite")
    fields = {f.name for f in dataclasses.fields(Checkpoint)} - {"state"}
    return Checkpoint(state=state, **{key: meta[key] for key in fields if key in meta})


def restart_advice(directory, scene: str | None = None) -> str:
    """What to do with the stopped run in ``directory``, said alike by ``run --resume``, ``analyze`` and a plain
    rerun: resume it when it holds a readable checkpoint beside its trajectory, else start it again."""
    directory = Path(directory)
    found = sorted(directory.rglob(f"*{CHECKPOINT_SUFFIX}")) if directory.is_dir() else []
    readable = []
    for path in found:
        try:
            read_checkpoint(path)
        except InputError:
            continue
        readable.append(path)
    if any(path.with_suffix(".h5").exists() for path in readable[:1]):
        return f"resume it with: omm-magnets run {scene or 'SCENE'} --resume {directory}"
    why = ("its checkpoint has no trajectory beside it" if readable else
           "its checkpoint is damaged or of an older format" if found else "it stopped before its first frame")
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
