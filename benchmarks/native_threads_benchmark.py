"""Thread scaling of the native kernels, the platform choice, the per-step cost at small N, and LAMMPS beside them.

    python benchmarks/native_threads_benchmark.py [--sizes 100 400 1000 4000] [--threads 1 2]
        [--lammps-sizes 20 400] [--mpi 2] [--seconds 1.0] [--json benchmarks/native_threads_benchmark.json]

(``--threads`` defaults to 1, 2, 4, ... up to the cores this process may use.) The scene is the pinched NdFeB ring
of ``benchmarks/lammps_ring_benchmark.py`` (a = 3 mm, B = 1.195 T, planar, Hertz contact, dt = 2 us, no damping),
native forces and native integrator. Every section times its codes alternately, in rounds, in this one process
(best of the rounds), so that a load from other jobs hits them alike: the ratios are the numbers to read, and the
load average (``os.getloadavg``, as ``uptime`` prints it) is recorded before and after each size, with the cores
that other processes kept busy meanwhile (``/proc/stat`` busy time less this process's own CPU time: the load
average counts this benchmark's own threads too). Thread scaling means something only where the machine has the
cores to spare: where other processes kept more than 0.5 core busy the output says "measured under load".

* ``scaling``: steps/s on the Reference platform with each thread count (wall clock), parallel efficiency
  ``rate(T) / (T rate(1))``, the median over the rounds of the paired ratio rate(T) / rate(1); the CPU platform
  with the most threads, the other candidate of ``--platform auto``; and two one-thread processes at once (the
  machine's own two-core ceiling for the kernel).
* ``small_n``: what a step costs at N = 20 on one thread (process CPU time): the integrator alone, + dipoles,
  + contact, both; the difference is each part's cost, the remainder the step's fixed cost.
* ``lammps``: at each ``--lammps-sizes`` N, omm-magnets with 1 thread against LAMMPS serial (in this process, as
  ``lammps_ring_benchmark.py``), and with ``--mpi`` threads against ``mpirun -np <mpi> lmp`` (mpich beside this
  Python; LAMMPS's own loop time, run in between the rounds of the others).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from lammps_ring_benchmark import LammpsRing, OmmRing, lammps_mpi_rate, steps_per_second  # noqa: E402
from native_integrator_benchmark import Stepper, best_rates, ring  # noqa: E402
from lammps_ring_benchmark import DT  # noqa: E402
from omm_magnets.native.platforms import available_cores  # noqa: E402

IDLE_LOAD = 0.5      # cores kept busy by other processes above which a measurement is "under load"


def load():
    """The 1-, 5- and 15-minute load averages (``uptime``'s)."""
    return [round(x, 2) for x in os.getloadavg()]


class OtherJobs:
    """Cores kept busy by other processes between two calls: the machine's busy time (``/proc/stat``) less this
    process's CPU time (all its threads), over the wall time. None where ``/proc/stat`` cannot be read."""

    def __init__(self):
        self.start = self._sample()

    @staticmethod
    def _sample():
        try:
            fields = [int(x) for x in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
        except (OSError, ValueError):
            return None
        busy = sum(fields) - fields[3] - (fields[4] if len(fields) > 4 else 0)     # all but idle and iowait
        own = os.times()
        return time.perf_counter(), busy / os.sysconf("SC_CLK_TCK"), own.user + own.system

    def cores(self):
        end = self._sample()
        if self.start is None or end is None:
            return None
        wall = end[0] - self.start[0]
        return round(max(0.0, (end[1] - self.start[1]) - (end[2] - self.start[2])) / max(wall, 1e-9), 2)


def alternate(codes, seconds, rounds, repeats=1, per_round=None):
    """Best wall-clock steps/s of each code, the codes run in turn ``rounds`` times (each round's rates appended
    to ``per_round[name]`` when given)."""
    rates = {name: 0.0 for name in codes}
    for _ in range(rounds):
        for name, code in codes.items():
            wall, _ = steps_per_second(code, seconds / rounds, repeats)
            rates[name] = max(rates[name], wall)
            if per_round is not None:
                per_round.setdefault(name, []).append(wall)
    return rates


def median_paired(per_round, name, reference):
    """Median over the rounds of code ``name``'s rate over code ``reference``'s in the same round (the machine's
    drift between rounds cancels)."""
    return float(np.median(np.array(per_round[name]) / np.array(per_round[reference])))


def two_processes_rate(n, seconds):
    """Steps/s of two independent one-thread rings of N stepping at once, each in its own process, summed: what
    this machine's two cores give this very kernel with no sharing at all, the ceiling of a two-thread run. (On
    a virtual machine the two cores need not give twice one core: that is measured here, not assumed.)"""
    code = ("import sys, json; sys.path.insert(0, %r); from lammps_ring_benchmark import OmmRing, steps_per_second; "
            "ring = OmmRing(%d, 'Reference', 1); steps_per_second(ring, 0.2, 1); "
            "print(json.dumps(steps_per_second(ring, %r, 3)[0]))") % (str(Path(__file__).resolve().parent), n,
                                                                       seconds / 3)
    workers = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True) for _ in range(2)]
    return sum(float(w.communicate()[0].strip().splitlines()[-1]) for w in workers)


def scaling(sizes, thread_counts, seconds, rounds):
    """Thread counts alternated in rounds: best rate, and the median over the rounds of each count's rate over the
    one-thread rate of the same round (paired, so that a drift of the machine's speed between rounds cancels);
    then two one-thread processes at once, the machine's own two-core ceiling for this kernel."""
    rows = []
    for n in sizes:
        before, others = load(), OtherJobs()
        codes = {f"reference_{t}": OmmRing(n, "Reference", t) for t in thread_counts}
        codes[f"cpu_{max(thread_counts)}"] = OmmRing(n, "CPU", max(thread_counts))
        per_round = {}
        rates = alternate(codes, seconds, rounds, per_round=per_round)
        first = f"reference_{thread_counts[0]}"
        one = rates[first] / thread_counts[0]
        paired = {t: median_paired(per_round, f"reference_{t}", first) for t in thread_counts}
        row = {"n": n, "load_before": before, "load_after": load(), "other_jobs_cores": others.cores(),
               "steps_per_s": rates, "steps_per_s_rounds": per_round,
               "speedup": {t: rates[f"reference_{t}"] / rates[first] for t in thread_counts},
               "speedup_median_paired": paired,
               "parallel_efficiency": {t: rates[f"reference_{t}"] / (t * one) for t in thread_counts},
               "cpu_over_reference_same_threads": rates[f"cpu_{max(thread_counts)}"]
               / rates[f"reference_{max(thread_counts)}"]}
        if 2 in thread_counts:
            pair = two_processes_rate(n, seconds)
            row["two_processes_steps_per_s"] = pair
            row["two_processes_over_one_thread"] = pair / float(np.median(per_round[first]))
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def small_n(n, seconds):
    before, others = load(), OtherJobs()
    steppers = {"integrator only": Stepper(ring(n, dipoles=False, contact=False), DT),
                "+ dipoles": Stepper(ring(n, contact=False), DT),
                "+ contact": Stepper(ring(n, dipoles=False), DT),
                "full step": Stepper(ring(n), DT)}
    us = {name: 1e6 / rate for name, rate in best_rates(steppers, seconds, rounds=4).items()}
    pairs = n * (n - 1) / 2
    row = {"n": n, "load_before": before, "load_after": load(), "other_jobs_cores": others.cores(),
           "step_us_cpu_time": us,
           "dipole_us": us["+ dipoles"] - us["integrator only"], "contact_us": us["+ contact"] - us["integrator only"],
           "ns_per_dipole_pair": 1e3 * (us["+ dipoles"] - us["integrator only"]) / pairs}
    print(json.dumps(row), flush=True)
    return row


def lammps(sizes, mpi, seconds, rounds, workdir):
    rows = []
    for n in sizes:
        before, others = load(), OtherJobs()
        serial = LammpsRing(n, workdir)
        codes = {"omm_1_thread": OmmRing(n, "Reference", 1), f"omm_{mpi}_threads": OmmRing(n, "Reference", mpi),
                 "lammps_serial": serial}
        steps = max(20, int(seconds / rounds * steps_per_second(serial, 0.2, 1)[0]))
        per_round = {}
        for _ in range(rounds):
            alternate(codes, seconds, 1, per_round=per_round)
            for processes in (1, mpi):     # separate processes: their loop times, started between the others
                rate = lammps_mpi_rate(serial, steps * processes, processes, workdir)
                per_round.setdefault(f"lammps_mpirun_np{processes}", []).append(rate or 0.0)
        rates = {name: max(values) for name, values in per_round.items()}
        row = {"n": n, "load_before": before, "load_after": load(), "other_jobs_cores": others.cores(),
               "steps_per_s": rates, "omm_1_thread_over_lammps_serial": rates["omm_1_thread"] / rates["lammps_serial"],
               "omm_1_thread_over_lammps_serial_median_paired": median_paired(per_round, "omm_1_thread",
                                                                              "lammps_serial"),
               f"omm_{mpi}_threads_over_lammps_np{mpi}": (rates[f"omm_{mpi}_threads"] / rates[f"lammps_mpirun_np{mpi}"]
                                                        if rates[f"lammps_mpirun_np{mpi}"] else None)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def main(argv=None):
    cores = available_cores()
    default_threads = sorted({1, *[t for t in (2, 4, 8, 16, 32, 64) if t <= cores], cores})
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 400, 1000, 4000])
    parser.add_argument("--threads", type=int, nargs="+", default=default_threads)
    parser.add_argument("--lammps-sizes", type=int, nargs="*", default=[20, 400])
    parser.add_argument("--mpi", type=int, default=2, help="LAMMPS processes / omm-magnets threads of the parallel pair")
    parser.add_argument("--small-n", type=int, default=20)
    parser.add_argument("--seconds", type=float, default=1.0, help="seconds of stepping per code per size")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", default="benchmarks/native_threads_benchmark.json")
    args = parser.parse_args(argv)
    start, started = load(), time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    result = {"machine": {"cores": cores, "cpu_count": os.cpu_count(), "started": started, "load_start": start},
              "small_n": small_n(args.small_n, args.seconds),
              "scaling": scaling(args.sizes, sorted(set(args.threads)), args.seconds, args.rounds)}
    with tempfile.TemporaryDirectory() as workdir:
        result["lammps"] = lammps(args.lammps_sizes, args.mpi, args.seconds, args.rounds, workdir)
    result["machine"]["load_end"] = load()
    worst = max((r["other_jobs_cores"] or 0.0) for r in result["scaling"] + result["lammps"])
    result["machine"]["most_other_jobs_cores"] = worst
    result["machine"]["measured_under_load"] = worst > IDLE_LOAD
    if worst > IDLE_LOAD:
        print(f"measured under load: other processes kept up to {worst:.2f} cores busy (> {IDLE_LOAD}), load average "
              f"{result['machine']['load_start']} at the start: thread scaling and the parallel comparisons are not "
              f"idle-machine numbers", flush=True)
    Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
