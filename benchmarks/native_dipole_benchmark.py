"""Native plugin forces against the custom forces: dipole and contact evaluations, and engine steps, against N.

    python benchmarks/native_dipole_benchmark.py [--sizes 25 100 400] [--seconds 2] [--threads 2]

Two measurements on the CPU platform, both engines timed in the same run, alternately, so that the ratios are
meaningful on a loaded machine (absolute rates are not):

* ``dipole force only``: a System holding only the dipole force; one evaluation = setPositions +
  getState(getForces). The native force is timed with the CPU platform's ``Threads`` = ``--threads`` and = 1.
* ``contact force only``: the same for the Hertz contact of a ring squeezed by 1 % (every neighbour in contact):
  the all-pairs ``CustomBondForce`` against the native cell-list force; evaluations/s.
* ``engine step``: the full engine (pinched ring of N touching spheres, a = 3 mm, B = 1.195 T, Hertz contact
  1e-3 x NdFeB, rigid-dipole integrator) built with ``dipole_engine="custom"``, with ``"native"`` (both native
  forces), and with ``"native"`` but the contact swapped back to the custom force (the engine before the native
  contact existed). Pair evaluations count the N(N-1)/2 dipole pairs per step, as ``benchmarks/engine_benchmark.py``.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import openmm

from omm_magnets import forces, units
from omm_magnets.engine import EngineOptions, SphereAssembly, build_system, create_simulation
from omm_magnets.native import native_available, native_contact_force, native_dipole_force
from omm_magnets.systems.geometry import ring_of_spheres
from omm_magnets.terms import Dipoles, HertzContact


def pinched_ring(n, radius=3e-3, remanence=1.195):
    """The ring of ``benchmarks/engine_benchmark.py``: N touching spheres, pinched by 2 %."""
    x, m = ring_of_spheres(n)
    phi = np.arctan2(x[:, 1], x[:, 0])
    x[:, :2] *= 1.03 * (1 + 0.02 * np.cos(2 * phi))[:, None]
    return SphereAssembly.from_natural(x, m, radius, remanence)


def force_context(force, positions, threads):
    system = openmm.System()
    for _ in range(len(positions)):
        system.addParticle(1.0)
    system.addForce(force)
    context = openmm.Context(system, openmm.VerletIntegrator(1e-9), openmm.Platform.getPlatformByName("CPU"),
                             {"Threads": str(threads)})
    context.setPositions(positions)
    return context


def rate(action, seconds):
    """Calls of ``action`` per second over about ``seconds`` of wall time (after one warm-up call)."""
    action()
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        action()
        calls += 1
    return calls / (time.perf_counter() - start)


def force_only_rates(n, seconds, threads):
    x, m = ring_of_spheres(n)
    positions = np.vstack([1.03 * x, m])
    contexts = {
        "custom": force_context(forces.dipole_force(n, 1.0), positions, threads),
        "native": force_context(native_dipole_force(n, 1.0), positions, threads),
        "native 1 thread": force_context(native_dipole_force(n, 1.0), positions, 1),
    }

    def evaluate(context):
        return lambda: (context.setPositions(positions), context.getState(getForces=True))

    return {name: rate(evaluate(context), seconds) * n * (n - 1) / 2 for name, context in contexts.items()}


def contact_only_rates(n, seconds, threads):
    x, m = ring_of_spheres(n)
    positions = np.vstack([0.99 * x, m])
    contexts = {
        "custom": force_context(forces.hertz_contact_force(n, 2.0, 1.0), positions, threads),
        "native": force_context(native_contact_force(n, 2.0, 1.0), positions, threads),
    }

    def evaluate(context):
        return lambda: (context.setPositions(positions), context.getState(getForces=True))

    return {name: rate(evaluate(context), seconds) for name, context in contexts.items()}


def swap_in_custom_contact(msys):
    """Replace the engine's native contact force by the custom one, same group and parameters."""
    system = msys.system
    index = next(i for i in range(system.getNumForces()) if system.getForce(i).getName() == "contact")
    custom = forces.hertz_contact_force(
        msys.n_spheres, units.length_to_omm(2 * msys.assembly.radius),
        units.hertz_stiffness_to_omm(msys.term("contact").stiffness_for(msys.assembly.radius)), msys.clamped)
    custom.setForceGroup(system.getForce(index).getForceGroup())
    system.removeForce(index)
    system.addForce(custom)


ENGINE_VARIANTS = ("custom", "native dipole + custom contact", "native")


def engine_step_rates(n, seconds, threads):
    simulations = {}
    for variant in ENGINE_VARIANTS:
        msys = build_system(pinched_ring(n), [Dipoles(), HertzContact(4.4e6)],
                            EngineOptions(dipole_engine="custom" if variant == "custom" else "native",
                                          integrator="custom"))
        if variant == "native dipole + custom contact":
            swap_in_custom_contact(msys)
        simulations[variant] = create_simulation(msys, dt=2e-6, platform="CPU", threads=threads)
    return {variant: rate(lambda: sim.step(10), seconds) * 10 for variant, sim in simulations.items()}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[25, 100, 400])
    parser.add_argument("--seconds", type=float, default=2.0, help="wall time per measurement (s)")
    parser.add_argument("--threads", type=int, default=2, help="CPU platform threads")
    args = parser.parse_args(argv)
    ok, reason = native_available()
    if not ok:
        print(f"native plugin unavailable: {reason}")
        return 1
    print(f"native plugin: {reason}\nCPU platform, {args.threads} threads; both engines timed in this run\n")
    print("dipole force only: pair evaluations/s (setPositions + getState(getForces))")
    print("| N | custom | native | native 1 thread | native/custom | 2-thread/1-thread |\n|---|---|---|---|---|---|")
    for n in args.sizes:
        r = force_only_rates(n, args.seconds, args.threads)
        print(f"| {n} | {r['custom']:.3g} | {r['native']:.3g} | {r['native 1 thread']:.3g} "
              f"| {r['native'] / r['custom']:.1f} | {r['native'] / r['native 1 thread']:.2f} |", flush=True)
    print("\ncontact force only (ring squeezed 1 %): evaluations/s\n| N | custom | native | native/custom |")
    print("|---|---|---|---|")
    for n in args.sizes:
        r = contact_only_rates(n, args.seconds, args.threads)
        print(f"| {n} | {r['custom']:.4g} | {r['native']:.4g} | {r['native'] / r['custom']:.1f} |", flush=True)
    print("\nengine step (dipole + Hertz contact + rigid-dipole integrator): steps/s")
    print("| N | custom | native dipole + custom contact | native (both) | native/custom | both/dipole-only |")
    print("|---|---|---|---|---|---|")
    for n in args.sizes:
        r = engine_step_rates(n, args.seconds, args.threads)
        custom, before, after = (r[v] for v in ENGINE_VARIANTS)
        print(f"| {n} | {custom:.0f} | {before:.0f} | {after:.0f} | {after / custom:.1f} | {after / before:.1f} |",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
