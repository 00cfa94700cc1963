"""Scene ``confinement``: a chain clamped at both ends, compressed quasi-statically, against the elastica (fig. 1).

``omm-magnets run confinement --n 25 --compression 0.19 [--compression 0.56 ...] [--radius M] [--remanence T]
--out DIR`` steps the clamped chain from straight to the largest compression ``dL / 2aN`` by exact constrained
energy minimisation (all-pairs dipoles, rigid neighbour contacts, non-neighbour contacts as inequalities; see
:mod:`omm_magnets.systems.confinement`) and compares each requested compression with the classical
clamped-clamped elastica of the same end shortening (``K = K_eff``, ``L = 2aN``).

Writes ``DIR/trajectory.h5`` (one frame per step of the quasi-static path; the frame's time counts steps, in s,
and its compression follows from the clamped centres), ``DIR/summary.json`` and ``DIR/confinement_<c>.png`` per
compression (spheres with their dipoles, the elastica drawn over them). Per compression the summary holds
``compression`` and ``results``: ``shape_distance_over_length``, ``end_force_N`` (from the force balance of the
clamped sphere), ``end_force_multiplier_N`` (the clamp's Lagrange multiplier, ``-dE*/dD``), ``elastica_end_force_N``,
``force_ratio``, ``self_contact`` and the touching pairs. ``omm-magnets analyze DIR`` rebuilds it from the file.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from omm_magnets.analysis.confinement import (aligned_elastica, clamp_frame, clamp_pair_force, compression_of,
                                              end_force_by_balance, shape_distance, touching_pairs)
from omm_magnets.arguments import add_output_arguments, add_sphere_arguments, bounded
from omm_magnets.errors import InputError
from omm_magnets.checkpoint import run_options_of
from omm_magnets.simulation import prepare_output_directory, write_json
from omm_magnets.validation import chain_sphere_count
from omm_magnets.systems.confinement import PAPER_COMPRESSIONS, ConfinementScene
from omm_magnets.theory.chain_statics import (DEFAULT_PERTURBATION, DEFAULT_STEP, ChainModel, QuasiStaticSolver,
                                              coordinates_of)
from omm_magnets.systems.scene import PARAMETERS_KEY, scene_of_trajectory
from omm_magnets.trajectory import MagnetTrajectoryFile, load_trajectory

SCENE = "confinement"
#: A frame is the path's state at a requested compression when its clamped centres give that compression to
#: this (the minimiser holds the clamp to ~1e-11 a; path steps are 1e-3 or more apart).
COMPRESSION_MATCH = 1e-8


def add_arguments(parser) -> None:
    parser.add_argument("--n", type=bounded(int, 3, low_inclusive=True), default=25,
                        help="spheres, both clamped ones included (>= 3; default 25)")
    parser.add_argument("--compression", type=bounded(float, 0.0, 0.9), action="append", default=None,
                        help="end shortening dL/(2aN), in (0, 0.9) (repeat for several: one path serves all; "
                             "default the paper's 0.19, 0.56, 0.68, 0.80)")
    add_sphere_arguments(parser, radius=3e-3)
    parser.add_argument("--perturbation", type=bounded(high=0.2, unit="rad"), default=DEFAULT_PERTURBATION,
                        help=f"out-of-line tilt of the start along the first mode, rad (default {DEFAULT_PERTURBATION})")
    parser.add_argument("--step", type=bounded(high=0.05), default=DEFAULT_STEP,
                        help=f"compression step of the quasi-static path, dL/(2aN) (default {DEFAULT_STEP})")
    parser.add_argument("--pair-range", type=bounded(int, 1, low_inclusive=True), default=None,
                        help="keep only dipole pairs at most this many neighbours apart (diagnostic; default all)")
    add_output_arguments(parser, report_interval=False, pictures="the PNG pictures")


def _frame_state(trajectory, index, radius):
    """Centres (a) and dipoles of frame ``index`` in the clamp frame."""
    return clamp_frame(trajectory.positions[index] / radius, trajectory.directions[index])


def analyze(directory) -> dict:
    """The summary (per requested compression and along the path) recomputed from ``directory/trajectory.h5``."""
    trajectory = load_trajectory(Path(directory) / "trajectory.h5")
    with MagnetTrajectoryFile(Path(directory) / "trajectory.h5", "r") as handle:
        timing = handle.run_timing
    scene = scene_of_trajectory(trajectory.parameters)
    units, n, force_unit = scene.units, scene.n, scene.units.force
    radius = scene.radius
    frames = range(trajectory.n_frames)
    compressions = np.array([compression_of(trajectory.positions[k], radius) for k in frames])
    balance = [end_force_by_balance(*_frame_state(trajectory, k, radius), pair_range=scene.pair_range) for k in frames]
    solver = QuasiStaticSolver(ChainModel(n, scene.pair_range))
    theory = scene.theory()
    elastica = {round(e["compression"], 12): e for e in scene.elastica()}
    per_compression = []
    for target in scene.compressions:
        matches = np.flatnonzero(np.abs(compressions - target) < COMPRESSION_MATCH)
        if not len(matches):
            raise InputError(f"compression: the trajectory has no frame at dL/2aN = {target:g}")
        k = int(matches[-1])
        centres, dipoles = _frame_state(trajectory, k, radius)
        rod = elastica[round(target, 12)]
        touching = touching_pairs(centres, 1.0)
        q = coordinates_of(centres, dipoles)
        active = [i for i, p in enumerate(solver.model.contact_pairs) if tuple(p) in set(touching)]
        multipliers = solver.multipliers(q, 2.0 * (n - 1) - 2.0 * n * target, np.array(active, int))
        end_force = balance[k]["end_force"] * force_unit
        results = {
            "shape_distance_over_length": shape_distance(centres, 1.0, rod["s_m"] / radius, rod["x_m"] / radius,
                                                         rod["y_m"] / radius),
            "end_force_N": end_force,
            "end_force_multiplier_N": float(-multipliers[0]) * force_unit,
            "elastica_end_force_N": rod["end_force_N"],
            "force_ratio": end_force / rod["end_force_N"],
            "end_force_natural": balance[k]["end_force"],
            "elastica_force_PL2_over_K": rod["force_PL2_over_K"],
            "chain_force_PL2_over_Keff": balance[k]["end_force"] * (2 * n) ** 2 / theory["K_eff_natural"],
            "clamp_pair_force_N": clamp_pair_force(centres, dipoles) * force_unit,
            "self_contact": bool(touching),
            "touching_pairs": [list(p) for p in touching],
            "contact_forces_N": [f * force_unit for f in balance[k]["contact_forces"][n - 1:]],
            "force_balance_residual_N": balance[k]["balance_residual"] * force_unit,
            "energy_J": float(trajectory.energies["dipole"][k]) if "dipole" in trajectory.energies else None,
            "frame": k,
        }
        per_compression.append({"compression": target, "results": results})
    contact_frames = [k for k in frames if balance[k]["touching"]]
    return {
        "scene": SCENE, "parameters": trajectory.parameters, "method": "quasi-static constrained minimisation",
        "n": n, "radius_m": radius, "remanence_T": scene.remanence, "length_m": scene.length,
        "compressions": per_compression,
        "theory": theory,
        "path": {"compression": compressions.tolist(),
                 "end_force_N": [b["end_force"] * force_unit for b in balance],
                 "energy_J": trajectory.energies["dipole"].tolist() if "dipole" in trajectory.energies else None,
                 "self_contact": [bool(b["touching"]) for b in balance],
                 "first_self_contact_compression": float(compressions[contact_frames[0]]) if contact_frames else None},
        "frames": trajectory.n_frames,
        "units": {"force_N": force_unit, "energy_J": units.energy, "length_m": radius},
        "timing": timing,
    }


def plot_compression(centres, dipoles, rod_xy, compression, results, radius, path, ax=None) -> None:
    """Spheres (circles) with their dipoles, the clamped ones shaded, and the elastica drawn over them (mm)."""
    own = ax is None
    if own:
        fig = Figure(figsize=(5, 4.5))
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
    mm = radius * 1e3
    xy = np.asarray(centres) * mm
    for k, (x, y) in enumerate(xy):
        clamped = k in (0, len(xy) - 1)
        ax.add_patch(Circle((x, y), mm, fc="tab:red" if clamped else "0.8", ec="k", lw=0.6, alpha=0.9))
    ax.quiver(xy[:, 0], xy[:, 1], dipoles[:, 0], dipoles[:, 1], angles="xy", scale_units="xy", scale=1 / (1.4 * mm),
              pivot="middle", color="k", width=0.005)
    ax.plot(rod_xy[:, 0] * mm, rod_xy[:, 1] * mm, color="tab:blue", lw=1.6, label="elastica, K = K_eff")
    ax.set_title(f"dL/2aN = {compression:.2f}: shape distance {results['shape_distance_over_length']:.4f} L, "
                 f"P/P_el = {results['force_ratio']:.3f}" + (", self-contact" if results["self_contact"] else ""),
                 fontsize=8)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    if own:
        ax.legend(fontsize=7, loc="lower center")
        fig.tight_layout()
        fig.savefig(path, dpi=130)


def elastica_in_frame(scene, compression, centres):
    """The elastica's curve (a) at ``compression`` in the chain's clamp frame, on the chain's side."""
    rod = {round(e["compression"], 12): e for e in scene.elastica()}[round(compression, 12)]
    a = scene.radius
    return aligned_elastica(centres, 1.0, rod["s_m"] / a, rod["x_m"] / a, rod["y_m"] / a)


def main(args) -> int:
    chain_sphere_count("--n", args.n, low=3)    # before anything of that size is built or written
    compressions = tuple(args.compression) if args.compression else PAPER_COMPRESSIONS
    scene = ConfinementScene(args.n, args.radius, args.remanence, args.density, compressions, args.perturbation,
                             args.step, args.pair_range)
    out = prepare_output_directory(args.out, args.overwrite, run_options_of(args))
    units = scene.units
    # the '\r' progress line only on a terminal: in a log it would pile up as one endless line
    progress = not args.no_progress and sys.stdout.isatty()
    clock = time.perf_counter()
    with MagnetTrajectoryFile(out / "trajectory.h5", "w", overwrite=True) as trajectory:
        trajectory.write_header(scene.n, units, {PARAMETERS_KEY: scene.to_dict(), "scene": SCENE,
                                                 "method": "quasi-static constrained minimisation",
                                                 "frame_axis": "path step (time = step index, s); the compression "
                                                               "of a frame follows from its clamped centres"},
                                scene=SCENE)
        count = [0]

        def write(equilibrium):
            assembly = scene.state_assembly(equilibrium.q)
            trajectory.write(float(count[0]), assembly.positions, assembly.directions,
                             energies={"dipole": equilibrium.energy * units.energy})
            count[0] += 1
            if progress:
                print(f"\rdL/2aN = {equilibrium.compression:.4f} ({equilibrium.method})", end="", flush=True)
        path = scene.path(callback=write)
        wall = time.perf_counter() - clock
        trajectory.write_run_timing({"wall_seconds": wall, "steps": len(path),
                                     "steps_per_second": len(path) / wall})
    if progress:
        print()
    summary = analyze(out)
    summary["path"]["method"] = [e.method for e in path]
    write_json(out / "summary.json", summary)
    trajectory = load_trajectory(out / "trajectory.h5")
    print(f"confinement: N = {scene.n}, a = {scene.radius:g} m, B = {scene.remanence:g} T, L = 2aN = "
          f"{scene.length:g} m; {len(path)} path steps in {wall:.1f} s")
    print(f"Euler load: chain {summary['theory']['chain_euler_load_N']:.6g} N, elastica 4 pi^2 K_eff / L^2 = "
          f"{summary['theory']['elastica_euler_load_N']:.6g} N")
    for entry in summary["compressions"]:
        c, r = entry["compression"], entry["results"]
        print(f"dL/2aN = {c:.3f}: shape distance {r['shape_distance_over_length']:.5f} L, end force "
              f"{r['end_force_N']:.6g} N (elastica {r['elastica_end_force_N']:.6g} N, ratio {r['force_ratio']:.4f}), "
              f"self-contact {r['self_contact']}")
        if not args.no_pictures:
            centres, dipoles = _frame_state(trajectory, r["frame"], scene.radius)
            plot_compression(centres, dipoles, elastica_in_frame(scene, c, centres), c, r, scene.radius,
                             out / f"confinement_{c:g}.png")
    print(f"wrote {out / 'trajectory.h5'}, {out / 'summary.json'}" + ("" if args.no_pictures else " and PNGs"))
    return 0
