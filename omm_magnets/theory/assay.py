r"""Magnets measured by their motion: the remanence ``B`` from a ring's frequency or a column's stand/buckle count.

The paper's conclusion proposes its two experiments as assays of ``B``: "the oscillation frequency of a circular
ring grows linearly with the field strength B [...] the number of beads that can be formed into a straight vertical
chain without buckling under its weight grows like B^(2/3)". Both invert exactly with the discrete model.

Ring (paper section 4a)
-----------------------
The n = 2 mode of a ring of N touching spheres has ``Omega = sqrt(mu0 rho) a omega / B``, so

.. math::  B = \frac{\sqrt{\mu_0\rho}\,a\,\omega}{\Omega_N\,(1 + s(N, \varepsilon))},
           \qquad \omega = 2\pi f,

with ``Omega_N`` the exact discrete normal mode (:func:`~omm_magnets.theory.ring_modes.ring_normal_modes`, rigid
contacts, free dipoles, rotational inertia) and ``s = c(N) eps^2 + d(N) eps^4`` the finite-amplitude shift of a
ring pinched by ``eps`` (relative n = 2 radial amplitude), measured by simulation over N and eps
(:data:`AMPLITUDE_SHIFT`, ``python -m omm_magnets.analysis.assay_study``). ``B`` is linear in ``f``, so its relative
error is the frequency's, with the shift's uncertainty and the contacts' elasticity (not in the rigid-contact
model; computed for NdFeB, +0.05 % in frequency) added in quadrature. The paper's continuum formula,
``Omega N^2 = 8.944``, gives ``B_paper = sqrt(mu0 rho) a omega N^2 / 8.944``: 8 % low at N = 12, 15 % at N = 8.

Column (paper section 3)
------------------------
A column of N spheres (N counts the clamped base sphere) stands for ``G < G_c(N)`` and buckles for
``G > G_c(N)``, ``G = mu0 rho g a / B^2`` (:func:`~omm_magnets.theory.buckling.critical_g`). A column that stands
at ``N1`` and buckles at ``N2 > N1`` therefore brackets

.. math::  \sqrt{\mu_0 \rho g a / G_c(N_1)} < B < \sqrt{\mu_0 \rho g a / G_c(N_2)} .

A base that is not an ideal clamp (its dipole held by a finite rotational stiffness ``k_b``, E0 / rad^2) lowers
every ``G_c``: the lower bound stays valid, the upper one rises (:func:`column_remanence` lists it for a few
``k_b``).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from omm_magnets.errors import require
from omm_magnets.theory.buckling import critical_g, paper_critical_g
from omm_magnets.theory.constants import OMEGA_N2_CONTINUUM
from omm_magnets.theory.ring_modes import ndfeb_contact_stiffness_natural, ring_normal_modes
from omm_magnets.units import DEFAULT_DENSITY, MU0, STANDARD_GRAVITY

#: The finite-amplitude shift of the ring's frequency, ``Omega(eps) / Omega_modes - 1 = c eps^2 + d eps^4``:
#: N -> (c, d), fitted per N to simulated rings pinched by eps = 0.02, 0.05, 0.1, 0.15, 0.2 (3 periods, contact
#: 1e-3 x NdFeB with the offset, dt = 0.4 sqrt(m/k_lin); ``r0 + c eps^2 + d eps^4`` with r0 the contact's residual,
#: rms residual <= 1.3e-5; ``python -m omm_magnets.analysis.assay_study --only amplitude``, docs/assay.md). Every N
#: to 20 is a row: the shift changes abruptly between N = 8 (-0.60) and 9 (-0.37).
AMPLITUDE_SHIFT = {6: (-0.6342, -0.844), 7: (-0.6829, 0.326), 8: (-0.5984, 0.862), 9: (-0.3658, 0.496),
                   10: (-0.3254, 0.489), 11: (-0.2970, 0.482), 12: (-0.2764, 0.428), 13: (-0.2600, 0.450),
                   14: (-0.2472, 0.433), 15: (-0.2368, 0.417), 16: (-0.2283, 0.400), 17: (-0.2216, 0.402),
                   18: (-0.2153, 0.370), 19: (-0.2117, 0.451), 20: (-0.2066, 0.420), 24: (-0.1947, 0.418),
                   30: (-0.1876, 0.634), 40: (-0.1852, 1.097), 50: (-0.1720, 0.453), 60: (-0.1681, 0.452),
                   80: (-0.1658, 0.247)}
#: Relative uncertainty of the tabulated shift from the contact it was measured with: real NdFeB contacts give a
#: shift 2.4 % smaller than the table's soft ones at N = 8 and 12, 1 % at N = 20 (eps = 0.1 and 0.2, same runs).
SHIFT_CONTACT_UNCERTAINTY = 0.025
#: The rms residual of the table's fits (absolute, relative frequency), the floor of the shift's error.
SHIFT_FIT_RESIDUAL = 1.3e-5
#: Largest pinch the shift was measured for (the table's range: beyond 0.2 the single-mode fit fails at some N,
#: e.g. N = 40 at eps = 0.3, where another mode takes up energy).
MAX_AMPLITUDE = 0.2
#: Ring sizes the assay accepts: the table starts at 6; 500 keeps the dense normal-mode problem under a few seconds.
RING_SIZES = (6, 500)
#: The column's sphere counts (the clamped base included): 2 is the smallest column, 200 keeps G_c's eigenproblem
#: fast (the paper's columns stand up to about 12).
COLUMN_SIZES = (2, 200)
#: Base stiffnesses (E0 / rad^2) at which the column assay reports what an imperfect clamp does: about 100, 10 and 1
#: times one joint of the chain (its bending stiffness per joint, K_eff / 2a = 0.12 E0 / rad^2).
BASE_STIFFNESSES = (10.0, 1.0, 0.1)


def _x(n):
    return 1.0 / np.asarray(n, dtype=float) ** 2


def shift_coefficients(n: int) -> tuple[float, float]:
    """``(c, d)`` of the shift at ``n`` spheres: linear in ``1/N^2`` between the tabulated N, extrapolated from the
    two largest N beyond them (the shift of an elastic ring tends to a constant as N -> infinity)."""
    ns = np.array(sorted(AMPLITUDE_SHIFT))
    require(len(ns) >= 2, "AMPLITUDE_SHIFT", "a table of at least two ring sizes", len(ns))
    x = _x(ns)[::-1]                                         # increasing in x
    values = np.array([AMPLITUDE_SHIFT[int(k)] for k in ns])[::-1]
    target = float(_x(n))
    out = []
    for column in range(2):
        y = values[:, column]
        if target < x[0]:                                     # beyond the largest N: extrapolate to 1/N^2 -> 0
            slope = (y[1] - y[0]) / (x[1] - x[0])
            out.append(float(y[0] + slope * (target - x[0])))
        else:
            out.append(float(np.interp(target, x, y)))
    return out[0], out[1]


def amplitude_shift(n: int, amplitude: float) -> float:
    """``Omega(eps) / Omega_modes - 1 = c eps^2 + d eps^4`` for ``n`` spheres pinched by ``amplitude`` (eps)."""
    c, d = shift_coefficients(n)
    return c * amplitude**2 + d * amplitude**4


def _shift_at(table: dict, n: int, eps: float) -> float:
    ns = sorted(table)
    x = _x(ns)[::-1]
    c, d = (np.interp(_x(n), x, np.array([table[m][j] for m in ns])[::-1]) for j in range(2))
    return float(c * eps**2 + d * eps**4)


def shift_interpolation_error(eps: float = 0.2) -> float:
    """Relative error of the shift interpolated in ``1/N^2`` between rows, by leave-one-out: each row next to a
    gap of the table (N = 20 .. 60) predicted from the others at ``eps``; the largest relative miss."""
    ns = sorted(AMPLITUDE_SHIFT)
    worst = 0.0
    for before, k, after in zip(ns, ns[1:], ns[2:]):
        if after - before > 2:                                # a row that interpolation stands in for
            kept = {m: AMPLITUDE_SHIFT[m] for m in ns if m != k}
            truth = _shift_at(AMPLITUDE_SHIFT, k, eps)
            worst = max(worst, abs(_shift_at(kept, k, eps) / truth - 1.0))
    return worst


def shift_error(n: int, amplitude: float) -> float:
    """One standard deviation of :func:`amplitude_shift` (absolute): the contact it was measured with, the fits'
    residual and, between rows or beyond the last, the interpolation's leave-one-out miss (beyond the last row
    at least the change from that row)."""
    shift = amplitude_shift(n, amplitude)
    relative = [SHIFT_CONTACT_UNCERTAINTY]
    if n not in AMPLITUDE_SHIFT:
        relative.append(shift_interpolation_error())
        largest = max(AMPLITUDE_SHIFT)
        if n > largest:
            relative.append(abs(shift / amplitude_shift(largest, amplitude) - 1.0))
    return math.hypot(abs(shift) * max(relative[1:], default=0.0), abs(shift) * relative[0], SHIFT_FIT_RESIDUAL)


@dataclass(frozen=True)
class RingAssay:
    """``B`` from the ring's n = 2 frequency (:func:`ring_remanence`). SI: T, Hz, m, kg/m^3; relative errors.

    ``budget``: each relative (1 sigma) contribution to ``remanence_error / remanence``: ``frequency``,
    ``amplitude_shift`` (the shift's interpolation), ``contact_elasticity`` (NdFeB contacts against rigid ones).
    """

    n: int
    radius: float
    density: float
    frequency: float
    frequency_error: float
    amplitude: float | None
    Omega_N2_modes: float
    amplitude_shift: float
    remanence: float
    remanence_error: float
    remanence_continuum: float
    budget: dict = field(default_factory=dict)

    @property
    def continuum_relative_difference(self) -> float:
        """``B_paper / B - 1``: what the paper's continuum formula would make of the same frequency."""
        return self.remanence_continuum / self.remanence - 1.0

    def as_dict(self) -> dict:
        out = asdict(self)
        out["continuum_relative_difference"] = self.continuum_relative_difference
        out["Omega_N2_continuum"] = OMEGA_N2_CONTINUUM
        return out


def ring_remanence(n: int, radius: float, frequency: float, frequency_error: float = 0.0,
                   amplitude: float | None = None, density: float = DEFAULT_DENSITY) -> RingAssay:
    r"""The remanence ``B`` (T) of spheres whose ring of ``n`` oscillates at ``frequency`` in its n = 2 mode.

    Parameters
    ----------
    n : int
        Spheres in the ring, in :data:`RING_SIZES`.
    radius : float
        Sphere radius ``a``, m.
    frequency : float
        The oscillation's frequency ``f = omega / 2 pi``, Hz (one full prolate-oblate-prolate cycle).
    frequency_error : float
        One standard deviation of ``f``, Hz (>= 0).
    amplitude : float, optional
        Pinch amplitude ``eps`` (relative n = 2 radial amplitude, in [0, :data:`MAX_AMPLITUDE`]); without it the
        small-amplitude limit (no shift) is taken.
    density : float
        Sphere density ``rho``, kg/m^3.
    """
    require(n >= RING_SIZES[0] and n <= RING_SIZES[1], "n", f"an integer in [{RING_SIZES[0]}, {RING_SIZES[1]}]", n)
    omega_n2 = ring_normal_modes(int(n)).Omega_N2
    shift, shift_sigma = 0.0, 0.0
    if amplitude is not None:
        require(0.0 <= amplitude <= MAX_AMPLITUDE, "amplitude",
                f"in [0, {MAX_AMPLITUDE:g}] (the range the finite-amplitude shift was measured over)", amplitude)
        shift = amplitude_shift(n, amplitude)
        shift_sigma = shift_error(n, amplitude) if amplitude > 0 else 0.0
    scale = math.sqrt(MU0 * density) * radius * 2.0 * math.pi * frequency
    remanence = scale * n**2 / (omega_n2 * (1.0 + shift))
    # The rigid-contact model against NdFeB's Hertz contacts at this B: the contacts' elasticity raises the
    # frequency by 2.5 delta0/2a (docs/ring_dynamics.md), unknown for coated or other magnets: an error, not a fix.
    stiffness = ndfeb_contact_stiffness_natural(radius, remanence)
    hertz = ring_normal_modes(int(n), contact="hertz", contact_stiffness=stiffness).Omega_N2
    budget = {"frequency": frequency_error / frequency, "amplitude_shift": shift_sigma / (1.0 + shift),
              "contact_elasticity": abs(hertz / omega_n2 - 1.0)}
    total = math.sqrt(sum(v**2 for v in budget.values()))
    return RingAssay(int(n), radius, density, frequency, frequency_error, amplitude, omega_n2, shift, remanence,
                     remanence * total, scale * n**2 / OMEGA_N2_CONTINUUM, budget)


@dataclass(frozen=True)
class ColumnAssay:
    """The interval of ``B`` (T) from a column that stands at ``stands`` and buckles at ``buckles`` spheres.

    ``low``/``high`` are None where no count bounds that side. ``paper_low``/``paper_high``: the same from the
    paper's ``G_c = (0.4817 / N)^3``. ``imperfect_base``: ``[k_b, low, high]`` rows for bases that hold the
    bottom dipole with stiffness ``k_b`` (E0 / rad^2) instead of clamping it.
    """

    radius: float
    density: float
    gravity: float
    stands: int | None
    buckles: int | None
    g_c_stands: float | None
    g_c_buckles: float | None
    low: float | None
    high: float | None
    paper_low: float | None
    paper_high: float | None
    imperfect_base: list = field(default_factory=list)

    @property
    def central(self) -> float | None:
        """The interval's midpoint, T (None if it is one-sided)."""
        return None if self.low is None or self.high is None else 0.5 * (self.low + self.high)

    @property
    def half_width(self) -> float | None:
        return None if self.central is None else 0.5 * (self.high - self.low)

    def as_dict(self) -> dict:
        return {**asdict(self), "central": self.central, "half_width": self.half_width}


def column_remanence(radius: float, stands: int | None = None, buckles: int | None = None,
                     density: float = DEFAULT_DENSITY, gravity: float = STANDARD_GRAVITY,
                     base_stiffnesses=BASE_STIFFNESSES) -> ColumnAssay:
    r"""The interval of ``B`` (T) consistent with a clamped column standing at ``stands`` spheres and buckling at
    ``buckles`` (both counts include the clamped base sphere; at least one of them given, ``buckles > stands``).

    ``B^2 = mu0 rho g a / G``: standing (``G < G_c(stands)``) bounds ``B`` from below, buckling from above.
    ``radius`` m, ``density`` kg/m^3, ``gravity`` m/s^2.
    """
    require(stands is not None or buckles is not None, "stands/buckles", "at least one of the two counts", None)
    low_n, high_n = COLUMN_SIZES
    for name, count in (("stands", stands), ("buckles", buckles)):
        if count is not None:
            require(low_n <= count <= high_n, name, f"an integer in [{low_n}, {high_n}] (spheres, the clamped base "
                    f"included)", count)
    if stands is not None and buckles is not None:
        require(buckles > stands, "buckles", f"greater than stands ({stands}): a column that buckles at N also "
                "buckles with more spheres", buckles)
    weight = MU0 * density * gravity * radius                 # G B^2, T^2

    def bound(count, base_stiffness=math.inf):
        """B (T) at the threshold of ``count`` spheres (None without a count)."""
        return None if count is None else math.sqrt(weight / critical_g(count, base_stiffness=base_stiffness).g_c)

    def paper(count):
        return None if count is None else math.sqrt(weight / float(paper_critical_g(count)))

    rows = [[float(k), bound(stands, k), bound(buckles, k)] for k in base_stiffnesses]
    return ColumnAssay(radius, density, gravity, stands, buckles,
                       None if stands is None else critical_g(stands).g_c,
                       None if buckles is None else critical_g(buckles).g_c,
                       bound(stands), bound(buckles), paper(stands), paper(buckles), rows)


def quadrupole_per_amplitude(n: int) -> float:
    r"""``kappa = |q| / eps`` of the n = 2 mode to first order: the signed quadrupole ``q`` of the ring's
    second-moment tensor (:func:`omm_magnets.analysis.ring_frequency.quadrupole`) per unit pinch amplitude ``eps``
    (the relative n = 2 radial Fourier amplitude).

    With ``z_k = x_k + i y_k`` on the regular ring of circumradius ``R`` and displacements ``dz_k`` of the mode,
    ``Q = (S_xx - S_yy + 2 i S_xy) / (S_xx + S_yy) = (2 / N R^2) sum z_k dz_k`` and
    ``eps = (2 / N R) sum u_r,k e^{-2 i theta_k}``; both are the mode's ``m = 2`` component, so their ratio is real
    (1.5 for the continuum's inextensible shape, ``u_theta = -u_r / 2``; about 1.46 at N = 12). By the ring's
    symmetry the mode's centres move exactly as the inextensible Fourier mode of the polygon, so
    ``kappa = 1 + cos(2 pi/N) / (2 cos^2(pi/N))`` (derived and checked in ``tests/test_truth_ring_modes.py``).
    """
    require(n >= RING_SIZES[0], "n", f"an integer >= {RING_SIZES[0]}", n)
    mode = ring_normal_modes(int(n)).mode(2)
    theta = 2.0 * np.pi * np.arange(n) / n
    big_r = 1.0 / math.sin(math.pi / n)                       # touching spheres of radius 1
    z = big_r * np.exp(1j * theta)
    dz = mode.displacement[:, 0] + 1j * mode.displacement[:, 1]
    radial = mode.displacement[:, 0] * np.cos(theta) + mode.displacement[:, 1] * np.sin(theta)
    quadrupole = 2.0 / (n * big_r**2) * np.sum(z * dz)
    amplitude = 2.0 / (n * big_r) * np.sum(radial * np.exp(-2j * theta))
    return float(abs(quadrupole) / abs(amplitude))
