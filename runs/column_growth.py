"""Scene ``column-growth``: the dynamic version of figure 2a. Spheres are added one at a time on top of a standing
column (gravity, Hertz contacts, all-pairs dipoles, drag damping, clamped base) until the column buckles.

Each new sphere is set on the top sphere, touching it, along the top bond's direction leaned by ``--seed-tilt``
towards +x (a perfectly straight column would stay up at any N by symmetry), its dipole along that bond. The column
then evolves for ``--time-per-sphere``; it has buckled when the top centre has moved sideways by more than
``--buckled-deflection`` radii. The reported N is compared with the exact linear-stability threshold
(:func:`omm_magnets.theory.buckling.critical_g`) and the paper's ``0.4817 G^(-1/3)``.

Time scales: the buckling mode grows as ``exp(sigma t)`` with ``sigma`` -> 0 at threshold, so a column only
just past ``G_c`` may need longer than ``--time-per-sphere`` to fall; the summary records the tip's history so
this can be seen.

Outputs in ``--out``: ``stages/nNN.h5`` (one trajectory per column length, loadable by ``mdtraj.load``),
``growth.gif`` (the whole growth, side view), ``tip_deflection.png`` and ``summary.json``;
``omm-magnets analyze DIR`` rebuilds the summary from the stage trajectories alone.
"""
from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from omm_magnets.analysis.animation import animate_trajectory
from omm_magnets.arguments import (add_engine_arguments, add_output_arguments, add_sphere_arguments, bounded,
                                   engine_options, resolve_time_step)
from omm_magnets.assembly import SphereAssembly
from omm_magnets.engine import create_simulation
from omm_magnets.errors import InputError, require
from omm_magnets.checkpoint import run_options_of
from omm_magnets.simulation import integrate, prepare_output_directory, write_json
from omm_magnets.validation import damping_rate, sphere_count, work
from omm_magnets.systems.column import MagneticColumn
from omm_magnets.systems.scene import scene_of_trajectory
from omm_magnets.theory.buckling import critical_g
from omm_magnets.trajectory import load_trajectory

SCENE = "column-growth"


def add_arguments(parser) -> None:
    add_sphere_arguments(parser, radius=4e-3)
    parser.add_argument("--gravity", type=bounded(unit="m/s^2"), default=9.81, help="gravity along -z, m/s^2 (default 9.81)")
    parser.add_argument("--start", type=bounded(int, 2, low_inclusive=True), default=4,
                        help="spheres in the first column, clamped one included (>= 2; default 4)")
    parser.add_argument("--max-n", type=bounded(int, 2, low_inclusive=True), default=30,
                        help="give up after this many spheres (default 30)")
    parser.add_argument("--time-per-sphere", type=bounded(unit="s"), default=1.5,
                        help="simulated time per sphere, s (default 1.5)")
    parser.add_argument("--drag", type=bounded(low=0, low_inclusive=True, unit="1/s"), default=2.0,
                        help="viscous damping rate, 1/s (default 2)")
    parser.add_argument("--seed-tilt", type=bounded(unit="rad"), default=0.01,
                        help="lean of each new sphere, rad (default 0.01)")
    parser.add_argument("--buckled-deflection", type=bounded(), default=2.0,
                        help="sideways tip displacement, in radii, that counts as buckled (default 2)")
    add_engine_arguments(parser, dipole_engine=False)
    add_output_arguments(parser, report_interval=False)


def _add_sphere(assembly, seed_tilt):
    """Positions, directions, velocities and spins with one more sphere on top, touching, leaned by ``seed_tilt``."""
    x, u = assembly.positions, assembly.directions
    bond = x[-1] - x[-2]
    bond /= np.linalg.norm(bond)
    c, s = math.cos(seed_tilt), math.sin(seed_tilt)
    # Lean the bond towards +x in the xz plane.
    leaned = np.array([c * bond[0] + s * bond[2], bond[1], -s * bond[0] + c * bond[2]])
    new_x = x[-1] + 2.0 * assembly.radius * leaned
    return (np.vstack([x, new_x]), np.vstack([u, leaned]),
            np.vstack([assembly.velocities, assembly.velocities[-1]]),
            np.vstack([assembly.angular_velocities, assembly.angular_velocities[-1]]))


def _reproject(state, spacing):
    """Centres rebuilt along the current bond directions at exactly ``spacing`` (m), from the clamped sphere."""
    bonds = np.diff(state.positions, axis=0)
    bonds /= np.linalg.norm(bonds, axis=1, keepdims=True)
    return np.vstack([state.positions[:1], state.positions[0] + np.cumsum(spacing * bonds, axis=0)])


def tip_deflection(positions, radius):
    """Sideways distance of the top sphere from the clamp's vertical, in radii, per frame (positions (f, n, 3))."""
    positions = np.asarray(positions)
    return np.hypot(positions[:, -1, 0] - positions[:, 0, 0], positions[:, -1, 1] - positions[:, 0, 1]) / radius


def grow(column, start, max_n, time_per_sphere, dt, seed_tilt, buckled_deflection, stage_directory,
         options=None, samples=50, progress=True, log=print):
    """Grow ``column`` from ``start`` spheres until it buckles, one trajectory per stage in ``stage_directory``.

    Each stage is the scene with ``n`` spheres built on the state of the last one plus a leaned sphere, run by
    :func:`~omm_magnets.simulation.integrate` until the tip passes ``buckled_deflection`` radii or
    ``time_per_sphere`` is up. Returns the paths of the stage trajectories and the final state.
    """
    a = column.radius
    assembly = column.assembly(tilt=0.0, n_spheres=start)
    # Seed the first column like every later sphere: lean its top sphere.
    positions, directions, velocities, spins = _add_sphere(
        SphereAssembly(assembly.positions[:-1], assembly.directions[:-1], a, column.remanence, column.density,
                       clamped=(0,)), seed_tilt)
    steps_per_sample = max(1, int(round(time_per_sphere / dt / samples)))
    paths = []
    for n in range(start, max_n + 1):
        stage = dataclasses.replace(column, n=n)
        assembly = SphereAssembly(positions, directions, a, column.remanence, column.density,
                                  velocities=velocities, angular_velocities=spins, clamped=(0,))
        simulation = create_simulation(stage.build(options, assembly=assembly), dt=dt)
        paths.append(stage_directory / f"n{n:03d}.h5")

        def buckled(sim):
            return tip_deflection(sim.magnet_system.read_state(sim.context).positions[None], a)[0] > buckled_deflection

        clock = time.perf_counter()
        integrate(simulation, samples * steps_per_sample, paths[-1], steps_per_sample, progress=progress,
                  overwrite=True, description=f"column N={n}", stop=buckled,
                  metadata={"buckled_deflection": buckled_deflection, "seed_tilt": seed_tilt, "stage_n": n})
        state = simulation.magnet_system.read_state(simulation.context)
        tip = tip_deflection(state.positions[None], a)[0]
        log(f"N = {n:2d}: tip {tip:.3g} a after {simulation.time:.3g} s -> "
            f"{'BUCKLES' if tip > buckled_deflection else 'stands'} ({time.perf_counter() - clock:.1f} s wall)")
        if tip > buckled_deflection:
            break
        # The soft contacts leave spacings a fraction of a percent off 2a; put the spheres back exactly in touch
        # (the assembly refuses overlaps) before adding the next one.
        state.positions = _reproject(state, 2.0 * a * (1.0 + 2e-6))
        positions, directions, velocities, spins = _add_sphere(state, seed_tilt)
    return paths, state


def analyze(directory) -> dict:
    """The growth history, recomputed from the stage trajectories in ``directory/stages``."""
    paths = sorted(Path(directory, "stages").glob("n*.h5"))
    if not paths:
        raise InputError(f"DIR: {directory} has no stages/n*.h5 trajectories of a column-growth run")
    history = []
    for path in paths:
        trajectory = load_trajectory(path)
        threshold = trajectory.parameters["buckled_deflection"]
        tip = tip_deflection(trajectory.positions, trajectory.radius)
        history.append({"n": trajectory.n_spheres, "buckled": bool(tip[-1] > threshold),
                        "final_tip_deflection_a": float(tip[-1]), "simulated_time_s": float(trajectory.time[-1]),
                        "tip_deflection_a": tip.tolist(), "time_s": trajectory.time.tolist()})
    column = scene_of_trajectory(trajectory.parameters)
    exact_stands = max([n for n in range(2, max(40, history[-1]["n"]) + 1) if column.G < critical_g(n).g_c],
                       default=None)
    return {"scene": SCENE, "G": column.G,
            "buckled_at_n": history[-1]["n"] if history[-1]["buckled"] else None,
            "exact_largest_standing_n": exact_stands, "paper_N_c": column.paper_critical_n(),
            "stages": [str(path.relative_to(directory)) for path in paths], "history": history,
            "final_positions_m": trajectory.positions[-1].tolist(),
            "final_directions": trajectory.directions[-1].tolist()}


def tip_figure(summary, out_png) -> None:
    """Tip deflection against time for every column length."""
    fig = Figure(figsize=(6, 4), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for stage in summary["history"]:
        ax.semilogy(stage["time_s"], np.maximum(stage["tip_deflection_a"], 1e-6), label=f"N = {stage['n']}")
    ax.set_xlabel("time since the sphere was added (s)")
    ax.set_ylabel("tip deflection / a")
    ax.set_title(f"G = {summary['G']:.3g}: buckles at N = {summary['buckled_at_n']}, "
                 f"exact: stands up to {summary['exact_largest_standing_n']}")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out_png)


def main(args) -> int:
    require(args.start <= args.max_n, "--start", f"an integer in [2, --max-n = {args.max_n}]", args.start)
    if run_options_of(args).resume is not None:
        raise InputError("--resume: a column-growth run keeps one trajectory per stage and does not resume; "
                         "run it again with --overwrite")
    sphere_count("--max-n", args.max_n, low=2)
    resolve_time_step(args, MagneticColumn(args.max_n, args.radius, args.remanence, args.density, args.gravity,
                                           contact_stiffness=args.contact_stiffness, drag=args.drag))
    damping_rate("--drag", args.drag, args.dt)
    stage_steps = int(round(args.time_per_sphere / args.dt))
    work("--time-per-sphere/--dt", stage_steps * (args.max_n - args.start + 1), args.max_n, args.dt,
         getattr(args, "force", False))
    column = MagneticColumn(args.max_n, args.radius, args.remanence, args.density, args.gravity,
                            contact_stiffness=args.contact_stiffness, drag=args.drag)
    out = prepare_output_directory(args.out, args.overwrite, run_options_of(args))
    (out / "stages").mkdir(exist_ok=True)
    for stale in (out / "stages").glob("n*.h5"):
        stale.unlink()
    clock = time.perf_counter()
    paths, _ = grow(column, args.start, args.max_n, args.time_per_sphere, args.dt, args.seed_tilt,
                    args.buckled_deflection, out / "stages", engine_options(args), progress=not args.no_progress)
    summary = analyze(out)
    summary["timing"] = {"wall_seconds": time.perf_counter() - clock}
    summary["parameters"] = {**column.to_dict(), **{key: (str(value) if isinstance(value, Path) else value)
                                                    for key, value in vars(args).items() if key != "func"}}
    write_json(out / "summary.json", summary)
    tip_figure(summary, out / "tip_deflection.png")
    animate_trajectory(paths, out / "growth.gif", plane="xz", max_frames=40 * len(paths), fps=20,
                       title="column growth")
    print(f"G = {column.G:.4g}: dynamics buckles at N = {summary['buckled_at_n']}; exact linear stability: "
          f"stands up to N = {summary['exact_largest_standing_n']}; paper N_c = {column.paper_critical_n():.2f}")
    print(f"wrote {out / 'summary.json'}, {out / 'growth.gif'}, {out / 'tip_deflection.png'}")
    return 0
