r"""omm-magnets (native forces + native rigid-dipole integrator) against LAMMPS, side by side, on the same ring.

    python -m pip install lammps mpich          # or: python -m pip install -e ".[bench]"
    python benchmarks/lammps_ring_benchmark.py [--sizes 20 40 100 400 1000] [--seconds 1.5]
        [--json benchmarks/lammps_ring_benchmark.json] [--plot docs/figures/lammps_ratio.png]

The scene (both codes, SI): a ring of N touching NdFeB spheres, a = 3 mm, B = 1.195 T, density 7500 kg/m^3,
pinched by 2 % (centres on r = R(1 + 0.02 cos 2 theta), equal arcs, closest neighbours just touching, dipoles along
the tangent), in the plane; all-pairs point dipoles; Hertz contact F = k delta^{3/2} between spheres with
k = units.hertz_stiffness(a) (E = 160 GPa, nu = 0.24); dt = 2e-6 s; no damping.

* LAMMPS (PyPI wheel, serial, ``units si``, ``dimension 2``): ``atom_style hybrid sphere dipole``, masses set
  explicitly (``fix nve/sphere`` uses I = 0.4 m a^2); ``pair_style hybrid/overlay lj/cut/dipole/cut`` (LJ epsilon 0,
  Coulomb cutoff beyond the ring, so all pairs) plus ``table`` (U = 0.4 k delta^{5/2} tabulated, linear, 20000
  points on [0.8 d0, d0]); ``dielectric qqr2e/(mu0/4pi)`` turns its electric dipole prefactor into mu0/4pi so that
  the dipole is the magnetic moment in A m^2; ``neighbor nsq``; ``fix nve/sphere update dipole``; ``fix enforce2d``.
* omm-magnets: ``build_system(assembly, [Dipoles(), HertzContact(), PlanarMotion()])`` with native kernels (all-pairs
  dipoles and cell-list Hertz contact) and the native integrator (one C++ call per step), on the Reference and on
  the CPU platform; ``auto`` is the platform ``fastest_platform(N)`` picks.

Honesty check before timing: both codes run the same 500 steps from the same state (at N <= 100) and must agree on
the trajectory (max centre difference against the largest displacement) and on the total energy; the differences
left are LAMMPS's dipole update (first order, renormalised, against the exact rotation) and the tabulated contact.

Timing: each code runs alone in this process, the three alternately (3 rounds), best of the runs of about
``--seconds``/3 of steps each (the loop only: LAMMPS ``run K pre no post no``, OpenMM ``integrator.step(K)``), so a
loaded machine affects all alike; ratios are the meaningful numbers. Wall-clock rates for all three, and CPU-time
rates for the two single-threaded ones (LAMMPS serial, Reference), which other jobs on the machine disturb far
less. Pairs/s counts N(N-1)/2 dipole pairs per step.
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
    """The mpich wheel puts libmpi in the environment's lib folder, which the loader does not search: re-exec.

    The environment is the venv (``sys.prefix``), not the base interpreter's LIBDIR, where a venv's wheel never is;
    the base interpreter's folder is kept as a fallback for an installation outside a venv."""
    candidates = [os.path.join(sys.prefix, "lib"), sysconfig.get_config_var("LIBDIR") or ""]
    libdir = next((d for d in candidates if d and os.path.exists(os.path.join(d, "libmpi.so.12"))), None)
    paths = [p for p in os.environ.get("LD_LIBRARY_PATH", "").split(":") if p]
    if libdir is not None and libdir not in paths:
        env = dict(os.environ, LD_LIBRARY_PATH=":".join([libdir] + paths))
        # sys.orig_argv keeps `-c <code>` (sys.argv holds only "-c" then): importers run as `python -c` re-exec too
        argv = getattr(sys, "orig_argv", None) or [sys.executable] + sys.argv
        os.execve(sys.executable, [sys.executable] + list(argv[1:]), env)


_ensure_mpi_library_path()

import numpy as np  # noqa: E402
import openmm  # noqa: E402

from omm_magnets import units  # noqa: E402
from omm_magnets.engine import EngineOptions, SphereAssembly, build_system, create_simulation  # noqa: E402
from omm_magnets.native import fastest_platform  # noqa: E402
from omm_magnets.terms import Dipoles, HertzContact, PlanarMotion  # noqa: E402

RADIUS, REMANENCE, DENSITY, DT, PINCH = 3e-3, 1.195, 7500.0, 2e-6, 0.02
ROUNDS = 3          # alternations of the three codes per size
# Tabulated Hertz pair: TABLE_POINTS points on [TABLE_INNER d0, d0] (an overlap of 2.5 % of d0 = 150 um carries
# 8e3 N, far beyond any contact here; the loaded overlap is ~1 um, spanned by ~100 table intervals).
TABLE_INNER, TABLE_POINTS = 0.975, 100000


def pinched_ring(n, eps=PINCH):
    """Centres (natural units, radius 1) on r = R (1 + eps cos 2 theta), equally spaced in arc length, scaled so the
    closest neighbours just touch; dipoles along the local tangent, head to tail."""
    theta = np.linspace(0, 2 * np.pi, 20000 * n, endpoint=False)
    shape = 1 + eps * np.cos(2 * theta)
    curve = np.column_stack([shape * np.cos(theta), shape * np.sin(theta)])
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(curve, axis=0, append=curve[:1]), axis=1))])
    xy = curve[np.minimum(np.searchsorted(arc, np.arange(n) * arc[-1] / n), len(curve) - 1)]
    xy *= 2.0 * (1 + 1e-9) / np.linalg.norm(np.roll(xy, -1, axis=0) - xy, axis=1).min()
    tangent = np.roll(xy, -1, axis=0) - np.roll(xy, 1, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    return np.column_stack([xy, np.zeros(n)]), np.column_stack([tangent, np.zeros(n)])


# ---- omm-magnets ---------------------------------------------------------------------------------------------

class OmmRing:
    def __init__(self, n, platform, threads=None):
        centres, directions = pinched_ring(n)
        self.assembly = SphereAssembly.from_natural(centres, directions, RADIUS, REMANENCE, DENSITY)
        self.msys = build_system(self.assembly, [Dipoles(), HertzContact(), PlanarMotion()],
                                 EngineOptions(platform, dipole_engine="native", threads=threads, integrator="native"))
        self.context = create_simulation(self.msys, DT).context
        self.integrator = self.context.getIntegrator()
        self.n = n

    def step(self, k):
        self.integrator.step(k)

    def centres(self):
        """Centres, m."""
        return self.msys.read_state(self.context).positions

    def energy(self):
        """Total energy, J."""
        return self.msys.energies(self.context)["total"]


# ---- LAMMPS --------------------------------------------------------------------------------------------------

def write_hertz_table(path, label, stiffness, contact_distance, comment, inner=None, points=None):
    """A LAMMPS pair table ``label`` of the Hertz law ``F = k delta^1.5`` on ``[inner d0, d0]`` (SI)."""
    inner = TABLE_INNER if inner is None else inner
    points = TABLE_POINTS if points is None else points
    r = np.linspace(inner * contact_distance, contact_distance, points)
    delta = contact_distance - r
    with open(path, "w") as out:
        out.write(f"# {comment} U = 0.4 k delta^2.5, F = k delta^1.5 (SI)\n\n{label}\n")
        out.write(f"N {len(r)} R {float(r[0])!r} {float(r[-1])!r}\n\n")
        for i, (ri, di) in enumerate(zip(r.tolist(), delta.tolist()), 1):
            out.write(f"{i} {ri!r} {0.4 * stiffness * di ** 2.5!r} {stiffness * di ** 1.5!r}\n")


def write_ring_data(path, x, moments, radius, density, extent):
    """A LAMMPS data file of the planar ring: centres ``x`` (m), dipole moments (A m^2), hybrid sphere dipole."""
    n = len(x)
    with open(path, "w") as out:
        out.write(f"ring of {n} magnets\n\n{n} atoms\n1 atom types\n\n"
                  f"{-extent!r} {extent!r} xlo xhi\n{-extent!r} {extent!r} ylo yhi\n"
                  f"{-radius!r} {radius!r} zlo zhi\n\nAtoms # hybrid sphere dipole\n\n")
        for i in range(n):
            mx, my, mz = moments[i].tolist()
            # id type x y z diameter density q mux muy muz (density is overridden by "set mass" below)
            out.write(f"{i + 1} 1 {float(x[i, 0])!r} {float(x[i, 1])!r} 0.0 {2 * radius!r} {density!r} 0.0 "
                      f"{mx!r} {my!r} {mz!r}\n")


def ring_commands(data, table, label, contact_distance, mass, radius, extent, dt, extra=(), points=None):
    """The LAMMPS input of the planar ring: dipoles (every pair), the tabulated Hertz contact, nve/sphere, 2D."""
    qqr2e = 8.9876e9                       # LAMMPS's Coulomb constant in "units si" (update.cpp)
    cutoff = 2 * extent * 1.5              # beyond the ring: every pair
    points = TABLE_POINTS if points is None else points
    return ["units si", "dimension 2", "boundary f f p", "atom_style hybrid sphere dipole",
            "atom_modify map array sort 0 0.0", f"read_data {data}", f"set atom * mass {mass!r}",
            f"pair_style hybrid/overlay lj/cut/dipole/cut 1e-3 {cutoff!r} table linear {points}",
            "pair_coeff * * lj/cut/dipole/cut 0.0 1e-3", f"pair_coeff * * table {table} {label} {contact_distance!r}",
            f"dielectric {qqr2e / (units.MU0 / (4 * math.pi))!r}", f"neighbor {0.1 * radius!r} nsq",
            "neigh_modify every 1 delay 0 check yes", "fix integrate all nve/sphere update dipole",
            "fix plane all enforce2d", *extra, f"timestep {dt!r}", "thermo_style custom step pe", "thermo 0",
            "run 0"]


class LammpsRing:
    def __init__(self, n, workdir):
        from lammps import lammps

        self.n = n
        centres, directions = pinched_ring(n)
        sphere = units.SphereUnits(RADIUS, REMANENCE, DENSITY)
        self.mass, self.moment = sphere.mass, sphere.dipole_moment
        k = units.hertz_stiffness(RADIUS)
        d0 = 2 * RADIUS
        x = centres * RADIUS
        self.start = x
        extent = float(np.abs(x).max() + 10 * RADIUS)
        table = Path(workdir) / "hertz.table"
        write_hertz_table(table, "HERTZ", k, d0, "Hertz contact")
        data = Path(workdir) / "ring.data"
        write_ring_data(data, x, self.moment * directions, RADIUS, DENSITY, extent)
        self.lmp = lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
        #: the input up to the first run: what an ``lmp`` executable under ``mpirun`` is given (:func:`lammps_mpi_rate`)
        self.setup = ring_commands(data, table, "HERTZ", d0, self.mass, RADIUS, extent, DT)
        for line in self.setup:
            self.lmp.command(line)
        self.qqr2e = self.lmp.extract_global("qqr2e")

    def step(self, k):
        self.lmp.command(f"run {int(k)} pre no post no")

    def _atoms(self, name):
        values = np.array(self.lmp.numpy.extract_atom(name))
        ids = np.array(self.lmp.numpy.extract_atom("id"))
        return values[np.argsort(ids)]

    def centres(self):
        return self._atoms("x")[:, :3]

    def energy(self):
        self.lmp.command("run 0 post no")
        pe = self.lmp.get_thermo("pe")
        v, w = self._atoms("v")[:, :3], self._atoms("omega")[:, :3]
        return pe + 0.5 * self.mass * np.sum(v ** 2) + 0.5 * 0.4 * self.mass * RADIUS ** 2 * np.sum(w ** 2)


def lammps_mpi_rate(ring, steps, processes, workdir):
    """Steps/s of the LAMMPS loop (its own "Loop time", wall) for ``ring``'s input run by the ``lmp`` executable under
    ``mpirun -np processes`` (mpich's, beside this Python), or None where either is missing or the run fails."""
    import re
    import shutil
    import subprocess

    bindir = Path(sys.executable).resolve().parent
    mpirun = shutil.which("mpirun", path=str(bindir)) or shutil.which("mpirun")
    lmp = shutil.which("lmp", path=str(bindir)) or shutil.which("lmp")
    if not (mpirun and lmp):
        return None
    script = Path(workdir) / f"ring_{ring.n}.in"
    script.write_text("\n".join(ring.setup + [f"run {int(steps)} pre no post no"]) + "\n")
    log = Path(workdir) / f"ring_{ring.n}_np{processes}.log"
    try:
        subprocess.run([mpirun, "-np", str(processes), lmp, "-in", str(script), "-log", str(log), "-screen", "none",
                        "-nocite"], check=True, capture_output=True, timeout=600,
                       env=dict(os.environ, OMP_NUM_THREADS="1"))
    except (subprocess.SubprocessError, OSError):
        return None
    loops = re.findall(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps", log.read_text())
    if not loops or int(loops[-1][1]) != processes:
        return None
    seconds, _, done = loops[-1]
    return int(done) / float(seconds)


# ---- measurement ---------------------------------------------------------------------------------------------

def steps_per_second(code, seconds, repeats):
    """Best rates over ``repeats`` runs of about ``seconds`` each (a probe run sizes them): (wall clock, CPU time).

    The CPU-time rate (process time of this process) is the robust one for the single-threaded codes (LAMMPS
    serial, the Reference platform) on a machine that other jobs load: it leaves out the time slices they take.
    It is meaningless for the multithreaded CPU platform (it sums the threads), where only the wall rate counts.
    """
    probe = 5
    start = time.perf_counter()
    code.step(probe)
    elapsed = time.perf_counter() - start
    steps = max(probe, int(seconds * probe / max(elapsed, 1e-9)))
    wall = cpu = 0.0
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        code.step(steps)
        wall = max(wall, steps / (time.perf_counter() - start))
        cpu = max(cpu, steps / max(time.process_time() - start_cpu, 1e-9))
    return wall, cpu


def verify(n, workdir, steps=500):
    """Same 500 steps in both codes: trajectory and energy differences (see the module docstring)."""
    omm, lmp = OmmRing(n, "Reference"), LammpsRing(n, workdir)
    x0 = omm.centres()
    e_omm0, e_lmp0 = omm.energy(), lmp.energy()
    omm.step(steps)
    lmp.step(steps)
    x_omm, x_lmp = omm.centres(), lmp.centres()
    e_omm, e_lmp = omm.energy(), lmp.energy()
    displacement = np.max(np.linalg.norm(x_omm - x0, axis=1))
    difference = float(np.max(np.linalg.norm(x_omm - x_lmp, axis=1)))
    # What may differ: LAMMPS's tabulated contact (linear in r^2 on a 100000-point table: ~1e-6 relative force
    # error at the ~1 um loaded overlap) and its renormalised first-order dipole update (error ~ (omega dt)^3 per
    # step). Measured at N = 20 and 100: 1e-4 of the displacement and 1e-9 of the energy; a wrong prefactor,
    # inertia or contact constant shows up at the percent level, so 1e-2 and 1e-7 separate the two cleanly.
    if not (difference < 1e-2 * displacement and abs(e_omm - e_lmp) < 1e-7 * abs(e_omm)):
        raise SystemExit(f"N = {n}: the two codes disagree (centres {difference:.3g} m of {displacement:.3g} m "
                         f"moved, energies {e_omm!r} / {e_lmp!r} J): the comparison would not be of the same model")
    return {
        "n": n, "steps": steps,
        "initial_energy_J": {"omm": e_omm0, "lammps": e_lmp0},
        "final_energy_J": {"omm": e_omm, "lammps": e_lmp},
        "initial_energy_relative_difference": abs(e_omm0 - e_lmp0) / abs(e_omm0),
        "final_energy_relative_difference": abs(e_omm - e_lmp) / abs(e_omm),
        "max_displacement_m": displacement,
        "max_centre_difference_m": difference,
        "centre_difference_over_displacement": difference / displacement,
    }


def measure(n, workdir, seconds, repeats):
    pairs = n * (n - 1) / 2
    codes = {"lammps": lambda: LammpsRing(n, workdir), "omm_reference": lambda: OmmRing(n, "Reference"),
             "omm_cpu": lambda: OmmRing(n, "CPU")}
    built = {name: make() for name, make in codes.items()}
    rates = {name: 0.0 for name in codes}
    cpu_rates = {name: 0.0 for name in codes}
    for _ in range(ROUNDS):                              # alternate the codes: contention hits all alike
        for name, code in built.items():
            wall, cpu = steps_per_second(code, seconds / ROUNDS, repeats)
            rates[name] = max(rates[name], wall)
            cpu_rates[name] = max(cpu_rates[name], cpu)
    auto = "omm_reference" if fastest_platform(n) == "Reference" else "omm_cpu"
    row = {"n": n, "pairs_per_step": pairs, "auto_platform": fastest_platform(n)}
    for name, rate in rates.items():
        row[f"{name}_steps_per_s"] = rate
        row[f"{name}_pairs_per_s"] = rate * pairs
    row["omm_auto_steps_per_s"] = rates[auto]
    row["ratio_auto"] = rates[auto] / rates["lammps"]
    row["ratio_best"] = max(rates["omm_reference"], rates["omm_cpu"]) / rates["lammps"]
    row["measured_crossover_platform"] = "Reference" if rates["omm_reference"] >= rates["omm_cpu"] else "CPU"
    # single-threaded codes by CPU time (robust to other jobs on the machine)
    row["cpu_time_lammps_steps_per_s"] = cpu_rates["lammps"]
    row["cpu_time_omm_reference_steps_per_s"] = cpu_rates["omm_reference"]
    row["cpu_time_ratio_reference"] = cpu_rates["omm_reference"] / cpu_rates["lammps"]
    return row


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["n"] for r in rows]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    left.loglog(n, [r["lammps_steps_per_s"] for r in rows], "ks-", label="LAMMPS (serial)")
    left.loglog(n, [r["omm_reference_steps_per_s"] for r in rows], "o-", label="omm-magnets native, Reference")
    left.loglog(n, [r["omm_cpu_steps_per_s"] for r in rows], "^-", label="omm-magnets native, CPU")
    left.set_xlabel("N spheres")
    left.set_ylabel("steps / s")
    left.legend()
    left.set_title("pinched NdFeB ring, dt = 2 us, all-pairs dipoles")
    right.semilogx(n, [r["ratio_auto"] for r in rows], "o-", label="auto platform / LAMMPS")
    right.semilogx(n, [r["ratio_best"] for r in rows], "x--", label="best platform / LAMMPS")
    right.semilogx(n, [r["cpu_time_ratio_reference"] for r in rows], "s:", label="Reference / LAMMPS, CPU time")
    right.axhline(1.0, color="k", lw=0.8)
    right.axhline(2.0, color="k", lw=0.8, ls=":")
    right.set_xlabel("N spheres")
    right.set_ylabel("steps/s ratio omm-magnets / LAMMPS")
    right.set_ylim(bottom=0)
    right.legend()
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[20, 40, 100, 400, 1000])
    parser.add_argument("--seconds", type=float, default=1.5, help="seconds of stepping per timed run")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--verify-sizes", type=int, nargs="*", default=[20, 100])
    parser.add_argument("--json", default="benchmarks/lammps_ring_benchmark.json")
    parser.add_argument("--plot", default="docs/figures/lammps_ratio.png")
    args = parser.parse_args(argv)
    load_start = os.getloadavg()
    with tempfile.TemporaryDirectory() as workdir:
        checks = []
        for n in args.verify_sizes:
            checks.append(verify(n, workdir))
            print(json.dumps(checks[-1]), flush=True)
        rows = []
        for n in args.sizes:
            rows.append(measure(n, workdir, args.seconds, args.repeats))
            r = rows[-1]
            print(f"N={n:5d}  LAMMPS {r['lammps_steps_per_s']:9.3g}  omm Reference {r['omm_reference_steps_per_s']:9.3g}"
                  f"  CPU {r['omm_cpu_steps_per_s']:9.3g}  auto/LAMMPS {r['ratio_auto']:.2f}"
                  f"  (CPU time: Reference/LAMMPS {r['cpu_time_ratio_reference']:.2f})"
                  f"  pairs/s omm {r['omm_auto_steps_per_s'] * r['pairs_per_step']:.3g}"
                  f" LAMMPS {r['lammps_pairs_per_s']:.3g}", flush=True)
    import lammps
    result = {
        "scene": {"radius_m": RADIUS, "remanence_T": REMANENCE, "density": DENSITY, "dt_s": DT, "pinch": PINCH,
                  "contact_stiffness_N_per_m1.5": units.hertz_stiffness(RADIUS)},
        "machine": {"cpus": os.cpu_count(), "load_average_start_end": [load_start[0], os.getloadavg()[0]], "processor": pyplatform.processor(), "python": sys.version.split()[0],
                    "openmm": openmm.__version__, "lammps": lammps.__version__ if hasattr(lammps, "__version__")
                    else None},
        "timing": {"seconds_per_run": args.seconds, "repeats": args.repeats, "clock": "wall, best of runs"},
        "verification": checks,
        "rows": rows,
    }
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    if args.plot:
        plot(rows, args.plot)
    print(f"wrote {args.json} and {args.plot}")


if __name__ == "__main__":
    main()
