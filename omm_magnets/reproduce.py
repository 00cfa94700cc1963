"""The paper in one command: every figure regenerated, every claim beside the simulated and the exact discrete
number, written to ``DIR/report.html`` and ``DIR/report.md`` (:mod:`omm_magnets.analysis.report`).

Sections follow the paper; each is a function of its output directory that runs its scenes through the sweep
machinery (points already finished in ``DIR`` are reused) and returns its figures with their claims:

* ``confinement`` (section 1, figure 1): ``omm-magnets run confinement`` (N = 25) at the figure's compressions
  against the classical elastica;
* ``growth`` (figure 2a): ``omm-magnets run column-growth`` (a = 2.5 mm), each length decided by the fitted
  growth rate of its tip against linear stability's eigenvalue;
* ``energetics`` (section 2, figure 4): exact sums, no simulation: ``dU_N`` against the paper's asymptote and
  ``ftilde(N)``;
* ``column`` (section 3, figure 5): ``omm-magnets run column`` over N (minimisation) against the exact
  linear-stability threshold ``G_c(N)`` and the paper's ``N_c = 0.4817 G^(-1/3)``;
* ``ring`` (section 4a, figures 6 and 2b): ``omm-magnets run ring`` over N against the discrete normal modes and
  the paper's ``8.944 N^-2``, and the snapshots of a pinched ring every 0.021 s with its animation;
* ``cylinder`` (section 4b, figures 8 and 2c): ``omm-magnets run cylinder`` over N: whether the seed rolls,
  ``v^2 mu0 rho / B^2`` against eq. 4.5, and the roll-up of the largest one as an animation with a still.

``quick`` draws every figure from fewer and shorter points, and says so on each.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import mpmath
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .analysis.report import Claim, ReportFigure, Section, environment, git_commit
from .analysis.report import write_report as write_document
from .errors import InputError
from .runs import scene_modules
from .simulation import write_json
from .sweep import run_sweep
from .ensemble import run_ensemble
from .analysis.cylinder import v2_line
from .theory import energetics
from .theory.buckling import critical_g, critical_g_residual
from .theory.elastica import clamped_elastica_exact
from .theory.ring_modes import ring_normal_modes
from .theory.constants import (EXPERIMENT_CYLINDER_THRESHOLD_N, INFINITE_CHAIN_ENERGY_PER_SPHERE, OMEGA_N2_CONTINUUM,
                               PAPER_ALPHA, PAPER_CYLINDER_THRESHOLD_N, PAPER_PREFACTOR)
from .units import MU0

__all__ = ["Claim", "Section", "ReportFigure", "SECTIONS", "reproduce", "write_report"]


def _fmt(value, digits=5) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return f"{float(value):.{digits}g}"


def _done(records):
    return [r for r in records if r["status"] in ("done", "skipped")]


def _points(records, sweep_out: Path):
    """``(record, its run directory)`` of every finished point, the directory as the sweep lays it out."""
    return [(r, Path(sweep_out) / "points" / r["key"]) for r in _done(records)]


def _engines(records, sweep_out: Path | None = None) -> list:
    """One line per scene: the platform and integrator its runs used, as resolved (``auto`` resolved from the
    first stage's trajectory where the summary keeps only the request)."""
    engines = []
    for record in _done(records):
        parameters = record["summary"].get("parameters") or {}
        if sweep_out is not None and "auto" in (parameters.get("platform"), parameters.get("integrator")):
            from .trajectory import load_trajectory
            stages = sorted((Path(sweep_out) / "points" / record["key"] / "stages").glob("n*.h5"))
            if stages:
                parameters = {**parameters, **{k: v for k, v in load_trajectory(stages[0]).parameters.items()
                                               if k in ("platform", "integrator")}}
        if "platform" in parameters:
            engines.append(f"{record['scene']}: {parameters['platform']} platform, "
                           f"{parameters.get('integrator', '?')} integrator")
    return engines


def _figure(path, draw, size=(5.0, 3.6)) -> Path:
    fig = Figure(figsize=size, dpi=110)
    FigureCanvasAgg(fig)
    draw(fig)
    fig.tight_layout()
    # tight_layout places equal-aspect axes before their aspect shrinks them, which can leave a label a few pixels
    # past the canvas (the tube's 'y / a'); the tight box saves everything drawn
    fig.savefig(path, bbox_inches="tight", pad_inches=0.05)
    return Path(path)


def _readable_log_ticks(ax, which: str = "x") -> None:
    """Label a log axis at 1, 2, 5 x 10^k in plain numbers and leave its minor ticks unlabelled: over less than
    about two decades matplotlib labels every minor tick (3 x 10^0, 4 x 10^0, ...) and the labels overlap."""
    from matplotlib.ticker import LogLocator, NullFormatter, ScalarFormatter

    axis = ax.xaxis if which == "x" else ax.yaxis
    axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    formatter = ScalarFormatter()
    formatter.set_scientific(False)
    axis.set_major_formatter(formatter)
    axis.set_minor_formatter(NullFormatter())


def _threshold_margin(g: float, largest_standing) -> str:
    """Linear stability's answer at whole N with its margin: where ``G`` lies between ``G_c(N + 1)`` and
    ``G_c(N)`` of the largest standing N, and the eigenpairs' residual (the precision of each ``G_c``)."""
    if largest_standing is None:
        return f"linear stability: G = {g:.4g} is above G_c of every N checked"
    n = int(largest_standing)
    stands, buckles = critical_g(n).g_c, critical_g(n + 1).g_c
    residual = max(critical_g_residual(n), critical_g_residual(n + 1))
    return (f"linear stability: G = {g:.4g} lies between G_c({n + 1}) = {buckles:.4g} and G_c({n}) = {stands:.4g} "
            f"({100 * (g / buckles - 1):+.0f} % and {100 * (g / stands - 1):+.0f} %), each G_c an eigenvalue solved "
            f"to a residual {residual:.0e}")


def _degenerate_split(n: int) -> float:
    """The relative split of the ring's degenerate n = 2 bending pair (equal by symmetry): the rounding of the
    normal modes' eigenvalues, measured."""
    pair = [m.Omega_N2 for m in ring_normal_modes(int(n)).modes if m.n == 2 and m.kind == "bending"][:2]
    return abs(pair[1] / pair[0] - 1) if len(pair) == 2 else float("nan")


def _data(path, payload) -> Path:
    write_json(path, payload)
    return Path(path)


def _rel(out: Path, path: Path) -> str:
    return Path(path).relative_to(out).as_posix()


# ------------------------------------------------------------------------------------------------ section 1
def confinement_section(out: Path, root: Path, quick: bool, sweep_options: dict) -> Section:
    from .analysis.figure1 import plot_shapes

    section = Section("confinement", "Section 1. The confined chain against the elastica (figure 1)")
    fixed = {"compression": "0.19"} if quick else {}
    records = run_sweep("confinement", {"n": [25]}, fixed, out / "confinement", progress=False, **sweep_options)
    section.engines = ["confinement: exact constrained minimisation (no integrator)"] if _done(records) else []
    figure = ReportFigure(
        "1", "the magneto-elastica compressed between clamps", [],
        simulated="N = 25 spheres (2a = 6 mm, B = 1.195 T), both ends clamped, stepped quasi-statically from "
                  "straight by exact constrained energy minimisation (all dipole pairs, rigid contacts).",
        exact="the classical clamped-clamped elastica with the same end shortening, K = K_eff = 0.239 B^2 a^4/mu0 "
              "and L = 2aN (blue).",
        paper_drew="photographs of the compressed chain at dL/2aN = 0.19, 0.56, 0.68, 0.80 with the elastica drawn "
                   "over them; no number, only 'remarkably alike'.",
        page="docs/confinement.md",
        quick_note="only dL/2aN = 0.19 (the full report draws the paper's four)." if quick else "")
    for record, directory in _points(records, out / "confinement"):
        summary = record["summary"]
        for entry in summary.get("compressions", []):
            row = entry["results"]
            closed_form, _ = clamped_elastica_exact(entry["compression"])
            figure.claims.append(Claim(
                "confinement", f"dL/(2aN) = {_fmt(entry['compression'], 3)}: shape 'remarkably alike' the elastica",
                "qualitative", f"RMS shape distance {_fmt(row['shape_distance_over_length'], 3)} L; end force "
                f"{_fmt(row['end_force_N'], 4)} N", f"elastica (K = K_eff) {_fmt(row['elastica_end_force_N'], 4)} N",
                f"force ratio {row['end_force_N'] / row['elastica_end_force_N']:.3f}"
                + ("; self-contact" if row["self_contact"] else ""), "docs/confinement.md", uncertainty=(
                    ("numerical", f"the constrained minimum's force balance to {row['force_balance_residual_N']:.0e} N; "
                                  "its end force by the constraint's multiplier and by the pair forces "
                                  f"{abs(row['end_force_N'] - row['end_force_multiplier_N']):.0e} N apart"),
                    ("numerical", "the elastica (solve_bvp, tol 1e-8) against its closed form (elliptic integrals) "
                                  f"{abs(row['elastica_force_PL2_over_K'] / closed_form - 1):.0e} relative"))))
        plot_shapes(directory, out / "fig1_shapes.png")
        figure.images.append(_rel(root, out / "fig1_shapes.png"))
        figure.data.append(_rel(root, _data(out / "fig1_data.json", {
            "compressions": summary["compressions"], "theory": summary["theory"],
            "path": {k: summary["path"][k] for k in ("compression", "end_force_N", "self_contact")}})))
    section.figures.append(figure)
    return section


def growth_section(out: Path, root: Path, quick: bool, sweep_options: dict) -> Section:
    from .runs.column_growth import growth_rate_standard_error

    section = Section("growth", "Section 1. Three experiments: the column grown sphere by sphere (figure 2a)")
    # the growth stops at the first unstable length (N = 9 here); most of the section's time is drawing the
    # animation (40 frames a length), so the quick report starts closer to the threshold
    start = 7 if quick else 4
    records = run_sweep("column-growth", {"radius": ["2.5e-3"]}, {"start": str(start), "max_n": "14"},
                        out / "growth", progress=False, **sweep_options)
    section.engines = _engines(records, out / "growth")
    figure = ReportFigure(
        "2a", "the self-buckling of a vertical chain as spheres are added", [],
        simulated="2a = 5 mm, B = 1.195 T spheres on a clamped one, one added every 1.5 s (leaned by 0.01 rad) "
                  "under gravity, soft Hertz contacts, drag 2/s; each length decided by the growth rate of the tip "
                  "deflection, exp(sigma t) fitted (dashed).",
        exact="linear stability of the straight discrete column: the threshold G_c(N) and the eigenvalue sigma "
              "with the spheres' inertia and the drag.",
        paper_drew="photographs of a growing chain that stands, then buckles; the count is in figure 5.",
        page="docs/buckling.md",
        quick_note=f"lengths from N = {start} (the full report grows it from N = 4)." if quick else "")
    for record, directory in _points(records, out / "growth"):
        summary = record["summary"]
        first = summary["buckled_at_n"]
        stage = next((s for s in summary["history"] if s["n"] == first), None)
        fitted = stage and stage["growth_rate_fit_per_s"]
        stands = [s["n"] for s in summary["history"] if s["verdict"] == "stands"]
        exact_stands = summary["exact_largest_standing_n"]
        uncertainty = [("interval", f"grown one sphere at a time: stood at N = {max(stands) if stands else 'none'}, "
                                    f"unstable at N = {first}" + (f", undecided at N = {summary['undecided_n']}"
                                                                  if summary["undecided_n"] else ""))]
        if fitted:
            error = growth_rate_standard_error(stage["time_s"], stage["tip_deflection_a"])
            uncertainty.append(("statistical", f"sigma = {fitted:.3g} +- {error:.1g}/s (the fit's standard error)"))
        uncertainty.append(("numerical", _threshold_margin(summary["G"], exact_stands)))
        figure.claims.append(Claim(
            "growth", "a vertical chain buckles once N exceeds N_c = 0.4817 G^(-1/3) (a = 2.5 mm, B = 1.195 T)",
            _fmt(summary["paper_N_c"], 4),
            f"unstable from N = {first}" + (f" (tip grows at sigma = {fitted:.3g}/s)" if fitted else "")
            + ("" if stage is None or stage["fell"] else ", has not fallen yet"),
            f"stands up to N = {summary['exact_largest_standing_n']}" + (
                f"; sigma = {stage['growth_rate_linear_stability_per_s']:.3g}/s at N = {first}" if stage else ""),
            ("agrees" if first == summary["exact_largest_standing_n"] + 1 and not summary["undecided_n"]
             else f"undecided at N = {summary['undecided_n']}" if summary["undecided_n"] else "disagrees"),
            "docs/buckling.md", uncertainty=uncertainty))
        gif = directory / "growth.gif"
        if gif.exists():
            target = out / "fig2a_growth.gif"
            target.write_bytes(gif.read_bytes())
            figure.images.append(_rel(root, target))
        figure.images.append(_rel(root, _figure(out / "fig2a_growth.png", lambda fig: _draw_growth(
            fig, summary, directory), size=(9.0, 3.8))))
        figure.data.append(_rel(root, _data(out / "fig2a_data.json", {
            k: summary[k] for k in ("G", "buckled_at_n", "fell_at_n", "undecided_n", "exact_largest_standing_n",
                                    "paper_N_c", "history")})))
    section.figures.append(figure)
    return section


def _draw_growth(fig, summary, directory) -> None:
    from .trajectory import load_trajectory

    shapes, tips = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for k, stage in enumerate(summary["history"]):
        trajectory = load_trajectory(directory / "stages" / f"n{stage['n']:03d}.h5")
        x = trajectory.positions[-1] / trajectory.radius
        offset = 6.0 * k
        shapes.plot(x[:, 0] + offset, x[:, 2], "o-", ms=3, color="tab:red" if stage["verdict"] == "unstable" else
                    "tab:blue", lw=0.8)
        shapes.text(offset, -2.5, f"{stage['n']}", ha="center", fontsize=7)
        t, tip = np.array(stage["time_s"]), np.maximum(stage["tip_deflection_a"], 1e-6)
        line, = tips.semilogy(t, tip, lw=1, label=f"N = {stage['n']}: {stage['verdict']}")
        window, sigma = stage.get("fit_window_s"), stage.get("growth_rate_fit_per_s")
        if window and sigma:
            inside = (t >= window[0]) & (t <= window[1])
            fit = np.polyfit(t[inside], np.log(tip[inside]), 1)
            tips.semilogy(t[inside], np.exp(np.polyval(fit, t[inside])), "--", color=line.get_color(), lw=1.6)
    shapes.set_aspect("equal")
    shapes.set_xlabel("stage (N below); x / a, each column shifted")
    shapes.set_ylabel("z / a")
    shapes.set_title("last frame of each length (red: unstable)", fontsize=8)
    tips.set_xlabel("time since the sphere was added (s)")
    tips.set_ylabel("tip deflection / a")
    tips.set_title(f"G = {summary['G']:.3g}: unstable from N = {summary['buckled_at_n']}; exact: stands up to "
                   f"{summary['exact_largest_standing_n']}", fontsize=8)
    tips.legend(fontsize=6, ncol=2)


# ------------------------------------------------------------------------------------------------ section 2
def energetics_section(out: Path, root: Path, quick: bool, sweep_options: dict) -> Section:
    section = Section("energetics", "Section 2. The effective bending stiffness (figure 4)")
    section.engines = []
    n_max = 60 if quick else 200
    ns = np.array(sorted(set(range(3, 21)) | set(range(20, n_max + 1, 10))))
    excess = np.array([float(energetics.ring_excess_energy(int(n))) for n in ns])
    a1, a3 = energetics.RING_EXCESS_COEFFICIENTS[:2]
    # the error dU_N - A1/N cancels to ~1e-16 N in float64: evaluated with mpmath (30 digits) for N >= 10
    error_ns = ns[ns >= 10]
    errors = np.array([float(energetics.ring_excess_energy(int(n), dps=30) - a1 / n) for n in error_ns])
    ftilde = excess * ns / math.pi**2
    u_inf = energetics.infinite_chain_energy_per_sphere()
    # the precision of the exact numbers, measured: float64 against mpmath, 30 digits against 40
    last = int(ns[-1])
    excess_30 = energetics.ring_excess_energy(last, dps=30)
    excess_rounding = abs(excess[-1] / float(excess_30) - 1)
    error_digits = abs(float((energetics.ring_excess_energy(last, dps=40) - excess_30) * last**3))
    with mpmath.workdps(30):
        u_rounding = float(abs(u_inf / (-mpmath.pi * mpmath.zeta(3) / 9) - 1))
    figure = ReportFigure(
        "4", "the ring's excess energy dU_N and the bending stiffness ftilde(N)", [],
        simulated="nothing: exact sums over every dipole pair of the ring of N touching spheres (float64; the "
                  "error panel in 30-digit mpmath).",
        exact="dU_N = U_ring - N u_chain (points), the paper's asymptote (pi^3/18)(zeta(3)+1/6)/N (dashed) and "
              "its next term A3/N^3, A3 = -pi^5 (53 + 156 zeta(3))/12960 (inset, dotted); ftilde = N dU_N/pi^2 "
              "against its limit 0.2389.",
        paper_drew="(a) dU_N from numerical sums with the asymptote, the error's N^-3 in the inset; (b) ftilde(N) "
                   "and its limit.",
        page="docs/energetics.md",
        quick_note=f"rings up to N = {n_max} (the full report to 200)." if quick else "")
    figure.claims += [
        Claim("energetics", "infinite chain energy per sphere -pi zeta(3)/9 (E0)",
              _fmt(INFINITE_CHAIN_ENERGY_PER_SPHERE, 10), "exact sum", _fmt(u_inf, 15), "holds",
              "docs/energetics.md", uncertainty=(
                  ("numerical", f"float64 against 30-digit mpmath: {u_rounding:.0e} relative"),)),
        Claim("energetics", "ring excess energy dU_N N -> (pi^3/18)(zeta(3)+1/6)", _fmt(a1, 8), "exact sum",
              _fmt(excess[-1] * ns[-1], 8) + f" at N = {ns[-1]}", "holds", "docs/energetics.md", uncertainty=(
                  ("numerical", f"the float64 pair sum against 30-digit mpmath at N = {last}: "
                                f"{excess_rounding:.0e} relative (rounding)"),)),
        Claim("energetics", "the asymptote's error 'appears O(N^-3)'", "O(N^-3)", "exact sum",
              f"(dU_N - A1/N) N^3 = {_fmt(errors[-1] * error_ns[-1] ** 3, 5)} at N = {error_ns[-1]} against "
              f"A3 = {_fmt(a3, 5)}", "holds (odd powers only)", "docs/energetics.md", uncertainty=(
                  ("numerical", f"summed in 30-digit mpmath (float64 would leave 1e-16 N); 30 against 40 digits: "
                                f"{error_digits:.0e} in (dU_N - A1/N) N^3 at N = {last}"),)),
        Claim("energetics", "bending stiffness ftilde(N) -> (pi/18)(zeta(3)+1/6)", "0.239",
              "exact sum", f"{_fmt(ftilde[-1], 6)} at N = {ns[-1]}", "holds", "docs/energetics.md", uncertainty=(
                  ("numerical", f"ftilde = N dU_N / pi^2: the float64 sum against 30-digit mpmath at N = {last}: "
                                f"{excess_rounding:.0e} relative"),))]

    def draw(fig):
        left, right = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
        left.loglog(ns, excess, "o", ms=3, label="exact dU_N")
        left.loglog(ns, a1 / ns, "k--", lw=1, label="paper (pi^3/18)(zeta(3)+1/6)/N")
        left.set_xlabel("N")
        left.set_ylabel("dU_N (E0)")
        left.legend(fontsize=7, loc="lower left")
        inset = left.inset_axes([0.55, 0.55, 0.4, 0.4])
        inset.loglog(error_ns, np.abs(errors), "o", ms=2)
        inset.loglog(error_ns, np.abs(a3) / error_ns**3, "k:", lw=1)
        inset.set_title("|dU_N - A1/N|, A3/N^3", fontsize=6)
        inset.tick_params(labelsize=5, which="both")
        right.semilogx(ns, ftilde, "o", ms=3, label="exact ftilde(N) = N dU_N / pi^2")
        right.axhline(energetics.K_EFF_NATURAL, color="k", ls="--", lw=1, label="limit (pi/18)(zeta(3)+1/6)")
        right.set_xlabel("N")
        right.set_ylabel("ftilde")
        right.legend(fontsize=7)
        for axes in (left, inset, right):
            _readable_log_ticks(axes, "x")
        _readable_log_ticks(left, "y")
    figure.images.append(_rel(root, _figure(out / "fig4_stiffness.png", draw, size=(9.0, 3.8))))
    figure.data.append(_rel(root, _data(out / "fig4_data.json", {
        "n": ns.tolist(), "delta_u": excess.tolist(), "asymptote_A1": a1, "A3": a3, "error_n": error_ns.tolist(),
        "error_delta_u_minus_A1_over_N": errors.tolist(), "ftilde": ftilde.tolist()})))
    section.figures.append(figure)
    return section


# ------------------------------------------------------------------------------------------------ section 3
def _column_g(radius, remanence, density=7500.0, gravity=9.81):
    return MU0 * density * gravity * radius / remanence**2


def column_section(out: Path, root: Path, quick: bool, sweep_options: dict) -> Section:
    section = Section("column", "Section 3. Self-buckling of a heavy column (figure 5)")
    ns = [6, 9, 12] if quick else list(range(5, 21))
    records = run_sweep("column", {"n": ns}, {"radius": "2.5e-3", "remanence": "1.195"}, out / "column",
                        progress=False, **sweep_options)
    section.engines = ["column: energy minimisation (no integrator)"] if _done(records) else []
    rows = sorted((r["options"]["n"], r["summary"]["outcome"], r["summary"]["linear_stability_predicts"])
                  for r in _done(records))
    agree = sum(r[1] == r[2] for r in rows)
    stands = [n for n, outcome, _ in rows if outcome == "stands"]
    g = _column_g(2.5e-3, 1.195)
    exact_max = max((n for n in range(2, 41) if g < critical_g(n).g_c), default=None)
    paper_nc = PAPER_PREFACTOR * g ** (-1 / 3)
    threshold_ns = np.arange(5, 21 if quick else 41)
    g_c = np.array([critical_g(int(n)).g_c for n in threshold_ns])
    buckles = [n for n, outcome, _ in rows if outcome == "buckles"]
    residual = max(critical_g_residual(int(n)) for n in (threshold_ns[0], threshold_ns[-1]))
    figure = ReportFigure(
        "5", "where a clamped vertical column stands or buckles in the (G, N) plane", [],
        simulated=f"the column of N spheres (a = 2.5 mm, B = 1.195 T, G = {g:.3g}) relaxed by energy minimisation "
                  "from the paper's pi/100 tilt: circles stand, squares buckle.",
        exact="the threshold G_c(N) of the discrete column by linear stability (blue), and N G_c^(1/3) against "
              "the paper's 0.4817 (right).",
        paper_drew="experiments (1.5 mm <= a <= 4 mm, 1.195 T <= B <= 1.4 T; squares buckled, circles stood), "
                   "MATLAB minimisations (crosses) and the line N = 0.4817 G^(-1/3).",
        page="docs/buckling.md",
        quick_note=f"N = {ns} only, thresholds to N = 20 (the full report: N = 5..20, thresholds to 40)."
        if quick else "")
    figure.claims.append(Claim(
        "column", "heavy column buckles above N_c = 0.4817 G^(-1/3) (a = 2.5 mm, B = 1.195 T)", _fmt(paper_nc, 4),
        f"minimisation: stands up to N = {max(stands) if stands else 'none'} of {[r[0] for r in rows]}",
        f"linear stability: stands up to N = {exact_max}",
        f"minimisation agrees with linear stability at {agree}/{len(rows)} N", "docs/buckling.md", uncertainty=(
            ("interval", f"minimisation at whole N: stands at N = {max(stands) if stands else 'none'}, buckles at "
                         f"N = {min(buckles) if buckles else 'none'}"),
            ("numerical", _threshold_margin(g, exact_max)))))
    figure.claims.append(Claim(
        "column", "N_c G^(1/3) = 0.4817 (Greenhill with K_eff)", _fmt(PAPER_PREFACTOR, 4), "-",
        f"N G_c^(1/3) = {_fmt(threshold_ns[-1] * g_c[-1] ** (1 / 3), 4)} at N = {threshold_ns[-1]}, "
        f"{_fmt(threshold_ns[0] * g_c[0] ** (1 / 3), 4)} at N = {threshold_ns[0]}",
        "within a few % in N; tends to 0.467", "docs/buckling.md", uncertainty=(
            ("numerical", f"G_c(N) the smallest eigenvalue of the exact (hyper-dual) Hessian, its eigenpair's "
                          f"residual {residual:.0e} (float64 rounding)"),)))

    def draw(fig):
        plane, compensated = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
        g_line = np.geomspace(g_c.min() * 0.7, g_c.max() * 1.4, 100)
        plane.loglog(g_line, PAPER_PREFACTOR * g_line ** (-1 / 3), "k--", lw=1, label="paper 0.4817 G^(-1/3)")
        plane.loglog(g_c, threshold_ns, "-", color="tab:blue", label="exact G_c(N), linear stability")
        for n, outcome, _ in rows:
            plane.plot(g, n, "s" if outcome == "buckles" else "o", color="tab:red" if outcome == "buckles" else
                       "tab:green", mfc="none" if outcome == "stands" else None, ms=6)
        plane.plot([], [], "o", color="tab:green", mfc="none", label="minimisation: stands")
        plane.plot([], [], "s", color="tab:red", label="minimisation: buckles")
        plane.set_xlabel("G = mu0 rho g a / B^2")
        plane.set_ylabel("N")
        plane.legend(fontsize=7)
        compensated.plot(threshold_ns, threshold_ns * g_c ** (1 / 3), "o-", ms=3, label="exact N G_c^(1/3)")
        compensated.axhline(PAPER_PREFACTOR, color="k", ls="--", lw=1, label="paper 0.4817")
        compensated.set_xlabel("N")
        compensated.set_ylabel("N G_c^(1/3)")
        compensated.legend(fontsize=7)
    figure.images.append(_rel(root, _figure(out / "fig5_buckling.png", draw, size=(9.0, 3.8))))
    figure.data.append(_rel(root, _data(out / "fig5_data.json", {
        "G": g, "minimisation": [{"n": n, "outcome": o, "linear_stability": e} for n, o, e in rows],
        "threshold_n": threshold_ns.tolist(), "G_c": g_c.tolist(), "paper_prefactor": PAPER_PREFACTOR})))
    section.figures.append(figure)
    return section


# ------------------------------------------------------------------------------------------------ section 4a
def ring_section(out: Path, root: Path, quick: bool, sweep_options: dict) -> Section:
    from .analysis.figure6 import figure2b, plot_figure6

    section = Section("ring", "Section 4a. The oscillating ring (figures 6 and 2b)")
    ns = [8, 12] if quick else [8, 12, 16, 20, 30, 40]
    fixed = {"periods": "2" if quick else "3", "no_pictures": "true", "amplitude": "0.02"}
    if quick:
        fixed.update({"contact_stiffness": "4.4e6", "dt": "2e-5"})   # soft + offset: < 0.05 % (docs/ring_dynamics)
    records = run_sweep("ring", {"n": ns}, fixed, out / "ring", progress=False, **sweep_options)
    section.engines = _engines(records)
    figure = ReportFigure(
        "6", "the ring's oscillation frequency", [],
        simulated=f"rings of N = {ns} touching spheres (a = 3 mm, B = 1.195 T) pinched by eps = 0.02 into their "
                  "n = 2 mode and integrated in the plane; omega from a fit of the quadrupole (circles).",
        exact="the n = 2 normal mode of the discrete ring (dots, and the dashed curve in the inset).",
        paper_drew="measured omega of rings of three sphere kinds against B/(sqrt(mu0 rho) a N^2), with the "
                   "continuum line omega = 8.944 B/(sqrt(mu0 rho) a N^2); inset Omega against N^-2.",
        page="docs/ring_dynamics.md",
        quick_note=f"N = {ns}, 2 periods, a 1000x softer contact (the full report: N = 8..40, NdFeB contact, "
                   "3 periods)." if quick else "")
    points = []
    for record, _ in _points(records, out / "ring"):
        summary = record["summary"]
        scene = summary["parameters"]["scene_parameters"]
        r, t = summary["results"], summary["theory"]
        points.append({"n": scene["n"], "radius": scene["radius"], "remanence": scene["remanence"],
                       "density": scene["density"], "omega": r["omega_rad_s"], "Omega_N2": r["Omega_N2"],
                       "Omega_N2_error": r["Omega_N2_error"], "Omega_N2_modes": t["Omega_N2_modes"]})
    points.sort(key=lambda p: p["n"])
    for p in points:
        split = _degenerate_split(p["n"])
        figure.claims.append(Claim(
            "ring", f"ring N = {p['n']}: Omega N^2 = 8.944 (eq. 4.3)", _fmt(OMEGA_N2_CONTINUUM),
            f"{_fmt(p['Omega_N2'], 6)} +- {p['Omega_N2_error']:.1g} (the fit's standard error)",
            _fmt(p["Omega_N2_modes"], 6) + " (normal modes)",
            f"paper {100 * (OMEGA_N2_CONTINUUM / p['Omega_N2'] - 1):+.1f} %, simulation vs modes "
            f"{100 * (p['Omega_N2'] / p['Omega_N2_modes'] - 1):+.3f} %", "docs/ring_dynamics.md", uncertainty=(
                ("statistical", f"+- {p['Omega_N2_error']:.1g} (the fit's standard error)"),
                ("numerical", f"normal modes: float64 eigenvalues, the degenerate n = 2 pair split by {split:.0e} "
                              "relative"))))
    if points:
        plot_figure6(points, out / "fig6_ring.png")
        figure.images.append(_rel(root, out / "fig6_ring.png"))
        figure.data.append(_rel(root, _data(out / "fig6_data.json", {"points": points})))
    section.figures.append(figure)

    snapshots = figure2b(out, quick)
    n2b = snapshots["n"]
    still = ReportFigure(
        "2b", "the prolate-oblate oscillation of a ring", [_rel(root, out / "ring_oscillation.gif"),
                                                           _rel(root, out / "fig2b_ring_snapshots.png")],
        simulated=f"a ring of N = {n2b} spheres (2a = 5 mm, B = 1.195 T) pinched by eps = 0.15, one period "
                  "animated, its shape every 0.021 s below (contact 1000x softer than NdFeB, offset).",
        exact=f"its n = 2 normal mode: Omega N^2 = {snapshots['Omega_N2_modes']:.4f}.",
        paper_drew="photographs of a ring's shape every 0.021 s.",
        page="docs/ring_dynamics.md",
        quick_note="N = 16 (the full report: N = 20)." if quick else "")
    still.claims.append(Claim(
        "ring", f"figure 2b ring N = {n2b}, eps = 0.15: Omega N^2", _fmt(OMEGA_N2_CONTINUUM),
        f"{_fmt(snapshots['Omega_N2'], 6)} +- {snapshots['Omega_N2_error']:.1g} (the fit's standard error)",
        _fmt(snapshots["Omega_N2_modes"], 6) + " (normal modes, small amplitude)",
        f"simulation vs modes {100 * snapshots['relative_difference_modes']:+.2f} % (the amplitude shift "
        f"-0.24 eps^2 = {100 * -0.24 * 0.15**2:+.2f} %)", "docs/ring_dynamics.md", uncertainty=(
            ("statistical", f"+- {snapshots['Omega_N2_error']:.1g} (the fit's standard error over "
                            f"{snapshots['periods']:.2g} periods)"),
            ("numerical", f"normal modes: the degenerate n = 2 pair split by {_degenerate_split(n2b):.0e} relative"))))
    still.data.append(_rel(root, _data(out / "fig2b_data.json", snapshots)))
    section.figures.append(still)
    return section


# ------------------------------------------------------------------------------------------------ section 4b
def cylinder_section(out: Path, root: Path, quick: bool, sweep_options: dict) -> Section:
    section = Section("cylinder", "Section 4b. The self-assembling cylinder (figures 8 and 2c)")
    alpha = energetics.lattice_alpha()
    alpha_digits = 20
    alpha_rounding = abs(alpha / float(energetics.lattice_alpha_mp(alpha_digits)) - 1)
    paper_nc = energetics.paper_critical_turn()
    gains = {n: float(energetics.paper_terminal_velocity_squared(n, alpha)) for n in range(3, 16)}
    helix = exact_helix_threshold()
    section.claims += [
        Claim("energetics", "sheet energy coefficient alpha", _fmt(PAPER_ALPHA, 3), "exact lattice sum",
              _fmt(alpha, 12), "holds", "docs/energetics.md", uncertainty=(
                  ("numerical", f"the Bessel-K row sums in float64 against {alpha_digits}-digit mpmath: "
                                f"{alpha_rounding:.0e} relative"),)),
        Claim("energetics", "helix rolls for N >= N_c (eq. 4.5, energy only)", _fmt(paper_nc, 4), "-",
              _fmt(energetics.critical_turn(gains), 4) + " (eq. 4.5 with the exact alpha); exact helix "
              f"energetics {helix['n_c']:.3g}", "fails beyond leading order", "docs/energetics.md", uncertainty=(
                  ("numerical", "eq. 4.5 is linear in N^-2, so its root is exact up to alpha's "
                                f"{alpha_rounding:.0e}"),
                  ("interval", _helix_bracket_text(helix)))),
    ]
    if "cylinder" not in scene_modules():
        section.notes.append("the cylinder scene is not installed")
        section.engines = []
        return section
    from .analysis.animation import animate_trajectory, snapshot_figure
    from .analysis.figure8 import ensemble_figure as figure8, ensemble_records
    from .trajectory import load_trajectory

    plan = cylinder_plan(quick)
    ns, starts = plan["ns"], plan["starts"]
    records = []
    reduction = run_ensemble("cylinder", {"n": ns}, plan["fixed"], out / "cylinder", starts, plan["perturbation"],
                             progress=False, records=records, **sweep_options)
    section.engines = _engines(records)
    finished = sorted(_points(records, out / "cylinder"),
                      key=lambda rd: (rd[0]["options"]["n"], rd[0]["options"]["start"]))
    points = ensemble_records(reduction)
    rolled = [r["n"] for r in points if r["rolled_starts"]]
    quick_note = (f"N = {ns}, {starts} perturbed starts a point (the full report: "
                  f"{CYLINDER_PLANS['full']['starts']}), a 30-sphere chain rolled for "
                  f"{plan['fixed']['duration']} s; the full report: N = 6..16 on the 80-sphere chain for 2.5 s, on "
                  "the parameter set checked against LAMMPS. Its error bars and intervals come from "
                  f"{starts} starts and mean little." if quick else "")
    lammps = [] if quick else lammps_cylinder_records()
    confidence = reduction["confidence"]
    fig8 = ReportFigure(
        "8", "the terminal velocity of the self-assembling cylinder", [],
        simulated=f"a straight chain on a table, one end clamped, the other rolled into a seed helix of N spheres "
                  f"a turn (N = {ns}), full 3D rigid-sphere dynamics with Hertz-Mindlin contacts, each N from "
                  f"{starts} starts (the relaxed seed given a random velocity of {plan['perturbation']:g} m/s a "
                  "component, streams 1.." f"{starts}); left: v_inf^2 mu0 rho / B^2 from the steady roll, the mean "
                  "over the starts that gave one (that reached the steady window, a quarter of the chain wound) +- "
                  "its standard error, and the line A + B N^-2 through them (open, at 0: no start rolled); right: the "
                  "fraction of starts that rolled (wound one turn) with its "
                  f"{100 * confidence:.0f} % Wilson interval against the experiments' 9 +- 1"
                  + ("" if quick else "; a = 3 mm, E = 1e9 Pa, e = 0.5, mu = 0.3, P = 3N, M = 80, dt = 1e-5 s. "
                     "Black: LAMMPS granular + dipoles on the same scene (benchmarks/lammps_cylinder.py, dt = 1e-5 s, "
                     "mean and spread of 3 perturbed starts of the unrelaxed seed), where that file is at hand") + ".",
        exact="eq. 4.5 with the exact energetics (green), and halved by the inelastic capture of each sphere "
              "(green dashed).",
        paper_drew="measured v_inf^2 mu0 rho / B^2 against N^-2 for several sphere sizes, with eq. 4.5 (dashed) "
                   "and eq. 4.5 with alpha scaled by an efficiency (dotted); the experiments' threshold N >= 9 +- 1 "
                   "in the text.",
        page="docs/cylinder.md", quick_note=quick_note)
    fig8.claims.append(Claim(
        "cylinder", "the seed rolls only for N >= 7 (theory) / 9 +- 1 (experiments)",
        f"{PAPER_CYLINDER_THRESHOLD_N} / {EXPERIMENT_CYLINDER_THRESHOLD_N[0]} +- {EXPERIMENT_CYLINDER_THRESHOLD_N[1]}",
        _rolling_text(points, confidence), f"{helix['n_c']:.3g} (exact energetics, no dissipation)",
        _threshold_verdict(points), "docs/cylinder.md", uncertainty=_rolling_uncertainty(points, confidence, helix)))
    for point in points:
        if point["v2_scaled"] is None:
            continue
        n, v2 = point["n"], point["v2_scaled"]
        paper = float(energetics.paper_terminal_velocity_squared(n))
        runs = [(r, d) for r, d in finished if r["options"]["n"] == n]
        theory = runs[0][0]["summary"].get("theory", {})
        exact = (f"{_fmt(theory.get('v2_scaled_exact_energetics'), 4)} (exact energetics), "
                 f"{_fmt(theory.get('v2_scaled_exact_inelastic_capture'), 4)} (with the inelastic capture)")
        wound = [r["summary"]["results"].get("spheres_wound") for r, _ in runs]
        verdict = f"simulated / paper = {v2 / paper:.2f}" if paper > 0 else "-"
        fig8.claims.append(Claim("cylinder", f"N = {n}: v^2 mu0 rho / B^2 (eq. 4.5)", _fmt(paper, 4),
                                 f"{_mean_text(point)} (spheres wound in the {len(wound)} starts: "
                                 f"{', '.join(str(w) for w in wound)})" + _short_rolls_text(runs), exact, verdict,
                                 "docs/cylinder.md", uncertainty=_v2_uncertainty(point, runs)))
    fig2c = ReportFigure(
        "2c", "a self-assembled chiral tube", [],
        simulated="the roll-up of the largest seed of the figure-8 sweep that rolled, seen from above "
                  "(animation), four moments of it and the tube at the end, close up in three projections (stills, "
                  "for print).",
        exact="none: a picture of the motion (its numbers are figure 8's).",
        paper_drew="a photograph of a chiral 'nano-tube' of 2a = 5 mm, B = 1.195 T spheres.",
        page="docs/cylinder.md", quick_note=quick_note)
    line = next((entry["v2_line"] for entry in reduction["v2_lines"]), None)
    lammps_line = _line_through([(r["n"], r["v2_scaled"], r["v2_scaled_error"]) for r in lammps if r["rolled"]])
    if line is not None:
        fig8.claims.append(_v2_line_claim(line, lammps_line))
    if finished:
        figure8(points, out / "fig8_cylinder.png", lines=[("fit, this report", line, "tab:red"),
                                                          ("fit, LAMMPS", lammps_line, "k")],
                lammps=lammps, confidence=confidence)
        fig8.images.append(_rel(root, out / "fig8_cylinder.png"))
        fig8.data.append(_rel(root, _data(out / "fig8_data.json", {
            "records": points, "lammps_records": lammps, "v2_line": line, "lammps_v2_line": lammps_line,
            "ensemble": _rel(root, out / "cylinder" / "ensemble.json")})))
        # figure 2c: the largest seed that rolled, its first start that did (the largest run when none did)
        record, directory = next(((r, d) for r, d in sorted(finished, key=lambda rd: (-rd[0]["options"]["n"],
                                                                                      rd[0]["options"]["start"]))
                                  if r["summary"]["results"].get("rolled")), finished[-1])
        trajectory = load_trajectory(directory / "trajectory.h5")
        title = f"cylinder, seed of {record['options']['n']} a turn, start {record['options']['start']}"
        animate_trajectory(trajectory, out / "fig2c_rollup.gif", plane="xy", max_frames=48, fps=12, dpi=60,
                           size_inches=4.5, title=title)
        times = np.linspace(trajectory.time[0], trajectory.time[-1], 4)
        snapshot_figure(trajectory, times, out / "fig2c_rollup_still.png", plane="xy", layout="tiled", dpi=70,
                        columns=4)
        _figure(out / "fig2c_tube.png", lambda fig: _draw_tube(fig, trajectory), size=(9.0, 3.2))
        fig2c.images += [_rel(root, out / "fig2c_rollup.gif"), _rel(root, out / "fig2c_rollup_still.png"),
                         _rel(root, out / "fig2c_tube.png")]
        fig2c.data.append(_rel(root, _data(out / "fig2c_data.json", {
            "run": record["options"], "results": {k: v for k, v in record["summary"]["results"].items()
                                                  if not isinstance(v, (list, dict))},
            "still_times_s": times.tolist()})))
        fig2c.claims.append(next(c for c in fig8.claims if "rolls only" in c.claim))
    section.figures += [fig8, fig2c]
    return section


# The parameter set of issue 20, run side by side with LAMMPS granular (benchmarks/lammps_cylinder.py).
CYLINDER_CHECKED_SET = {"radius": "3e-3", "youngs_modulus": "1e9", "restitution": "0.5", "friction": "0.3"}
#: The cylinder ensembles of the report. Full: N = 6..16, 8 perturbed starts each (88 runs), on the checked set for
#: 2.5 s at the side by side's dt = 1e-5 s (the scene's own 4.1e-6 s would cost 2.4x: 88 runs would not fit the
#: report's 40 minutes on 2 cores; docs/cylinder.md measures both). Quick: N = 8 and 12 from 2 starts each on a
#: 30-sphere chain for 0.5 s: the same simulated time as the quick report's two 1 s runs before the ensemble.
CYLINDER_PLANS = {
    "full": {"ns": list(range(6, 17)), "starts": 8, "perturbation": 1e-3,
             "fixed": {"no_pictures": "true", "duration": "2.5", "dt": "1e-05", **CYLINDER_CHECKED_SET}},
    "quick": {"ns": [8, 12], "starts": 2, "perturbation": 1e-3,
              "fixed": {"straight": "30", "no_pictures": "true", "duration": "0.5"}},
}


def cylinder_plan(quick: bool) -> dict:
    """The report's cylinder ensemble (:data:`CYLINDER_PLANS`): ``ns``, ``starts``, ``perturbation`` (m/s) and the
    ``fixed`` options of every run."""
    return CYLINDER_PLANS["quick" if quick else "full"]


def cylinder_plan_work(plan: dict) -> float:
    """The simulated sphere-seconds the plan asks for at most (runs x duration x spheres), the measure of its cost
    that does not depend on the machine: a run costs about this over its step's rate in sphere-steps a second."""
    straight = int(plan["fixed"].get("straight", 80))
    duration = float(plan["fixed"].get("duration", 1.0))
    return sum(plan["starts"] * duration * (3 * n + straight) for n in plan["ns"])


def _interval_text(low, high, digits=2) -> str:
    return f"[{low:.{digits}f}, {high:.{digits}f}]"


def _rolling_text(points, confidence) -> str:
    """P(roll | N) at every N of the ensemble: ``k/K [low, high]`` (Wilson)."""
    return (f"rolled (of the starts; {100 * confidence:.0f} % Wilson interval): "
            + "; ".join(f"N = {p['n']}: {p['rolled_starts']}/{p['starts']} "
                        f"{_interval_text(*p['p_rolled_interval'])}" for p in points))


def _threshold_verdict(points) -> str:
    """Where P(roll) passes one half, with the Ns whose interval contains it (the threshold is not sharper)."""
    above = [p["n"] for p in points if p["p_rolled"] is not None and p["p_rolled"] >= 0.5]
    unsure = [p["n"] for p in points if p["p_rolled_interval"][0] is not None
              and p["p_rolled_interval"][0] <= 0.5 <= p["p_rolled_interval"][1]]
    if not above:
        return "no N rolled in half its starts"
    first = min(above)
    return (f"P(roll) >= 1/2 from N = {first}" + (f"; P = 1/2 inside the interval at N = {unsure}" if unsure else "")
            + f"; experiments 9 +- 1: {'inside' if 8 <= first <= 10 else 'outside'}")


def _mean_text(point) -> str:
    """``mean +- SE (sd s; k of K starts gave a V2, j rolled)`` of a point's V2: a start rolled when it wound one
    turn (:func:`omm_magnets.analysis.cylinder.rolled`), and gave a V2 when it also reached the steady window (a
    quarter of the chain wound: :func:`~omm_magnets.analysis.cylinder.steady_window`)."""
    se, sd = point["v2_scaled_error"], point["v2_scaled_sd"]
    return (f"{point['v2_scaled']:.3g}" + ("" if se is None else f" +- {se:.2g}") + " (mean +- standard error; "
            + ("" if sd is None else f"sd {sd:.2g}; ") + f"{point['v2_count']} of {point['starts']} starts gave a "
            f"V2 (a quarter of the chain wound), {point['rolled_starts']} rolled (one turn wound))")


def _short_rolls_text(runs) -> str:
    """The starts that rolled (one turn wound) but gave no V2 (never reached the steady window): each one's
    spheres wound and when its front last advanced."""
    short = [(r, d) for r, d in runs if r["summary"]["results"].get("rolled")
             and r["summary"]["results"].get("v2_scaled") is None]
    if not short:
        return ""
    return "; rolled without a V2: " + ", ".join(
        f"start {r['options']['start']} ({r['summary']['results'].get('spheres_wound')} wound, "
        f"{r['summary']['results'].get('ending')})" for r, _ in short)


def _v2_uncertainty(point, runs) -> tuple:
    """A point's V2: the spread over its starts, each start's own steady-window error, and the exact energetics'
    precision (the helix sum's tail bound)."""
    own = [r["summary"]["results"].get("v2_scaled_error") for r, _ in runs]
    own = [e for e in own if e is not None]
    count = point["v2_count"]
    spread = (f"+- {point['v2_scaled_error']:.2g}, the standard error of the mean over the {count} starts that gave "
              f"a V2 (sd {point['v2_scaled_sd']:.2g})" if point["v2_scaled_error"] is not None
              else "one start gave a V2: no spread over starts")
    if own:
        spread += f"; each start's own steady-window error {float(np.median(own)):.1g} (median)"
    tail = 3.0 / (4.0 * math.pi) * energetics.infinite_helix_energy(int(point["n"])).tail_error
    return (("statistical", spread),
            ("numerical", f"exact energetics: the helix sum's tail bound {tail:.0e} in V2"))


def exact_helix_threshold(ns=range(3, 8)) -> dict:
    """Where the exact energetics' V2 (infinite chain against the infinite contact helix, no dissipation) changes
    sign: ``n_c`` interpolated linearly in N^-2 (:func:`~omm_magnets.theory.energetics.critical_turn`), the whole
    N on either side with their V2, and the largest tail bound of the helix sums in V2."""
    sums = {n: energetics.infinite_helix_energy(n) for n in ns}
    u_chain = energetics.infinite_chain_energy_per_sphere()
    v2 = {n: float(energetics.terminal_velocity_squared(u_chain - h.value)) for n, h in sums.items()}
    above = min((n for n in v2 if v2[n] > 0), default=None)
    return {"n_c": energetics.critical_turn(v2), "v2": v2, "below": None if above is None else above - 1,
            "above": above, "tail": max(3.0 / (4.0 * math.pi) * h.tail_error for h in sums.values())}


def _helix_bracket_text(helix) -> str:
    below, above = helix["below"], helix["above"]
    return (f"exact energetics: V2 changes sign between N = {below} ({helix['v2'][below]:+.3g}) and N = {above} "
            f"({helix['v2'][above]:+.3g}), {helix['n_c']:.3g} interpolated linearly in N^-2; each V2 to the helix "
            f"sum's tail bound {helix['tail']:.0e}")


def _rolling_uncertainty(points, confidence, helix) -> tuple:
    """The rolling threshold: the Wilson interval of P(roll) at each N (from K starts), the whole N it is
    bracketed by, and the exact energetics' bracket."""
    parts = [("statistical", f"P(roll) at each N from its starts, with the {100 * confidence:.0f} % Wilson interval "
                             "(beside it); rolled = one full turn of the chain wound")]
    rolling = [p for p in points if p["rolled_starts"]]
    if rolling:
        first = min(rolling, key=lambda p: p["n"])
        stalled = [p["n"] for p in points if not p["rolled_starts"] and p["n"] < first["n"]]
        parts.append(("interval", (f"stalled in every start at N = {max(stalled)}, " if stalled else "")
                      + f"rolled in {first['rolled_starts']}/{first['starts']} at N = {first['n']}"))
    else:
        parts.append(("interval", f"no start rolled at N <= {max(p['n'] for p in points)}" if points
                      else "no point finished"))
    parts.append(("interval", _helix_bracket_text(helix)))
    return tuple(parts)


LAMMPS_CYLINDER_JSON = Path(__file__).resolve().parents[1] / "benchmarks" / "lammps_cylinder.json"


def lammps_cylinder_records(path: Path = LAMMPS_CYLINDER_JSON) -> list:
    """LAMMPS's points of figure 8 on the checked parameter set (the P = 3N set, with gravity), from the
    benchmark's results where the source tree is at hand (a checkout); none from an installed wheel."""
    if not path.exists():
        return []
    from .analysis.figure8 import records_of_benchmark
    return [r for r in records_of_benchmark(path, sets=["P3N"]) if r["contact_model"] == "LAMMPS"]


def _line_through(points) -> dict | None:
    """:func:`~omm_magnets.analysis.cylinder.v2_line` through ``(N, V2, error)`` points (None below three)."""
    return v2_line([p[0] for p in points], [p[1] for p in points], [p[2] for p in points])


def _v2_line_claim(line: dict, lammps_line: dict | None) -> Claim:
    """V2 = A + B N^-2 fitted through the ensemble's means (with bootstrap intervals where it has them), beside
    eq. 4.5's line and LAMMPS's fit."""
    paper_a = float(energetics.paper_terminal_velocity_squared(math.inf))
    paper_b = float(energetics.paper_terminal_velocity_squared(1.0)) - paper_a

    def text(fit):
        crossing = fit["zero_crossing_n"]
        level = f"{100 * fit['confidence']:.0f} %" if "confidence" in fit else ""
        if "intercept_interval" in fit:
            ci = fit["intercept_interval"], fit["slope_interval"], fit["zero_crossing_interval"]
            return (f"A = {fit['intercept']:.2e} [{ci[0][0]:.2e}, {ci[0][1]:.2e}], B = {fit['slope']:.3f} "
                    f"[{ci[1][0]:.3f}, {ci[1][1]:.3f}], V2 = 0 at N_0 = "
                    + ("-" if crossing is None else f"{crossing:.2f}")
                    + ("" if ci[2] is None else f" [{ci[2][0]:.2f}, {ci[2][1]:.2f}]")
                    + f" ({level} bootstrap over starts, {fit['resamples']} resamples; chi2/dof "
                      f"{fit['chi2_per_dof']:.1f}; N = {fit['ns']})")
        return (f"A = {fit['intercept']:.2e} +- {fit['intercept_error']:.1e}, B = {fit['slope']:.3f} +- "
                f"{fit['slope_error']:.3f}, V2 = 0 at N = {'-' if crossing is None else f'{crossing:.1f}'}"
                + (f", chi2/dof {fit['chi2_per_dof']:.1f}" if fit["weighted"] else ", unweighted")
                + f" (N = {fit['ns']})")
    verdict = f"A / paper = {line['intercept'] / paper_a:.2f}, B / paper = {line['slope'] / paper_b:.2f}"
    if lammps_line is not None:
        verdict += f"; LAMMPS (3 starts, standard errors of the fit): {text(lammps_line)}"
    if "intercept_interval" in line:
        kind = (f"{100 * line['confidence']:.0f} % percentile bootstrap intervals over the starts "
                f"({line['resamples']} resamples; beside each value)")
    else:
        kind = "the weighted fit's standard errors (beside each value)"
    return Claim("cylinder", "V2 linear in N^-2 (eq. 4.5: V2 = A + B N^-2)",
                 f"A = {paper_a:.4f}, B = {paper_b:.3f}, V2 = 0 at N = {math.sqrt(-paper_b / paper_a):.2f} "
                 "(theory: no uncertainty)", text(line), "-", verdict, "docs/cylinder.md", uncertainty=(
                     ("statistical", kind + f"; chi2/dof {line['chi2_per_dof']:.1f}"
                      + (": the points scatter about the line more than their standard errors"
                         if line["chi2_per_dof"] > 2 else "")),))


def _draw_tube(fig, trajectory) -> None:
    """The tube at the last frame, close up, in three projections (the paper's photograph is a close-up): the
    spheres lifted off the table and those within a tube's width of them, coloured by their place along the chain
    so that the helical winding shows."""
    from matplotlib import colormaps
    from matplotlib.patches import Circle

    x = trajectory.positions[-1] / trajectory.radius
    lifted = x[:, 2] > 2.5                          # a sphere on the table has its centre at z = a
    if not lifted.any():
        lifted = np.ones(len(x), bool)
    centre = x[lifted].mean(axis=0)
    reach = np.max(np.linalg.norm(x[lifted, :2] - centre[:2], axis=1)) + 2.0
    near = np.linalg.norm(x[:, :2] - centre[:2], axis=1) <= reach
    order = np.flatnonzero(near)
    colour = dict(zip(order, colormaps["viridis"](np.linspace(0, 1, len(order)))))
    for k, (i, j, label) in enumerate(((0, 1, "top view (x, y)"), (0, 2, "side view (x, z)"),
                                       (1, 2, "end view (y, z)"))):
        ax = fig.add_subplot(1, 3, k + 1)
        depth = 3 - i - j                           # draw the far spheres first
        for index in order[np.argsort(x[order, depth] * (1 if depth == 2 else -1))]:
            ax.add_patch(Circle((x[index, i], x[index, j]), 1.0, facecolor=colour[index],
                                edgecolor="k", lw=0.4))
        ax.set_xlim(x[order, i].min() - 1.5, x[order, i].max() + 1.5)
        ax.set_ylim(x[order, j].min() - 1.5, x[order, j].max() + 1.5)
        ax.set_aspect("equal")
        ax.set_xlabel("xyz"[i] + " / a", fontsize=8)
        ax.set_ylabel("xyz"[j] + " / a", fontsize=8)
        ax.set_title(label, fontsize=8)
        ax.tick_params(labelsize=7)
    fig.suptitle(f"the tube at t = {trajectory.time[-1]:.3g} s, close up (colour: place along the chain)",
                 fontsize=9)


#: The sections in the paper's order: name -> function(out, root, quick, sweep_options) -> Section.
SECTIONS = {"confinement": confinement_section, "growth": growth_section, "energetics": energetics_section,
            "column": column_section, "ring": ring_section, "cylinder": cylinder_section}


# ------------------------------------------------------------------------------------------------ report
def write_report(sections, out: Path, quick: bool | None = None, command: str | None = None):
    """``out/report.md`` and ``out/report.html`` of the sections; the environment is the one that ran them."""
    if quick is None:
        quick = getattr(sections[0], "quick", False) if sections else False
    engines = [e for s in sections for e in getattr(s, "engines", [])]
    return write_document(sections, out, environment(engines, quick, command))


def reproduce(out, quick: bool = False, scheduler: str | None = None, workers: int = 2,
              sections=tuple(SECTIONS), log=print, command: str | None = None) -> list:
    """Run the sections into ``out`` and write the report (after each section: a partial report survives a
    failure); returns the sections."""
    unknown = sorted(set(sections) - set(SECTIONS))
    if unknown:
        raise InputError(f"--only: unknown section(s) {', '.join(unknown)} (known: {', '.join(SECTIONS)})")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    git_commit()                    # the commit that runs (cached: a commit made while it runs is not reported)
    done = []
    for name in [s for s in SECTIONS if s in sections]:
        log(f"reproduce: {name} ...")
        (out / name).mkdir(exist_ok=True)
        start = time.perf_counter()
        section = SECTIONS[name](out / name, out, quick, {"scheduler": scheduler, "workers": workers})
        section.wall_seconds = time.perf_counter() - start
        section.quick = quick
        done.append(section)
        write_report(done, out, quick, command)
        (out / "report.json").write_text(json.dumps(
            {"quick": quick, "sections": [{"name": s.name, "title": s.title, "wall_seconds": s.wall_seconds,
                                           "claims": [c.__dict__ for c in s.all_claims()]} for s in done]},
            indent=1))
    return done
