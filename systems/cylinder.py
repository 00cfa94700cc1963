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

Theory (paper eq. 4.5 and the exact energetics of :mod:`omm_magnets.theory.energetics`) is in
:func:`theory`; the paper's constants are collected in :data:`PAPER`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from omm_magnets.assembly import SphereAssembly
from omm_magnets.errors import require
from omm_magnets.systems.scene import Scene
from omm_magnets.units import (DEFAULT_DENSITY, DIPOLE_PREFACTOR_NATURAL, MU0, NDFEB_POISSON_RATIO,
                                NDFEB_YOUNG_MODULUS, SphereUnits, hertz_stiffness)
from omm_magnets.validation import integer_at_least, non_negative, positive, unit_interval
from omm_magnets.systems.helix import ContactHelix, contact_helix, helix_directions, helix_positions
from omm_magnets.theory import energetics
from omm_magnets.theory.constants import (EXPERIMENT_CYLINDER_THRESHOLD_N, PAPER_ALPHA,
                                          PAPER_CYLINDER_THRESHOLD_N, ZETA3)

#: The paper's numbers for the self-assembling cylinder (section 4b) that are not in
#: :mod:`omm_magnets.theory.constants`: its N_c of eq. (4.5) as printed, and what its text derives from it.
PAPER = {
    "alpha": PAPER_ALPHA,
    "critical_turn_theory": 6.17,          # "we find that gamma ~ 6.17^-2"
    "minimal_turn_theory": PAPER_CYLINDER_THRESHOLD_N,
    "minimal_turn_experiment": EXPERIMENT_CYLINDER_THRESHOLD_N[0],
    "minimal_turn_experiment_error": EXPERIMENT_CYLINDER_THRESHOLD_N[1],
    "efficiency": (6.17 / EXPERIMENT_CYLINDER_THRESHOLD_N[0]) ** 2,   # "E ~ (6.17/9)^2 = 47 %": alpha -> alpha E
    "theory_over_experiment_speed": 2.0,   # "v_theo ~ 2 v_expo" even after the alpha E correction
    "seed_turns_needed": 6,                # "P/N > 6": force and torque constant
    "straight_needed": 15,                 # "M > 15"
}
#: The exact discrete energetics' threshold (no dissipation), docs/energetics.md; :func:`exact_critical_turn`
#: recomputes it (the tests check the two agree).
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
def paper_v2_scaled(n_per_turn, alpha: float = PAPER["alpha"], efficiency: float = 1.0):
    """Paper eq. (4.5): ``v^2 mu0 rho / B^2 = (1/144)[6 alpha E zeta(3) - pi^2 (6 zeta(3) + 1) / N^2]``.

    ``efficiency`` ``E`` multiplies alpha (the paper's dotted line in figure 8 uses ``E = (6.17/9)^2``).
    Negative where the theory predicts no rolling.
    """
    return energetics.paper_terminal_velocity_squared(n_per_turn, alpha * efficiency)


def exact_v2_scaled(n_per_turn: int) -> float:
    """The same energy balance with the exact discrete energies: gain per sphere ``u_chain - u_helix(N)`` of the
    infinite chain and the infinite contact helix (tangent dipoles), ``v^2 mu0 rho / B^2 = 3 gain / (4 pi)``."""
    gain = energetics.infinite_chain_energy_per_sphere() - energetics.infinite_helix_energy(int(n_per_turn)).value
    return float(energetics.terminal_velocity_squared(gain))


def exact_critical_turn(n_range=range(3, 8)) -> float:
    """``N_c`` of the exact energetics (tangent dipoles), interpolated linearly in ``N^-2`` (about 4.21)."""
    return energetics.critical_turn({n: exact_v2_scaled(n) for n in n_range})


def velocity_unit(remanence: float, density: float) -> float:
    """``B / sqrt(mu0 rho)``, m/s: ``v^2 mu0 rho / B^2`` is ``(v / unit)^2``."""
    return remanence / math.sqrt(MU0 * density)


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
        "v2_scaled_exact_inelastic_capture": 0.5 * exact,
        "v_inf_exact_inelastic_capture_m_s": speed(0.5 * exact),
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
                   "3 (u_chain - u_helix(N)) / (4 pi) with exact infinite sums; 'inelastic capture': the momentum "
                   "balance d(2 M v)/dt = F + tau/R = gamma of a cylinder picking up chain at rest, v^2 = gamma / "
                   "(2 rho_l): half the energy released goes into the capture of each sphere (docs/cylinder.md)",
    }


# ------------------------------------------------------------------------------------------------ the scene
def chain_contact_force_natural() -> float:
    """Compressive force at a contact deep in an infinite straight chain, ``E0 / a``: every pair straddling the
    contact, ``sum_d d * 6k/(2d)^4 = (3k/8) zeta(3)`` with ``k = 4 pi / 9``: about 0.629."""
    return 3.0 / 8.0 * DIPOLE_PREFACTOR_NATURAL * ZETA3


#: Default contact: NdFeB's Young's modulus times this (softened for speed; docs/cylinder.md measures the effect).
DEFAULT_SOFTENING = 1e-3
DEFAULT_FRICTION = 0.3
DEFAULT_RESTITUTION = 0.5
DEFAULT_RADIUS = 3e-3
DEFAULT_REMANENCE = 1.195
DEFAULT_GRAVITY = 9.81
#: Relaxation before release (s, in contact times): the seed and chain settle into their contacts under a drag of
#: rate 1/contact time with the clamp end held, so the run starts at rest with no stored contact energy.
RELAXATION_CONTACT_TIMES = 40.0


@dataclass(frozen=True)
class CylinderScene(Scene):
    """The seed helix and the straight chain on a table (module docstring), with the granular contact model.

    Parameters
    ----------
    n : int
        ``N``, spheres a turn of the seed (>= 3).
    seed : int, optional
        ``P``, seed spheres (>= N + 2; default 3N).
    straight : int
        ``M``, spheres of the straight chain (>= 2; default 80); the last one is clamped.
    radius, remanence, density : float
        ``a`` (m), ``B`` (T), ``rho`` (kg/m^3).
    friction : float
        Coulomb coefficient between spheres and at the table (>= 0; default 0.3).
    restitution : float
        Coefficient of restitution of sphere-sphere and sphere-table impacts, (0, 1] (default 0.5).
    youngs_modulus : float, optional
        Young's modulus of the Hertz contacts, Pa (default 1e-3 of NdFeB's 160 GPa: softened for speed).
    gravity : float
        m/s^2 (>= 0).
    dissipation : bool
        True (default): the DEM contact of :mod:`omm_magnets.granular` (Hertz, restitution damping, Mindlin
        tangential springs with per-contact history and Coulomb friction, at every touching pair and the table);
        False: the bare Hertz contacts, no friction, no damping (a conservative run).
    poisson_ratio : float
        ``nu`` of the contacts (default NdFeB's 0.24).

    The Hertz law is not shifted (contacts touch at ``r = 2a``): the start at exactly ``2a`` is relaxed to rest before
    release (:meth:`relaxation_time`, ``runs/cylinder.py``), so no contact energy is stored at the start.
    """

    n: int
    seed: int | None = None
    straight: int = DEFAULT_STRAIGHT
    radius: float = DEFAULT_RADIUS
    remanence: float = DEFAULT_REMANENCE
    density: float = DEFAULT_DENSITY
    friction: float = DEFAULT_FRICTION
    restitution: float = DEFAULT_RESTITUTION
    youngs_modulus: float | None = None
    gravity: float = DEFAULT_GRAVITY
    dissipation: bool = True
    poisson_ratio: float = NDFEB_POISSON_RATIO
    name: ClassVar[str] = "cylinder"

    def __post_init__(self):
        integer_at_least("n", self.n, 3)
        object.__setattr__(self, "n", int(self.n))
        seed = default_seed(self.n) if self.seed is None else self.seed
        integer_at_least("seed", seed, self.n + 2)
        object.__setattr__(self, "seed", int(seed))
        integer_at_least("straight", self.straight, 2)
        object.__setattr__(self, "straight", int(self.straight))
        for name, unit in (("radius", "m"), ("remanence", "T"), ("density", "kg/m^3")):
            object.__setattr__(self, name, positive(name, getattr(self, name), unit))
        object.__setattr__(self, "friction", non_negative("friction", self.friction))
        unit_interval("restitution", self.restitution, open_high=False)
        object.__setattr__(self, "restitution", float(self.restitution))
        modulus = DEFAULT_SOFTENING * NDFEB_YOUNG_MODULUS if self.youngs_modulus is None else self.youngs_modulus
        object.__setattr__(self, "youngs_modulus", positive("youngs_modulus", modulus, "Pa"))
        object.__setattr__(self, "gravity", non_negative("gravity", self.gravity, "m/s^2"))
        object.__setattr__(self, "dissipation", bool(self.dissipation))
        require(isinstance(self.poisson_ratio, (int, float)) and -1 < self.poisson_ratio < 0.5, "poisson_ratio",
                "in (-1, 0.5)", self.poisson_ratio)

    # ---- contact ------------------------------------------------------------------------------------------
    @property
    def units(self) -> SphereUnits:
        return SphereUnits(self.radius, self.remanence, self.density)

    @property
    def contact_stiffness(self) -> float:
        """Hertz constant of a sphere pair, N/m^1.5: ``(4/3) E* sqrt(a/2)`` (granular.pair_hertz_constant)."""
        return hertz_stiffness(self.radius, self.youngs_modulus, self.poisson_ratio)

    @property
    def table_stiffness(self) -> float:
        """Sphere on a flat of the same material: sqrt(2) times the pair constant."""
        return math.sqrt(2.0) * self.contact_stiffness

    @property
    def contact_offset(self) -> float:
        """0: the Hertz law is not shifted (kept as a name for the readers of the contact reach)."""
        return 0.0

    @property
    def chain_overlap(self) -> float:
        """Static overlap of a loaded contact in a long straight chain, m (Hertz: ``(F/k)^(2/3)``)."""
        force = chain_contact_force_natural() * self.units.force
        return (force / self.contact_stiffness) ** (2.0 / 3.0)

    def contact_time(self) -> float:
        """Duration of a Hertz impact at the chain's contact load scale, s: ``sqrt(m*/k_eff)`` of the loaded
        contact, ``k_eff = 1.5 k delta^(1/2)``, ``m* = m/2`` (sets the time step)."""
        k_eff = 1.5 * self.contact_stiffness * math.sqrt(self.chain_overlap)
        return math.sqrt(0.5 * self.units.mass / k_eff)

    def suggested_dt(self, fraction: float | None = None) -> float:
        """``fraction`` of :meth:`contact_time`: 0.1 with the DEM contact, 0.2 without dissipation.

        The DEM contact's tangential damping is an explicit kick with the mobility of the contact point (translation
        and rotation of both spheres, 7/m per contact) summed over the up to six contacts of a sphere in the helix:
        at N = 12, E = 1 GPa the run gains energy at 0.2 and 0.245 of the contact time (8 and 10 us: the magnetic
        energy rises, the tangential ledger goes negative) and is stable at 0.12 (5 us), docs/cylinder.md."""
        if fraction is None:
            fraction = 0.1 if self.dissipation else 0.2
        return fraction * self.contact_time()

    def relaxation_time(self) -> float:
        """Settling before release, s: :data:`RELAXATION_CONTACT_TIMES` contact times under a drag of rate
        ``1/contact_time`` (a contact's vibration is damped in a few contact times; the cylinder moves by well under
        a thousandth of a sphere in this time, its rolling time scale being ~0.1 s)."""
        return RELAXATION_CONTACT_TIMES * self.contact_time()

    def relaxation_drag(self) -> float:
        """Drag rate of the relaxation, 1/s."""
        return 1.0 / self.contact_time()

    # ---- geometry and system ------------------------------------------------------------------------------
    def geometry(self) -> CylinderGeometry:
        return cylinder_geometry(self.n, self.seed, self.straight)

    @property
    def n_spheres(self) -> int:
        return self.seed + self.straight

    def assembly(self):
        g = self.geometry()
        return SphereAssembly.from_natural(g.positions, g.directions, self.radius, self.remanence, self.density,
                                           clamped=g.clamped)

    def terms(self) -> list:
        from omm_magnets.granular import GranularContact
        from omm_magnets.terms import Clamp, Dipoles, Gravity, HertzContact, Table

        k, kt = self.contact_stiffness, self.table_stiffness
        terms = [Dipoles(), HertzContact(k), Table(kt), Clamp(self.geometry().clamped)]
        if self.gravity:
            terms.append(Gravity(self.gravity))
        if self.dissipation:
            terms.append(GranularContact(self.youngs_modulus, self.restitution, self.friction,
                                         poisson_ratio=self.poisson_ratio))
        return terms

    # ---- predictions --------------------------------------------------------------------------------------
    @property
    def velocity_unit(self) -> float:
        return velocity_unit(self.remanence, self.density)

    def stall_time(self) -> float:
        """No sphere wound for this long (s) is the first condition of a stall (the second: at rest,
        :meth:`rest_kinetic_energy`).

        The slowest rolling worth the name is taken as ``v^2 mu0 rho / B^2 = 1e-3`` (a third of the paper's value
        at N = 7, below every speed in its figure 8): ``v_min = sqrt(1e-3) B / sqrt(mu0 rho)``. From rest, a
        cylinder of P spheres (rolling inertia ``2 P m``) driven by the force ``m v^2 / 2a`` that such a speed
        implies needs ``4 a sqrt(P) / v_min`` to wind its first sphere; then three spheres take ``6a / v_min``.
        The sum: 0.23 s for P = 36 spheres of 3 mm.
        """
        return (4.0 * self.radius * math.sqrt(self.seed) + 6.0 * self.radius) / self.slowest_rolling_speed()

    def slowest_rolling_speed(self) -> float:
        """``v_min = sqrt(1e-3) B / sqrt(mu0 rho)``, m/s (:meth:`stall_time`)."""
        return math.sqrt(1e-3) * self.velocity_unit

    def rest_kinetic_energy(self) -> float:
        """The kinetic energy below which the assembly counts as at rest, J: the seed's ``P`` spheres moving at
        1 % of :meth:`slowest_rolling_speed`. A seed that is about to roll is accelerating from rest and has more;
        one held by static friction (a tangential spring that sticks does not creep) has less, and stays so: with
        dissipation a stall ends at rest."""
        return 0.5 * self.seed * self.units.mass * (0.01 * self.slowest_rolling_speed()) ** 2

    def theory(self) -> dict:
        return {**theory(self.n, self.remanence, self.density),
                "magneto_gravitational_number": self.units.magneto_gravitational_number(self.gravity)
                if self.gravity else 0.0,
                "contact_time_s": self.contact_time(),
                "chain_overlap_over_2a": self.chain_overlap / (2 * self.radius)}
