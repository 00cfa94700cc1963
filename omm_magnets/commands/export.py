"""``omm-magnets export DIR --format extxyz|lammps-dump``: a run's trajectory for OVITO, ASE and LAMMPS tools."""
from __future__ import annotations

from ..export import FORMATS, export_run


def handle(args) -> int:
    path = export_run(args.directory, args.format, args.output)
    print(f"{args.format}: {path}")
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser("export", help="write DIR/trajectory.h5 as extended XYZ or a LAMMPS dump "
                                                  "(positions, dipole moments, velocities, spins, SI)")
    parser.add_argument("directory", help="a run's output directory")
    parser.add_argument("--format", choices=tuple(FORMATS), required=True,
                        help="extxyz (OVITO, ASE: DIR/trajectory.extxyz) or lammps-dump (DIR/trajectory.lammpstrj)")
    parser.add_argument("--output", default=None, help="file to write (default in DIR, named by the format)")
    parser.set_defaults(func=handle)
