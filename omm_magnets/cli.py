"""The ``omm-magnets`` console command.

Subcommands are discovered: every module in :mod:`omm_magnets.commands` that defines
``register(subparsers)`` adds its own parser and sets ``func`` (a callable taking the parsed
arguments and returning an exit status).
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from . import __version__, commands
from .arguments import config_tokens, load_config
from .errors import InputError, OmmMagnetsError
from .runs import scene_modules, scene_parser


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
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


def main(argv=None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        argv = expand_config(argv)
    except OmmMagnetsError as error:
        print(f"omm-magnets: error: {error}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except OmmMagnetsError as error:
        print(f"omm-magnets {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
