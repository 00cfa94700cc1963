"""Scene ``column-growth``: the dynamic version of figure 2a. Spheres are added one at a time on top of a standing
column (gravity, Hertz contacts, all-pairs dipoles, drag damping, clamped base) until the column buckles.

Each new sphere is set on the top sphere, touching it, along the top bond's direction leaned by ``--seed-tilt``
towards +x (a perfectly straight column would stay up at any N by symmetry), its dipole along that bond. The column
then evolves for ``--time-per-sphere``; it has buckled when the top centre has moved sideways by more than
``--buckled-deflection`` radii. The reported N is compared with the exact linear-stability threshold
(:func:`omm_magnets.theory.buckling.critical_g`) and the paper's ``0.4817 G^(-1/3)``.

Each length is decided by the measured growth rate of the tip deflection, not by whether it fell in time: past
``G_c`` the buckling mode grows as ``exp(sigma t)`` with ``sigma`` -> 0 at threshold, so a column just past it
may not fall within ``--time-per-sphere``. ``exp(sigma t)`` is fitted to the tip deflection (least squares on
its logarithm, after the first :data:`TRANSIENT_FRACTION` of the stage and while the tip is below
:data:`LINEAR_DEFLECTION` radii, the linear regime) and compared with the eigenvalue of linear stability
(:func:`omm_magnets.theory.buckling.growth_rate`, with the run's drag). A length is *unstable* when it fell
(tip past ``--buckled-deflection``) or its tip grew more than e-fold over the fit window at a positive rate;
*stands* when the fitted rate is negative or the tip ends below its starting lean; otherwise *undecided*, with the time it would need. The growth stops
at the first unstable length.

Outputs in ``--out``: ``stages/nNN.h5`` (one trajectory per column length, loadable by ``mdtraj.load``),
``growth.gif`` (the whole growth, side view), ``tip_deflection.png`` and ``summary.json``;
``omm-magnets analyze DIR`` rebuilds the summary from the stage trajectories alone; ``omm-magnets run column-growth
--resume DIR`` continues a stopped growth (:func:`grow`), bit for bit as if it had not stopped.
"""
from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from omm_magnets.analysis.animation import animate_trajectory
from omm_magnets.arguments import (add_engine_arguments, add_output_arguments, add_sphere_arguments, bounded,
                                   engine_options, resolve_time_step)
from omm_magnets.assembly import SphereAssembly
from omm_magnets.engine import create_simulation
from omm_magnets.errors import InputError, require
from omm_magnets.checkpoint import (CHECKPOINT_SUFFIX, RunOptions, checkpoint_path, read_checkpoint,
                                    run_options_of)
from omm_magnets.simulation import (RunInterrupted, integrate, prepare_output_directory, restore_finished,
                                    write_json)
from omm_magnets.validation import damping_rate, sphere_count, work
from omm_magnets.systems.column import MagneticColumn
from omm_magnets.systems.scene import scene_of_trajectory
from omm_magnets.theory.buckling import critical_g, growth_rate
from omm_magnets.trajectory import load_trajectory

SCENE = "column-growth"
#: The start of each stage (this fraction of it) is the new sphere settling: left out of the growth fit.
TRANSIENT_FRACTION = 0.3
#: Tip deflections (radii) below this are in the linear regime where the mode grows as exp(sigma t).
LINEAR_DEFLECTION = 1.0


#: Tip samples (frames) of one stage.
STAGE_SAMPLES = 50


def add_arguments(parser) -> None:
    add_sphere_arguments(parser, radius=4e-3)
    parser.add_argument("--gravity", type=bounded(unit="m/s^2"), default=9.81, help="gravity along -z, m/s^2 (default 9.81)")
    parser.add_argument("--start", type=bounded(int, 2, low_inclusive=True), default=4,
                        help="spheres in the first column, clamped one included (>= 2; default 4)")
    parser.add_argument("--max-n", type=bounded(int, 2, low_inclusive=True), default=30,
                        help="give up after this many spheres (default 30)")
    parser.add_argument("--time-per-sphere", type=bounded(unit="s"), default=1.5,
                        help="simulated time per sphere, s (default 1.5)")
    parser.add_argument("--drag", type=bounded(low=0, low_inclusive=True, unit="1/s"), default=2.0,
                        help="viscous damping rate, 1/s (default 2)")
    parser.add_argument("--seed-tilt", type=bounded(unit="rad"), default=0.01,
                        help="lean of each new sphere, rad (default 0.01)")
    parser.add_argument("--buckled-deflection", type=bounded(), default=2.0,
                        help="sideways tip displacement, in radii, that counts as buckled (default 2)")
    add_engine_arguments(parser, dipole_engine=False)
    add_output_arguments(parser, report_interval=False, pictures="DIR/tip_deflection.png and DIR/growth.gif")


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


def _reproject(state, spacing):
    """Centres rebuilt along the current bond directions at exactly ``spacing`` (m), from the clamped sphere."""
    bonds = np.diff(state.positions, axis=0)
    bonds /= np.linalg.norm(bonds, axis=1, keepdims=True)
    return np.vstack([state.positions[:1], state.positions[0] + np.cumsum(spacing * bonds, axis=0)])


def tip_deflection(positions, radius):
    """Sideways distance of the top sphere from the clamp's vertical, in radii, per frame (positions (f, n, 3))."""
    positions = np.asarray(positions)
    return np.hypot(positions[:, -1, 0] - positions[:, 0, 0], positions[:, -1, 1] - positions[:, 0, 1]) / radius


def fitted_growth_rate(times, tip, transient_fraction=TRANSIENT_FRACTION, linear=LINEAR_DEFLECTION):
    """``(sigma, t_start, t_end)``: the rate (1/s) of ``tip ~ exp(sigma t)`` fitted by least squares to ``log tip``
    over the samples after ``transient_fraction`` of the stage with ``tip < linear``; ``(None, ...)`` when fewer
    than 4 samples qualify (a column that fell within a few samples: its fall decides it)."""
    times, tip = np.asarray(times, float), np.asarray(tip, float)
    window = _fit_window(times, tip, transient_fraction, linear)
    if window.sum() < 4:
        return None, None, None
    sigma = float(np.polyfit(times[window], np.log(tip[window]), 1)[0])
    return sigma, float(times[window][0]), float(times[window][-1])


def _fit_window(times, tip, transient_fraction, linear):
    return (times >= times[0] + transient_fraction * (times[-1] - times[0])) & (tip < linear) & (tip > 0)


def growth_rate_standard_error(times, tip, transient_fraction=TRANSIENT_FRACTION, linear=LINEAR_DEFLECTION):
    """The standard error (1/s) of :func:`fitted_growth_rate`'s sigma, the least-squares slope's from its residuals
    (``scipy.stats.linregress`` over the same samples); None where there is no fit."""
    from scipy.stats import linregress
    times, tip = np.asarray(times, float), np.asarray(tip, float)
    window = _fit_window(times, tip, transient_fraction, linear)
    if window.sum() < 4:
        return None
    return float(linregress(times[window], np.log(tip[window])).stderr)


def stage_verdict(times, tip, buckled_deflection, exact_rate) -> dict:
    """Whether one column length stands, from its tip history: 'unstable' when it fell or its tip grew more than
    e-fold over the fit window at a positive fitted rate, 'stands' when the fitted rate is negative or the tip ends
    below the deflection it started from, otherwise 'undecided' (with the reason); ``exact_rate`` (1/s) is linear
    stability's :func:`growth_rate`."""
    sigma, start, end = fitted_growth_rate(times, tip)
    fell = bool(tip[-1] > buckled_deflection)
    if fell:
        verdict, reason = "unstable", f"the tip passed {buckled_deflection:g} a"
    elif sigma is not None and sigma > 0 and sigma * (end - start) > 1.0:
        verdict, reason = "unstable", (f"the tip grew {math.exp(sigma * (end - start)):.3g}-fold in "
                                       f"{end - start:.3g} s without falling yet")
    elif (sigma is not None and sigma < 0) or tip[-1] < tip[0]:
        # a stable column's tip only rings about the lean it was given (the drag damps it); it never outgrows it
        verdict, reason = "stands", "the tip deflection does not outgrow the new sphere's lean"
    else:
        need = 3.0 / exact_rate if exact_rate > 0 else None
        verdict = "undecided"
        reason = ("the tip grows less than e-fold within the stage" +
                  (f"; linear stability's rate {exact_rate:.3g}/s needs --time-per-sphere >= {need:.3g} s"
                   if need else ""))
    return {"verdict": verdict, "reason": reason, "fell": fell, "final_tip_deflection_a": float(tip[-1]),
            "growth_rate_fit_per_s": sigma, "fit_window_s": [start, end] if sigma is not None else None,
            "growth_rate_linear_stability_per_s": exact_rate}


def _rates_text(decision) -> str:
    fit = decision["growth_rate_fit_per_s"]
    return (f"growth rate fitted {'n/a' if fit is None else f'{fit:+.3g}'}/s, linear stability "
            f"{decision['growth_rate_linear_stability_per_s']:+.3g}/s")


def grow(column, start, max_n, time_per_sphere, dt, seed_tilt, buckled_deflection, stage_directory,
         options=None, samples=None, progress=True, log=print, run_options=None):
    """Grow ``column`` from ``start`` spheres until it buckles, one trajectory per stage in ``stage_directory``.

    Each stage is the scene with ``n`` spheres built on the state of the last one plus a leaned sphere, run by
    :func:`~omm_magnets.simulation.integrate` until the tip passes ``buckled_deflection`` radii or
    ``time_per_sphere`` is up. Returns the paths of the stage trajectories and the final state.

    ``run_options`` (:class:`~omm_magnets.checkpoint.RunOptions`) go to every stage's integration: each stage's
    checkpoint records the command. When they resume ``stage_directory``, the growth is replayed: a stage that
    finished before the stop takes its final state from its checkpoint (:func:`restore_finished`, nothing
    written), the stage that was running resumes from its checkpoint, and the next ones run as new; the stages
    equal an uninterrupted growth's bit for bit (the input of each is the exact final state of the last).
    """
    run_options = run_options if run_options is not None else RunOptions()
    a = column.radius
    samples = STAGE_SAMPLES if samples is None else samples
    assembly = column.assembly(tilt=0.0, n_spheres=start)
    # Seed the first column like every later sphere: lean its top sphere.
    positions, directions, velocities, spins = _add_sphere(
        SphereAssembly(assembly.positions[:-1], assembly.directions[:-1], a, column.remanence, column.density,
                       clamped=(0,)), seed_tilt)
    steps_per_sample = max(1, int(round(time_per_sphere / dt / samples)))
    paths = []
    for n in range(start, max_n + 1):
        stage = dataclasses.replace(column, n=n)
        assembly = SphereAssembly(positions, directions, a, column.remanence, column.density,
                                  velocities=velocities, angular_velocities=spins, clamped=(0,))
        simulation = create_simulation(stage.build(options, assembly=assembly), dt=dt)
        paths.append(stage_directory / f"n{n:03d}.h5")

        def buckled(sim):
            return tip_deflection(sim.magnet_system.read_state(sim.context).positions[None], a)[0] > buckled_deflection

        clock = time.perf_counter()
        metadata = {"buckled_deflection": buckled_deflection, "seed_tilt": seed_tilt, "stage_n": n}
        checkpoint = checkpoint_path(paths[-1])
        stage_steps = samples * steps_per_sample
        finished = False
        if run_options.covers(paths[-1]) and checkpoint.exists():
            finished = read_checkpoint(checkpoint).complete
        if finished:
            restore_finished(simulation, paths[-1], stage_steps, steps_per_sample, metadata)
        else:
            integrate(simulation, stage_steps, paths[-1], steps_per_sample, progress=progress,
                      overwrite=True, description=f"column N={n}", stop=buckled, metadata=metadata,
                      options=run_options, resume=run_options.covers(paths[-1]) and checkpoint.exists())
        state = simulation.magnet_system.read_state(simulation.context)
        stage_frames = load_trajectory(paths[-1])
        decision = stage_verdict(stage_frames.time, tip_deflection(stage_frames.positions, a), buckled_deflection,
                                 growth_rate(n, stage.G, stage.drag * stage.units.time) / stage.units.time)
        log(f"N = {n:2d}: tip {decision['final_tip_deflection_a']:.3g} a after {simulation.time:.3g} s, "
            f"{_rates_text(decision)} -> {decision['verdict'].upper()} ({time.perf_counter() - clock:.1f} s wall)")
        if decision["verdict"] == "unstable":
            break
        # The soft contacts leave spacings a fraction of a percent off 2a; put the spheres back exactly in touch
        # (the assembly refuses overlaps) before adding the next one.
        state.positions = _reproject(state, 2.0 * a * (1.0 + 2e-6))
        positions, directions, velocities, spins = _add_sphere(state, seed_tilt)
    return paths, state


def check_resumable_stages(stages, start, max_n) -> None:
    """Refuse, reading only, a ``stages`` directory that is not one stopped growth: its checkpoints must be of
    the stages ``start, start + 1, ...`` without a gap, verified (:func:`read_checkpoint`), each but the last of
    a finished stage with its trajectory, and no trajectory may follow the next stage to run."""
    stages = Path(stages)
    checkpoints = {_stage_number(path): path for path in stages.glob(f"n*{CHECKPOINT_SUFFIX}")}
    trajectories = {_stage_number(path): path for path in stages.glob("n*.h5")}
    if None in checkpoints or None in trajectories:
        odd = checkpoints.get(None) or trajectories.get(None)
        raise InputError(f"--resume: {odd} is not a stage of a column-growth run (stages are nNNN.h5 and "
                         f"nNNN{CHECKPOINT_SUFFIX}); start the run again with --overwrite")
    numbers = sorted(checkpoints)
    expected = list(range(start, start + len(numbers)))
    if not numbers or numbers != expected or numbers[-1] > max_n:
        raise InputError(f"--resume: the checkpoints in {stages} are of stages {numbers}, not the stages "
                         f"{start}, {start + 1}, ... of this growth (--start {start}, --max-n {max_n}); start the "
                         f"run again with --overwrite")
    for n in numbers:
        chk = read_checkpoint(checkpoints[n])
        if n != numbers[-1] and not chk.complete:
            raise InputError(f"--resume: stage {n} ({checkpoints[n]}) stopped at step {chk.step} of {chk.n_steps}, "
                             f"yet stage {n + 1} began after it; start the run again with --overwrite")
        if n not in trajectories:
            raise InputError(f"--resume: {stages} has the checkpoint of stage {n} but not its trajectory "
                             f"{checkpoints[n].with_suffix('.h5').name}; start the run again with --overwrite")
    beyond = sorted(n for n in trajectories if n > numbers[-1] + 1 or (n == numbers[-1] + 1 and not chk.complete))
    if beyond:
        raise InputError(f"--resume: {trajectories[beyond[0]]} follows the last checkpointed stage {numbers[-1]} "
                         f"of {stages}: the directory is not one growth's; start the run again with --overwrite")


def _stage_number(path):
    """The sphere count of a stage file ``nNNN.h5`` / ``nNNN.checkpoint``, or None."""
    digits = Path(path).stem[1:]
    return int(digits) if digits.isascii() and digits.isdigit() else None


def analyze(directory) -> dict:
    """The growth history, recomputed from the stage trajectories in ``directory/stages``."""
    paths = sorted(Path(directory, "stages").glob("n*.h5"))
    if not paths:
        raise InputError(f"DIR: {directory} has no stages/n*.h5 trajectories of a column-growth run")
    history = []
    for path in paths:
        trajectory = load_trajectory(path)
        stage = scene_of_trajectory(trajectory.parameters)
        threshold = trajectory.parameters["buckled_deflection"]
        tip = tip_deflection(trajectory.positions, trajectory.radius)
        exact = growth_rate(trajectory.n_spheres, stage.G, stage.drag * stage.units.time) / stage.units.time
        history.append({"n": trajectory.n_spheres, **stage_verdict(trajectory.time, tip, threshold, exact),
                        "buckled": bool(tip[-1] > threshold), "simulated_time_s": float(trajectory.time[-1]),
                        "tip_deflection_a": tip.tolist(), "time_s": trajectory.time.tolist()})
    column = scene_of_trajectory(trajectory.parameters)
    exact_stands = max([n for n in range(2, max(40, history[-1]["n"]) + 1) if column.G < critical_g(n).g_c],
                       default=None)
    unstable = [stage["n"] for stage in history if stage["verdict"] == "unstable"]
    return {"scene": SCENE, "G": column.G,
            "buckled_at_n": unstable[0] if unstable else None,
            "fell_at_n": history[-1]["n"] if history[-1]["buckled"] else None,
            "undecided_n": [stage["n"] for stage in history if stage["verdict"] == "undecided"],
            "exact_largest_standing_n": exact_stands, "paper_N_c": column.paper_critical_n(),
            "stages": [str(path.relative_to(directory)) for path in paths], "history": history,
            "final_positions_m": trajectory.positions[-1].tolist(),
            "final_directions": trajectory.directions[-1].tolist()}


def verdict_line(summary, paper_n_c) -> str:
    """The run's conclusion: where the measured growth rates say the column goes unstable, beside linear stability
    (and why they cannot agree, when a length stayed undecided)."""
    exact = summary["exact_largest_standing_n"]
    first = summary["buckled_at_n"]
    text = f"G = {summary['G']:.4g}: "
    if first is None:
        text += f"dynamics: no length unstable up to N = {summary['history'][-1]['n']}"
    else:
        stage = next(s for s in summary["history"] if s["n"] == first)
        text += f"dynamics: unstable from N = {first} ({stage['reason']}; {_rates_text(stage)})"
    text += f"; exact linear stability: stands up to N = {exact}"
    if first is not None and exact is not None:
        if first == exact + 1 and not summary["undecided_n"]:
            text += " (agrees)"
        else:
            text += (f" (DISAGREES: undecided at N = {summary['undecided_n']}, "
                     + "; ".join(s["reason"] for s in summary["history"] if s["verdict"] == "undecided") + ")"
                     if summary["undecided_n"] else " (DISAGREES)")
    return text + f"; paper N_c = {paper_n_c:.2f}"


def tip_figure(summary, out_png) -> None:
    """Tip deflection against time for every column length."""
    fig = Figure(figsize=(6, 4), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for stage in summary["history"]:
        ax.semilogy(stage["time_s"], np.maximum(stage["tip_deflection_a"], 1e-6), label=f"N = {stage['n']}")
    ax.set_xlabel("time since the sphere was added (s)")
    ax.set_ylabel("tip deflection / a")
    ax.set_title(f"G = {summary['G']:.3g}: unstable from N = {summary['buckled_at_n']} (fitted growth), "
                 f"exact: stands up to {summary['exact_largest_standing_n']}", fontsize=9)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out_png)


def main(args) -> int:
    require(args.start <= args.max_n, "--start", f"an integer in [2, --max-n = {args.max_n}]", args.start)
    sphere_count("--max-n", args.max_n, low=2)
    resolve_time_step(args, MagneticColumn(args.max_n, args.radius, args.remanence, args.density, args.gravity,
                                           contact_stiffness=args.contact_stiffness, drag=args.drag))
    damping_rate("--drag", args.drag, args.dt)
    if args.time_per_sphere < STAGE_SAMPLES * args.dt:
        # a stage samples the tip STAGE_SAMPLES times, a step at least apart: a shorter stage would silently run
        # STAGE_SAMPLES steps instead of the time asked
        raise InputError(f"--time-per-sphere must be >= {STAGE_SAMPLES} x --dt = {STAGE_SAMPLES * args.dt:.3g} s (a "
                         f"stage samples the tip {STAGE_SAMPLES} times, at least one step apart), got "
                         f"{args.time_per_sphere:g}")
    stage_steps = int(round(args.time_per_sphere / args.dt))
    work("--time-per-sphere/--dt", stage_steps * (args.max_n - args.start + 1), args.max_n, args.dt,
         getattr(args, "force", False))
    column = MagneticColumn(args.max_n, args.radius, args.remanence, args.density, args.gravity,
                            contact_stiffness=args.contact_stiffness, drag=args.drag)
    run_options = run_options_of(args)
    if run_options.resume is not None:
        check_resumable_stages(Path(args.out) / "stages", args.start, args.max_n)   # before anything is written
    out = prepare_output_directory(args.out, args.overwrite, run_options)
    (out / "stages").mkdir(exist_ok=True)
    if not run_options.covers(out):
        for stale in (out / "stages").glob("n*.h5"):
            stale.unlink()
    clock = time.perf_counter()
    try:
        paths, _ = grow(column, args.start, args.max_n, args.time_per_sphere, args.dt, args.seed_tilt,
                        args.buckled_deflection, out / "stages", engine_options(args),
                        progress=not args.no_progress, run_options=run_options)
    except RunInterrupted as stopped:
        stopped.directory = out          # the growth resumes from its directory, not from stages/
        raise
    summary = analyze(out)
    summary["timing"] = {"wall_seconds": time.perf_counter() - clock}
    summary["parameters"] = {**column.to_dict(), **{key: (str(value) if isinstance(value, Path) else value)
                                                    for key, value in vars(args).items()
                                                    if key not in ("func", "run_options")}}
    write_json(out / "summary.json", summary)
    if not args.no_pictures:
        tip_figure(summary, out / "tip_deflection.png")
        animate_trajectory(paths, out / "growth.gif", plane="xz", max_frames=40 * len(paths), fps=20,
                           title="column growth")
    print(verdict_line(summary, column.paper_critical_n()))
    pictures = "" if args.no_pictures else f", {out / 'growth.gif'}, {out / 'tip_deflection.png'}"
    print(f"wrote {out / 'summary.json'}{pictures}")
    return 0
