r"""Exact magnetic energies of chains, rings, the triangular sheet and helical cylinders (paper sections 2 and 4b).

Natural units throughout: length ``a`` (sphere radius; touching centres are 2 apart) and energy
``E0 = mu0 M^2 a^3 = B^2 a^3 / mu0``. The dipole pair energy is

.. math::

    U_{ij} = k\left[\frac{\hat m_i\cdot\hat m_j}{r^3} - 3\frac{(\hat m_i\cdot r)(\hat m_j\cdot r)}{r^5}\right],
    \qquad k = \frac{\mu_0 |m|^2}{4\pi} = \frac{4\pi}{9}\,E_0 a^3 .

Every structure here has a symmetry (translation, rotation or screw) that makes the energy a one-dimensional sum
over the separation index, so the sums are exact, vectorised and ``O(N)``; the brute-force pair sum of
:mod:`omm_magnets.dipolar` and the OpenMM engine check them in the tests.

Contents
--------
* straight chain: finite (closed sum) and infinite (``-pi zeta(3) / 9`` per sphere);
* polygonal ring (paper eq. 2.13), its excess ``dU_N`` over the infinite chain and over the finite chain, the
  dimensionless stiffness ``ftilde(N)``, and the asymptotic series of ``dU_N`` to ``O(N^-5)``;
* the triangular sheet with dipoles along a row: ``alpha`` of ``-pi zeta(3) (2 + alpha) / 18`` by a Bessel-K
  (Poisson) sum over rows, exponentially convergent, and by a brute-force disc sum with a continuum tail;
* the helical cylinder with ``N`` spheres a turn: infinite (per sphere, with an asymptotic tail) and finite.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import mpmath
import numpy as np
from scipy.special import k0, zeta

from omm_magnets.dipolar import dipole_energy
from omm_magnets.errors import require
from omm_magnets.systems.helix import ContactHelix, contact_helix, finite_helix
from omm_magnets.systems.lattice import AREA_PER_SPHERE, ROW_SPACING, lattice_disc
from omm_magnets.units import DIPOLE_PREFACTOR_NATURAL
# K_EFF_NATURAL is not used here: it is re-exported (energetics.K_EFF_NATURAL) for the report's figure 4.
from omm_magnets.theory.constants import ZETA3, K_EFF_NATURAL, PAPER_ALPHA, INFINITE_CHAIN_ENERGY_PER_SPHERE  # noqa: F401

#: ``k = mu0 |m|^2 / 4 pi`` in units of ``E0 a^3``.
K_DIPOLE = DIPOLE_PREFACTOR_NATURAL
#: Coefficients ``A_1, A_3, A_5`` of ``dU_N = A_1/N + A_3/N^3 + A_5/N^5 + ...`` (E0). ``A_1`` is the paper's
#: ``(pi^3/18)(zeta(3) + 1/6)``; ``A_3`` and ``A_5`` follow from the Navot (zeta-regularised) Euler-Maclaurin
#: expansion of the ring sum: the summand is odd about both ends of the interval, with no ``1/y`` term, so only odd
#: powers of ``1/N`` occur and the error of the paper's leading term is ``O(N^-3)``, not ``O(N^-2)``.
RING_EXCESS_COEFFICIENTS = (
    math.pi**3 * (1.0 + 6.0 * ZETA3) / 108.0,
    -math.pi**5 * (53.0 + 156.0 * ZETA3) / 12960.0,
    math.pi**7 * (583.0 + 1230.0 * ZETA3) / 816480.0,
)


# --------------------------------------------------------------------------------------------- straight chain
def infinite_chain_energy_per_sphere() -> float:
    """``u_chain = -pi zeta(3) / 9`` E0: half the field energy of one sphere in the infinite chain."""
    return INFINITE_CHAIN_ENERGY_PER_SPHERE


def chain_energy(n: int) -> float:
    r"""Total energy of ``n`` touching spheres in a straight chain, dipoles head to tail (E0).

    Pairs ``j`` apart (``n - j`` of them) are at distance ``2j`` with dipoles along the separation:
    ``U = -(pi/9) sum_{j=1}^{n-1} (n - j) / j^3``.
    """
    require(n >= 1, "n", ">= 1", n)
    j = np.arange(1, n, dtype=float)
    return float(-math.pi / 9.0 * math.fsum((n - j) / j**3))


# --------------------------------------------------------------------------------------------------- ring
def ring_energy(n: int, dps: int | None = None):
    r"""Energy of the closed polygonal ring of ``n`` touching spheres with tangent dipoles (paper eq. 2.13), E0.

    .. math::

        \frac{U_N^{ring}}{E_0} = -\frac{\pi}{36} N \sin^3\frac{\pi}{N}
            \sum_{j=1}^{N-1}\frac{1 + \cos^2(\pi j/N)}{\sin^3(\pi j/N)} .

    Parameters
    ----------
    n : int
        Number of spheres (>= 2).
    dps : int or None
        Evaluate with mpmath at this many decimal digits (returns an ``mpf``); ``None``: float64.
    """
    require(n >= 2, "n", ">= 2", n)
    if dps is not None:
        with mpmath.workdps(dps):
            angle = mpmath.pi / n
            total = mpmath.fsum((1 + mpmath.cos(angle * j) ** 2) / mpmath.sin(angle * j) ** 3 for j in range(1, n))
            return -mpmath.pi / 36 * n * mpmath.sin(angle) ** 3 * total
    y = math.pi * np.arange(1, n) / n
    total = math.fsum((1.0 + np.cos(y) ** 2) / np.sin(y) ** 3)
    return -math.pi / 36.0 * n * math.sin(math.pi / n) ** 3 * total


def ring_excess_energy(n: int, dps: int | None = None):
    """``dU_N = U_ring - N u_chain``: the ring's energy above N spheres of the infinite chain (E0)."""
    if dps is not None:
        with mpmath.workdps(dps):
            return ring_energy(n, dps) + n * mpmath.pi * mpmath.zeta(3) / 9
    return ring_energy(n) - n * INFINITE_CHAIN_ENERGY_PER_SPHERE


def ring_excess_over_finite_chain(n: int) -> float:
    """``U_ring - U_chain(N)``: the ring's energy above the finite straight chain of the same ``N`` (E0)."""
    return ring_energy(n) - chain_energy(n)


def ring_excess_asymptotic(n, terms: int = 1):
    """``dU_N ~ sum_{i < terms} A_{2i+1} / N^{2i+1}`` (E0); ``terms = 1`` is the paper's eq. (2.14)."""
    require(1 <= terms <= len(RING_EXCESS_COEFFICIENTS), "terms", f"1 .. {len(RING_EXCESS_COEFFICIENTS)}", terms)
    n = np.asarray(n, dtype=float)
    return sum(c / n ** (2 * i + 1) for i, c in enumerate(RING_EXCESS_COEFFICIENTS[:terms]))


def ftilde(n: int, dps: int | None = None):
    r"""Dimensionless bending stiffness ``ftilde(N) = K / (B^2 a^4 / mu0)`` of the paper's section 2(d).

    The ring's excess energy is identified with that of an elastic ring of length ``L = 2 a N``,
    ``U_B = 2 pi^2 K / L``, so ``K = dU_N L / (2 pi^2)`` and, in natural units, ``ftilde = N dU_N / pi^2``.
    Tends to :data:`K_EFF_NATURAL` ``= (pi/18)(zeta(3) + 1/6) = 0.23892``.
    """
    excess = ring_excess_energy(n, dps)
    return excess * n / (mpmath.pi**2 if dps is not None else math.pi**2)


def ftilde_circumradius(n: int) -> float:
    """Variant of :func:`ftilde` with the polygon's own radius ``R = a csc(pi/N)`` in ``U_B = K L / (2 R^2)``.

    ``K = 2 R^2 dU_N / L = csc^2(pi/N) dU_N / N``; same limit, differs from :func:`ftilde` at ``O(N^-2)``.
    """
    return ring_excess_energy(n) / (n * math.sin(math.pi / n) ** 2)


def power_law_exponent(n, values):
    """Least-squares slope ``p`` of ``log|values| = c - p log n`` (so ``|values| ~ n^-p``), and its prefactor."""
    slope, intercept = np.polyfit(np.log(np.asarray(n, float)), np.log(np.abs(np.asarray(values, float))), 1)
    return -slope, math.exp(intercept)


# --------------------------------------------------------------------------------------- triangular sheet
def lattice_row_energy(row: int, max_harmonic: int | None = None) -> float:
    r"""Energy of one sphere with all spheres of lattice row ``j != 0`` (E0), by Poisson summation.

    Row ``j`` lies at height ``h = sqrt(3) |j|``, shifted by ``s = j mod 2`` along ``x``; with
    ``U(x, h) = -k d^2/dx^2 (1/r)`` and ``int e^{-iqx} / r dx = 2 K_0(|q| h)``, the period-2 sum is

    .. math::

        \sum_n U(2n + s, h) = 2k \sum_{q \ge 1} (\pi q)^2 K_0(\pi q h) \cos(\pi q s) ,

    (the ``q = 0`` term vanishes). Terms fall like ``e^{-\pi q h}``; ``max_harmonic`` defaults to the ``q`` with
    ``pi q h > 45`` (remainder below ``1e-17`` relative).
    """
    require(row != 0, "row", "a nonzero integer (row 0 is the chain itself)", row)
    h = ROW_SPACING * abs(row)
    if max_harmonic is None:
        max_harmonic = int(math.ceil(45.0 / (math.pi * h)))
    q = np.arange(1, max_harmonic + 1, dtype=float)
    sign = np.cos(math.pi * q * (row % 2))
    return float(2.0 * K_DIPOLE * math.fsum((math.pi * q) ** 2 * k0(math.pi * q * h) * sign))


def lattice_energy_per_sphere(method: str = "bessel", cutoff: float = 400.0) -> float:
    r"""Energy per sphere of the infinite triangular sheet with dipoles along a row (E0).

    ``method = "bessel"``: ``u = u_chain + sum_{j >= 1} row(j)`` with :func:`lattice_row_energy`; rows are added
    until ``pi sqrt(3) j > 45`` (the next row is below ``1e-19``), so the result is exact to rounding.

    ``method = "disc"``: brute-force sum over all sites within ``cutoff`` plus the continuum tail
    ``(1/2) rho k int_{r > r_c} (1 - 3 cos^2 phi) / r^3 d^2 r = -pi k / (2 A r_c)``, ``A = 2 sqrt(3)`` the cell
    area; the remaining error comes from the discreteness of the disc's edge and falls roughly like ``r_c^-2``.
    """
    require(method in ("bessel", "disc"), "method", "'bessel' or 'disc'", method)
    if method == "bessel":
        rows = int(math.ceil(45.0 / (math.pi * ROW_SPACING)))
        return INFINITE_CHAIN_ENERGY_PER_SPHERE + math.fsum(lattice_row_energy(j) for j in range(1, rows + 1))
    sites = lattice_disc(cutoff)
    x, r2 = sites[:, 0], np.einsum("ij,ij->i", sites, sites)
    pair = K_DIPOLE * (1.0 - 3.0 * x * x / r2) / r2**1.5
    tail = -math.pi * K_DIPOLE / (2.0 * AREA_PER_SPHERE * cutoff)
    return 0.5 * math.fsum(pair) + tail


def alpha_from_energy(energy_per_sphere):
    """Invert ``u = -pi zeta(3) (2 + alpha) / 18``: ``alpha = -18 u / (pi zeta(3)) - 2``."""
    return -18.0 * energy_per_sphere / (math.pi * ZETA3) - 2.0


def lattice_alpha(method: str = "bessel", cutoff: float = 400.0) -> float:
    """The paper's ``alpha`` (section 4b) from :func:`lattice_energy_per_sphere`."""
    return alpha_from_energy(lattice_energy_per_sphere(method, cutoff))


def lattice_alpha_mp(dps: int = 30):
    """``alpha`` at ``dps`` digits by the same Bessel-K row sum in mpmath (rows and harmonics to ``e^{-2.4 dps}``)."""
    with mpmath.workdps(dps + 5):
        k = 4 * mpmath.pi / 9
        limit = 2.4 * (dps + 5)   # pi q h > limit makes every dropped term < e^-limit
        total = mpmath.mpf(0)
        j = 1
        while mpmath.pi * mpmath.sqrt(3) * j < limit:
            h = mpmath.sqrt(3) * j
            q = 1
            while mpmath.pi * q * h < limit:
                total += 2 * k * (mpmath.pi * q) ** 2 * mpmath.besselk(0, mpmath.pi * q * h) * (-1) ** (q * j)
                q += 1
            j += 1
        u = -mpmath.pi * mpmath.zeta(3) / 9 + total
        alpha = -18 * u / (mpmath.pi * mpmath.zeta(3)) - 2
    return +alpha


# ----------------------------------------------------------------------------------------- helical cylinder
def helix_pair_energy(helix: ContactHelix, m, pitch: float | None = None):
    r"""Energy of spheres ``k`` and ``k + m`` on the helix (E0); by screw symmetry independent of ``k``.

    With dipoles ``cos(psi) e_phi + sin(psi) e_z`` (``c = cos psi``, ``s = sin psi``),
    ``d^2 = 4 R^2 sin^2(m theta/2) + m^2 h^2`` and ``p = c R sin(m theta) + s m h`` (= ``m_i . d = m_j . d``),

    .. math::

        U(m) = k\left[\frac{c^2\cos m\theta + s^2}{d^3} - \frac{3 p^2}{d^5}\right].
    """
    psi = helix.tangent_pitch if pitch is None else pitch
    c, s = math.cos(psi), math.sin(psi)
    m = np.asarray(m, dtype=float)
    angle = m * helix.twist
    d2 = 4.0 * helix.radius**2 * np.sin(0.5 * angle) ** 2 + (m * helix.rise) ** 2
    p = c * helix.radius * np.sin(angle) + s * m * helix.rise
    return K_DIPOLE * ((c * c * np.cos(angle) + s * s) / d2**1.5 - 3.0 * p * p / d2**2.5)


@dataclass(frozen=True)
class HelixSum:
    """Per-sphere energy of the infinite helix and how it was obtained (E0).

    ``value = direct + tail``; ``direct`` sums ``U(m)`` for ``m <= terms`` exactly; ``tail`` is the asymptotic
    remainder (orders ``m^-3``, ``m^-4`` and the smooth ``m^-5``); ``tail_error`` estimates what the tail leaves
    out: the smooth ``m^-5`` tail times ``(R / (h M))^2`` (the ratio of successive smooth orders) plus the
    oscillating ``m^-5`` terms, whose tail is bounded by ``k R^2 / (h^5 M^5 sin(theta/2))``.
    """

    value: float
    direct: float
    tail: float
    tail_error: float
    terms: int


def infinite_helix_energy(n_per_turn: int, pitch: float | None = None, terms: int | None = None) -> HelixSum:
    r"""Energy per sphere of the infinite contact helix with ``N`` spheres a turn, ``u = sum_{m >= 1} U(m)`` (E0).

    For ``m h >> R`` the pair energy has the expansion (``c, s`` as in :func:`helix_pair_energy`)

    .. math::

        U(m) = \frac{k}{h^3}\left[-\frac{2 s^2}{m^3} + \frac{c^2\cos m\theta}{m^3}
               - \frac{6 c s R \sin m\theta}{h m^4} + \frac{12 s^2 R^2}{h^2 m^5}\right] + \dots ,

    whose sums over ``m > M`` are Hurwitz zeta and Lerch functions. ``M`` (``terms``) defaults to
    ``max(8192, 64 R / h)``, leaving a remainder of relative order ``(R / h M)^2 ~ 2e-4`` of the last term kept.
    """
    helix = contact_helix(n_per_turn)
    psi = helix.tangent_pitch if pitch is None else float(pitch)
    c, s = math.cos(psi), math.sin(psi)
    radius, twist, rise = helix.radius, helix.twist, helix.rise
    if terms is None:
        terms = max(8192, int(64 * radius / rise))
    direct = 0.0
    for start in range(1, terms + 1, 1 << 20):            # chunks keep memory flat for large N
        m = np.arange(start, min(start + (1 << 20), terms + 1))
        direct += math.fsum(helix_pair_energy(helix, m, psi))
    first = terms + 1
    with mpmath.workdps(25):
        oscillating = mpmath.expj(first * twist) * mpmath.lerchphi(mpmath.expj(twist), 3, first)
        oscillating4 = mpmath.expj(first * twist) * mpmath.lerchphi(mpmath.expj(twist), 4, first)
        cos3, sin4 = float(oscillating.real), float(oscillating4.imag)
    smooth3 = float(zeta(3.0, first))
    smooth5 = float(zeta(5.0, first))
    fifth = K_DIPOLE / rise**3 * 12.0 * s * s * radius**2 / rise**2 * smooth5
    tail = K_DIPOLE / rise**3 * (-2.0 * s * s * smooth3 + c * c * cos3 - 6.0 * c * s * radius / rise * sin4) + fifth
    tail_error = (abs(fifth) * (radius / (rise * terms)) ** 2
                  + K_DIPOLE * radius**2 / (rise**5 * terms**5 * abs(math.sin(0.5 * twist))))
    return HelixSum(direct + tail, direct, tail, tail_error, terms)


def finite_helix_energy(n_per_turn: int, p: int, pitch: float | None = None) -> float:
    """Total energy of ``p`` spheres on the contact helix (E0): ``sum_{m=1}^{p-1} (p - m) U(m)`` (screw symmetry)."""
    require(p >= 1, "p (spheres in the helix)", ">= 1", p)
    helix = contact_helix(n_per_turn)
    m = np.arange(1, p)
    return float(math.fsum((p - m) * helix_pair_energy(helix, m, pitch)))


def finite_helix_energy_bruteforce(n_per_turn: int, p: int, pitch: float | None = None) -> float:
    """Same as :func:`finite_helix_energy` by the all-pairs sum of :func:`omm_magnets.dipolar.dipole_energy`."""
    positions, directions = finite_helix(n_per_turn, p, pitch)
    return float(dipole_energy(positions, directions))


def relaxed_helix_pitch(n_per_turn: int) -> tuple[float, float]:
    """Dipole pitch ``psi`` (rad) of the lowest-energy screw-symmetric state of the infinite helix, and its ``u``.

    ``u(psi) = X c^2 + Y s^2 + Z c s`` is a quadratic form in ``(c, s) = (cos psi, sin psi)``, so its minimum is the
    lower eigenvector of ``[[X, Z/2], [Z/2, Y]]`` with ``X = u(0)``, ``Y = u(pi/2)``, ``Z = 2 u(pi/4) - X - Y``.
    A radial dipole component is not needed: the helix's two-fold axes through each centre map the state with
    radial component ``+g`` onto the one with ``-g`` (after a global flip), so ``g = 0`` is stationary.
    """
    x = infinite_helix_energy(n_per_turn, 0.0).value
    y = infinite_helix_energy(n_per_turn, 0.5 * math.pi).value
    z = 2.0 * infinite_helix_energy(n_per_turn, 0.25 * math.pi).value - x - y
    values, vectors = np.linalg.eigh(np.array([[x, 0.5 * z], [0.5 * z, y]]))
    c, s = vectors[:, 0]
    psi = math.atan2(s, c)
    psi = (psi + 0.5 * math.pi) % math.pi - 0.5 * math.pi   # the same state as -m: report psi in [-pi/2, pi/2)
    return psi, float(values[0])


def paper_helix_energy_per_sphere(n_per_turn, alpha: float = PAPER_ALPHA):
    """The paper's eq. (4.4) per sphere: ``-(pi/18)[zeta(3)(2 + alpha) - pi^2 (zeta(3) + 1/6) / N^2]`` (E0)."""
    n = np.asarray(n_per_turn, dtype=float)
    return -math.pi / 18.0 * (ZETA3 * (2.0 + alpha) - math.pi**2 * (ZETA3 + 1.0 / 6.0) / n**2)


def terminal_velocity_squared(energy_gain_per_sphere):
    """``v_inf^2 mu0 rho / B^2 = 3 dU / (4 pi)`` for an energy gain ``dU`` (E0) per sphere rolled up.

    The rolling cylinder's kinetic energy is ``P rho (4/3) pi a^3 v^2`` (paper, below eq. 4.3), so each sphere
    added carries ``(4/3) pi rho a^3 v^2`` and ``E0 = B^2 a^3 / mu0``.
    """
    return 3.0 * np.asarray(energy_gain_per_sphere) / (4.0 * math.pi)


def paper_terminal_velocity_squared(n_per_turn, alpha: float = PAPER_ALPHA):
    """The paper's eq. (4.5): ``(1/144)[6 alpha zeta(3) - pi^2 (6 zeta(3) + 1) / N^2]``."""
    n = np.asarray(n_per_turn, dtype=float)
    return (6.0 * alpha * ZETA3 - math.pi**2 * (6.0 * ZETA3 + 1.0) / n**2) / 144.0


def critical_turn(gains: dict) -> float | None:
    """``N_c`` where the energy gain per sphere (``{N: gain}``, consecutive integers) changes sign, interpolating
    linearly in ``N^-2`` (the variable in which eq. 4.5 is linear); ``None`` if it does not change sign."""
    ns = sorted(gains)
    for a, b in zip(ns[:-1], ns[1:]):
        if gains[a] <= 0.0 < gains[b]:
            xa, xb = a**-2.0, b**-2.0
            x = xa + (xb - xa) * gains[a] / (gains[a] - gains[b])
            return x**-0.5
    return None


def paper_critical_turn(alpha: float = PAPER_ALPHA) -> float:
    """``N_c = pi sqrt((6 zeta(3) + 1) / (6 alpha zeta(3)))``, where eq. (4.5) vanishes (6.17 for alpha = 0.295)."""
    return math.pi * math.sqrt((6.0 * ZETA3 + 1.0) / (6.0 * alpha * ZETA3))
