"""Two builds of omm-magnets side by side on the ring, in paired rounds: which is faster, and by how much.

    python benchmarks/compare_builds.py --before /path/venv_a/bin/python --after /path/venv_b/bin/python
        [--sizes 20 100 400] [--threads 1] [--rounds 11] [--seconds 0.25]

Each Python must import its own omm-magnets (a virtual environment with that checkout installed in editable
mode). Both step the pinched NdFeB ring of ``lammps_ring_benchmark.py`` (native forces and integrator, Reference
platform) in long-lived child processes that take turns: in each round the "before" build steps for ``--seconds``,
then the "after" build, then "before" again, and the round's ratio is after / mean(before). On a machine whose
speed drifts from minute to minute (this project's 2-core VM varied 1.7x between identical runs) the median of
these paired ratios is the number to read; the best rates of each build are printed beside it.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parent

CHILD = r"""
import sys
sys.path.insert(0, {benchmarks!r})
from lammps_ring_benchmark import OmmRing, steps_per_second
rings = {{n: OmmRing(n, "Reference", {threads}) for n in {sizes!r}}}
for ring in rings.values():
    ring.step(50)
print("ready", flush=True)
for line in sys.stdin:
    n, seconds = line.split()
    print(steps_per_second(rings[int(n)], float(seconds), 1)[0], flush=True)
"""


class Child:
    """One build's stepping process: ``rate(n, seconds)`` steps the ring of n and returns steps/s."""

    def __init__(self, python, sizes, threads):
        script = CHILD.format(benchmarks=str(BENCHMARKS), threads=threads, sizes=list(sizes))
        # cwd outside any checkout, so that each Python imports the omm-magnets of its own environment
        self.process = subprocess.Popen([python, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        text=True, cwd="/")
        if self.process.stdout.readline().strip() != "ready":
            raise SystemExit(f"{python}: the stepping process did not start")

    def rate(self, n, seconds):
        self.process.stdin.write(f"{n} {seconds}\n")
        self.process.stdin.flush()
        return float(self.process.stdout.readline())

    def close(self):
        self.process.stdin.close()
        self.process.wait()


def compare(before, after, n, rounds, seconds):
    """Per-round rates of both builds at N = n and the paired ratios after / before."""
    rates_before, rates_after, ratios = [], [], []
    for _ in range(rounds):
        first = before.rate(n, seconds)
        middle = after.rate(n, seconds)
        last = before.rate(n, seconds)
        rates_before.append(0.5 * (first + last))
        rates_after.append(middle)
        ratios.append(middle / rates_before[-1])
    return {"n": n, "before_best": max(rates_before), "after_best": max(rates_after),
            "after_over_before_median_paired": statistics.median(ratios),
            "paired_range": [min(ratios), max(ratios)]}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--before", required=True, help="the Python of the first build's environment")
    parser.add_argument("--after", required=True, help="the Python of the second build's environment")
    parser.add_argument("--sizes", type=int, nargs="+", default=[20, 100, 400])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=11)
    parser.add_argument("--seconds", type=float, default=0.25, help="seconds of stepping per build per turn")
    args = parser.parse_args(argv)
    for python in (args.before, args.after):
        if not os.access(python, os.X_OK):
            parser.error(f"--before/--after: {python} is not an executable Python")
    before = Child(args.before, args.sizes, args.threads)
    after = Child(args.after, args.sizes, args.threads)
    try:
        for n in args.sizes:
            print(json.dumps(compare(before, after, n, args.rounds, args.seconds)), flush=True)
    finally:
        before.close()
        after.close()


if __name__ == "__main__":
    main()
