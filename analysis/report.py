"""The reproduction report as a document: ``report.html`` and ``report.md`` from the sections of
:mod:`omm_magnets.reproduce`, organised by the paper's own sections and figures.

Each figure of the paper gets its regenerated picture (an animation with a still for print where the paper shows
motion), a caption that names the paper's figure and says what is simulated, what is exact and what the paper
drew, the claim rows it supports (paper number, simulated, exact discrete, the row's uncertainty and of which
kind (:data:`UNCERTAINTY_KINDS`), verdict), the data it was drawn from
(JSON beside it) and a link to the docs page that explains the differences. The header says what made it: the
package version and git commit, the OpenMM, numpy and Python versions, the platform and integrator the runs
used, the machine's cores, quick or full, the wall time in all and per section, and the command.

The HTML is one file with no scripts, fonts or styles from elsewhere; its images, data and the docs pages it
links to lie beside it (the docs pages are copied into ``DIR/docs/``), so the folder opens offline from anywhere.
:func:`results_table` is the claim table as Markdown: the README's results table is generated from it.
"""
from __future__ import annotations

import functools
import html
import os
import platform as platform_module
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from omm_magnets import __version__

#: The repository's docs folder (in a source checkout; an installed package has its pages as omm_magnets.docs).
REPO_ROOT = Path(__file__).resolve().parents[1]
DOCS = REPO_ROOT / "docs"


#: The kinds of uncertainty a claim row states, each with what it means (every row states at least one).
UNCERTAINTY_KINDS = {
    "statistical": "from the runs themselves: a fit's standard error, or the spread over perturbed starts (standard "
                   "error of the mean, Wilson interval of a probability, bootstrap interval of a fit)",
    "discretisation": "a simulated number's dependence on the time step or the resolution, measured by a second one",
    "numerical": "an exact computation's precision, measured: rounding (float64 against mpmath, a degenerate pair's "
                 "split), a solver's residual or tolerance, a sum's tail bound; no statistical error is invented",
    "interval": "a threshold bracketed by what was decided at whole N: stands at N1, buckles at N2",
}


@dataclass
class Claim:
    """One row of the report: the paper's claim, its number, the simulated one, the exact discrete one, and the
    row's uncertainty: ``((kind, text), ...)``, each kind one of :data:`UNCERTAINTY_KINDS` (what the numbers of the
    row are good to, and how that was measured)."""

    section: str
    claim: str
    paper: str
    simulated: str
    exact: str
    verdict: str
    page: str = ""
    uncertainty: tuple = ()

    def __post_init__(self):
        self.uncertainty = tuple(tuple(part) for part in self.uncertainty)
        for part in self.uncertainty:
            if len(part) != 2 or part[0] not in UNCERTAINTY_KINDS or not str(part[1]).strip():
                raise ValueError(f"claim {self.claim!r}: an uncertainty is (kind, text) with kind one of "
                                 f"{', '.join(UNCERTAINTY_KINDS)} and a text, got {part!r}")


def uncertainty_text(uncertainty) -> str:
    """A row's uncertainty as one line: ``kind: text; kind: text`` (empty when the row states none)."""
    return "; ".join(f"{kind}: {text}" for kind, text in uncertainty or ())


def missing_uncertainty(claims) -> list:
    """The claims (objects or ``report.json`` dicts) that state no uncertainty: the report's rule is that there
    are none."""
    rows = [c if isinstance(c, dict) else c.__dict__ for c in claims]
    return [row["claim"] for row in rows if not [part for part in row.get("uncertainty") or ()
                                                 if len(part) == 2 and part[0] in UNCERTAINTY_KINDS
                                                 and str(part[1]).strip()]]


@dataclass
class ReportFigure:
    """One figure of the paper, regenerated.

    ``paper_figure``: its label in the paper ("1", "2a", ...); ``images``: the pictures (paths inside the output
    folder; an animation first, then its still for print); ``simulated``, ``exact``, ``paper_drew``: the three
    parts of the caption; ``claims``: the rows it supports; ``data``: the files it was drawn from; ``page``: the
    docs page (``docs/NAME.md``); ``quick_note``: how the quick report thinned it (empty for the full report).
    """

    paper_figure: str
    title: str
    images: list
    simulated: str
    exact: str
    paper_drew: str
    claims: list = field(default_factory=list)
    data: list = field(default_factory=list)
    page: str = ""
    quick_note: str = ""


@dataclass
class Section:
    """A section of the paper: its figures, the claims no figure carries, notes, its wall time (s), the engines
    its runs used (platform and integrator, one line per scene) and whether it ran quick."""

    name: str
    title: str = ""
    figures: list = field(default_factory=list)
    claims: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    wall_seconds: float = 0.0
    engines: list = field(default_factory=list)
    quick: bool = False

    def all_claims(self) -> list:
        """Every claim once (a row two figures support is listed under both but counted once)."""
        seen, claims = set(), []
        for claim in [c for f in self.figures for c in f.claims] + list(self.claims):
            if id(claim) not in seen:
                seen.add(id(claim))
                claims.append(claim)
        return claims


@functools.lru_cache(maxsize=None)
def git_commit(root: Path = REPO_ROOT) -> str | None:
    """The checkout's commit (with ``+dirty`` when it has uncommitted changes), or None outside a git checkout;
    read once per process (:func:`omm_magnets.reproduce.reproduce` reads it before its first section: the commit
    that ran, not one made while it ran)."""
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"], capture_output=True,
                                text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty else "") if commit else None


def environment(engines=(), quick: bool = False, command: str | None = None) -> dict:
    """What made the report: versions, machine, the engines the runs used, quick or full, the command."""
    try:
        import openmm
        openmm_version = openmm.__version__
    except ImportError:                     # pragma: no cover - openmm is a dependency
        openmm_version = None
    import numpy
    return {"package": f"omm-magnets {__version__}", "git_commit": git_commit(),
            "openmm": openmm_version, "numpy": numpy.__version__, "python": platform_module.python_version(),
            "machine": f"{platform_module.machine()}, {os.cpu_count()} cores ({platform_module.system()})",
            "engines": sorted(set(engines)), "mode": "quick" if quick else "full",
            "command": command or "omm-magnets " + " ".join(sys.argv[1:])}


def copy_docs(pages, out: Path) -> dict:
    """Copy the docs pages the report links to into ``out/docs``; returns page -> the link that resolves from
    ``out`` (the copy), or None where the page is not in this installation (no link is written then)."""
    links = {}
    for page in sorted(set(p for p in pages if p)):
        source = REPO_ROOT / page
        if not source.is_file() and page.startswith("docs/"):
            source = _installed_page(page[len("docs/"):])
        if source is not None and source.is_file():
            target = out / page
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(source, target)
            links[page] = page
        else:
            links[page] = None
    return links


def _installed_page(name: str):
    """The docs page ``name`` shipped with an installed package (``omm_magnets/docs/``), or None."""
    from importlib import resources
    try:
        page = resources.files("omm_magnets.docs") / name
    except (ModuleNotFoundError, TypeError):           # a checkout without the mapping installed
        return None
    return page if page.is_file() else None


COLUMNS = ("section", "claim", "paper", "simulated", "exact", "uncertainty", "verdict")
#: The README's generated block lies between these lines.
README_BEGIN = "<!-- results table: generated from docs/figures/report.json by python -m omm_magnets.analysis.report -->"
README_END = "<!-- end of the generated results table -->"


def results_table(claims) -> str:
    """The claim table as Markdown, one row per claim (:class:`Claim` objects or their dicts, as in
    ``report.json``): the README's results table is this table of the committed report data."""
    rows = ["| section | claim | paper | simulated | exact discrete | uncertainty | verdict |",
            "|---|---|---|---|---|---|---|"]
    for c in claims:
        values = dict(c if isinstance(c, dict) else c.__dict__)
        values["uncertainty"] = uncertainty_text(values.get("uncertainty"))
        rows.append("| " + " | ".join(_md(values[k]) for k in COLUMNS) + " |")
    return "\n".join(rows) + "\n"


def claims_of(sections) -> list:
    return [c for s in sections for c in s.all_claims()]


def load_claims(report_json) -> list:
    """The claims (dicts) of a ``report.json`` written by ``omm-magnets reproduce``."""
    import json
    data = json.loads(Path(report_json).read_text())
    return [c for section in data["sections"] for c in section["claims"]]


def readme_with_table(readme_text: str, claims) -> str:
    """``readme_text`` with the block between :data:`README_BEGIN` and :data:`README_END` replaced by
    :func:`results_table` of ``claims``."""
    begin, end = readme_text.index(README_BEGIN) + len(README_BEGIN), readme_text.index(README_END)
    return readme_text[:begin] + "\n" + results_table(claims) + readme_text[end:]


def readme_table_block(readme_text: str) -> str:
    """The generated block of the README as it stands (between the markers, without them)."""
    begin, end = readme_text.index(README_BEGIN) + len(README_BEGIN), readme_text.index(README_END)
    return readme_text[begin:end].strip("\n") + "\n"


def _md(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _wall(seconds: float) -> str:
    minutes, rest = divmod(int(round(seconds)), 60)
    return f"{minutes} min {rest:02d} s" if minutes else f"{seconds:.1f} s"


def header_rows(env: dict, sections) -> list:
    total = sum(s.wall_seconds for s in sections)
    rows = [("package", env["package"] + (f", git {env['git_commit']}" if env.get("git_commit") else
                                          ", git commit unknown (not a checkout)")),
            ("versions", f"OpenMM {env['openmm']}, numpy {env['numpy']}, Python {env['python']}"),
            ("engine", ", ".join(env["engines"]) or "no simulation run"),
            ("machine", env["machine"]),
            ("mode", env["mode"] + (": fewer and shorter points per figure, each says how" if env["mode"] == "quick"
                                    else ": every point of every figure")),
            ("wall time", f"{_wall(total)} in all; " + ", ".join(f"{s.title or s.name} {_wall(s.wall_seconds)}"
                                                                  for s in sections)),
            ("command", env["command"])]
    return rows


def caption_text(figure: ReportFigure) -> str:
    text = (f"Paper figure {figure.paper_figure}: {figure.title}. Simulated: {figure.simulated} Exact: "
            f"{figure.exact} The paper drew: {figure.paper_drew}")
    if figure.quick_note:
        text += f" Quick report: {figure.quick_note}"
    return text


# ------------------------------------------------------------------------------------------------ markdown
def write_markdown(sections, env: dict, out: Path, links: dict) -> Path:
    lines = ["# The magneto-elastica, reproduced", "",
             "Each figure of the paper regenerated, each claim beside the number this package simulates and the "
             "exact discrete answer.", "", "| | |", "|---|---|"]
    lines += [f"| {key} | {_md(value)} |" for key, value in header_rows(env, sections)]
    lines += ["", "## Claims", "", results_table(claims_of(sections))]
    for section in sections:
        lines += [f"## {section.title or section.name}", ""]
        for figure in section.figures:
            lines += [f"### Figure {figure.paper_figure}: {figure.title}", ""]
            lines += [f"![figure {figure.paper_figure}]({image})" for image in figure.images]
            lines += ["", caption_text(figure), ""]
            if figure.claims:
                lines += ["| claim | paper | simulated | exact discrete | uncertainty | verdict |",
                          "|---|---|---|---|---|---|"]
                lines += [f"| {_md(c.claim)} | {_md(c.paper)} | {_md(c.simulated)} | {_md(c.exact)} | "
                          f"{_md(uncertainty_text(c.uncertainty))} | {_md(c.verdict)} |" for c in figure.claims]
                lines.append("")
            extras = ["data: " + ", ".join(f"[{Path(d).name}]({d})" for d in figure.data)] if figure.data else []
            if links.get(figure.page):
                extras.append(f"why the numbers differ: [{figure.page}]({links[figure.page]})")
            lines += [f"- {e}" for e in extras] + [""]
        for claim in section.claims:
            lines.append(f"- {claim.claim}: paper {claim.paper}, simulated {claim.simulated}, exact {claim.exact} "
                         f"({uncertainty_text(claim.uncertainty)}) -> {claim.verdict}")
        lines += [f"- {note}" for note in section.notes] + [f"- wall time {_wall(section.wall_seconds)}", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


# ------------------------------------------------------------------------------------------------ html
STYLE = """body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;max-width:1180px;margin:1em auto;
padding:0 1em;color:#222;line-height:1.4}h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;margin-top:1.6em}
table{border-collapse:collapse;margin:.4em 0}td,th{border:1px solid #ccc;padding:3px 6px;font-size:12.5px;
vertical-align:top;text-align:left}th{background:#f3f3f3}.header td:first-child{font-weight:600;white-space:nowrap}
.fig{display:flex;gap:1.2em;flex-wrap:wrap;margin:1em 0 2em}.pics{flex:1 1 480px;max-width:560px}
.pics img{max-width:100%;height:auto;display:block;margin-bottom:.4em;border:1px solid #eee}
.side{flex:1 1 420px}figcaption{font-size:13px;color:#333}.quick{color:#a34800;font-weight:600}
.verdict{font-weight:600}code{font-size:12px}"""


def _e(value) -> str:
    return html.escape(str(value))


def _claims_table(claims, with_section=False) -> str:
    head = ("<th>section</th>" if with_section else "") + ("<th>claim</th><th>paper</th><th>simulated</th>"
                                                           "<th>exact discrete</th><th>uncertainty</th>"
                                                           "<th>verdict</th>")
    body = "".join("<tr>" + (f"<td>{_e(c.section)}</td>" if with_section else "") +
                   f"<td>{_e(c.claim)}</td><td>{_e(c.paper)}</td><td>{_e(c.simulated)}</td><td>{_e(c.exact)}</td>"
                   f"<td>{_e(uncertainty_text(c.uncertainty))}</td>"
                   f"<td class='verdict'>{_e(c.verdict)}</td></tr>" for c in claims)
    return f"<table><tr>{head}</tr>{body}</table>"


def _figure_html(figure: ReportFigure, links: dict) -> str:
    anchor = f"fig{figure.paper_figure}"
    pictures = "".join(f"<img src='{_e(image)}' alt='paper figure {_e(figure.paper_figure)}: {_e(figure.title)}'>"
                       for image in figure.images)
    quick = (f" <span class='quick'>Quick report: {_e(figure.quick_note)}</span>" if figure.quick_note else "")
    caption = (f"<figcaption><b>Paper figure {_e(figure.paper_figure)}: {_e(figure.title)}.</b> "
               f"<b>Simulated:</b> {_e(figure.simulated)} <b>Exact:</b> {_e(figure.exact)} "
               f"<b>The paper drew:</b> {_e(figure.paper_drew)}{quick}</figcaption>")
    extras = []
    if figure.data:
        extras.append("data: " + ", ".join(f"<a href='{_e(d)}'>{_e(Path(d).name)}</a>" for d in figure.data))
    if links.get(figure.page):
        extras.append(f"why the numbers differ: <a href='{_e(links[figure.page])}'>{_e(figure.page)}</a>")
    side = (_claims_table(figure.claims) if figure.claims else "<p>(no claim row: a picture of the paper's "
                                                               "experiment)</p>")
    side += "".join(f"<p>{x}</p>" for x in extras)
    return (f"<h3 id='{anchor}'>Figure {_e(figure.paper_figure)}: {_e(figure.title)}</h3><div class='fig'>"
            f"<figure class='pics'>{pictures}{caption}</figure><div class='side'>{side}</div></div>")


def write_html(sections, env: dict, out: Path, links: dict) -> Path:
    header = "".join(f"<tr><td>{_e(k)}</td><td>{_e(v)}</td></tr>" for k, v in header_rows(env, sections))
    contents = "".join(f"<li><a href='#fig{_e(f.paper_figure)}'>figure {_e(f.paper_figure)}</a>: {_e(f.title)}</li>"
                       for s in sections for f in s.figures)
    body = []
    for section in sections:
        body.append(f"<h2>{_e(section.title or section.name)}</h2>")
        body += [_figure_html(f, links) for f in section.figures]
        if section.claims:
            body.append(_claims_table(section.claims))
        notes = list(section.notes) + [f"wall time {_wall(section.wall_seconds)}"]
        body.append("<ul>" + "".join(f"<li>{_e(n)}</li>" for n in notes) + "</ul>")
    page = ("<!doctype html><html lang='en'><head><meta charset='utf-8'>"
            "<meta name='viewport' content='width=device-width,initial-scale=1'>"
            f"<title>The magneto-elastica, reproduced</title><style>{STYLE}</style></head><body>"
            "<h1>The magneto-elastica, reproduced</h1>"
            "<p>Every figure of <i>The magneto-elastica: from self-buckling to self-assembly</i> (Vella, du Pontavice, "
            "Hall &amp; Goriely) regenerated by simulation, each claim beside the simulated and the exact discrete "
            f"number.</p><table class='header'>{header}</table><ul>{contents}"
            "<li><a href='#claims'>all claims</a> in one table</li></ul>" + "".join(body)
            + f"<h2 id='claims'>All claims</h2>{_claims_table([c for s in sections for c in s.all_claims()], True)}"
            "</body></html>\n")
    path = out / "report.html"
    path.write_text(page)
    return path


def write_report(sections, out, env: dict | None = None) -> tuple[Path, Path]:
    """Write ``out/report.md`` and ``out/report.html`` (and copy the docs pages they link to)."""
    out = Path(out)
    env = env or environment()
    pages = [f.page for s in sections for f in s.figures] + [c.page for s in sections for c in s.all_claims()]
    links = copy_docs(pages, out)
    return write_markdown(sections, env, out, links), write_html(sections, env, out, links)


def main(argv=None) -> int:
    """``python -m omm_magnets.analysis.report [REPORT_JSON [README]]``: copy a full report's claims into
    ``docs/figures/report.json`` (when another file is given) and regenerate the README's results table from it."""
    import sys
    args = list(sys.argv[1:] if argv is None else argv)
    committed = REPO_ROOT / "docs" / "figures" / "report.json"
    source = Path(args[0]) if args else committed
    readme = Path(args[1]) if len(args) > 1 else REPO_ROOT / "README.md"
    if source.resolve() != committed.resolve():
        committed.write_text(source.read_text())
    readme.write_text(readme_with_table(readme.read_text(), load_claims(committed)))
    print(f"wrote the results table of {committed} into {readme}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
