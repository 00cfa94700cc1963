"""The oscillating ring on OpenCL in single, mixed and double precision against the Reference platform.

    python benchmarks/opencl_precision.py [--sizes 8 12] [--stiffness-factors 1 1e-3] [--periods 2]
                                          [--platforms Reference OpenCL:single OpenCL:mixed OpenCL:double]
                                          [--seconds 3] [--json out.json]

For each ring (N spheres, a = 3 mm, B = 1.195 T, pinch eps = 0.02, Hertz contact ``factor`` x NdFeB with the
offset that keeps the loaded spacing at 2a, dt = 0.4 contact times) and each platform/precision it records:

* ``Omega_N2`` from :func:`omm_magnets.runs.ring.run_ring` (the user's path: trajectory, fit), its relative
  difference from the normal modes (``RingScene.Omega_N2_modes()``) and from the Reference run of the same
  scene, and the run's relative energy drift;
* ``integrator``: the engine's choice for the platform (``native``: the compiled step, Reference/CPU only;
  ``custom``: the ``CustomIntegrator``, the only one on OpenCL);
* ``steps_per_second``: steady-state throughput of a warm simulation (kernels compiled, one ``getState`` at the
  end so that the OpenCL queue is drained), and ``setup_seconds``: building the context and the first 10 steps
  (POCL compiles the kernels then; it caches binaries under ``~/.cache/pocl``, so a second run is cheaper);
* the contact's resolution in single precision: the float32 spacing (ulp) of the largest centre coordinate over
  the static Hertz overlap ``delta0`` (the overlap is what the contact force is computed from).

All platforms use the custom forces (``dipole_engine="custom"``), the only ones OpenCL has, so the comparison
is of the same expressions. POCL runs OpenCL on this CPU: its steps/s say nothing about a GPU, only the
precision results carry over. Timings are wall-clock on a shared machine: compare within one run.
"""
from __future__ import annotations

import argparse
import json
import platform as host
import sys
import tempfile
import time

import numpy as np
import openmm

from omm_magnets.engine import EngineOptions, build_system, create_simulation
from omm_magnets.runs.ring import run_ring
from omm_magnets.systems.ring import RingScene
from omm_magnets.units import hertz_stiffness

DEFAULT_PLATFORMS = ["Reference", "OpenCL:single", "OpenCL:mixed", "OpenCL:double"]


def parse_platform(text):
    name, _, precision = text.partition(":")
    return name, precision or None


def available_platforms():
    return [openmm.Platform.getPlatform(i).getName() for i in range(openmm.Platform.getNumPlatforms())]


def ring_system(scene):
    """The ring's system through the public builder (what ``run_ring`` integrates), custom forces."""
    return build_system(scene.assembly(), scene.terms(), EngineOptions(dipole_engine="custom", integrator="custom"),
                        scene="ring")


def throughput(scene, dt, platform, precision, seconds):
    """(setup seconds, steady steps/s, device name) of a warm simulation of ``scene``."""
    start = time.perf_counter()
    # precision_policy=False: measure single precision too, which the engine refuses for the ring by default
    msys = ring_system(scene).with_options(EngineOptions(platform, precision, "custom", integrator="custom",
                                                         precision_policy=False))
    simulation = create_simulation(msys, dt=dt)
    simulation.step(10)
    simulation.context.getState(getPositions=True)
    setup = time.perf_counter() - start
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        simulation.step(100)
        simulation.context.getState(getPositions=True)   # drains an asynchronous (OpenCL) queue
        steps += 100
    rate = steps / (time.perf_counter() - start)
    device = None
    if platform in ("OpenCL", "CUDA"):
        device = simulation.context.getPlatform().getPropertyValue(simulation.context, "DeviceName")
    integrator = "native" if getattr(simulation.magnet_system, "native_integrator", False) else "custom"
    return setup, rate, device, integrator


def ring_case(n, factor, periods, amplitude, platforms, seconds):
    scene = RingScene(n, amplitude=amplitude, contact_stiffness=factor * hertz_stiffness(3e-3))
    dt = 0.4 * scene.contact_time
    modes = scene.Omega_N2_modes()
    ring_radius_mm = scene.ring_radius * 1e3 * (1 + amplitude)
    ulp_mm = float(np.spacing(np.float32(ring_radius_mm)))
    overlap_mm = scene.static_overlap * 1e3
    rows, reference = [], None
    for spec in platforms:
        name, precision = parse_platform(spec)
        with tempfile.TemporaryDirectory() as out:
            summary = run_ring(scene, out, periods=periods, dt=dt, platform=name, precision=precision,
                               progress=False, dipole_engine="custom", precision_policy=False)
        setup, rate, device, integrator = throughput(scene, dt, name, precision, seconds)
        r = summary["results"]
        row = {"n": n, "stiffness_factor": factor, "platform": name, "precision": precision, "device": device,
               "integrator": integrator,
               "dt_s": dt, "steps": summary["timing"]["steps"], "Omega_N2": r["Omega_N2"],
               "Omega_N2_error_fit": r["Omega_N2_error"], "Omega_N2_modes": modes,
               "relative_difference_modes": r["relative_difference_modes"],
               "relative_energy_drift": r["relative_energy_drift"], "steps_per_second": rate,
               "setup_seconds": setup, "static_overlap_over_2a": scene.static_overlap / (2 * scene.radius),
               "float32_ulp_over_overlap": ulp_mm / overlap_mm}
        if name == "Reference":
            reference = row
        rows.append(row)
        print(f"N={n} k x {factor:g} {spec:15s} Omega N^2 = {r['Omega_N2']:.6f} "
              f"(modes {100 * r['relative_difference_modes']:+.4f} %)  drift {r['relative_energy_drift']:.1e}  "
              f"{rate:7.0f} steps/s  setup {setup:.1f} s", file=sys.stderr, flush=True)
    for row in rows:
        row["relative_difference_reference"] = (row["Omega_N2"] / reference["Omega_N2"] - 1.0) if reference else None
        row["speed_vs_reference"] = row["steps_per_second"] / reference["steps_per_second"] if reference else None
    return rows


def markdown(rows):
    lines = ["| N | contact | platform | precision | Omega N^2 | vs modes | vs Reference | energy drift | steps/s | "
             "x Reference |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ref = r["relative_difference_reference"]
        lines.append(f"| {r['n']} | {r['stiffness_factor']:g} x NdFeB | {r['platform']} | "
                     f"{r['precision'] or 'double'} | "
                     f"{r['Omega_N2']:.5f} | {100 * r['relative_difference_modes']:+.3f} % | "
                     f"{'-' if ref is None else f'{ref:+.1e}'} | {r['relative_energy_drift']:.1e} | "
                     f"{r['steps_per_second']:.0f} | {r['speed_vs_reference']:.2f} |")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[8, 12])
    parser.add_argument("--stiffness-factors", type=float, nargs="+", default=[1.0, 1e-3],
                        help="Hertz constant as a multiple of NdFeB's (default 1 and 1e-3)")
    parser.add_argument("--periods", type=float, default=2.0)
    parser.add_argument("--amplitude", type=float, default=0.02)
    parser.add_argument("--platforms", nargs="+", default=DEFAULT_PLATFORMS,
                        help="NAME or NAME:PRECISION; the Reference entry is the baseline")
    parser.add_argument("--seconds", type=float, default=3.0, help="wall time of each throughput measurement")
    parser.add_argument("--json", default=None, help="write the table as JSON here (default: stdout)")
    args = parser.parse_args(argv)
    missing = sorted({parse_platform(p)[0] for p in args.platforms} - set(available_platforms()))
    if missing:
        parser.error(f"platform(s) {', '.join(missing)} not available here (available: "
                     f"{', '.join(available_platforms())}); OpenCL on a CPU: apt-get install pocl-opencl-icd")
    rows = []
    for n in args.sizes:
        for factor in args.stiffness_factors:
            rows.extend(ring_case(n, factor, args.periods, args.amplitude, args.platforms, args.seconds))
    result = {"benchmark": "opencl_precision", "openmm": openmm.__version__, "host": host.node(),
              "cpu_count": __import__("os").cpu_count(), "periods": args.periods, "amplitude": args.amplitude,
              "rows": rows}
    print(markdown(rows), file=sys.stderr)
    text = json.dumps(result, indent=2, default=float)
    if args.json:
        with open(args.json, "w") as stream:
            stream.write(text + "\n")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
