"""What a reader of a figure would see cut or jumbled, found with matplotlib's own renderer and in the PNG's pixels.

:func:`layout_problems` draws a figure and lists, in words:

* every visible text (titles, the suptitle, axis labels, tick labels, legends, annotations) whose box reaches
  outside the canvas (a title wider than the figure is cut on both sides in the PNG);
* the figure's tight bounding box (everything drawn) reaching outside the canvas;
* tick labels of one axis whose boxes overlap (a log axis over less than a decade labels its minor ticks
  ``3 x 10^0, 4 x 10^0, ...`` on top of each other).

:func:`edge_problems` reads a PNG or GIF (the figure as written; every frame) and reports ink on its outermost pixel
rows and columns: whatever touches the edge of a figure was cut there. :func:`recording_layouts` wraps
``Figure.savefig`` so that every figure saved inside the block (every figure of a report) is checked.
"""
from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.text import Text

#: Pixels by which a text box may reach past the canvas or into a neighbour before it counts: antialiasing and
#: the renderer's rounding of a box to whole pixels (a cut glyph reaches tens of pixels out).
SLACK_PX = 1.0
#: Channel values (0-255) that count as ink on a white background: anti-aliased grey of a frame line is < 200, a
#: compression artefact on white stays above 250.
INK_BELOW = 245


def _ticks_drawn(axis):
    """The ticks of ``axis`` inside its view (what the last draw drew)."""
    try:
        return axis._update_ticks()                     # matplotlib's own list of the ticks it draws
    except AttributeError:                              # pragma: no cover - very old matplotlib
        return axis.get_major_ticks() + axis.get_minor_ticks()


def _all_axes(fig) -> list:
    """The figure's axes with their insets (``Axes.inset_axes`` children are not in ``fig.axes``)."""
    found, todo = [], list(fig.axes)
    while todo:
        ax = todo.pop(0)
        found.append(ax)
        todo += list(getattr(ax, "child_axes", []))
    return found


def _tick_label_texts(fig) -> list:
    texts = []
    for ax in _all_axes(fig):
        for axis in (ax.xaxis, ax.yaxis):
            for tick in _ticks_drawn(axis):
                texts += [label for label in (tick.label1, tick.label2) if label.get_visible()]
    return texts


def _shown(text: Text) -> bool:
    return text.get_visible() and bool(text.get_text().strip()) and text.figure is not None


def _overlap(a, b) -> bool:
    return (min(a.x1, b.x1) - max(a.x0, b.x0) > SLACK_PX) and (min(a.y1, b.y1) - max(a.y0, b.y0) > SLACK_PX)


def layout_problems(fig: Figure, saved_tight: bool = False) -> list:
    """Clipped texts, a tight box past the canvas and overlapping tick labels of ``fig``, each as one sentence.
    ``saved_tight``: the figure is saved with ``bbox_inches="tight"`` (the PNG is the drawing's own box, so nothing
    can be cut at the canvas; only overlaps are looked for)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    canvas = fig.bbox
    problems = []
    tick_labels = set(map(id, _tick_label_texts(fig)))
    all_ticks = {id(label) for ax in _all_axes(fig) for axis in (ax.xaxis, ax.yaxis)
                 for tick in axis.get_major_ticks() + axis.get_minor_ticks() for label in (tick.label1, tick.label2)}
    for text in [] if saved_tight else fig.findobj(Text):
        if not _shown(text) or (id(text) in all_ticks and id(text) not in tick_labels):
            continue                                     # a tick outside the view is not drawn
        box = text.get_window_extent(renderer)
        cut = {"left": canvas.x0 - box.x0, "right": box.x1 - canvas.x1, "bottom": canvas.y0 - box.y0,
               "top": box.y1 - canvas.y1}
        sides = [f"{side} by {amount:.0f} px" for side, amount in cut.items() if amount > SLACK_PX]
        if sides:
            problems.append(f"text {text.get_text()[:60]!r} is cut at the canvas edge ({', '.join(sides)})")
    tight = fig.get_tightbbox(renderer)
    inches = fig.bbox_inches
    past = max(inches.x0 - tight.x0, tight.x1 - inches.x1, inches.y0 - tight.y0, tight.y1 - inches.y1)
    if past * fig.dpi > SLACK_PX and not saved_tight:
        problems.append(f"the drawing reaches {past * fig.dpi:.0f} px past the canvas (tight box {tight.bounds} in "
                        f"a {inches.width:g} x {inches.height:g} in figure)")
    for index, ax in enumerate(_all_axes(fig)):
        for name, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            labels = [t for tick in _ticks_drawn(axis) for t in (tick.label1, tick.label2) if _shown(t)]
            boxes = [t.get_window_extent(renderer) for t in labels]
            for i in range(len(boxes)):
                for j in range(i + 1, len(boxes)):
                    if _overlap(boxes[i], boxes[j]):
                        problems.append(f"axes {index} ({ax.get_title()[:30]!r}): {name} tick labels "
                                        f"{labels[i].get_text()!r} and {labels[j].get_text()!r} overlap")
    return problems


def edge_problems(png, margin: int = 1) -> list:
    """Ink in the outermost ``margin`` pixels of each side of ``png`` (every frame of an animation): what reaches
    the edge was cut there."""
    from PIL import Image, ImageSequence

    found = []
    with Image.open(png) as image:
        for index, frame in enumerate(ImageSequence.Iterator(image)):
            pixels = np.asarray(frame.convert("L"), dtype=float)
            sides = {"top": pixels[:margin], "bottom": pixels[-margin:], "left": pixels[:, :margin],
                     "right": pixels[:, -margin:]}
            where = f"{Path(png).name}" + (f" frame {index}" if index else "")
            found += [f"{where}: ink at the {side} edge ({int((strip < INK_BELOW).sum())} px): something is cut "
                      f"there" for side, strip in sides.items() if (strip < INK_BELOW).any()]
    return found


def ink_fraction(png) -> float:
    """Share of ``png``'s pixels that are ink (a blank screenshot of a figure is 0)."""
    from PIL import Image

    with Image.open(png) as image:
        return float((np.asarray(image.convert("L"), dtype=float) < INK_BELOW).mean())


@contextlib.contextmanager
def recording_layouts():
    """Within the block every ``Figure.savefig`` first checks its figure; yields ``{path: [problems]}``."""
    found = {}
    original = Figure.savefig

    def checked(self, fname, *args, **kwargs):
        found[str(fname)] = layout_problems(self, saved_tight=kwargs.get("bbox_inches") == "tight")
        return original(self, fname, *args, **kwargs)

    Figure.savefig = checked
    try:
        yield found
    finally:
        Figure.savefig = original
