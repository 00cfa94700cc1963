"""``omm-magnets assay``: the remanence B of spherical magnets from a ring's frequency or a column's buckling.

``omm-magnets assay ring --n N --radius A [--density RHO] --frequency F [--frequency-error DF] [--amplitude EPS]``
    B with its uncertainty from the exact discrete n = 2 mode (with the finite-amplitude shift when EPS is
    given), beside the paper's continuum formula.
``omm-magnets assay ring --n N --radius A --track FILE.csv [--frame-rate FPS] [--scale M] [--picture PNG]``
    the same from tracked centres: the oscillation fitted as ``run ring`` fits it.
``omm-magnets assay column --radius A [--density RHO] --stands N1 --buckles N2``
    the interval of B from the clamped column's exact G_c(N), with what an imperfect clamp does.

Every form takes ``--json`` (one JSON object). The physics: :mod:`omm_magnets.theory.assay`; docs/assay.md.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from ..arguments import bounded, physical
from ..errors import InputError
from ..jsontypes import plain
from ..theory.assay import (BASE_STIFFNESSES, COLUMN_SIZES, MAX_AMPLITUDE, RING_SIZES, column_remanence,
                            ring_remanence)
from ..theory.constants import K_EFF_NATURAL, OMEGA_N2_CONTINUUM, PAPER_PREFACTOR
from ..units import DEFAULT_DENSITY
from ..validation import PHYSICAL_RANGES


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "assay", help="measure magnets: B from a ring's frequency (or tracked video) or a column's buckling",
        description="The paper's two assays of the remanence B of spherical magnets, inverted exactly with the "
                    "discrete model (docs/assay.md).")
    kinds = parser.add_subparsers(dest="assay", metavar="ASSAY", required=True)
    ring = kinds.add_parser("ring", help="B from the n = 2 oscillation of a ring of N spheres",
                            description="B from the prolate-oblate (n = 2) oscillation of a ring of N touching "
                                        "spheres on a smooth table: a measured frequency, or tracked centres.")
    ring.add_argument("--n", type=bounded(int, RING_SIZES[0], RING_SIZES[1], low_inclusive=True), required=True,
                      help=f"spheres in the ring, in [{RING_SIZES[0]}, {RING_SIZES[1]}]")
    _add_sphere(ring)
    source = ring.add_mutually_exclusive_group(required=True)
    source.add_argument("--frequency", type=bounded(float, 0, unit="Hz"),
                        help="oscillation frequency f, Hz (full cycles per second, > 0)")
    source.add_argument("--track", type=Path, metavar="FILE.csv",
                        help="tracked centres: CSV with a header 'frame,x,y' or 'time,x,y' (an optional 'sphere' "
                             "column), one row per sphere per frame")
    ring.add_argument("--frequency-error", type=bounded(float, 0, low_inclusive=True, unit="Hz"), default=0.0,
                      help="one standard deviation of --frequency, Hz (>= 0; default 0)")
    ring.add_argument("--amplitude", type=bounded(float, 0, MAX_AMPLITUDE, low_inclusive=True), default=None,
                      help=f"pinch amplitude eps (relative n = 2 radial amplitude, in [0, {MAX_AMPLITUDE:g}]): the "
                           f"finite-amplitude shift is applied (default: none, the small-amplitude limit)")
    ring.add_argument("--frame-rate", type=bounded(float, 0, unit="1/s"), default=None,
                      help="frames per second of a --track file numbered by 'frame' (> 0)")
    ring.add_argument("--scale", type=bounded(float, 0, unit="m"), default=1.0,
                      help="metres per length unit of the --track file, e.g. 1e-4 for 0.1 mm per pixel (default 1: "
                           "metres)")
    ring.add_argument("--picture", type=Path, default=None, metavar="PNG",
                      help="with --track: draw the tracked shapes, the fit and B into this PNG")
    ring.add_argument("--json", action="store_true", help="print one JSON object")
    ring.set_defaults(func=handle_ring)

    column = kinds.add_parser("column", help="the interval of B from a clamped column that stands and buckles",
                              description="The interval of B from a vertical column on a clamped base that stands "
                                          "with N1 spheres and buckles with N2 (both counts include the base "
                                          "sphere).")
    _add_sphere(column)
    counts = bounded(int, COLUMN_SIZES[0], COLUMN_SIZES[1], low_inclusive=True)
    column.add_argument("--stands", type=counts, default=None,
                        help=f"largest count that stands straight, the clamped base sphere included, in "
                             f"[{COLUMN_SIZES[0]}, {COLUMN_SIZES[1]}]")
    column.add_argument("--buckles", type=counts, default=None,
                        help=f"smallest count that buckles, the base included (> --stands), in "
                             f"[{COLUMN_SIZES[0]}, {COLUMN_SIZES[1]}]")
    column.add_argument("--json", action="store_true", help="print one JSON object")
    column.set_defaults(func=handle_column)


def _add_sphere(parser) -> None:
    ranges = {name: f"in [{low:g}, {high:g}] {unit}" for name, (low, high, unit) in PHYSICAL_RANGES.items()}
    parser.add_argument("--radius", type=physical("radius"), required=True,
                        help=f"sphere radius a, m, {ranges['radius']}")
    parser.add_argument("--density", type=physical("density"), default=DEFAULT_DENSITY,
                        help=f"sphere density, kg/m^3, {ranges['density']} (default {DEFAULT_DENSITY:g}, NdFeB)")


def _check_remanence(value: float, source: str) -> None:
    """A B outside every permanent magnet's range is a units mistake; say which input to look at."""
    low, high, unit = PHYSICAL_RANGES["remanence"]
    if not low <= value <= high:
        raise InputError(f"{source} implies B = {value:.3g} T, outside [{low:g}, {high:g}] {unit} (every permanent "
                         f"magnet): check its unit (Hz, not rad/s), --radius (m) and --n")


def handle_ring(args) -> int:
    if args.track is None:
        for name in ("frame_rate", "picture"):
            if getattr(args, name) is not None:
                raise InputError(f"--{name.replace('_', '-')} is for --track only")
        if args.frequency_error >= args.frequency:
            raise InputError(f"--frequency-error must be in [0, {args.frequency:g}) Hz (below --frequency), got "
                             f"{args.frequency_error:g}")
        result = ring_remanence(args.n, args.radius, args.frequency, args.frequency_error, args.amplitude,
                                args.density)
        _check_remanence(result.remanence, "--frequency")
        out, track = result.as_dict(), None
    else:
        if args.amplitude is not None or args.frequency_error:
            raise InputError("--amplitude and --frequency-error come from the --track file's fit; give neither")
        if args.picture is not None and not args.picture.parent.is_dir():
            raise InputError(f"--picture must be a PNG path in an existing directory, got {str(args.picture)!r}")
        from ..analysis.ring_track import assay_track, track_figure     # matplotlib only where it is needed
        track = assay_track(args.track, args.n, args.radius, args.frame_rate, args.scale, args.density)
        result = track.assay
        _check_remanence(result.remanence, f"--track {args.track}")
        out = track.as_dict()
        if args.picture is not None:
            track_figure(track, args.picture, title=f"{args.track.name}: ring of N = {args.n}, a = "
                                                    f"{args.radius * 1e3:g} mm")
            out["picture"] = str(args.picture)
    if args.json:
        print(json.dumps(plain(out)))
        return 0
    for line in ring_lines(result, track):
        print(line)
    return 0


def _pm(value: float, error: float, unit: str) -> str:
    """``value +- error unit`` with the value rounded to the error's second significant digit."""
    if not error > 0 or not math.isfinite(error):
        return f"{value:.6g} {unit}"
    digits = max(0, 1 - math.floor(math.log10(error)))
    return f"{value:.{digits}f} +- {error:.{digits}f} {unit}"


def ring_lines(result, track=None) -> list:
    """The printed ring assay: B with its budget, the paper's formula beside it."""
    r, budget = result, result.budget
    lines = []
    if track is not None:
        fit = track.fit
        lines.append(f"{len(track.track.time)} frames over {track.track.time[-1] - track.track.time[0]:.3g} s "
                     f"({track.track.dropped} dropped); fit of the quadrupole: f = {fit.omega / (2 * math.pi):.6g} "
                     f"+- {fit.omega_error / (2 * math.pi):.2g} Hz, decay {fit.decay_rate:.3g} /s, "
                     f"{fit.periods_observed:.1f} periods; eps = {track.amplitude:.3g}; spacing / 2a = "
                     f"{track.spacing_over_2a:.3f}")
    eps = "no pinch correction" if r.amplitude is None else f"eps = {r.amplitude:.3g}"
    lines += [
        f"ring of N = {r.n} (a = {r.radius * 1e3:g} mm, rho = {r.density:g} kg/m^3): f = "
        f"{_pm(r.frequency, r.frequency_error, 'Hz')}, {eps}",
        f"B = {_pm(r.remanence, r.remanence_error, 'T')}  (exact discrete n = 2 mode: Omega N^2 = "
        f"{r.Omega_N2_modes:.5f}; finite-amplitude shift {100 * r.amplitude_shift:+.3f} %)",
        f"  relative uncertainty: frequency {100 * budget['frequency']:.3f} %, amplitude shift "
        f"{100 * budget['amplitude_shift']:.3f} %, contact elasticity (NdFeB against rigid contacts) "
        f"{100 * budget['contact_elasticity']:.3f} %",
        f"the paper's continuum formula (Omega N^2 = {OMEGA_N2_CONTINUUM:.3f}) would give B = "
        f"{r.remanence_continuum:.5g} T: {100 * r.continuum_relative_difference:+.2f} % (a finite ring is slower "
        f"than the continuum's; docs/ring.md)",
    ]
    return lines


def handle_column(args) -> int:
    if args.stands is None and args.buckles is None:
        raise InputError("--stands or --buckles (or both) must be given: the counts that stood and that buckled")
    if args.stands is not None and args.buckles is not None and args.buckles <= args.stands:
        raise InputError(f"--buckles must be greater than --stands ({args.stands}): a column that buckles at N also "
                         f"buckles with more spheres, got {args.buckles}")
    result = column_remanence(args.radius, args.stands, args.buckles, args.density)
    if args.json:
        print(json.dumps(plain(result.as_dict())))
        return 0
    for line in column_lines(result):
        print(line)
    return 0


def _interval(low, high) -> str:
    if low is not None and high is not None:
        return f"B in [{low:.4g}, {high:.4g}] T"
    return f"B > {low:.4g} T" if low is not None else f"B < {high:.4g} T"


def column_lines(result) -> list:
    r = result
    seen = ", ".join(part for part in (f"stands at N = {r.stands}" if r.stands is not None else "",
                                       f"buckles at N = {r.buckles}" if r.buckles is not None else "") if part)
    g_c = ", ".join(f"G_c({n}) = {g:.4g}" for n, g in ((r.stands, r.g_c_stands), (r.buckles, r.g_c_buckles))
                    if n is not None)
    lines = [f"column of spheres a = {r.radius * 1e3:g} mm, rho = {r.density:g} kg/m^3, g = {r.gravity:g} m/s^2, "
             f"clamped base: {seen} (N counts the base sphere)",
             f"{_interval(r.low, r.high)}" + (f"  ({_pm(r.central, r.half_width, 'T')})" if r.central else "")
             + f"  (exact {g_c}; G = mu0 rho g a / B^2)",
             f"the paper's N_c = {PAPER_PREFACTOR} G^(-1/3): {_interval(r.paper_low, r.paper_high)}",
             f"a base that is not an ideal clamp holds the bottom dipole with a finite stiffness k_b (E0/rad^2; one "
             f"joint of the chain is K_eff/2a = {K_EFF_NATURAL / 2:.2f}): every G_c falls, so the same counts mean "
             f"stronger magnets:"]
    for k, low, high in r.imperfect_base:
        lines.append(f"  k_b = {k:g}: {_interval(low, high)}")
    lines.append(f"  (k_b -> 0, a free pivot, stands no column: an inverted pendulum; the ideal-clamp lower bound "
                 f"holds for every base; base stiffnesses listed: {', '.join(f'{k:g}' for k in BASE_STIFFNESSES)})")
    return lines
