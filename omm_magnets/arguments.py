"""argparse helpers shared by the run scripts: typed, range-checked options in SI units."""
from __future__ import annotations

import argparse
import math

from .engine import DIPOLE_ENGINES, PLATFORMS, PRECISIONS
from .units import DEFAULT_DENSITY


def bounded(kind=float, low=0.0, high=None, low_inclusive=False, unit=""):
    """An argparse type that parses ``kind`` and enforces the range (default: > 0), naming it in the error."""
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a {kind.__name__}, got {text!r}") from None
        ok = math.isfinite(value)
        if low is not None:
            ok = ok and (value >= low if low_inclusive else value > low)
        if high is not None:
            ok = ok and value <= high
        if not ok:
            lo = "" if low is None else f"{'>=' if low_inclusive else '>'} {low}"
            hi = "" if high is None else f"<= {high}"
            allowed = " and ".join(part for part in (lo, hi) if part) or "finite"
            raise argparse.ArgumentTypeError(f"must be {allowed}{' ' + unit if unit else ''}, got {text}")
        return value
    parse.__name__ = kind.__name__
    return parse


def add_sphere_arguments(parser, radius=3e-3, remanence=1.195, density=DEFAULT_DENSITY):
    parser.add_argument("--radius", type=bounded(unit="m"), default=radius, help=f"sphere radius, m (default {radius})")
    parser.add_argument("--remanence", type=bounded(unit="T"), default=remanence,
                        help=f"remanent field B, T (default {remanence})")
    parser.add_argument("--density", type=bounded(unit="kg/m^3"), default=density,
                        help=f"density, kg/m^3 (default {density})")


def add_engine_arguments(parser, dt=1e-5, contact_stiffness=None):
    parser.add_argument("--dt", type=bounded(unit="s"), default=dt, help=f"time step, s (default {dt})")
    parser.add_argument("--contact-stiffness", type=bounded(unit="N/m^1.5"), default=contact_stiffness,
                        help="Hertz constant k of F = k delta^1.5, N/m^1.5 (default: NdFeB, about 4e9 for a = 3 mm)")
    parser.add_argument("--platform", choices=PLATFORMS, default="CPU", help="OpenMM platform (default CPU)")
    parser.add_argument("--precision", choices=PRECISIONS, default=None,
                        help="precision on platforms that offer it (CUDA, OpenCL)")
    parser.add_argument("--dipole-engine", choices=DIPOLE_ENGINES, default="auto",
                        help="dipole force: 'native' (compiled, CPU/Reference), 'custom' (OpenMM custom force, any "
                             "platform) or 'auto' (native where it builds and the platform allows; default)")
    parser.add_argument("--report-interval", type=bounded(int, 1, low_inclusive=True), default=None,
                        help="steps between trajectory frames")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing run in --out")
