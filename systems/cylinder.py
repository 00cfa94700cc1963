r"""Scene ``cylinder``: a straight chain on a table winds itself onto a seeded helical cylinder (paper section 4b,
figures 2c, 7, 8).

Geometry (natural units: radius 1, touching centres 2 apart). The seed is the contacting helix of
:mod:`omm_magnets.systems.helix` with ``N`` spheres a turn (sphere ``k`` touching ``k +- 1``, ``k +- N``,
``k +- (N + 1)``), ``P`` spheres long (default ``3N``), laid on its side: its axis horizontal at height ``R + 1``,
rotated so that its *last* sphere ``P - 1`` is the lowest (centre at ``z = 1``, touching the table) and the helix
tangent there runs along ``+x``. The straight chain continues that tangent: ``M`` spheres (default 80) at
``x = 2, 4, .., 2M``, ``y = 0``, ``z = 1``, touching the last seed sphere and each other, dipoles head to tail along
``+x``, continuing the seed's tangent dipoles. The far sphere is clamped. Rolling without slip along the chain then
means rolling along ``+x``; the axis is not exactly along ``y`` but tilted by the helix pitch (the tangent has the
axial component ``sin psi``), so that the chain joins the helix as the next turn without a kink.

Every other seed sphere lies above the table (``z = 1 + R (1 - cos(phi_k - phi_last)) >= 1``), and the first chain
spheres do not touch the seed's previous turn (checked: the closest non-neighbour gap is reported by
:func:`cylinder_geometry` and must be >= 0).

Theory (paper eq. 4.5 and the exact energetics of :mod:`omm_magnets.analysis.energetics`) is in
:func:`theory`; the paper's constants are collected in :data:`PAPER`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from omm_magnets.errors import require
from omm_magnets.systems.helix import ContactHelix, contact_helix, helix_directions, helix_positions

#: The paper's numbers for the self-assembling cylinder (section 4b).
PAPER = {
    "alpha": 0.295,                 # triangular-lattice constant of eq. (4.4)
    "critical_turn_theory": 6.17,   # N_c where eq. (4.5) vanishes: "N = 7 is the minimal number"
    "minimal_turn_theory": 7,
    "minimal_turn_experiment": 9,   # "N >= 9 +- 1 is required"
    "minimal_turn_experiment_error": 1,
    "efficiency": (6.17 / 9.0) ** 2,   # E ~ 47 %: alpha -> alpha E fits the experiments' threshold
    "theory_over_experiment_speed": 2.0,   # "v_theo ~ 2 v_expo" after the alpha E correction
    "seed_turns_needed": 6,         # P/N > 6 for constant force and torque
    "straight_needed": 15,          # M > 15
}
#: The exact discrete energetics' threshold (no dissipation): the gain per sphere changes sign at N_c = 4.21
#: (docs/energetics.md; recomputed by :func:`exact_critical_turn`).
EXACT_CRITICAL_TURN = 4.21
DEFAULT_STRAIGHT = 80


def default_seed(n_per_turn: int) -> int:
    """``P = 3N`` seed spheres."""
    return 3 * int(n_per_turn)


@dataclass(frozen=True)
class CylinderGeometry:
    """Initial positions and dipoles of the seed + chain, natural units, and what defines them."""

    positions: np.ndarray      # (P + M, 3)
    directions: np.ndarray     # (P + M, 3)
    helix: ContactHelix
    n_seed: int
    n_straight: int
    axis_direction: np.ndarray  # unit vector of the helix axis (direction of increasing k along it)
    axis_point: np.ndarray      # a point on the axis: the foot of the last seed sphere's radius
    min_gap: float              # smallest centre distance - 2 over pairs not in contact by construction

    @property
    def n_spheres(self) -> int:
        return self.n_seed + self.n_straight

    @property
    def clamped(self) -> tuple:
        return (self.n_spheres - 1,)

    @property
    def chain_indices(self) -> np.ndarray:
        return np.arange(self.n_seed, self.n_spheres)


def seed_frame(helix: ContactHelix, p: int):
    """Rotation ``Q`` (world = Q helix-frame) and the last sphere's helix-frame centre: ``Q`` maps the outward
    radius at sphere ``p - 1`` to ``-z`` and the helix tangent there to ``+x``."""
    phi = (p - 1) * helix.twist
    radial = np.array([math.cos(phi), math.sin(phi), 0.0])
    tangent = np.array([-helix.radius * helix.twist * math.sin(phi), helix.radius * helix.twist * math.cos(phi),
                        helix.rise])
    tangent /= np.linalg.norm(tangent)
    body = np.column_stack([tangent, np.cross(radial, tangent), radial])      # right-handed
    world = np.column_stack([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])         # right-handed
    rotation = world @ body.T
    last = helix_positions(helix, p)[-1]
    return rotation, last


def cylinder_geometry(n_per_turn: int, n_seed: int | None = None, n_straight: int = DEFAULT_STRAIGHT,
                      gap: float = 0.0) -> CylinderGeometry:
    """The seed helix on its side and the straight chain along its last tangent (module docstring).

    Parameters
    ----------
    n_per_turn : int
        ``N`` (>= 2).
    n_seed : int, optional
        ``P`` (>= N + 2, so that the seed has a full turn of contacts); default ``3N``.
    n_straight : int
        ``M`` (>= 2).
    gap : float
        Extra spacing of the chain spheres, units of a (>= 0; 0 = touching).
    """
    n = int(n_per_turn)
    p = default_seed(n) if n_seed is None else int(n_seed)
    require(p >= n + 2, "seed", f"an integer >= N + 2 = {n + 2} (one full turn of contacts)", p)
    require(int(n_straight) >= 2, "straight", "an integer >= 2", n_straight)
    require(gap >= 0, "gap", ">= 0", gap)
    helix = contact_helix(n)
    rotation, last = seed_frame(helix, p)
    lift = np.array([0.0, 0.0, 1.0])
    seed = (helix_positions(helix, p) - last) @ rotation.T + lift
    seed_dipoles = helix_directions(helix, p) @ rotation.T
    m = int(n_straight)
    step = 2.0 + gap
    chain = np.column_stack([step * np.arange(1, m + 1), np.zeros(m), np.ones(m)])
    chain_dipoles = np.tile([1.0, 0.0, 0.0], (m, 1))
    positions = np.vstack([seed, chain])
    directions = np.vstack([seed_dipoles, chain_dipoles])
    axis = rotation @ np.array([0.0, 0.0, 1.0])
    axis_point = np.array([0.0, 0.0, 1.0 + helix.radius])
    # Pairs in contact by construction: helix neighbours k+-1, N, N+1 inside the seed and the chain's own
    # neighbours. Every other pair must be at least 2 apart.
    distance = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    index = np.arange(p + m)
    di = np.abs(index[:, None] - index[None])
    in_seed = (index[:, None] < p) & (index[None] < p)
    constructed = (di == 1) | (in_seed & ((di == n) | (di == n + 1))) | (di == 0)
    min_gap = float(np.min(distance[~constructed]) - 2.0)
    if min_gap < -1e-9:
        raise RuntimeError(f"cylinder geometry N = {n}, P = {p}: spheres overlap by {-min_gap:.3g} a")
    return CylinderGeometry(positions, directions, helix, p, m, axis, axis_point, min_gap)


# ------------------------------------------------------------------------------------------------ theory
def _energetics():
    """The exact-energetics module (being moved from ``analysis`` to ``omm_magnets.theory``)."""
    try:
        from omm_magnets.theory import energetics
    except ImportError:
        from omm_magnets.analysis import energetics
    return energetics


def paper_v2_scaled(n_per_turn, alpha: float = PAPER["alpha"], efficiency: float = 1.0):
    """Paper eq. (4.5): ``v^2 mu0 rho / B^2 = (1/144)[6 alpha E zeta(3) - pi^2 (6 zeta(3) + 1) / N^2]``.

    ``efficiency`` ``E`` multiplies alpha (the paper's dotted line in figure 8 uses ``E = (6.17/9)^2``).
    Negative where the theory predicts no rolling.
    """
    return _energetics().paper_terminal_velocity_squared(n_per_turn, alpha * efficiency)


def exact_v2_scaled(n_per_turn: int) -> float:
    """The same energy balance with the exact discrete energies: gain per sphere ``u_chain - u_helix(N)`` of the
    infinite chain and the infinite contact helix (tangent dipoles), ``v^2 mu0 rho / B^2 = 3 gain / (4 pi)``."""
    energetics = _energetics()
    gain = energetics.infinite_chain_energy_per_sphere() - energetics.infinite_helix_energy(int(n_per_turn)).value
    return float(energetics.terminal_velocity_squared(gain))


def exact_critical_turn(n_range=range(3, 8)) -> float:
    """``N_c`` of the exact energetics (tangent dipoles), interpolated linearly in ``N^-2`` (about 4.21)."""
    return _energetics().critical_turn({n: exact_v2_scaled(n) for n in n_range})


def velocity_unit(remanence: float, density: float) -> float:
    """``B / sqrt(mu0 rho)``, m/s: ``v^2 mu0 rho / B^2`` is ``(v / unit)^2``."""
    return remanence / math.sqrt(4e-7 * math.pi * density)


def theory(n_per_turn: int, remanence: float, density: float) -> dict:
    """The paper's and the exact-energetics predictions for one seed, in scaled and SI units."""
    unit = velocity_unit(remanence, density)
    paper = float(paper_v2_scaled(n_per_turn))
    corrected = float(paper_v2_scaled(n_per_turn, efficiency=PAPER["efficiency"]))
    exact = exact_v2_scaled(n_per_turn)
    speed = (lambda v2: math.sqrt(v2) * unit if v2 > 0 else 0.0)
    return {
        "v2_scaled_paper": paper,
        "v2_scaled_paper_efficiency": corrected,
        "v2_scaled_exact_energetics": exact,
        "v_inf_paper_m_s": speed(paper),
        "v_inf_paper_efficiency_m_s": speed(corrected),
        "v_inf_exact_energetics_m_s": speed(exact),
        "rolls_paper": paper > 0,
        "rolls_exact_energetics": exact > 0,
        "critical_turn_paper": PAPER["critical_turn_theory"],
        "minimal_turn_paper_theory": PAPER["minimal_turn_theory"],
        "minimal_turn_experiment": PAPER["minimal_turn_experiment"],
        "minimal_turn_experiment_error": PAPER["minimal_turn_experiment_error"],
        "critical_turn_exact_energetics": EXACT_CRITICAL_TURN,
        "efficiency_paper": PAPER["efficiency"],
        "velocity_unit_m_s": unit,
        "formula": "v^2 mu0 rho / B^2 = (1/144)[6 alpha zeta(3) - pi^2 (6 zeta(3) + 1) N^-2], alpha = 0.295 "
                   "(paper eq. 4.5); 'efficiency': alpha -> alpha (6.17/9)^2; 'exact energetics': "
                   "3 (u_chain - u_helix(N)) / (4 pi) with exact infinite sums",
    }
