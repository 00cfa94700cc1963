r"""The triangular (hexagonal close-packed) sheet of touching spheres, natural units (radius 1, spacing 2).

Rows run along ``x``; row ``j`` sits at ``y = sqrt(3) j`` with its spheres at ``x = 2 n + (j mod 2)``. All dipoles
point along ``+x``, i.e. along a lattice row (the arrangement of the paper's ``alpha``).
"""
from __future__ import annotations

import numpy as np

from omm_magnets.errors import require

ROW_SPACING = np.sqrt(3.0)  # distance between neighbouring rows, units of a
AREA_PER_SPHERE = 2.0 * np.sqrt(3.0)  # area of the primitive cell for spacing 2, units of a^2


def lattice_disc(cutoff: float, include_origin: bool = False):
    """Lattice sites with ``0 < |r| <= cutoff`` (the origin too if asked), shape (n, 3) with ``z = 0``.

    Parameters
    ----------
    cutoff : float
        Radius of the disc, units of a (> 0).
    """
    require(cutoff > 0, "cutoff", "> 0", cutoff)
    j_max = int(np.floor(cutoff / ROW_SPACING))
    j = np.arange(-j_max, j_max + 1)
    n_max = int(np.ceil(cutoff / 2.0)) + 1
    n = np.arange(-n_max, n_max + 1)
    jj, nn = np.meshgrid(j, n, indexing="ij")
    x = (2.0 * nn + np.mod(jj, 2)).ravel()
    y = (ROW_SPACING * jj).ravel()
    r2 = x * x + y * y
    keep = (r2 <= cutoff * cutoff) & ((r2 > 0) | include_origin)
    return np.stack([x[keep], y[keep], np.zeros(keep.sum())], axis=1)


def lattice_patch(rows: int, columns: int):
    """``rows x columns`` spheres of the sheet (a parallelogram of whole rows), dipoles along +x.

    Returns ``(positions, directions)``, each (rows*columns, 3).
    """
    require(rows >= 1, "rows", ">= 1", rows)
    require(columns >= 1, "columns", ">= 1", columns)
    jj, nn = np.meshgrid(np.arange(rows), np.arange(columns), indexing="ij")
    x = (2.0 * nn + jj).ravel()          # shift each row by one radius: a rhombus of touching spheres
    y = (ROW_SPACING * jj).ravel()
    positions = np.stack([x, y, np.zeros_like(x)], axis=1)
    directions = np.tile([1.0, 0.0, 0.0], (len(x), 1))
    return positions, directions
