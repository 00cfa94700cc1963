"""Exact geometries of touching spheres in natural units (radius 1, so touching centres are 2 apart).

Each builder returns ``(positions, directions)``: centres, shape (n, 3), and unit dipole vectors, shape (n, 3).
"""
from __future__ import annotations

import numpy as np


def straight_chain(n: int, spacing: float = 2.0, axis=(1.0, 0.0, 0.0)):
    """``n`` touching spheres along ``axis``, dipoles head to tail along it, centred on the origin."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    s = spacing * (np.arange(n) - (n - 1) / 2.0)
    return s[:, None] * axis[None, :], np.tile(axis, (n, 1))


def ring_of_spheres(n: int, spacing: float = 2.0):
    """Regular polygon of ``n`` touching spheres in the xy plane, dipoles tangent (counter-clockwise).

    The circumradius is ``R = (spacing / 2) / sin(pi / n)`` (``a csc(pi/N)`` in the paper).
    """
    if n < 2:
        raise ValueError(f"n must be >= 2 for a ring, got {n}")
    radius = 0.5 * spacing / np.sin(np.pi / n)
    phi = 2.0 * np.pi * np.arange(n) / n
    positions = radius * np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], axis=1)
    directions = np.stack([-np.sin(phi), np.cos(phi), np.zeros(n)], axis=1)
    return positions, directions


def project_ring(centres, spacing: float = 2.0, iterations: int = 20):
    r"""The closed ring nearest ``centres`` (shape (n, 3)) with every neighbour distance exactly ``spacing``.

    Gauss-Newton with minimum-norm steps on the ``n`` constraints ``|x_{i+1} - x_i| = spacing`` in the xy plane
    (``z`` kept): each step solves ``J dx = |r| - spacing`` in the least-squares, least-norm sense (quadratic
    convergence from a nearby ring; ``iterations`` steps). What distance-constrained (RATTLE) rings start from.
    """
    xy = np.asarray(centres, float)[:, :2].copy()
    n = len(xy)
    for _ in range(iterations):
        r = np.roll(xy, -1, axis=0) - xy
        length = np.linalg.norm(r, axis=1)
        jac = np.zeros((n, 2 * n))
        for i in range(n):
            j = (i + 1) % n
            jac[i, 2 * j:2 * j + 2] += r[i] / length[i]
            jac[i, 2 * i:2 * i + 2] -= r[i] / length[i]
        xy -= np.linalg.lstsq(jac, length - spacing, rcond=None)[0].reshape(n, 2)
    return np.column_stack([xy, np.asarray(centres, float)[:, 2]])
