"""The figure checker of the browser test catches what issue 31 saw: a title cut on both sides (figure 1) and a log
axis whose tick labels overlap (figure 4); the fixed forms pass. About 1 s."""
from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from figure_layout import edge_problems, layout_problems
from omm_magnets.reproduce import _readable_log_ticks


def _figure(width=5.0):
    fig = Figure(figsize=(width, 3.0), dpi=100)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


LONG_TITLE = "Figure 1: N = 25, 2a = 6 mm, B = 1.195 T, both ends clamped; blue: elastica, K = K_eff, L = 2aN"


def test_a_title_wider_than_the_canvas_is_found_and_a_wrapped_one_passes(tmp_path):
    fig, ax = _figure()
    ax.plot([0, 1], [0, 1])
    fig.suptitle(LONG_TITLE, fontsize=10)
    fig.tight_layout()
    problems = layout_problems(fig)
    assert any("is cut at the canvas edge (left by" in p and "right by" in p for p in problems), problems
    fig.savefig(tmp_path / "cut.png")
    assert {p.split(" edge")[0].rsplit(" ", 1)[1] for p in edge_problems(tmp_path / "cut.png")} >= {"left", "right"}

    fig, ax = _figure()
    ax.plot([0, 1], [0, 1])
    fig.suptitle(LONG_TITLE[:48] + "\n" + LONG_TITLE[48:], fontsize=10)
    fig.tight_layout()
    assert layout_problems(fig) == []
    fig.savefig(tmp_path / "whole.png")
    assert edge_problems(tmp_path / "whole.png") == []


def test_overlapping_log_tick_labels_are_found_and_readable_ticks_pass():
    n = np.arange(3, 61)
    fig, ax = _figure()
    ax.semilogx(n, 1 / n)                      # figure 4's axis: 3 to 60, minor ticks labelled
    inset = ax.inset_axes([0.55, 0.55, 0.4, 0.4])
    inset.loglog(n[n >= 10], 1 / n[n >= 10] ** 3)
    fig.tight_layout()
    problems = layout_problems(fig)
    assert any("x tick labels" in p and "overlap" in p for p in problems), problems
    assert any(p.startswith("axes 1") for p in problems), problems          # the inset is checked too
    for axes in (ax, inset):
        _readable_log_ticks(axes, "x")
    fig.tight_layout()
    assert layout_problems(fig) == []
