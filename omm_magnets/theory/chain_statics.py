r"""The clamped chain's statics: exact constrained energy minimisation of a planar chain of dipolar spheres.

The solver of the confinement scene (:mod:`omm_magnets.systems.confinement`, paper figure 1), in natural units
(lengths ``a``, energies ``E0 = B^2 a^3 / mu0``, forces ``E0 / a``). ``N`` spheres with rigid neighbour contacts
(centres ``2a`` apart), clamped at both ends (sphere ``0`` at the origin, sphere ``N - 1`` at ``(D, 0)``, both
dipoles along ``+x``):

* coordinates ``q = (theta_1 .. theta_{N-1}, phi_1 .. phi_{N-2})``: bond angles from ``x`` and the free dipoles'
  angles (:func:`chain_state`, :func:`coordinates_of`);
* energy: every dipole pair, no cutoff (``pair_range`` keeps pairs up to that many neighbours apart), including the
  pair of clamped spheres (:class:`ChainModel`; :class:`SpringChainModel` replaces it by a nearest-neighbour
  spring chain of the same continuum stiffness);
* constraints: the clamp (two equalities) and ``|r_i - r_j| >= 2a`` for every non-neighbour pair (inequalities);
* :class:`QuasiStaticSolver`: Newton on the Karush-Kuhn-Tucker system with the exact Hessian (hyper-dual numbers,
  :func:`omm_magnets.theory.buckling.column_derivatives`) and an active set of touching pairs; where Newton cannot
  continue (a fold, a new contact) a shifted-Newton descent goes to the next minimum (the snap). The end force is
  the clamp's Lagrange multiplier (envelope theorem: ``P = -dE*/dD``).

:func:`quasi_static_path` steps the compression ``dL / 2aN`` along the path, :func:`euler_load` is the straight
chain's exact buckling load (linear stability), :func:`locate_fold` bisects where a branch ends.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from omm_magnets.errors import InputError
from omm_magnets.theory.buckling import column_derivatives
from omm_magnets.theory.constants import K_EFF_NATURAL
from omm_magnets.units import DIPOLE_PREFACTOR_NATURAL

#: Default out-of-line tilt of the start (rad): it shortens the chain by dL/2aN = 1e-4, far below any target.
DEFAULT_PERTURBATION = 0.02
#: Default compression step of the path (dL / 2aN).
DEFAULT_STEP = 0.01
#: Newton converges when the largest KKT residual (gradient in E0/rad, constraints in a) is below this: energies
#: are O(N) E0, so this is ~1e3 rounding units; the end force (~4e-3 E0/a at N = 25) is then good to ~1e-9.
KKT_TOLERANCE = 1e-11
#: A non-neighbour pair whose centres are closer than 2a (1 + CONTACT_TOLERANCE) counts as touching.
CONTACT_TOLERANCE = 1e-9


# ------------------------------------------------------------------------------------------------ the model
def chain_state(n: int, q):
    """Centres ``(n, 2)`` (a) and dipole angles ``(n,)`` (rad from ``x``) of the planar coordinates ``q``."""
    q = np.asarray(q, dtype=float)
    theta = q[: n - 1]
    bonds = 2.0 * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    centres = np.vstack([[0.0, 0.0], np.cumsum(bonds, axis=0)])
    phi = np.concatenate([[0.0], q[n - 1:], [0.0]])
    return centres, phi


def coordinates_of(centres, directions):
    """Inverse of :func:`chain_state`: ``q`` from centres (a, any origin, chain along x) and dipoles (n, 2|3)."""
    centres = np.asarray(centres, dtype=float)[:, :2]
    directions = np.asarray(directions, dtype=float)[:, :2]
    bonds = np.diff(centres, axis=0)
    theta = np.arctan2(bonds[:, 1], bonds[:, 0])
    phi = np.arctan2(directions[1:-1, 1], directions[1:-1, 0])
    return np.concatenate([theta, phi])


def pair_mask(n: int, pair_range: int | None = None) -> np.ndarray:
    """``(n, n)`` bool: pairs that interact (``i != j`` and ``|i - j| <= pair_range`` when given)."""
    index = np.arange(n)
    separation = np.abs(index[:, None] - index[None, :])
    mask = separation > 0
    if pair_range is not None:
        mask &= separation <= pair_range
    return mask


def planar_dipole_forces(centres, phi, mask=None, prefactor=DIPOLE_PREFACTOR_NATURAL):
    """Energy (E0), ``dE/dr`` ``(n, 2)`` (E0/a) and ``dE/dphi`` ``(n,)`` (E0/rad) of planar point dipoles.

    ``U_ij = k [m_i.m_j - 3 (m_i.u)(m_j.u)] / r^3`` over the pairs of ``mask`` (default: all).
    """
    n = len(phi)
    mask = pair_mask(n) if mask is None else mask
    d = centres[None, :, :] - centres[:, None, :]                   # d_ij = r_j - r_i
    r2 = np.where(mask, (d * d).sum(-1), 1.0)
    inv3 = np.where(mask, r2**-1.5, 0.0)
    inv5 = inv3 / r2
    m = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    t = np.stack([-np.sin(phi), np.cos(phi)], axis=1)
    mimj = m @ m.T
    mid = np.einsum("ik,ijk->ij", m, d)
    mjd = np.einsum("jk,ijk->ij", m, d)
    energy = 0.5 * prefactor * float((mimj * inv3 - 3.0 * mid * mjd * inv5).sum())
    # dU_ij / d d_ij for every ordered pair (i, j).
    coefficient = -3.0 * mimj * inv5 + 15.0 * mid * mjd * inv5 / r2
    dudd = prefactor * (coefficient[..., None] * d
                        - 3.0 * inv5[..., None] * (mjd[..., None] * m[:, None, :] + mid[..., None] * m[None, :, :]))
    grad_r = 0.5 * (dudd.sum(axis=0) - dudd.sum(axis=1))             # E = (1/2) sum over ordered pairs
    tid = np.einsum("ik,ijk->ij", t, d)
    dudphi = prefactor * ((t @ m.T) * inv3 - 3.0 * tid * mjd * inv5)  # dU_ij / dphi_i
    grad_phi = dudphi.sum(axis=1)
    return energy, grad_r, grad_phi


@dataclass
class ChainModel:
    """The clamped chain of ``n`` spheres in planar coordinates (natural units): energy, derivatives, constraints."""

    n: int
    pair_range: int | None = None
    mask: np.ndarray = field(init=False, repr=False)
    contact_pairs: np.ndarray = field(init=False, repr=False)
    between: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        self.mask = pair_mask(self.n, self.pair_range)
        i, j = np.triu_indices(self.n, 2)
        keep = ~((i == 0) & (j == self.n - 1))           # the clamped pair is held at D
        self.contact_pairs = np.stack([i[keep], j[keep]], axis=1)
        bonds = np.arange(1, self.n)
        self.between = ((self.contact_pairs[:, :1] < bonds[None, :]) & (bonds[None, :] <= self.contact_pairs[:, 1:]))

    @property
    def size(self) -> int:
        return 2 * self.n - 3

    def energy_gradient(self, q):
        """Energy (E0) and its gradient in ``q`` (E0/rad)."""
        n = self.n
        centres, phi = chain_state(n, q)
        energy, grad_r, grad_phi = planar_dipole_forces(centres, phi, self.mask)
        tail = np.cumsum(grad_r[::-1], axis=0)[::-1]     # sum_{k >= l} dE/dr_k: bond l moves spheres l .. n-1
        theta = np.asarray(q[: n - 1])
        dbond = 2.0 * np.stack([-np.sin(theta), np.cos(theta)], axis=1)
        return energy, np.concatenate([(tail[1:] * dbond).sum(axis=1), grad_phi[1:-1]])

    def energy(self, q) -> float:
        return self.energy_gradient(q)[0]

    def hessian(self, q) -> np.ndarray:
        """Exact Hessian in ``q`` (hyper-dual numbers through the clamped column's coordinates, see below).

        :func:`omm_magnets.theory.buckling.column_derivatives` measures angles from ``z`` with the chain along
        ``z`` and sphere 0 clamped; swapping the axes is a reflection, which leaves the dipole energy unchanged,
        so ``E(theta, phi) = E_column(theta, (phi, 0))`` and the Hessian is the column's without the last
        dipole (clamped here).
        """
        n = self.n
        column_q = np.concatenate([np.asarray(q, float), [0.0]])
        hess = column_derivatives(n, column_q, max_separation=self.pair_range).magnetic_hessian
        return hess[:-1, :-1]

    # ---- constraints: c(q) = 0 for the clamp, gap(q) >= 0 for non-neighbours ---------------------------------
    def clamp(self, q, separation):
        theta = np.asarray(q[: self.n - 1])
        value = np.array([2.0 * np.cos(theta).sum() - separation, 2.0 * np.sin(theta).sum()])
        jac = np.zeros((2, self.size))
        jac[0, : self.n - 1] = -2.0 * np.sin(theta)
        jac[1, : self.n - 1] = 2.0 * np.cos(theta)
        return value, jac

    def clamp_hessians(self, q):
        theta = np.asarray(q[: self.n - 1])
        hx, hy = np.zeros((self.size, self.size)), np.zeros((self.size, self.size))
        nb = self.n - 1
        hx[:nb, :nb] = np.diag(-2.0 * np.cos(theta))
        hy[:nb, :nb] = np.diag(-2.0 * np.sin(theta))
        return hx, hy

    def gaps(self, q, pairs=None):
        """``|r_i - r_j| - 2`` (a) for the non-neighbour ``pairs`` (indices into :attr:`contact_pairs`)."""
        centres, _ = chain_state(self.n, q)
        p = self.contact_pairs if pairs is None else self.contact_pairs[pairs]
        return np.linalg.norm(centres[p[:, 1]] - centres[p[:, 0]], axis=1) - 2.0

    def gap_derivatives(self, q, pairs):
        """Values, Jacobian ``(m, size)`` and Hessians ``(m, size, size)`` of the gaps of ``pairs``."""
        n, nb = self.n, self.n - 1
        centres, _ = chain_state(n, q)
        theta = np.asarray(q[:nb])
        bond = 2.0 * np.stack([np.cos(theta), np.sin(theta)], axis=1)
        dbond = np.stack([-bond[:, 1], bond[:, 0]], axis=1)
        p = self.contact_pairs[pairs]
        between = self.between[pairs].astype(float)
        d = centres[p[:, 1]] - centres[p[:, 0]]
        dist = np.linalg.norm(d, axis=1)
        u = d / dist[:, None]
        udb = between * (u @ dbond.T)                                    # d|d| / dtheta_l
        jac = np.zeros((len(p), self.size))
        jac[:, :nb] = udb
        hess = np.zeros((len(p), self.size, self.size))
        gram = dbond @ dbond.T
        hess[:, :nb, :nb] = (between[:, :, None] * between[:, None, :] * gram[None] - udb[:, :, None] * udb[:, None, :]
                             ) / dist[:, None, None]
        diag = between * (u @ (-bond).T)
        hess[:, np.arange(nb), np.arange(nb)] += diag
        return dist - 2.0, jac, hess


class SpringChainModel(ChainModel):
    r"""The discrete elastica: the same rigid bonds and contacts, no dipoles, angular springs at the joints.

    ``E = (kappa/2) [theta_1^2 + sum_l (theta_{l+1} - theta_l)^2 + theta_{N-1}^2]`` with ``kappa = K / 2a``
    (joints at the free spheres and at both clamps, whose tangents are held along ``x``). The ``phi`` coordinates
    are tied to the local tangent, ``(kappa/2) sum_k (phi_k - (theta_k + theta_{k+1})/2)^2``, which is zero at
    every equilibrium and keeps the Hessian regular. It isolates discreteness and the clamps' geometry: its shape
    differs from the continuous elastica's by those alone (the shape does not depend on ``K``).
    """

    def __init__(self, n: int, stiffness: float = K_EFF_NATURAL):
        super().__init__(n, None)
        nb = n - 1
        difference = np.zeros((nb + 1, nb))
        difference[np.arange(nb), np.arange(nb)] = 1.0
        difference[np.arange(1, nb + 1), np.arange(nb)] = -1.0          # rows: theta_1, theta_2 - theta_1, ...
        tie = np.zeros((n - 2, 2 * n - 3))
        for k in range(n - 2):
            tie[k, k] = tie[k, k + 1] = -0.5
            tie[k, nb + k] = 1.0
        full = np.zeros((nb + 1, 2 * n - 3))
        full[:, :nb] = difference
        kappa = stiffness / 2.0
        self._quadratic = kappa * (full.T @ full + tie.T @ tie)

    def energy_gradient(self, q):
        q = np.asarray(q, float)
        grad = self._quadratic @ q
        return 0.5 * float(q @ grad), grad

    def hessian(self, q):
        return self._quadratic.copy()


@dataclass
class Equilibrium:
    """One converged step of the path (natural units).

    ``compression``: ``dL / 2aN``; ``q``: coordinates; ``energy`` (E0); ``end_force``: ``P = -dE*/dD`` (E0/a,
    compressive positive), the clamp's multiplier; ``transverse_force``: the clamp's ``y`` multiplier (E0/a);
    ``contacts``: touching non-neighbour pairs ``(i, j)`` and their contact forces (E0/a);
    ``lowest_eigenvalue``: of the Hessian of the Lagrangian on the constraints' tangent space (> 0: a strict
    local minimum); ``method``: ``"newton"`` or ``"jump"`` (descent from the previous state, see
    :meth:`QuasiStaticSolver.minimise`).
    """

    compression: float
    q: np.ndarray = field(repr=False)
    energy: float
    end_force: float
    transverse_force: float
    contacts: list
    contact_forces: list
    lowest_eigenvalue: float
    kkt_residual: float
    method: str

    def state(self, n):
        return chain_state(n, self.q)


def _null_space(jac):
    if jac.shape[0] == 0:
        return np.eye(jac.shape[1])
    return scipy.linalg.null_space(jac)


class QuasiStaticSolver:
    """Constrained minimisation of :class:`ChainModel` at given clamp separations (see the module docstring)."""

    def __init__(self, model: ChainModel):
        self.model = model

    def _kkt(self, q, lam, separation, active):
        model = self.model
        energy, grad = model.energy_gradient(q)
        cval, cjac = model.clamp(q, separation)
        if len(active):
            gval, gjac, ghess = model.gap_derivatives(q, active)
        else:
            gval, gjac, ghess = np.zeros(0), np.zeros((0, model.size)), np.zeros((0, model.size, model.size))
        jac = np.vstack([cjac, gjac])
        residual = np.concatenate([grad - jac.T @ lam, cval, gval])
        return energy, grad, jac, residual, ghess

    def _lagrangian_hessian(self, q, lam, active, magnetic=None):
        model = self.model
        hx, hy = model.clamp_hessians(q)
        lagrangian = (model.hessian(q) if magnetic is None else magnetic) - lam[0] * hx - lam[1] * hy
        if len(active):
            lagrangian = lagrangian - np.einsum("p,pab->ab", lam[2:], model.gap_derivatives(q, active)[2])
        return lagrangian

    def newton(self, q, lam, separation, active, max_iterations=40):
        """Newton's method on the KKT system with ``active`` contacts; returns ``(q, lam, residual)`` or None.

        The exact Hessian is refreshed only when an iteration fails to halve the residual (a chord method: the
        predictor starts close, and the Hessian is the costly part).
        """
        model = self.model
        q, lam = np.array(q, float), np.array(lam, float)
        lagrangian, previous = None, math.inf
        for _ in range(max_iterations):
            _, _, jac, residual, _ = self._kkt(q, lam, separation, active)
            norm = float(np.abs(residual).max())
            if not math.isfinite(norm):
                return None
            if norm < KKT_TOLERANCE:
                return q, lam, norm
            if lagrangian is None or norm > 0.5 * previous:
                lagrangian = self._lagrangian_hessian(q, lam, active)
            previous = norm
            m = jac.shape[0]
            kkt = np.block([[lagrangian, -jac.T], [jac, np.zeros((m, m))]])
            try:
                step = np.linalg.solve(kkt, -residual)
            except np.linalg.LinAlgError:
                return None
            if not np.all(np.isfinite(step)) or np.abs(step[: model.size]).max() > 0.5:
                return None
            q, lam = q + step[: model.size], lam + step[model.size:]
        return None

    def lowest_eigenvalue(self, q, lam, active):
        """Lowest eigenvalue of the Lagrangian's Hessian on the tangent space of the active constraints."""
        model = self.model
        jac = model.clamp(q, 0.0)[1]
        if len(active):
            jac = np.vstack([jac, model.gap_derivatives(q, active)[1]])
        z = _null_space(jac)
        return float(np.linalg.eigvalsh(z.T @ self._lagrangian_hessian(q, lam, active) @ z)[0])

    def _project(self, q, separation, active, iterations=30):
        """Gauss-Newton (minimum-norm steps) onto the clamp and the active contacts; None if it fails."""
        model = self.model
        for _ in range(iterations):
            value, jac = model.clamp(q, separation)
            if len(active):
                gval, gjac, _ = model.gap_derivatives(q, active)
                value, jac = np.concatenate([value, gval]), np.vstack([jac, gjac])
            if np.abs(value).max() < 1e-13:
                return q
            try:
                q = q - jac.T @ np.linalg.solve(jac @ jac.T, value)
            except np.linalg.LinAlgError:
                return None
        return q if np.abs(value).max() < 1e-10 else None

    def minimise(self, q, separation, active=(), max_iterations=400):
        """Descend in energy from ``q`` on the constraint set: returns ``(q, active)`` near a local minimum.

        A Levenberg-Marquardt-shifted Newton method on the tangent space of the clamp and the touching pairs: the
        shift keeps every step downhill and no longer than 0.05 rad; after each step the state is projected back
        onto the constraints. A pair that a step would push into overlap becomes a contact (projected to touch);
        a contact whose multiplier pulls is released. Only accepted steps that lower the energy are taken, so the
        descent follows the chain's own way down after a fold (the snap of the real chain, without inertia).
        Newton then polishes the result to the KKT tolerance.
        """
        model = self.model
        active = np.array(sorted(active), dtype=int)
        q = self._project(np.asarray(q, float), separation, active)
        if q is None:
            raise InputError("compression: cannot meet the clamp constraint from the previous state")
        energy, shift = model.energy(q), None
        for _ in range(max_iterations):
            lam = self.multipliers(q, separation, active)
            pulling = active[lam[2:] < 0]
            if len(pulling):
                active = np.setdiff1d(active, pulling[np.argmin(lam[2:][lam[2:] < 0])])
                continue
            jac = model.clamp(q, separation)[1]
            if len(active):
                jac = np.vstack([jac, model.gap_derivatives(q, active)[1]])
            z = _null_space(jac)
            grad = z.T @ model.energy_gradient(q)[1]
            hess = z.T @ self._lagrangian_hessian(q, lam, active) @ z
            values = np.linalg.eigvalsh(hess)
            if np.abs(grad).max() < 1e-9 and values[0] > 0:
                break
            scale = np.abs(values).max()
            shift = max(0.0, -values[0]) + 1e-6 * scale if shift is None else max(shift, -values[0] + 1e-6 * scale)
            for _attempt in range(60):
                step = z @ np.linalg.solve(hess + shift * np.eye(len(hess)), -grad)
                if np.abs(step).max() > 0.05:
                    shift *= 4.0
                    continue
                trial_active = active
                trial = self._project(q + step, separation, trial_active)
                if trial is not None:
                    overlapping = np.setdiff1d(np.flatnonzero(model.gaps(trial) < -CONTACT_TOLERANCE), active)
                    if len(overlapping):
                        trial_active = np.union1d(active, overlapping)
                        trial = self._project(q + step, separation, trial_active)
                if trial is not None and model.energy(trial) < energy:
                    q, active, energy = trial, trial_active, model.energy(trial)
                    shift *= 0.25
                    break
                shift = 4.0 * shift + 1e-6 * scale
            else:
                break
        return q, active

    def multipliers(self, q, separation, active):
        """Least-squares multipliers of the active constraints at ``q``: ``grad E = J^T lam``."""
        _, grad = self.model.energy_gradient(q)
        jac = self.model.clamp(q, separation)[1]
        if len(active):
            jac = np.vstack([jac, self.model.gap_derivatives(q, active)[1]])
        return np.linalg.lstsq(jac.T, grad, rcond=None)[0]

    def solve(self, compression, q_guess, lam_guess=None, active=()):
        """The equilibrium at ``compression`` (``dL / 2aN``) nearest ``q_guess``: an :class:`Equilibrium`."""
        model = self.model
        n = model.n
        separation = 2.0 * (n - 1) - 2.0 * n * compression
        active = np.array(sorted(active), dtype=int)
        method = "newton"
        if lam_guess is None or len(lam_guess) != 2 + len(active):
            lam_guess = self.multipliers(q_guess, separation, active)
        for _attempt in range(2 * len(model.contact_pairs) + 2):
            found = self.newton(q_guess, lam_guess, separation, active)
            if found is None or self.lowest_eigenvalue(found[0], found[1], active) <= 0:
                # No nearby minimum on this active set: the branch ends (a fold or a new contact). Minimise from
                # the last state; the new active set is what touches there.
                method = "jump"
                q_guess, active = self.minimise(q_guess, separation, active)
                lam_guess = self.multipliers(q_guess, separation, active)
                found = self.newton(q_guess, lam_guess, separation, active)
                if found is None:
                    raise InputError(f"compression: no equilibrium found at dL/2aN = {compression:g}")
            q, lam, residual = found
            gaps = model.gaps(q)
            violated = np.setdiff1d(np.flatnonzero(gaps < -CONTACT_TOLERANCE), active)
            released = active[lam[2:] < 0]
            if not len(violated) and not len(released):
                break
            active = np.array(sorted(set(active.tolist()) - set(released.tolist()) | set(violated.tolist())), int)
            q_guess = q
            lam_guess = self.multipliers(q, separation, active)
        else:
            raise InputError(f"compression: the contact set did not settle at dL/2aN = {compression:g}")
        energy = model.energy(q)
        return Equilibrium(float(compression), q, energy, float(-lam[0]), float(lam[1]),
                           [tuple(int(v) for v in model.contact_pairs[p]) for p in active],
                           [float(v) for v in lam[2:]], self.lowest_eigenvalue(q, lam, active), residual, method), \
            lam, active


def path_compressions(targets, perturbation: float = DEFAULT_PERTURBATION, step: float = DEFAULT_STEP,
                      ramp: int = 3):
    """The compressions of the path: the start ``perturbation^2 / 4``, a geometric ramp to ``step``, then
    multiples of ``step`` up to the largest target, and every target."""
    targets = sorted(float(c) for c in np.atleast_1d(targets))
    start = perturbation**2 / 4.0
    values = set(np.geomspace(start, step, ramp + 2)[1:-1].tolist())
    values |= {round(step * k, 12) for k in range(1, int(targets[-1] / step + 1e-9) + 1)}
    values |= set(targets)
    return sorted(v for v in values if v <= targets[-1] + 1e-15)


def quasi_static_path(n: int, compressions, perturbation: float = DEFAULT_PERTURBATION, step: float = DEFAULT_STEP,
                      pair_range: int | None = None, start=None, callback=None, model: ChainModel | None = None
                      ) -> list:
    """Equilibria of the clamped chain along the path to ``max(compressions)`` (list of :class:`Equilibrium`).

    ``start``: the out-of-line start ``q`` (default: the straight chain tilted along the first symmetric mode,
    ``theta_l = perturbation sin(2 pi l / n)``, dipoles along ``x``); its shortening sets the first step.
    ``callback(equilibrium)`` sees every step. ``model`` replaces the dipolar chain (e.g. :class:`SpringChainModel`).
    """
    model = ChainModel(n, pair_range) if model is None else model
    solver = QuasiStaticSolver(model)
    bonds = np.arange(1, n)
    if start is None:
        start = np.concatenate([perturbation * np.sin(2.0 * math.pi * bonds / n), np.zeros(n - 2)])
    start = np.asarray(start, float)
    first = (2.0 * (n - 1) - 2.0 * np.cos(start[: n - 1]).sum()) / (2.0 * n)
    levels = [first] + [c for c in path_compressions(compressions, perturbation, step) if c > first * (1 + 1e-9)]
    path, previous, lam, active = [], [], None, ()
    q_guess = start
    for c in levels:
        if len(previous) == 2:
            (c0, q0), (c1, q1) = previous
            q_guess = q1 + (q1 - q0) * (c - c1) / (c1 - c0)
        equilibrium, lam, active = solver.solve(c, q_guess, lam, active)
        path.append(equilibrium)
        if callback is not None:
            callback(equilibrium)
        # After a jump the last two states lie on different branches: restart the extrapolation.
        previous = [(c, equilibrium.q)] if equilibrium.method == "jump" else (previous + [(c, equilibrium.q)])[-2:]
        q_guess = equilibrium.q
    return path


def euler_load(n: int, pair_range: int | None = None):
    """Buckling load of the straight clamped chain (E0/a) and its mode: exact linear stability.

    Hessian of the straight chain (hyper-dual, :func:`column_derivatives`), the clamped end dipole removed, the
    free dipoles eliminated (Schur complement), restricted to ``sum theta_l = 0`` (the clamp's transverse
    position). The end shortening is ``sum 2 (1 - cos theta_l) ~ sum theta_l^2``, so ``P_c`` is half the lowest
    eigenvalue. Returns ``(P_c, theta_mode)``.
    """
    nb = n - 1
    hess = column_derivatives(n, np.zeros(2 * nb), max_separation=pair_range).magnetic_hessian[:-1, :-1]
    h_tt, h_tp, h_pp = hess[:nb, :nb], hess[:nb, nb:], hess[nb:, nb:]
    stiffness = h_tt - h_tp @ np.linalg.solve(h_pp, h_tp.T) if n > 2 else h_tt
    z = _null_space(np.ones((1, nb)))
    values, vectors = np.linalg.eigh(z.T @ (0.5 * (stiffness + stiffness.T)) @ z)
    return 0.5 * float(values[0]), z @ vectors[:, 0]


def locate_fold(n: int, q, compression: float, upper: float, active=(), pair_range: int | None = None,
                tolerance: float = 1e-6) -> tuple:
    """Where the branch through the equilibrium ``q`` at ``compression`` ends below ``upper`` (dL / 2aN).

    Bisection on the compression: a compression is on the branch when Newton, continued from the last state on it,
    converges with the same contacts, no new overlap and a positive lowest eigenvalue. Returns ``(last on the
    branch, first beyond, q there, lowest eigenvalue there, smallest non-neighbour gap there (a))``.
    """
    model = ChainModel(n, pair_range)
    solver = QuasiStaticSolver(model)
    active = np.array(sorted(active), dtype=int)
    low, high, q_low = float(compression), float(upper), np.asarray(q, float)
    lam_low = solver.multipliers(q_low, 2.0 * (n - 1) - 2.0 * n * low, active)
    while high - low > tolerance:
        mid = 0.5 * (low + high)
        found = solver.newton(q_low, lam_low, 2.0 * (n - 1) - 2.0 * n * mid, active)
        ok = (found is not None and solver.lowest_eigenvalue(found[0], found[1], active) > 0
              and not len(np.setdiff1d(np.flatnonzero(model.gaps(found[0]) < -CONTACT_TOLERANCE), active))
              and np.all(found[1][2:] >= 0))
        if ok:
            low, q_low, lam_low = mid, found[0], found[1]
        else:
            high = mid
    others = np.setdiff1d(np.arange(len(model.contact_pairs)), active)
    return low, high, q_low, solver.lowest_eigenvalue(q_low, lam_low, active), float(model.gaps(q_low, others).min())
