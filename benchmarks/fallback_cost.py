"""What a run loses when the native plugin cannot be used: the native kernels and step against the OpenMM custom forces.

    python benchmarks/fallback_cost.py [--sizes 20 100] [--rounds 3] [--json benchmarks/fallback_cost.json]

Each round runs, at each size, ``omm-magnets bench ring --n N --threads 1`` twice, one after the other, each in a
fresh process: once with ``--dipole-engine native --integrator native`` (what ``auto`` runs where the plugin
builds: the Reference platform) and once with ``--dipole-engine custom --integrator custom`` (what ``auto`` falls
back to where it does not: the CPU platform, custom forces and the CustomIntegrator). The ratio of each pair is
the cost of the fallback on that round; the median over the rounds is the number the fallback notice quotes
(:data:`omm_magnets.native.CUSTOM_FORCES_COST`). One thread each, so that the two codes meet the same core; the
load average before and after is recorded (the machine is shared: read the ratios, not the rates).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
from pathlib import Path

VARIANTS = {"native": ("--dipole-engine", "native", "--integrator", "native"),
            "custom": ("--dipole-engine", "custom", "--integrator", "custom")}
#: Timed steps per variant: enough for about a second at the rates seen (native ~2e5 steps/s at N = 20).
STEPS = {"native": lambda n: max(2000, 400000 // n), "custom": lambda n: max(300, 60000 // n)}


def cpu_model() -> str:
    """The CPU's model name (Linux's /proc/cpuinfo), else what ``platform`` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def bench(n: int, variant: str) -> dict:
    command = [sys.executable, "-m", "omm_magnets.cli", "bench", "ring", "--n", str(n), "--threads", "1",
               "--steps", str(STEPS[variant](n)), "--repeats", "2", "--json", *VARIANTS[variant]]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600, check=True, cwd=Path.home())
    return json.loads(result.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[20, 100])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    rows = {n: {"native": [], "custom": []} for n in args.sizes}
    load_before = os.getloadavg()
    for round_ in range(args.rounds):
        for n in args.sizes:
            for variant in ("native", "custom") if round_ % 2 == 0 else ("custom", "native"):
                rows[n][variant].append(bench(n, variant)["steps_per_s"])
    result = {"cpu": cpu_model(), "load_before": load_before,
              "load_after": os.getloadavg(), "rounds": args.rounds, "threads": 1, "sizes": {}}
    for n, rates in rows.items():
        ratios = [a / b for a, b in zip(rates["native"], rates["custom"])]
        result["sizes"][str(n)] = {"native_steps_per_s": rates["native"], "custom_steps_per_s": rates["custom"],
                                   "ratios": ratios, "median_ratio": statistics.median(ratios)}
        print(f"N = {n}: native {statistics.median(rates['native']):,.0f} steps/s, custom "
              f"{statistics.median(rates['custom']):,.0f} steps/s, median ratio {statistics.median(ratios):.0f}x")
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
