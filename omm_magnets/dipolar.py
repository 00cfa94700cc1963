r"""Exact point-dipole sums in numpy: the reference every OpenMM force is checked against.

For unit dipole directions :math:`\hat m_i` at centres :math:`r_i` and prefactor
:math:`k = \mu_0 |m|^2 / 4\pi` the pair energy is

.. math::

    U_{ij} = k \left[ \frac{\hat m_i\cdot\hat m_j}{r^3}
             - 3\,\frac{(\hat m_i\cdot r)(\hat m_j\cdot r)}{r^5} \right],
    \qquad r = r_j - r_i .

In natural units (length ``a``, energy ``E0 = B^2 a^3/mu0``) ``k = 4 pi / 9``, the default here.
A uniformly magnetised sphere is exactly a point dipole outside itself, so these sums are exact for
non-overlapping spheres.
"""
from __future__ import annotations

import numpy as np

from .units import DIPOLE_PREFACTOR_NATURAL


def _pair_geometry(positions, directions):
    positions = np.asarray(positions, dtype=float)
    directions = np.asarray(directions, dtype=float)
    if positions.ndim != 2 or positions.shape[1] not in (2, 3) or directions.shape != positions.shape:
        raise ValueError("positions and directions must both have shape (n, 2) or (n, 3)")
    sep = positions[None, :, :] - positions[:, None, :]          # r_ij = r_j - r_i
    dist = np.linalg.norm(sep, axis=-1)
    np.fill_diagonal(dist, np.inf)
    return positions, directions, sep, dist


def dipole_energy(positions, directions, prefactor=DIPOLE_PREFACTOR_NATURAL, per_sphere=False):
    """Total dipolar energy of all pairs (each pair once).

    Parameters
    ----------
    positions : (n, d) array
        Sphere centres (natural units: length a by default).
    directions : (n, d) array
        Dipole vectors in units of ``|m|`` (unit vectors for identical spheres).
    prefactor : float
        ``mu0 |m|^2 / (4 pi)`` in the units of the result; ``4 pi / 9`` gives energies in ``E0``.
    per_sphere : bool
        Return the (n,) array of ``sum_j U_ij / 2`` instead of the total.
    """
    _, m, sep, dist = _pair_geometry(positions, directions)
    inv3 = dist**-3
    mi_mj = m @ m.T
    mi_r = np.einsum("ik,ijk->ij", m, sep)
    mj_r = np.einsum("jk,ijk->ij", m, sep)
    pair = prefactor * (mi_mj * inv3 - 3.0 * mi_r * mj_r * inv3 / dist**2)
    if per_sphere:
        return 0.5 * pair.sum(axis=1)
    return 0.5 * pair.sum()


def dipole_fields(positions, directions, prefactor=DIPOLE_PREFACTOR_NATURAL):
    """``-dU/dm_i``: the field at each sphere from all others, times ``prefactor`` (shape (n, d))."""
    _, m, sep, dist = _pair_geometry(positions, directions)
    inv3 = dist**-3
    mj_r = np.einsum("jk,ijk->ij", m, sep)
    field = 3.0 * (mj_r * inv3 / dist**2)[..., None] * sep - inv3[..., None] * m[None, :, :]
    return prefactor * field.sum(axis=1)


def dipole_forces(positions, directions, prefactor=DIPOLE_PREFACTOR_NATURAL):
    """Force ``-dU/dr_i`` on each sphere (shape (n, d))."""
    _, m, sep, dist = _pair_geometry(positions, directions)
    d = np.where(np.isfinite(dist), dist, 1.0)
    u = sep / d[..., None]
    mask = np.isfinite(dist)[..., None]
    mi_u = np.einsum("ik,ijk->ij", m, u)[..., None]
    mj_u = np.einsum("jk,ijk->ij", m, u)[..., None]
    mi_mj = (m @ m.T)[..., None]
    mi = m[:, None, :]
    mj = m[None, :, :]
    # Force that i exerts on j, u the unit vector from i to j:
    # F = 3k/r^4 [ (mi.u) mj + (mj.u) mi + (mi.mj) u - 5 (mi.u)(mj.u) u ]; Newton's third law holds
    # for the dipole pair force, so the force on i is minus the sum over j.
    f_on_j = 3.0 * prefactor / d[..., None] ** 4 * (mi_u * mj + mj_u * mi + mi_mj * u - 5.0 * mi_u * mj_u * u)
    f_on_j = np.where(mask, f_on_j, 0.0)
    return -f_on_j.sum(axis=1)


def dipole_torques(positions, directions, prefactor=DIPOLE_PREFACTOR_NATURAL):
    """Torque ``m_i x B_i`` on each sphere (3D input required)."""
    m = np.asarray(directions, dtype=float)
    if m.shape[1] != 3:
        raise ValueError("torques need 3D positions and directions")
    return np.cross(m, dipole_fields(positions, directions, prefactor))
