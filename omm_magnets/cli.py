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
from .arguments import config_path, config_tokens, load_config, packaged_configs
from .checkpoint import (CHECKPOINT_SUFFIX, DEFAULT_CHECKPOINT_INTERVAL, RunOptions, Validated, read_checkpoint,
                         restart_advice)
from .errors import InputError, OmmMagnetsError, SimulationDiverged
from .runs import scene_modules, scene_parser
from .simulation import DIVERGENCE_ADVICE, RunInterrupted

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
    """Replace every ``--config FILE`` of ``run SCENE`` / ``sweep SCENE`` by the files' options, merged in the
    order given (a key of a later file overrides an earlier one's) and placed before the user's own options, so
    that any option given on the command line overrides them all. ``FILE`` is a path or the name of a scene file
    shipped with the package (``--config ring``: :func:`~omm_magnets.arguments.config_path`)."""
    paths, rest, i = [], [], 0
    while i < len(argv):
        token = argv[i]
        if token == "--config" or token.startswith("--config="):
            if "=" in token:
                paths.append(token.split("=", 1)[1])
                i += 1
                continue
            if i + 1 >= len(argv) or argv[i + 1].startswith("--"):
                raise InputError("--config: expected a file name (a TOML scene file, or a packaged one: "
                                 f"{', '.join(packaged_configs())})")
            paths.append(argv[i + 1])
            i += 2
            continue
        rest.append(token)
        i += 1
    if not paths:
        return argv
    if len(rest) < 2 or rest[0] not in ("run", "sweep") or rest[1] not in scene_modules():
        raise InputError("--config: only 'run SCENE' and 'sweep SCENE' take a scene file")
    parser = scene_parser(rest[1])
    config, sources = {}, {}
    for path in paths:
        resolved = config_path(path)
        loaded = load_config(resolved)
        config_tokens(parser, loaded, source=f"--config {path}")        # each file's keys checked, naming it
        for key, value in loaded.items():
            key = key.replace("-", "_")
            config[key], sources[key] = value, path
    if rest[0] == "run":
        return rest[:2] + config_tokens(parser, config) + rest[2:]
    given = {value.split("=", 1)[0].replace("-", "_") for flag, value in zip(rest, rest[1:]) if flag == "--set"}
    tokens = [t for key, value in config.items() if key not in given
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


def _log_internal_error(command: str) -> tuple[Path | None, str]:
    """Write the traceback of the exception being handled to a log file in ``$OMM_MAGNETS_LOG_DIR`` (or, where
    that cannot be written, the temporary directory): its path, or None, and a note on where it went."""
    variable = os.environ.get(LOG_DIR_VARIABLE, "").strip()
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    note = ""
    for directory in ([variable] if variable else []) + [tempfile.gettempdir()]:
        try:
            handle, name = tempfile.mkstemp(dir=directory, prefix=f"omm-magnets-{command}-{stamp}-", suffix=".log")
            with os.fdopen(handle, "w") as stream:
                stream.write(f"omm-magnets {__version__}: {' '.join(sys.argv)}\n")
                traceback.print_exc(file=stream)
            return Path(name), note
        except (OSError, ValueError) as error:     # a directory that is not there, not writable, or not a path
            note += f"; {LOG_DIR_VARIABLE}={directory!r} cannot hold it ({getattr(error, 'strerror', None) or error})" \
                if directory == variable else f"; {directory} cannot hold it either"
    return None, note


#: Environment variable naming the directory of internal-error logs (default: the temporary directory).
LOG_DIR_VARIABLE = "OMM_MAGNETS_LOG_DIR"
#: Seconds after which a command that has printed nothing says what it is doing (every command prints within 2 s).
QUIET_SECONDS = 1.0
#: Options that set the size of a job, by the parsed name: the memory error names the one the command has.
SIZE_OPTIONS = ("n", "n_max", "input", "param", "compression", "n_spheres", "spheres", "max_n")


class _Watched:
    """A text stream that records whether anything was written to it (the quiet-command notice)."""

    def __init__(self, stream, flag: threading.Event):
        self._stream, self._flag = stream, flag

    def write(self, text):
        if text:
            self._flag.set()
        return self._stream.write(text)

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):          # closed, or not a file
        return False


def _what_it_does(name: str, argv: list) -> str:
    """The notice of a command that has printed nothing yet: what it was asked and what it is doing."""
    shown = " ".join(argv)
    if len(shown) > 160:
        shown = shown[:157] + "..."
    return f"omm-magnets {name}: working on: omm-magnets {shown}"


def _as_option(message: str, options) -> str:
    """A message of the scenes' own checks names their parameter (``contact_stiffness must be ...``): on the
    command line it names the option the user gave (``--contact-stiffness must be ...``) where the command has it."""
    match = re.match(r"([a-z][a-z0-9]*(?:_[a-z0-9]+)*)\b", message)
    if match:
        flag = "--" + match.group(1).replace("_", "-")
        if flag in options:
            return flag + message[match.end():]
    return message


def divergence_advice(options) -> str:
    """What to change after a divergence, naming only options the command has (``options``: its flags)."""
    knobs = ["reduce the time step (--dt" + (" or --dt auto" if "--dt" in options else "") + ")"]
    for flag, what in (("--contact-stiffness", "soften the contact (--contact-stiffness)"),
                       ("--youngs-modulus", "soften the contact (--youngs-modulus)")):
        if flag in options:
            knobs.append(what)
    return " or ".join(knobs)


def _options_of(parser, argv: list) -> set:
    """The flags of the (sub)command ``argv`` names: every option string of its leaf parser."""
    for token in argv:
        choices = next((a.choices for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
        if not choices or token not in choices:
            continue
        parser = choices[token]
    return {flag for action in parser._actions for flag in action.option_strings}


def _size_advice(args) -> str:
    """``reduce ...`` naming the size options this command has (never one it lacks)."""
    present = [name for name in SIZE_OPTIONS if getattr(args, name, None) not in (None, [], ())]
    if not present:
        return "the job is larger than this machine's memory"
    return "reduce " + " or ".join("--" + name.replace("_", "-") for name in present)


def main(argv=None, *, validate_only: bool = False) -> int:
    """Run the command ``argv`` (default ``sys.argv[1:]``); its exit status: 0 done, 2 refused (one line on
    stderr naming the input), 1 an internal error (one line, the traceback in a log file), 128 + N a signal.

    ``validate_only``: check the input of ``run`` and ``sweep`` and stop where they would write (exit 0), as a
    sweep checks its points; the fuzzer of the command line (tests/test_fuzz_cli.py) uses it.
    """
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
    except OSError as error:                     # a --config or --resume path that cannot be used (too long a name)
        option = _option_of_path(error, argv)
        if option is None:
            return _early_internal_error(error, argv)
        print(f"omm-magnets: error: {option}: cannot use {error.filename}: {error.strerror or error}",
              file=sys.stderr)
        return 2
    except Exception as error:                     # a bug before the command is known: one line, a log file
        return _early_internal_error(error, argv)
    if cwd and os.path.isdir(cwd):
        os.chdir(cwd)                            # relative inputs (--input FILE) resolve as when the run began
    args = parser.parse_args(argv)               # argparse's one-line refusal (exit 2), --help and --version exit
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    interval = getattr(args, "checkpoint_interval", None)
    options = RunOptions(resume=resume, checkpoint_interval=DEFAULT_CHECKPOINT_INTERVAL if interval is None
                         else interval, command=argv if args.command == "run" else None,
                         force=getattr(args, "force", False), cwd=os.getcwd(), validate_only=validate_only)
    args.run_options = options                   # the run script passes them on (no process-wide state)
    name = args.command + (f" {args.scene}" if getattr(args, "scene", None) else "")
    previous_term = signal.getsignal(signal.SIGTERM)
    main_thread = threading.current_thread() is threading.main_thread()
    if main_thread:
        signal.signal(signal.SIGTERM, _terminated)        # integrate() catches it itself while it steps
    printed, stdout, stderr = threading.Event(), sys.stdout, sys.stderr
    sys.stdout, sys.stderr = _Watched(stdout, printed), _Watched(stderr, printed)
    # on a terminal, a command that has printed nothing within QUIET_SECONDS says what it is doing (in a pipe or a
    # log the refusal stays the one line it is, however slow the machine)
    notice = threading.Timer(QUIET_SECONDS, lambda: printed.is_set() or print(_what_it_does(name, argv),
                                                                              file=stderr, flush=True))
    notice.daemon = True
    if _is_terminal(stderr):
        notice.start()
    try:
        status = int(args.func(args) or 0)
    except Validated:
        status = 0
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
        message = _as_option(" ".join(str(error).split("\n")), _options_of(parser, argv))
        if isinstance(error, SimulationDiverged):
            message = message.replace(DIVERGENCE_ADVICE, divergence_advice(_options_of(parser, argv)))
        print(f"omm-magnets {name}: error: {message}" + ("; the earlier run is restored" if restored else ""),
              file=sys.stderr)
        return 2
    except MemoryError as error:
        if not options.restore_aside():
            options.remove_created()
        print(f"omm-magnets {name}: error: not enough memory ({error or 'allocation failed'}): "
              f"{_size_advice(args)}", file=sys.stderr)
        return 2
    except BrokenPipeError:                      # the reader of stdout went away (| head, | true): nothing to say
        _silence_stdout()
        return 0
    except OSError as error:
        option = _option_of_path(error, argv)
        if option is None:                           # not a path the user gave: a bug, handled below
            return _internal_error(error, args, name, options)
        if not options.restore_aside():
            options.remove_created()
        print(f"omm-magnets {name}: error: {option}: cannot use {error.filename}: {error.strerror or error}",
              file=sys.stderr)
        return 2
    except (KeyboardInterrupt, Terminated) as stopped:
        options.restore_aside()
        number = signal.SIGTERM if isinstance(stopped, Terminated) else signal.SIGINT
        print(f"omm-magnets {name}: interrupted by {number.name} outside the integration (files are written "
              f"atomically; a run with a checkpoint resumes with --resume)", file=sys.stderr)
        return 128 + int(number)
    except Exception as error:                     # a bug: one line here, the traceback in a log file
        return _internal_error(error, args, name, options)
    finally:
        notice.cancel()
        sys.stdout, sys.stderr = stdout, stderr
        if main_thread:
            signal.signal(signal.SIGTERM, previous_term)
    try:
        if status == 0:
            options.announce_now()
            options.discard_aside()
        else:
            options.restore_aside()
        sys.stdout.flush()
    except BrokenPipeError:
        _silence_stdout()
    return status


def _early_internal_error(error, argv: list) -> int:
    """A bug while the command line is read (``--config``, ``--resume``): as :func:`_internal_error`."""
    return _report_internal_error(error, argv[0] if argv and argv[0].isidentifier() else "cli", "omm-magnets")


def _internal_error(error, args, name: str, options) -> int:
    """A bug: one line on stderr, the traceback in a log file; exit status 1."""
    options.restore_aside()
    return _report_internal_error(error, args.command, f"omm-magnets {name}")


def _report_internal_error(error, command: str, label: str) -> int:
    """The traceback to a log file named for ``command``, one line ``label: internal error: ...``; exit status 1."""
    log, note = _log_internal_error(command)
    first = (str(error).splitlines() or [""])[0]
    where = f"traceback in {log}" if log else "no traceback written"
    print(f"{label}: internal error: {type(error).__name__}: {first} ({where}{note})", file=sys.stderr)
    return 1


def _option_of_path(error: OSError, argv: list):
    """The option (or positional, as ``DIR``/``PATH``) whose value is the path of ``error`` or a folder above it:
    a file the user named could not be used (too long a name, not there, not allowed). None when it is not one."""
    failed = getattr(error, "filename", None)
    if not isinstance(failed, (str, os.PathLike)):
        return None
    failed = os.path.abspath(os.fspath(failed))
    flag = None
    for i, token in enumerate(argv):
        if token.startswith("-"):
            flag, value = (token.split("=", 1) + [None])[:2] if "=" in token else (token, None)
            if value is None:
                continue
        else:
            value = token
        try:
            given = os.path.abspath(value)
        except (TypeError, ValueError):
            continue
        if value and (failed == given or failed.startswith(given.rstrip(os.sep) + os.sep)):
            previous = argv[i - 1] if i and "=" not in token else None
            if token.startswith("-"):
                return flag
            return previous if previous and previous.startswith("-") else "DIR"
    return None


def _silence_stdout() -> None:
    """Point stdout at the null device, so that the interpreter's last flush does not fail on the closed pipe."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):        # not a real file (a test's capture)
        pass


class Terminated(Exception):
    """SIGTERM outside the integration (which turns it into a clean stop itself)."""


def _terminated(signum, frame):
    raise Terminated


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
