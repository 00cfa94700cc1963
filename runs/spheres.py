"""Scene ``spheres``: any arrangement of spheres read from a CSV file, with the forces you switch on.

The CSV has a header and one row per sphere: ``x,y,z,mx,my,mz`` (centre in m, dipole direction), optionally
followed by ``vx,vy,vz`` (m/s) and ``wx,wy,wz`` (rad/s).
"""
from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np

from omm_magnets.analysis.animation import animate_trajectory, plane_axes
from omm_magnets.arguments import (add_engine_arguments, add_output_arguments, add_perturbation_arguments,
                                   add_sphere_arguments, bounded, engine_options, perturb_start, perturbation_of,
                                   resolve_time_step)
from omm_magnets.engine import create_simulation
from omm_magnets.errors import InputError
from omm_magnets.checkpoint import run_options_of
from omm_magnets.simulation import integrate, prepare_output_directory, write_json
from omm_magnets.stability import CONTACT_FRACTION, auto_time_step, time_step_candidates
from omm_magnets.systems.spheres import SpheresScene
from omm_magnets.trajectory import load_trajectory
from omm_magnets.validation import damping_rate, report_interval as check_report_interval, sphere_count, work

#: Columns of the CSV header (the first 6 required, then velocities and spins).
COLUMNS = ("x", "y", "z", "mx", "my", "mz", "vx", "vy", "vz", "wx", "wy", "wz")
#: Relative tolerance of "a sphere touches the table": the CSV's decimal digits (z = a written to 1e-9).
TABLE_TOLERANCE = 1e-9
#: Largest |coordinate| of a sphere centre, in radii: float64 positions then still resolve 1e-10 a, far below
#: the contact overlaps (1e-4..1e-2 a) the Hertz law acts on, and r^2 of a pair stays far from overflow.
MAX_EXTENT_RADII = 1e6

SCENE = "spheres"


def read_spheres_csv(path):
    """Columns of the CSV as arrays: positions, directions, velocities or None, angular velocities or None."""
    try:
        with open(path) as stream:
            first = stream.readline()
    except OSError as error:
        raise InputError(f"--input: cannot read {path}: {error.strerror or error}") from None
    except UnicodeDecodeError:
        raise InputError(f"--input: {path} is not a text CSV") from None
    cells = [cell.strip() for cell in first.split(",")]
    if any(_is_number(cell) for cell in cells if cell):
        raise InputError(f"--input: {path} has no header; its first line must name the columns "
                         f"({','.join(COLUMNS[:6])}[,vx,vy,vz[,wx,wy,wz]]), got {first.strip()[:60]!r}")
    try:
        with warnings.catch_warnings():          # "input contained no data": answered below, naming --input
            warnings.simplefilter("ignore", UserWarning)
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except OSError as error:
        raise InputError(f"--input: cannot read {path}: {error}") from None
    except ValueError as error:
        raise InputError(f"--input: {path} is not a numeric CSV ({error})") from None
    if data.size == 0:
        raise InputError(f"--input: {path} lists no spheres; at least one row (x,y,z,mx,my,mz) is needed")
    if not np.all(np.isfinite(data)):
        row, column = (int(i[0]) for i in np.nonzero(~np.isfinite(data)))
        field = ("positions", "directions", "velocities", "angular velocities")[min(column // 3, 3)]
        raise InputError(f"--input: row {row + 1} of {path}: {COLUMNS[column] if column < 12 else column} (of the "
                         f"{field}) is {data[row, column]}, not a finite number")
    if data.shape[1] not in (6, 9, 12):
        raise InputError(f"--input: rows must have 6, 9 or 12 columns (x,y,z,mx,my,mz[,vx,vy,vz[,wx,wy,wz]]), "
                         f"got {data.shape[1]}")
    velocities = data[:, 6:9] if data.shape[1] >= 9 else None
    spins = data[:, 9:12] if data.shape[1] == 12 else None
    return data[:, :3], data[:, 3:6], velocities, spins


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def check_arguments(args, positions, n_steps) -> None:
    """Refuse, before anything is built or written: too many spheres, spheres that start inside the table, a
    drag the time step cannot resolve, a run beyond the work limit, a report interval longer than the run."""
    sphere_count("--input (rows)", len(positions))
    if args.table_friction is not None:
        low = positions[:, 2] < args.radius * (1 - TABLE_TOLERANCE)
        if low.any():
            k = int(np.flatnonzero(low)[0])
            raise InputError(f"--input: sphere {k} starts inside the table (z = {positions[k, 2]:.6g} m; a sphere "
                             f"on the table at z = 0 needs z >= --radius = {args.radius:g} m)"
                             + (f", and {int(low.sum()) - 1} more" if low.sum() > 1 else ""))
    if args.drag is not None:
        damping_rate("--drag", args.drag, args.dt)
    work("--duration/--dt", n_steps, len(positions), args.dt, getattr(args, "force", False))
    if args.report_interval is not None:
        check_report_interval("--report-interval", args.report_interval, n_steps)


def analyze(directory) -> dict:
    """Frames, duration and the energies (J) at the start and the end, from ``directory/trajectory.h5``."""
    trajectory = load_trajectory(Path(directory) / "trajectory.h5")
    first = {name: float(values[0]) for name, values in trajectory.energies.items()}
    last = {name: float(values[-1]) for name, values in trajectory.energies.items()}
    return {"scene": SCENE, "parameters": trajectory.parameters, "frames": int(trajectory.time.size),
            "duration_s": float(trajectory.time[-1] - trajectory.time[0]),
            "energies_initial_J": first, "energies_final_J": last}


def add_arguments(parser) -> None:
    parser.add_argument("--input", required=True, help="CSV of spheres (x,y,z,mx,my,mz[,vx,vy,vz[,wx,wy,wz]]), SI")
    parser.add_argument("--duration", type=bounded(unit="s"), default=1e-3, help="simulated time, s (default 1e-3)")
    parser.add_argument("--gravity", type=bounded(low=0, low_inclusive=True, unit="m/s^2"), default=None,
                        help="gravity along -z, m/s^2")
    parser.add_argument("--table-friction", type=bounded(low=0, low_inclusive=True), default=None,
                        help="add a table at z = 0 with this Coulomb friction coefficient (0 = smooth)")
    parser.add_argument("--restitution", type=bounded(low=0, high=1), default=None,
                        help="coefficient of restitution of sphere contacts, in (0, 1]")
    parser.add_argument("--field", type=bounded(float, -10.0, 10.0, low_inclusive=True, unit="T"), nargs=3,
                        metavar=("BX", "BY", "BZ"), default=None, help="uniform external field, T, each in [-10, 10]")
    parser.add_argument("--drag", type=bounded(low=0, low_inclusive=True, unit="1/s"), default=None,
                        help="global viscous damping rate, 1/s")
    parser.add_argument("--clamp", type=int, nargs="*", default=(), help="indices of clamped spheres")
    parser.add_argument("--plane", default="xy", help="projection plane of DIR/animation.gif (default xy)")
    add_sphere_arguments(parser)
    add_perturbation_arguments(parser)
    add_engine_arguments(parser)
    add_output_arguments(parser, pictures="the animation DIR/animation.gif")


def check_extent(positions, radius: float) -> None:
    """Every centre within :data:`MAX_EXTENT_RADII` radii of the origin (checked before any arithmetic on them)."""
    extent = MAX_EXTENT_RADII * radius
    far = np.abs(positions) > extent
    if far.any():
        row, column = (int(i[0]) for i in np.nonzero(far))
        raise InputError(f"--input: row {row + 1}: {COLUMNS[column]} = {positions[row, column]:g} m; every coordinate "
                         f"must be in [-{extent:g}, {extent:g}] m ({MAX_EXTENT_RADII:g} radii of --radius "
                         f"{radius:g} m)")


def check_time_step(args, scene, speed) -> None:
    """A given ``--dt`` must be within the explicit step's linear limit of the scene's stability rule (the rule's
    step / CONTACT_FRACTION, as the ring refuses a step above sqrt(m/k_lin)): above it the first contact diverges."""
    if args.dt == "auto" or not time_step_candidates(scene, speed=speed):
        return
    rule, reason = auto_time_step(scene, speed=speed)
    high = rule / CONTACT_FRACTION
    if args.dt > high:
        raise InputError(f"--dt must be <= {high:.3g} s for these spheres (1/{CONTACT_FRACTION:g} of the stability "
                         f"rule's {rule:.3g} s: {reason}; the explicit step is unstable above it), got {args.dt:g}")


def main(args) -> int:
    positions, directions, velocities, spins = read_spheres_csv(args.input)
    sphere_count("--input (rows)", len(positions))
    check_extent(positions, args.radius)
    scene = SpheresScene(positions, directions, args.radius, args.remanence, args.density, velocities, spins,
                         tuple(args.clamp), args.contact_stiffness, args.gravity, args.field, args.table_friction,
                         args.restitution, args.drag)
    perturbation = perturbation_of(args, args.radius)
    # a perturbation's components are normal: 5 standard deviations bound every one of them here
    speed = max(float(np.abs(np.asarray(velocities)).max()) if velocities is not None else 0.0, 1e-3) \
        + 5 * perturbation["speed_m_s"]
    check_time_step(args, scene, speed)
    resolve_time_step(args, scene, speed=speed)   # the fastest initial speed sets the impact overlap
    n_raw = max(1, int(math.ceil(args.duration / args.dt - 1e-9)))
    check_arguments(args, positions, n_raw)
    plane_axes(args.plane)                                       # a bad --plane fails before anything is written
    start = perturb_start(scene.assembly(), perturbation)
    simulation = create_simulation(scene.build(engine_options(args), metadata={"perturbation": perturbation},
                                               assembly=start), dt=args.dt)
    n_steps = max(1, int(math.ceil(args.duration / args.dt - 1e-9)))   # 2e-5/1e-6 is 20.000000000000004
    interval = args.report_interval or max(1, n_steps // 200)
    n_steps = interval * int(math.ceil(n_steps / interval))     # the last step is a frame: analyze sees the end
    # Everything is validated before the output directory is touched: bad input leaves nothing behind.
    out = prepare_output_directory(args.out, args.overwrite, run_options_of(args))
    timing = integrate(simulation, n_steps, out / "trajectory.h5", interval, progress=not args.no_progress,
                       overwrite=args.overwrite, options=run_options_of(args))
    summary = {**analyze(out), "timing": timing}
    write_json(out / "summary.json", summary)
    if not args.no_pictures:
        animate_trajectory(out / "trajectory.h5", out / "animation.gif", plane=args.plane, title=SCENE)
    print(f"{len(scene.positions)} spheres, {n_steps} steps, {timing['steps_per_second']:.0f} steps/s; "
          f"total energy {summary['energies_final_J']['total']:.6g} J -> {out}")
    return 0
