"""The paper in one command: every scene run through the sweep machinery, each claim beside the simulated and the
exact discrete number, written to ``DIR/report.md`` and ``DIR/report.html`` with the figures regenerated.

Sections, each a function of the output directory that returns its claims and figures:

* energetics: exact sums (no simulation): the infinite chain, the ring's excess energy, the sheet's alpha, the
  helix threshold;
* column: ``omm-magnets run column`` over N (minimisation) against the exact linear-stability threshold and the
  paper's ``N_c = 0.4817 G^(-1/3)``;
* ring: ``omm-magnets run ring`` over N against the discrete normal modes and the paper's ``8.944 N^-2``;
* cylinder: ``omm-magnets run cylinder`` over N: whether the seed rolls, and ``v^2 mu0 rho / B^2`` against eq. 4.5;
* confinement: ``omm-magnets run confinement`` at the figure-1 compressions against the classical elastica.

``quick`` shrinks every sweep to a few short points (2 min 20 s on this 2-core machine); the full report takes
4 min 23 s here (two local Dask workers), the cylinder sweep (N = 6..16, full contact model on the compiled
integrator) the longest part.
"""
from __future__ import annotations

import html
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .errors import InputError
from .runs import scene_modules
from .sweep import run_sweep
from .theory import energetics
from .theory.buckling import critical_g
from .theory.constants import (EXPERIMENT_CYLINDER_THRESHOLD_N, OMEGA_N2_CONTINUUM, PAPER_ALPHA,
                               PAPER_CYLINDER_THRESHOLD_N, PAPER_PREFACTOR)
from .theory.ring_modes import ring_normal_modes


@dataclass
class Claim:
    """One line of the report: the paper's claim, its number, the simulated one, the exact discrete one."""

    section: str
    claim: str
    paper: str
    simulated: str
    exact: str
    verdict: str
    page: str = ""


@dataclass
class Section:
    name: str
    claims: list = field(default_factory=list)
    figures: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    wall_seconds: float = 0.0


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


def _figure(path, draw) -> Path:
    fig = Figure(figsize=(5.0, 3.6), dpi=110)
    FigureCanvasAgg(fig)
    draw(fig.add_subplot())
    fig.tight_layout()
    fig.savefig(path)
    return Path(path)


# ------------------------------------------------------------------------------------------------ sections
def energetics_section(out: Path, quick: bool, sweep_options: dict) -> Section:
    section = Section("energetics")
    u_inf = energetics.infinite_chain_energy_per_sphere()
    section.claims.append(Claim("energetics", "infinite chain energy per sphere -pi zeta(3)/9 (E0)",
                                _fmt(-math.pi * 1.2020569031595942 / 9, 10), "exact sum", _fmt(u_inf, 15),
                                "holds", "docs/energetics.md"))
    ns = np.arange(20, 201, 20)
    excess = np.array([float(energetics.ring_excess_energy(int(n))) for n in ns])
    a1 = energetics.RING_EXCESS_COEFFICIENTS[0]
    section.claims.append(Claim("energetics", "ring excess energy dU_N N -> (pi^3/18)(zeta(3)+1/6)",
                                _fmt(a1, 8), "exact sum", _fmt(excess[-1] * ns[-1], 8) + f" at N = {ns[-1]}",
                                "holds (error O(N^-3))", "docs/energetics.md"))
    alpha = energetics.lattice_alpha()
    section.claims.append(Claim("energetics", "sheet energy coefficient alpha", _fmt(PAPER_ALPHA, 3),
                                "exact lattice sum", _fmt(alpha, 12), "holds", "docs/energetics.md"))
    paper_nc = energetics.paper_critical_turn()
    gains = {n: float(energetics.paper_terminal_velocity_squared(n, alpha)) for n in range(3, 16)}
    section.claims.append(Claim("energetics", "helix rolls for N >= N_c (eq. 4.5, energy only)",
                                _fmt(paper_nc, 4), "-", _fmt(energetics.critical_turn(gains), 4) +
                                " (eq. 4.5 with the exact alpha); exact helix energetics 4.21",
                                "fails beyond leading order", "docs/energetics.md"))
    section.figures.append(_figure(out / "ring_excess.png", lambda ax: (
        ax.loglog(ns, excess, "o", label="exact ring excess dU_N"),
        ax.loglog(ns, a1 / ns, "k--", label="paper (pi^3/18)(zeta(3)+1/6)/N"),
        ax.set_xlabel("N"), ax.set_ylabel("dU_N (E0)"), ax.legend(fontsize=7))))
    return section


def column_section(out: Path, quick: bool, sweep_options: dict) -> Section:
    section = Section("column")
    ns = [6, 9, 12] if quick else list(range(5, 21))
    records = run_sweep("column", {"n": ns}, {"radius": "2.5e-3", "remanence": "1.195"}, out / "column",
                        progress=False, **sweep_options)
    rows = []
    for record in _done(records):
        summary = record["summary"]
        rows.append((record["options"]["n"], summary["outcome"], summary["linear_stability_predicts"],
                     summary["paper_predicts"]))
    rows.sort()
    agree = sum(r[1] == r[2] for r in rows)
    stands = [n for n, outcome, _, _ in rows if outcome == "stands"]
    exact_max = max((n for n in range(2, 41) if _column_g(2.5e-3, 1.195) < critical_g(n).g_c), default=None)
    paper_nc = PAPER_PREFACTOR * _column_g(2.5e-3, 1.195) ** (-1 / 3)
    section.claims.append(Claim(
        "column", "heavy column buckles above N_c = 0.4817 G^(-1/3) (a = 2.5 mm, B = 1.195 T)", _fmt(paper_nc, 4),
        f"minimisation: stands up to N = {max(stands) if stands else 'none'} of {[r[0] for r in rows]}",
        f"linear stability: stands up to N = {exact_max}",
        f"minimisation agrees with linear stability at {agree}/{len(rows)} N", "docs/buckling.md"))
    section.notes.append(f"column points: {len(_done(records))} finished of {len(records)}")
    return section


def _column_g(radius, remanence, density=7500.0, gravity=9.81):
    return 4e-7 * math.pi * density * gravity * radius / remanence**2


def ring_section(out: Path, quick: bool, sweep_options: dict) -> Section:
    section = Section("ring")
    ns = [8, 12] if quick else [8, 12, 16, 20, 30, 40]
    fixed = {"periods": "2" if quick else "3", "no_pictures": "true", "amplitude": "0.02"}
    if quick:
        fixed.update({"contact_stiffness": "4.4e6", "dt": "2e-5"})   # soft + offset: < 0.05 % (docs/ring_dynamics)
    records = run_sweep("ring", {"n": ns}, fixed, out / "ring", progress=False, **sweep_options)
    points = sorted((r["options"]["n"], r["summary"]["results"]["Omega_N2"], r["summary"]["theory"]["Omega_N2_modes"])
                    for r in _done(records))
    for n, simulated, modes in points:
        section.claims.append(Claim("ring", f"ring N = {n}: Omega N^2 = 8.944 (eq. 4.3)", _fmt(OMEGA_N2_CONTINUUM),
                                    _fmt(simulated, 6), _fmt(modes, 6) + " (normal modes)",
                                    f"paper {100 * (OMEGA_N2_CONTINUUM / simulated - 1):+.1f} %, simulation vs "
                                    f"modes {100 * (simulated / modes - 1):+.3f} %", "docs/ring_dynamics.md"))
    if points:
        n_fine = np.arange(6, max(ns) + 1)
        section.figures.append(_figure(out / "fig6_ring.png", lambda ax: (
            ax.plot([p[0] for p in points], [p[1] for p in points], "o", label="simulated"),
            ax.plot(n_fine, [ring_normal_modes(int(n)).Omega_N2 for n in n_fine], "C1-", lw=1, label="normal modes"),
            ax.axhline(OMEGA_N2_CONTINUUM, color="k", ls="--", lw=1, label="paper 8.944"),
            ax.set_xlabel("N"), ax.set_ylabel("Omega N^2"), ax.legend(fontsize=7))))
    return section


def cylinder_section(out: Path, quick: bool, sweep_options: dict) -> Section:
    section = Section("cylinder")
    if "cylinder" not in scene_modules():
        section.notes.append("the cylinder scene is not installed")
        return section
    ns = [8, 12] if quick else list(range(6, 17))
    # quick: a 30-sphere chain
    fixed = {"straight": "30", "no_pictures": "true"} if quick else {"no_pictures": "true"}
    records = run_sweep("cylinder", {"n": ns}, fixed, out / "cylinder", progress=False, **sweep_options)
    points = sorted((r["options"]["n"], r["summary"]["results"]) for r in _done(records))
    rolled = [n for n, res in points if res.get("rolled")]
    section.claims.append(Claim(
        "cylinder", "the seed rolls only for N >= 7 (theory) / 9 +- 1 (experiments)",
        f"{PAPER_CYLINDER_THRESHOLD_N} / {EXPERIMENT_CYLINDER_THRESHOLD_N[0]} +- {EXPERIMENT_CYLINDER_THRESHOLD_N[1]}",
        f"rolled at N = {rolled} of {[n for n, _ in points]}", "4.21 (exact energetics, no dissipation)",
        "see docs/cylinder.md", "docs/cylinder.md"))
    theories = {r["options"]["n"]: r["summary"].get("theory", {}) for r in _done(records)}
    speeds = [(n, res["v2_scaled"]) for n, res in points if res.get("v2_scaled") is not None]
    for n, v2 in speeds:
        paper = float(energetics.paper_terminal_velocity_squared(n))
        theory = theories.get(n, {})
        exact = (f"{_fmt(theory.get('v2_scaled_exact_energetics'), 4)} (exact energetics), "
                 f"{_fmt(theory.get('v2_scaled_exact_inelastic_capture'), 4)} (with the inelastic capture)")
        section.claims.append(Claim("cylinder", f"N = {n}: v^2 mu0 rho / B^2 (eq. 4.5)", _fmt(paper, 4),
                                    _fmt(v2, 4), exact, f"simulated / paper = {v2 / paper:.2f}" if paper > 0 else "-",
                                    "docs/cylinder.md"))
    if speeds:
        n_line = np.linspace(5, 40, 200)
        section.figures.append(_figure(out / "fig8_cylinder.png", lambda ax: (
            ax.plot([n**-2 for n, _ in speeds], [v for _, v in speeds], "o", label="simulated"),
            ax.plot(n_line**-2, energetics.paper_terminal_velocity_squared(n_line), "k--", lw=1,
                    label="paper eq. 4.5"),
            ax.set_xlabel("N^-2"), ax.set_ylabel("v^2 mu0 rho / B^2"), ax.legend(fontsize=7))))
    return section


def confinement_section(out: Path, quick: bool, sweep_options: dict) -> Section:
    section = Section("confinement")
    if "confinement" not in scene_modules():
        section.notes.append("the confinement scene is not installed")
        return section
    fixed = {"compression": "0.19"} if quick else {}
    records = run_sweep("confinement", {"n": [25]}, fixed, out / "confinement", progress=False, **sweep_options)
    for record in _done(records):
        for entry in record["summary"].get("compressions", []):
            row = entry["results"]
            section.claims.append(Claim(
                "confinement", f"dL/(2aN) = {_fmt(entry['compression'], 3)}: shape 'remarkably alike' the elastica",
                "qualitative", f"RMS shape distance {_fmt(row['shape_distance_over_length'], 3)} L; end force "
                f"{_fmt(row['end_force_N'], 4)} N", f"elastica (K = K_eff) {_fmt(row['elastica_end_force_N'], 4)} N",
                f"force ratio {row['end_force_N'] / row['elastica_end_force_N']:.3f}"
                + ("; self-contact" if row["self_contact"] else ""), "docs/confinement.md"))
    return section


SECTIONS = {"energetics": energetics_section, "column": column_section, "ring": ring_section,
            "cylinder": cylinder_section, "confinement": confinement_section}


# ------------------------------------------------------------------------------------------------ report
def write_report(sections, out: Path) -> tuple[Path, Path]:
    lines = ["# The magneto-elastica, reproduced", "",
             "Each claim of the paper beside the number this package simulates and the exact discrete answer.", "",
             "| section | claim | paper | simulated | exact discrete | verdict |", "|---|---|---|---|---|---|"]
    for section in sections:
        for c in section.claims:
            lines.append(f"| {c.section} | {c.claim} | {c.paper} | {c.simulated} | {c.exact} | {c.verdict} |")
    lines += ["", "| section | wall time (s) |", "|---|---|"]
    lines += [f"| {section.name} | {section.wall_seconds:.0f} |" for section in sections]
    for section in sections:
        lines += ["", f"## {section.name}", ""]
        lines += [f"- {note}" for note in section.notes]
        lines += [f"![{p.stem}]({p.relative_to(out)})" for p in section.figures]
    markdown = out / "report.md"
    markdown.write_text("\n".join(lines) + "\n")
    cells = "".join(
        "<tr>" + "".join(f"<td>{html.escape(str(v))}</td>" for v in
                         (c.section, c.claim, c.paper, c.simulated, c.exact, c.verdict)) + "</tr>"
        for s in sections for c in s.claims)
    figures = "".join(f'<figure><img src="{p.relative_to(out)}" width="480"><figcaption>{html.escape(p.stem)}'
                      f"</figcaption></figure>" for s in sections for p in s.figures)
    notes = "".join(f"<li>{html.escape(n)}</li>" for s in sections for n in s.notes)
    notes += "".join(f"<li>{html.escape(s.name)}: {s.wall_seconds:.0f} s</li>" for s in sections)
    page = out / "report.html"
    page.write_text("<!doctype html><html><head><meta charset='utf-8'><title>magneto-elastica reproduced</title>"
                    "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}td,th{border:1px solid #ccc;"
                    "padding:4px;font-size:13px}table{border-collapse:collapse}</style></head><body>"
                    "<h1>The magneto-elastica, reproduced</h1><table><tr><th>section</th><th>claim</th><th>paper</th>"
                    f"<th>simulated</th><th>exact discrete</th><th>verdict</th></tr>{cells}</table>"
                    f"<ul>{notes}</ul>{figures}</body></html>\n")
    return markdown, page


def reproduce(out, quick: bool = False, scheduler: str | None = None, workers: int = 2,
              sections=tuple(SECTIONS), log=print) -> list:
    """Run the sections into ``out`` and write the report; returns the sections."""
    unknown = sorted(set(sections) - set(SECTIONS))
    if unknown:
        raise InputError(f"--only: unknown section(s) {', '.join(unknown)} (known: {', '.join(SECTIONS)})")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    done = []
    for name in sections:
        log(f"reproduce: {name} ...")
        (out / name).mkdir(exist_ok=True)
        start = time.perf_counter()
        section = SECTIONS[name](out / name, quick, {"scheduler": scheduler, "workers": workers})
        section.wall_seconds = time.perf_counter() - start
        done.append(section)
        write_report(done, out)             # a partial report after each section
    return done
