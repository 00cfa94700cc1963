"""Scene ``spheres``: any arrangement of spheres read from a CSV file, with the forces you switch on.

The CSV has a header and one row per sphere: ``x,y,z,mx,my,mz`` (centre in m, dipole direction), optionally
``vx,vy,vz`` (m/s), ``wx,wy,wz`` (rad/s) and each sphere's ``radius`` (m), ``remanence`` (T; 0: a non-magnetic
steel or glass sphere) and ``density`` (kg/m^3), which override ``--radius``, ``--remanence`` and ``--density``.
Columns are read by their header names (any order); a header of other names is read by position (6, 9 or 12
columns, as before the per-sphere columns existed).

The contact law is ``--contact hertz`` (default: Hertz, ``--restitution`` damping, a Coulomb ``--table-friction``)
or ``--contact granular`` (the Hertz-Mindlin DEM law with history of :mod:`omm_magnets.granular`, the cylinder
scene's: ``--youngs-modulus``, ``--poisson``, ``--restitution``, ``--friction`` between spheres and
``--table-friction`` at the table).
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
from omm_magnets.runs.sphere_files import SpheresInput, is_lammps_data, is_xyz, read_extxyz, read_lammps_data
from omm_magnets.systems.spheres import CONTACTS, SpheresScene
from omm_magnets.trajectory import load_trajectory
from omm_magnets.validation import (damping_rate, input_file, max_sphere_count, report_interval as check_report_interval,
                                   sphere_count, work)

#: Columns of the CSV header (the first 6 required, then velocities and spins).
COLUMNS = ("x", "y", "z", "mx", "my", "mz", "vx", "vy", "vz", "wx", "wy", "wz")
#: Optional per-sphere columns, named in the header: whether 0 is allowed, and the unit.
PROPERTY_COLUMNS = {"radius": (False, "m"), "remanence": (True, "T"), "density": (False, "kg/m^3")}
#: Relative tolerance of "a sphere touches the table": the CSV's decimal digits (z = a written to 1e-9).
TABLE_TOLERANCE = 1e-9
#: Largest |coordinate| of a sphere centre, in radii: float64 positions then still resolve 1e-10 a, far below
#: the contact overlaps (1e-4..1e-2 a) the Hertz law acts on, and r^2 of a pair stays far from overflow.
MAX_EXTENT_RADII = 1e6
#: Most characters of one number of the CSV with its comma ("-1.2345678901234567e-300,": 25), for its size limit.
CSV_BYTES_PER_NUMBER = 32
#: Fastest initial speed of a sphere, m/s: the Hertz contact is quasi-static only far below the speed of sound of
#: NdFeB (about 4e3 m/s); 1e4 m/s is beyond any meaning of the model and keeps every rule's arithmetic finite.
MAX_SPEED = 1e4

SCENE = "spheres"


def read_spheres(path, radius: float, density: float) -> SpheresInput:
    """The spheres of ``--input``: a LAMMPS data file or an extended XYZ file by its name
    (:mod:`omm_magnets.runs.sphere_files`), else the CSV; ``radius`` and ``density`` where an XYZ file has none."""
    # a row is at most a dozen numbers of about 25 characters: a larger file holds more spheres than memory allows
    input_file("--input", path, max_bytes=max_sphere_count() * len(COLUMNS) * CSV_BYTES_PER_NUMBER,
               what="sphere file")
    if is_lammps_data(path):
        return read_lammps_data(path)
    if is_xyz(path):
        return read_extxyz(path, radius, density)
    return read_spheres_csv(path)


def read_spheres_csv(path) -> SpheresInput:
    """The CSV's columns (module docstring): by their header names where every name is one of :data:`COLUMNS` or
    :data:`PROPERTY_COLUMNS`, else by position (6, 9 or 12 columns, the header only labels them)."""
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
                         f"({','.join(COLUMNS[:6])}[,vx,vy,vz[,wx,wy,wz]][,radius][,remanence][,density]), got "
                         f"{first.strip()[:60]!r}")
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
    names = [cell.lower() for cell in cells]
    known = set(COLUMNS) | set(PROPERTY_COLUMNS)
    if set(names) <= known and len(set(names)) == len(names) == data.shape[1]:
        return _columns_by_name(path, data, names)
    unknown = [cell for cell in cells if cell.lower() not in known]
    if any(name in PROPERTY_COLUMNS for name in names) or data.shape[1] not in (6, 9, 12):
        raise InputError(f"--input: the header of {path} must name each column once, from "
                         f"{','.join(COLUMNS + tuple(PROPERTY_COLUMNS))}"
                         + (f" (unknown: {', '.join(unknown)})" if unknown else "")
                         + f"; or rows of 6, 9 or 12 columns (x,y,z,mx,my,mz[,vx,vy,vz[,wx,wy,wz]]), got "
                           f"{data.shape[1]} columns")
    _check_finite(path, data, list(COLUMNS[:data.shape[1]]))
    velocities = data[:, 6:9] if data.shape[1] >= 9 else None
    spins = data[:, 9:12] if data.shape[1] == 12 else None
    return SpheresInput(data[:, :3], data[:, 3:6], velocities, spins)


def _check_finite(path, data, names) -> None:
    if not np.all(np.isfinite(data)):
        row, column = (int(i[0]) for i in np.nonzero(~np.isfinite(data)))
        name = names[column]
        field = ("positions", "directions", "velocities", "angular velocities")[COLUMNS.index(name) // 3] \
            if name in COLUMNS else f"the sphere's {name}"
        raise InputError(f"--input: row {row + 1} of {path}: {name} (of the {field}) is {data[row, column]}, not a "
                         f"finite number")


def check_speeds(path, velocities, spins, radius) -> None:
    """Each velocity component within +-MAX_SPEED and each spin within a surface speed of MAX_SPEED (``radius``: m,
    one or per sphere): far beyond it the quasi-static Hertz contact means nothing (NdFeB's speed of sound is
    4e3 m/s)."""
    if velocities is not None and np.abs(velocities).max() > MAX_SPEED:
        row, column = (int(i[0]) for i in np.nonzero(np.abs(velocities) > MAX_SPEED))
        raise InputError(f"--input: row {row + 1} of {path}: {COLUMNS[6 + column]} = {velocities[row, column]:g} "
                         f"m/s; each component must be within +-{MAX_SPEED:g} m/s (far beyond it the quasi-static "
                         f"Hertz contact means nothing: NdFeB's speed of sound is 4e3 m/s)")
    if spins is None:
        return
    radii = np.broadcast_to(np.asarray(radius, dtype=float).reshape(-1, 1), spins.shape)
    if (np.abs(spins) * radii).max() > MAX_SPEED:
        row, column = (int(i[0]) for i in np.nonzero(np.abs(spins) * radii > MAX_SPEED))
        raise InputError(f"--input: row {row + 1} of {path}: {COLUMNS[9 + column]} = {spins[row, column]:g} rad/s; "
                         f"each component must be within +-{MAX_SPEED / radii[row, column]:.3g} rad/s (a surface "
                         f"speed of {MAX_SPEED:g} m/s at the sphere's radius {radii[row, column]:g} m)")


def _columns_by_name(path, data, names) -> SpheresInput:
    _check_finite(path, data, names)
    column = {name: data[:, k] for k, name in enumerate(names)}
    missing = [name for name in COLUMNS[:6] if name not in column]
    if missing:
        raise InputError(f"--input: {path} lacks the column(s) {','.join(missing)} (x,y,z,mx,my,mz are required)")

    def triple(group):
        present = [name in column for name in group]
        if any(present) and not all(present):
            raise InputError(f"--input: {path} gives {','.join(n for n in group if n in column)} without "
                             f"{','.join(n for n in group if n not in column)}; give all three or none")
        return np.column_stack([column[name] for name in group]) if all(present) else None

    properties = {}
    for name, (low_inclusive, unit) in PROPERTY_COLUMNS.items():
        values = column.get(name)
        if values is not None:
            bad = (values < 0) if low_inclusive else (values <= 0)
            if bad.any():
                row = int(np.flatnonzero(bad)[0])
                raise InputError(f"--input: row {row + 1} of {path}: {name} must be {'>= 0' if low_inclusive else '> 0'}"
                                 f" {unit}, got {values[row]:g}")
        properties[name] = values
    return SpheresInput(triple(COLUMNS[:3]), triple(COLUMNS[3:6]), triple(COLUMNS[6:9]), triple(COLUMNS[9:12]),
                        properties["radius"], properties["remanence"], properties["density"])


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def check_arguments(args, positions, n_steps, radii=None) -> None:
    """Refuse, before anything is built or written: too many spheres, spheres that start inside the table, a
    drag the time step cannot resolve, a run beyond the work limit, a report interval longer than the run.
    ``radii``: each sphere's radius (m), where the input gives them."""
    sphere_count("--input (rows)", len(positions))
    if args.table_friction is not None:
        radius = np.full(len(positions), args.radius) if radii is None else np.asarray(radii)
        low = positions[:, 2] < radius * (1 - TABLE_TOLERANCE) - args.allowed_overlap
        if low.any():
            k = int(np.flatnonzero(low)[0])
            needed = f"--radius = {args.radius:g} m" if radii is None else f"its radius {radius[k]:g} m"
            if args.allowed_overlap:
                needed += f" - --allowed-overlap {args.allowed_overlap:g} m"
            raise InputError(f"--input: sphere {k} starts inside the table (z = {positions[k, 2]:.6g} m; a sphere "
                             f"on the table at z = 0 needs z >= {needed})"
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
    parser.add_argument("--input", required=True,
                        help="CSV of spheres, SI: x,y,z,mx,my,mz[,vx,vy,vz][,wx,wy,wz][,radius][,remanence]"
                             "[,density] (columns by header name; radius, remanence, density per sphere); or a "
                             "LAMMPS data file (*.data, *.lmp: atom_style hybrid sphere dipole, SI or 'units cgs' "
                             "on its title line) or an extended XYZ file (*.xyz, *.extxyz: pos, dipoles in A m^2)")
    parser.add_argument("--contact", choices=CONTACTS, default="hertz",
                        help="contact law: 'hertz' (Hertz, --restitution damping, Coulomb --table-friction; "
                             "default) or 'granular' (Hertz-Mindlin with history, the cylinder's: --youngs-modulus, "
                             "--poisson, --restitution, --friction, --table-friction)")
    parser.add_argument("--youngs-modulus", type=bounded(unit="Pa"), default=None,
                        help="granular: Young's modulus E, Pa (default NdFeB's 1.6e11)")
    parser.add_argument("--poisson", type=bounded(float, -1, 0.5, low_inclusive=False), default=None,
                        help="granular: Poisson ratio nu, in (-1, 0.5) (default 0.24)")
    parser.add_argument("--friction", type=bounded(low=0, low_inclusive=True), default=None,
                        help="granular: Coulomb coefficient between spheres, >= 0 (default 0.3)")
    parser.add_argument("--duration", type=bounded(unit="s"), default=1e-3, help="simulated time, s (default 1e-3)")
    parser.add_argument("--gravity", type=bounded(low=0, low_inclusive=True, unit="m/s^2"), default=None,
                        help="gravity along -z, m/s^2")
    parser.add_argument("--table-friction", type=bounded(low=0, low_inclusive=True), default=None,
                        help="add a table at z = 0 with this Coulomb friction coefficient (0 = smooth)")
    parser.add_argument("--restitution", type=bounded(low=0, high=1), default=None,
                        help="coefficient of restitution, in (0, 1]: hertz of sphere contacts (default elastic), "
                             "granular of sphere and table contacts (default 0.5)")
    parser.add_argument("--field", type=bounded(float, -10.0, 10.0, low_inclusive=True, unit="T"), nargs=3,
                        metavar=("BX", "BY", "BZ"), default=None, help="uniform external field, T, each in [-10, 10]")
    parser.add_argument("--field-rotating", type=float, nargs=5, metavar=("B", "F", "AX", "AY", "AZ"), default=None,
                        help="a uniform field of B T (in [0, 10]) turning at F Hz (>= 0) about the axis (AX, AY, "
                             "AZ), right-handed, at t = 0 along the least parallel of x, y, z projected onto its plane "
                             "(axis z: from x towards y)")
    parser.add_argument("--field-csv", default=None, metavar="FILE",
                        help="a uniform field B(t) from a CSV with the header t,Bx,By,Bz (s, T; evenly spaced "
                             "times covering the run): each component the cubic spline through the samples")
    parser.add_argument("--wall", type=float, nargs=7, action="append", default=None,
                        metavar=("PX", "PY", "PZ", "NX", "NY", "NZ", "MU"),
                        help="a plane through (PX, PY, PZ) m with the normal (NX, NY, NZ) towards the spheres and "
                             "its own Coulomb MU (granular law; 0 with hertz); repeat for more walls")
    parser.add_argument("--drag", type=bounded(low=0, low_inclusive=True, unit="1/s"), default=None,
                        help="global viscous damping rate, 1/s")
    parser.add_argument("--clamp", type=int, nargs="*", default=(), help="indices of clamped spheres")
    parser.add_argument("--allowed-overlap", type=bounded(low=0, low_inclusive=True, unit="m"), default=0.0,
                        help="overlap, m, that initial spheres may have with each other and the table (the "
                             "compression of loaded contacts: a frame of an earlier run); default 0")
    parser.add_argument("--plane", default="xy", help="projection plane of DIR/animation.gif (default xy)")
    add_sphere_arguments(parser)
    add_perturbation_arguments(parser)
    add_engine_arguments(parser)
    add_output_arguments(parser, pictures="the animation DIR/animation.gif")


#: Steps a turn of a rotating field at least (the field's phase moves 2 pi / this a step: resolved by the step).
STEPS_PER_TURN = 20


def read_field_csv(path) -> tuple[np.ndarray, np.ndarray]:
    """``--field-csv``: the times (s) and fields (T) of a CSV with the header ``t,Bx,By,Bz``."""
    try:
        with open(path) as stream:
            header = [cell.strip().lower() for cell in stream.readline().split(",")]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"--field-csv: cannot read {path}: {error}") from None
    except ValueError as error:
        raise InputError(f"--field-csv: {path} is not a numeric CSV ({error})") from None
    if header != ["t", "bx", "by", "bz"] or data.shape[1] != 4 or data.shape[0] < 2:
        raise InputError(f"--field-csv: {path} must have the header t,Bx,By,Bz and at least two rows, got "
                         f"{','.join(header)} and {data.shape[0]} rows")
    if not np.all(np.isfinite(data)) or np.abs(data[:, 1:]).max() > 10:
        raise InputError(f"--field-csv: {path}: every value must be finite and each field component in [-10, 10] T")
    return data[:, 0], data[:, 1:]


def check_field_values(args) -> None:
    """``--field-rotating``'s values in range, before anything is built."""
    if args.field_rotating is not None:
        amplitude, frequency, *axis = args.field_rotating
        if not (0 <= amplitude <= 10) or not (frequency >= 0) or not all(map(math.isfinite, args.field_rotating)):
            raise InputError(f"--field-rotating: B must be in [0, 10] T and F >= 0 Hz, finite, got {amplitude:g} T, "
                             f"{frequency:g} Hz")
        if np.linalg.norm(axis) == 0:
            raise InputError("--field-rotating: the axis (AX, AY, AZ) must be a non-zero vector")


def check_field(args, n_steps: int) -> None:
    """A rotating field's turn resolved by the step; a tabulated field covering the whole run (``n_steps``)."""
    if args.field_rotating is not None:
        frequency = args.field_rotating[1]
        if frequency * args.dt > 1.0 / STEPS_PER_TURN:
            raise InputError(f"--field-rotating: F = {frequency:g} Hz needs --dt <= {1 / (STEPS_PER_TURN * frequency):.3g} "
                             f"s ({STEPS_PER_TURN} steps a turn), got {args.dt:g}")
    if args.field_times is not None:
        end = n_steps * args.dt
        if args.field_times[0] > 0 or args.field_times[-1] < end * (1 - 1e-12):
            raise InputError(f"--field-csv: its times [{args.field_times[0]:g}, {args.field_times[-1]:g}] s must "
                             f"cover the run, [0, {end:g}] s (there is no field outside them)")


def check_extent(positions, radius: float) -> None:
    """Every centre within :data:`MAX_EXTENT_RADII` radii of the origin (checked before any arithmetic on them)."""
    extent = MAX_EXTENT_RADII * radius
    far = np.abs(positions) > extent
    if far.any():
        row, column = (int(i[0]) for i in np.nonzero(far))
        raise InputError(f"--input: row {row + 1}: {COLUMNS[column]} = {positions[row, column]:g} m; every coordinate "
                         f"must be in [-{extent:g}, {extent:g}] m ({MAX_EXTENT_RADII:g} radii of the smallest "
                         f"sphere, {radius:g} m)")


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
    spheres = read_spheres(args.input, args.radius, args.density)
    args.field_times, args.field_values = read_field_csv(args.field_csv) if args.field_csv else (None, None)
    check_field_values(args)
    positions, velocities = spheres.positions, spheres.velocities
    sphere_count("--input (rows)", len(positions))
    check_extent(positions, args.radius if spheres.radii is None else float(spheres.radii.min()))
    check_speeds(args.input, velocities, spheres.spins, args.radius if spheres.radii is None else spheres.radii)
    scene = SpheresScene(positions, spheres.directions, args.radius, args.remanence, args.density, velocities,
                         spheres.spins, tuple(args.clamp), args.contact_stiffness, args.gravity, args.field,
                         args.table_friction, args.restitution, args.drag, spheres.radii, spheres.remanences,
                         spheres.densities, args.contact, args.youngs_modulus, args.poisson, args.friction,
                         args.allowed_overlap, args.field_rotating, args.field_times, args.field_values,
                         tuple(map(tuple, args.wall or ())))
    perturbation = perturbation_of(args, args.radius)
    # a perturbation's components are normal: 5 standard deviations bound every one of them here
    speed = max(float(np.abs(np.asarray(velocities)).max()) if velocities is not None else 0.0, 1e-3) \
        + 5 * perturbation["speed_m_s"]
    check_time_step(args, scene, speed)
    resolve_time_step(args, scene, speed=speed)   # the fastest initial speed sets the impact overlap
    n_raw = max(1, int(math.ceil(args.duration / args.dt - 1e-9)))
    check_arguments(args, positions, n_raw, spheres.radii)
    plane_axes(args.plane)                                       # a bad --plane fails before anything is written
    start = perturb_start(scene.assembly(), perturbation)
    simulation = create_simulation(scene.build(engine_options(args), metadata={"perturbation": perturbation},
                                               assembly=start), dt=args.dt)
    n_steps = max(1, int(math.ceil(args.duration / args.dt - 1e-9)))   # 2e-5/1e-6 is 20.000000000000004
    interval = args.report_interval or max(1, n_steps // 200)
    n_steps = interval * int(math.ceil(n_steps / interval))     # the last step is a frame: analyze sees the end
    check_field(args, n_steps)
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
