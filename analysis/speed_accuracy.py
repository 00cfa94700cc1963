"""Speed against accuracy of the ring simulation: what each setting costs and what it gets wrong.

    python -m omm_magnets.analysis.speed_accuracy [--studies docs/figures/ring_studies.json] [--out PNG]

Reads the study cache written by :mod:`omm_magnets.analysis.figure6` (contact stiffness with and without the
contact offset, time step as a fraction of the contact time, N = 12, eps = 0.02) and plots the error of the
simulated n = 2 frequency against the rigid-contact normal modes versus the cost in integration steps per
oscillation period (steps are machine-independent; wall time scales with them at fixed N).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from omm_magnets.errors import InputError
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

DEFAULT_STUDIES = Path("docs/figures/ring_studies.json")


def settings_points(studies: dict, n: int = 12, amplitude: float = 0.02) -> list:
    """(steps per period, |relative error|, label, offset) of every cached run with this N and amplitude."""
    points = []
    for run in studies.values():
        if run["n"] != n or run["amplitude"] != amplitude:
            continue
        steps_per_period = run["steps"] / run["periods"]
        label = f"k x {run['stiffness_factor']:g}, dt {run['dt_fraction']:g} t_c"
        points.append((steps_per_period, abs(run["relative_difference_modes"]), label, run["offset"]))
    if not points:
        raise InputError(f"--studies: no runs with N = {n} and eps = {amplitude} in the study file")
    return sorted(points)


def speed_accuracy_figure(points, out_png) -> None:
    fig = Figure(figsize=(6.4, 4.4), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for offset, marker, name in (("auto", "o", "contact offset (spacing 2a)"), ("none", "s", "plain Hertz")):
        chosen = [p for p in points if p[3] == offset]
        ax.loglog([p[0] for p in chosen], [100 * p[1] for p in chosen], marker, mfc="none", label=name)
        for steps, error, label, _ in chosen:
            ax.annotate(label, (steps, 100 * error), fontsize=6, xytext=(3, 3), textcoords="offset points")
    ax.axhline(0.5, color="0.5", lw=0.8, ls="--", label="issue's 0.5 % bound")
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("integration steps per oscillation period (cost)")
    ax.set_ylabel(r"|$\Omega N^2$ / rigid-contact modes $- 1$|  (%)")
    ax.set_title(r"ring N = 12, $\varepsilon$ = 0.02: accuracy against cost", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_png)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--studies", type=Path, default=DEFAULT_STUDIES, help="figure6's ring_studies.json")
    parser.add_argument("--out", type=Path, default=Path("docs/figures/ring_speed_accuracy.png"))
    args = parser.parse_args(argv)
    if not args.studies.exists():
        raise SystemExit(f"--studies: {args.studies} does not exist; run python -m omm_magnets.analysis.figure6 first")
    points = settings_points(json.loads(args.studies.read_text()))
    speed_accuracy_figure(points, args.out)
    for steps, error, label, offset in points:
        print(f"{steps:9.0f} steps/period  {100 * error:8.4f} %  {label}, offset {offset}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
