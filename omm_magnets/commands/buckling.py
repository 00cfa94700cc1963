"""``omm-magnets buckling``: exact critical magneto-gravitational number of a clamped vertical column."""
from __future__ import annotations

import json

from ..arguments import bounded
from ..checkpoint import run_options_of

from ..validation import (BUCKLING_SECONDS_PER_N3, CHAIN_BYTES_PER_N3, MAX_JOB_SECONDS, MINIMISATION_SECONDS_PER_N3,
                          chain_sphere_count, job_estimate)
from ..theory.buckling import critical_g, critical_g_by_minimisation


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "buckling",
        help="critical G of a clamped vertical column of N spheres (linear stability of the straight state)",
        description="Exact buckling threshold G_c = (mu0 rho g a / B^2)_c of a vertical column of N touching "
                    "magnetic spheres, the bottom one clamped (N counts it), from the generalized eigenproblem "
                    "of the energy Hessian (all-pairs dipoles, dipoles free to tilt, contacts held). Prints the "
                    "paper's N_c = 0.4817 G^(-1/3) for comparison.")
    parser.add_argument("--n", type=bounded(int, 2, low_inclusive=True), required=True,
                        help="number of spheres, the clamped one included (>= 2)")
    parser.add_argument("--check-minimisation", action="store_true",
                        help="also bisect on G with energy minimisation from a pi/100 tilt (second method)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--force", action="store_true",
                        help=f"run even when the estimate exceeds {MAX_JOB_SECONDS / 3600:g} h (it is printed first "
                             f"for any job over a minute or a GB)")
    parser.set_defaults(func=handle)


def handle(args) -> int:
    chain_sphere_count("--n", args.n, low=2)    # before the dense derivatives are allocated
    seconds = BUCKLING_SECONDS_PER_N3 * args.n**3
    what = f"the buckling threshold of N = {args.n}"
    if args.check_minimisation:
        seconds += MINIMISATION_SECONDS_PER_N3 * args.n**3
        what += " with its check by minimisation"
    job_estimate("--n", what, seconds, CHAIN_BYTES_PER_N3 * float(args.n)**3, force=args.force,
                 validate_only=run_options_of(args).validate_only)
    result = critical_g(args.n)
    out = result.as_dict()
    if args.check_minimisation:
        low, high = critical_g_by_minimisation(args.n, 0.9 * result.g_c, 1.1 * result.g_c, rtol=1e-6)
        out["minimisation_G_c_bracket"] = [low, high]
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"N = {args.n} spheres (clamped base included)")
    print(f"G_c       = {out['G_c']:.10g}   (linear stability, exact)")
    print(f"G_c N^3   = {out['G_c_N3']:.10g}")
    print(f"N G_c^1/3 = {out['N_Gc_cuberoot']:.10g}")
    print(f"paper     : G_c = (0.4817/N)^3 = {out['paper_G_c']:.10g}, G_c N^3 = {out['paper_G_c_N3']:.10g}")
    print(f"exact / paper - 1 (G_c) = {out['relative_difference_G_c']:+.4%}")
    if args.check_minimisation:
        low, high = out["minimisation_G_c_bracket"]
        print(f"minimisation (pi/100 tilt): stands at G = {low:.10g}, buckles at G = {high:.10g}")
    return 0
