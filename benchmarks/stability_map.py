"""Stability map (issue 15): the largest stable time step of every route, by bisection, against the rule.

    python benchmarks/stability_map.py            # full map, ~6-9 min on 2 loaded cores
    python benchmarks/stability_map.py --quick    # N = 12 only, three stiffnesses, mu = 0.5 only: ~1-2 min

Writes ``benchmarks/stability_map.json`` and ``docs/figures/stability_map.png`` (``--out-json``, ``--out-png`` to
change; ``--quick`` writes ``stability_map_quick.json`` / ``.png`` unless told otherwise).

Stable (``omm_magnets.stability.run_trial``): every sampled state finite and the total energy within 10 % of its
initial energy scale (the sum of the magnitudes of the initial energy terms, the bound ``simulation.integrate``
uses): ``|E - E0| <= 0.1 scale`` for conservative scenes, ``E - E0 <= 0.1 scale`` (rise only) for the frictional
ones; an OpenMM error (SHAKE not converging) is unstable. Bisection in log dt to 3 %. Durations per scene below
(``DURATIONS``). Every route runs the native integrator (Reference platform) unless it says custom.

Scenes (all a = 3 mm, B = 1.195 T, rho = 7500 kg/m^3; stiffness as a fraction of the NdFeB Hertz constant):

* ``ring``: RingScene(N, contact_stiffness=f k_NdFeB, contact_offset="auto", amplitude=0.02), Hertz contacts;
  rule ``0.25 sqrt(m / k_lin)`` at the static overlap under the chain load (``auto_time_step(scene)``).
* ``ring-custom``: the same on the CustomIntegrator, one point (N = 12, f = 1e-3): same scheme, same limit.
* ``ring-rattle``: RingScene(N) with no contact force, neighbours held by distance constraints (RATTLE);
  rule ``0.5 a sqrt(mu0 rho)/B``.
* ``drop``: one sphere falling onto the table at v (gravity, Table of k_t = sqrt(2) f k_NdFeB); rule at the
  impact overlap ``(5 m v^2 / (4 k_t))^{2/5}``.
* ``collision``: two spheres (no dipoles) meeting head on at relative speed v; rule at the impact overlap with
  ``m* = m/2``.
* ``cylinder``: the self-rolling cylinder (N = 12, P = 36, M = 80, full dissipative model: pair and table
  friction, contact and table damping) at Young's modulus f x NdFeB, a short stretch from its start; rule at the
  impact overlap of 1 m/s.
* ``friction``: one sphere sliding at 1 m/s on a table with Coulomb friction mu (gravity, static table overlap),
  until it rolls; rule at the static table overlap under the weight.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from omm_magnets import stability, units                                          # noqa: E402
from omm_magnets.assembly import SphereAssembly                                   # noqa: E402
from omm_magnets.engine import EngineOptions, build_system                        # noqa: E402
from omm_magnets.native.integrator import ring_neighbour_constraints              # noqa: E402
from omm_magnets.systems.ring import RingScene                                    # noqa: E402
from omm_magnets.terms import Dipoles, Gravity, HertzContact, PlanarMotion, Table, TableFriction   # noqa: E402

RADIUS, REMANENCE, DENSITY = 3e-3, 1.195, 7500.0
K_NDFEB = units.hertz_stiffness(RADIUS)
#: Fastest cylinder speed measured (docs/cylinder.md: 0.2-0.8 m/s, extrapolated 0.82 at N = 16): 1 m/s bounds it.
SPEEDS = (0.3, 1.0)
#: Durations (what "stable over a stated duration" means here), in each scene's own time scale.
DURATIONS = {
    "ring": "500 sqrt(m/k_lin) of the loaded contact (>= 500 steps at the linear limit; 1/5 of the n = 2 period "
            "at N = 12)",
    "ring-rattle": "100 a sqrt(mu0 rho)/B (0.024 s: about one n = 2 period at N = 12, 1/11 at N = 40)",
    "drop": "from 1 contact duration above the table through the impact and 3 contact durations after "
            "(contact duration 2.94 delta/v)",
    "collision": "as drop: the pair starts 1 contact duration apart, 5 contact durations in all",
    "friction": "1.2 x the Coulomb slip time 2 v0 / (7 mu g) (the sphere ends rolling)",
    "cylinder": "0.005 s (NdFeB), 0.02 s (1e-2), 0.05 s (1e-3) from the start: the chain's first contacts and "
                "impacts, not the terminal speed",
}
OPTIONS = EngineOptions(platform="Reference", integrator="native")


# ---- scenes --------------------------------------------------------------------------------------------------------
def ring_system(n, fraction, integrator="native", rattle=False):
    """(MagnetSystem, constraints mm, duration s, rule dt s, reason) of the pinched ring."""
    scene = RingScene(n, RADIUS, REMANENCE, DENSITY, contact_stiffness=fraction * K_NDFEB, contact_offset="auto",
                      amplitude=0.02)
    options = EngineOptions(platform="Reference", integrator=integrator, dipole_engine="native")
    if rattle:
        assembly = scene.assembly()
        msys = build_system(assembly, [Dipoles(), PlanarMotion()], options, scene="ring-rattle")
        constraints = ring_neighbour_constraints(n, units.length_to_omm(2 * RADIUS))
        rule, reason = stability.auto_time_step(msys, constrained=True)
        return msys, constraints, 100 * stability.magnetic_time(RADIUS, REMANENCE, DENSITY), rule, reason
    msys = scene.build(options)
    rule, reason = stability.auto_time_step(scene)
    return msys, (), 500 * rule / stability.CONTACT_FRACTION, rule, reason


def _contact_duration(delta, speed):
    """Hertz impact duration ``2.94 delta_max / v`` (s)."""
    return 2.94 * delta / speed


def drop_system(fraction, speed):
    """One sphere a contact duration above the table, falling at ``speed`` (m/s)."""
    kt = math.sqrt(2) * fraction * K_NDFEB
    m = units.SphereUnits(RADIUS, REMANENCE, DENSITY).mass
    delta = stability.impact_overlap(m, kt, speed)
    tc = _contact_duration(delta, speed)
    assembly = SphereAssembly(np.array([[0.0, 0.0, RADIUS + speed * tc]]), np.array([[1.0, 0, 0]]), RADIUS,
                              REMANENCE, DENSITY, velocities=np.array([[0.0, 0.0, -speed]]))
    msys = build_system(assembly, [Gravity(9.81), Table(kt)], OPTIONS, scene="drop")
    rule, reason = stability.auto_time_step(msys, speed=speed)
    return msys, (), 5 * tc, rule, reason


def collision_system(fraction, speed):
    """Two spheres (no dipoles) a contact duration apart, meeting head on at relative ``speed`` (m/s)."""
    k = fraction * K_NDFEB
    m = units.SphereUnits(RADIUS, REMANENCE, DENSITY).mass
    delta = stability.impact_overlap(0.5 * m, k, speed)
    tc = _contact_duration(delta, speed)
    gap = speed * tc
    x = np.array([[-(RADIUS + gap / 2), 0, 0], [RADIUS + gap / 2, 0, 0]])
    v = np.array([[speed / 2, 0, 0], [-speed / 2, 0, 0]])
    assembly = SphereAssembly(x, np.array([[1.0, 0, 0], [1.0, 0, 0]]), RADIUS, REMANENCE, DENSITY, velocities=v)
    msys = build_system(assembly, [HertzContact(k)], OPTIONS, scene="collision")
    rule, reason = stability.auto_time_step(msys, speed=speed)
    return msys, (), 5 * tc, rule, reason


def friction_system(fraction, mu, speed=1.0, gravity=9.81):
    """One sphere at its static table overlap sliding at ``speed`` with Coulomb friction ``mu``."""
    kt = math.sqrt(2) * fraction * K_NDFEB
    m = units.SphereUnits(RADIUS, REMANENCE, DENSITY).mass
    delta = stability.static_overlap(m * gravity, kt)
    assembly = SphereAssembly(np.array([[0.0, 0.0, RADIUS - delta]]), np.array([[1.0, 0, 0]]), RADIUS, REMANENCE,
                              DENSITY, velocities=np.array([[speed, 0.0, 0.0]]), allowed_overlap=2 * delta)
    terms = [Gravity(gravity), Table(kt)] + ([TableFriction(mu, kt)] if mu > 0 else [])
    msys = build_system(assembly, terms, OPTIONS, scene="friction")
    rule, reason = stability.auto_time_step(msys)
    slip_time = 2 * speed / (7 * max(mu, 0.1) * gravity)
    return msys, (), 1.2 * slip_time, rule, reason


def cylinder_system(fraction, duration, speed=1.0):
    """The self-rolling cylinder (systems/cylinder.py, N = 12, P = 36, M = 80, full dissipative model, its own
    engine defaults) with Young's modulus ``fraction`` x NdFeB, for a short stretch from its start (``duration``
    s); rule at the impact overlap of ``speed`` (the fastest cylinder, docs/cylinder.md)."""
    from omm_magnets.systems.cylinder import CylinderScene

    scene = CylinderScene(12, youngs_modulus=fraction * units.NDFEB_YOUNG_MODULUS)
    msys = scene.build(EngineOptions(platform="Reference"))
    rule, reason = stability.auto_time_step(scene, speed=speed)
    return msys, (), duration, rule, reason


# ---- the map -------------------------------------------------------------------------------------------------------
def measure(label, builder, *args, speed=None):
    """Bisect the largest stable dt of the scene ``builder(*args)``; print and return one record."""
    msys, constraints, duration, rule, reason = builder(*args)
    t0 = time.process_time()
    result = stability.largest_stable_dt(lambda dt: msys, rule, 4 * rule, duration, distance_constraints=constraints,
                                         speed=speed)
    limit = result["stable"]
    record = {"route": label, "args": [a for a in args], "rule_dt": rule, "reason": reason, "duration_s": duration,
              "max_stable_dt": limit, "first_unstable_dt": result["unstable"],
              "margin": limit / rule if limit else None, "evaluations": len(result["trials"]),
              "diagnosis_past_limit": result["diagnosis"], "cpu_s": time.process_time() - t0,
              "trials": result["trials"]}
    print(f"{label:14s} {str(args):22s} rule {rule:.3g}  limit {limit if limit is None else f'{limit:.3g}'}"
          f"  (unstable {result['unstable']:.3g})  margin {record['margin'] and round(record['margin'], 2)}"
          f"  {record['cpu_s']:.1f} s CPU", flush=True)
    return record


def run(quick=False):
    fractions = (1.0, 1e-2, 1e-4) if quick else (1.0, 1e-1, 1e-2, 1e-3, 1e-4)
    sizes = (12,) if quick else (12, 40)
    mus = (0.5,) if quick else (0.0, 0.1, 0.5, 1.0)
    records = []
    for n in sizes:
        for f in fractions:
            records.append(measure(f"ring N={n}", ring_system, n, f))
        records.append(measure(f"rattle N={n}", lambda n: ring_system(n, 1.0, rattle=True), n))
    records.append(measure("ring-custom N=12", lambda: ring_system(12, 1e-3, integrator="custom")))
    for f in fractions:
        for v in (SPEEDS[-1:] if quick else SPEEDS):
            records.append(measure(f"drop v={v}", drop_system, f, v, speed=v))
            records.append(measure(f"collision v={v}", collision_system, f, v, speed=v))
    for f in ((1.0,) if quick else (1.0, 1e-2)):
        for mu in mus:
            records.append(measure(f"friction f={f}", friction_system, f, mu))
    for f, duration in (((1e-3, 0.02),) if quick else ((1.0, 0.005), (1e-2, 0.02), (1e-3, 0.05))):
        records.append(measure("cylinder N=12", cylinder_system, f, duration, speed=1.0))
    return records


def chart(records, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, axm) = plt.subplots(1, 2, figsize=(13, 5.2), gridspec_kw={"width_ratios": [3, 2]})
    groups = {}
    for r in records:
        if r["route"].startswith(("ring N", "drop", "collision", "cylinder")) or \
                (r["route"].startswith("friction") and r["args"][1] == 0.5):
            groups.setdefault(r["route"].split(" f=")[0] + (" mu=0.5" if "friction" in r["route"] else ""),
                              []).append(r)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for (name, rs), colour in zip(sorted(groups.items()), colours):
        f = [r["args"][1] if name.startswith("ring") else r["args"][0] for r in rs]
        style = dict(marker="s", ms=10, fillstyle="none", lw=2.5) if name.startswith("cylinder") else dict(marker="o")
        ax.loglog(f, [r["max_stable_dt"] for r in rs], "-", color=colour, label=f"{name}: measured", **style)
        ax.loglog(f, [r["rule_dt"] for r in rs], "--", color=colour, alpha=0.7, label=f"{name}: rule")
    rattle = [r for r in records if r["route"].startswith("rattle")]
    for r in rattle:
        ax.axhline(r["max_stable_dt"], color="k", lw=1.2)
    if rattle:
        ax.axhline(rattle[0]["rule_dt"], color="k", ls="--", lw=1)
        ax.text(1.1e-4, rattle[0]["max_stable_dt"] * 1.1, "RATTLE ring, N = " + ", ".join(
            r["route"].split("=")[1] for r in rattle) + ": measured (no contact force)", fontsize=8)
        ax.text(1.1e-4, rattle[0]["rule_dt"] * 0.8, "RATTLE rule 0.5 a sqrt(mu0 rho)/B", fontsize=8)
    ax.set_xlabel("contact stiffness / NdFeB Hertz constant")
    ax.set_ylabel("largest stable dt (s)")
    ax.set_title("max stable dt (solid) and the rule (dashed)")
    ax.legend(fontsize=7, ncol=2, loc="lower left")
    labels = [f"{r['route']} {[round(a, 4) for a in r['args']]}" for r in records if r["margin"]]
    margins = [r["margin"] for r in records if r["margin"]]
    axm.barh(range(len(margins)), margins, color="tab:gray")
    axm.set_yticks(range(len(margins)), labels, fontsize=6)
    axm.axvline(1, color="r", lw=1)
    axm.set_xscale("log")
    axm.set_xlabel("margin = measured limit / rule")
    axm.invert_yaxis()
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N = 12, three stiffnesses, mu = 0.5: ~1-2 min")
    parser.add_argument("--out-json", default=None)
    parser.add_argument("--out-png", default=None)
    args = parser.parse_args(argv)
    suffix = "_quick" if args.quick else ""
    out_json = Path(args.out_json or ROOT / "benchmarks" / f"stability_map{suffix}.json")
    out_png = Path(args.out_png or ROOT / "docs" / "figures" / f"stability_map{suffix}.png")
    start = time.time()
    records = run(args.quick)
    data = {"command": "python benchmarks/stability_map.py" + (" --quick" if args.quick else ""),
            "stable_means": "every sampled state finite and |E - E0| <= 0.1 x the initial energy scale (sum of "
                            "|terms|); for the frictional scenes only E - E0 <= 0.1 scale; an OpenMM error is "
                            "unstable; bisection in log dt to 3 %",
            "durations": DURATIONS, "rules": {"contact": f"{stability.CONTACT_FRACTION} sqrt(m/k_lin)",
                                              "constraint": f"{stability.CONSTRAINT_FRACTION} a sqrt(mu0 rho)/B"},
            "platform": "Reference", "wall_s": time.time() - start,
            "load_average": os.getloadavg(), "records": records}
    out_json.write_text(json.dumps(data, indent=1, default=float) + "\n")
    chart(records, out_png)
    print(f"wrote {out_json} and {out_png} in {time.time() - start:.0f} s")


if __name__ == "__main__":
    main()
