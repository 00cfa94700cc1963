"""``omm-magnets stiffness``: the ring's excess energy dU_N and the bending stiffness ftilde(N) (paper figure 4).

Writes ``stiffness.csv`` (one row per N) and the two panels ``fig4_delta_u.png`` (dU_N, the paper's asymptote
``A_1/N`` and, inset, the error ``|dU_N - A_1/N|`` on log-log axes with its fitted exponent) and ``fig4_ftilde.png``
(ftilde(N) and its limit) into ``--out``. The error column is evaluated with mpmath (30 digits): in float64 the
cancellation in ``U_ring - N u_chain`` leaves an absolute error of ``~1e-16 N``, which at ``N ~ 1000`` is 1 % of the
``O(N^-3)`` error being measured.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from omm_magnets.theory import energetics as en
from omm_magnets.arguments import bounded, output_directory
from omm_magnets.checkpoint import Validated, run_options_of
from omm_magnets.errors import require
from omm_magnets.simulation import writable_directory
from omm_magnets.validation import job_estimate

FIT_N_MIN = 10  # the error's exponent is fitted over N >= 10, where the next order (N^-5) is below 1 %


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "stiffness",
        help="ring minus chain energy dU_N and the bending stiffness ftilde(N): table and figure 4",
        description="Exact dU_N (ring minus infinite chain, E0 units), dU_N against the finite chain, the "
                    "paper's asymptote (pi^3/18)(zeta(3)+1/6)/N, its error and ftilde(N) = N dU_N / pi^2, for "
                    "N = n_min .. n_max; writes stiffness.csv, fig4_delta_u.png and fig4_ftilde.png.",
    )
    p.add_argument("--n-max", type=bounded(int, 2, low_inclusive=True), required=True,
                   help="largest ring (>= 12)")
    p.add_argument("--n-min", type=bounded(int, 2, low_inclusive=True), default=3,
                   help="smallest ring (>= 2, default 3)")
    p.add_argument("--out", type=output_directory, default=Path("."), help="output folder (default: current folder)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--force", action="store_true", help="run even when the estimate exceeds the job limit")
    p.set_defaults(func=main)


def stiffness_table(n_min: int, n_max: int):
    """Rows (dicts) of exact and asymptotic ring energetics for ``N = n_min .. n_max`` (E0 units)."""
    rows = []
    for n in range(n_min, n_max + 1):
        excess = en.ring_excess_energy(n)
        error = float(en.ring_excess_energy(n, dps=30) - en.RING_EXCESS_COEFFICIENTS[0] / n)
        rows.append({
            "n": n,
            "ring_energy": en.ring_energy(n),
            "finite_chain_energy": en.chain_energy(n),
            "delta_u_infinite_chain": excess,
            "delta_u_finite_chain": en.ring_excess_over_finite_chain(n),
            "delta_u_asymptotic": float(en.ring_excess_asymptotic(n, 1)),
            "error_asymptotic": error,
            "error_predicted_A3": en.RING_EXCESS_COEFFICIENTS[1] / n**3,
            "ftilde": en.ftilde(n),
            "ftilde_circumradius": en.ftilde_circumradius(n),
            "ftilde_limit": en.K_EFF_NATURAL,
        })
    return rows


def summarise(rows):
    """Fitted error exponent and headline numbers of a :func:`stiffness_table`."""
    fit = [r for r in rows if r["n"] >= FIT_N_MIN]
    exponent, prefactor = en.power_law_exponent([r["n"] for r in fit], [r["error_asymptotic"] for r in fit])
    last = rows[-1]
    return {
        "n_min": rows[0]["n"], "n_max": last["n"],
        "error_exponent": exponent, "error_prefactor": -prefactor, "fit_n_min": FIT_N_MIN,
        "error_prefactor_predicted": en.RING_EXCESS_COEFFICIENTS[1],
        "ftilde_n_max": last["ftilde"], "ftilde_limit": en.K_EFF_NATURAL,
        "ring_unfavourable_vs_infinite_chain": [r["n"] for r in rows if r["delta_u_infinite_chain"] > 0],
        "ring_favourable_vs_finite_chain": [r["n"] for r in rows if r["delta_u_finite_chain"] < 0],
    }


def plot_figure4(rows, summary, out: Path):
    """Write ``fig4_delta_u.png`` and ``fig4_ftilde.png`` into ``out``; returns their paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = np.array([r["n"] for r in rows], float)
    fine = np.linspace(n[0], n[-1], 400)
    paths = []

    fig, ax = plt.subplots(figsize=(4.6, 3.6), dpi=110)
    ax.plot(n, [r["delta_u_infinite_chain"] for r in rows], "o", ms=3.5, label=r"exact $\Delta U_N$")
    ax.plot(fine, en.ring_excess_asymptotic(fine, 1), "--", color="k", lw=1,
            label=r"$\frac{\pi^3}{18}(\zeta(3)+\frac{1}{6})N^{-1}$")
    ax.set_xlabel("$N$")
    ax.set_ylabel(r"$\Delta U_N / \mu_0 M^2 a^3$")
    ax.set_title("(a) ring minus infinite chain", fontsize=10)
    ax.legend(loc="upper right", fontsize=8, frameon=False)
    inset = ax.inset_axes([0.36, 0.22, 0.36, 0.36])
    inset.loglog(n, [abs(r["error_asymptotic"]) for r in rows], ".", ms=2.5)
    inset.loglog(fine, abs(en.RING_EXCESS_COEFFICIENTS[1]) / fine**3, "-", color="C3", lw=0.8)
    inset.set_xlabel("$N$", fontsize=7, labelpad=0)
    inset.set_ylabel(r"$|\mathcal{E}(N)|$", fontsize=7, labelpad=0)
    inset.tick_params(labelsize=6)
    inset.text(0.95, 0.9, f"slope $-{summary['error_exponent']:.3f}$", transform=inset.transAxes, ha="right",
               va="top", fontsize=7)
    fig.tight_layout()
    paths.append(out / "fig4_delta_u.png")
    fig.savefig(paths[-1])
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(4.6, 3.6), dpi=110)
    ax.plot(n, [r["ftilde"] for r in rows], "o", ms=3.5, label=r"exact $\tilde f(N) = N\Delta U_N/\pi^2$")
    ax.axhline(en.K_EFF_NATURAL, ls="--", color="k", lw=1, label=r"$\frac{\pi}{18}(\zeta(3)+\frac{1}{6})$")
    ax.set_xlabel("$N$")
    ax.set_ylabel(r"$\tilde f(N)$")
    ax.set_title("(b) dimensionless bending stiffness", fontsize=10)
    ax.legend(loc="lower right", fontsize=8, frameon=False)
    fig.tight_layout()
    paths.append(out / "fig4_ftilde.png")
    fig.savefig(paths[-1])
    plt.close(fig)
    return paths


def write_csv(rows, path: Path):
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})


def main(args) -> int:
    require(args.n_min >= 2, "--n-min", "an integer >= 2", args.n_min)
    require(args.n_max < FIT_N_MIN + 2 or args.n_min <= args.n_max - 2, "--n-min",
            f"an integer in [2, --n-max - 2 = {args.n_max - 2}]", args.n_min)
    require(args.n_max >= max(FIT_N_MIN + 2, args.n_min + 2), "--n-max",
            f"an integer >= {max(FIT_N_MIN + 2, args.n_min + 2)} (the error fit needs N >= {FIT_N_MIN})",
            args.n_max)
    require(args.n_max <= 20000, "--n-max", "<= 20000 (mpmath cost grows like N^2)", args.n_max)
    stiffness_estimate(args.n_min, args.n_max, args.force, run_options_of(args).validate_only)
    if run_options_of(args).validate_only:
        raise Validated(args.out)
    writable_directory("--out", args.out, run_options_of(args).created)
    rows = stiffness_table(args.n_min, args.n_max)
    summary = summarise(rows)
    write_csv(rows, args.out / "stiffness.csv")
    figures = plot_figure4(rows, summary, args.out)
    summary["files"] = [str(args.out / "stiffness.csv")] + [str(p) for p in figures]
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"rings N = {summary['n_min']} .. {summary['n_max']}")
    print(f"  error of the paper's asymptote dU_N - A1/N ~ {summary['error_prefactor']:.5g} N^-"
          f"{summary['error_exponent']:.4f} (fit N >= {FIT_N_MIN}); predicted A3 N^-3, "
          f"A3 = {summary['error_prefactor_predicted']:.6g}")
    print(f"  ftilde({summary['n_max']}) = {summary['ftilde_n_max']:.8f}; limit (pi/18)(zeta(3)+1/6) = "
          f"{summary['ftilde_limit']:.8f}")
    unfav = summary["ring_unfavourable_vs_infinite_chain"]
    fav = summary["ring_favourable_vs_finite_chain"]
    print(f"  ring above the infinite chain (dU_N > 0) for {len(unfav)} of {len(rows)} N"
          f"{' (all)' if len(unfav) == len(rows) else ''}")
    print(f"  ring below the finite chain for N = {_ranges(fav)}")
    for path in summary["files"]:
        print(f"  wrote {path}")
    return 0


#: Cost of one row of the table (the exact sums of one N, mpmath at 30 digits among them), wall seconds
#: ``fixed + per_n2 N^2``: measured 0.027, 0.027 and 0.061 s at N = 100, 200, 400 on the shared 2-core machine
#: (load 7-9, 2026-12-23; see omm_magnets.validation's cost models).
STIFFNESS_ROW_SECONDS = (0.03, 2.5e-7)


def stiffness_estimate(n_min: int, n_max: int, force: bool = False, validate_only: bool = False) -> None:
    """Print the estimate of a table beyond a minute, before it starts; refuse one beyond the job limit."""
    fixed, per_n2 = STIFFNESS_ROW_SECONDS
    seconds = sum(fixed + per_n2 * n * n for n in range(n_min, n_max + 1))
    job_estimate("--n-max", f"the exact energetics of rings N = {n_min} .. {n_max}", seconds, 0.0, force=force,
                 validate_only=validate_only)


def _ranges(values):
    if not values:
        return "none"
    if values == list(range(values[0], values[-1] + 1)):
        return f"{values[0]} .. {values[-1]}"
    return ", ".join(map(str, values))


__all__ = ["stiffness_table", "summarise", "plot_figure4"]
