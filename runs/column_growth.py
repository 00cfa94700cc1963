"""Scene ``column-growth``: the dynamic version of figure 2a. Spheres are added one at a time on top of a standing
column (gravity, Hertz contacts, all-pairs dipoles, drag damping, clamped base) until the column buckles.

Each new sphere is set on the top sphere, touching it, along the top bond's direction leaned by ``--seed-tilt``
towards +x (a perfectly straight column would stay up at any N by symmetry), its dipole along that bond. The column
then evolves for ``--time-per-sphere``; it has buckled when the top centre has moved sideways by more than
``--buckled-deflection`` radii. The reported N is compared with the exact linear-stability threshold
(:func:`omm_magnets.analysis.buckling.critical_g`) and the paper's ``0.4817 G^(-1/3)``.

Time scales: the buckling mode grows as ``exp(sigma t)`` with ``sigma`` -> 0 at threshold, so a column only
just past ``G_c`` may need longer than ``--time-per-sphere`` to fall; the summary records the tip's history so
this can be seen.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from omm_magnets.errors import require

SCENE = "column-growth"


def add_arguments(parser) -> None:
    parser.add_argument("--radius", type=float, default=4e-3, help="sphere radius, m (default 4e-3)")
    parser.add_argument("--remanence", type=float, default=1.195, help="remanent field B, T (default 1.195)")
    parser.add_argument("--density", type=float, default=7500.0, help="density, kg/m^3 (default 7500)")
    parser.add_argument("--gravity", type=float, default=9.81, help="gravity along -z, m/s^2 (default 9.81)")
    parser.add_argument("--start", type=int, default=4, help="spheres in the first column, clamped one included")
    parser.add_argument("--max-n", type=int, default=30, help="give up after this many spheres")
    parser.add_argument("--time-per-sphere", type=float, default=1.5, help="simulated time per sphere, s")
    parser.add_argument("--dt", type=float, default=2e-5, help="time step, s (default 2e-5)")
    parser.add_argument("--drag", type=float, default=2.0, help="viscous damping rate, 1/s (default 2)")
    parser.add_argument("--contact-stiffness", type=float, default=None,
                        help="Hertz constant, N/m^1.5 (default: NdFeB / 1000, which allows dt = 2e-5 s)")
    parser.add_argument("--seed-tilt", type=float, default=0.01, help="lean of each new sphere, rad (default 0.01)")
    parser.add_argument("--buckled-deflection", type=float, default=2.0,
                        help="sideways tip displacement, in radii, that counts as buckled (default 2)")
    parser.add_argument("--platform", default="CPU", help="OpenMM platform (default CPU)")
    parser.add_argument("--out", type=Path, required=True, help="output directory")


def _add_sphere(assembly, seed_tilt):
    """Positions, directions, velocities and spins with one more sphere on top, touching, leaned by ``seed_tilt``."""
    x, u = assembly.positions, assembly.directions
    bond = x[-1] - x[-2]
    bond /= np.linalg.norm(bond)
    c, s = math.cos(seed_tilt), math.sin(seed_tilt)
    # Lean the bond towards +x in the xz plane.
    leaned = np.array([c * bond[0] + s * bond[2], bond[1], -s * bond[0] + c * bond[2]])
    new_x = x[-1] + 2.0 * assembly.radius * leaned
    return (np.vstack([x, new_x]), np.vstack([u, leaned]),
            np.vstack([assembly.velocities, assembly.velocities[-1]]),
            np.vstack([assembly.angular_velocities, assembly.angular_velocities[-1]]))


def _static_overlap(column, n, k):
    """Mean Hertz overlap (m) of the contacts of a straight ``n`` column: ``delta = (F / k)^(2/3)``.

    ``F`` across contact ``l`` sums the head-to-tail pair forces ``6 k_d / r^4`` of all pairs straddling it plus
    the weight above; the contact law is shifted by the mean overlap so that loaded centres stay ~2a apart
    (a 1000x softer contact would otherwise overlap by ~3 % of a diameter and shorten the column).
    """
    units = column.units
    i, j = np.triu_indices(n, 1)
    pair = 6.0 * units.dipole_prefactor / (2.0 * column.radius * (j - i)) ** 4
    forces = [pair[(i < l) & (l <= j)].sum() + (n - l) * units.mass * column.gravity for l in range(1, n)]
    return float(np.mean((np.asarray(forces) / k) ** (2.0 / 3.0)))


def _reproject(state, spacing):
    """Centres rebuilt along the current bond directions at exactly ``spacing`` (m), from the clamped sphere."""
    bonds = np.diff(state.positions, axis=0)
    bonds /= np.linalg.norm(bonds, axis=1, keepdims=True)
    return np.vstack([state.positions[:1], state.positions[0] + np.cumsum(spacing * bonds, axis=0)])


def grow(column, start, max_n, time_per_sphere, dt, drag, contact_stiffness, seed_tilt, buckled_deflection,
         platform="CPU", samples=50, log=print):
    """Grow ``column`` from ``start`` spheres until it buckles; returns the per-N history (list of dicts)."""
    from omm_magnets.engine import SphereAssembly, build_magnet_system, create_simulation
    from omm_magnets.units import hertz_stiffness

    a = column.radius
    k = hertz_stiffness(a) / 1000.0 if contact_stiffness is None else contact_stiffness
    assembly = column.assembly(tilt=0.0, n_spheres=start)
    # Seed the first column like every later sphere: lean its top sphere.
    positions, directions, velocities, spins = _add_sphere(
        SphereAssembly(assembly.positions[:-1], assembly.directions[:-1], a, column.remanence, column.density,
                       clamped=(0,)), seed_tilt)
    history = []
    steps_per_sample = max(1, int(round(time_per_sphere / dt / samples)))
    for n in range(start, max_n + 1):
        assembly = SphereAssembly(positions, directions, a, column.remanence, column.density,
                                  velocities=velocities, angular_velocities=spins, clamped=(0,))
        msys = build_magnet_system(assembly, dipoles=True, contact="hertz", contact_stiffness=k,
                                   contact_offset=_static_overlap(column, n, k),
                                   gravity=column.gravity, drag=drag, scene=SCENE)
        sim = create_simulation(msys, dt=dt, platform=platform)
        tip, clock = [], time.perf_counter()
        for _ in range(samples):
            sim.step(steps_per_sample)
            state = msys.read_state(sim.context)
            tip.append(float(np.hypot(*state.positions[-1, :2]) / a))
            if not np.all(np.isfinite(state.positions)):
                raise RuntimeError(f"integration diverged at N = {n}")
            if tip[-1] > buckled_deflection:
                break
        buckled = tip[-1] > buckled_deflection
        history.append({"n": n, "buckled": buckled, "tip_deflection_a": tip, "final_tip_deflection_a": tip[-1],
                        "simulated_time_s": len(tip) * steps_per_sample * dt,
                        "wall_s": time.perf_counter() - clock})
        log(f"N = {n:2d}: tip {tip[-1]:.3g} a after {history[-1]['simulated_time_s']:.3g} s -> "
            f"{'BUCKLES' if buckled else 'stands'} ({history[-1]['wall_s']:.1f} s wall)")
        if buckled:
            return history, state
        # The soft contacts leave spacings a fraction of a percent off 2a; put the spheres back exactly in touch
        # (the assembly refuses overlaps) before adding the next one.
        state.positions = _reproject(state, 2.0 * a * (1.0 + 2e-6))
        positions, directions, velocities, spins = _add_sphere(state, seed_tilt)
    return history, state


def main(args) -> int:
    from omm_magnets.analysis.buckling import critical_g
    from omm_magnets.systems.column import MagneticColumn

    require(2 <= args.start <= args.max_n, "--start", f"an integer in [2, --max-n = {args.max_n}]", args.start)
    for name in ("time_per_sphere", "dt", "buckled_deflection", "seed_tilt"):
        value = getattr(args, name)
        require(math.isfinite(value) and value > 0, f"--{name.replace('_', '-')}", "a finite number > 0", value)
    require(math.isfinite(args.drag) and args.drag >= 0, "--drag", "a finite rate >= 0 (1/s)", args.drag)
    column = MagneticColumn(args.max_n, args.radius, args.remanence, args.density, args.gravity)
    history, final = grow(column, args.start, args.max_n, args.time_per_sphere, args.dt, args.drag,
                          args.contact_stiffness, args.seed_tilt, args.buckled_deflection, args.platform)
    exact_stands = max([n for n in range(2, args.max_n + 1) if column.G < critical_g(n).g_c], default=None)
    buckled_at = history[-1]["n"] if history[-1]["buckled"] else None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {"scene": SCENE, "parameters": {**column.describe(), **{k: (str(v) if isinstance(v, Path) else v)
                                                                     for k, v in vars(args).items()
                                                                     if k != "func"}},
               "buckled_at_n": buckled_at, "exact_largest_standing_n": exact_stands,
               "paper_N_c": column.paper_critical_n(), "history": history,
               "final_positions_m": final.positions.tolist(), "final_directions": final.directions.tolist()}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"G = {column.G:.4g}: dynamics buckles at N = {buckled_at}; exact linear stability: stands up to "
          f"N = {exact_stands}; paper N_c = {column.paper_critical_n():.2f}")
    print(f"wrote {out / 'summary.json'}")
    return 0
