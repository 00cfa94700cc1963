r"""The self-assembling cylinder in LAMMPS granular + dipoles and in omm-magnets, on the same scene (issue 20).

    python benchmarks/lammps_cylinder.py [--codes lammps omm] [--n 6 8 10 12 14 16] [--starts 3]
        [--duration 2.5] [--stall 0.6] [--cache out/lammps_cylinder] [--redo omm]
        [--json benchmarks/lammps_cylinder.json] [--figure docs/figures/lammps_cylinder.png]
        [--table out/lammps_cylinder/table.md] [--timing]

The scene comes from :class:`omm_magnets.systems.cylinder.CylinderScene` at run time (``assembly()``: centres,
dipoles, radius, remanence, density, the clamped sphere; the scene's Young's modulus, restitution, friction,
gravity), with the issue's parameter set: a = 3 mm, B = 1.195 T, E = 1e9 Pa, e = 0.5, mu = 0.3, P = 3N, M = 80,
Poisson ratio 0.24 (``units.NDFEB_POISSON_RATIO``, the one ``units.hertz_stiffness`` uses), dt = 1e-5 s in both codes.

LAMMPS (PyPI wheel, serial, ``units si``, 3D): ``atom_style hybrid sphere dipole``; ``pair_style hybrid/overlay
lj/cut/dipole/cut`` (LJ epsilon 0, cutoff beyond the box: all pairs; ``dielectric qqr2e/(mu0/4pi)`` makes the
prefactor mu0/4pi with the dipole the magnetic moment in A m^2) and ``granular`` with
``hertz/material E e nu damping coeff_restitution tangential mindlin NULL 1.0 mu`` (Hertz normal force, viscous
normal damping from the restitution, Mindlin tangential spring with history, tangential damping equal to the normal
one, Coulomb cap); the table ``fix wall/gran granular`` with the same law at ``zplane 0.0``; gravity ``fix addforce``;
the clamped sphere is left out of ``fix nve/sphere update dipole``, the wall and the gravity (it keeps its position,
zero velocity and dipole) and frozen (``fix freeze``: an infinite mass in the contact's damping, as in the package). No Hertz offset: every contact starts at zero overlap.

omm-magnets: ``scene.build(EngineOptions(), assembly=...)`` and :func:`omm_magnets.engine.create_simulation`, i.e.
whatever model the package's cylinder scene has at the time the script runs.

Each run starts from the scene's assembly with a small random velocity on every free sphere (normal, standard
deviation ``PERTURBATION_SPEED`` = 1 mm/s a component, seeds 1..starts; 2e-3 of the rolling speed, kinetic energy
1e-6 of the magnetic energy released per sphere): the same three starts in both codes. Every ``FRAME_STEPS`` steps
(5 ms) the centres are recorded and the same stop rule is applied to both codes: the front within two spheres of the
clamp, or ``--stall`` seconds without a new sphere wound (default 0.6 s: the slowest start seen here waits 0.3 s
with two spheres wound before it rolls), or ``--duration``. Both codes' frames then go through one reduction,
:func:`reduce_run` (the reductions of ``omm_magnets.analysis.cylinder`` in the order ``runs.cylinder.analyze``
applies them: contacts-based wound mask, running-maximum front, arc length of the centroid path, steady-window
terminal velocity, rolled = one full turn wound).

Results are cached per run in ``--cache`` (one JSON each) and in ``--json`` (``runs``), so ``--redo omm`` reruns
only the package's side. ``--timing`` measures steps/s of both codes on the same N = 12 scene, alternately, in this
process (wall clock and CPU time, best of rounds).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import time
from pathlib import Path


def mpi_library() -> str | None:
    """The path of the mpich wheel's ``libmpi`` (``lib/libmpi.so.12`` of the environment it is installed in, a
    venv's own ``lib`` included), or None where the ``mpich`` distribution is not installed or ships none."""
    from importlib import metadata
    try:
        distribution = metadata.distribution("mpich")
    except metadata.PackageNotFoundError:
        return None
    names = [f for f in distribution.files or () if Path(f.name).name.startswith("libmpi.")
             and not Path(f.name).name.startswith("libmpi_abi")]
    # libmpi.so.12 (Linux, the soname liblammps links to) before libmpi.so; libmpi.12.dylib on macOS
    names.sort(key=lambda f: (".12" not in f.name, f.name))
    for name in names:
        path = Path(distribution.locate_file(name)).resolve()
        if path.exists():
            return str(path)
    return None


def lammps_installed() -> bool:
    """Whether the ``lammps`` distribution is installed (it is in the ``[test]`` extra where a wheel exists)."""
    from importlib import metadata
    try:
        metadata.distribution("lammps")
    except metadata.PackageNotFoundError:
        return False
    return True


def import_lammps():
    """``lammps.lammps``, with the mpich wheel's ``libmpi`` (:func:`mpi_library`) loaded first: it lies in the
    environment's ``lib`` folder, which the dynamic loader does not search, so ``import lammps`` alone fails
    without ``LD_LIBRARY_PATH``."""
    import ctypes
    libmpi = mpi_library()
    if libmpi is not None:
        ctypes.CDLL(libmpi, mode=ctypes.RTLD_GLOBAL)
    from lammps import lammps
    return lammps


def lammps_unavailable() -> str | None:
    """Why LAMMPS is not here (a one-line reason: the ``lammps`` distribution is not installed), or None.

    Where it IS installed, a LAMMPS that does not load or lacks a style this comparison needs raises (RuntimeError
    naming the cause): a declared dependency that is broken must fail the tests that need it, never skip them."""
    if not lammps_installed():
        return "the lammps package is not installed (pip install -e '.[test]' installs it)"
    try:
        instance = import_lammps()(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    except Exception as error:  # noqa: BLE001 - re-raised with its cause, never swallowed
        raise RuntimeError(f"lammps is installed but does not load (libmpi: {mpi_library()}): {error}") from error
    missing = [style for kind, style in (("pair", "granular"), ("pair", "lj/cut/dipole/cut"), ("fix", "wall/gran"))
               if not instance.has_style(kind, style)]
    instance.close()
    if missing:
        raise RuntimeError(f"this LAMMPS lacks {', '.join(missing)}")
    return None


import numpy as np  # noqa: E402

from omm_magnets import units  # noqa: E402
from omm_magnets.analysis import cylinder as reduce  # noqa: E402
from omm_magnets.systems.cylinder import CylinderScene  # noqa: E402

PARAMETERS = {"radius": 3e-3, "remanence": 1.195, "youngs_modulus": 1e9, "restitution": 0.5, "friction": 0.3,
              "straight": 80}
NS = (6, 8, 10, 12, 14, 16)
DT = 1e-5
FRAME_STEPS = 500
PERTURBATION_SPEED = 1e-3
POISSON_RATIO = units.NDFEB_POISSON_RATIO
#: LAMMPS's Coulomb constant in ``units si`` (update.cpp).
LAMMPS_QQR2E = 8.9876e9


def make_scene(n, seed_turns=3, **overrides) -> CylinderScene:
    """The issue's parameter set for ``N = n`` (``overrides`` replace any scene field)."""
    return CylinderScene(n, **{"seed": seed_turns * n, **PARAMETERS, **overrides})


def perturbed_assembly(scene, start: int):
    """The scene's assembly with random velocities (``PERTURBATION_SPEED`` per component) on the free spheres;
    ``start = 0``: unperturbed. The package's perturbed start (:func:`omm_magnets.assembly.perturbed`:
    ``numpy.random.default_rng(start)``), the one ``omm-magnets run cylinder --no-relaxation --perturbation 1e-3
    --start K`` begins from."""
    from omm_magnets.assembly import perturbed
    return perturbed(scene.assembly(), PERTURBATION_SPEED, start) if start else scene.assembly()


# ------------------------------------------------------------------------------------------------- LAMMPS
def lammps_input(scene, assembly, data_path, dt=DT) -> tuple[str, list[str]]:
    """The data file's text and the input commands of the scene in LAMMPS (module docstring).

    Returns ``(data, commands)``; the clamped spheres are atom type 2 (group ``clamped``), the others type 1
    (group ``free``); atom ``i + 1`` is sphere ``i``.
    """
    x, mu = assembly.positions.tolist(), (assembly.directions * assembly.units.dipole_moment).tolist()
    a, n = float(assembly.radius), len(x)
    x_array = assembly.positions
    margin = 40.0 * a
    low, high = x_array.min(axis=0) - margin, x_array.max(axis=0) + margin
    low[2] = -2.0 * a                                   # the table is at z = 0
    high[2] = max(high[2], x_array[:, 2].max() + margin)
    low, high = low.tolist(), high.tolist()
    clamped = set(assembly.clamped)
    lines = [f"cylinder N = {scene.n}, P = {scene.seed}, M = {scene.straight} (omm-magnets CylinderScene)", "",
             f"{n} atoms", "2 atom types", "",
             f"{low[0]!r} {high[0]!r} xlo xhi", f"{low[1]!r} {high[1]!r} ylo yhi", f"{low[2]!r} {high[2]!r} zlo zhi",
             "", "Atoms # hybrid sphere dipole", ""]
    for i in range(n):
        # id type x y z diameter density q mux muy muz (mass set exactly below)
        lines.append(f"{i + 1} {2 if i in clamped else 1} {x[i][0]!r} {x[i][1]!r} {x[i][2]!r} {2 * a!r} "
                     f"{float(assembly.density)!r} 0.0 {mu[i][0]!r} {mu[i][1]!r} {mu[i][2]!r}")
    lines += ["", "Velocities", ""]
    for i in range(n):
        v, w = assembly.velocities[i].tolist(), assembly.angular_velocities[i].tolist()
        lines.append(f"{i + 1} {v[0]!r} {v[1]!r} {v[2]!r} {w[0]!r} {w[1]!r} {w[2]!r}")
    data = "\n".join(lines) + "\n"
    cutoff = 1.5 * float(np.linalg.norm(np.subtract(high, low)))   # beyond the box: every dipole pair
    material = (f"hertz/material {float(scene.youngs_modulus)!r} {float(scene.restitution)!r} "
                f"{float(POISSON_RATIO)!r} damping coeff_restitution tangential mindlin NULL 1.0 "
                f"{float(scene.friction)!r}")
    if not scene.dissipation:
        raise ValueError("the LAMMPS side models the dissipative scene only (friction and restitution < 1)")
    weight = float(assembly.units.mass * scene.gravity)
    commands = [
        "units si", "dimension 3", "boundary f f f", "atom_style hybrid sphere dipole",
        "atom_modify map array sort 0 0.0", "newton off", "comm_modify vel yes",
        f"read_data {data_path}",
        f"set atom * mass {float(assembly.units.mass)!r}",
        "group free type 1", "group clamped type 2",
        f"pair_style hybrid/overlay lj/cut/dipole/cut 1e-3 {cutoff!r} granular",
        "pair_coeff * * lj/cut/dipole/cut 0.0 1e-3",
        f"pair_coeff * * granular {material}",
        f"dielectric {LAMMPS_QQR2E / (units.MU0 / (4 * math.pi))!r}",
        f"neighbor {0.2 * a!r} nsq", "neigh_modify every 1 delay 0 check yes",
        "fix integrate free nve/sphere update dipole",
        # frozen: pair granular then takes the free sphere's mass as the pair's reduced mass, as the package does
        "fix hold clamped freeze",
        f"fix table free wall/gran granular {material} zplane 0.0 NULL",
    ]
    if weight:
        commands.append(f"fix gravity free addforce 0.0 0.0 {-weight!r}")
    commands += [f"timestep {float(dt)!r}", "thermo_style custom step pe", "thermo_modify lost error", "thermo 0", "run 0"]
    return data, commands


class LammpsCylinder:
    """The scene in a LAMMPS instance (serial); ``step``, ``positions`` (m), ``forces`` (N), ``torques`` (N m)."""

    name = "lammps"

    def __init__(self, scene, assembly, workdir, dt=DT):
        lammps = import_lammps()
        self.n = len(assembly.positions)
        data_path = Path(workdir) / f"cylinder_N{scene.n}.data"
        data, self.commands = lammps_input(scene, assembly, data_path, dt)
        data_path.write_text(data)
        self.lmp = lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
        for line in self.commands:
            self.lmp.command(line)
        self.steps = 0

    def step(self, k):
        self.lmp.command(f"run {int(k)} pre no post no")
        self.steps += int(k)

    def _atoms(self, name):
        values = np.array(self.lmp.numpy.extract_atom(name))
        ids = np.array(self.lmp.numpy.extract_atom("id"))
        return values[np.argsort(ids)][:, :3].copy()

    def positions(self):
        return self._atoms("x")

    def dipoles(self):
        return self._atoms("mu")

    def forces(self):
        return self._atoms("f")

    def torques(self):
        return self._atoms("torque")

    def close(self):
        self.lmp.close()


class OmmCylinder:
    """The same scene in omm-magnets (the package's model, default engine options)."""

    name = "omm"

    def __init__(self, scene, assembly, dt=DT, options=None):
        from omm_magnets.engine import EngineOptions, create_simulation

        self.msys = scene.build(options or EngineOptions(), assembly=assembly)
        self.simulation = create_simulation(self.msys, dt=dt)
        self.steps = 0

    def step(self, k):
        self.simulation.step(int(k))
        self.steps += int(k)

    def positions(self):
        return self.msys.read_state(self.simulation.context).positions

    def close(self):
        del self.simulation


def make_code(code, scene, assembly, workdir, dt=DT):
    return LammpsCylinder(scene, assembly, workdir, dt) if code == "lammps" else OmmCylinder(scene, assembly, dt)


# --------------------------------------------------------------------------------------------- running
def wound_front(positions, scene, code) -> int:
    """Spheres in the cylinder in one frame (the stop rule's count; :func:`reduce_run` redoes it with hysteresis)."""
    return int(reduce.wound_count(reduce.wound_mask(positions[None], scene.radius, scene.seed,
                                                    join_tolerance(scene, code)))[0])


def join_tolerance(scene, code) -> float:
    """As ``runs.cylinder.join_tolerance``: the contact law's reach plus 1e-4 of the diameter; the reach is 2a in
    LAMMPS (no offset) and ``2a + contact_offset`` in the package if its scene still shifts the Hertz law."""
    offset = 0.0 if code == "lammps" else float(getattr(scene, "contact_offset", 0.0) or 0.0)
    return offset / (2 * scene.radius) + reduce.JOIN_TOLERANCE


def run_trajectory(code, scene, duration, stall, frame_steps=FRAME_STEPS, dt=DT):
    """Step ``code`` in chunks of ``frame_steps`` with the shared stop rule; return frames and timing."""
    frames, times = [code.positions().astype(np.float32)], [0.0]
    best, since, reason = -1, 0.0, "duration reached"
    start, start_cpu = time.perf_counter(), time.process_time()
    n_chunks = int(math.ceil(duration / (frame_steps * dt)))
    for chunk in range(1, n_chunks + 1):
        code.step(frame_steps)
        x = code.positions()
        if not np.all(np.isfinite(x)):
            reason = "diverged"
            break
        now = chunk * frame_steps * dt
        frames.append(x.astype(np.float32))
        times.append(now)
        count = wound_front(x, scene, code.name)
        if count > best:
            best, since = count, now
        if count >= scene.n_spheres - 2:
            reason = "reached the clamp"
            break
        if now - since >= stall:
            reason = "stalled"
            break
    wall, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    return np.array(times), np.array(frames, float), {"stop": reason, "steps": int(code.steps), "wall_s": wall,
                                                      "cpu_s": cpu, "steps_per_s": code.steps / max(wall, 1e-9)}


def reduce_run(times, positions, scene, code) -> dict:
    """One reduction for both codes: the steps of ``runs.cylinder.analyze`` on plain frames."""
    wound = reduce.wound_mask(positions, scene.radius, scene.seed, join_tolerance(scene, code))
    count = np.maximum.accumulate(reduce.wound_count(wound))
    path = reduce.path_positions(positions, count)
    # The steady window ends where the front last advanced: a cylinder that stops short of the clamp (or waits
    # out the stall time there) must not average its standstill into the rolling speed.
    last = int(np.argmax(count >= count[-1]))
    velocity = reduce.terminal_velocity(times[:last + 1], path[:last + 1], count[:last + 1], scene.radius,
                                        scene.seed, scene.straight)
    rolled = reduce.rolled(count, scene.seed, scene.n)
    unit = scene.velocity_unit
    v = velocity.v_inf if velocity is not None and rolled else None
    stride = max(1, len(times) // 200)
    return {
        "rolled": rolled,
        "reached_clamp": reduce.reached_clamp(count, scene.n_spheres),
        "spheres_wound": int(count[-1] - scene.seed),
        "duration_s": float(times[-1]),
        "v_inf_m_s": v,
        "v_inf_error_m_s": velocity.v_inf_error if v is not None else None,
        "v2_scaled": (v / unit) ** 2 if v is not None else None,
        "v2_scaled_error": 2 * v * velocity.v_inf_error / unit**2 if v is not None else None,
        "window_s": list(velocity.window) if velocity is not None else None,
        "wound_over_time": {"t_s": times[::stride].tolist(), "spheres": (count[::stride] - scene.seed).tolist()},
        # first time the chain has N spheres wound (one full turn: "rolled")
        "time_to_one_turn_s": float(times[np.argmax(count - scene.seed >= scene.n)]) if rolled else None,
    }


def rereduce(record, cache) -> dict:
    """The record again from its kept frames (``--frames``), e.g. after a change of :func:`reduce_run`."""
    from omm_magnets.systems.scene import scene_from_dict
    import dataclasses
    frames = np.load(Path(cache) / f"{record['key']}.npz")
    known = {f.name for f in dataclasses.fields(CylinderScene)} | {"scene"}
    scene = scene_from_dict({k: v for k, v in record["scene"].items() if k in known})
    return {**record, **reduce_run(frames["t"], frames["x"].astype(float), scene, record["code"])}


def run_one(code, n, start, args, workdir) -> dict:
    scene = make_scene(n, seed_turns=args.seed_turns, **args.overrides)
    assembly = perturbed_assembly(scene, start)
    simulation = make_code(code, scene, assembly, workdir, args.dt)
    try:
        times, frames, timing = run_trajectory(simulation, scene, args.duration, args.stall,
                                               max(1, int(round(FRAME_STEPS * DT / args.dt))), args.dt)
    finally:
        simulation.close()
    record = {"code": code, "n": n, "start": start, "seed": scene.seed, "scene": scene.to_dict(), "dt_s": args.dt,
              **timing,
              **reduce_run(times, frames, scene, code)}
    if args.frames:
        np.savez_compressed(Path(args.cache) / f"{key(code, n, start, args)}.npz", t=times,
                            x=frames.astype(np.float32))
    return record


def key(code, n, start, args) -> str:
    extra = "".join(f"_{k}{v}" for k, v in sorted(args.overrides.items()))
    extra += f"_dt{args.dt:g}" if args.dt != DT else ""
    return f"{code}_N{n}_P{args.seed_turns}N_s{start}{extra}"


# --------------------------------------------------------------------------------------------- timing
def timing(n=12, steps=2000, rounds=5, workdir=".") -> dict:
    """Steps/s of both codes on the same scene (N = n), alternately in this process, best of ``rounds``:
    LAMMPS serial, omm-magnets on one thread (the same core count) and on every core (its default)."""
    from omm_magnets.engine import EngineOptions
    from omm_magnets.native.platforms import available_cores
    scene = make_scene(n)
    assembly = perturbed_assembly(scene, 1)
    cores = available_cores()
    codes = {"lammps": LammpsCylinder(scene, assembly, workdir),
             "omm": OmmCylinder(scene, assembly, options=EngineOptions(threads=1))}
    if cores > 1:
        codes[f"omm_{cores}_threads"] = OmmCylinder(scene, assembly, options=EngineOptions(threads=cores))
    for code in codes.values():                            # warm up (native build, neighbour lists)
        code.step(200)
    wall = {name: 0.0 for name in codes}
    cpu = {name: 0.0 for name in codes}
    for _ in range(rounds):
        for name, code in codes.items():
            t0, c0 = time.perf_counter(), time.process_time()
            code.step(steps)
            wall[name] = max(wall[name], steps / (time.perf_counter() - t0))
            cpu[name] = max(cpu[name], steps / max(time.process_time() - c0, 1e-9))
    platform = codes["omm"].simulation.context.getPlatform().getName()
    for code in codes.values():
        code.close()
    result = {"n": n, "spheres": scene.n_spheres, "steps_per_round": steps, "rounds": rounds,
              "omm_platform": platform, "wall_steps_per_s": wall, "cpu_time_steps_per_s": cpu,
              "ratio_wall": wall["omm"] / wall["lammps"], "ratio_cpu_time": cpu["omm"] / cpu["lammps"],
              "load_average": os.getloadavg()[0],
              "note": "side by side in one process: only the ratios mean anything; 'omm' is one thread (LAMMPS "
                      "serial's core count), the CPU-time ratio the robust one for the single-threaded pair"}
    if cores > 1:
        result[f"ratio_wall_omm_{cores}_threads"] = wall[f"omm_{cores}_threads"] / wall["lammps"]
    return result


# ------------------------------------------------------------------------------------------- summaries
def set_of(name: str) -> str:
    """The measurement set of a run's key (``lammps_N12_P3N_s2_gravity0.0`` -> ``P3N_gravity0.0``)."""
    return re.sub(r"_s\d+", "", name.split("_", 2)[2], count=1)


def statistics(records, by_set=False) -> dict:
    """Per (code, N): how many starts rolled, V2 mean and standard deviation over the rolled starts
    (``by_set``: per measurement set, keys ``<set>/<code>_N<n>``)."""
    table = {}
    for r in records:
        table.setdefault((set_of(r["key"]) if by_set else "", r["code"], r["n"]), []).append(r)
    result = {}
    for (group, code, n), runs in sorted(table.items()):
        v2 = np.array([r["v2_scaled"] for r in runs if r["v2_scaled"] is not None], float)
        result[f"{group}/{code}_N{n}" if by_set else f"{code}_N{n}"] = {
            "code": code, "n": n, "starts": len(runs), "rolled": sum(bool(r["rolled"]) for r in runs),
            "v2_mean": float(v2.mean()) if len(v2) else None,
            "v2_std": float(v2.std(ddof=1)) if len(v2) > 1 else None,
            "v2_fit_error_mean": float(np.mean([r["v2_scaled_error"] for r in runs if r["v2_scaled_error"]
                                                is not None])) if len(v2) else None,
            "spheres_wound": [r["spheres_wound"] for r in runs], "stops": [r["stop"] for r in runs],
            "durations_s": [r["duration_s"] for r in runs],
            "time_to_one_turn_s": [r["time_to_one_turn_s"] for r in runs],
        }
    return result


def paper_line() -> dict:
    """Intercept and slope in ``N^-2`` of the paper's eq. 4.5 (from its own function, exact: it is linear)."""
    from omm_magnets.systems.cylinder import paper_v2_scaled
    intercept = float(paper_v2_scaled(1e12))
    return {"intercept": intercept, "slope": float(paper_v2_scaled(1.0)) - intercept}


def v2_line(stats: dict, code: str, group: str | None = None) -> dict | None:
    """Least-squares line ``V2 = A + B N^-2`` through the mean V2 of every N where at least one start rolled
    (:func:`omm_magnets.analysis.cylinder.v2_line`: weights 1/sd^2 where three starts give an sd; the standard
    errors scaled by the scatter about the line), with the N -> infinity intercept ``A``, the slope ``B``, their
    standard errors and the zero crossing ``N_0 = sqrt(-B/A)``; None below three points."""
    points = [v for k, v in stats.items() if v["code"] == code and v["v2_mean"] is not None
              and (group is None or k.split("/")[0] == group)]
    fit = reduce.v2_line([p["n"] for p in points], [p["v2_mean"] for p in points],
                         [p["v2_std"] or None for p in points], scale_errors=True)
    if fit is None:
        return None
    return {**fit, "paper_eq45": paper_line(), "fit": "weighted least squares in N^-2, weights 1/sd^2 of the starts"}


def markdown_table(stats, ns) -> str:
    def cell(s):
        if s is None:
            return "-"
        text = f"{s['rolled']}/{s['starts']} rolled"
        if s["v2_mean"] is not None:
            spread = f" +- {s['v2_std']:.2g}" if s["v2_std"] is not None else ""
            text += f", V2 = {s['v2_mean']:.4f}{spread}"
        wound = ", ".join(str(w) for w in s["spheres_wound"])
        return text + f" (wound {wound} in {max(s['durations_s']):.2g} s)"
    rows = ["| N | LAMMPS granular (Hertz-Mindlin) | omm-magnets | theory: eq. 4.5, exact, exact inelastic |",
            "|---|---|---|---|"]
    from omm_magnets.systems.cylinder import exact_v2_scaled, paper_v2_scaled
    for n in ns:
        exact = exact_v2_scaled(n)
        rows.append(f"| {n} | {cell(stats.get(f'lammps_N{n}'))} | {cell(stats.get(f'omm_N{n}'))} | "
                    f"{float(paper_v2_scaled(n)):.4f}, {exact:.4f}, {0.5 * exact:.4f} |")
    return "\n".join(rows) + "\n"


def draw(records, stats, path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from omm_magnets.systems.cylinder import exact_v2_scaled, paper_v2_scaled

    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.6))
    ns = sorted({r["n"] for r in records})
    colours = {n: plt.cm.viridis(i / max(len(ns) - 1, 1)) for i, n in enumerate(ns)}
    for r in records:
        w = r["wound_over_time"]
        left.plot(w["t_s"], w["spheres"], "-" if r["code"] == "lammps" else "--", color=colours[r["n"]], lw=1,
                  label=f"N = {r['n']}" if r["code"] == "lammps" and r["start"] == 1 else None)
    left.plot([], [], "k-", label="LAMMPS")
    left.plot([], [], "k--", label="omm-magnets")
    left.set_xlabel("t (s)")
    left.set_ylabel("chain spheres wound")
    left.legend(fontsize=7, ncol=2)
    left.set_title("spheres wound against time (3 starts per N and code)")
    x = np.linspace(1 / 300, 1 / 30, 100)
    right.plot(x, paper_v2_scaled(x ** -0.5), "k--", lw=1, label="paper eq. 4.5")
    grid = np.arange(5, 21)
    exact = np.array([exact_v2_scaled(int(k)) for k in grid])
    right.plot(grid ** -2.0, exact, "g-", lw=1, label="exact energetics")
    right.plot(grid ** -2.0, 0.5 * exact, "g:", lw=1, label="exact, inelastic capture")
    for code, marker, colour, shift in (("lammps", "s", "k", -4e-4), ("omm", "o", "tab:red", 4e-4)):
        for r in records:
            if r["code"] == code:
                right.plot(r["n"] ** -2.0 + shift, r["v2_scaled"] if r["v2_scaled"] is not None else 0.0,
                           marker, color=colour, mfc="none" if r["v2_scaled"] is None else colour, ms=4, alpha=0.5)
        points = [s for s in stats.values() if s["code"] == code and s["v2_mean"] is not None]
        if points:
            right.errorbar([s["n"] ** -2.0 + shift for s in points], [s["v2_mean"] for s in points],
                           yerr=[s["v2_std"] or 0.0 for s in points], fmt=marker, color=colour, capsize=3,
                           label=f"{'LAMMPS' if code == 'lammps' else 'omm-magnets'}: mean +- sd of 3 starts")
    right.axhline(0, color="grey", lw=0.5)
    right.set_xlabel("N^-2")
    right.set_ylabel("v_inf^2 mu0 rho / B^2")
    right.set_ylim(-0.001, 0.014)
    right.legend(fontsize=7)
    right.set_title("terminal velocity (open: did not roll, plotted at 0)")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------------------------------------ main
def load_cache(args) -> dict:
    cached = {}
    if Path(args.json).exists():
        for r in json.loads(Path(args.json).read_text()).get("runs", []):
            cached[r["key"]] = r
    for path in Path(args.cache).glob("*.json"):
        r = json.loads(path.read_text())
        if isinstance(r, dict) and "key" in r:          # one run's record (not an assembled result)
            cached[r["key"]] = r
    return cached


def parse_overrides(items) -> dict:
    result = {}
    for item in items or []:
        name, _, value = item.partition("=")
        result[name] = {"true": True, "false": False}.get(value.lower(), None)
        if result[name] is None:
            result[name] = float(value)
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--codes", nargs="+", default=["lammps", "omm"], choices=["lammps", "omm"])
    parser.add_argument("--n", type=int, nargs="+", default=list(NS))
    parser.add_argument("--starts", type=int, default=3)
    parser.add_argument("--seed-turns", type=int, default=3)
    parser.add_argument("--duration", type=float, default=2.5)
    parser.add_argument("--dt", type=float, default=DT, help=f"time step, s (default {DT:g}, both codes)")
    parser.add_argument("--stall", type=float, default=0.6)
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        help="scene field=value for every run (e.g. gravity=0)")
    parser.add_argument("--cache", default="out/lammps_cylinder")
    parser.add_argument("--redo", nargs="*", default=[], choices=["lammps", "omm"])
    parser.add_argument("--frames", action="store_true", help="also keep each run's frames (npz) in --cache")
    parser.add_argument("--assemble", action="store_true", help="run nothing: assemble the JSON, table and figure "
                        "from the cached runs")
    parser.add_argument("--rereduce", action="store_true", help="redo the reduction of every cached run from its frames")
    parser.add_argument("--timing", action="store_true")
    parser.add_argument("--json", default="benchmarks/lammps_cylinder.json")
    parser.add_argument("--figure", default="docs/figures/lammps_cylinder.png")
    parser.add_argument("--table", default=None, help="also write the markdown table here")
    args = parser.parse_args(argv)
    args.overrides = parse_overrides(args.overrides)
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    cached = load_cache(args)
    if args.rereduce:
        for name, record in cached.items():
            if (cache / f"{name}.npz").exists():
                cached[name] = rereduce(record, cache)
                (cache / f"{name}.json").write_text(json.dumps(cached[name]) + "\n")
    for code in args.codes:
        for n in args.n:
            for start in range(1, args.starts + 1):
                name = key(code, n, start, args)
                if args.assemble or (name in cached and code not in args.redo):
                    continue
                record = {"key": name, **run_one(code, n, start, args, cache)}
                (cache / f"{name}.json").write_text(json.dumps(record) + "\n")
                cached[name] = record
                print(f"{name}: {'rolled' if record['rolled'] else 'did not roll'}, "
                      f"{record['spheres_wound']} wound in {record['duration_s']:.3g} s ({record['stop']}), "
                      f"V2 = {record['v2_scaled']}, {record['steps_per_s']:.0f} steps/s", flush=True)
    previous = json.loads(Path(args.json).read_text()) if Path(args.json).exists() else {}
    result = {"parameters": {**PARAMETERS, "poisson_ratio": POISSON_RATIO, "dt_s": DT, "frame_steps": FRAME_STEPS,
                             "perturbation_speed_m_s": PERTURBATION_SPEED},
              "runs": sorted(cached.values(), key=lambda r: r["key"]), "timing": previous.get("timing")}
    if args.timing:
        result["timing"] = timing(workdir=str(cache))
        print(json.dumps(result["timing"]), flush=True)
    main_set = [r for r in result["runs"] if r["key"] == key(r["code"], r["n"], r["start"], args)]
    result["statistics"] = statistics(main_set)
    result["statistics_by_set"] = statistics(result["runs"], by_set=True)
    groups = sorted({k.split("/")[0] for k in result["statistics_by_set"]})
    result["v2_lines"] = {f"{group}/{code}": v2_line(result["statistics_by_set"], code, group)
                          for group in groups for code in ("lammps", "omm")}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    table = markdown_table(result["statistics"], sorted({r["n"] for r in main_set}))
    print(table)
    if args.table:
        Path(args.table).write_text(table)
    if args.figure and main_set:
        draw(main_set, result["statistics"], args.figure)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
