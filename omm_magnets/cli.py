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
from .errors import OmmMagnetsError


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


def main(argv=None) -> int:
    parser = build_parser()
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
