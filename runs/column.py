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
import time
from pathlib import Path

import numpy as np

from omm_magnets.arguments import add_sphere_arguments, bounded
from omm_magnets.engine import PLATFORMS
from omm_magnets.errors import require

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
    parser.add_argument("--dt", type=bounded(unit="s"), default=2e-5, help="dynamics: time step, s (default 2e-5)")
    parser.add_argument("--drag", type=bounded(low=0, low_inclusive=True, unit="1/s"), default=5.0,
                        help="dynamics: viscous damping rate, 1/s (default 5)")
    parser.add_argument("--platform", choices=PLATFORMS, default="CPU", help="OpenMM platform (default CPU)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing run in --out")
    parser.add_argument("--out", type=Path, required=True, help="output directory")


def plot_shape(centres, dipole_angles, column, verdict, tip, path) -> None:
    """Draw the final column (spheres and dipole arrows, xz plane) in mm, with the straight column faint behind."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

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
    from omm_magnets.analysis.buckling import column_geometry

    centres, phi = column_geometry(n, q)
    positions = np.stack([centres[:, 0], np.zeros(n), centres[:, 1]], axis=1)
    return positions, np.stack([np.sin(phi), np.zeros(n), np.cos(phi)], axis=1)


def relax_by_minimisation(column, tilt, path) -> None:
    """Minimise from the tilted start; write every iterate as a frame of ``path``."""
    from omm_magnets.analysis.buckling import relax_column
    from omm_magnets.trajectory import MagnetTrajectoryFile

    iterates = []
    relax_column(column.n, column.G, tilt=tilt, callback=iterates.append)
    with MagnetTrajectoryFile(path, "w", overwrite=True) as trajectory:
        trajectory.write_header(column.n, column.units, {**column.describe(), "scene": SCENE, "method": "minimise",
                                                         "tilt": tilt, "frame_axis": "minimiser iterate"},
                                scene=SCENE)
        for k, q in enumerate(iterates):
            positions, directions = _frame_of(column.n, q)
            trajectory.write(float(k), positions * column.radius, directions)


def relax_by_dynamics(column, args, path) -> dict:
    """Damped dynamics on the OpenMM engine from the tilted start; returns the timing."""
    from omm_magnets.engine import build_magnet_system, create_simulation
    from omm_magnets.simulation import integrate
    from omm_magnets.units import hertz_stiffness

    stiffness = hertz_stiffness(column.radius) / 1000.0    # allows dt = 2e-5 s; the offset keeps spacing 2a
    msys = build_magnet_system(column.assembly(tilt=args.tilt), contact_stiffness=stiffness,
                               contact_offset=column.static_contact_overlap(stiffness), gravity=column.gravity,
                               drag=args.drag, scene=SCENE,
                               extra_parameters={**column.describe(), "method": "dynamics", "tilt": args.tilt})
    simulation = create_simulation(msys, dt=args.dt, platform=args.platform)
    n_steps = max(1, int(math.ceil(args.duration / args.dt)))
    return integrate(simulation, n_steps, path, max(1, n_steps // 200), progress=not args.no_progress,
                     overwrite=True)


def analyze(directory) -> dict:
    """The verdict, the final shape and the energies, recomputed from ``directory/trajectory.h5``."""
    from omm_magnets.analysis.buckling import BUCKLING_TOLERANCE, critical_g
    from omm_magnets.dipolar import dipole_energy
    from omm_magnets.systems.column import MagneticColumn
    from omm_magnets.trajectory import load_trajectory

    trajectory = load_trajectory(Path(directory) / "trajectory.h5")
    p = trajectory.parameters
    column = MagneticColumn(trajectory.n_spheres, trajectory.radius, trajectory.remanence, trajectory.density,
                            p["gravity_m_s2"] if "gravity_m_s2" in p else p["gravity"])
    centres = trajectory.positions[-1] / column.radius
    directions = trajectory.directions[-1]
    tip = float(np.hypot(*(centres[-1, :2] - centres[0, :2])))
    tolerance = BUCKLING_TOLERANCE if p["method"] == "minimise" else DYNAMICS_BUCKLED_DEFLECTION
    energy = dipole_energy(centres, directions) + 4 * math.pi / 3 * column.G * centres[1:, 2].sum()
    threshold = critical_g(column.n)
    return {
        "scene": SCENE, "parameters": p, "method": p["method"],
        "outcome": "buckles" if tip > tolerance else "stands",
        "tip_deflection_a": tip, "tip_deflection_m": tip * column.radius, "buckled_deflection_threshold_a": tolerance,
        "energy_E0": float(energy), "energy_J": float(energy * column.units.energy),
        "exact_G_c": threshold.g_c, "linear_stability_predicts": "buckles" if column.G > threshold.g_c else "stands",
        "paper_predicts": "buckles" if column.paper_predicts_buckling() else "stands",
        "frames": int(trajectory.positions.shape[0]),
        "shape_centres_a": centres[:, [0, 2]].tolist(),
        "shape_dipole_angles_rad": np.arctan2(directions[:, 0], directions[:, 2]).tolist(),
    }


def main(args) -> int:
    from omm_magnets.simulation import prepare_output_directory, write_json
    from omm_magnets.systems.column import MagneticColumn

    require(args.tilt > 0, "--tilt", "in (0, pi/4] (rad)", args.tilt)
    column = MagneticColumn(args.n, args.radius, args.remanence, args.density, args.gravity)
    out = prepare_output_directory(args.out, args.overwrite)
    clock = time.perf_counter()
    if args.method == "minimise":
        relax_by_minimisation(column, args.tilt, out / "trajectory.h5")
        timing = {"wall_seconds": time.perf_counter() - clock}
    else:
        timing = relax_by_dynamics(column, args, out / "trajectory.h5")
    summary = analyze(out)
    summary["timing"] = timing
    write_json(out / "summary.json", summary)
    plot_shape(np.array(summary["shape_centres_a"]), np.array(summary["shape_dipole_angles_rad"]), column,
               summary["outcome"], summary["tip_deflection_a"], out / "shape.png")
    print(f"column of N = {column.n}: G = {column.G:.6g} (exact G_c = {summary['exact_G_c']:.6g}, "
          f"paper N_c = {column.paper_critical_n():.3f})")
    print(f"{args.method}: {summary['outcome']} (linear stability: {summary['linear_stability_predicts']}); "
          f"tip deflection {summary['tip_deflection_a']:.4g} a = {summary['tip_deflection_m'] * 1e3:.4g} mm")
    print(f"wrote {out / 'trajectory.h5'}, {out / 'summary.json'} and {out / 'shape.png'}")
    return 0
