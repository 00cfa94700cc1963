r"""docs/cylinder.md's table of a cylinder ensemble: one row per N from an ensemble's directory.

    python benchmarks/cylinder_ensemble_table.py DIR [--lammps benchmarks/lammps_cylinder.json]

``DIR`` is what ``omm-magnets ensemble cylinder ... --out DIR`` writes, or the full report's
``REPORT/cylinder/cylinder`` (``omm-magnets reproduce --out REPORT`` runs the same ensemble): ``ensemble.json`` (the
reduction: P(roll) with its Wilson interval, V2 as the mean over the starts that gave one +- its standard error) and
``points/*/summary.json`` (each start's spheres wound, whether it rolled and its V2). A start *rolled* when it wound
one full turn of the chain (``analysis.cylinder.rolled``) and *gave a V2* when it also reached the steady window, a
quarter of the chain wound (``analysis.cylinder.steady_window``); the two counts are both in the table. LAMMPS's
column is the side by side's (3 unrelaxed perturbed starts, ``analysis.figure8.records_of_benchmark``).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from omm_magnets.analysis.figure8 import ensemble_records, records_of_benchmark
from omm_magnets.systems.cylinder import exact_v2_scaled, paper_v2_scaled

LAMMPS_JSON = Path(__file__).resolve().parent / "lammps_cylinder.json"


def _starts(directory: Path) -> dict:
    """``{N: [(start, results), ...]}`` of every finished run in ``directory/points``, starts in order."""
    runs: dict = {}
    for summary in sorted(Path(directory).glob("points/*/summary.json")):
        data = json.loads(summary.read_text())
        n = int(data["parameters"]["scene_parameters"]["n"])
        runs.setdefault(n, []).append((int(data["parameters"]["perturbation"]["start"]), data["results"]))
    return {n: sorted(rows, key=lambda row: row[0]) for n, rows in runs.items()}


def table(directory, lammps_json=LAMMPS_JSON) -> str:
    """The Markdown table of the ensemble in ``directory``."""
    reduction = json.loads((Path(directory) / "ensemble.json").read_text())
    level = f"{100 * reduction['confidence']:.0f} %"
    starts = _starts(Path(directory))
    lammps = {r["n"]: r for r in records_of_benchmark(lammps_json, sets=["P3N"]) if r["contact_model"] == "LAMMPS"} \
        if Path(lammps_json).exists() else {}
    count = max(len(rows) for rows in starts.values())
    lines = [f"| N | rolled (of {count}), P(roll) [{level} Wilson] | V2 mean +- SE (sd; starts that gave a V2) | "
             f"spheres wound (of 80), each start | rolled without a V2 | LAMMPS (3 unrelaxed starts) | eq. 4.5 | "
             "exact, inelastic |", "|---|---|---|---|---|---|---|---|"]
    for point in ensemble_records(reduction):
        n = point["n"]
        low, high = point["p_rolled_interval"]
        v2 = ("-" if point["v2_scaled"] is None else f"{point['v2_scaled']:.3g}"
              + ("" if point["v2_scaled_error"] is None else
                 f" +- {point['v2_scaled_error']:.2g} (sd {point['v2_scaled_sd']:.2g}; {point['v2_count']})"))
        rows = starts.get(n, [])
        short = [f"start {k} ({r['spheres_wound']})" for k, r in rows if r.get("rolled") and r.get("v2_scaled") is None]
        other = lammps.get(n)
        lammps_text = "-" if other is None else (
            f"{other['rolled_starts']}/{other['starts']} rolled"
            + ("" if other["v2_scaled"] is None else f", {other['v2_scaled']:.3g}")
            + ("" if other["v2_scaled_error"] is None else f" (sd {other['v2_scaled_error']:.2g})"))
        lines.append(f"| {n} | {point['rolled_starts']}/{point['starts']} [{low:.2f}, {high:.2f}] | {v2} | "
                     + ", ".join(str(r["spheres_wound"]) for _, r in rows)
                     + f" | {', '.join(short) or '-'} | {lammps_text} | {float(paper_v2_scaled(n)):.4f} | "
                       f"{0.5 * exact_v2_scaled(n):.4f} |")
    for line in reduction.get("v2_lines") or []:
        fit = line["v2_line"]
        if fit is not None:
            (a0, a1), (b0, b1), crossing = (fit["intercept_interval"], fit["slope_interval"],
                                            fit["zero_crossing_interval"])
            lines.append("")
            lines.append(f"V2 = A + B N^-2 over N = {fit['ns']}: A = {fit['intercept']:.5f} [{a0:.5f}, {a1:.5f}], "
                         f"B = {fit['slope']:.4f} [{b0:.4f}, {b1:.4f}], N_0 = {fit['zero_crossing_n']:.2f}"
                         + ("" if crossing is None else f" [{crossing[0]:.2f}, {crossing[1]:.2f}]")
                         + f" ({level} percentile bootstrap over starts, {fit['resamples']} resamples; chi^2/dof "
                           f"{fit['chi2_per_dof']:.1f})")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("directory", type=Path, help="the ensemble's output directory (ensemble.json, points/)")
    parser.add_argument("--lammps", type=Path, default=LAMMPS_JSON, help="the side by side's results")
    args = parser.parse_args(argv)
    print(table(args.directory, args.lammps), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
