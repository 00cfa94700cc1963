"""Where a step's time goes with the native rigid-dipole integrator, and what it buys over the CustomIntegrator.

    python benchmarks/native_integrator_benchmark.py [--sizes 20 40 100 200 400] [--seconds 1]
        [--json benchmarks/native_integrator_benchmark.json]

Three measurements, every code timed alternately in the same run (best of runs) so that the ratios hold on a
loaded machine; single-threaded runs (Reference) by process CPU time, the platform comparison by wall clock:

* ``breakdown``: the pinched NdFeB ring of ``benchmarks/lammps_ring_benchmark.py`` (planar, dt = 2 us) on the
  Reference platform with the native integrator and (a) no forces, (b) dipoles only, (c) contact only, (d) both;
  the per-step cost of each part is the difference in microseconds.
* ``platforms``: the full ring on Reference and on CPU (``Threads`` default): the crossover ``fastest_platform``
  encodes.
* ``integrators``: the same system stepped by the package's ``CustomIntegrator`` and by the native one
  (Reference), and a 3D dissipative scene: 120 spheres in a line lying on a table, gravity, table friction 0.3,
  restitution 0.5 (the cylinder issue's load), custom BAOAB path against the native dissipation.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from lammps_ring_benchmark import RADIUS, REMANENCE, DENSITY, DT, pinched_ring  # noqa: E402
from omm_magnets import units  # noqa: E402
from omm_magnets.engine import EngineOptions, SphereAssembly, build_system, create_simulation  # noqa: E402
from omm_magnets.terms import (ContactDamping, Dipoles, Gravity, HertzContact, PlanarMotion, Table,  # noqa: E402
                               TableFriction)


class Stepper:
    """The Context of ``build_system(assembly, terms)`` on ``platform``, native kernels, the native step or the
    CustomIntegrator (``native``), state loaded."""

    def __init__(self, scene, dt, platform="Reference", native=True):
        assembly, terms = scene
        options = EngineOptions(platform, dipole_engine="native", integrator="native" if native else "custom")
        self.context = create_simulation(build_system(assembly, terms, options), dt).context
        self.integrator = self.context.getIntegrator()

    def rate(self, seconds, clock):
        start = clock()
        self.integrator.step(3)
        steps = max(3, int(seconds * 3 / max(clock() - start, 1e-9)))
        start = clock()
        self.integrator.step(steps)
        return steps / max(clock() - start, 1e-9)


def best_rates(steppers, seconds, rounds=3, clock=time.process_time):
    """Best rate of each stepper, alternating. ``time.process_time`` (default) for the single-threaded Reference
    platform: other jobs' time slices on a loaded machine are left out; ``time.perf_counter`` (wall) for anything
    multithreaded (the CPU platform), where process time would sum the threads."""
    rates = {name: 0.0 for name in steppers}
    for _ in range(rounds):
        for name, stepper in steppers.items():
            rates[name] = max(rates[name], stepper.rate(seconds / rounds, clock))
    return rates


def ring(n, dipoles=True, contact=True):
    """(assembly, terms) of the pinched ring, in the plane, with or without dipoles and contacts."""
    centres, directions = pinched_ring(n)
    assembly = SphereAssembly.from_natural(centres, directions, RADIUS, REMANENCE, DENSITY)
    return assembly, [Dipoles()] * dipoles + [HertzContact()] * contact + [PlanarMotion()]


def line_on_table(n=120, dt=1e-5):
    """n spheres in a touching line along x lying on the table (static overlap), dipoles head to tail."""
    probe = SphereAssembly([[0, 0, RADIUS]], [[1, 0, 0]], RADIUS, REMANENCE, DENSITY)
    k_table = np.sqrt(2) * units.hertz_stiffness(RADIUS)
    rest = RADIUS - (probe.units.mass * 9.81 / k_table) ** (2 / 3)
    x = np.column_stack([2 * RADIUS * np.arange(n), np.zeros(n), np.full(n, rest)])
    m = np.tile([1.0, 0.0, 0.0], (n, 1))
    v = np.zeros((n, 3))
    v[:, 1] = 0.05 * np.sin(np.arange(n))                     # some sideways motion: friction works
    assembly = SphereAssembly(x, m, RADIUS, REMANENCE, DENSITY, velocities=v, clamped=(0,))
    return assembly, [Dipoles(), HertzContact(), Gravity(9.81), Table(k_table), TableFriction(0.3, k_table),
                      ContactDamping(0.5)]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[20, 40, 100, 200, 400])
    parser.add_argument("--seconds", type=float, default=1.0)
    parser.add_argument("--json", default="benchmarks/native_integrator_benchmark.json")
    args = parser.parse_args(argv)
    breakdown, platforms, integrators = [], [], []
    for n in args.sizes:
        steppers = {"none": Stepper(ring(n, dipoles=False, contact=False), DT),
                    "dipoles": Stepper(ring(n, contact=False), DT),
                    "contact": Stepper(ring(n, dipoles=False), DT),
                    "full": Stepper(ring(n), DT)}
        us = {name: 1e6 / rate for name, rate in best_rates(steppers, args.seconds).items()}
        row = {"n": n, "step_us": us, "integrator_us": us["none"], "dipole_us": us["dipoles"] - us["none"],
               "contact_us": us["contact"] - us["none"],
               "ns_per_dipole_pair": 1e3 * (us["dipoles"] - us["none"]) / (n * (n - 1) / 2)}
        breakdown.append(row)
        print(json.dumps(row), flush=True)
        rates = best_rates({"Reference": Stepper(ring(n), DT, "Reference"), "CPU": Stepper(ring(n), DT, "CPU")},
                           args.seconds, clock=time.perf_counter)
        platforms.append({"n": n, "steps_per_s": rates, "cpu_over_reference": rates["CPU"] / rates["Reference"]})
        print(json.dumps(platforms[-1]), flush=True)
        if n <= 100:
            rates = best_rates({"custom": Stepper(ring(n), DT, native=False), "native": Stepper(ring(n), DT)},
                               args.seconds)
            integrators.append({"scene": f"ring {n}", "steps_per_s": rates,
                                "native_over_custom": rates["native"] / rates["custom"]})
            print(json.dumps(integrators[-1]), flush=True)
    scene = line_on_table()
    rates = best_rates({"custom": Stepper(scene, 1e-5, native=False), "native": Stepper(scene, 1e-5)}, args.seconds)
    integrators.append({"scene": "120 spheres on a table: gravity, friction 0.3, restitution 0.5 (Reference)",
                        "steps_per_s": rates, "native_over_custom": rates["native"] / rates["custom"]})
    print(json.dumps(integrators[-1]), flush=True)
    result = {"breakdown_reference": breakdown, "platforms": platforms, "integrators": integrators}
    Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
