"""Rigid contacts as distance constraints (RATTLE in the native integrator) against the real Hertz contact.

    python benchmarks/constrained_ring_benchmark.py [--sizes 12 20 40] [--periods 2]
        [--json benchmarks/constrained_ring_benchmark.json]

A ring of N touching NdFeB spheres (a = 3 mm, B = 1.195 T, rho = 7500), pinched by 1 % (linear regime), in the
plane, all-pairs dipoles, native forces and integrator on the Reference platform. Two routes:

* ``hertz``: the real NdFeB Hertz contact (k = hertz_stiffness(a)), dt = 2 us (its stable step ~5-10 us);
* ``rattle``: no contact force, neighbour distances held at exactly 2a by RATTLE, dt from 20 us up: the step is
  set by the fastest magnetic motion (the dipoles' tilt modes), not by the contact.

Each runs ``--periods`` periods of the n = 2 (prolate-oblate) mode; the frequency is fitted to the quadrupole
(analysis.ring_frequency) and compared with the linear normal mode of the same model
(omm_magnets.theory.ring_modes: ``contact="constraint"`` for RATTLE, ``"hertz"`` with the NdFeB constant for
Hertz). Cost: process CPU time per period (single-threaded Reference platform). The constrained model is valid
while every neighbour contact stays closed, i.e. the constraint force stays compressive (checked: the largest
tensile neighbour force would show as a negative multiplier; here the magnets press every neighbour pair with
~5 N against the pinch's ~1e-3 N variation), and it leaves out the contact's own (microsecond) vibration.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from lammps_ring_benchmark import DENSITY, RADIUS, REMANENCE, pinched_ring  # noqa: E402
from omm_magnets import units  # noqa: E402
from omm_magnets.engine import EngineOptions, SphereAssembly, build_system, create_simulation  # noqa: E402
from omm_magnets.native import ring_neighbour_constraints  # noqa: E402
from omm_magnets.systems.geometry import project_ring  # noqa: E402
from omm_magnets.terms import Dipoles, HertzContact, PlanarMotion  # noqa: E402

PINCH = 0.01


def predicted_omega(n, route):
    from omm_magnets.theory.ring_modes import ndfeb_contact_stiffness_natural, ring_normal_modes

    if route == "rattle":
        modes = ring_normal_modes(n, "constraint")
    else:
        modes = ring_normal_modes(n, "hertz", ndfeb_contact_stiffness_natural(RADIUS, REMANENCE))
    return modes.mode(2).Omega / units.SphereUnits(RADIUS, REMANENCE, DENSITY).time


def run(n, route, dt, periods):
    from omm_magnets.analysis.ring_frequency import fit_frequency, quadrupole

    centres, directions = pinched_ring(n, PINCH)
    centres = project_ring(centres, iterations=30)
    assembly = SphereAssembly.from_natural(centres, directions, RADIUS, REMANENCE, DENSITY)
    omega = predicted_omega(n, route)
    period = 2 * math.pi / omega
    options = EngineOptions("Reference", dipole_engine="native", integrator="native")
    if route == "rattle":
        msys = build_system(assembly, [Dipoles(), PlanarMotion()], options)
        native_options = {"distance_constraints": ring_neighbour_constraints(n, units.length_to_omm(2 * RADIUS))}
    else:
        msys = build_system(assembly, [Dipoles(), HertzContact(), PlanarMotion()], options)
        native_options = {}
    context = create_simulation(msys, dt, **native_options).context
    integrator = context.getIntegrator()
    samples_per_period = 100
    stride = max(1, int(round(period / dt / samples_per_period)))
    frames = int(periods * period / (stride * dt))
    e0 = msys.energies(context)["total"]
    positions, times = [], []
    cpu = 0.0
    for k in range(frames + 1):
        if k:
            start = time.process_time()
            integrator.step(stride)
            cpu += time.process_time() - start
        x = context.getState(getPositions=True).getPositions(asNumpy=True)._value[:n]
        positions.append(x)
        times.append(k * stride * dt)
    drift = abs(msys.energies(context)["total"] - e0) / abs(e0)
    fit = fit_frequency(np.array(times), quadrupole(np.array(positions)), omega_guess=omega)
    steps = frames * stride
    return {"n": n, "route": route, "dt_s": dt, "period_s": period, "steps_per_period": period / dt,
            "omega_predicted": omega, "omega_measured": fit.omega, "omega_fit_error": fit.omega_error,
            "relative_frequency_error": fit.omega / omega - 1, "relative_energy_drift": drift,
            "cpu_s_per_period": cpu / (steps * dt / period), "steps_per_cpu_s": steps / cpu}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[12, 20, 40])
    parser.add_argument("--periods", type=float, default=2.0)
    parser.add_argument("--rattle-dts", type=float, nargs="+", default=[2e-5, 5e-5, 1e-4, 2e-4])
    parser.add_argument("--hertz-dt", type=float, default=2e-6)
    parser.add_argument("--json", default="benchmarks/constrained_ring_benchmark.json")
    args = parser.parse_args(argv)
    rows = []
    for n in args.sizes:
        for route, dt in [("hertz", args.hertz_dt)] + [("rattle", dt) for dt in args.rattle_dts]:
            try:
                rows.append(run(n, route, dt, args.periods))
            except Exception as error:          # an unstable step: recorded, not fatal
                rows.append({"n": n, "route": route, "dt_s": dt, "error": str(error)[:200]})
            print(json.dumps(rows[-1]), flush=True)
    Path(args.json).write_text(json.dumps({"pinch": PINCH, "periods": args.periods, "rows": rows}, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
