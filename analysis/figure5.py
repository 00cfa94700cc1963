"""Figure 5 of the paper: where a clamped vertical column of magnetic spheres stands or buckles in the (G, N) plane.

``python -m omm_magnets.analysis.figure5 --out DIR`` writes

* ``DIR/fig5_buckling.png``: the paper's line ``N = 0.4817 G^(-1/3)``, the exact discrete threshold ``G_c(N)``
  (linear stability) for N = 5..40, the thresholds found by bisection with energy minimisation (the paper's
  method) at a few N, and simulated 'experiments': for each sphere (radius 1.5 to 4 mm, remanence 1.195 to
  1.4 T, the paper's range) the column is grown one sphere at a time, each N relaxed by minimisation from a
  pi/100 tilt; the largest standing N (circle) and the smallest buckling N (square) are drawn, as in the paper;
* ``DIR/fig5_thresholds.csv``: N, exact G_c, minimisation bracket, the paper's G_c, the discrete-elastica G_c;
* ``DIR/fig5_experiments.csv``: radius, remanence, G, largest standing N, smallest buckling N, the paper's N_c.
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from omm_magnets.theory.buckling import (PAPER_PREFACTOR, critical_g, critical_g_by_minimisation,
                                           discrete_elastica_critical_g, paper_critical_g, relax_column)
from omm_magnets.systems.column import MagneticColumn

THRESHOLD_N = tuple(range(5, 41))
MINIMISATION_N = (5, 8, 10, 15, 20, 30, 40)
RADII_MM = (1.5, 2.0, 2.5, 3.0, 4.0)
REMANENCES_T = (1.195, 1.3, 1.4)


def thresholds(ns=THRESHOLD_N, minimisation_ns=MINIMISATION_N, rtol=1e-5):
    """Rows ``(n, G_c exact, G_c minimisation low, high (nan where not run), paper G_c, elastica G_c)``."""
    rows = []
    for n in ns:
        exact = critical_g(n).g_c
        low = high = float("nan")
        if n in minimisation_ns:
            low, high = critical_g_by_minimisation(n, 0.8 * exact, 1.25 * exact, rtol=rtol)
        rows.append((n, exact, low, high, float(paper_critical_g(n)), discrete_elastica_critical_g(n)))
    return rows


def experiment(radius_mm: float, remanence: float, n_max: int = 60):
    """Grow a column of the given spheres until it buckles; return ``(G, largest standing N, smallest buckling N)``.

    Each N is relaxed independently from the pi/100 tilt (the 'add a sphere and look' protocol, statically).
    """
    g = MagneticColumn(2, radius_mm * 1e-3, remanence).G
    for n in range(2, n_max + 1):
        if relax_column(n, g).buckled:
            return g, n - 1, n
    raise RuntimeError(f"no buckling up to N = {n_max} at G = {g}")


def experiments(radii_mm=RADII_MM, remanences=REMANENCES_T):
    rows = []
    for a in radii_mm:
        for b in remanences:
            g, stands, buckles = experiment(a, b)
            rows.append((a, b, g, stands, buckles, PAPER_PREFACTOR * g ** (-1.0 / 3.0)))
    return rows


def plot(threshold_rows, experiment_rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array(threshold_rows, dtype=float)
    e = np.array(experiment_rows, dtype=float)
    fig, (ax, right) = plt.subplots(1, 2, figsize=(11, 4.6))
    g_line = np.geomspace(min(t[:, 1].min(), e[:, 2].min()) * 0.7, max(t[:, 1].max(), e[:, 2].max()) * 1.4, 200)
    ax.plot(g_line, PAPER_PREFACTOR * g_line ** (-1 / 3), "k--", lw=1, label=r"paper: $N_c = 0.4817\,G^{-1/3}$")
    ax.plot(t[:, 1], t[:, 0], "-", color="tab:blue", lw=1.5, label=r"exact discrete $G_c(N)$ (linear stability)")
    ax.plot(t[:, 5], t[:, 0], ":", color="tab:green", lw=1.2, label=r"discrete elastica, $K_\mathrm{eff}$ (nearest joints)")
    done = np.isfinite(t[:, 2])
    ax.plot(np.sqrt(t[done, 2] * t[done, 3]), t[done, 0], "x", color="tab:blue", ms=8, mew=1.5,
            label="minimisation from $\\pi/100$ tilt (bisection)")
    ax.plot(e[:, 2], e[:, 3], "o", mfc="none", mec="tab:orange", ms=6, label="simulated experiment: stands")
    ax.plot(e[:, 2], e[:, 4], "s", mfc="tab:red", mec="tab:red", ms=5, alpha=0.8, label="simulated experiment: buckles")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"$G = \mu_0 \rho g a / B^2$")
    ax.set_ylabel(r"$N$ (spheres, clamped one included)")
    ax.set_title("Self-buckling of a clamped vertical column (paper fig. 5)", fontsize=10)
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(True, which="both", alpha=0.25)
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())

    # Compensated view: N G_c^(1/3), the paper's constant 0.4817, resolves the few-percent differences.
    n = t[:, 0]
    right.axhline(PAPER_PREFACTOR, color="k", ls="--", lw=1, label="paper 0.4817")
    right.plot(n, n * t[:, 1] ** (1 / 3), "-o", color="tab:blue", ms=3, label="exact, N counts the clamped sphere")
    right.plot(n, (n - 1) * t[:, 1] ** (1 / 3), "-o", color="tab:purple", ms=3,
               label="exact, counting the N-1 free spheres")
    right.plot(n, n * t[:, 5] ** (1 / 3), ":", color="tab:green", label="discrete elastica with $K_\\mathrm{eff}$")
    right.plot(n[done], n[done] * np.sqrt(t[done, 2] * t[done, 3]) ** (1 / 3), "x", color="tab:blue", ms=8,
               mew=1.5, label="minimisation (bisection)")
    right.set_xlabel("N")
    right.set_ylabel(r"$N\,G_c^{1/3}$")
    right.set_title("Compensated threshold", fontsize=10)
    right.legend(fontsize=7)
    right.grid(True, alpha=0.25)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


def write_csv(path, header, rows):
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows(rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    threshold_rows = thresholds()
    experiment_rows = experiments()
    write_csv(args.out / "fig5_thresholds.csv",
              ["n", "G_c_exact", "G_c_minimisation_stands", "G_c_minimisation_buckles", "G_c_paper",
               "G_c_discrete_elastica"], threshold_rows)
    write_csv(args.out / "fig5_experiments.csv",
              ["radius_mm", "remanence_T", "G", "largest_standing_N", "smallest_buckling_N", "paper_N_c"],
              experiment_rows)
    plot(threshold_rows, experiment_rows, args.out / "fig5_buckling.png")
    print(f"wrote {args.out / 'fig5_buckling.png'}, fig5_thresholds.csv, fig5_experiments.csv")
    for n, exact, low, high, paper, _ in threshold_rows:
        if np.isfinite(low):
            print(f"N = {n:2d}: G_c exact {exact:.6e}, minimisation [{low:.6e}, {high:.6e}], "
                  f"G_c N^3 = {exact * n**3:.5f} (paper {paper * n**3:.5f})")
    for a, b, g, stands, buckles, paper_n in experiment_rows:
        print(f"a = {a} mm, B = {b} T: G = {g:.4g}, stands at N = {stands}, buckles at N = {buckles}, "
              f"paper N_c = {paper_n:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
