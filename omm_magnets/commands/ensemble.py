"""``omm-magnets ensemble SCENE [--param KEY=VALUES ...] [--set KEY=VALUE ...] --starts K [--perturbation SPEED]
[--position-jitter M] --out DIR``.

Runs every point of the ``--param`` grid (as ``omm-magnets sweep``) from ``K`` perturbed starts (``--start 1 .. K``,
a random velocity of ``SPEED`` m/s a component on every free sphere, default 1e-3 m/s), on Dask (``--workers``
local processes or ``--scheduler tcp://host:port``), and reduces them: every quantity as its mean with its standard
error and spread over the starts, every outcome (the cylinder: rolled) as a probability with its Wilson interval,
and for the cylinder the line ``V2 = A + B N^-2`` with the zero crossing ``N_0`` and bootstrap confidence intervals.
Writes ``DIR/ensemble.json``, ``DIR/ensemble.csv``, ``DIR/ensemble.png`` (and the sweep's ``DIR/sweep.csv``);
finished runs are skipped when it is run again.
"""
from __future__ import annotations

from pathlib import Path

from ..analysis.ensemble import BOOTSTRAP_RESAMPLES, CONFIDENCE
from ..arguments import MAX_PERTURBATION_SPEED, bounded
from ..checkpoint import run_options_of
from ..ensemble import DEFAULT_PERTURBATION, MAX_STARTS, ensemble_lines, run_ensemble
from ..sweep import parse_assignments, parse_values


def register(subparsers) -> None:
    parser = subparsers.add_parser("ensemble", help="run a scene from K perturbed starts a point: means with "
                                                    "error bars, probabilities with intervals (Dask)",
                                   description=__doc__)
    parser.add_argument("scene", help="scene name, as for 'omm-magnets run' (one with --perturbation and --start)")
    parser.add_argument("--param", action="append", default=[], metavar="KEY=VALUES",
                        help="swept option: KEY=start:stop:step or KEY=v1,v2,... (repeatable; none: one point)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="option held fixed at every point (repeatable); a flag takes true/false")
    parser.add_argument("--starts", type=bounded(int, 2, MAX_STARTS, low_inclusive=True), required=True,
                        metavar="K", help=f"perturbed starts a point, in [2, {MAX_STARTS}]")
    parser.add_argument("--first-start", type=bounded(int, 0, low_inclusive=True), default=1, metavar="K0",
                        help="number of the first random stream (default 1: the starts 1..K of "
                             "benchmarks/lammps_cylinder.py)")
    parser.add_argument("--perturbation", type=bounded(float, 0, MAX_PERTURBATION_SPEED, low_inclusive=True,
                                                       unit="m/s"), default=DEFAULT_PERTURBATION, metavar="SPEED",
                        help=f"velocity perturbation, m/s a component (default {DEFAULT_PERTURBATION:g})")
    parser.add_argument("--position-jitter", type=bounded(float, 0, low_inclusive=True, unit="m"), default=0.0,
                        metavar="M", help="position perturbation, m a component (default 0)")
    parser.add_argument("--bootstrap", type=bounded(int, 100, 100000, low_inclusive=True),
                        default=BOOTSTRAP_RESAMPLES, metavar="B",
                        help=f"bootstrap resamples of the V2 line, in [100, 100000] (default {BOOTSTRAP_RESAMPLES})")
    parser.add_argument("--confidence", type=bounded(float, 0.5, 0.999, low_inclusive=True), default=CONFIDENCE,
                        help=f"level of every interval, in [0.5, 0.999] (default {CONFIDENCE})")
    parser.add_argument("--scheduler", default=None, help="address of a running Dask scheduler (tcp://host:port)")
    parser.add_argument("--workers", type=bounded(int, 0, 256, low_inclusive=True), default=2,
                        help="local worker processes (default 2; 0 runs the points here, one by one)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--force", action="store_true",
                        help="run more runs than the sweep's limit (omm_magnets.sweep.MAX_POINTS)")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.set_defaults(func=handle)


def handle(args) -> int:
    swept = {key: parse_values(value) for key, value in parse_assignments(args.param, "--param").items()}
    fixed = parse_assignments(args.set, "--set")
    reduction = run_ensemble(args.scene, swept, fixed, args.out, args.starts, args.perturbation,
                             args.position_jitter, args.first_start, args.scheduler, args.workers,
                             progress=not args.no_progress, force=args.force, created=run_options_of(args).created,
                             resamples=args.bootstrap, confidence=args.confidence)
    for line in ensemble_lines(reduction):
        print(line)
    failed = sum(len(p["failed_starts"]) for p in reduction["points"])
    print(f"{sum(len(p['starts']) for p in reduction['points'])} runs ({failed} failed) -> "
          f"{Path(args.out) / 'ensemble.json'}, ensemble.csv, ensemble.png")
    return 1 if failed else 0
