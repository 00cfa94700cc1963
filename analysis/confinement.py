r"""Reductions of the confinement scene (paper figure 1): shapes against the elastica, self-contact, end force.

Everything here takes a frame (centres and dipoles, any units given with the radius) and returns numbers; nothing
runs a simulation.

Natural alignment
-----------------
Both clamps are the same in the chain and in the rod, so the frame is fixed by them: sphere 0's centre at the
origin, the clamp axis (sphere 0 to sphere N-1) along ``+x``. The rod of length ``L = 2aN`` runs from
``(-a, 0)`` to ``(D + a, 0)`` (see :mod:`omm_magnets.systems.confinement`), and so does the chain's centre-line:
the polyline through the centres, extended by ``a`` along the clamp axis beyond each clamped centre. The only
freedom left is the side of the buckle, a mirror ``y -> -y``, chosen to match. The two curves are compared at
equal arc length: the shape distance is ``sqrt(mean_s |r_chain(s) - r_rod(s)|^2) / L`` over a uniform grid of
``s`` in ``[0, L]``.
"""
from __future__ import annotations

import numpy as np

from omm_magnets.dipolar import dipole_forces, dipole_torques
from omm_magnets.theory.chain_statics import CONTACT_TOLERANCE, pair_mask, planar_dipole_forces

#: Arc-length samples of the shape distance: the chain's polyline is exact between centres and the rod is
#: interpolated linearly on its own grid (401 points: error ~ (L/400)^2 kappa / 8 ~ 1e-6 L).
SHAPE_SAMPLES = 2001


def clamp_frame(centres, directions=None):
    """Centres (and dipoles) rotated and shifted into the clamp frame: sphere 0 at the origin, sphere N-1 on +x.

    ``centres`` ``(n, 2|3)`` in any length unit (the xy plane is used); returns ``(n, 2)`` arrays.
    """
    centres = np.asarray(centres, dtype=float)[:, :2]
    axis = centres[-1] - centres[0]
    c, s = axis / np.linalg.norm(axis)
    rotation = np.array([[c, s], [-s, c]])
    out = (centres - centres[0]) @ rotation.T
    if directions is None:
        return out
    return out, np.asarray(directions, dtype=float)[:, :2] @ rotation.T


def compression_of(centres, radius: float) -> float:
    """``dL / 2aN`` of a frame from its clamped centres: ``(2a(N-1) - D) / 2aN``."""
    centres = np.asarray(centres, dtype=float)
    n = len(centres)
    separation = float(np.linalg.norm(centres[-1, :2] - centres[0, :2]))
    return (2.0 * radius * (n - 1) - separation) / (2.0 * radius * n)


def chain_centreline(centres, radius: float):
    """The chain's centre-line in the clamp frame: vertices ``(n + 2, 2)`` and their arc lengths ``(n + 2,)``.

    The polyline through the centres, extended by ``radius`` along the clamp axis beyond each clamped centre.
    """
    frame = clamp_frame(centres)
    separation = frame[-1, 0]
    vertices = np.vstack([[-radius, 0.0], frame, [separation + radius, 0.0]])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(vertices, axis=0), axis=1))])
    return vertices, arc


def _at_arc(vertices, arc, s):
    return np.column_stack([np.interp(s, arc, vertices[:, 0]), np.interp(s, arc, vertices[:, 1])])


def aligned_elastica(centres, radius: float, rod_s, rod_x, rod_y):
    """The rod's curve ``(m, 2)`` in the chain's clamp frame, mirrored to the chain's side of the buckle.

    ``rod_s``, ``rod_x``, ``rod_y``: the rod's arc length and coordinates, same length unit as ``centres``, with
    the rod from ``(-a, 0)`` to ``(D + a, 0)``.
    """
    vertices, arc = chain_centreline(centres, radius)
    rod = np.column_stack([rod_x, rod_y]).astype(float)
    # Side of the buckle: the sign of the area between each curve and the clamp axis (robust for loops too).
    chain_side = np.trapezoid(vertices[:, 1], arc)
    rod_side = np.trapezoid(rod[:, 1], rod_s)
    if chain_side * rod_side < 0:
        rod[:, 1] = -rod[:, 1]
    return rod


def shape_distance(centres, radius: float, rod_s, rod_x, rod_y, samples: int = SHAPE_SAMPLES) -> float:
    """RMS distance between the chain's centre-line and the rod at equal arc length, over the length ``L``.

    ``centres`` ``(n, 2|3)`` and the rod (``rod_s`` from 0 to ``L``, coordinates from ``(-a, 0)``) in the same
    length unit as ``radius``. The chain's centre-line is ``2a(N-1) + 2a = 2aN`` long, as is the rod.
    """
    vertices, arc = chain_centreline(centres, radius)
    rod = aligned_elastica(centres, radius, rod_s, rod_x, rod_y)
    length = float(rod_s[-1])
    s = np.linspace(0.0, length, samples)
    chain = _at_arc(vertices, arc * (length / arc[-1]), s)
    elastica = _at_arc(rod, np.asarray(rod_s, float), s)
    return float(np.sqrt(np.mean(np.sum((chain - elastica) ** 2, axis=1))) / length)


def nonneighbour_gaps(centres, radius: float) -> tuple:
    """``(pairs (m, 2), gaps (m,))``: centre distance minus ``2a`` of every pair more than one apart."""
    centres = np.asarray(centres, dtype=float)
    n = len(centres)
    i, j = np.triu_indices(n, 2)
    gaps = np.linalg.norm(centres[j] - centres[i], axis=1) - 2.0 * radius
    return np.stack([i, j], axis=1), gaps


def touching_pairs(centres, radius: float, tolerance: float = CONTACT_TOLERANCE) -> list:
    """Non-neighbour pairs ``(i, j)`` whose centres are closer than ``2a (1 + tolerance)``."""
    pairs, gaps = nonneighbour_gaps(centres, radius)
    return [tuple(int(v) for v in p) for p in pairs[gaps < 2.0 * radius * tolerance]]


def self_contact(centres, radius: float, tolerance: float = CONTACT_TOLERANCE) -> bool:
    """Whether any non-neighbour pair touches (see :func:`touching_pairs`)."""
    return bool(touching_pairs(centres, radius, tolerance))


def end_force_by_balance(centres, directions, pair_range: int | None = None,
                         tolerance: float = CONTACT_TOLERANCE) -> dict:
    """End force from the Cartesian forces on the clamped spheres (natural units: centres in ``a``, E0/a).

    Every free sphere is in equilibrium under the dipole forces of all others and the normal contact forces of
    the spheres touching it (its neighbours and any touching non-neighbour). Those contact forces are the
    least-squares solution of the ``2(N-2)`` balance equations; the force that the chain and the other clamped
    sphere exert on clamped sphere ``N-1`` is then its dipole force plus its contact forces, and the end force is
    its component along the clamp axis, outwards (compressive positive, like ``-dE*/dD``). Dipole forces come from
    :func:`omm_magnets.dipolar.dipole_forces` (all pairs) or, with ``pair_range``, from the truncated planar sum.

    Returns ``end_force`` (at sphere N-1), ``end_force_at_0`` (the same at sphere 0: they agree by Newton's third
    law), ``transverse_force``, ``balance_residual`` (largest unbalanced force on a free sphere after the fit),
    ``torque_residual`` (largest dipole torque on a free sphere, E0), ``contact_forces`` (bonds then touching
    pairs) and ``touching``.
    """
    frame, dipoles = clamp_frame(centres, directions)
    n = len(frame)
    if pair_range is None:
        planar3 = np.column_stack([frame, np.zeros(n)])
        dipoles3 = np.column_stack([dipoles, np.zeros(n)])
        force = dipole_forces(planar3, dipoles3)[:, :2]
        torque = dipole_torques(planar3, dipoles3)[:, 2]
    else:
        phi = np.arctan2(dipoles[:, 1], dipoles[:, 0])
        _, grad_r, grad_phi = planar_dipole_forces(frame, phi, pair_mask(n, pair_range))
        force, torque = -grad_r, -grad_phi
    contacts = [(k - 1, k) for k in range(1, n)] + list(touching_pairs(frame, 1.0, tolerance))
    matrix = np.zeros((2 * n, len(contacts)))
    for column, (i, j) in enumerate(contacts):
        unit = (frame[j] - frame[i]) / np.linalg.norm(frame[j] - frame[i])
        matrix[2 * j: 2 * j + 2, column] += unit          # a push on j, away from i
        matrix[2 * i: 2 * i + 2, column] -= unit
    free = np.concatenate([[2 * k, 2 * k + 1] for k in range(1, n - 1)])
    values, *_ = np.linalg.lstsq(matrix[free], -force.reshape(-1)[free], rcond=None)
    total = force.reshape(-1) + matrix @ values
    residual = float(np.abs(total[free]).max())
    return {"end_force": float(total[2 * (n - 1)]), "end_force_at_0": float(-total[0]),
            "transverse_force": float(total[2 * (n - 1) + 1]), "balance_residual": residual,
            "torque_residual": float(np.abs(torque[1:-1]).max()), "contact_forces": values.tolist(),
            "touching": [tuple(c) for c in contacts[n - 1:]]}


def clamp_pair_force(centres, directions) -> float:
    """The part of the end force (E0/a, outwards at sphere N-1) that is the other clamped sphere's dipole force."""
    frame, dipoles = clamp_frame(centres, directions)
    pair = np.column_stack([frame[[0, -1]], np.zeros(2)])
    return float(dipole_forces(pair, np.column_stack([dipoles[[0, -1]], np.zeros(2)]))[1, 0])
