"""Scene ``cylinder``: a straight chain on a table winds itself onto a seeded helical cylinder (paper section 4b).

``omm-magnets run cylinder --n N [--seed SPHERES] [--straight M] [--radius M] [--remanence T] [--density KG_M3]
[--friction MU] [--restitution E] [--youngs-modulus PA] [--gravity M_S2] [--duration S] [--dt S]
[--perturbation SPEED [--position-jitter M] --start K] [--no-relaxation] --out DIR``
integrates the full 3D rigid-sphere dynamics (dipoles, gravity, the clamp, and the DEM contact of
:mod:`omm_magnets.granular` at every touching pair and the table: Hertz, restitution damping, Mindlin tangential
springs with per-contact history, Coulomb friction), after relaxing the start to rest (:func:`relaxed_start`; not
with ``--no-relaxation``) and perturbing it (random stream ``K``, :func:`omm_magnets.assembly.perturbed`); it stops
by itself when the cylinder reaches the clamp or has stalled (:class:`StopRule`), and writes ``DIR/trajectory.h5``,
``DIR/summary.json`` (``results.rolled``, ``results.v_inf_m_s`` +- ``results.v_inf_error_m_s``,
``results.v2_scaled``, ``results.fraction_wound``, the energy budget, and ``theory``) and ``DIR/cylinder.png``.
``omm-magnets analyze DIR`` rebuilds the summary from ``trajectory.h5`` alone.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from omm_magnets.analysis import cylinder as reduce
from omm_magnets.analysis.dissipation import dissipation_by_mechanism
from omm_magnets.arguments import (add_engine_arguments, add_output_arguments, add_perturbation_arguments,
                                   add_sphere_arguments, bounded, engine_options, perturb_start, perturbation_of,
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
    parser.add_argument("--no-dissipation", action="store_true",
                        help="no friction and no damping (restitution 1): a conservative run")
    parser.add_argument("--duration", type=bounded(unit="s"), default=DEFAULTS["duration"],
                        help=f"longest simulated time, s; the run stops earlier at the clamp or on a stall "
                             f"(default {DEFAULTS['duration']})")
    parser.add_argument("--stall-time", type=bounded(unit="s"), default=None,
                        help="stop when no sphere was wound for this long and the assembly has been at rest for a "
                             "quarter of it, s (default: the scene's, CylinderScene.stall_time: 0.23 s for N = 12, "
                             "a = 3 mm); runs without dissipation never stop on a stall")
    parser.add_argument("--no-relaxation", action="store_true",
                        help="start from the geometry at exactly 2a (every contact unloaded, not at rest under its "
                             "loads), as benchmarks/lammps_cylinder.py does, instead of relaxing it first")
    add_perturbation_arguments(parser)
    add_engine_arguments(parser, contact=False)
    add_output_arguments(parser, pictures="DIR/cylinder.png")


def scene_from_args(args) -> CylinderScene:
    return CylinderScene(args.n, args.seed, args.straight, args.radius, args.remanence, args.density, args.friction,
                         args.restitution, args.youngs_modulus, args.gravity, not args.no_dissipation)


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
        f"{scene.suggested_dt() / scene.contact_time():.2g} of the cylinder's contact time "
        f"{scene.contact_time():.3g} s (CylinderScene.suggested_dt: 0.1 with the DEM contact, whose explicit "
        f"tangential damping gains energy from 0.2; 0.2 without dissipation)")))
    summary = run_cylinder(scene, args.out, args.duration, args.dt, engine_options(args), args.report_interval,
                           progress=not args.no_progress, overwrite=args.overwrite, pictures=not args.no_pictures,
                           stall_time=args.stall_time, run_options=run_options_of(args),
                           perturbation=perturbation_of(args, scene.radius), relax=not args.no_relaxation)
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
    print(energy_line(budget))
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
    """Stop at the clamp (the front within two spheres of it), or on a stall.

    A stall is both: no new sphere wound for ``stall_time`` (:meth:`CylinderScene.stall_time`), and the assembly at
    rest (translational kinetic energy below :meth:`CylinderScene.rest_kinetic_energy`) at every check of the last quarter of
    ``stall_time``. A seed that waits before it rolls is accelerating from rest, so it is not at rest for that long
    and the rule lets it go on; a seed held by static friction is at rest and stays so (the Mindlin spring does not
    creep). Without dissipation nothing comes to rest and the run goes to its duration or the clamp.
    """

    def __init__(self, scene, stall_time=None):
        self.scene = scene
        self.stall_time = stall_time or scene.stall_time()
        self.rest_energy = scene.rest_kinetic_energy()
        self.best, self.since = -1, 0.0
        self.rest_since = None
        self.reason = "duration reached"

    def observe(self, count: int, now: float, kinetic: float) -> bool:
        """One check: ``count`` spheres wound at ``now`` (s) with kinetic energy ``kinetic`` (J); True to stop."""
        if count > self.best:
            self.best, self.since = count, now
        if count >= self.scene.n_spheres - 2:
            self.reason = "reached the clamp"
            return True
        if kinetic < self.rest_energy:
            self.rest_since = now if self.rest_since is None else self.rest_since
        else:
            self.rest_since = None
        if not self.scene.dissipation or self.rest_since is None:
            return False
        if now - self.since >= self.stall_time and now - self.rest_since >= 0.25 * self.stall_time:
            self.reason = "stalled"
            return True
        return False

    def __call__(self, simulation) -> bool:
        return self.observe(wound_now(simulation, self.scene), simulation.time, kinetic_energy(simulation))


def kinetic_energy(simulation) -> float:
    """Translational kinetic energy of the spheres, J: what the stall rule calls motion.

    Not the rotational part: a chain sphere lifted off the table can spin about its dipole, which is also its
    contact line, and the Mindlin law (like LAMMPS's without a twisting model) has nothing that damps that spin; it
    kept ~1e-6 J against a rest threshold of ~1e-7 J, so a stalled seed never came to rest and ran its full
    duration. A seed that rolls moves its centre, so its translational energy is the part that tells rolling from
    rest."""
    return simulation.magnet_system.kinetic_energies(simulation.context)["kinetic_translational"]


def relaxed_start(scene, options=None, dt=None):
    """The scene's start relaxed to rest: :meth:`CylinderScene.relaxation_time` under a drag of rate
    :meth:`CylinderScene.relaxation_drag` (the clamp held, every other term as in the run), velocities then zeroed.

    The start at exactly ``2a`` has every contact unloaded; the relaxation lets the magnetic and gravitational loads
    compress them, so the run starts from rest with its contacts in equilibrium and no history (tangential springs
    at zero). Returns the relaxed :class:`~omm_magnets.assembly.SphereAssembly`."""
    from omm_magnets.engine import build_system
    from omm_magnets.terms import Drag

    dt = dt or scene.suggested_dt()
    assembly = scene.assembly()
    msys = build_system(assembly, scene.terms() + [Drag(scene.relaxation_drag())], options or EngineOptions(),
                        scene=scene.name)
    simulation = create_simulation(msys, dt=dt)
    simulation.step(max(1, int(math.ceil(scene.relaxation_time() / dt))))
    relaxed = msys.read_state(simulation.context)
    return relaxed.with_state(relaxed.positions, relaxed.directions, np.zeros_like(relaxed.velocities),
                              np.zeros_like(relaxed.angular_velocities))


def run_cylinder(scene, out, duration=DEFAULTS["duration"], dt=None, options=None, report_interval=None,
                 progress=True, overwrite=False, pictures=False, stall_time=None, run_options=None,
                 perturbation=None, relax=True) -> dict:
    """Relax the start (:func:`relaxed_start`; not with ``relax=False``), perturb it (``perturbation``, as
    :func:`omm_magnets.arguments.perturbation_of` gives it; none by default), then integrate ``scene`` for at most
    ``duration`` s into ``out/trajectory.h5``; return the summary (with ``results.stop_rule``: why the run ended, as
    the stop rule saw it). The perturbation and the relaxation are recorded in the run's parameters."""
    dt = dt or scene.suggested_dt()
    options = options or EngineOptions()
    n_steps = max(1, int(math.ceil(duration / dt)))
    if not (run_options is not None and run_options.resume is not None):     # before anything is built or written
        work("--duration/--dt", n_steps, scene.n_spheres, dt, run_options is not None and run_options.force)
    interval = report_interval or max(1, int(round(1.0 / (DEFAULTS["frames_per_second"] * dt))))
    out = prepare_output_directory(out, overwrite, run_options)
    # A resumed run takes its state from the checkpoint: relaxing the start again would be thrown away.
    resuming = run_options is not None and run_options.covers(out / "trajectory.h5")
    perturbation = perturbation or {"speed_m_s": 0.0, "position_jitter_m": 0.0, "start": None, "stream": None}
    start = scene.assembly() if resuming or not relax else relaxed_start(scene, options, dt)
    if not resuming:
        start = perturb_start(start, perturbation)
    simulation = create_simulation(scene.build(options, metadata={
        "relaxation_s": scene.relaxation_time() if relax else 0.0, "perturbation": perturbation},
        assembly=start), dt=dt)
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


def energy_line(budget: dict) -> str:
    """The energy budget in one line, each term printed (J)."""
    closure = ("" if budget.get("closure_relative") is None else
               f"; the mechanisms' sum closes it to {100 * budget['closure_relative']:.2g} %")
    mechanisms = ", ".join(f"{name[len('dissipated_'):-2].replace('_', ' ')} {value:.3g}"
                           for name, value in budget.items()
                           if name.startswith("dissipated_") and name != "dissipated_total_J" and value is not None)
    return (f"energy (J): released: magnetic {budget['magnetic_released_J']:.4g} + elastic "
            f"{-budget['elastic_J']:.3g} + gravitational {-budget['potential_gravity_J']:.3g} = "
            f"kinetic {budget['kinetic_J']:.3g} + dissipated {budget['dissipated_total_J']:.4g}"
            + (f" ({mechanisms})" if mechanisms else "") + closure)


# -------------------------------------------------------------------------------------------------- analysis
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
    kinetic = trajectory.energies.get("kinetic_translational", 0.0)     # the stop rule's motion (kinetic_energy)
    stalled = scene.dissipation and reduce.stalled(times, count, parameters.get("stall_time") or scene.stall_time(),
                                                   kinetic, scene.rest_kinetic_energy())
    reached = reduce.reached_clamp(count, scene.n_spheres)
    dissipated = dissipation_by_mechanism(trajectory.energies) if mechanisms else {}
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
        "tangential_spring_J": float(trajectory.energies["tangential_spring"][-1])
        if "tangential_spring" in trajectory.energies else 0.0,
        "unattributed_J": last.get("unattributed"),
        **{f"share_{name}": last[f"dissipated_{name}"] / sum(last[f"dissipated_{m}"] for m in dissipated)
           for name in dissipated if sum(last[f"dissipated_{m}"] for m in dissipated) > 0},
        "closure_relative": budget.get("closure_relative"),
        "total_energy_change_relative": float(-last["dissipated_total"] / max(abs(released), 1e-300))
        if not dissipated else None,
        "method": "released = U_dip(0) - U_dip(t) = kinetic + gravity + elastic (Hertz, table, tangential springs) "
                  "+ dissipated; dissipated_total from the total energy; each mechanism from the integrator's "
                  "ledger (its exact share of every dissipative kick), analysis/dissipation.py",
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
    # the side view shows the cylinder only (the chain beside it is long and flat: drawn whole at equal aspect,
    # it squashes the cylinder to a few pixels)
    x_wound, z_wound = x[wound, 0], x[wound, 2]
    axes[2].set_xlim(x_wound.min() - 2, x_wound.max() + 2)
    axes[2].set_ylim(min(0.0, z_wound.min() - 1), z_wound.max() + 1.5)
    axes[2].set_title("side view of the cylinder")
    fig.tight_layout()
    fig.savefig(Path(out) / "cylinder.png", dpi=110)
    plt.close(fig)
