"""``omm-magnets reproduce [--quick] [--scheduler ADDRESS] --out DIR``: the paper's claims from simulation.

Runs the energetics, column, ring, cylinder and confinement work through the sweep machinery (points already
finished in ``DIR`` are reused) and writes ``DIR/report.md`` and ``DIR/report.html``: a table of every claim with the
paper's number, the simulated one, the exact discrete one and the row's uncertainty (of which kind: statistical,
discretisation, numerical or interval), and the regenerated figures. ``--quick`` runs a few
short points per scene.
"""
from __future__ import annotations

from pathlib import Path

from ..analysis.report import uncertainty_text
from ..arguments import bounded, output_directory
from ..checkpoint import Validated, run_options_of
from ..simulation import writable_directory
from ..reproduce import SECTIONS, reproduce
from ..sweep import execution_mode


def register(subparsers) -> None:
    parser = subparsers.add_parser("reproduce", help="regenerate the paper's claims and figures into DIR/report.html",
                                   description=__doc__)
    parser.add_argument("--quick", action="store_true", help="a few short points per scene (minutes)")
    parser.add_argument("--only", nargs="+", choices=tuple(SECTIONS), default=tuple(SECTIONS),
                        help="sections to run (default all)")
    parser.add_argument("--scheduler", default=None, help="address of a running Dask scheduler (tcp://host:port)")
    parser.add_argument("--workers", type=bounded(int, 0, 256, low_inclusive=True), default=2,
                        help="local Dask worker processes (default 2; 0 runs everything here)")
    parser.add_argument("--out", type=output_directory, required=True, help="output directory")
    parser.set_defaults(func=handle)


def handle(args) -> int:
    # the command as it would be typed again (from the parsed options: the same whether run from a shell or a test)
    command = ("omm-magnets reproduce" + (" --quick" if args.quick else "")
               + ("" if tuple(args.only) == tuple(SECTIONS) else " --only " + " ".join(args.only))
               + (f" --scheduler {args.scheduler}" if args.scheduler else f" --workers {args.workers}")
               + f" --out {args.out}")
    mode = execution_mode(args.scheduler, args.workers)
    command += f" (sweeps run {mode})"           # the header records how it ran, not only what was asked
    if run_options_of(args).validate_only:
        raise Validated(args.out)
    # refused before any section runs, with nothing left behind (issue 18: it was an internal error at the end)
    writable_directory("--out", args.out, run_options_of(args).created)
    print(f"omm-magnets reproduce{' --quick' if args.quick else ''}: sections {', '.join(args.only)}; sweeps run "
          f"{mode} -> {args.out}", flush=True)
    sections = reproduce(args.out, args.quick, args.scheduler, args.workers, args.only, command=command)
    markdown, page = Path(args.out) / "report.md", Path(args.out) / "report.html"
    for section in sections:
        for claim in section.all_claims():
            print(f"{claim.section:12s} {claim.claim}: paper {claim.paper}, simulated {claim.simulated}, "
                  f"exact {claim.exact} ({uncertainty_text(claim.uncertainty)}) -> {claim.verdict}")
    print(f"wrote {markdown} and {page}")
    return 0
