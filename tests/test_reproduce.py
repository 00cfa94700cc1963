"""``omm-magnets reproduce``: the report's numbers are the runs' own, beside independent exact values; the report
is organised by the paper's figures, says what made it, and the README's results table is generated from it."""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from PIL import Image

from omm_magnets.analysis.report import (README_BEGIN, README_END, UNCERTAINTY_KINDS, Claim, load_claims,
                                         missing_uncertainty, readme_table_block, results_table, uncertainty_text)
from omm_magnets.cli import main
from omm_magnets.errors import InputError
from omm_magnets.reproduce import reproduce
from omm_magnets.theory.ring_modes import ring_normal_modes

REPO = Path(__file__).resolve().parents[1]


def test_quick_ring_and_energetics_report(tmp_path):
    sections = reproduce(tmp_path, quick=True, workers=0, sections=("energetics", "ring"), log=lambda *_: None)
    ring = next(s for s in sections if s.name == "ring")
    figure6 = next(f for f in ring.figures if f.paper_figure == "6")
    assert len(figure6.claims) == 2
    for claim, n in zip(figure6.claims, (8, 12)):
        # the quick ring (soft contact with the loaded-spacing offset, pinch 0.02) is within 0.2 % of the
        # discrete normal modes (docs/ring_dynamics.md: < 0.05 % for this stiffness; 2 periods fit to ~1e-3)
        assert float(claim.simulated.split()[0]) == pytest.approx(ring_normal_modes(n).Omega_N2, rel=2e-3)
        assert "+-" in claim.simulated and "standard error" in claim.simulated      # every claim states its error
    figure2b = next(f for f in ring.figures if f.paper_figure == "2b")
    assert figure2b.images[0].endswith(".gif") and figure2b.images[1].endswith(".png")   # animation, then still
    energetics = next(s for s in sections if s.name == "energetics")
    stiffness = next(c for c in energetics.all_claims() if "ftilde" in c.claim)
    # ftilde(N) = N dU_N / pi^2 -> (pi/18)(zeta(3)+1/6) = 0.238924 with error O(N^-2) (docs/energetics.md)
    assert float(stiffness.exact.split()[0]) == pytest.approx(0.2389238, rel=1e-3)
    report = (tmp_path / "report.md").read_text()
    assert report.count("| ring | ring N") == 2 and (tmp_path / "report.html").exists()
    for section in sections:
        for figure in section.figures:
            # every picture is a valid image, every figure has its caption's three parts and its data beside it
            for image in figure.images:
                with Image.open(tmp_path / image) as picture:
                    picture.verify()
            assert figure.simulated and figure.exact and figure.paper_drew and figure.page
            assert figure.quick_note, "the quick report says so on each figure"
            for data in figure.data:
                json.loads((tmp_path / data).read_text())
        for claim in section.all_claims():
            assert claim.paper and claim.exact and claim.verdict and "n/a" not in (claim.paper + claim.simulated)
    # every row states its uncertainty and of which kind: the ring's the fit's standard error and the normal
    # modes' rounding, each exact sum its rounding measured against mpmath
    claims = [c for s in sections for c in s.all_claims()]
    assert missing_uncertainty(claims) == []
    for claim in figure6.claims:
        assert [kind for kind, _ in claim.uncertainty] == ["statistical", "numerical"]
        assert "standard error" in claim.uncertainty[0][1] and "split" in claim.uncertainty[1][1]
    assert all(kind == "numerical" and "mpmath" in text for c in energetics.all_claims() for kind, text in c.uncertainty)
    # the header: versions, machine, quick, per-section wall time, the command
    page = (tmp_path / "report.html").read_text()
    for needle in ("omm-magnets 0.", "OpenMM", "numpy", "Python", "cores", "quick", "wall time", "Section 4a"):
        assert needle in page
    assert not re.search(r"<script|https?://", page), "the page loads nothing from elsewhere"
    # the docs pages it links to are copied beside it
    for link in re.findall(r"href='(docs/[^']+)'", page):
        assert (tmp_path / link).is_file()
    # the simulated number in the report is the one in the run's own summary
    summaries = [json.loads(p.read_text()) for p in (tmp_path / "ring" / "ring" / "points").glob("*/summary.json")]
    # (the report prints 6 significant digits: equal to 1e-5 relative)
    assert sorted(float(c.simulated.split()[0]) for c in figure6.claims) == \
        pytest.approx(sorted(s["results"]["Omega_N2"] for s in summaries), rel=1e-5)
    # report.json carries the same claims: the README's table is generated from it
    assert results_table(load_claims(tmp_path / "report.json")) in report
    assert missing_uncertainty(load_claims(tmp_path / "report.json")) == []
    assert "| uncertainty |" in report and uncertainty_text(figure6.claims[0].uncertainty) in report


def test_a_claim_without_an_uncertainty_is_found_and_a_wrong_kind_refused():
    rows = [Claim("s", "stated", "1", "2", "3", "ok", uncertainty=(("statistical", "+- 0.1 (fit)"),)),
            Claim("s", "silent", "1", "2", "3", "ok"),
            {"claim": "blank", "uncertainty": [["numerical", " "]]}, {"claim": "old report.json row"}]
    assert missing_uncertainty(rows) == ["silent", "blank", "old report.json row"]
    with pytest.raises(ValueError, match="kind one of " + ", ".join(UNCERTAINTY_KINDS)):
        Claim("s", "typo", "1", "2", "3", "ok", uncertainty=(("statistic", "+- 0.1"),))
    assert "| uncertainty |" in results_table(rows[:1]) and "statistical: +- 0.1 (fit)" in results_table(rows[:1])


def test_cli_report_names_its_command(tmp_path, capsys):
    assert main(["reproduce", "--quick", "--only", "energetics", "--workers", "0", "--out", str(tmp_path)]) == 0
    page = (tmp_path / "report.html").read_text()
    assert f"omm-magnets reproduce --quick --only energetics --workers 0 --out {tmp_path}" in page
    assert "Paper figure 4" in page and "ftilde" in capsys.readouterr().out


def test_readme_results_table_is_the_committed_report_table():
    readme = (REPO / "README.md").read_text()
    assert README_BEGIN in readme and README_END in readme
    claims = load_claims(REPO / "docs" / "figures" / "report.json")
    assert readme_table_block(readme) == results_table(claims), \
        "README's table is stale: python -m omm_magnets.analysis.report regenerates it"
    assert missing_uncertainty(claims) == [], "every row of the committed report states its uncertainty"
    assert "(docs/figures/report.png)" in readme and (REPO / "docs" / "figures" / "report.png").is_file()


def test_unknown_section_is_refused(tmp_path, capsys):
    with pytest.raises(InputError, match="--only"):
        reproduce(tmp_path, sections=("rings",))
    with pytest.raises(SystemExit) as exit_:          # argparse refuses the choice, naming --only
        main(["reproduce", "--only", "rings", "--out", str(tmp_path)])
    assert exit_.value.code == 2 and "--only" in capsys.readouterr().err
