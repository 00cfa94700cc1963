"""Scene ``column``: relax a clamped vertical column under gravity and report whether it stands or buckles.

``omm-magnets run column --n N --radius M --remanence T --density KG_M3 --out DIR`` starts from the paper's
pi/100 tilt and relaxes the column by one of two methods:

- ``--method minimise`` (default): energy minimisation (all-pairs dipoles + gravity, contacts held, dipoles
  free; trust-region Newton with the exact Hessian). The frames of ``trajectory.h5`` are the minimiser's
  iterates (frame k is iterate k; the time axis counts iterates).
- ``--method dynamics``: the OpenMM engine (gravity, Hertz contacts shifted by the static overlap, all-pairs
  dipoles, viscous drag) for ``--duration`` seconds; frames are real time.

Writes ``DIR/trajectory.h5``, ``DIR/summary.json`` and a picture of the final shape ``DIR/shape.png``, and prints
the verdict beside the exact linear-stability threshold. ``omm-magnets analyze DIR`` rebuilds the summary from
``trajectory.h5`` alone.
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from omm_magnets.arguments import (add_engine_arguments, add_output_arguments, add_perturbation_arguments,
                                   add_sphere_arguments, bounded, engine_options, perturb_start, perturbation_of,
                                   resolve_time_step)
from omm_magnets.dipolar import dipole_energy
from omm_magnets.engine import create_simulation
from omm_magnets.errors import InputError, require
from omm_magnets.checkpoint import run_options_of
from omm_magnets.simulation import integrate, prepare_output_directory, write_json
from omm_magnets.systems.column import MagneticColumn
from omm_magnets.systems.scene import PARAMETERS_KEY, scene_of_trajectory
from omm_magnets.theory.buckling import BUCKLING_TOLERANCE, column_geometry, relax_column
from omm_magnets.trajectory import MagnetTrajectoryFile, load_trajectory
from omm_magnets.validation import damping_rate, sphere_count, work

SCENE = "column"
#: Tip deflection, in radii, above which a column relaxed by dynamics counts as buckled. Straight columns keep
#: the start's tilt at most (pi/100 leans the tip by about 2 pi N / 100 a and relaxes back); buckled ones fall
#: by several radii.
DYNAMICS_BUCKLED_DEFLECTION = 2.0


def add_arguments(parser) -> None:
    parser.add_argument("--n", type=bounded(int, 2, low_inclusive=True), required=True,
                        help="spheres, the clamped one included (>= 2)")
    add_sphere_arguments(parser, radius=2.5e-3)
    parser.add_argument("--gravity", type=bounded(unit="m/s^2"), default=9.81, help="gravity along -z, m/s^2")
    parser.add_argument("--tilt", type=bounded(high=math.pi / 4, unit="rad"), default=math.pi / 100,
                        help="initial tilt, rad, in (0, pi/4] (default pi/100)")
    parser.add_argument("--method", choices=("minimise", "dynamics"), default="minimise",
                        help="relax by energy minimisation (default) or by damped dynamics on the OpenMM engine")
    parser.add_argument("--duration", type=bounded(unit="s"), default=2.0,
                        help="dynamics: simulated time, s (default 2)")
    parser.add_argument("--drag", type=bounded(low=0, low_inclusive=True, unit="1/s"), default=5.0,
                        help="dynamics: viscous damping rate, 1/s (default 5)")
    add_perturbation_arguments(parser)
    add_engine_arguments(parser, contact=False, dipole_engine=False)
    add_output_arguments(parser, report_interval=False, pictures="DIR/shape.png")


def plot_shape(centres, dipole_angles, column, verdict, tip, path) -> None:
    """Draw the final column (spheres and dipole arrows, xz plane) in mm, with the straight column faint behind."""
    a_mm = column.radius * 1e3
    fig = Figure(figsize=(4, 6))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for k in range(column.n):
        ax.add_patch(Circle((0.0, 2 * k * a_mm), a_mm, fill=False, ec="0.85", lw=0.8))
    xz = centres * a_mm
    for k, (x, z) in enumerate(xz):
        ax.add_patch(Circle((x, z), a_mm, fc="tab:red" if k == 0 else "0.6", ec="k", lw=0.8, alpha=0.9))
    ax.quiver(xz[:, 0], xz[:, 1], np.sin(dipole_angles), np.cos(dipole_angles), angles="xy", scale_units="xy",
              scale=1 / (1.4 * a_mm), pivot="middle", color="k", width=0.006)
    ax.set_title(f"N = {column.n}, G = {column.G:.3g}: {verdict}\ntip deflection {tip:.3g} a", fontsize=9)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("z (mm)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def _frame_of(n, q):
    """Centres (n, 3) in a and unit dipoles (n, 3) of the planar column coordinates ``q`` (xz plane)."""
    centres, phi = column_geometry(n, q)
    positions = np.stack([centres[:, 0], np.zeros(n), centres[:, 1]], axis=1)
    return positions, np.stack([np.sin(phi), np.zeros(n), np.cos(phi)], axis=1)


def relax_by_minimisation(column, tilt, path) -> None:
    """Minimise from the tilted start; write every iterate as a frame of ``path``."""
    iterates = []
    relax_column(column.n, column.G, tilt=tilt, callback=iterates.append)
    with MagnetTrajectoryFile(path, "w", overwrite=True) as trajectory:
        trajectory.write_header(column.n, column.units, {PARAMETERS_KEY: column.to_dict(), "scene": SCENE,
                                                         "method": "minimise", "tilt": tilt,
                                                         "frame_axis": "minimiser iterate"}, scene=SCENE)
        for k, q in enumerate(iterates):
            positions, directions = _frame_of(column.n, q)
            trajectory.write(float(k), positions * column.radius, directions)


def relax_by_dynamics(column, args, path, perturbation=None) -> dict:
    """Damped dynamics on the OpenMM engine from the tilted start (perturbed by ``perturbation``,
    :func:`omm_magnets.arguments.perturbation_of`, recorded in the run's parameters); returns the timing."""
    perturbation = perturbation or {"speed_m_s": 0.0, "position_jitter_m": 0.0, "start": None, "stream": None}
    simulation = create_simulation(column.build(engine_options(args), metadata={"perturbation": perturbation},
                                                assembly=perturb_start(column.assembly(), perturbation)), dt=args.dt)
    n_steps = max(1, int(math.ceil(args.duration / args.dt)))
    return integrate(simulation, n_steps, path, max(1, n_steps // 200), progress=not args.no_progress,
                     overwrite=True, metadata={"method": "dynamics", "tilt": args.tilt},
                     options=run_options_of(args))


def analyze(directory) -> dict:
    """The verdict, the final shape and the energies, recomputed from ``directory/trajectory.h5``."""
    trajectory = load_trajectory(Path(directory) / "trajectory.h5")
    p = trajectory.parameters
    column = scene_of_trajectory(p)
    centres = trajectory.positions[-1] / column.radius
    directions = trajectory.directions[-1]
    tip = float(np.hypot(*(centres[-1, :2] - centres[0, :2])))
    tolerance = BUCKLING_TOLERANCE if p["method"] == "minimise" else DYNAMICS_BUCKLED_DEFLECTION
    energy = dipole_energy(centres, directions) + 4 * math.pi / 3 * column.G * centres[1:, 2].sum()
    theory = column.theory()
    return {
        "scene": SCENE, "parameters": p, "method": p["method"],
        "outcome": "buckles" if tip > tolerance else "stands",
        "tip_deflection_a": tip, "tip_deflection_m": tip * column.radius, "buckled_deflection_threshold_a": tolerance,
        "energy_E0": float(energy), "energy_J": float(energy * column.units.energy),
        "exact_G_c": theory["exact_G_c"], "linear_stability_predicts": theory["linear_stability_predicts"],
        "paper_predicts": theory["paper_predicts"],
        "frames": int(trajectory.positions.shape[0]),
        "shape_centres_a": centres[:, [0, 2]].tolist(),
        "shape_dipole_angles_rad": np.arctan2(directions[:, 0], directions[:, 2]).tolist(),
    }


def main(args) -> int:
    require(args.tilt > 0, "--tilt", "in (0, pi/4] (rad)", args.tilt)
    sphere_count("--n", args.n, low=2)
    if args.method == "dynamics":
        resolve_time_step(args, MagneticColumn(args.n, args.radius, args.remanence, args.density, args.gravity,
                                               drag=args.drag, tilt=args.tilt))
        damping_rate("--drag", args.drag, args.dt)
        work("--duration/--dt", max(1, int(math.ceil(args.duration / args.dt))), args.n, args.dt,
             getattr(args, "force", False))
    column = MagneticColumn(args.n, args.radius, args.remanence, args.density, args.gravity, drag=args.drag,
                            tilt=args.tilt)
    perturbation = perturbation_of(args, column.radius)
    if args.method == "minimise" and perturbation["start"] is not None:
        raise InputError("--perturbation/--position-jitter/--start: a perturbed start needs --method dynamics "
                         "(the minimiser starts from the tilted column and has no velocities)")
    out = prepare_output_directory(args.out, args.overwrite, run_options_of(args))
    clock = time.perf_counter()
    if args.method == "minimise":
        relax_by_minimisation(column, args.tilt, out / "trajectory.h5")
        timing = {"wall_seconds": time.perf_counter() - clock}
    else:
        timing = relax_by_dynamics(column, args, out / "trajectory.h5", perturbation)
    summary = analyze(out)
    summary["timing"] = timing
    write_json(out / "summary.json", summary)
    if not args.no_pictures:
        plot_shape(np.array(summary["shape_centres_a"]), np.array(summary["shape_dipole_angles_rad"]), column,
                   summary["outcome"], summary["tip_deflection_a"], out / "shape.png")
    print(f"column of N = {column.n}: G = {column.G:.6g} (exact G_c = {summary['exact_G_c']:.6g}, "
          f"paper N_c = {column.paper_critical_n():.3f})")
    print(f"{args.method}: {summary['outcome']} (linear stability: {summary['linear_stability_predicts']}); "
          f"tip deflection {summary['tip_deflection_a']:.4g} a = {summary['tip_deflection_m'] * 1e3:.4g} mm")
    if summary["outcome"] != summary["linear_stability_predicts"]:
        ratio = column.G / summary["exact_G_c"]
        print(f"omm-magnets run column: warning: {args.method} says the column {summary['outcome']} but linear "
              f"stability says it {summary['linear_stability_predicts']} (G = {ratio:.3g} G_c): "
              + ("near the threshold the verdicts may differ by the finite --tilt; "
                 if 0.5 < ratio < 2 else "this far from the threshold the relaxation's verdict is not reliable "
                 "(a --gravity outside the model's useful range; --method dynamics is a second method); ")
              + "trust linear stability", file=sys.stderr)
    pictures = "" if args.no_pictures else f" and {out / 'shape.png'}"
    print(f"wrote {out / 'trajectory.h5'}, {out / 'summary.json'}{pictures}")
    return 0
