"""Issue 20, second part: the self-assembling cylinder on the DEM contact law (Hertz + restitution damping +
Mindlin springs with history), measured with ``omm-magnets sweep cylinder`` on the issue's parameter set
(a = 3 mm, B = 1.195 T, E = 1e9 Pa, e = 0.5, mu = 0.3, P = 3N, M = 80, 2.5 s, dt as the run chooses):

* the threshold N (smallest N that rolls, N = 6..16) with and without gravity, with P = 3N and P = 6N;
* whether V2 = v_inf^2 mu0 rho / B^2 is linear in N^-2 (weighted fit, intercept, zero crossing, chi^2);
* the a dependence (2.5, 4, 5 mm) of the threshold and of V2;
* the sensitivity to mu (0.2, 0.3, 0.5), e (0.3, 0.5, 0.8) and E (1e8, 1e9, 1e10 Pa) at N = 10 and 14.

    python benchmarks/cylinder_sensitivity.py --run --cache out/cylinder_sensitivity        # the sweeps (resumable)
    python benchmarks/cylinder_sensitivity.py --cache out/cylinder_sensitivity \\
        --json benchmarks/cylinder_sensitivity.json --figure docs/figures/cylinder_sensitivity.png

``--run`` runs every sweep of :data:`SWEEPS` (``--only NAME ...``: those), one after the other, each
``omm-magnets sweep cylinder ... --workers 1`` in ``CACHE/<name>`` (finished points are skipped when run again);
without ``--run`` the script only reads the cached points (``CACHE/<name>/points/*/summary.json``) and reduces them.
One start a point (the starts are relaxed to rest, so a point is deterministic; its scatter is the side by side's,
``benchmarks/lammps_cylinder.json``). Results: docs/cylinder.md, "From the new model".
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from omm_magnets.analysis.cylinder import v2_line
from omm_magnets.systems.cylinder import exact_v2_scaled, paper_v2_scaled

#: The issue's parameter set: every sweep's fixed options unless it overrides them.
BASE = {"radius": 3e-3, "youngs_modulus": 1e9, "restitution": 0.5, "friction": 0.3, "duration": 2.5}
#: The time step: the side by side's 1e-5 s at a = 3 mm, E = 1e9 Pa (0.245 of the loaded contact time; every
#: ledger term within 0.2 % of its value at 5e-6 s, docs/cylinder.md), scaled with the contact time
#: (Hertz: proportional to a and to E^-2/5) so that every point keeps that ratio, at most 1e-5 s. The run's own
#: rule (0.1 of the contact time, 4.1e-6 s here) would take 2.4x the CPU time for the ~60 runs.
def time_step(radius, youngs_modulus) -> float:
    return float(min(1e-5, 1e-5 * (radius / 3e-3) * (youngs_modulus / 1e9) ** -0.4))


#: Options of every point that do not change the physics: one thread (one core stays free on this 2-core
#: machine), no pictures.
RUN_ONLY = {"threads": 1, "no_pictures": "true"}

N_ALL = list(range(6, 17))


def _sweeps() -> list:
    """(name, group, n values, overrides of BASE), in the order they are run (most wanted first)."""
    sweeps = [("base", "threshold", N_ALL, {})]
    sweeps.append(("no_gravity", "threshold", [6, 7, 8, 9, 10, 11, 12, 14, 16], {"gravity": 0.0}))
    for n in (6, 7, 8, 9, 10, 12):
        sweeps.append((f"seed6N_n{n}", "threshold", [n], {"seed": 6 * n}))
    for key, values in (("friction", (0.2, 0.5)), ("restitution", (0.3, 0.8)), ("youngs_modulus", (1e8, 1e10))):
        for value in values:
            sweeps.append((f"{key}_{value:g}", "sensitivity", [10, 14], {key: value}))
    for radius in (2.5e-3, 4e-3, 5e-3):
        ns = [8, 9, 10, 12, 16] if radius == 5e-3 else [8, 10, 12, 16]     # 5 mm: 8 stalls, 10 rolls
        sweeps.append((f"radius_{radius * 1e3:g}mm", "radius", ns, {"radius": radius}))
    return sweeps


SWEEPS = _sweeps()


def sweep_command(name, ns, overrides, cache) -> list:
    options = {**BASE, **overrides}
    options["dt"] = f"{time_step(options['radius'], options['youngs_modulus']):.4g}"
    options.update(RUN_ONLY)
    command = [sys.executable, "-m", "omm_magnets.cli", "sweep", "cylinder",
               "--param", "n=" + ",".join(str(n) for n in ns)]
    for key, value in options.items():
        command += ["--set", f"{key}={value}"]
    return command + ["--workers", "1", "--no-progress", "--out", str(Path(cache) / name)]


def record_of(summary: dict, sweep: str, group: str, analysed: dict | None = None) -> dict:
    """One point: the run's summary, with rolled/V2 from ``analysed`` (the summary rebuilt by the current
    ``runs.cylinder.analyze``) where given; the run's own V2 is kept as ``v2_scaled_at_run``."""
    scene = summary["parameters"]["scene_parameters"]
    r = (analysed or summary)["results"]
    budget = summary["results"].get("energy_budget") or {}
    wound = r["wound_over_time"]
    one_turn = next((t for t, k in zip(wound["t_s"], wound["spheres"]) if k >= scene["n"]), None)
    return {"sweep": sweep, "group": group, "n": scene["n"], "seed": scene["seed"], "radius": scene["radius"],
            "gravity": scene.get("gravity"), "friction": scene.get("friction"),
            "restitution": scene.get("restitution"), "youngs_modulus": scene["youngs_modulus"],
            "dt_s": summary["parameters"].get("dt"), "rolled": bool(r["rolled"]), "ending": r.get("ending"),
            "spheres_wound": r.get("spheres_wound"), "duration_s": summary.get("duration_s"),
            "time_to_one_turn_s": one_turn, "v_inf_m_s": r.get("v_inf_m_s"),
            "v_inf_error_m_s": r.get("v_inf_error_m_s"), "v2_scaled": r.get("v2_scaled"),
            "v2_scaled_error": r.get("v2_scaled_error"),
            "v2_scaled_at_run": summary["results"].get("v2_scaled"),
            "window_s": (r.get("terminal_velocity") or {}).get("window"),
            "window_at_run_s": (summary["results"].get("terminal_velocity") or {}).get("window"),
            "energy_J": {k: budget.get(k) for k in ("magnetic_released_J", "elastic_J", "potential_gravity_J",
                                                    "kinetic_J", "dissipated_total_J", "closure_relative")},
            "wall_seconds": (summary.get("timing") or {}).get("wall_seconds"),
            "wound_over_time": wound}


def analysed_summary(directory: Path) -> dict:
    """The run's summary rebuilt from its trajectory by the current analysis (cached in ``reanalysis.json``)."""
    import hashlib
    import omm_magnets.analysis.cylinder as reductions
    from omm_magnets.runs.cylinder import analyze
    version = hashlib.sha1(Path(reductions.__file__).read_bytes()).hexdigest()[:12]
    cached = directory / f"reanalysis_{version}.json"      # redone when the analysis changes
    if cached.exists():
        return json.loads(cached.read_text())
    result = json.loads(json.dumps(analyze(directory, mechanisms=False), default=float))
    cached.write_text(json.dumps(result))
    return result


def collect(cache) -> list:
    records = []
    for name, group, ns, overrides in SWEEPS:
        for path in sorted((Path(cache) / name / "points").glob("*/summary.json")):
            summary = json.loads(path.read_text())
            records.append(record_of(summary, name, group, analysed_summary(path.parent)))
    return records


def threshold(records) -> dict:
    """Smallest N that rolled, and the largest N below it that did not, over the N measured."""
    measured = sorted((r["n"], r["rolled"]) for r in records)
    rolled = [n for n, ok in measured if ok]
    if not rolled:
        return {"threshold": None, "measured": measured}
    first = rolled[0]
    above_all = all(ok for n, ok in measured if n >= first)
    return {"threshold": first, "all_above_roll": above_all, "largest_stalled": max(
        [n for n, ok in measured if not ok], default=None), "measured": [[n, ok] for n, ok in measured]}


def scatter_floor(path=Path(__file__).with_name("lammps_cylinder.json")) -> float:
    """The median relative run-to-run scatter of V2 (sd / mean over three perturbed starts) at N >= 10 in the side
    by side, both codes: the least error a single run's V2 can have."""
    statistics = json.loads(Path(path).read_text())["statistics"].values()
    return float(np.median([s["v2_std"] / s["v2_mean"] for s in statistics
                            if s["n"] >= 10 and s["v2_std"] and s["v2_mean"]]))


def line_in_n2(records) -> dict | None:
    """Weighted least squares V2 = A + B N^-2 over the runs that rolled (weights 1/error^2, the error of a run its
    window error (halves and fit), at least :func:`scatter_floor` of V2, so that one run's small window error
    does not dominate), with chi^2 and the zero crossing N_0 = sqrt(-B/A)."""
    points = [(r["n"], r["v2_scaled"], r["v2_scaled_error"]) for r in records
              if r["rolled"] and r["v2_scaled"] is not None]
    if len(points) < 3:
        return None
    n, v2, error = (np.array(c, float) for c in zip(*points))
    floor = scatter_floor()
    error = np.maximum(np.nan_to_num(error, nan=0.0), floor * np.abs(v2))
    fit = v2_line(n, v2, error)
    return {"n": fit["ns"], "intercept": fit["intercept"], "intercept_error": fit["intercept_error"],
            "slope": fit["slope"], "slope_error": fit["slope_error"], "chi2": fit["chi2_per_dof"] * (len(n) - 2),
            "dof": len(n) - 2, "error_floor_relative": floor, "zero_crossing_n": fit["zero_crossing_n"],
            "paper_intercept": paper_v2_scaled(float("inf")), "paper_slope": float(
                (paper_v2_scaled(10.0) - paper_v2_scaled(float("inf"))) * 100.0)}


def reduce(records) -> dict:
    by_sweep = {}
    for r in records:
        by_sweep.setdefault(r["sweep"], []).append(r)
    thresholds = {}
    for name, label in (("base", "P = 3N, gravity"), ("no_gravity", "P = 3N, no gravity")):
        if name in by_sweep:
            thresholds[label] = threshold(by_sweep[name])
    seed6 = [r for name, rs in by_sweep.items() if name.startswith("seed6N") for r in rs]
    if seed6:
        thresholds["P = 6N, gravity"] = threshold(seed6)
    for name, rs in by_sweep.items():
        if name.startswith("radius"):
            thresholds[f"a = {rs[0]['radius'] * 1e3:g} mm, P = 3N, gravity"] = threshold(rs)
    lines = {}
    for name in ("base", "no_gravity"):
        if name in by_sweep:
            lines[name] = line_in_n2(by_sweep[name])
            lines[f"{name}, N >= 10"] = line_in_n2([r for r in by_sweep[name] if r["n"] >= 10])
    for name, rs in by_sweep.items():
        if name.startswith("radius"):
            lines[name] = line_in_n2(rs)
    theory = {n: {"paper_eq_4_5": paper_v2_scaled(n), "exact": exact_v2_scaled(n),
                  "exact_inelastic_capture": 0.5 * exact_v2_scaled(n)} for n in N_ALL}
    return {"parameters": {"base": BASE, "run_only": RUN_ONLY,
                           "sweeps": [{"name": s[0], "group": s[1], "n": s[2], "overrides": s[3]} for s in SWEEPS]},
            "runs": records, "thresholds": thresholds, "v2_lines": lines, "theory": theory}


def figure(data, path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    runs = data["runs"]
    fig, axes = plt.subplots(1, 3, figsize=(16, 5))
    ax = axes[0]
    styles = {"base": ("tab:red", "o", "a = 3 mm, P = 3N"), "no_gravity": ("tab:pink", "s", "no gravity"),
              "seed6N": ("tab:brown", "^", "P = 6N"), "radius_2.5mm": ("tab:orange", "v", "a = 2.5 mm"),
              "radius_4mm": ("tab:cyan", "D", "a = 4 mm"), "radius_5mm": ("tab:blue", "P", "a = 5 mm")}
    for key, (colour, marker, label) in styles.items():
        rs = [r for r in runs if r["sweep"] == key or (key == "seed6N" and r["sweep"].startswith("seed6N"))]
        rolled = [r for r in rs if r["rolled"] and r["v2_scaled"] is not None]
        if rolled:
            ax.errorbar([r["n"]**-2 for r in rolled], [r["v2_scaled"] for r in rolled],
                        yerr=[r["v2_scaled_error"] or 0 for r in rolled], fmt=marker, color=colour, label=label)
        stalled = [r for r in rs if not r["rolled"]]
        if stalled:
            ax.plot([r["n"]**-2 for r in stalled], [0.0] * len(stalled), marker, mfc="none", color=colour)
        line = data["v2_lines"].get(key)
        if line:
            x = np.linspace(0, 1 / 36, 50)
            ax.plot(x, line["intercept"] + line["slope"] * x, "-", color=colour, lw=0.8)
    ns = np.arange(6, 17)
    ax.plot(ns**-2.0, [paper_v2_scaled(n) / 5 for n in ns], "k--", lw=0.8, label="eq. 4.5 / 5")
    ax.plot(ns**-2.0, [0.5 * exact_v2_scaled(int(n)) / 3 for n in ns], "k:", lw=0.8, label="exact inelastic / 3")
    ax.set_ylim(bottom=-0.0005)
    ax.set_xlabel("N^-2")
    ax.set_ylabel("V2 = v^2 mu0 rho / B^2 (open: stalled)")
    ax.set_title("threshold and N^-2 law")
    ax.legend(fontsize=7)
    for ax, n in zip(axes[1:], (10, 14)):
        labels, values, colours = [], [], []
        base = [r for r in runs if r["sweep"] == "base" and r["n"] == n]
        rs = base + [r for r in runs if r["group"] == "sensitivity" and r["n"] == n]
        for r in rs:
            labels.append("base" if r["sweep"] == "base" else r["sweep"].replace("youngs_modulus", "E")
                          .replace("restitution", "e").replace("friction", "mu"))
            values.append(r["v2_scaled"] if r["rolled"] and r["v2_scaled"] is not None else 0.0)
            colours.append("tab:red" if r["rolled"] else "0.7")
        ax.bar(range(len(values)), values, color=colours)
        for k, r in enumerate(rs):
            if not r["rolled"]:
                ax.text(k, 0, "stalls", ha="center", va="bottom", rotation=90, fontsize=8)
        ax.set_xticks(range(len(values)))
        ax.set_xticklabels(labels, rotation=45, ha="right", fontsize=8)
        ax.set_title(f"N = {n}: sensitivity (grey: stalled)")
        ax.set_ylabel("V2")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def _cell(r) -> str:
    if r is None:
        return "-"
    if not r["rolled"]:
        return f"stalls ({r['spheres_wound']} wound in {r['duration_s']:.2g} s)"
    v2 = f"{r['v2_scaled']:.5f} +- {r['v2_scaled_error']:.1g}" if r["v2_scaled"] is not None else "no window"
    return f"rolls, V2 = {v2} ({r['spheres_wound']} wound in {r['duration_s']:.2g} s)"


def markdown(data) -> str:
    """The tables of docs/cylinder.md ("From the new model")."""
    runs = data["runs"]
    find = {}
    for r in runs:
        find[(r["sweep"].split("_n")[0] if r["sweep"].startswith("seed6N") else r["sweep"], r["n"])] = r
    lines = ["| N | P = 3N, gravity | P = 3N, no gravity | P = 6N, gravity | eq. 4.5 | exact, inelastic |",
             "|---|---|---|---|---|---|"]
    for n in N_ALL:
        t = data["theory"][n] if n in data["theory"] else data["theory"][str(n)]
        lines.append(f"| {n} | {_cell(find.get(('base', n)))} | {_cell(find.get(('no_gravity', n)))} | "
                     f"{_cell(find.get(('seed6N', n)))} | {t['paper_eq_4_5']:.4f} | {t['exact']:.4f}, "
                     f"{t['exact_inelastic_capture']:.4f} |")
    lines += ["", "| fit V2 = A + B N^-2 | N used | A | B | chi^2 / dof | zero crossing N_0 |", "|---|---|---|---|---|---|"]
    for name, line in data["v2_lines"].items():
        if line:
            n0 = f"{line['zero_crossing_n']:.2f}" if line["zero_crossing_n"] else "-"
            lines.append(f"| {name} | {min(line['n'])}-{max(line['n'])} ({len(line['n'])} runs) | "
                         f"{line['intercept']:.5f} +- {line['intercept_error']:.5f} | {line['slope']:.3f} +- "
                         f"{line['slope_error']:.3f} | {line['chi2']:.1f} / {line['dof']} | {n0} |")
    lines.append(f"| paper eq. 4.5 | | {data['v2_lines'].get('base', {}) and data['v2_lines']['base']['paper_intercept']:.5f} "
                 f"| {data['v2_lines']['base']['paper_slope']:.3f} | | 6.17 |" if data["v2_lines"].get("base") else "")
    radii = sorted({r["radius"] for r in runs if r["group"] == "radius"} | {3e-3})
    ns = sorted({r["n"] for r in runs if r["group"] == "radius"})
    if ns:
        lines += ["", "| N | " + " | ".join(f"a = {a * 1e3:g} mm" for a in radii) + " |",
                  "|---" * (len(radii) + 1) + "|"]
        for n in ns:
            cells = [_cell(find.get(("base" if abs(a - 3e-3) < 1e-12 else f"radius_{a * 1e3:g}mm", n))) for a in radii]
            lines.append(f"| {n} | " + " | ".join(cells) + " |")
    sens = [r for r in runs if r["group"] == "sensitivity"]
    if sens:
        lines += ["", "| change (rest as the issue's set) | N = 10 | N = 14 |", "|---|---|---|",
                  f"| none (mu 0.3, e 0.5, E 1e9 Pa) | {_cell(find.get(('base', 10)))} | {_cell(find.get(('base', 14)))} |"]
        for name, group, n_values, overrides in SWEEPS:
            if group == "sensitivity":
                label = ", ".join(f"{k} = {v:g}" for k, v in overrides.items())
                lines.append(f"| {label} | {_cell(find.get((name, 10)))} | {_cell(find.get((name, 14)))} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cache", default="out/cylinder_sensitivity", help="the sweeps' output folders")
    parser.add_argument("--run", action="store_true", help="run the sweeps (finished points are skipped)")
    parser.add_argument("--only", nargs="*", help="with --run: only these sweeps (names of SWEEPS)")
    parser.add_argument("--json", help="write the reduction here")
    parser.add_argument("--figure", help="write the figure here")
    parser.add_argument("--markdown", action="store_true", help="print the tables of docs/cylinder.md")
    args = parser.parse_args(argv)
    if args.run:
        for name, group, ns, overrides in SWEEPS:
            if args.only and name not in args.only:
                continue
            command = sweep_command(name, ns, overrides, args.cache)
            print(" ".join(command[2:]), flush=True)
            subprocess.run(command, check=False)
    data = reduce(collect(args.cache))
    if args.json:
        Path(args.json).write_text(json.dumps(data, indent=1) + "\n")
    if args.figure:
        figure(data, args.figure)
    if args.markdown:
        print(markdown(data))
    else:
        print(json.dumps({"thresholds": data["thresholds"], "v2_lines": data["v2_lines"]}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
