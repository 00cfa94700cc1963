"""The ``omm-magnets`` console command.

Subcommands are discovered: every module in :mod:`omm_magnets.commands` that defines
``register(subparsers)`` adds its own parser and sets ``func`` (a callable taking the parsed
arguments and returning an exit status).
"""
from __future__ import annotations

import argparse
import datetime
import importlib
import os
import pkgutil
import re
import signal
import sys
import tempfile
import threading
import traceback
from pathlib import Path

from . import __version__, commands
from .arguments import config_tokens, load_config
from .checkpoint import CHECKPOINT_SUFFIX, DEFAULT_CHECKPOINT_INTERVAL, RunOptions, read_checkpoint, restart_advice
from .errors import InputError, OmmMagnetsError
from .runs import scene_modules, scene_parser
from .simulation import RunInterrupted

#: Options of ``run SCENE`` that ``--resume DIR`` accepts beside it (all others come from the run's checkpoint).
RESUME_OPTIONS = {"--no-progress": 0, "--checkpoint-interval": 1, "--force": 0}


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``prog: error: argument --x: ...``, exit 2) and negative numbers in any
    notation (``--radius -1e-3`` is a value, refused by its range, not a missing argument)."""

    NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|nan)$", re.IGNORECASE)

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = self.NEGATIVE_NUMBER

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="omm-magnets",
        description="Simulate assemblies of spherical permanent magnets (rigid dipolar spheres) on OpenMM.",
    )
    parser.add_argument("--version", action="version", version=f"omm-magnets {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        if hasattr(module, "register"):
            module.register(subparsers)
    return parser


def expand_config(argv: list) -> list:
    """Replace ``--config FILE`` of ``run SCENE`` / ``sweep SCENE`` by the file's options, placed before the
    user's own so that any option given on the command line overrides the file."""
    flags = [i for i, a in enumerate(argv) if a == "--config" or a.startswith("--config=")]
    if not flags:
        return argv
    i = flags[-1]
    path = argv[i].split("=", 1)[1] if "=" in argv[i] else (argv[i + 1] if i + 1 < len(argv) else None)
    if path is None:
        raise InputError("--config: expected a file name")
    rest = argv[:i] + argv[i + (1 if "=" in argv[i] else 2):]
    if len(rest) < 2 or rest[0] not in ("run", "sweep") or rest[1] not in scene_modules():
        raise InputError("--config: only 'run SCENE' and 'sweep SCENE' take a scene file")
    config = load_config(path)
    if rest[0] == "run":
        return rest[:2] + config_tokens(scene_parser(rest[1]), config) + rest[2:]
    given = {value.split("=", 1)[0].replace("-", "_") for flag, value in zip(rest, rest[1:]) if flag == "--set"}
    config_tokens(scene_parser(rest[1]), config)           # validates every key against the scene
    tokens = [t for key, value in config.items() if key.replace("-", "_") not in given
              for t in ("--set", f"{key}={str(value).lower() if isinstance(value, bool) else value}")]
    return rest[:2] + tokens + rest[2:]


def _value_of(argv: list, flag: str):
    """The value of ``flag`` in ``argv`` (``--flag V`` or ``--flag=V``; the last one wins), or None."""
    value = None
    for i, token in enumerate(argv):
        if token == flag and i + 1 < len(argv):
            value = argv[i + 1]
        elif token.startswith(flag + "="):
            value = token.split("=", 1)[1]
    return value


def _strip(argv: list, flags: dict) -> list:
    """``argv`` without ``flags`` (flag -> number of values it takes)."""
    out, i = [], 0
    while i < len(argv):
        name = argv[i].split("=", 1)[0]
        if name in flags:
            i += 1 + (flags[name] if "=" not in argv[i] else 0)
            continue
        out.append(argv[i])
        i += 1
    return out


def resume_command(argv: list) -> tuple[list, Path, str | None]:
    """``run SCENE --resume DIR [--no-progress] [--checkpoint-interval S] [--force]`` -> the command line that
    started the run in DIR (from its checkpoint, ``--out DIR``), DIR and the working directory it ran in."""
    directory = _value_of(argv, "--resume")
    if not directory or not directory.strip():
        raise InputError("--resume: expected the directory of a stopped run")
    directory = Path(directory).absolute()
    if len(argv) < 2 or argv[0] != "run":
        raise InputError("--resume: only 'run SCENE --resume DIR' resumes a run")
    extra = _strip(argv[2:], {"--resume": 1, **RESUME_OPTIONS})
    if extra:
        raise InputError(f"--resume: give no options but {', '.join(RESUME_OPTIONS)} beside it (got "
                         f"{' '.join(extra)}): the run's own options are read back from {directory}")
    if not directory.is_dir():
        raise InputError(f"--resume: {directory} is not a directory")
    found = sorted(directory.rglob(f"*{CHECKPOINT_SUFFIX}"))
    if not found:
        raise InputError(f"--resume: {directory} holds no checkpoint (*{CHECKPOINT_SUFFIX}) of a run; "
                         f"{restart_advice(directory)}")
    checkpoint = read_checkpoint(found[0])
    command = checkpoint.command
    if not command or command[:1] != ["run"] or len(command) < 2:
        raise InputError(f"--resume: the checkpoint {found[0]} records no 'omm-magnets run' command; resume the "
                         f"run from Python with integrate(..., resume=True)")
    if command[1] != argv[1]:
        raise InputError(f"--resume: {directory} holds a run of scene {command[1]!r}, not {argv[1]!r}")
    cwd = checkpoint.extra.get("cwd") if isinstance(checkpoint.extra, dict) else None
    rebuilt = _strip(command, {"--out": 1, "--overwrite": 0, "--resume": 1, **RESUME_OPTIONS})
    rebuilt += ["--out", str(directory)] + argv[2:]
    return _strip(rebuilt, {"--resume": 1}), directory, cwd


def _log_internal_error(command: str) -> Path:
    """Write the traceback of the exception being handled to a log file; its path."""
    directory = Path(os.environ.get("OMM_MAGNETS_LOG_DIR") or tempfile.gettempdir())
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    handle, name = tempfile.mkstemp(dir=directory, prefix=f"omm-magnets-{command}-{stamp}-", suffix=".log")
    with os.fdopen(handle, "w") as stream:
        stream.write(f"omm-magnets {__version__}: {' '.join(sys.argv)}\n")
        traceback.print_exc(file=stream)
    return Path(name)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    resume, cwd = None, None
    try:
        parser = build_parser()                  # reads the environment ($OMM_MAGNETS_THREADS, for the help text)
        argv = expand_config(argv)
        if any(a == "--resume" or a.startswith("--resume=") for a in argv):
            argv, resume, cwd = resume_command(argv)
    except OmmMagnetsError as error:
        print(f"omm-magnets: error: {error}", file=sys.stderr)
        return 2
    if cwd and os.path.isdir(cwd):
        os.chdir(cwd)                            # relative inputs (--input FILE) resolve as when the run began
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    interval = getattr(args, "checkpoint_interval", None)
    options = RunOptions(resume=resume, checkpoint_interval=DEFAULT_CHECKPOINT_INTERVAL if interval is None
                         else interval, command=argv if args.command == "run" else None,
                         force=getattr(args, "force", False), cwd=os.getcwd())
    args.run_options = options                   # the run script passes them on (no process-wide state)
    name = args.command + (f" {args.scene}" if getattr(args, "scene", None) else "")
    previous_term = signal.getsignal(signal.SIGTERM)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminated)        # integrate() catches it itself while it steps
    try:
        status = int(args.func(args) or 0)
    except RunInterrupted as stopped:
        options.discard_aside()
        where = stopped.directory or getattr(args, "out", "DIR")
        print(f"omm-magnets {name}: {stopped}; resume with: omm-magnets run {args.scene} --resume {where}",
              file=sys.stderr)
        return stopped.exit_code
    except OmmMagnetsError as error:
        restored = options.restore_aside()
        if isinstance(error, InputError) and not restored:
            options.remove_created()             # bad input leaves nothing behind, even when found late
        print(f"omm-magnets {name}: error: {error}" + ("; the earlier run is restored" if restored else ""),
              file=sys.stderr)
        return 2
    except MemoryError as error:
        if not options.restore_aside():
            options.remove_created()
        print(f"omm-magnets {name}: error: not enough memory ({error or 'allocation failed'}): reduce the "
              f"number of spheres (--n)", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, Terminated) as stopped:
        options.restore_aside()
        number = signal.SIGTERM if isinstance(stopped, Terminated) else signal.SIGINT
        print(f"omm-magnets {name}: interrupted by {number.name} outside the integration (files are written "
              f"atomically; a run with a checkpoint resumes with --resume)", file=sys.stderr)
        return 128 + int(number)
    except Exception as error:                     # a bug: one line here, the traceback in a log file
        options.restore_aside()
        log = _log_internal_error(args.command)
        first = (str(error).splitlines() or [""])[0]
        print(f"omm-magnets {name}: internal error: {type(error).__name__}: {first} (traceback in {log})",
              file=sys.stderr)
        return 1
    finally:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, previous_term)
    if status == 0:
        options.announce_now()
        options.discard_aside()
    else:
        options.restore_aside()
    return status


class Terminated(Exception):
    """SIGTERM outside the integration (which turns it into a clean stop itself)."""


def _terminated(signum, frame):
    raise Terminated


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
