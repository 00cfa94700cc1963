"""``omm-magnets sweep SCENE --param n=8:40:4 --param radius=2.5e-3,3e-3 [--set KEY=VALUE ...] --out DIR``.

Runs the cartesian product of the ``--param`` values (``start:stop:step`` or a comma list), each point one ordinary
``omm-magnets run SCENE`` with those options and the ``--set`` ones, in ``DIR/points/<key>``, on Dask (an embedded
local cluster of ``--workers`` processes, or ``--scheduler tcp://host:port``), and writes ``DIR/sweep.csv`` (one
row a point: options, status, the flattened results, theory and timing). Finished points are skipped when the sweep
is run again; a failed point is retried once, then reported, and the others go on.
"""
from __future__ import annotations

from pathlib import Path

from ..arguments import bounded, output_directory
from ..checkpoint import run_options_of
from ..errors import InputError
from ..sweep import FORCED_MAX_POINTS, MAX_POINTS, parse_assignments, parse_values, run_sweep, summary_table


def register(subparsers) -> None:
    parser = subparsers.add_parser("sweep", help="run a scene over a grid of options (Dask), table in DIR/sweep.csv",
                                   description=__doc__)
    parser.add_argument("scene", help="scene name, as for 'omm-magnets run'")
    parser.add_argument("--param", action="append", default=[], metavar="KEY=VALUES",
                        help="swept option: KEY=start:stop:step or KEY=v1,v2,... (repeatable)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="option held fixed at every point (repeatable); a flag takes true/false")
    parser.add_argument("--config", metavar="FILE", help="scene file (TOML): fixed options, overridden by --set")
    parser.add_argument("--scheduler", default=None, help="address of a running Dask scheduler (tcp://host:port)")
    parser.add_argument("--workers", type=bounded(int, 0, 256, low_inclusive=True), default=2,
                        help="local worker processes (default 2; 0 runs the points here, one by one)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--force", action="store_true",
                        help="run more points than the limit (omm_magnets.sweep.MAX_POINTS); give --set force=true to "
                             "lift the runs' own work limit")
    parser.add_argument("--out", type=output_directory, required=True, help="output directory")
    parser.set_defaults(func=handle)


def handle(args) -> int:
    limit = FORCED_MAX_POINTS if args.force else MAX_POINTS
    swept = {key: parse_values(value, key, limit) for key, value in parse_assignments(args.param, "--param").items()}
    if not swept:
        raise InputError("--param: give at least one swept option, e.g. --param n=8:20:4")
    fixed = parse_assignments(args.set, "--set")
    records = run_sweep(args.scene, swept, fixed, args.out, args.scheduler, args.workers,
                        progress=not args.no_progress, force=args.force, created=run_options_of(args).created,
                        validate_only=run_options_of(args).validate_only)
    for line in summary_table(records):
        print(line)
    failed = [r for r in records if r["status"] == "failed"]
    print(f"{len(records)} points ({len(failed)} failed) -> {Path(args.out) / 'sweep.csv'}")
    return 1 if failed else 0
