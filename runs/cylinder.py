"""Scene ``cylinder``: a straight chain on a table winds itself onto a seeded helical cylinder (paper section 4b).

``omm-magnets run cylinder --n N [--seed SPHERES] [--straight M] [--radius M] [--remanence T] [--density KG_M3]
[--friction MU] [--restitution E] [--youngs-modulus PA] [--gravity M_S2] [--duration S] [--dt S] --out DIR``
integrates the full 3D rigid-sphere dynamics (dipoles, Hertz contacts, gravity, table, sphere-sphere and table
friction, normal damping at both, the clamp), stops by itself when the cylinder reaches the clamp or has plainly
stalled (no sphere wound for :meth:`CylinderScene.stall_time`), and writes ``DIR/trajectory.h5``,
``DIR/summary.json`` (``results.rolled``, ``results.v_inf_m_s`` +- ``results.v_inf_error_m_s``,
``results.v2_scaled``, ``results.fraction_wound``, the energy budget, and ``theory``) and ``DIR/cylinder.png``.
``omm-magnets analyze DIR`` rebuilds the summary from ``trajectory.h5`` alone.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from omm_magnets.analysis import cylinder as reduce
from omm_magnets.arguments import (add_engine_arguments, add_output_arguments, add_sphere_arguments, bounded,
                                   resolve_time_step)
from omm_magnets.engine import EngineOptions, create_simulation
from omm_magnets.checkpoint import run_options_of
from omm_magnets.errors import require
from omm_magnets.validation import max_sphere_count, work
from omm_magnets.simulation import integrate, prepare_output_directory, write_json
from omm_magnets.systems.cylinder import (DEFAULT_FRICTION, DEFAULT_RESTITUTION, DEFAULT_SOFTENING,
                                          DEFAULT_STRAIGHT, CylinderScene)
from omm_magnets.runs import load_run
from omm_magnets.systems.scene import scene_of_trajectory
from omm_magnets.trajectory import load_trajectory

SCENE = "cylinder"
DEFAULTS = {"n": 12, "duration": 1.0, "frames_per_second": 400}


def add_arguments(parser) -> None:
    parser.add_argument("--n", type=bounded(int, 3, low_inclusive=True), default=DEFAULTS["n"],
                        help=f"spheres per turn of the seed helix (>= 3; default {DEFAULTS['n']})")
    parser.add_argument("--seed", type=bounded(int, 5, low_inclusive=True), default=None,
                        help="spheres in the seed helix (>= N + 2; default 3N)")
    parser.add_argument("--straight", type=bounded(int, 2, low_inclusive=True), default=DEFAULT_STRAIGHT,
                        help=f"spheres in the straight chain, the last one clamped (default {DEFAULT_STRAIGHT})")
    add_sphere_arguments(parser, radius=3e-3)
    parser.add_argument("--friction", type=bounded(float, 0, low_inclusive=True), default=DEFAULT_FRICTION,
                        help=f"Coulomb friction between spheres and at the table (default {DEFAULT_FRICTION})")
    parser.add_argument("--restitution", type=bounded(float, 0, 1, low_inclusive=False), default=DEFAULT_RESTITUTION,
                        help=f"coefficient of restitution, spheres and table, in (0, 1] "
                             f"(default {DEFAULT_RESTITUTION})")
    parser.add_argument("--youngs-modulus", type=bounded(unit="Pa"), default=None,
                        help=f"Young's modulus of the contacts, Pa (default {DEFAULT_SOFTENING:g} x NdFeB's 160 GPa: "
                             f"softened for speed, see docs/cylinder.md)")
    parser.add_argument("--gravity", type=bounded(float, 0, low_inclusive=True, unit="m/s^2"), default=9.81,
                        help="gravitational acceleration, m/s^2 (default 9.81)")
    parser.add_argument("--rolling-resistance", type=bounded(float, 0, low_inclusive=True), default=0.0,
                        help="rolling resistance at the table, lever arm in units of a (default 0: none)")
    parser.add_argument("--no-dissipation", action="store_true",
                        help="no friction and no damping (restitution 1): a conservative run")
    parser.add_argument("--duration", type=bounded(unit="s"), default=DEFAULTS["duration"],
                        help=f"longest simulated time, s; the run stops earlier at the clamp or on a stall "
                             f"(default {DEFAULTS['duration']})")
    parser.add_argument("--contact-model", choices=("full", "native"), default="full",
                        help="'full': sphere-sphere and table friction, damping at spheres and table (default); "
                             "'native': table friction and sphere damping only, on the compiled integrator (fast)")
    parser.add_argument("--stall-time", type=bounded(unit="s"), default=None,
                        help="stop when no sphere was wound for this long, s (default: the scene's, "
                             "CylinderScene.stall_time: 0.23 s for N = 12, a = 3 mm)")
    add_engine_arguments(parser, contact=False)
    add_output_arguments(parser, pictures="DIR/cylinder.png")


def scene_from_args(args) -> CylinderScene:
    return CylinderScene(args.n, args.seed, args.straight, args.radius, args.remanence, args.density, args.friction,
                         args.restitution, args.youngs_modulus, args.gravity, args.rolling_resistance,
                         not args.no_dissipation, contact_model=args.contact_model)


def check_size(args) -> None:
    """Refuse, before the scene is built, more spheres (seed helix and chain) than the all-pairs memory holds."""
    high = max_sphere_count()
    if args.seed is None:
        require(args.n <= (high - args.straight) // 3, "--n",
                f"an integer in [3, {(high - args.straight) // 3}] (the seed helix of 3N spheres and the --straight "
                f"{args.straight} within the {high} spheres of this machine's all-pairs memory)", args.n)
    else:
        require(args.seed + args.straight <= high, "--seed",
                f"an integer in [N + 2, {high - args.straight}] (with the --straight {args.straight}, within the "
                f"{high} spheres of this machine's all-pairs memory)", args.seed)


def main(args) -> int:
    check_size(args)
    scene = scene_from_args(args)
    resolve_time_step(args, scene, rule=lambda: (scene.suggested_dt(), (
        f"0.2 of the cylinder's contact time {scene.contact_time():.3g} s (CylinderScene.suggested_dt; "
        f"docs/stability.md measured a limit 4.9-7.5x the contact rule for this scene)")))
    summary = run_cylinder(scene, args.out, args.duration, args.dt, EngineOptions(
        args.platform, args.precision, args.dipole_engine), args.report_interval, progress=not args.no_progress,
        overwrite=args.overwrite, pictures=not args.no_pictures, stall_time=args.stall_time,
        run_options=run_options_of(args))
    r, t, timing = summary["results"], summary["theory"], summary["timing"]
    state = "rolled" if r["rolled"] else "did not roll"
    print(f"cylinder N = {scene.n}, P = {scene.seed}, M = {scene.straight} (a = {scene.radius * 1e3:g} mm, "
          f"B = {scene.remanence:g} T, mu = {scene.friction:g}, e = {scene.restitution:g}, "
          f"E = {scene.youngs_modulus:.3g} Pa): {state}; {r['spheres_wound']} of {scene.straight} chain spheres "
          f"wound in {summary['duration_s']:.3g} s ({r['ending']})")
    if r["v_inf_m_s"] is not None:
        print(f"v_inf = {r['v_inf_m_s']:.4g} +- {r['v_inf_error_m_s']:.2g} m/s, v^2 mu0 rho/B^2 = "
              f"{r['v2_scaled']:.4g}   paper eq. 4.5: {t['v2_scaled_paper']:.4g}, with its efficiency: "
              f"{t['v2_scaled_paper_efficiency']:.4g}, exact energetics: {t['v2_scaled_exact_energetics']:.4g}")
    budget = r["energy_budget"]
    closure = ("" if budget["closure_relative"] is None else
               f" (the mechanisms account for it to {100 * budget['closure_relative']:.2g} % of the release)")
    print(f"energy: magnetic released {budget['magnetic_released_J']:.4g} J, kinetic "
          f"{budget['kinetic_J']:.3g} J, dissipated {budget['dissipated_total_J']:.4g} J{closure}")
    print(f"{timing['steps']} steps in {timing['wall_seconds']:.1f} s ({timing['steps_per_second']:.0f} steps/s); "
          f"wrote {Path(args.out) / 'trajectory.h5'}, {Path(args.out) / 'summary.json'}"
          + ("" if args.no_pictures else ", cylinder.png"))
    return 0


# --------------------------------------------------------------------------------------------------- running
def wound_now(simulation, scene) -> int:
    """Spheres wound in the current state (one frame of :func:`omm_magnets.analysis.cylinder.wound_mask`)."""
    x = simulation.context.getState(getPositions=True).getPositions(asNumpy=True)._value[:scene.n_spheres] * 1e-3
    return int(reduce.wound_count(reduce.wound_mask(x[None], scene.radius, scene.seed,
                                                    join_tolerance(scene)))[0])


def join_tolerance(scene) -> float:
    """Relative tolerance of a join: the contact law's reach (``2a + offset``) plus 1e-4 of the diameter."""
    return scene.contact_offset / (2 * scene.radius) + reduce.JOIN_TOLERANCE


class StopRule:
    """Stop when the front is within two spheres of the clamp, or when no sphere was wound for ``stall_time``."""

    def __init__(self, scene, stall_time=None):
        self.scene = scene
        self.stall_time = stall_time or scene.stall_time()
        self.best, self.since = -1, 0.0
        self.reason = "duration reached"

    def __call__(self, simulation) -> bool:
        count, now = wound_now(simulation, self.scene), simulation.time
        if count > self.best:
            self.best, self.since = count, now
        if count >= self.scene.n_spheres - 2:
            self.reason = "reached the clamp"
            return True
        if now - self.since >= self.stall_time:
            self.reason = "stalled"
            return True
        return False


def run_cylinder(scene, out, duration=DEFAULTS["duration"], dt=None, options=None, report_interval=None,
                 progress=True, overwrite=False, pictures=False, stall_time=None, run_options=None) -> dict:
    """Integrate ``scene`` for at most ``duration`` s into ``out/trajectory.h5``; return the summary (with
    ``results.stop_rule``: why the run ended, as the stop rule saw it)."""
    dt = dt or scene.suggested_dt()
    n_steps = max(1, int(math.ceil(duration / dt)))
    if not (run_options is not None and run_options.resume is not None):     # before anything is built or written
        work("--duration/--dt", n_steps, scene.n_spheres, dt, run_options is not None and run_options.force)
    interval = report_interval or max(1, int(round(1.0 / (DEFAULTS["frames_per_second"] * dt))))
    simulation = create_simulation(scene.build(options or EngineOptions()), dt=dt)
    out = prepare_output_directory(out, overwrite, run_options)
    rule = StopRule(scene, stall_time)
    integrate(simulation, n_steps, trajectory=out / "trajectory.h5", report_interval=interval, progress=progress,
              overwrite=overwrite, description=f"cylinder N={scene.n}", stop=rule, options=run_options,
              metadata={"duration": duration, "report_interval": interval, "n_steps": n_steps,
                        "stall_time": rule.stall_time})
    summary = analyze(out)
    summary["results"]["stop_rule"] = rule.reason
    write_json(out / "summary.json", summary)
    if pictures:
        draw_pictures(out, summary)
    return summary


# -------------------------------------------------------------------------------------------------- analysis
def dissipation_by_mechanism(trajectory, scene, dt, stride, iterations=4) -> dict:
    """Cumulative energy (J) removed by each dissipative term, reconstructed from the frames.

    The integrator's dissipative kick acts at mid-step: ``v_2 = v_1 + dt F_d(v_1, x_mid)/m`` with
    ``F_d = sum_k F_k`` over the mechanisms; then ``x_end = x_mid + dt v_2 / 2`` and
    ``v_end = v_2 + dt F_c(x_end) / (2m)``. From a frame (``x_end, v_end``, and the conservative forces ``F_c``
    evaluated there) this recovers ``v_2``, ``x_mid`` and, by fixed-point iteration, ``v_1``; the kick's kinetic
    energy change ``dt F_d.v_1 + dt^2 |F_d|^2 / (2m)`` (and the same with torques) is split exactly into
    ``dt F_k.v_1 + dt^2 F_k.F_d / (2m)`` per mechanism. Frames ``stride`` steps apart are integrated by the
    trapezoid rule, so with ``stride = 1`` the mechanisms add up to the total energy lost to round-off.
    """
    import openmm

    from omm_magnets import units
    from omm_magnets.terms import TermContext

    if trajectory.velocities is None or trajectory.angular_velocities is None or trajectory.directions is None:
        return {}
    assembly = scene.assembly()
    n = scene.n_spheres
    clamped = np.asarray(scene.geometry().clamped)
    free = np.setdiff1d(np.arange(n), clamped)
    mass = units.mass_to_omm(assembly.units.mass)
    inertia = units.mass_to_omm(assembly.units.moment_of_inertia) / units.OMM_LENGTH**2
    h = units.time_to_omm(dt)
    reference = openmm.Platform.getPlatformByName("Reference")

    def context_of(forces):
        system = openmm.System()
        for _ in range(3 * n):
            system.addParticle(1.0)
        for force in forces:
            system.addForce(force)
        context = openmm.Context(system, openmm.VerletIntegrator(1.0), reference)
        if "dt_friction" in context.getParameters():
            context.setParameter("dt_friction", h)
        return context

    def evaluate(context, v, w, x):
        context.setPositions(np.concatenate([v, w, x]))
        f = context.getState(getForces=True).getForces(asNumpy=True)._value
        return f[:n], f[n:2 * n]

    terms_context = TermContext(assembly, False, tuple(int(i) for i in clamped))
    mechanisms = {}
    for term in scene.terms():
        if term.kind == "dissipative":
            built = term.forces(terms_context)
            if built:
                mechanisms[term.name] = context_of(built)
    if not mechanisms:
        return {}
    msys = scene.build(EngineOptions(platform="Reference", dipole_engine="custom"))
    full = openmm.Context(msys.system, openmm.VerletIntegrator(1.0), reference)
    groups = set(msys.conservative_groups)
    kick = np.zeros(n, bool)
    kick[free] = True
    per_step = {name: np.zeros(trajectory.n_frames) for name in mechanisms}
    for f in range(trajectory.n_frames):
        x_end = units.length_to_omm(trajectory.positions[f])
        v_end = trajectory.velocities[f] / units.OMM_VELOCITY
        w_end = trajectory.angular_velocities[f] * units.OMM_TIME
        full.setPositions(np.concatenate([x_end, trajectory.directions[f]]
                                         + ([x_end] if msys.system.getNumParticles() > 2 * n else [])))
        fc = full.getState(getForces=True, groups=groups).getForces(asNumpy=True)._value
        torque_c = np.cross(trajectory.directions[f], fc[n:2 * n])
        v2 = v_end - 0.5 * h * fc[:n] / mass * kick[:, None]
        w2 = w_end - 0.5 * h * torque_c / inertia * kick[:, None]
        x_mid = x_end - 0.5 * h * v2
        v1, w1 = v2.copy(), w2.copy()
        for _ in range(iterations):
            parts = {name: evaluate(context, v1, w1, x_mid) for name, context in mechanisms.items()}
            force = sum(p[0] for p in parts.values()) * kick[:, None]
            torque = sum(p[1] for p in parts.values()) * kick[:, None]
            v1, w1 = v2 - h * force / mass, w2 - h * torque / inertia
        for name, (fk, tk) in parts.items():
            fk, tk = fk * kick[:, None], tk * kick[:, None]
            work = h * (np.sum(fk * v1) + np.sum(tk * w1)) + 0.5 * h**2 * (np.sum(fk * force) / mass
                                                                            + np.sum(tk * torque) / inertia)
            per_step[name][f] = -units.energy_from_omm(work)
    # Frame 0 is the initial state (no kick before it); frame f > 0 closes the step that ends at it.
    result = {}
    for name, values in per_step.items():
        values[0] = values[1] if len(values) > 1 else 0.0
        result[name] = np.concatenate([[0.0], np.cumsum(0.5 * (values[1:] + values[:-1]) * stride)]) \
            if stride > 1 else np.concatenate([[0.0], np.cumsum(values[1:])])
    return result


def analyze(directory, mechanisms: bool = True) -> dict:
    """Rebuild the run's summary from ``directory/trajectory.h5`` alone."""
    trajectory, scene, timing = load_run(directory)
    parameters = trajectory.parameters
    predicted = scene.theory()
    times, x = trajectory.time, trajectory.positions
    wound = reduce.wound_mask(x, scene.radius, scene.seed, join_tolerance(scene))
    # The front as a running maximum: a wound sphere knocked loose for a frame (and the crowding at the clamp at
    # the end) must not move the cylinder's centroid set back and forth; a cylinder does not unwind here.
    count = np.maximum.accumulate(reduce.wound_count(wound))
    geometry = scene.geometry()
    rolling = reduce.rolling_directions(geometry.axis_direction[None])[0]
    axis_position = reduce.axis_positions(x, count, scene.n, rolling=rolling)
    path = reduce.path_positions(x, count)
    velocity = reduce.terminal_velocity(times, path, count, scene.radius, scene.seed, scene.straight)
    along_initial = reduce.terminal_velocity(times, axis_position, count, scene.radius, scene.seed, scene.straight)
    rolled = reduce.rolled(count, scene.seed, scene.n)
    stalled = reduce.stalled(times, count, parameters.get("stall_time") or scene.stall_time())
    reached = reduce.reached_clamp(count, scene.n_spheres)
    dt = parameters.get("dt")
    stride = parameters.get("report_interval", 1)
    dissipated = dissipation_by_mechanism(trajectory, scene, dt, stride) if mechanisms and dt else {}
    budget = reduce.energy_budget(trajectory.energies, dissipated)
    last = {name: float(value[-1]) for name, value in budget.items() if isinstance(value, np.ndarray)}
    released = last["magnetic_released"]
    energy = {
        "magnetic_released_J": released,
        "kinetic_J": last["kinetic_translational"] + last["kinetic_rotational"],
        "kinetic_translational_J": last["kinetic_translational"],
        "kinetic_rotational_J": last["kinetic_rotational"],
        "potential_gravity_J": last["potential_gravity"],
        "elastic_J": last["elastic"],
        "dissipated_total_J": last["dissipated_total"],
        **{f"{name}_J": value for name, value in last.items() if name.startswith("dissipated_")
           and name != "dissipated_total"},
        "unattributed_J": last.get("unattributed"),
        # With frames many steps apart the per-mechanism estimate misses impacts shorter than the frame spacing;
        # its shares are still the best split of the exact total (dissipated_total_J).
        **{f"share_{name}": last[f"dissipated_{name}"] / sum(last[f"dissipated_{m}"] for m in dissipated)
           for name in dissipated if sum(last[f"dissipated_{m}"] for m in dissipated) > 0},
        "closure_relative": budget.get("closure_relative"),
        "total_energy_change_relative": float(-last["dissipated_total"] / max(abs(released), 1e-300))
        if not dissipated else None,
        "method": "released = U_dip(0) - U_dip(t) = kinetic + gravity + elastic + dissipated; dissipated_total from "
                  "the total energy; each mechanism from its own impulse at every frame (trapezoid in time)",
    }
    v_inf = velocity.v_inf if velocity is not None and rolled else None
    unit = predicted["velocity_unit_m_s"]
    results = {
        "rolled": rolled,
        "stalled": stalled,
        "reached_clamp": reached,
        "ending": "reached the clamp" if reached else ("stalled" if stalled else "duration reached"),
        "spheres_wound": int(count[-1] - scene.seed),
        "fraction_wound": float((count[-1] - scene.seed) / scene.straight),
        "v_inf_m_s": v_inf,
        "v_inf_error_m_s": velocity.v_inf_error if v_inf is not None else None,
        "v2_scaled": (v_inf / unit) ** 2 if v_inf is not None else None,
        "v2_scaled_error": 2 * v_inf * velocity.v_inf_error / unit**2 if v_inf is not None else None,
        "v_inf_extrapolated_m_s": velocity.v_inf_extrapolated if v_inf is not None else None,
        "consumption_speed_m_s": velocity.consumption_speed if velocity is not None else None,
        "v_along_initial_rolling_direction_m_s": along_initial.v_inf if along_initial is not None else None,
        "terminal_velocity": velocity.as_dict() if velocity is not None else None,
        "wound_over_time": {"t_s": times[::max(1, len(times) // 200)].tolist(),
                            "spheres": (count[::max(1, len(times) // 200)] - scene.seed).tolist()},
        "energy_budget": energy,
        "wound_by": "contacts: a chain sphere is wound once it touches a sphere two or more places before it "
                    "(the previous turn), analysis/cylinder.py",
        "velocity_by": "slope of the arc length of the wound spheres' (smoothed) horizontal centroid path over the "
                       "steady window (a quarter to 90 % of the chain wound); error: half the difference of the "
                       "two halves' slopes and the fit error",
    }
    return {"scene": SCENE, "parameters": parameters, "frames": trajectory.n_frames,
            "duration_s": float(times[-1] - times[0]), "results": results, "theory": predicted, "timing": timing}


def draw_pictures(out, summary) -> None:
    """``out/cylinder.png``: spheres wound against time, and the final state seen from above and from the side."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trajectory = load_trajectory(Path(out) / "trajectory.h5")
    scene = scene_of_trajectory(trajectory.parameters)
    a = scene.radius
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    w = summary["results"]["wound_over_time"]
    axes[0].plot(w["t_s"], w["spheres"], "k-")
    axes[0].set_xlabel("t (s)")
    axes[0].set_ylabel("chain spheres wound")
    axes[0].set_title(f"N = {scene.n}: " + ("rolled" if summary["results"]["rolled"] else "did not roll"))
    x = trajectory.positions[-1] / a
    wound = np.arange(scene.n_spheres) < scene.seed + summary["results"]["spheres_wound"]
    for ax, (i, j, label) in zip(axes[1:], ((0, 1, "y / a"), (0, 2, "z / a"))):
        ax.scatter(x[~wound, i], x[~wound, j], s=12, c="tab:blue", label="chain")
        ax.scatter(x[wound, i], x[wound, j], s=12, c="tab:red", label="cylinder")
        ax.set_aspect("equal")
        ax.set_xlabel("x / a")
        ax.set_ylabel(label)
    axes[1].legend(loc="best", fontsize=8)
    axes[1].set_title(f"t = {trajectory.time[-1]:.3g} s, top view")
    axes[2].set_title("side view")
    fig.tight_layout()
    fig.savefig(Path(out) / "cylinder.png", dpi=110)
    plt.close(fig)
