"""``omm-magnets run SCENE``: one run script per scenario, discovered in :mod:`omm_magnets.runs`.

A scene module defines ``SCENE`` (its name on the command line), ``add_arguments(parser)`` and
``main(args) -> int``; optionally ``analyze(directory) -> dict`` for ``omm-magnets analyze``.
"""
from __future__ import annotations

from ..runs import scene_modules


def register(subparsers) -> None:
    parser = subparsers.add_parser("run", help="run a scene and write DIR/trajectory.h5 and DIR/summary.json")
    scenes = parser.add_subparsers(dest="scene", metavar="SCENE", required=True)
    for name, module in scene_modules().items():
        doc = (module.__doc__ or name).strip().splitlines()[0]
        scene_parser = scenes.add_parser(name, help=doc, description=module.__doc__)
        module.add_arguments(scene_parser)
        scene_parser.add_argument("--config", metavar="FILE", help="scene file (TOML) of option values, e.g. "
                                  "systems/ring.toml; options on the command line override it")
        scene_parser.set_defaults(func=module.main)
