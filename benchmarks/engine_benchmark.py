"""Engine throughput and accuracy: steps/s and pair evaluations/s against N, and energy drift against dt.

    python benchmarks/engine_benchmark.py [--sizes 25 100 400] [--platform CPU] [--seconds 5]

Rings of N touching spheres (a = 3 mm, B = 1.195 T), pinched by 2 %, contact 1e-3 x NdFeB. Pair evaluations
count the dipole pairs N(N-1)/2 per step (contact pairs are evaluated too, in a cheaper force). Timings are
wall-clock on whatever else the machine is doing: compare ratios within one run.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from omm_magnets.engine import EngineOptions, SphereAssembly, build_system, create_simulation
from omm_magnets.systems.geometry import ring_of_spheres
from omm_magnets.terms import Dipoles, HertzContact


def pinched_ring(n, radius=3e-3, remanence=1.195):
    x, m = ring_of_spheres(n)
    phi = np.arctan2(x[:, 1], x[:, 0])
    x[:, :2] *= 1.03 * (1 + 0.02 * np.cos(2 * phi))[:, None]
    return SphereAssembly.from_natural(x, m, radius, remanence)


def throughput(n, platform, seconds, engine, dt=2e-6):
    msys = build_system(pinched_ring(n), [Dipoles(), HertzContact(4.4e6)],
                        EngineOptions(dipole_engine=engine, integrator="custom"))
    simulation = create_simulation(msys, dt=dt, platform=platform)
    simulation.step(5)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        simulation.step(10)
        steps += 10
    rate = steps / (time.perf_counter() - start)
    return rate, rate * n * (n - 1) / 2


def drift(n, dt, platform, duration=2e-3):
    msys = build_system(pinched_ring(n), [Dipoles(), HertzContact(4.4e6)],
                        EngineOptions(dipole_engine="custom", integrator="custom"))
    simulation = create_simulation(msys, dt=dt, platform=platform)
    e0 = msys.energies(simulation.context)
    worst = 0.0
    for _ in range(10):
        simulation.step(max(1, int(round(duration / dt / 10))))
        worst = max(worst, abs(msys.energies(simulation.context)["total"] - e0["total"]))
    return worst / abs(e0["dipole"])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[25, 100, 400])
    parser.add_argument("--platform", default="CPU")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--dts", type=float, nargs="+", default=[8e-6, 4e-6, 2e-6, 1e-6])
    parser.add_argument("--engines", nargs="+", default=["custom", "native"], choices=["custom", "native"])
    parser.add_argument("--plot", default=None, help="also write the two panels (speed vs N, drift vs dt) to this PNG")
    args = parser.parse_args(argv)
    rates, drifts = {}, {}
    print(f"platform {args.platform}; dipole engines: custom = CustomCompoundBondForce, native = omm_magnets.native "
          f"(both all pairs, double precision); whole engine steps (dipoles + Hertz contact + integrator)")
    print("| N | engine | steps/s | dipole pair evaluations/s |\n|---|---|---|---|")
    for n in args.sizes:
        for engine in args.engines:
            rate, pairs = throughput(n, args.platform, args.seconds, engine)
            rates[engine, n] = rate
            print(f"| {n} | {engine} | {rate:.0f} | {pairs:.3g} |", flush=True)
    print("\nenergy drift max|E(t)-E(0)|/|U_dip| over 2 ms, ring of 20:\n| dt (s) | drift |\n|---|---|")
    for dt in args.dts:
        drifts[dt] = drift(20, dt, args.platform)
        print(f"| {dt:g} | {drifts[dt]:.3g} |", flush=True)
    if args.plot:
        plot(rates, drifts, args)


def plot(rates, drifts, args):
    """Left: steps/s against N per engine; right: energy drift against dt with the dt^2 line."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 3.4), dpi=110)
    FigureCanvasAgg(fig)
    left, right = fig.subplots(1, 2)
    for engine in args.engines:
        sizes = [n for n in args.sizes if (engine, n) in rates]
        left.loglog(sizes, [rates[engine, n] for n in sizes], "o-", label=engine)
    left.set_xlabel("N (spheres)")
    left.set_ylabel("steps / s")
    left.legend(fontsize=8)
    dts = sorted(drifts)
    right.loglog(dts, [drifts[dt] for dt in dts], "o", label="ring of 20")
    right.loglog(dts, [drifts[dts[0]] * (dt / dts[0]) ** 2 for dt in dts], "k:", label=r"$\propto dt^2$")
    right.set_xlabel("dt (s)")
    right.set_ylabel(r"max $|E(t)-E(0)|/|U_{dip}|$")
    right.legend(fontsize=8)
    from matplotlib.ticker import NullFormatter
    for ax in (left, right):
        ax.xaxis.set_minor_formatter(NullFormatter())
    fig.tight_layout()
    fig.savefig(args.plot)
    print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
