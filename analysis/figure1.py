"""Figure 1 of the paper: the compressed magneto-elastica against the classical elastica, made quantitative.

``python -m omm_magnets.analysis.figure1 --out docs/figures --work out/figure1`` runs ``omm-magnets run
confinement`` (N = 25, a = 3 mm, B = 1.195 T, the paper's dL/2aN = 0.19, 0.56, 0.68, 0.80) with all dipole pairs
and with the pairs cut beyond ``--pair-ranges`` neighbours, and writes

* ``fig1_shapes.png``: the four panels of figure 1 (spheres and dipoles, the elastica with the same end shortening);
* ``fig1_agreement.png``: along the whole quasi-static path, the shape distance (RMS at equal arc length over
  L) and the force ratio P / P_elastica (K = K_eff) against dL/2aN, for each pair range; the paper's four
  compressions and the first self-contact marked;
* ``fig1_stiffness.png``: the straight chain's exact Euler load over 4 pi^2 K_eff / L^2 against N (all pairs and
  nearest neighbours, the latter also over its own continuum limit 4 pi^2 (pi/18) / L^2);
* ``fig1_data.json``: every number drawn.
"""
from __future__ import annotations

import argparse
import json
import math
import textwrap
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from omm_magnets.analysis.confinement import clamp_frame, compression_of, end_force_by_balance, shape_distance
from omm_magnets.runs import confinement as confinement_run
from omm_magnets.runs.confinement import elastica_in_frame, plot_compression
from omm_magnets.systems.confinement import PAPER_COMPRESSIONS
from omm_magnets.theory.chain_statics import (SpringChainModel, coordinates_of, euler_load, locate_fold,
                                              quasi_static_path)
from omm_magnets.theory.constants import K_EFF_NATURAL
from omm_magnets.theory.elastica import EULER_CLAMPED, MAX_COMPRESSION, clamped_elastica
from omm_magnets.trajectory import load_trajectory

#: Pair ranges of the truncated models (None: all pairs).
PAIR_RANGES = (None, 6, 1)
STIFFNESS_N = (5, 8, 10, 15, 20, 25, 35, 50, 75, 100, 150)


def run(work: Path, pair_range=None, n: int = 25, step: float = 0.01) -> Path:
    """The run script of ``omm-magnets run confinement`` with the paper's compressions into ``work/<name>``."""
    name = "all_pairs" if pair_range is None else f"pair_range_{pair_range}"
    out = work / name
    argv = ["--n", str(n), "--step", str(step), "--out", str(out), "--overwrite", "--no-progress"]
    for c in PAPER_COMPRESSIONS:
        argv += ["--compression", str(c)]
    if pair_range is not None:
        argv += ["--pair-range", str(pair_range)]
    parser = argparse.ArgumentParser(prog="omm-magnets run confinement")
    confinement_run.add_arguments(parser)
    if confinement_run.main(parser.parse_args(argv)) != 0:
        raise RuntimeError(f"run failed: omm-magnets run confinement {' '.join(argv)}")
    return out


def path_agreement(directory: Path, elastica: dict) -> dict:
    """Shape distance and force ratio at every frame of a run's path (frames at dL/2aN >= 0.01)."""
    trajectory = load_trajectory(directory / "trajectory.h5")
    summary = json.loads((directory / "summary.json").read_text())
    radius, n = trajectory.radius, trajectory.n_spheres
    force_unit = summary["units"]["force_N"]
    scene_range = summary["parameters"]["scene_parameters"].get("pair_range")
    rows = []
    for k in range(trajectory.n_frames):
        centres, dipoles = clamp_frame(trajectory.positions[k] / radius, trajectory.directions[k])
        c = compression_of(centres, 1.0)
        key = round(c, 6)
        if key not in elastica:
            continue
        rod = elastica[key]
        force = end_force_by_balance(centres, dipoles, pair_range=scene_range)
        rod_force = rod.force * K_EFF_NATURAL / (2 * n) ** 2
        rows.append({"compression": c,
                     "shape_distance_over_length": shape_distance(centres, 1.0, rod.s * 2 * n, rod.x * 2 * n - 1.0,
                                                                  rod.y * 2 * n),
                     "end_force_N": force["end_force"] * force_unit, "force_ratio": force["end_force"] / rod_force,
                     "self_contact": bool(force["touching"])})
    return {"rows": rows, "summary": summary}


def spring_chain_agreement(compressions, elastica: dict, n: int = 25, step: float = 0.01) -> dict:
    """The discrete elastica (rigid links, joint springs K_eff / 2a, no dipoles) along the same path: shape
    distance and P / P_elastica, which measure discreteness and the clamps' geometry alone."""
    rows = []
    for e in quasi_static_path(n, compressions, step=step, model=SpringChainModel(n)):
        key = round(e.compression, 6)
        if key not in elastica:
            continue
        rod = elastica[key]
        centres, _ = e.state(n)
        rows.append({"compression": e.compression,
                     "shape_distance_over_length": shape_distance(centres, 1.0, rod.s * 2 * n, rod.x * 2 * n - 1.0,
                                                                  rod.y * 2 * n),
                     "force_ratio": e.end_force / (rod.force * K_EFF_NATURAL / (2 * n) ** 2),
                     "self_contact": bool(e.contacts)})
    return {"rows": rows}


def folds(directory: Path) -> list:
    """Each jump of a run's path located to 1e-6 in dL/2aN (:func:`locate_fold`) from the frame before it."""
    trajectory = load_trajectory(directory / "trajectory.h5")
    summary = json.loads((directory / "summary.json").read_text())
    methods = summary["path"].get("method") or []
    scene_range = summary["parameters"]["scene_parameters"].get("pair_range")
    radius, n = trajectory.radius, trajectory.n_spheres
    out = []
    for k, method in enumerate(methods):
        if method != "jump" or k == 0:
            continue
        centres, dipoles = clamp_frame(trajectory.positions[k - 1] / radius, trajectory.directions[k - 1])
        before, after = compression_of(centres, 1.0), compression_of(trajectory.positions[k] / radius, 1.0)
        pairs = [tuple(p) for p in np.stack(np.triu_indices(n, 2), axis=1) if not (p[0] == 0 and p[1] == n - 1)]
        touching = set(end_force_by_balance(centres, dipoles, pair_range=scene_range)["touching"])
        active = [i for i, p in enumerate(pairs) if p in touching]
        low, high, _, eigenvalue, gap = locate_fold(n, coordinates_of(centres, dipoles), before, after, active,
                                                    scene_range)
        energies = summary["path"]["energy_J"]
        out.append({"branch_ends_between": [low, high], "lowest_eigenvalue_there": eigenvalue,
                    "smallest_free_gap_there_a": gap, "step_before": before, "step_after": after,
                    "energy_drop_J": energies[k - 1] - energies[k] if energies else None,
                    "end_force_before_N": summary["path"]["end_force_N"][k - 1],
                    "end_force_after_N": summary["path"]["end_force_N"][k]})
    return out


def stiffness_table(ns=STIFFNESS_N) -> list:
    """Exact Euler load of the straight clamped chain against the continuum, for all pairs and neighbours only."""
    rows = []
    for n in ns:
        continuum = EULER_CLAMPED * K_EFF_NATURAL / (2 * n) ** 2
        full = euler_load(n)[0]
        nearest = euler_load(n, pair_range=1)[0]
        rows.append({"n": n, "euler_load_over_keff_elastica": full / continuum,
                     "stiffness_read_back_natural": full * (2 * n) ** 2 / EULER_CLAMPED,
                     "nearest_neighbour_over_keff_elastica": nearest / continuum,
                     "nearest_neighbour_over_own_continuum": nearest / (EULER_CLAMPED * (math.pi / 18) / (2 * n) ** 2),
                     "discrete_local_chain_factor": (math.sin(math.pi / n) / (math.pi / n)) ** 2})
    return rows


def plot_shapes(directory: Path, path: Path) -> None:
    from omm_magnets.systems.scene import scene_of_trajectory
    trajectory = load_trajectory(directory / "trajectory.h5")
    summary = json.loads((directory / "summary.json").read_text())
    scene = scene_of_trajectory(trajectory.parameters)
    count = len(summary["compressions"])
    columns, rows = min(2, count), -(-count // 2)
    fig = Figure(figsize=(5 * columns, 4 * rows + 0.4))
    FigureCanvasAgg(fig)
    for index, entry in enumerate(summary["compressions"]):
        ax = fig.add_subplot(rows, columns, index + 1)
        results = entry["results"]
        centres, dipoles = clamp_frame(trajectory.positions[results["frame"]] / scene.radius,
                                       trajectory.directions[results["frame"]])
        plot_compression(centres, dipoles, elastica_in_frame(scene, entry["compression"], centres),
                         entry["compression"], results, scene.radius, None, ax=ax)
        ax.set_title(f"({'abcd'[index]}) " + ax.get_title(), fontsize=8)
    size = 9 if columns == 1 else 10
    title = (f"Figure 1: N = {scene.n}, 2a = {2e3 * scene.radius:g} mm, B = {scene.remanence:g} T, both ends "
             "clamped; blue: elastica, K = K_eff, L = 2aN")
    # wrapped to the figure's width (a glyph is about 0.6 em wide): one column is narrower than the line, and a
    # suptitle wider than the canvas is cut on both sides
    fig.suptitle(textwrap.fill(title, width=int(fig.get_figwidth() * 72 / (0.6 * size))), fontsize=size)
    fig.tight_layout()
    fig.savefig(path, dpi=130)


def plot_agreement(agreements: dict, path: Path) -> None:
    fig = Figure(figsize=(10, 4))
    FigureCanvasAgg(fig)
    left, right = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for label, data in agreements.items():
        rows = data["rows"]
        c = np.array([r["compression"] for r in rows])
        left.plot(c, [r["shape_distance_over_length"] for r in rows], ".-", ms=3, label=label)
        right.plot(c, [r["force_ratio"] for r in rows], ".-", ms=3, label=label)
        touching = [r["compression"] for r in rows if r["self_contact"]]
        if touching:
            for ax in (left, right):
                ax.axvline(touching[0], color=left.lines[-1].get_color(), ls=":", lw=0.8)
    for ax in (left, right):
        for c in PAPER_COMPRESSIONS:
            ax.axvline(c, color="0.85", lw=3, zorder=0)
        ax.set_xlabel("dL / 2aN")
    left.set_ylabel("shape distance / L")
    right.set_ylabel("P / P_elastica (K = K_eff)")
    right.axhline(1.0, color="k", lw=0.6)
    left.legend(fontsize=7)
    left.set_title("grey: the paper's four compressions; dotted: first self-contact", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)


def plot_stiffness(rows, path: Path) -> None:
    fig = Figure(figsize=(5, 4))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    n = [r["n"] for r in rows]
    ax.semilogx(n, [r["euler_load_over_keff_elastica"] for r in rows], "o-", label="all pairs / (4 pi^2 K_eff/L^2)")
    ax.semilogx(n, [r["nearest_neighbour_over_own_continuum"] for r in rows], "s-",
                label="neighbours only / (4 pi^2 (pi/18)/L^2)")
    ax.semilogx(n, [r["discrete_local_chain_factor"] for r in rows], "--", label="local chain [sin(pi/N)/(pi/N)]^2")
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_xlabel("N")
    ax.set_ylabel("Euler load / continuum")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/figures"), help="figure directory")
    parser.add_argument("--work", type=Path, default=Path("out/figure1"), help="run directories")
    parser.add_argument("--step", type=float, default=0.01, help="compression step of the path")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    directories = {pair_range: run(args.work, pair_range, step=args.step) for pair_range in PAIR_RANGES}
    frames = load_trajectory(directories[None] / "trajectory.h5")
    compressions = sorted({round(compression_of(p / frames.radius, 1.0), 6) for p in frames.positions})
    compressions = [c for c in compressions if 0.01 <= c < MAX_COMPRESSION]
    elastica = {round(shape.compression, 6): shape for shape in clamped_elastica(compressions, n_points=801)}
    agreements = {("all pairs" if r is None else f"pairs up to {r} apart"): path_agreement(d, elastica)
                  for r, d in directories.items()}
    springs = spring_chain_agreement(list(PAPER_COMPRESSIONS) + compressions, elastica, step=args.step)
    stiffness = stiffness_table()
    plot_shapes(directories[None], args.out / "fig1_shapes.png")
    plot_agreement({**agreements, "discrete elastica (no dipoles)": springs}, args.out / "fig1_agreement.png")
    plot_stiffness(stiffness, args.out / "fig1_stiffness.png")
    jumps = {("all pairs" if r is None else f"pairs up to {r} apart"): folds(d) for r, d in directories.items()}
    data = {"runs": {label: {"paper_compressions": a["summary"]["compressions"], "path": a["rows"], "folds": jumps[label],
                             "theory": a["summary"]["theory"], "timing": a["summary"]["timing"],
                             "path_methods": a["summary"]["path"].get("method")}
                     for label, a in agreements.items()},
            "discrete_elastica": springs["rows"], "stiffness": stiffness}
    (args.out / "fig1_data.json").write_text(json.dumps(data, indent=1, default=float))
    for label, a in agreements.items():
        print(label)
        for entry in a["summary"]["compressions"]:
            r = entry["results"]
            print(f"  dL/2aN = {entry['compression']:.2f}: shape distance {r['shape_distance_over_length']:.5f} L, "
                  f"P/P_el {r['force_ratio']:.4f}, self-contact {r['self_contact']}")
    print(f"wrote {args.out}/fig1_shapes.png, fig1_agreement.png, fig1_stiffness.png, fig1_data.json")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
