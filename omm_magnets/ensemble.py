"""Ensembles of perturbed starts: every point of a sweep run from ``K`` perturbed starts, reduced to means with
their standard errors, probabilities with Wilson intervals, and (for the cylinder) the line ``V2 = A + B N^-2``
with bootstrap confidence intervals (:mod:`omm_magnets.analysis.ensemble`).

An ensemble is a sweep (:mod:`omm_magnets.sweep`) with one more axis, ``start = first .. first + K - 1``, and the
perturbation (``--perturbation SPEED``, ``--position-jitter M``) set at every point: each run is an ordinary
``omm-magnets run SCENE ... --perturbation SPEED --start k`` in ``DIR/points/<key>``, finished points are skipped when
it is run again (the same keys as ``omm-magnets sweep SCENE ... --set perturbation=SPEED --param start=1:K:1``), and
the reduction is written to ``DIR/ensemble.json``, ``DIR/ensemble.csv`` (one row a point: its options, every
quantity's mean, standard error and spread, every outcome's probability and interval) and ``DIR/ensemble.png``.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from .analysis.ensemble import BOOTSTRAP_RESAMPLES, CONFIDENCE, bootstrap_v2_line, describe, proportion
from .arguments import MAX_PERTURBATION_SPEED
from .errors import InputError, require
from .runs import scene_modules, scene_parser
from .simulation import write_json
from .sweep import run_sweep

#: Options the ensemble sets at every point itself.
ENSEMBLE_OWNED = ("start", "perturbation", "position_jitter")
#: Most starts a point (each one a run).
MAX_STARTS = 1000
#: Quantities printed first where a scene has them (its headline numbers).
HEADLINE = ("v2_scaled", "Omega_N2")
#: The perturbation of an ensemble unless given: the side by side's with LAMMPS (benchmarks/lammps_cylinder.py).
DEFAULT_PERTURBATION = 1e-3


def check_ensemble(scene: str, params: dict, fixed: dict, starts: int, first: int, perturbation: float,
                   jitter: float) -> None:
    """Refuse, before anything runs, an ensemble the scene cannot run: the error names the option."""
    modules = scene_modules()
    if scene not in modules:
        raise InputError(f"SCENE: unknown scene {scene!r} (known: {', '.join(sorted(modules))})")
    known = {action.dest for action in scene_parser(scene, modules[scene])._actions}
    if not {"start", "perturbation"} <= known:
        takes = sorted(name for name, module in modules.items()
                       if {"start", "perturbation"} <= {a.dest for a in scene_parser(name, module)._actions})
        raise InputError(f"SCENE: the {scene} scene has no perturbed start (--perturbation, --start); the scenes "
                         f"that have one: {', '.join(takes)}")
    owned = sorted(set(ENSEMBLE_OWNED) & (set(params) | set(fixed)))
    if owned:
        raise InputError(f"--param/--set: {', '.join(owned)} is set by the ensemble itself (--starts, --first-start, "
                         f"--perturbation, --position-jitter)")
    require(isinstance(starts, int) and 2 <= starts <= MAX_STARTS, "--starts", f"an integer in [2, {MAX_STARTS}]",
            starts)
    require(isinstance(first, int) and first >= 0, "--first-start", "an integer >= 0", first)
    require(0 <= jitter and 0 < perturbation <= MAX_PERTURBATION_SPEED or 0 < jitter and perturbation == 0,
            "--perturbation", f"in (0, {MAX_PERTURBATION_SPEED:g}] m/s (or 0 with a --position-jitter > 0)",
            perturbation)


def ensemble_fixed(fixed: dict, perturbation: float, jitter: float) -> dict:
    """The options every run of the ensemble gets: ``fixed`` with the perturbation (as ``--set`` would give it,
    text, so that the points' keys are those of the equivalent sweep)."""
    extra = {"perturbation": repr(float(perturbation))} if perturbation else {}
    if jitter:
        extra["position_jitter"] = repr(float(jitter))
    return {**fixed, **extra}


def run_ensemble(scene: str, params: dict, fixed: dict, out, starts: int, perturbation: float = DEFAULT_PERTURBATION,
                 jitter: float = 0.0, first: int = 1, scheduler: str | None = None, workers: int = 2,
                 progress: bool = True, force: bool = False, created: list | None = None,
                 resamples: int = BOOTSTRAP_RESAMPLES, confidence: float = CONFIDENCE,
                 records: list | None = None) -> dict:
    """Run every point of ``params`` x ``fixed`` from ``starts`` perturbed starts (streams ``first`` ..) on the Dask
    engine of :func:`omm_magnets.sweep.run_sweep` and reduce them (:func:`reduce_ensemble`); write
    ``out/ensemble.json``, ``out/ensemble.csv``, ``out/ensemble.png``; return the reduction (``records``, when
    given, is extended by the sweep's records: one a run, its directory ``out/points/<key>``)."""
    check_ensemble(scene, params, fixed, starts, first, perturbation, jitter)
    axes = {**params, "start": list(range(first, first + starts))}
    runs = run_sweep(scene, axes, ensemble_fixed(fixed, perturbation, jitter), out, scheduler, workers,
                     progress=progress, force=force, created=created)
    if records is not None:
        records.extend(runs)
    reduction = reduce_ensemble(runs, scene, resamples, confidence)
    reduction.update({"perturbation_m_s": perturbation, "position_jitter_m": jitter,
                      "starts": list(range(first, first + starts)), "swept": sorted(params)})
    out = Path(out)
    write_json(out / "ensemble.json", reduction)
    write_ensemble_table(reduction, out / "ensemble.csv")
    draw_ensemble(reduction, out / "ensemble.png")
    return reduction


def _results(summary: dict) -> dict:
    """A run's scalar results: the summary's ``results`` section (or its top level, for a scene without one)."""
    results = summary.get("results") if isinstance(summary.get("results"), dict) else summary
    return {k: v for k, v in results.items() if isinstance(v, (bool, int, float, str, np.floating)) or v is None}


def reduce_ensemble(records, scene: str, resamples: int = BOOTSTRAP_RESAMPLES,
                    confidence: float = CONFIDENCE) -> dict:
    """The sweep's records grouped by point (every option but ``start``): for each, every numeric result
    described (:func:`~omm_magnets.analysis.ensemble.describe`: over the starts that gave it), every boolean
    result and every text outcome as a probability with its Wilson interval; for the cylinder, the V2 line over N
    of every group of points that differ in N only (:func:`~omm_magnets.analysis.ensemble.bootstrap_v2_line`)."""
    groups: dict = {}
    for record in records:
        options = {k: v for k, v in record["options"].items() if k != "start"}
        groups.setdefault(json.dumps(options, sort_keys=True, default=str), (options, []))[1].append(record)
    points = []
    for options, members in groups.values():
        members = sorted(members, key=lambda m: m["options"]["start"])       # values listed start by start
        done = [m for m in members if m["status"] in ("done", "skipped")]
        rows = [_results(m["summary"]) for m in done]
        names = list(dict.fromkeys(k for row in rows for k in row))
        quantities, probabilities = {}, {}
        for name in names:
            values = [row.get(name) for row in rows]
            known = [v for v in values if v is not None]
            if known and all(isinstance(v, (bool, np.bool_)) for v in known):
                probabilities[name] = proportion(values, confidence)
            elif known and all(isinstance(v, str) for v in known):
                for outcome in sorted(set(known)):
                    probabilities[f"{name} = {outcome}"] = proportion([v == outcome for v in known], confidence)
            elif known and all(isinstance(v, (int, float, np.floating)) for v in known):
                quantities[name] = {**describe(values), "values": [None if v is None else float(v) for v in values]}
        points.append({"options": options, "starts": [m["options"]["start"] for m in done],
                       "failed_starts": [m["options"]["start"] for m in members if m["status"] == "failed"],
                       "errors": [m.get("error", "") for m in members if m["status"] == "failed"],
                       "quantities": quantities, "probabilities": probabilities})
    lines = []
    if scene == "cylinder":
        by_rest: dict = {}
        for point in points:
            rest = {k: v for k, v in point["options"].items() if k != "n"}
            by_rest.setdefault(json.dumps(rest, sort_keys=True, default=str), (rest, []))[1].append(point)
        for rest, members in by_rest.values():
            samples = {int(p["options"]["n"]): p["quantities"].get("v2_scaled", {}).get("values", [])
                       for p in members if "n" in p["options"]}
            # a start without a V2 (it did not roll, or rolled a turn and stopped short of the steady window) is
            # None in the sample (drawn by the bootstrap as "no value")
            samples = {n: v for n, v in samples.items() if v}
            line = bootstrap_v2_line(samples, resamples, confidence) if len(samples) >= 3 else None
            lines.append({"options": rest, "v2_line": line})
    return {"scene": scene, "confidence": confidence, "points": points, "v2_lines": lines,
            "statistics": "mean +- standard error (sd / sqrt(count)) over the starts that gave the quantity, sd the "
                          "spread; probabilities with the Wilson score interval; the V2 line with a percentile "
                          "bootstrap over starts (omm_magnets.analysis.ensemble)"}


def write_ensemble_table(reduction: dict, path: Path) -> Path:
    """``ensemble.csv``: one row a point (options, then ``Q.mean``, ``Q.standard_error``, ``Q.sd``, ``Q.count`` of
    every quantity and ``P.p``, ``P.low``, ``P.high`` of every probability)."""
    rows = []
    for point in reduction["points"]:
        row = {f"option.{k}": v for k, v in point["options"].items()}
        row["starts"] = len(point["starts"])
        row["failed"] = len(point["failed_starts"])
        for name, q in point["quantities"].items():
            row.update({f"{name}.{field}": q[field] for field in ("mean", "standard_error", "sd", "count")})
        for name, p in point["probabilities"].items():
            row.update({f"P({name}).{field}": p[field] for field in ("p", "low", "high", "successes", "trials")})
        rows.append(row)
    columns = list(dict.fromkeys(c for row in rows for c in row))
    partial = Path(path).with_name("." + Path(path).name + ".partial")
    with open(partial, "w", newline="") as stream:
        writer = csv.DictWriter(stream, columns)
        writer.writeheader()
        writer.writerows(rows)
    partial.replace(path)
    return Path(path)


def _axis(reduction: dict):
    """The swept option the picture is drawn against: ``n`` where it is swept, else the first swept one."""
    swept = reduction.get("swept") or []
    return "n" if "n" in swept else (swept[0] if swept else None)


def draw_ensemble(reduction: dict, path: Path) -> Path | None:
    """``ensemble.png``: the first quantity (the cylinder: V2 against N^-2 with the fitted line) with its standard
    errors, and the first probability (the cylinder: P(rolled | N)) with its Wilson intervals, against the swept
    option; None (nothing drawn) when nothing is swept but the starts."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axis = _axis(reduction)
    points = [p for p in reduction["points"] if axis in p["options"]]
    if axis is None or not points:
        return None
    cylinder = reduction["scene"] == "cylinder"
    quantity = "v2_scaled" if cylinder else next(iter(points[0]["quantities"]), None)
    outcome = "rolled" if cylinder else next(iter(points[0]["probabilities"]), None)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for point in points:
        x = float(point["options"][axis])
        q = point["quantities"].get(quantity)
        if q and q["mean"] is not None:
            axes[0].errorbar(x ** -2.0 if cylinder else x, q["mean"], yerr=q["standard_error"] or 0, fmt="o",
                             color="tab:red", capsize=3)
        p = point["probabilities"].get(outcome)
        if p and p["p"] is not None:
            axes[1].errorbar(x, p["p"], yerr=[[p["p"] - p["low"]], [p["high"] - p["p"]]], fmt="s", color="k",
                             capsize=3)
    for line in reduction.get("v2_lines") or []:
        fit = line["v2_line"]
        if fit is not None:
            xs = np.linspace(0, max(float(p["options"]["n"]) ** -2.0 for p in points), 50)
            axes[0].plot(xs, fit["intercept"] + fit["slope"] * xs, "r-.", lw=1,
                         label=f"{fit['intercept']:.4f} {fit['slope']:+.3f} N^-2")
            axes[0].legend(fontsize=8)
    starts = max(len(p["starts"]) for p in points)
    axes[0].set_xlabel("N^-2" if cylinder else axis)
    axes[0].set_ylabel(f"{quantity} (mean +- standard error)")
    axes[1].set_xlabel(axis)
    axes[1].set_ylabel(f"P({outcome}) ({100 * reduction['confidence']:.0f} % Wilson interval)")
    axes[1].set_ylim(-0.05, 1.05)
    fig.suptitle(f"{reduction['scene']} ensemble: up to {starts} perturbed starts a point")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def ensemble_lines(reduction: dict) -> list:
    """Printable lines: each point's options, its first quantities and probabilities with their uncertainties."""
    lines = []
    for point in reduction["points"]:
        options = " ".join(f"{k}={v}" for k, v in point["options"].items() if k not in ENSEMBLE_OWNED)
        parts = [f"{len(point['starts'])} starts" + (f" ({len(point['failed_starts'])} failed)"
                                                     if point["failed_starts"] else "")]
        for name, p in list(point["probabilities"].items())[:2]:
            parts.append(f"P({name}) = {p['successes']}/{p['trials']} [{p['low']:.2f}, {p['high']:.2f}]")
        # the scenes' headline numbers first (the cylinder's V2, the ring's frequency), then the others in order
        ordered = sorted(point["quantities"].items(), key=lambda item: item[0] not in HEADLINE)
        for name, q in ordered[:2]:
            if q["mean"] is not None:
                se = "" if q["standard_error"] is None else f" +- {q['standard_error']:.3g}"
                parts.append(f"{name} = {q['mean']:.4g}{se} (n = {q['count']})")
        lines.append(f"{options}: " + "; ".join(parts))
    for line in reduction.get("v2_lines") or []:
        fit = line["v2_line"]
        if fit is None:
            continue
        crossing = fit["zero_crossing_interval"]
        lines.append(f"V2 = A + B N^-2: A = {fit['intercept']:.4g} [{fit['intercept_interval'][0]:.4g}, "
                     f"{fit['intercept_interval'][1]:.4g}], B = {fit['slope']:.4g} [{fit['slope_interval'][0]:.4g}, "
                     f"{fit['slope_interval'][1]:.4g}], N_0 = "
                     + ("-" if fit["zero_crossing_n"] is None else f"{fit['zero_crossing_n']:.3g}")
                     + ("" if crossing is None else f" [{crossing[0]:.3g}, {crossing[1]:.3g}]")
                     + f" ({100 * fit['confidence']:.0f} % bootstrap intervals, {fit['resamples']} resamples)")
    return lines
