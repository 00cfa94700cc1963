"""The native kernels' SIMD paths and builds against LAMMPS serial, one core each, in paired rounds.

    python benchmarks/simd_paths_benchmark.py [--sizes 20 100 400] [--cylinder 12] [--rounds 7] [--seconds 0.5]
        [--before /path/to/an/older/checkout] [--json benchmarks/simd_paths_benchmark.json]

Each code steps in a long-lived child process of its own, one at a time (so each has a core to itself, as LAMMPS
serial does): the pinched NdFeB ring of ``lammps_ring_benchmark.py`` at each ``--sizes`` N (native forces and
integrator, Reference platform, one thread) and the cylinder of ``lammps_cylinder.py`` (``--cylinder`` N, the
LAMMPS-checked set, dt = 1e-5 s, one thread), and LAMMPS serial on the same scenes. The omm-magnets codes:

* ``default``: the build this machine gets and the path it runs by default (simd_path.h);
* ``avx512``, ``avx2``, ``portable``: the same build with ``$OMM_MAGNETS_SIMD`` set (8-lane tiles, native or
  emulated by SIMDe; 4-lane tiles; the scalar rows);
* ``arm-build``: the plugin built with ``$OMM_MAGNETS_SIMDE_PORTABLE`` (SIMDe with no native intrinsic: the code
  an aarch64 machine gets, its 2-double split lanes, with no x86 intrinsic), its default path;
* ``before``: with ``--before``, an older checkout of omm-magnets imported first (PYTHONPATH), its default path.

In each round every code steps for ``--seconds`` per scene, in an order that alternates from round to round; the
number to read is the median over the rounds of each code's rate over LAMMPS's in the same round (the machine's
speed drifts between rounds, and other jobs may load it: the load average is recorded).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parent

CHILD = r"""
import sys, time, tempfile
sys.path.insert(0, {benchmarks!r})
kind, sizes, cylinder = {kind!r}, {sizes!r}, {cylinder!r}
workdir = tempfile.mkdtemp()
from lammps_ring_benchmark import LammpsRing, OmmRing
codes = {{}}
for n in sizes:
    codes[f"ring{{n}}"] = LammpsRing(n, workdir) if kind == "lammps" else OmmRing(n, "Reference", 1)
if cylinder:
    import lammps_cylinder as lc
    from omm_magnets.engine import EngineOptions
    scene = lc.make_scene(cylinder)
    assembly = lc.perturbed_assembly(scene, 1)
    codes["cylinder"] = (lc.LammpsCylinder(scene, assembly, workdir) if kind == "lammps"
                         else lc.OmmCylinder(scene, assembly, options=EngineOptions(threads=1)))
for code in codes.values():
    code.step(200)
description = "lammps"
if kind != "lammps":
    import ctypes
    from omm_magnets.native import build
    lib = ctypes.CDLL(str(build.ensure_built()[0]))
    try:
        lib.ommMagnetsSimdDescription.restype = lib.ommMagnetsSimdPath.restype = ctypes.c_char_p
        description = lib.ommMagnetsSimdDescription().decode() + "; path " + lib.ommMagnetsSimdPath().decode()
    except AttributeError:
        description = "a build without ommMagnetsSimdDescription (older code)"
print("ready", description, flush=True)
for line in sys.stdin:
    name, seconds = line.split()
    code, steps, done, start = codes[name], 20, 0, time.perf_counter()
    while time.perf_counter() - start < float(seconds):
        code.step(steps)
        done += steps
        steps = min(2 * steps, 20000)
    print(done / (time.perf_counter() - start), flush=True)
"""


class Child:
    def __init__(self, kind, env, sizes, cylinder):
        script = CHILD.format(benchmarks=str(BENCHMARKS), kind=kind, sizes=list(sizes), cylinder=cylinder)
        self.process = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        text=True, env=env, cwd="/")
        first = self.process.stdout.readline().strip()
        if not first.startswith("ready"):
            raise SystemExit(f"{kind}: the stepping process did not start")
        self.description = first[len("ready "):]

    def rate(self, name, seconds):
        self.process.stdin.write(f"{name} {seconds}\n")
        self.process.stdin.flush()
        return float(self.process.stdout.readline())

    def close(self):
        self.process.stdin.close()
        self.process.wait()


def code_environments(before):
    base = {k: v for k, v in os.environ.items() if k not in ("OMM_MAGNETS_SIMD", "OMM_MAGNETS_NO_AVX512",
                                                              "OMM_MAGNETS_SIMDE_PORTABLE")}
    base["OMM_MAGNETS_THREADS"] = "1"
    # the mpich wheel's libmpi (LAMMPS needs it) is in the environment's lib folder, which the loader does not search
    base["LD_LIBRARY_PATH"] = ":".join([os.path.join(sys.prefix, "lib")] +
                                       [p for p in os.environ.get("LD_LIBRARY_PATH", "").split(":") if p])
    codes = {"lammps": base, "default": base}
    for level in ("avx512", "avx2", "portable"):
        codes[level] = dict(base, OMM_MAGNETS_SIMD=level)
    codes["arm-build"] = dict(base, OMM_MAGNETS_SIMDE_PORTABLE="1")
    if before:
        codes["before"] = dict(base, PYTHONPATH=str(Path(before).resolve()))
    return codes


def cpu_model():
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="*", default=[20, 100, 400])
    parser.add_argument("--cylinder", type=int, default=12, help="cylinder N (0: none)")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--seconds", type=float, default=0.5, help="seconds of stepping per code, scene and round")
    parser.add_argument("--before", help="an older checkout of omm-magnets to time beside this one")
    parser.add_argument("--json", default="benchmarks/simd_paths_benchmark.json")
    args = parser.parse_args(argv)
    scenes = [f"ring{n}" for n in args.sizes] + (["cylinder"] if args.cylinder else [])
    started = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    children = {}
    for name, env in code_environments(args.before).items():
        print(f"starting {name} ...", flush=True)
        children[name] = Child(name if name == "lammps" else "omm", env, args.sizes, args.cylinder)
        print(f"  {name}: {children[name].description}", flush=True)
    rates = {scene: {name: [] for name in children} for scene in scenes}
    loads = [os.getloadavg()[0]]
    for r in range(args.rounds):
        order = list(children) if r % 2 == 0 else list(reversed(children))
        for scene in scenes:
            for name in order:
                rates[scene][name].append(children[name].rate(scene, args.seconds))
        loads.append(os.getloadavg()[0])
        print(f"round {r + 1}/{args.rounds}, load {loads[-1]:.1f}", flush=True)
    for child in children.values():
        child.close()
    table = {}
    for scene in scenes:
        lammps = rates[scene]["lammps"]
        table[scene] = {name: {"median_steps_per_s": statistics.median(values),
                               "median_paired_ratio_to_lammps": statistics.median(v / l for v, l in zip(values, lammps)),
                               "rates": values}
                        for name, values in rates[scene].items()}
    fastest = {scene: max((name for name in children if name != "lammps"),
                          key=lambda name: table[scene][name]["median_paired_ratio_to_lammps"]) for scene in scenes}
    result = {"started": started, "cpu": cpu_model(), "cores": os.cpu_count(), "rounds": args.rounds,
              "seconds": args.seconds, "load_average": loads,
              "builds": {name: child.description for name, child in children.items()}, "scenes": table,
              "fastest": fastest,
              "note": "one process per code, one core each (one thread; LAMMPS serial), taking turns; ratios are "
                      "medians over the rounds of rate / LAMMPS's rate in the same round"}
    print(f"\n{result['cpu']}, {args.rounds} rounds, load {min(loads):.1f}-{max(loads):.1f}")
    names = [name for name in children if name != "lammps"]
    print("scene      LAMMPS steps/s  " + "  ".join(f"{name:>10}" for name in names) + "   (x LAMMPS, median paired)")
    for scene in scenes:
        print(f"{scene:<10} {table[scene]['lammps']['median_steps_per_s']:>14.0f}  "
              + "  ".join(f"{table[scene][name]['median_paired_ratio_to_lammps']:>10.2f}" for name in names))
    Path(args.json).write_text(json.dumps(result, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
