r"""A chain of magnetic spheres clamped at both ends and compressed (paper figure 1: the magneto-elastica).

``N`` touching spheres (radius ``a``) lie along ``x``. Sphere ``0`` and sphere ``N - 1`` are clamped: centre
held, dipole held along ``+x`` (along the chain). The clamps are brought together by ``dL``; the paper reports
``dL / (2 a N)`` = 0.19, 0.56, 0.68, 0.80 for ``N = 25`` and sets each shape beside the classical clamped-clamped
elastica with the same end shortening (:mod:`omm_magnets.theory.elastica`). The clamped centres are
``D = 2a(N - 1) - dL`` apart.

Which length is the elastica's
------------------------------
A chain of ``N - 1`` rigid bonds between two clamped tangents bends at ``N`` joints (the ``N - 2`` free spheres
and the two clamps), so in the continuum limit it is a rod of length ``L = 2aN`` whose ends lie one radius
beyond the clamped centres, on the clamp axis. The nearest-neighbour chain with joint stiffness ``K / 2a``
buckles exactly at ``P = (4 pi^2 K / L^2) [sin(pi/N) / (pi/N)]^2`` with ``L = 2aN`` (0.5 % low at N = 25), and its
end shortening is the rod's to the same order, so the paper's ``dL / (2aN)`` is the rod's ``dL / L`` and the
elastica is drawn from ``x = -a`` to ``x = D + a``. The chain's centre-line for the comparison is the same
length: the polyline through the centres, extended by ``a`` along the clamp axis beyond each clamped centre.

The quasi-static path: minimisation, not dynamics
-------------------------------------------------
Each compression step is an exact constrained energy minimisation in the plane (the solver is
:mod:`omm_magnets.theory.chain_statics`):

* coordinates ``q = (theta_1 .. theta_{N-1}, phi_1 .. phi_{N-2})``: bond angles from ``x`` (neighbour contacts
  are rigid, centres ``2a`` apart: NdFeB contacts overlap by ~1e-4 a under the chain's own load) and the free
  dipoles' angles; the clamps fix ``phi_0 = phi_{N-1} = 0``;
* energy: every dipole pair (no cutoff; ``pair_range`` keeps only pairs up to that many neighbours apart, a
  diagnostic of the long-range part), including the pair of clamped spheres (its force acts on the clamps);
* constraints: the clamp at ``(D, 0)`` (two equalities), and ``|r_i - r_j| >= 2a`` for every non-neighbour pair
  (inequalities), so self-contact at large compression is real;
* a Newton method on the Karush-Kuhn-Tucker system with the exact Hessian (hyper-dual numbers,
  :func:`omm_magnets.theory.buckling.column_derivatives`) and an active set of touching pairs, started from a
  linear extrapolation of the two previous steps; where Newton cannot continue (a fold of the branch, a new
  contact) a shifted-Newton descent on the constraint set goes downhill from the last state to the next
  minimum, which is the jump (snap) the real chain makes.

Why minimisation: the figure is a sequence of equilibria, and minimisation gives each one exactly (rigid contacts,
no kinetic energy, no rate dependence, no contact softening), and it gives the end force exactly as the
Lagrange multiplier of the clamp (envelope theorem: ``P = -dE*/dD``). Damped dynamics on the OpenMM engine would
need the NdFeB contact (dt ~ 1e-6 s), a compression rate slow against the chain's lowest bending mode and a
drag that removes the kinetic energy at each step, and would still carry an O(rate) force error; it would buy
nothing the figure needs. The engine's terms of the scene (:meth:`ConfinementScene.terms`) are kept so that any
state of the path can be loaded into OpenMM (the tests check the engine's energy of a minimised state).

The path starts from the straight chain tilted out of line along the first symmetric mode
(``theta_l = perturbation sin(2 pi l / N)``, which shortens it by ``dL / 2aN = perturbation^2 / 4``), minimised
at that shortening, and steps up to the largest requested compression (``step`` in ``dL / 2aN``, with a
geometric ramp below the first step); every requested compression is a step, so several compressions reuse one
path. The end force is the clamp's multiplier here; :func:`omm_magnets.analysis.confinement.end_force_by_balance`
recomputes it from the Cartesian forces on the clamped sphere (numpy dipole forces plus the contact forces that
balance every free sphere), and the tests check the two against each other and against ``dE*/dD``.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from omm_magnets.assembly import SphereAssembly
from omm_magnets.errors import require
from omm_magnets.systems.scene import Scene
from omm_magnets.terms import Clamp, Dipoles, HertzContact, PlanarMotion
from omm_magnets.theory.chain_statics import (DEFAULT_PERTURBATION, DEFAULT_STEP, chain_state, euler_load,
                                              quasi_static_path)
from omm_magnets.theory.constants import K_EFF_NATURAL
from omm_magnets.theory.elastica import EULER_CLAMPED, MAX_COMPRESSION, clamped_elastica
from omm_magnets.theory.energetics import ftilde
from omm_magnets.units import DEFAULT_DENSITY, DEFAULT_REMANENCE
from omm_magnets.validation import integer_at_least, positive

#: Figure 1 of the paper: 25 spheres of diameter 6 mm, B = 1.195 T, four end shortenings dL / (2 a N).
DEFAULT_N = 25
DEFAULT_RADIUS = 3e-3
PAPER_COMPRESSIONS = (0.19, 0.56, 0.68, 0.80)
# ------------------------------------------------------------------------------------------------ the scene
@functools.lru_cache(maxsize=16)
def _elastica_shapes(compressions: tuple, n_points: int) -> tuple:
    """The elastica at ``compressions`` (solved once per set: a run asks for it from theory, analysis and plots)."""
    return tuple(clamped_elastica(list(compressions), n_points=n_points))


@dataclass(frozen=True)
class ConfinementScene(Scene):
    """A chain of ``n`` spheres clamped at both ends and compressed by ``dL`` (paper figure 1).

    Parameters
    ----------
    n : int
        Spheres, both clamped ones included (>= 3; default 25).
    radius, remanence, density : float
        The material (checked by ``Scene._validate_material``): ``a`` in m (default 3 mm), ``B`` in T
        (default 1.195 T), ``rho`` in kg/m^3 (default 7500; enters only the engine's masses), each > 0.
    compressions : tuple of float
        End shortenings ``dL / 2aN`` (each in ``(0, min(0.9, (n - 2)/n))``: the elastica solver's range and
        clamped spheres at least touching); default the paper's four.
    perturbation : float
        Out-of-line tilt of the start along the first symmetric mode, rad (in (0, 0.2]; default 0.02).
    step : float
        Compression step of the quasi-static path, ``dL / 2aN`` (in (0, 0.05]; default 0.01).
    pair_range : int or None
        Keep only dipole pairs at most this many neighbours apart (>= 1), a diagnostic; None: all pairs.
    """

    n: int = DEFAULT_N
    radius: float = DEFAULT_RADIUS
    remanence: float = DEFAULT_REMANENCE
    density: float = DEFAULT_DENSITY
    compressions: tuple = PAPER_COMPRESSIONS
    perturbation: float = DEFAULT_PERTURBATION
    step: float = DEFAULT_STEP
    pair_range: int | None = None
    name: ClassVar[str] = "confinement"

    def __post_init__(self):
        integer_at_least("n", self.n, 3)
        object.__setattr__(self, "n", int(self.n))
        self._validate_material()
        values = tuple(float(c) for c in np.atleast_1d(self.compressions))
        require(len(values) > 0, "compression", "at least one value", self.compressions)
        high = self.max_compression
        for c in values:
            require(math.isfinite(c) and 0 < c < high, "compression",
                    f"an end shortening dL/(2aN) in (0, {high:.6g}) for n = {self.n}", c)
        object.__setattr__(self, "compressions", tuple(sorted(set(values))))
        p = positive("perturbation", self.perturbation, "rad")
        require(p <= 0.2, "perturbation", "in (0, 0.2] (rad)", p)
        object.__setattr__(self, "perturbation", p)
        s = positive("step", self.step)
        require(s <= 0.05, "step", "in (0, 0.05] (dL/2aN)", s)
        object.__setattr__(self, "step", s)
        shortening = self.perturbation**2 / 4          # the start's own end shortening dL/(2aN)
        # the message names the value that was given out of line: a --step (or compression) below the start's
        # shortening is the step's fault, not the (default) perturbation's
        require(shortening < self.step, "step", f"> perturbation^2/4 = {shortening:.3g} (the end shortening of "
                f"the perturbed start, perturbation = {self.perturbation:g} rad; or lower the perturbation)",
                self.step)
        require(shortening < min(self.compressions), "compression", f"> perturbation^2/4 = {shortening:.3g} "
                f"(the end shortening of the perturbed start, perturbation = {self.perturbation:g} rad; or lower "
                f"the perturbation)", min(self.compressions))
        if self.pair_range is not None:
            object.__setattr__(self, "pair_range", integer_at_least("pair_range", self.pair_range, 1))

    @property
    def max_compression(self) -> float:
        """Largest allowed ``dL / 2aN``: the elastica's range (0.9) and the clamped spheres' contact."""
        return min(MAX_COMPRESSION, (self.n - 2.0) / self.n)

    @property
    def length(self) -> float:
        """The elastica's length ``L = 2aN``, m."""
        return 2.0 * self.radius * self.n

    @property
    def clamped(self) -> tuple:
        return (0, self.n - 1)

    def separation(self, compression: float) -> float:
        """Clamped centres' distance ``D = 2a(N - 1) - dL``, m."""
        return 2.0 * self.radius * (self.n - 1) - compression * self.length

    def terms(self) -> list:
        """Dipoles, NdFeB Hertz contact, both end spheres clamped, in-plane motion (the engine's model)."""
        return [Dipoles(), HertzContact(), Clamp(self.clamped), PlanarMotion()]

    def state_assembly(self, q) -> SphereAssembly:
        """The :class:`SphereAssembly` (SI) of planar coordinates ``q`` (xy plane, sphere 0 at the origin)."""
        centres, phi = chain_state(self.n, q)
        positions = np.column_stack([centres, np.zeros(self.n)]) * self.radius
        directions = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(self.n)])
        return SphereAssembly(positions=positions, directions=directions, radius=self.radius,
                              remanence=self.remanence, density=self.density, clamped=self.clamped)

    def assembly(self) -> SphereAssembly:
        """The path's start: the straight chain tilted out of line by ``perturbation`` along the first mode."""
        bonds = np.arange(1, self.n)
        return self.state_assembly(np.concatenate([self.perturbation * np.sin(2 * math.pi * bonds / self.n),
                                                   np.zeros(self.n - 2)]))

    def path(self, callback=None) -> list:
        """The quasi-static path to ``max(compressions)`` (:func:`quasi_static_path`)."""
        return quasi_static_path(self.n, self.compressions, self.perturbation, self.step, self.pair_range,
                                 callback=callback)

    def euler_load(self) -> float:
        """Exact buckling load of the straight chain, N (:func:`euler_load`)."""
        return euler_load(self.n, self.pair_range)[0] * self.units.force

    def elastica(self, n_points: int = 401) -> list:
        """Classical elastica (``K = K_eff``, ``L = 2aN``) at each compression: dicts with the end force (N,
        and ``P L^2 / K``) and the shape in the chain's frame (m; from ``(-a, 0)`` to ``(D + a, 0)``)."""
        stiffness = K_EFF_NATURAL * self.units.force * self.radius**2        # B^2 a^4 / mu0, N m^2
        out = []
        for shape in _elastica_shapes(self.compressions, n_points):
            out.append({"compression": shape.compression, "force_PL2_over_K": shape.force,
                        "end_force_N": shape.force * stiffness / self.length**2,
                        "s_m": shape.s * self.length, "x_m": shape.x * self.length - self.radius,
                        "y_m": shape.y * self.length, "theta_rad": shape.theta})
        return out

    def theory(self) -> dict:
        """The elastica's end force at each compression (K = K_eff), its Euler load, and the chain's exact one."""
        stiffness = K_EFF_NATURAL * self.units.force * self.radius**2
        euler_continuum = EULER_CLAMPED * stiffness / self.length**2
        euler_discrete = self.euler_load()
        return {
            "K_eff_natural": K_EFF_NATURAL, "K_eff_N_m2": stiffness, "ftilde_N": float(ftilde(self.n)),
            "length_m": self.length,
            "elastica_euler_load_N": euler_continuum,
            "chain_euler_load_N": euler_discrete,
            "chain_euler_load_over_elastica": euler_discrete / euler_continuum,
            "stiffness_from_chain_euler_load_natural": euler_discrete / self.units.force * (2 * self.n) ** 2
            / EULER_CLAMPED,
            "elastica": [{"compression": e["compression"], "elastica_end_force_N": e["end_force_N"],
                          "elastica_force_PL2_over_K": e["force_PL2_over_K"]} for e in self.elastica()],
        }
