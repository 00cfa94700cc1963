r"""A pinched ring of touching magnetic spheres on a smooth table (paper section 4a, figures 2b and 6).

``N`` spheres of radius ``a`` sit on a regular polygon of circumradius ``R = a csc(pi/N)`` (``~ N a / pi``), each
touching its two neighbours, dipoles head to tail along the ring. The ring is pinched into its prolate-oblate
(n = 2) shape and released; it oscillates at

.. math:: \Omega \equiv \frac{\sqrt{\mu_0\rho}\,a\,\omega}{B}
          = \pi^2\sqrt{\tfrac35\left(\zeta(3)+\tfrac16\right)}\,N^{-2} \approx 8.944\,N^{-2}

according to the paper (eq. 4.3: Hoppe's elastic ring with the bending stiffness ``K_eff``). The discrete
model's linear normal modes (:mod:`omm_magnets.theory.ring_modes`) are the exact small-amplitude prediction
for the model that the engine integrates.

The scene needs only in-plane motion: no gravity, no table (a smooth table exerts no in-plane force), Hertz
contacts between spheres, optional global viscous damping.

Pinch amplitude ``eps``: the radius of sphere ``i`` is ``R (1 + eps cos 2(theta_i - beta))`` to first order,
``beta`` the pinch axis (x). Two shapes are offered:

* ``"mode"``: the n = 2 bending normal mode of the discrete ring (centres *and* dipole tilts), so that at small
  ``eps`` almost only that mode is excited;
* ``"inextensible"``: ``u_r = eps R cos 2 theta``, ``u_theta = -(eps R / 2) sin 2 theta`` (the inextensible
  n = 2 deformation of a continuous ring), dipoles along the local tangent. Needs nothing but geometry.

Either shape is then projected onto the exact constraint manifold ``|r_{i+1} - r_i| = 2a`` (Gauss-Newton,
minimum-norm steps), so every contact touches exactly at the start.

Contact softness: the dipoles pull the ring together, so a Hertz contact ``F = k delta^{3/2}`` is loaded by
``lambda`` (the contact force, natural units ``B^2 a^2 / mu0``) and overlaps by ``delta0 = (lambda / k)^{2/3}``.
That shortens the ring and raises the frequency by about ``2.5 delta0 / 2a``. With ``contact_offset="auto"`` the
contact law is shifted outwards by ``delta0`` (``d0 = 2a + delta0``), so that the loaded spacing is exactly 2a.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy.optimize import brentq

from omm_magnets import stability
from omm_magnets.assembly import SphereAssembly
from omm_magnets.dipolar import dipole_energy
from omm_magnets.errors import InputError, require
from omm_magnets.systems.scene import Scene
from omm_magnets.terms import Dipoles, Drag, HertzContact, PlanarMotion
from omm_magnets.theory.ring_modes import ring_normal_modes
from omm_magnets.validation import integer_at_least, non_negative, one_of, positive
from omm_magnets.units import DEFAULT_DENSITY, DEFAULT_REMANENCE, hertz_stiffness, natural_contact_stiffness
from omm_magnets.systems.geometry import ring_of_spheres
from omm_magnets.theory.constants import OMEGA_N2_CONTINUUM

#: SI defaults: 6 mm spheres of N42 (the paper's figure 6 uses several sizes), documented NdFeB density.
DEFAULT_RADIUS = 3e-3
DEFAULT_AMPLITUDE = 0.05
SHAPES = ("mode", "inextensible")
#: Smallest ring with an n = 2 bending mode (a triangle of touching spheres is rigid).
MIN_SPHERES = 4


def ring_contact_force(n: int) -> float:
    r"""Compressive force in each contact of the regular ring at spacing ``2a``, natural units ``B^2 a^2/mu0``.

    The dipole energy of a regular ring of spacing ``s`` scales as ``s^{-3}``, so ``dU/ds = -3U/s`` and the
    ``N`` contacts carry ``lambda = -3 U(2a) / (2N)`` (``U < 0``, in ``E0``).
    """
    positions, directions = ring_of_spheres(n)
    return -3.0 * dipole_energy(positions, directions) / (2.0 * n)


def project_to_contacts(positions, spacing: float = 2.0, tol: float = 1e-13, max_iter: int = 50):
    """Move closed-ring centres (n, 2) the least so that every bond ``|r_{i+1} - r_i|`` equals ``spacing``.

    Gauss-Newton with minimum-norm steps ``dx = -J^+ g`` on the bond constraints ``g_i``.
    """
    x = np.array(positions, dtype=float)
    n = len(x)
    idx = np.arange(n)
    for _ in range(max_iter):
        d = np.roll(x, -1, axis=0) - x
        s = np.linalg.norm(d, axis=1)
        g = s - spacing
        if np.max(np.abs(g)) < tol:
            return x
        e = d / s[:, None]
        jac = np.zeros((n, n, 2))
        jac[idx, idx] = -e
        jac[idx, (idx + 1) % n] += e
        step, *_ = np.linalg.lstsq(jac.reshape(n, 2 * n), -g, rcond=None)
        x += step.reshape(n, 2)
    raise InputError(f"amplitude: could not close the pinched ring with touching contacts "
                     f"(bond error {np.max(np.abs(g)):.2e}); use a smaller --amplitude")


def tangent_angles(positions):
    """Direction (rad) of the bisector tangent at each sphere of a closed ring (n, 2), counter-clockwise."""
    d = np.roll(positions, -1, axis=0) - positions
    e = d / np.linalg.norm(d, axis=1)[:, None]
    t = e + np.roll(e, 1, axis=0)
    return np.arctan2(t[:, 1], t[:, 0])


@dataclass(frozen=True)
class RingScene(Scene):
    """A ring of ``n`` touching magnetic spheres pinched into its n = 2 shape (openmmtools test-system style).

    Parameters
    ----------
    n : int
        Number of spheres (>= 4).
    radius, remanence, density : float
        The material (checked by ``Scene._validate_material``): ``a`` in m (default 3 mm), ``B`` in T
        (default 1.195 T), ``rho`` in kg/m^3 (default 7500), each > 0.
    contact_stiffness : float, optional
        Hertz constant ``k`` of ``F = k delta^1.5``, N / m^1.5 (> 0; default NdFeB, :func:`hertz_stiffness`).
    contact_offset : {"auto", "none"} or float
        ``"auto"``: shift the contact law by the static overlap ``delta0`` so the loaded spacing is 2a;
        ``"none"``: plain Hertz contact at ``2a``; a float: the shift in m (>= 0). Stored as the float.
    amplitude : float
        Pinch amplitude ``eps`` (relative n = 2 radial amplitude, 0 < eps <= 0.5; default 0.05).
    damping : float
        Global viscous damping rate, 1/s (>= 0; default 0: undamped).
    shape : {"mode", "inextensible"}
        Initial pinched shape (see the module docstring).
    """

    n: int
    radius: float = DEFAULT_RADIUS
    remanence: float = DEFAULT_REMANENCE
    density: float = DEFAULT_DENSITY
    contact_stiffness: float | None = None
    contact_offset: object = "auto"
    amplitude: float = DEFAULT_AMPLITUDE
    damping: float = 0.0
    shape: str = "mode"
    name: ClassVar[str] = "ring"

    def __post_init__(self):
        integer_at_least("n", self.n, MIN_SPHERES)
        self._validate_material()
        stiffness = hertz_stiffness(self.radius) if self.contact_stiffness is None else self.contact_stiffness
        object.__setattr__(self, "n", int(self.n))
        object.__setattr__(self, "contact_stiffness", positive("contact_stiffness", stiffness, "N/m^1.5"))
        require(isinstance(self.amplitude, (int, float)) and math.isfinite(self.amplitude)
                and 0 < self.amplitude <= 0.5, "amplitude", "a relative pinch amplitude in (0, 0.5]", self.amplitude)
        object.__setattr__(self, "amplitude", float(self.amplitude))
        object.__setattr__(self, "damping", non_negative("damping", self.damping, "1/s"))
        one_of("shape", self.shape, SHAPES)
        object.__setattr__(self, "contact_offset", self._offset(self.contact_offset))

    # ---- contact --------------------------------------------------------------------------------------------
    @property
    def contact_stiffness_natural(self) -> float:
        """Hertz constant in natural units ``k mu0 / (B^2 sqrt(a))`` (force ``B^2 a^2/mu0``, length ``a``)."""
        return natural_contact_stiffness(self.contact_stiffness, self.radius, self.remanence)

    @property
    def static_overlap(self) -> float:
        """Overlap ``delta0 = (lambda / k)^{2/3}`` of a loaded plain Hertz contact of the regular ring, m."""
        return (ring_contact_force(self.n) / self.contact_stiffness_natural) ** (2.0 / 3.0) * self.radius

    @property
    def contact_time(self) -> float:
        r"""``sqrt(m / k_lin)`` of the loaded contact, s, with ``k_lin = 1.5 k delta0^{1/2}`` its linearised stiffness.

        The explicit integrator is stable for time steps below about this (the fastest stretch mode of the
        ring has ``omega = 2 sqrt(k_lin / m)``); :meth:`suggested_dt` takes a fraction of it.
        """
        return stability.contact_time(self.units.mass, self.contact_stiffness, self.static_overlap)

    def suggested_dt(self, fraction: float = stability.CONTACT_FRACTION) -> float:
        """A time step, s: the contact rule :func:`omm_magnets.stability.contact_time_step` at the ring's static
        overlap, ``fraction`` (0.25) of :attr:`contact_time` (it keeps the stretch modes well resolved)."""
        return stability.contact_time_step(self.units.mass, self.contact_stiffness, self.static_overlap, fraction)

    @property
    def loaded_spacing(self) -> float:
        """Centre spacing (units of ``a``) at which the contacts of the regular ring balance the dipoles' pull.

        Solves ``k (2 + o - s)^{3/2} = lambda (2/s)^4``: the ring's dipole energy scales as ``s^{-3}``, so the
        contact load at spacing ``s`` is that at 2a (:func:`ring_contact_force`) times ``(2/s)^4``; ``o`` is the
        contact offset in ``a``. Exactly 2 for ``contact_offset="auto"``, ``2 - delta`` for the plain contact.
        The stable root is the one nearest to touching.
        """
        offset, k = self.contact_offset / self.radius, self.contact_stiffness_natural
        load = ring_contact_force(self.n)

        def balance(s):
            return k * max(2.0 + offset - s, 0.0) ** 1.5 - load * (2.0 / s) ** 4
        overlaps = np.geomspace(1e-15, 1.0, 400)
        positive = np.flatnonzero([balance(2.0 + offset - d) > 0 for d in overlaps])
        require(positive.size > 0, "contact_stiffness", "large enough that the ring compresses by less than 1 a",
                self.contact_stiffness)
        first = positive[0]
        low = 2.0 + offset - overlaps[first]
        high = 2.0 + offset - (overlaps[first - 1] if first else 0.0)
        return brentq(balance, low, high, xtol=1e-15, rtol=1e-15)

    def _offset(self, value) -> float:
        if isinstance(value, str):
            require(value in ("auto", "none"), "contact_offset", "'auto', 'none' or a length >= 0 (m)", value)
            return self.static_overlap if value == "auto" else 0.0
        require(isinstance(value, (int, float)) and math.isfinite(value) and value >= 0, "contact_offset",
                "'auto', 'none' or a length >= 0 (m)", value)
        return float(value)

    # ---- geometry ---------------------------------------------------------------------------------------------
    @property
    def ring_radius(self) -> float:
        """Circumradius of the regular ring, ``a csc(pi/N)``, m."""
        return self.radius / math.sin(math.pi / self.n)

    def _mode_shape(self, centres, theta):
        """Displacements (n, 2) and dipole rotations (n,) of the n = 2 bending mode, radial amplitude 1 a, along x.

        The n = 2 bending mode is a degenerate pair and the eigensolver returns any basis of it. A discrete ring is
        only N-fold symmetric, so a member at an arbitrary angle is not a rigid rotation of the member along x (they
        differ at O(eps^2) once projected onto touching contacts). The member along x is therefore built from the
        pair itself: the combination whose radial cos(2 theta) coefficient c2 is real (no sin(2 theta) part).
        """
        pair = [m for m in ring_normal_modes(self.n).modes if m.n == 2 and m.kind == "bending"][:2]

        def c2(mode):
            u = mode.displacement
            radial = u[:, 0] * np.cos(theta) + u[:, 1] * np.sin(theta)
            return 2.0 / self.n * np.sum(radial * np.exp(-2j * theta))

        z = [c2(m) for m in pair]
        if len(pair) == 1:
            # N = 4: n = 2 is the Nyquist wavenumber N/2, where sin(2 theta_k) = sin(k pi) vanishes at every sphere;
            # the mode is single (not a degenerate pair) and already along x (c2 real)
            weights = np.array([1.0])
        else:
            weights = np.array([z[1].imag, -z[0].imag])       # Im(w0 z0 + w1 z1) = 0
            weights /= np.linalg.norm(weights)
        u = sum(w * m.displacement for w, m in zip(weights, pair))
        rot = sum(w * m.rotation for w, m in zip(weights, pair))
        amplitude = sum(w * zi for w, zi in zip(weights, z)).real
        return u / amplitude, rot / amplitude, 0.0

    def natural_configuration(self):
        """Pinched ring in natural units: centres (n, 3) in ``a``, unit dipoles (n, 3); pinch axis along x.

        Neighbours sit at :attr:`loaded_spacing`, so the ring starts in contact equilibrium (exactly 2 apart with
        the default contact offset, pre-compressed with a plain contact).
        """
        spacing = self.loaded_spacing
        centres, _ = ring_of_spheres(self.n, spacing=spacing)
        theta = 2.0 * np.pi * np.arange(self.n) / self.n
        big_r = 0.5 * spacing / math.sin(math.pi / self.n)
        eps_r = self.amplitude * big_r
        if self.shape == "mode":
            u, rot, beta = self._mode_shape(centres, theta)
            xy = centres[:, :2] + eps_r * u
            phi = theta + 0.5 * np.pi + eps_r * rot
            # rigid rotation by -beta brings the pinch axis onto x
            c, s = math.cos(-beta), math.sin(-beta)
            xy = xy @ np.array([[c, s], [-s, c]])
            phi = phi - beta
        else:
            radial = eps_r * np.cos(2 * theta)
            tangential = -0.5 * eps_r * np.sin(2 * theta)
            xy = centres[:, :2] + radial[:, None] * np.stack([np.cos(theta), np.sin(theta)], 1) \
                + tangential[:, None] * np.stack([-np.sin(theta), np.cos(theta)], 1)
            phi = None
        xy = project_to_contacts(xy, spacing=spacing)
        xy -= xy.mean(axis=0)
        if phi is None:
            phi = tangent_angles(xy)
        positions = np.column_stack([xy, np.zeros(self.n)])
        directions = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(self.n)])
        return positions, directions

    def assembly(self):
        """The pinched ring at rest as a :class:`~omm_magnets.assembly.SphereAssembly` (SI)."""
        positions, directions = self.natural_configuration()
        compression = max(0.0, 2.0 - self.loaded_spacing) * self.radius
        return SphereAssembly.from_natural(positions, directions, self.radius, self.remanence, self.density,
                                           allowed_overlap=1.001 * compression)

    def terms(self) -> list:
        """Dipoles, Hertz contacts (shifted by the offset), in-plane motion; drag when ``damping`` > 0."""
        terms = [Dipoles(), HertzContact(self.contact_stiffness, self.contact_offset), PlanarMotion()]
        return terms + ([Drag(self.damping)] if self.damping else [])

    def theory(self) -> dict:
        """Predictions: the paper's formula and the normal modes (rigid and this scene's Hertz contact)."""
        modes = self.Omega_N2_modes()
        try:
            modes_hertz = self.Omega_N2_modes(contact="hertz")
        except InputError:   # ring_modes finds no compressed equilibrium for very soft contacts (k < ~1e-4 NdFeB)
            modes_hertz = None
        softening = 2.5 * (self.static_overlap - self.contact_offset) / (2 * self.radius)
        return {
            "Omega_N2_continuum": self.Omega_N2_continuum,
            "Omega_N2_modes": modes,
            "Omega_N2_modes_hertz_no_offset": modes_hertz,
            "omega_continuum_rad_s": self.omega_continuum(),
            "omega_modes_rad_s": self.omega_modes(),
            "frequency_unit_rad_s": self.frequency_unit,
            "static_overlap_over_2a": self.static_overlap / (2 * self.radius),
            "contact_softening_estimate": max(softening, 0.0),
            "modes_method": "linear normal modes of the discrete ring: rigid contacts as constraints, free dipoles, "
                            "rotational inertia (omm_magnets.theory.ring_modes)",
        }

    # ---- predictions ----------------------------------------------------------------------------------------
    Omega_N2_continuum = OMEGA_N2_CONTINUUM

    @property
    def frequency_unit(self) -> float:
        """``B / (sqrt(mu0 rho) a)``, rad/s: ``omega = Omega`` times this."""
        return 1.0 / self.units.time

    def omega_continuum(self) -> float:
        """The paper's eq. 4.3, ``omega = 8.944 B / (sqrt(mu0 rho) a N^2)``, rad/s."""
        return OMEGA_N2_CONTINUUM / self.n**2 * self.frequency_unit

    def Omega_N2_modes(self, contact: str = "constraint") -> float:  # noqa: N802 - the paper's symbol
        """``Omega N^2`` of the n = 2 normal mode of the discrete ring (rigid contacts, or this scene's Hertz)."""
        if contact == "constraint":
            return ring_normal_modes(self.n).Omega_N2
        return ring_normal_modes(self.n, contact="hertz", contact_stiffness=self.contact_stiffness_natural).Omega_N2

    def omega_modes(self) -> float:
        """Normal-mode angular frequency (rigid contacts), rad/s."""
        return self.Omega_N2_modes() / self.n**2 * self.frequency_unit

    def predicted_period(self) -> float:
        """Best available prediction of the oscillation period, s (normal modes, else the paper's formula)."""
        try:
            omega = self.omega_modes()
        except ImportError:
            omega = self.omega_continuum()
        return 2.0 * math.pi / omega
