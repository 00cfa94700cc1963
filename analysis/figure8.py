"""Figure 8 of the paper from a sweep: ``v_inf^2 mu0 rho / B^2`` against ``N^-2`` for the self-assembling
cylinder, several sphere sizes, with and without dissipation, beside the paper's line (eq. 4.5), its line with the
efficiency ``alpha -> alpha (6.17/9)^2``, and the exact-energetics line; from an ensemble of perturbed starts
(:func:`ensemble_figure`, the report's) with error bars and a second panel, the probability of rolling against N.

    python -m omm_magnets.analysis.figure8 --n 6 8 10 12 14 16 --radii 3e-3 6e-3 --straight 30 \\
        --duration 0.5 --out out/figure8

Each point is one ``omm-magnets run cylinder`` (through :func:`omm_magnets.runs.cylinder.run_cylinder`) in
``OUT/<label>/``; a finished run is reused (its ``summary.json``), so the sweep can be resumed. The results go
to ``OUT/figure8.json`` and the figure to ``OUT/fig8_v2_vs_N-2.png`` (``--figure`` to put it elsewhere, e.g.
``docs/figures/``). How long it takes here: see ``docs/cylinder.md``.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from omm_magnets.engine import EngineOptions
from omm_magnets.runs.cylinder import run_cylinder
from omm_magnets.simulation import write_json
from omm_magnets.systems.cylinder import CylinderScene, exact_v2_scaled, paper_v2_scaled, PAPER


def label(n, radius, dissipation):
    return f"N{n}_a{radius * 1e3:g}mm_{'full' if dissipation else 'nodiss'}"


def sweep(ns, radii, out, straight=30, duration=0.5, dt=None, dissipation=(True, False), platform="Reference",
          **scene_options) -> list:
    """Run (or reuse) every point; return one record per run."""
    out = Path(out)
    records = []
    for dissipative in dissipation:
        for radius in radii:
            for n in ns:
                directory = out / label(n, radius, dissipative)
                summary_path = directory / "summary.json"
                if summary_path.exists():
                    summary = json.loads(summary_path.read_text())
                else:
                    scene = CylinderScene(n, straight=straight, radius=radius, dissipation=dissipative,
                                          **scene_options)
                    summary = run_cylinder(scene, directory, duration, dt,
                                           EngineOptions(platform=platform, dipole_engine="auto"), progress=False,
                                           overwrite=True)
                records.append(record_of(summary))
                print(json.dumps(records[-1]), flush=True)
    write_json(out / "figure8.json", {"records": records})
    return records


def record_of(summary: dict) -> dict:
    """One point of the figure from a run's summary.json."""
    scene = summary["parameters"]["scene_parameters"]
    r = summary["results"]
    return {"n": scene["n"], "radius": scene["radius"], "dissipation": scene["dissipation"],
            "contact_model": scene.get("contact_model", "full"), "youngs_modulus": scene["youngs_modulus"],
            "straight": scene["straight"], "seed": scene["seed"], "rolled": r["rolled"], "v2_scaled": r["v2_scaled"],
            "v2_scaled_error": r["v2_scaled_error"], "v_inf_m_s": r["v_inf_m_s"],
            "v_inf_error_m_s": r["v_inf_error_m_s"], "fraction_wound": r["fraction_wound"], "ending": r["ending"],
            "duration_s": summary["duration_s"], "wall_seconds": (summary.get("timing") or {}).get("wall_seconds"),
            "steps_per_second": (summary.get("timing") or {}).get("steps_per_second")}


def records_of_benchmark(path, sets=None) -> list:
    """Points of the figure from ``benchmarks/lammps_cylinder.json``: one per (measurement set, code, N), V2 the
    mean over the starts that rolled, its error bar their standard deviation (``sets``: only these sets, e.g.
    ``["P3N", "P3N_gravity0.0"]``)."""
    data = json.loads(Path(path).read_text())
    runs = {}
    for run in data["runs"]:
        runs.setdefault((_set_of(run["key"]), run["code"], run["n"]), []).append(run)
    records = []
    for (group, code, n), starts in sorted(runs.items()):
        if sets is not None and group not in sets:
            continue
        scene = starts[0]["scene"]
        v2 = [r["v2_scaled"] for r in starts if r["v2_scaled"] is not None]
        rolled = any(r["rolled"] for r in starts) and bool(v2)
        records.append({"n": n, "radius": scene["radius"], "dissipation": scene["dissipation"],
                        "contact_model": "LAMMPS" if code == "lammps" else "omm-magnets", "set": group,
                        "youngs_modulus": scene["youngs_modulus"], "straight": scene["straight"],
                        "seed": scene["seed"], "gravity": scene["gravity"], "rolled": rolled,
                        "rolled_starts": sum(bool(r["rolled"]) for r in starts), "starts": len(starts),
                        "v2_scaled": float(np.mean(v2)) if rolled else None,
                        "v2_scaled_error": float(np.std(v2, ddof=1)) if len(v2) > 1 else
                        (starts[0]["v2_scaled_error"] if rolled else None)})
    return records


def _set_of(key: str) -> str:
    import re
    return re.sub(r"_s\d+", "", key.split("_", 2)[2], count=1)


def collect(directories) -> list:
    """Records of finished runs (any directories holding a summary.json)."""
    return [record_of(json.loads((Path(d) / "summary.json").read_text())) for d in directories
            if (Path(d) / "summary.json").exists()]


def _colour(record, turns) -> str:
    """One colour per model: the package (red), LAMMPS (black), the older package models, no dissipation (blue)."""
    if not record["dissipation"]:
        return "tab:blue" if turns < 5 else "tab:purple"
    colours = {"full": "tab:red", "native": "tab:orange", "omm-magnets": "tab:red", "LAMMPS": "k"}
    colour = colours.get(record.get("contact_model", "full"), "tab:green")
    if record.get("gravity") == 0 or turns > 4 or abs(record["radius"] - 3e-3) > 1e-9:
        colour = {"tab:red": "tab:pink", "k": "tab:gray"}.get(colour, colour) if record.get("gravity") == 0 else \
            {"tab:red": "tab:brown", "k": "tab:olive"}.get(colour, colour) if turns > 4 else \
            {"tab:red": "tab:orange", "k": "tab:cyan"}.get(colour, colour)
    return colour


def figure(records, path, lines=()) -> None:
    """The figure from ``records`` (:func:`record_of`, :func:`records_of_benchmark`); ``lines``: fitted lines
    ``(label, fit, colour)``, ``fit`` as :func:`omm_magnets.analysis.cylinder.v2_line` returns (None: skipped)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    x = np.linspace(0, 1 / 36, 100)
    n = np.where(x > 0, x, np.nan) ** -0.5
    ax.plot(x, paper_v2_scaled(n), "k--", label="paper eq. 4.5")
    ax.plot(x, paper_v2_scaled(n, efficiency=PAPER["efficiency"]), "k:", label="eq. 4.5, alpha x 0.47")
    ns = np.arange(4, 25)
    exact = np.array([exact_v2_scaled(int(k)) for k in ns])
    ax.plot(ns**-2.0, exact, "g-", lw=1, label="exact energetics (energy balance)")
    ax.plot(ns**-2.0, 0.5 * exact, "g--", lw=1, label="exact, inelastic capture (v^2 / 2)")
    for name, fit, colour in lines:
        if fit is not None:
            ax.plot(x, fit["intercept"] + fit["slope"] * x, "-.", color=colour, lw=1,
                    label=f"{name}: {fit['intercept']:.4f} {fit['slope']:+.3f} N^-2")
    markers, seen = {}, set()
    for record in records:
        turns = round(record.get("seed", 3 * record["n"]) / record["n"])
        key = (record["radius"], record["dissipation"], record.get("contact_model", "full"), turns,
               record["youngs_modulus"], record.get("gravity"))
        style = markers.setdefault(key, "osD^v<>p"[len(markers) % 8])
        rolled = record["rolled"] and record["v2_scaled"] is not None
        model = record.get("contact_model", "full")
        model = {"full": "omm-magnets, Hertz-Mindlin"}.get(model, model if model in ("LAMMPS", "omm-magnets")
                                                              else f"{model} contact model") \
            if record["dissipation"] else "no dissipation"
        name = (f"a = {record['radius'] * 1e3:g} mm, {model}, P = {turns}N, "
                f"E = {record['youngs_modulus']:.2g} Pa" + (", no gravity" if record.get("gravity") == 0 else ""))
        ax.errorbar(record["n"] ** -2.0, record["v2_scaled"] if rolled else 0.0,
                    yerr=record["v2_scaled_error"] if rolled else None, marker=style, ls="none",
                    color=_colour(record, turns), mfc=None if rolled else "none",
                    label=None if key in seen else name)
        seen.add(key)
    ax.axhline(0, color="grey", lw=0.5)
    ax.set_xlabel("N^-2")
    ax.set_ylabel("v_inf^2 mu0 rho / B^2")
    ax.set_ylim(-0.002, 0.016)
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title("self-assembling cylinder (open: did not roll, plotted at 0)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def ensemble_records(reduction: dict) -> list:
    """One point of the figure per N of an ensemble (:func:`omm_magnets.ensemble.reduce_ensemble` of a cylinder
    run over N): V2 the mean over the starts that gave one (a start gives a V2 when it reaches the steady window,
    a quarter of the chain wound; it rolled when it wound one turn, so a start can roll without a V2: ``v2_count``
    against ``rolled_starts``), its error bar the standard error of that mean (the
    spread where one start rolled: None), and how many starts rolled with the Wilson interval of P(roll)."""
    records = []
    for point in reduction["points"]:
        options, q = point["options"], point["quantities"].get("v2_scaled") or {}
        rolled = point["probabilities"].get("rolled") or {}
        records.append({"n": int(options["n"]), "radius": float(options.get("radius", 3e-3)),
                        "dissipation": str(options.get("no_dissipation", "false")).lower() != "true",
                        "contact_model": "omm-magnets", "starts": len(point["starts"]),
                        "rolled_starts": rolled.get("successes", 0), "p_rolled": rolled.get("p"),
                        "p_rolled_interval": [rolled.get("low"), rolled.get("high")],
                        "rolled": bool(rolled.get("successes")) and q.get("mean") is not None,
                        "v2_scaled": q.get("mean"), "v2_scaled_error": q.get("standard_error"),
                        "v2_scaled_sd": q.get("sd"), "v2_count": q.get("count", 0)})
    return sorted(records, key=lambda r: r["n"])


def ensemble_figure(records, path, lines=(), lammps=(), confidence: float = 0.95, title: str = "") -> None:
    """Figure 8 from an ensemble: (left) V2 = v_inf^2 mu0 rho / B^2 against N^-2, the mean over the starts that
    rolled with its standard error, beside eq. 4.5, the exact energetics and the fitted ``lines`` (``(label, fit,
    colour)``, :func:`omm_magnets.analysis.ensemble.bootstrap_v2_line` or ``v2_line``); (right) P(roll | N) with
    its Wilson interval at ``confidence`` and the experiments' threshold 9 +- 1 as a band. ``records``:
    :func:`ensemble_records`; ``lammps``: :func:`records_of_benchmark`'s (mean and sd of its starts, and the
    fraction that rolled)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from omm_magnets.analysis.ensemble import wilson_interval

    fig, (left, right) = plt.subplots(1, 2, figsize=(11.0, 4.6))
    x = np.linspace(0, 1 / 36, 100)
    n = np.where(x > 0, x, np.nan) ** -0.5
    left.plot(x, paper_v2_scaled(n), "k--", label="paper eq. 4.5")
    left.plot(x, paper_v2_scaled(n, efficiency=PAPER["efficiency"]), "k:", label="eq. 4.5, alpha x 0.47")
    ns = np.arange(5, 25)
    exact = np.array([exact_v2_scaled(int(k)) for k in ns])
    left.plot(ns**-2.0, exact, "g-", lw=1, label="exact energetics")
    left.plot(ns**-2.0, 0.5 * exact, "g--", lw=1, label="exact, inelastic capture")
    for name, fit, colour in lines:
        if fit is not None:
            crossing = fit.get("zero_crossing_n")
            left.plot(x, fit["intercept"] + fit["slope"] * x, "-.", color=colour, lw=1,
                      label=f"{name}: {fit['intercept']:.4f} {fit['slope']:+.3f} N^-2"
                            + ("" if crossing is None else f", N_0 = {crossing:.2f}"))
    for group, colour, marker, label in ((records, "tab:red", "o", "omm-magnets: mean +- standard error"),
                                         (lammps, "k", "s", "LAMMPS granular: mean +- sd of its starts")):
        shown = False
        for r in group:
            rolled = r["rolled"] and r["v2_scaled"] is not None
            left.errorbar(r["n"] ** -2.0, r["v2_scaled"] if rolled else 0.0,
                          yerr=(r.get("v2_scaled_error") or 0.0) if rolled else None, marker=marker, ls="none",
                          color=colour, mfc=None if rolled else "none", capsize=3, ms=5,
                          label=label if rolled and not shown else None)
            shown = shown or rolled
            k, trials = r.get("rolled_starts"), r.get("starts")
            if trials:
                low, high = wilson_interval(k, trials, confidence)
                p = k / trials
                right.errorbar(r["n"] + (0.12 if group is lammps else 0.0), p, yerr=[[p - low], [high - p]],
                               marker=marker, ls="none", color=colour, capsize=3, ms=5,
                               label=(f"omm-magnets ({trials} starts a point)" if group is records else
                                      f"LAMMPS ({trials} starts a point)") if r is group[0] else None)
    left.axhline(0, color="grey", lw=0.5)
    left.set_xlabel("N^-2")
    left.set_ylabel("v_inf^2 mu0 rho / B^2")
    left.set_ylim(-0.001, 0.016)
    left.legend(fontsize=7, loc="upper right")
    left.set_title("terminal velocity (open, at 0: no start rolled)", fontsize=9)
    right.axvspan(8, 10, color="tab:blue", alpha=0.15, label="experiments: N >= 9 +- 1")
    right.axvline(PAPER["critical_turn_theory"], color="k", ls="--", lw=1, label="eq. 4.5: N_c = 6.17")
    right.set_xlabel("N (spheres a turn)")
    right.set_ylabel(f"P(roll | N), {100 * confidence:.0f} % Wilson interval")
    right.set_ylim(-0.05, 1.05)
    right.legend(fontsize=7, loc="lower right")
    right.set_title("probability that a perturbed start rolls", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, nargs="+", default=list(range(6, 17, 2)))
    parser.add_argument("--radii", type=float, nargs="+", default=[3e-3, 6e-3])
    parser.add_argument("--straight", type=int, default=30)
    parser.add_argument("--duration", type=float, default=0.5)
    parser.add_argument("--dt", type=float, default=None)
    parser.add_argument("--full-only", action="store_true", help="skip the runs without dissipation")
    parser.add_argument("--collect", type=Path, nargs="+", default=None,
                        help="draw the figure from these finished run directories instead of running a sweep")
    parser.add_argument("--benchmark", type=Path, default=None,
                        help="draw the figure from benchmarks/lammps_cylinder.json (both codes, every measurement set)")
    parser.add_argument("--sets", nargs="+", default=None, help="with --benchmark: only these measurement sets")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--figure", type=Path, default=None)
    args = parser.parse_args(argv)
    start = time.perf_counter()
    if args.collect or args.benchmark:
        records = (collect(args.collect) if args.collect else []) + \
            (records_of_benchmark(args.benchmark, args.sets) if args.benchmark else [])
        args.out.mkdir(parents=True, exist_ok=True)
        write_json(args.out / "figure8.json", {"records": records})
        figure(records, args.figure or args.out / "fig8_v2_vs_N-2.png")
        return 0
    records = sweep(args.n, args.radii, args.out, args.straight, args.duration, args.dt,
                    (True,) if args.full_only else (True, False))
    figure(records, args.figure or args.out / "fig8_v2_vs_N-2.png")
    print(f"{len(records)} runs in {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
