"""The report as a reader sees it: rendered by headless Chromium, every figure loads, every link resolves, no
console error; a screenshot is written beside it (issue 22).

Chromium is Debian's ``chromium`` package (``.ci/run`` installs it where it can); without it these tests are
skipped with the reason. The default test renders a report built by the real report code from a small run (two
sections); the slow one renders the whole ``omm-magnets reproduce --quick``.
"""
from __future__ import annotations

import pytest
from PIL import Image

from browser_check import check_page, figure_screenshots, find_chromium, screenshot
from figure_layout import edge_problems, ink_fraction, recording_layouts
from omm_magnets.analysis.report import claims_of, load_claims, missing_uncertainty
from omm_magnets.cli import main
from omm_magnets.reproduce import reproduce

needs_chromium = pytest.mark.skipif(find_chromium() is None,
                                    reason="no chromium here (Debian: apt-get install chromium; .ci/run does)")

#: Every figure of the paper the report regenerates, in the report's order (the paper's sections; 2b and 2c
#: with the ring and the cylinder they show).
PAPER_FIGURES = ("1", "2a", "4", "5", "6", "2b", "8", "2c")


def assert_renders(page, expected_figures):
    found = check_page(page)
    assert found["problems"] == []
    assert found["images"], "no image on the page"
    broken = [i for i in found["images"] if not (i["complete"] and i["width"] > 0 and i["height"] > 0)]
    assert broken == []
    dead = [link["href"] for link in found["links"] if not link["ok"]]
    assert dead == []
    assert any(link["href"].startswith("docs/") for link in found["links"])
    # every figure has its caption naming the paper's figure and its three parts
    assert len(found["captions"]) == len(expected_figures)
    for label, caption in zip(expected_figures, found["captions"]):
        assert caption.startswith(f"Paper figure {label}:")
        assert all(part in caption for part in ("Simulated:", "Exact:", "The paper drew:"))
    png = screenshot(page, page.with_name("report.png"))
    with Image.open(png) as image:
        assert image.format == "PNG" and image.size[0] > 0 and image.size[1] > 0
    # every figure as the reader sees it: whole inside the window, at its own aspect ratio (nothing cropped by the
    # page), drawn (the screenshot of it is not blank), and nothing of it cut at its own edges (a title wider than
    # the canvas leaves ink on the first and last pixel columns of every frame; checked on the file at full
    # resolution, which a downscaled screenshot blurs into its neighbours)
    viewport = found["page"]["viewport"]
    assert [i["src"] for i in found["images"] if i["shown"]["x"] + i["shown"]["width"] > viewport + 1] == []
    squeezed = [i["src"] for i in found["images"]
                if abs(i["shown"]["width"] * i["height"] / (i["shown"]["height"] * i["width"]) - 1) > 0.02]
    assert squeezed == []                      # 2 %: a box rounded to whole CSS pixels on a 100-px-tall figure
    crops = figure_screenshots(page, found, page.parent / "screenshots")
    assert len(crops) == len(found["images"])
    assert [crop.name for crop in crops if ink_fraction(crop) < 1e-3] == []
    assert [problem for i in found["images"] for problem in edge_problems(page.parent / i["src"])] == []
    return found


def assert_laid_out(layouts):
    """Every figure the report saved, checked by matplotlib's renderer (tests/figure_layout.py): no text cut at
    the canvas, no overlapping tick labels."""
    assert layouts, "no figure was saved"
    bad = {path: problems for path, problems in layouts.items() if problems}
    assert bad == {}, "\n".join(f"{path}: {'; '.join(problems)}" for path, problems in bad.items())


@needs_chromium
def test_small_report_renders_in_chromium(tmp_path):
    with recording_layouts() as layouts:
        sections = reproduce(tmp_path, quick=True, workers=0, sections=("growth", "energetics"),
                             log=lambda *_: None)
    assert_laid_out(layouts)
    assert missing_uncertainty(claims_of(sections)) == []       # the growth's threshold interval and sigma's error
    found = assert_renders(tmp_path / "report.html", [f.paper_figure for s in sections for f in s.figures])
    # the quick report says so on every figure
    assert all("Quick report:" in caption for caption in found["captions"])
    assert (tmp_path / "report.png").exists()
    # the header names the engine the growth ran on, resolved (not the 'auto' it was asked for)
    page = (tmp_path / "report.html").read_text()
    assert "column-growth: Reference platform" in page or "column-growth: CPU platform" in page


@needs_chromium
@pytest.mark.slow
def test_quick_reproduce_renders_every_figure_in_chromium(tmp_path):
    # 7 min 51 s here with the rendering (2 cores under a load average of about 9; the --quick run alone: 5 min 48 s)
    with recording_layouts() as layouts:
        assert main(["reproduce", "--quick", "--out", str(tmp_path)]) == 0
    assert_laid_out(layouts)
    assert missing_uncertainty(load_claims(tmp_path / "report.json")) == []     # every section's every row
    found = assert_renders(tmp_path / "report.html", PAPER_FIGURES)
    assert sorted(i["src"].rsplit(".", 1)[1] for i in found["images"]).count("gif") >= 3   # 2a, 2b, 2c animated
