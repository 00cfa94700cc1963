r"""Time to the answer: wall time to a 1 %, 0.1 % and 0.01 % ring frequency, every route, both codes, one run.

    python benchmarks/time_to_answer.py [--sizes 12 20 40] [--periods 2]
        [--json benchmarks/time_to_answer.json] [--plot docs/figures/time_to_answer.png]

(needs ``pip install lammps mpich``; the script re-execs itself with the environment's ``lib`` on
``LD_LIBRARY_PATH`` for libmpi, as ``lammps_ring_benchmark.py`` does.)

The scene: ``RingScene(n, amplitude=0.01)`` (a = 3 mm, B = 1.195 T, rho = 7500, pinched along the n = 2 normal
mode by 1 %, neighbours exactly 2a apart, at rest). The answer: the n = 2 angular frequency, fitted to the signed
quadrupole of the centres (``omm_magnets.analysis.ring_frequency``: ``quadrupole`` + ``fit_frequency``, i.e.
``ring_frequency`` without the trajectory file), compared with ``RingScene(n).omega_modes()``, the linear normal
mode of the discrete ring with rigid contacts (``theory()["Omega_N2_modes"]``). Routes:

* ``hertz``: the real NdFeB Hertz contact (``k = hertz_stiffness(a)``) with the loaded-spacing offset (the scene's
  default), omm-magnets with the engine's defaults (``scene.build(EngineOptions())``: platform auto, native
  forces and integrator; ``create_simulation`` + ``simulation.step``), dt a fraction of ``scene.contact_time``;
* ``soft``: ``contact_stiffness`` 1e-3 x NdFeB with the offset (what docs/ring_dynamics.md recommends for fast
  runs), same engine, dt up to beyond ``contact_time``; ``soft1e-2``: 1e-2 x NdFeB, for the 0.01 % target;
* ``rattle``: no contact force, neighbour distances held at 2a by the native integrator's
  ``distance_constraints`` (``ring_neighbour_constraints``), dt set by the magnetic motion;
* ``lammps_soft``: LAMMPS 2025 serial with the same soft contact + offset as a tabulated pair (F = k (d0' - r)^1.5,
  d0' = 2a + offset, 100000 points on [0.9 d0', d0']), ``lj/cut/dipole/cut`` for the dipoles (LJ off, cutoff
  beyond the ring), ``fix nve/sphere update dipole``, 2D; the same initial state and the same dt values as
  omm-magnets's soft route. Its frequency is fitted in the same way from the positions it returns.

Each (route, dt) runs ``--periods`` periods, reading the centres 40 times a period (the same read-out in both
codes: ``context.getState`` / ``lammps.numpy.extract_atom``); the loop (stepping + read-outs) is timed by wall
clock and process CPU time, best of ``--repeats`` identical runs. The frequency is fitted on the first P periods
for P in ``PREFIXES``; a (dt, P) reaches an accuracy X when ``|omega/omega_modes - 1| <= X`` and the fit's own
one-sigma error is below X/2. Its cost is P periods of loop time (time per period x P); the time to X of a route
is the least cost over its (dt, P). Build times (system, Context, LAMMPS input) are recorded beside, not added.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform as pyplatform
import sys
import sysconfig
import tempfile
import time
from pathlib import Path


def _ensure_mpi_library_path():
    libdir = sysconfig.get_config_var("LIBDIR") or os.path.join(sys.prefix, "lib")
    paths = [p for p in os.environ.get("LD_LIBRARY_PATH", "").split(":") if p]
    if libdir not in paths and os.path.exists(os.path.join(libdir, "libmpi.so.12")):
        env = dict(os.environ, LD_LIBRARY_PATH=":".join([libdir] + paths))
        os.execve(sys.executable, [sys.executable] + sys.argv, env)


_ensure_mpi_library_path()

import numpy as np  # noqa: E402
import openmm  # noqa: E402

from omm_magnets import units  # noqa: E402
from omm_magnets.analysis.ring_frequency import fit_frequency, quadrupole  # noqa: E402
from omm_magnets.engine import EngineOptions, build_system, create_simulation  # noqa: E402
from omm_magnets.native import ring_neighbour_constraints  # noqa: E402
from omm_magnets.terms import Dipoles, PlanarMotion  # noqa: E402
from omm_magnets.systems.ring import RingScene  # noqa: E402

AMPLITUDE = 0.01            # amplitude effect ~ -0.24 eps^2 = -2.4e-5, below the 1e-4 target
SAMPLES_PER_PERIOD = 40
PREFIXES = (0.5, 0.75, 1.0, 1.5, 2.0)
TARGETS = (1e-2, 1e-3, 1e-4)
TABLE_INNER, TABLE_POINTS = 0.9, 100000
# dt as fractions of each scene's contact_time (Hertz routes) or in s (constraints)
ROUTES = {
    "hertz": {"stiffness": 1.0, "dt_fractions": (0.4, 0.7, 1.0, 1.1)},
    "soft1e-2": {"stiffness": 1e-2, "dt_fractions": (0.5, 1.0)},
    "soft": {"stiffness": 1e-3, "dt_fractions": (0.25, 0.5, 0.75, 1.0, 1.1, 1.25)},
    "rattle": {"stiffness": 1.0, "dts": (5e-5, 1e-4, 2e-4, 4e-4, 6e-4)},
    "lammps_soft": {"stiffness": 1e-3, "dt_fractions": (0.25, 0.5, 0.75, 1.0, 1.1, 1.25)},
}


def scene_for(n, stiffness):
    k = units.hertz_stiffness(3e-3) * stiffness
    return RingScene(n, amplitude=AMPLITUDE, contact_stiffness=k)


# ---- the codes: build, step, read centres ------------------------------------------------------------------

class OmmRun:
    """omm-magnets: the scene built with the engine's defaults, or the constrained route."""

    def __init__(self, scene, dt, constraints=False):
        self.n = scene.n
        if constraints:
            msys = build_system(scene.assembly(), [Dipoles(), PlanarMotion()],
                                EngineOptions(dipole_engine="native", integrator="native"))
            constraints = ring_neighbour_constraints(scene.n, units.length_to_omm(2 * scene.radius))
            self.context = create_simulation(msys, dt, distance_constraints=constraints).context
            self.integrator = self.context.getIntegrator()
            self.platform = self.context.getPlatform().getName()
            self._step = self.integrator.step
        else:
            msys = scene.build(EngineOptions())
            simulation = create_simulation(msys, dt)
            self.context = simulation.context
            self.platform = simulation.context.getPlatform().getName()
            self._step = simulation.step
        self.msys = msys

    def step(self, k):
        self._step(int(k))

    def centres(self):
        return self.context.getState(getPositions=True).getPositions(asNumpy=True)._value[:self.n] * units.OMM_LENGTH


class LammpsRun:
    """LAMMPS: same scene (initial state, dipoles, soft contact + offset as a table), ``units si``, 2D."""

    def __init__(self, scene, dt, workdir):
        from lammps import lammps

        self.n = n = scene.n
        assembly = scene.assembly()
        a = float(scene.radius)
        sphere = scene.units
        k, d0 = float(scene.contact_stiffness), float(2 * a + scene.contact_offset)
        x, directions = np.asarray(assembly.positions), np.asarray(assembly.directions)
        directions = directions / np.linalg.norm(directions, axis=1)[:, None]
        extent = float(np.abs(x).max() + 20 * a)
        table = Path(workdir) / f"soft_{n}.table"
        if not table.exists():
            r = np.linspace(TABLE_INNER * d0, d0, TABLE_POINTS)
            delta = d0 - r
            with open(table, "w") as out:
                out.write("# soft Hertz contact with offset, U = 0.4 k delta^2.5, F = k delta^1.5 (SI)\n\nSOFT\n")
                out.write(f"N {len(r)} R {float(r[0])!r} {float(r[-1])!r}\n\n")
                for i, (ri, di) in enumerate(zip(r.tolist(), delta.tolist()), 1):
                    out.write(f"{i} {ri!r} {0.4 * k * di ** 2.5!r} {k * di ** 1.5!r}\n")
        data = Path(workdir) / f"ring_{n}.data"
        with open(data, "w") as out:
            out.write(f"ring of {n} magnets\n\n{n} atoms\n1 atom types\n\n"
                      f"{-extent!r} {extent!r} xlo xhi\n{-extent!r} {extent!r} ylo yhi\n"
                      f"{-a!r} {a!r} zlo zhi\n\nAtoms # hybrid sphere dipole\n\n")
            for i in range(n):
                mx, my, mz = (float(sphere.dipole_moment) * directions[i]).tolist()
                out.write(f"{i + 1} 1 {float(x[i, 0])!r} {float(x[i, 1])!r} 0.0 {2 * a!r} {float(sphere.density)!r} 0.0 "
                          f"{mx!r} {my!r} {mz!r}\n")
        self.lmp = lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
        qqr2e = 8.9876e9
        cutoff = 2 * extent * 1.5
        commands = f"""
            units si
            dimension 2
            boundary f f p
            atom_style hybrid sphere dipole
            atom_modify map array sort 0 0.0
            read_data {data}
            set atom * mass {float(sphere.mass)!r}
            pair_style hybrid/overlay lj/cut/dipole/cut 1e-3 {cutoff!r} table linear {TABLE_POINTS}
            pair_coeff * * lj/cut/dipole/cut 0.0 1e-3
            pair_coeff * * table {table} SOFT {d0!r}
            dielectric {qqr2e / (units.MU0 / (4 * math.pi))!r}
            neighbor {0.1 * a!r} nsq
            neigh_modify every 1 delay 0 check yes
            fix integrate all nve/sphere update dipole
            fix plane all enforce2d
            thermo_modify lost ignore
            timestep {dt!r}
            thermo_style custom step pe
            thermo 0
            run 0
        """
        for line in commands.strip().splitlines():
            self.lmp.command(line.strip())
        self.platform = "LAMMPS serial"
        self.pe0 = self.lmp.get_thermo("pe")

    def step(self, k):
        self.lmp.command(f"run {int(k)} pre no post no")

    def centres(self):
        values = np.array(self.lmp.numpy.extract_atom("x"))[:, :3]
        ids = np.array(self.lmp.numpy.extract_atom("id"))
        return values[np.argsort(ids)]


# ---- one (route, N, dt) -----------------------------------------------------------------------------------

def trajectory(make, stride, frames):
    """Build, then run ``frames`` strides reading the centres: (times-independent) positions, wall, CPU, build s."""
    start = time.perf_counter()
    code = make()
    build = time.perf_counter() - start
    positions = [code.centres()]
    stepping = 0.0
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for _ in range(frames):
        t0 = time.perf_counter()
        code.step(stride)
        stepping += time.perf_counter() - t0
        x = code.centres()
        positions.append(x)
        if not np.all(np.isfinite(x)) or np.abs(x).max() > 1.0:     # blown up (metres: the ring is ~4 cm)
            break
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    return np.array(positions), wall, cpu, build, code.platform, stepping


def run_case(route, n, dt, periods, repeats, workdir, omega_ref):
    spec = ROUTES[route]
    scene = scene_for(n, spec["stiffness"])
    if route == "lammps_soft":
        make = lambda: LammpsRun(scene, dt, workdir)        # noqa: E731
    else:
        make = lambda: OmmRun(scene, dt, constraints=(route == "rattle"))   # noqa: E731
    period = 2 * math.pi / omega_ref
    stride = max(1, int(round(period / dt / SAMPLES_PER_PERIOD)))
    frames = int(math.ceil(periods * period / (stride * dt)))
    best, cpu_best, done, spent = None, math.inf, 0, 0.0
    # best of ``repeats`` runs, more (up to 6) for runs under 0.1 s, whose wall time the machine's load dominates
    while done < repeats or (spent < 0.6 and done < 6):
        positions, wall, cpu, build, platform, stepping = trajectory(make, stride, frames)
        done, spent = done + 1, spent + wall
        cpu_best = min(cpu_best, cpu)
        if best is None or wall < best[1]:
            best = (positions, wall, cpu, build, platform, stepping)
        if len(positions) < frames + 1 or wall > 4.0:        # unstable, or long enough that one run is the timing
            break
    positions, wall, cpu, build, platform, stepping = best
    cpu = cpu_best
    row = {"route": route, "n": n, "dt_s": dt, "platform": platform, "stride": stride, "frames": frames,
           "steps_per_period": period / dt, "build_s": build, "contact_stiffness": scene.contact_stiffness,
           "contact_offset_m": scene.contact_offset, "contact_time_s": scene.contact_time}
    if len(positions) < frames + 1:
        row.update(stable=False)
        return row
    simulated = frames * stride * dt
    row.update(stable=True, runs=done, wall_s=wall, cpu_s=cpu, wall_s_per_period=wall * period / simulated,
               stepping_wall_s_per_period=stepping * period / simulated,
               cpu_s_per_period=cpu * period / simulated, steps_per_s=frames * stride / wall)
    times = np.arange(frames + 1) * stride * dt
    q = quadrupole(positions[:, :, :2])
    fits = []
    for p in PREFIXES:
        m = int(round(p * period / (stride * dt))) + 1
        if m > len(times):
            continue
        try:
            fit = fit_frequency(times[:m], q[:m], omega_guess=omega_ref)
            err, sig = fit.omega / omega_ref - 1, fit.omega_error / omega_ref
        except Exception as error:                       # a fit that does not converge: no answer from it
            err, sig = float("nan"), float("nan")
            row.setdefault("fit_failures", []).append(f"{p}: {str(error)[:80]}")
        fits.append({"periods": p, "relative_error": err, "fit_sigma": sig,
                     "wall_s": row["wall_s_per_period"] * p, "cpu_s": row["cpu_s_per_period"] * p})
    row["fits"] = fits
    full = fits[-1]
    row["relative_error"], row["fit_sigma"] = full["relative_error"], full["fit_sigma"]
    return row


def time_to(rows, target):
    """Least loop time over (dt, P) whose frequency is within ``target`` (and resolved to target/2)."""
    best = None
    for row in rows:
        for f in row.get("fits", []):
            if abs(f["relative_error"]) <= target and f["fit_sigma"] <= target / 2:
                if best is None or f["wall_s"] < best["wall_s"]:
                    best = {"wall_s": f["wall_s"], "cpu_s": f["cpu_s"], "dt_s": row["dt_s"], "periods": f["periods"],
                            "relative_error": f["relative_error"]}
    return best


def plot(summary, sizes, path, rows=()):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    styles = {"hertz": ("o-", "omm NdFeB Hertz + offset"), "soft1e-2": ("v-", "omm soft 1e-2 + offset"),
              "soft": ("s-", "omm soft 1e-3 + offset"), "rattle": ("^-", "omm RATTLE constraints"),
              "lammps_soft": ("kx--", "LAMMPS soft 1e-3 + offset")}
    fig, grid = plt.subplots(2, len(sizes), figsize=(4.4 * len(sizes), 7.6), squeeze=False)
    axes, lower = grid[0], grid[1]
    for ax, n in zip(lower, sizes):
        for route, (style, label) in styles.items():
            mine = sorted((r for r in rows if r["n"] == n and r["route"] == route and r.get("stable")),
                          key=lambda r: r["dt_s"])
            if mine:
                ax.loglog([r["wall_s_per_period"] for r in mine],
                          [max(abs(r["relative_error"]), 1e-7) for r in mine], style, label=label)
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("wall s per period (loop), each point one dt")
        ax.set_title(f"N = {n}: error of the 2-period fit vs cost", fontsize=9)
        ax.grid(True, which="both", lw=0.3)
    lower[0].set_ylabel("|omega / omega_modes - 1|")
    for ax in axes[1:]:
        ax.sharey(axes[0])
    for ax, n in zip(axes, sizes):
        for route, (style, label) in styles.items():
            xs, ys = [], []
            for target in TARGETS:
                hit = summary[str(n)].get(route, {}).get(f"{target:g}")
                if hit:
                    xs.append(target)
                    ys.append(hit["wall_s"])
            if xs:
                ax.loglog(xs, ys, style, label=label)
        ax.set_xlabel("relative frequency error reached")
        ax.set_title(f"N = {n}: time to the answer")
        ax.invert_xaxis()
        ax.grid(True, which="both", lw=0.3)
    np.atleast_1d(axes)[0].set_ylabel("wall time to the answer, s (loop)")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.suptitle("pinched ring (eps = 1 %), n = 2 frequency vs normal modes: least wall time over dt and periods",
                 fontsize=9)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def cli_run(n, dt, periods, workdir):
    """The literal command, ``omm-magnets run ring --n N`` with the soft contact + offset, timed from outside."""
    import subprocess

    k = units.hertz_stiffness(3e-3) * ROUTES["soft"]["stiffness"]
    out = Path(workdir) / f"cli_ring_{n}"
    period = 2 * math.pi / RingScene(n).omega_modes()
    stride = max(1, int(round(period / dt / SAMPLES_PER_PERIOD)))       # the same read-out as the API runs
    command = ["omm-magnets", "run", "ring", "--n", str(n), "--contact-stiffness", repr(float(k)), "--dt", repr(dt),
               "--amplitude", repr(AMPLITUDE), "--periods", repr(periods), "--report-interval", str(stride),
               "--no-pictures", "--no-progress",
               "--out", str(out), "--overwrite"]
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    wall = time.perf_counter() - start
    row = {"command": " ".join(command[:-3] + ["--out", "DIR"]), "returncode": done.returncode,
           "process_wall_s": wall, "stdout_tail": done.stdout[-600:], "stderr_tail": done.stderr[-300:]}
    summary_path = out / "summary.json"
    if summary_path.exists():
        data = json.loads(summary_path.read_text())
        res, theory = data.get("results", {}), data.get("theory", {})
        row.update(timing=data.get("timing"), Omega_N2=res.get("Omega_N2"),
                   Omega_N2_modes=theory.get("Omega_N2_modes"))
        if res.get("Omega_N2") and theory.get("Omega_N2_modes"):
            row["relative_error"] = res["Omega_N2"] / theory["Omega_N2_modes"] - 1
    return row


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[12, 20, 40])
    parser.add_argument("--periods", type=float, default=2.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--routes", nargs="+", default=list(ROUTES))
    parser.add_argument("--json", default="benchmarks/time_to_answer.json")
    parser.add_argument("--plot", default="docs/figures/time_to_answer.png")
    args = parser.parse_args(argv)
    load_start, clock_start = os.getloadavg(), time.time()
    rows, summary, checks = [], {}, []
    with tempfile.TemporaryDirectory() as workdir:
        for n in args.sizes:
            reference = RingScene(n, amplitude=AMPLITUDE)
            omega_ref = reference.omega_modes()
            summary[str(n)] = {"omega_modes_rad_s": omega_ref, "Omega_N2_modes": reference.theory()["Omega_N2_modes"],
                               "period_s": 2 * math.pi / omega_ref}
            if "lammps_soft" in args.routes:           # same model: initial energies of the soft scene
                scene = scene_for(n, ROUTES["soft"]["stiffness"])
                omm = OmmRun(scene, 1e-5)
                e_omm = omm.msys.energies(omm.context)["total"]
                e_lmp = LammpsRun(scene, 1e-5, workdir).pe0
                checks.append({"n": n, "initial_energy_J": {"omm": e_omm, "lammps": e_lmp},
                               "relative_difference": abs(e_omm - e_lmp) / abs(e_omm)})
                print(json.dumps(checks[-1]), flush=True)
            # alternate LAMMPS and omm soft at equal dt so load changes hit both alike
            order = [r for r in args.routes if r not in ("soft", "lammps_soft")]
            cases = []
            for route in order:
                spec = ROUTES[route]
                scene = scene_for(n, spec["stiffness"])
                dts = spec.get("dts") or [f * scene.contact_time for f in spec["dt_fractions"]]
                cases += [(route, dt) for dt in dts]
            soft_scene = scene_for(n, ROUTES["soft"]["stiffness"])
            for f in ROUTES["soft"]["dt_fractions"]:
                for route in ("soft", "lammps_soft"):
                    if route in args.routes:
                        cases.append((route, f * soft_scene.contact_time))
            for route, dt in cases:
                try:
                    row = run_case(route, n, dt, args.periods, args.repeats, workdir, omega_ref)
                except Exception as error:
                    row = {"route": route, "n": n, "dt_s": dt, "stable": False, "error": str(error)[:200]}
                rows.append(row)
                brief = {k: row.get(k) for k in ("route", "n", "dt_s", "stable", "wall_s_per_period",
                                                 "cpu_s_per_period", "relative_error", "fit_sigma")}
                print(json.dumps(brief), flush=True)
            for route in args.routes:
                mine = [r for r in rows if r["n"] == n and r["route"] == route]
                summary[str(n)][route] = {f"{t:g}": time_to(mine, t) for t in TARGETS}
                stable = [r for r in mine if r.get("stable")]
                if stable:
                    fastest = max(stable, key=lambda r: r["dt_s"])
                    summary[str(n)][route]["largest_stable_dt_s"] = fastest["dt_s"]
                    summary[str(n)][route]["wall_s_per_period_at_largest_dt"] = fastest["wall_s_per_period"]
                    summary[str(n)][route]["cpu_s_per_period_at_largest_dt"] = fastest["cpu_s_per_period"]
                print(n, route, json.dumps(summary[str(n)][route]), flush=True)
        cli = None
        if 40 in args.sizes and "soft" in args.routes and summary["40"]["soft"].get("0.01"):
            cli = cli_run(40, summary["40"]["soft"]["0.01"]["dt_s"], 1.0, workdir)
            print(json.dumps({k: v for k, v in cli.items() if "tail" not in k}), flush=True)
    import lammps
    result = {
        "cli_check": cli,
        "scene": {"radius_m": 3e-3, "remanence_T": 1.195, "density": 7500.0, "amplitude": AMPLITUDE,
                  "shape": "mode", "reference": "RingScene(n).omega_modes() (rigid-contact normal modes)"},
        "routes": {k: {kk: list(vv) if isinstance(vv, tuple) else vv for kk, vv in v.items()}
                   for k, v in ROUTES.items()},
        "method": {"periods": args.periods, "repeats": args.repeats, "samples_per_period": SAMPLES_PER_PERIOD,
                   "prefix_periods": list(PREFIXES), "targets": list(TARGETS),
                   "criterion": "|omega/omega_modes - 1| <= X and fit sigma <= X/2; cost = loop wall per period x P",
                   "clock": "wall (perf_counter) and process CPU time of the loop (steps + read-outs), best of "
                            "repeats"},
        "machine": {"cpus": os.cpu_count(), "load_average_start_end": [load_start[0], os.getloadavg()[0]],
                    "processor": pyplatform.processor(), "python": sys.version.split()[0],
                    "openmm": openmm.__version__, "lammps_version": lammps.lammps(
                        cmdargs=["-log", "none", "-screen", "none"]).version(),
                    "wall_time_of_script_s": time.time() - clock_start},
        "energy_checks": checks,
        "summary": summary,
        "rows": rows,
    }
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    if args.plot:
        plot(summary, args.sizes, args.plot, rows)
    print(f"wrote {args.json} and {args.plot} in {time.time() - clock_start:.0f} s")


if __name__ == "__main__":
    main()
