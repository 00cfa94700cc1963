"""``omm-magnets bench ring --n N``: engine speed on the pinched NdFeB ring, as one JSON object.

The ring of N touching spheres (a = 3 mm, B = 1.195 T, rho = 7500 kg/m^3, pinched 2 %, Hertz contact of NdFeB
unless ``--contact-stiffness``, in the plane) is built with the engine options given, stepped ``--warmup`` steps,
then timed over ``--steps`` steps (best of ``--repeats``, wall clock). ``steps_per_s`` and ``pairs_per_s``
(``N (N - 1) / 2`` dipole pairs per step) are reported with the platform (and why ``auto`` chose it), the threads,
integrator and kernels the options resolved to (``--threads``: threads of the native kernels, default every
core). Absolute rates drift with the machine's load: compare codes within one run
(``benchmarks/lammps_ring_benchmark.py`` times LAMMPS beside it, ``benchmarks/native_threads_benchmark.py`` the
thread counts).
"""
from __future__ import annotations

import json
import time

from ..arguments import add_engine_arguments, bounded, engine_options
from ..checkpoint import Validated, run_options_of
from ..engine import create_simulation
from ..stability import auto_time_step
from ..systems.ring import RingScene
from ..validation import (BYTES_PER_PAIR, RING_MODES_BYTES_PER_N2, job_estimate, projected_seconds,
                          ring_modes_seconds, ring_sphere_count)


def register(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="engine speed on a scene, as JSON (steps/s, dipole pairs/s)")
    scenes = parser.add_subparsers(dest="scene", metavar="SCENE", required=True)
    ring = scenes.add_parser("ring", help="the pinched NdFeB ring of N spheres", description=__doc__)
    ring.add_argument("--n", type=bounded(int, 4, 20000, low_inclusive=True), default=40,
                      help="spheres, in [4, 20000] (default 40)")
    ring.add_argument("--steps", type=bounded(int, 1, 10**8, low_inclusive=True), default=2000,
                      help="timed steps (default 2000)")
    ring.add_argument("--warmup", type=bounded(int, 0, 10**7, low_inclusive=True), default=200,
                      help="untimed steps first (default 200)")
    ring.add_argument("--repeats", type=bounded(int, 1, 100, low_inclusive=True), default=3,
                      help="timings, the best is reported (default 3)")
    add_engine_arguments(ring, dt=2e-6)
    ring.add_argument("--force", action="store_true", help="run even when the estimate exceeds the job limit")
    ring.add_argument("--json", action="store_true", help="print only the JSON object (the default prints it too)")
    ring.set_defaults(func=bench_ring)


def bench_ring(args) -> int:
    ring_sphere_count("--n", args.n)             # as run ring: the modes' memory, before anything is built
    # the scene's start (its pinched n = 2 mode) solves the ring's normal modes first: N^3, it dominates at large N
    modes = ring_modes_seconds(args.n)
    steps = projected_seconds(args.warmup + args.steps * args.repeats, args.n)
    job_estimate("--n" if modes >= steps else "--steps/--repeats",
                 f"the normal modes of the ring of N = {args.n} (its pinched start) and {args.warmup} + "
                 f"{args.repeats} x {args.steps} steps", modes + steps,
                 max(RING_MODES_BYTES_PER_N2, BYTES_PER_PAIR) * float(args.n) ** 2, force=args.force,
                 validate_only=run_options_of(args).validate_only)
    scene = RingScene(args.n, amplitude=0.02, contact_stiffness=args.contact_stiffness, contact_offset="none")
    dt_rule = None
    if args.dt == "auto":                        # the scene's stability rule, recorded in the JSON with its reason
        args.dt, dt_rule = auto_time_step(scene)
    msys = scene.build(engine_options(args))
    if run_options_of(args).validate_only:
        raise Validated(None)
    simulation = create_simulation(msys, dt=args.dt)
    if args.warmup:
        simulation.step(args.warmup)
    best = float("inf")
    for _ in range(args.repeats):
        start = time.perf_counter()
        simulation.step(args.steps)
        best = min(best, time.perf_counter() - start)
    pairs = args.n * (args.n - 1) / 2
    result = {"scene": "ring", "n": args.n, "dt_s": args.dt, "steps": args.steps, "wall_seconds": best,
              "steps_per_s": args.steps / best, "pairs_per_s": pairs * args.steps / best,
              "platform": msys.options.platform, "platform_choice": msys.parameters["platform_choice"],
              "threads": msys.parameters["threads"], "integrator": msys.parameters["integrator"],
              "dipole_engine": msys.dipole_engine}
    if dt_rule is not None:
        result["dt_rule"] = dt_rule
    print(json.dumps(result))
    return 0
