"""Multiple time stepping in the native integrator: all-pairs dipoles every K steps, Hertz contact every step.

    python benchmarks/mts_ring_benchmark.py [--sizes 400 1000] [--intervals 1 2 5 10 20] [--steps 2000]
        [--json benchmarks/mts_ring_benchmark.json]

The pinched NdFeB ring of ``benchmarks/lammps_ring_benchmark.py`` (real Hertz contact, dt = 2 us, planar) on the
Reference platform. K = 0 is the plain step; K >= 1 puts the dipole force group in ``slow_groups`` with
``slow_interval = K`` (impulse r-RESPA). Reported: steps per CPU second (process time, single thread), the largest
total-energy deviation over the run relative to |E| (sampled at cycle ends), and the centre positions after the
run against the plain step's (relative to the largest coordinate): the price of the slower dipole updates.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from lammps_ring_benchmark import DENSITY, DT, RADIUS, REMANENCE, pinched_ring  # noqa: E402
from omm_magnets.engine import EngineOptions, SphereAssembly, build_system, create_simulation  # noqa: E402
from omm_magnets.terms import Dipoles, HertzContact, PlanarMotion  # noqa: E402


def run(n, interval, steps, samples=10):
    x, m = pinched_ring(n)
    msys = build_system(SphereAssembly.from_natural(x, m, RADIUS, REMANENCE, DENSITY),
                        [Dipoles(), HertzContact(), PlanarMotion()],
                        EngineOptions("Reference", dipole_engine="native", integrator="native"))
    slow = (msys.force_groups["dipole"],) if interval else ()
    context = create_simulation(msys, DT, slow_groups=slow, slow_interval=max(interval, 1)).context
    integrator = context.getIntegrator()
    e0 = msys.energies(context)["total"]
    chunk = max(1, steps // samples // max(interval, 1)) * max(interval, 1)
    drift, cpu = 0.0, 0.0
    for _ in range(samples):
        start = time.process_time()
        integrator.step(chunk)
        cpu += time.process_time() - start
        drift = max(drift, abs(msys.energies(context)["total"] - e0))
    centres = context.getState(getPositions=True).getPositions(asNumpy=True)._value[:n]
    return {"n": n, "interval": interval, "steps": chunk * samples, "steps_per_cpu_s": chunk * samples / cpu,
            "relative_energy_deviation": drift / abs(e0)}, centres


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[400, 1000])
    parser.add_argument("--intervals", type=int, nargs="+", default=[1, 2, 5, 10, 20])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--json", default="benchmarks/mts_ring_benchmark.json")
    args = parser.parse_args(argv)
    rows = []
    for n in args.sizes:
        steps = max(200, args.steps * 400 // n)
        plain, reference = run(n, 0, steps)
        plain["speedup"] = 1.0
        rows.append(plain)
        print(json.dumps(plain), flush=True)
        for interval in args.intervals:
            row, centres = run(n, interval, steps)
            row["speedup"] = row["steps_per_cpu_s"] / plain["steps_per_cpu_s"]
            row["centre_difference_vs_plain"] = float(np.max(np.abs(centres - reference)) / np.max(np.abs(reference)))
            rows.append(row)
            print(json.dumps(row), flush=True)
    Path(args.json).write_text(json.dumps({"dt_s": DT, "rows": rows}, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
