r"""The standard DEM contact between spheres and with the table: Hertz normal force, viscous normal damping set by the
coefficient of restitution, Mindlin tangential spring with per-contact history and a Coulomb cap.

It is LAMMPS's ``pair granular hertz/material E e nu damping coeff_restitution tangential mindlin NULL 1.0 mu`` for
every pair of touching spheres and ``fix wall/gran granular hertz/material E e nu damping coeff_restitution
tangential mindlin NULL 1.0 mu zplane 0.0 NULL`` for the table, term by term (LAMMPS 22Jul2025,
src/GRANULAR/granular_model.cpp and gran_sub_mod_{normal,damping,tangential}.cpp). For a contact of spheres ``i``
and ``j`` of radius ``a`` (the table: the plane ``z = 0``, ``j`` absent):

.. math::

    \delta = 2a - r\ (a - z),\quad n = (x_i - x_j)/r\ (\hat z),\quad R^* = a/2\ (a),\quad m^* = m/2\ (m),\quad
    a_c = \sqrt{R^*\delta}

* elastic normal force :math:`F_{ne} = \tfrac43 E^* a_c \delta`, :math:`E^* = E / (2 (1 - \nu^2))` for a pair and
  for the table (LAMMPS's ``mix_stiffnessE`` and ``mix_stiffnessE_wall``); it is the conservative Hertz law
  ``k delta^{3/2}``, ``k = (4/3) E* sqrt(R*)`` (:func:`omm_magnets.units.hertz_stiffness`, the table ``sqrt(2) k``),
  carried by the terms :class:`~omm_magnets.terms.HertzContact` and :class:`~omm_magnets.terms.Table` so that its
  energy is reported;
* normal damping :math:`F_{nd} = -\eta\, v_n`, :math:`v_n = (v_i - v_j)\cdot n`,
  :math:`\eta = d\sqrt{m^* F_{ne}/\delta}`, :math:`d = -\sqrt5 \ln e / \sqrt{\pi^2 + \ln^2 e}` (``coeff_restitution``
  for a Hertz law: exactly the restitution ``e``, whatever the speed, :func:`damping_from_restitution`);
* tangential spring (``mindlin NULL``): :math:`k_t = 8 G^* a_c`, :math:`G^* = E/(4(2 - \nu)(1 + \nu))` for a pair
  and the table; relative tangential velocity of the contact point
  :math:`v_{tr} = v_t - (a\omega_i + a\omega_j)\times n` (the table: :math:`a\omega_i\times n`); the history
  :math:`\xi` (zero when the contact closes, deleted when it opens) is rotated onto the tangent plane keeping its
  length, then :math:`\xi \mathrel{+}= h\,v_{tr}`; :math:`F_s = -k_t\xi - x_t\eta\,v_{tr}` (``x_t = 1.0``);
* Coulomb cap :math:`F_{sc} = \mu |F_{ne} + F_{nd}|`: if :math:`|F_s| > F_{sc}`, :math:`F_s` is scaled to
  :math:`F_{sc}` and the spring is rescaled to match, :math:`\xi = -(F_s + x_t\eta v_{tr})/k_t`;
* force :math:`F_{nd} n + F_s` on ``i``, its opposite on ``j``; torques :math:`-(n\times F_s)(a - \delta/2)` on both
  spheres (:math:`-(n\times F_s)\,a` at the table).

A clamped sphere is an infinite mass: a pair with one has ``m*`` the other sphere's mass (LAMMPS's ``meff`` of an atom
in ``fix freeze``), so the restitution against it is ``e`` too (before: ``m/2`` always, which gave 0.616 for an
``e = 0.5`` asked, tests/test_truth_contacts.py).

Spheres of different radii and masses (a polydisperse :class:`~omm_magnets.assembly.SphereAssembly`): the same law
with LAMMPS's pair geometry, :math:`\delta = a_i + a_j - r`, :math:`R^* = a_i a_j/(a_i + a_j)`,
:math:`m^* = m_i m_j/(m_i + m_j)`, :math:`v_{tr} = v_t - (a_i\omega_i + a_j\omega_j)\times n`, torque arms
:math:`a_i - \delta/2` and :math:`a_j - \delta/2`; at the table :math:`R^* = a_i`, :math:`m^* = m_i` (checked
against LAMMPS ``pair granular`` on a pair of unequal spheres, tests/test_spheres_granular.py).

Integration: as LAMMPS's ``fix nve/sphere`` (velocity Verlet), the contact forces are evaluated with the
conservative forces at the end-of-step positions and the half-step velocities, the history advanced there by
``h v_tr`` once a step, and applied in both half kicks (``GranularContactTerm::verlet()``). What still differs is
the dipole update: the native step turns ``m`` about ``omega`` by the angle ``|omega| h`` exactly, LAMMPS's
``update dipole`` by a first-order step renormalised (measured: on a perturbed N = 6 seed the two trajectories
differ by 1.4e-2 of the dt/2 truncation error after 100 steps, tests/test_lammps_cylinder.py). Neither code limits
the damped normal force to compression (LAMMPS without ``limit_damping``).

The kernel (``GranularContactTerm`` in ``native/magnet_integrator.cpp``) finds the touching pairs in a Verlet list with
a skin (``native/neighbour_list.h``, rebuilt when a sphere has moved 5 % of 2a) and keeps the histories in a contact list sorted by pair, carried from step to step and into checkpoints; it keeps
an energy ledger per mechanism (sphere and table normal damping, sphere and table tangential) from each kick's
exact kinetic-energy change, and reports the springs' energy ``(1/2) k_t |xi|^2`` as ``tangential_spring``.

This law has no form as custom OpenMM forces (a ``CustomCompoundBondForce`` cannot keep per-contact history), so it
runs only on the native integrator (Reference and CPU platforms); elsewhere :class:`GranularContact` refuses the
scene with one line saying why.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from . import units
from .errors import InputError, require
from .terms import ForceTerm
from .units import NDFEB_POISSON_RATIO
from .validation import non_negative, positive, unit_interval

#: LAMMPS's tangential damping ratio ``x_t`` ("1.0" in ``tangential mindlin NULL 1.0 mu``).
DEFAULT_TANGENTIAL_DAMPING = 1.0


def damping_from_restitution(restitution: float) -> float:
    """``d = -sqrt(5) ln e / sqrt(pi^2 + ln^2 e)`` (LAMMPS ``damping coeff_restitution`` for a Hertz law).

    With ``eta = d sqrt(m* F_ne / delta) = d sqrt(m* k) delta^{1/4}`` this is the Tsuji damping whose restitution is
    ``e`` at every speed (it agrees with :func:`omm_magnets.restitution.damping_for_restitution` to 1e-9,
    tests/test_granular.py). ``restitution`` in (0, 1]; 1 gives 0.
    """
    unit_interval("restitution", restitution, open_high=False)
    if restitution >= 1:
        return 0.0
    log = math.log(restitution)
    return -math.sqrt(5.0) * log / math.sqrt(math.pi**2 + log**2)


def effective_modulus(youngs_modulus: float, poisson_ratio: float = NDFEB_POISSON_RATIO) -> float:
    """``E* = E / (2 (1 - nu^2))`` of two equal spheres, and of a sphere on a table of its material, Pa."""
    return youngs_modulus / (2.0 * (1.0 - poisson_ratio**2))


def effective_shear_modulus(youngs_modulus: float, poisson_ratio: float = NDFEB_POISSON_RATIO) -> float:
    """``G* = E / (4 (2 - nu)(1 + nu))`` (LAMMPS ``mix_stiffnessG`` of equal materials, and ``_wall``), Pa."""
    return youngs_modulus / (4.0 * (2.0 - poisson_ratio) * (1.0 + poisson_ratio))


def pair_hertz_constant(radius: float, youngs_modulus: float, poisson_ratio: float = NDFEB_POISSON_RATIO) -> float:
    """``k = (4/3) E* sqrt(a/2)``, N/m^1.5: the elastic normal force ``k delta^{3/2}`` of two spheres."""
    return units.hertz_stiffness(radius, youngs_modulus, poisson_ratio)


def table_hertz_constant(radius: float, youngs_modulus: float, poisson_ratio: float = NDFEB_POISSON_RATIO) -> float:
    """``k_t = (4/3) E* sqrt(a) = sqrt(2) k``, N/m^1.5: a sphere on the table."""
    return math.sqrt(2.0) * pair_hertz_constant(radius, youngs_modulus, poisson_ratio)


_MODULUS_TO_OMM = units.OMM_LENGTH**2 / units.OMM_FORCE    # Pa -> N/mm^2


@dataclass(frozen=True)
class GranularContact(ForceTerm):
    """The DEM contact of the module docstring at every touching sphere pair and (``table``) at the table, SI.

    Its elastic normal force must be the scene's :class:`~omm_magnets.terms.HertzContact` with
    :func:`pair_hertz_constant` and no offset, and :class:`~omm_magnets.terms.Table` with
    :func:`table_hertz_constant`, of the same ``youngs_modulus`` and ``poisson_ratio``.

    Parameters
    ----------
    youngs_modulus : float
        ``E``, Pa (> 0).
    restitution : float
        Coefficient of restitution ``e`` in (0, 1] of sphere-sphere and sphere-table impacts.
    friction : float
        Coulomb ``mu`` at sphere-sphere contacts (>= 0).
    table_friction : float, optional
        Coulomb ``mu`` at the table (default ``friction``).
    poisson_ratio : float
        ``nu`` (default NdFeB's 0.24).
    tangential_damping : float
        ``x_t`` (>= 0; LAMMPS's 1.0).
    table : bool
        Whether the table at ``z = 0`` is a contact (the scene's Table term must be there too).
    walls : tuple of 7-tuples
        Planes ``(px, py, pz, nx, ny, nz, mu)`` (a point in m, the normal towards the spheres, their own Coulomb
        ``mu``) with the table's law (the scene's :class:`~omm_magnets.terms.Walls` term carries their elastic force).
    """

    youngs_modulus: float
    restitution: float = 0.5
    friction: float = 0.3
    table_friction: float | None = None
    poisson_ratio: float = NDFEB_POISSON_RATIO
    tangential_damping: float = DEFAULT_TANGENTIAL_DAMPING
    table: bool = True
    walls: tuple = ()
    name: ClassVar[str] = "granular_contact"
    kind: ClassVar[str] = "dissipative"

    def __post_init__(self):
        positive("youngs_modulus", self.youngs_modulus, "Pa")
        unit_interval("restitution", self.restitution, open_high=False)
        non_negative("friction", self.friction)
        if self.table_friction is not None:
            non_negative("table_friction", self.table_friction)
        require(isinstance(self.poisson_ratio, (int, float)) and -1.0 < self.poisson_ratio < 0.5, "poisson_ratio",
                "in (-1, 0.5)", self.poisson_ratio)
        non_negative("tangential_damping", self.tangential_damping)
        walls = []
        for wall in self.walls:
            require(len(wall) == 7, "wall", "(px, py, pz, nx, ny, nz, mu)", wall)
            normal = np.asarray(wall[3:6], dtype=float)
            require(np.all(np.isfinite(wall)) and np.linalg.norm(normal) > 0, "wall",
                    "finite numbers with a non-zero normal", wall)
            non_negative("wall friction", wall[6])
            walls.append((*(float(v) for v in wall[:3]), *(normal / np.linalg.norm(normal)).tolist(), float(wall[6])))
        object.__setattr__(self, "walls", tuple(walls))

    def forces(self, context):
        raise InputError("granular_contact: the DEM contact keeps a tangential spring per contact, which only the "
                         "native integrator holds (Reference or CPU platform, --integrator native or auto); the "
                         "custom-force path (OpenCL, CUDA, --integrator custom) cannot run it")

    def native_dissipation(self, context):
        """The kernel's ``GranularContact`` node (internal units)."""
        from .native import integrator

        e_star = effective_modulus(self.youngs_modulus, self.poisson_ratio) * _MODULUS_TO_OMM
        g_star = effective_shear_modulus(self.youngs_modulus, self.poisson_ratio) * _MODULUS_TO_OMM
        table_mu = self.friction if self.table_friction is None else self.table_friction
        return [integrator.GranularContact(
            radius=units.length_to_omm(context.radius), mass=context.mass_omm,
            normal_pair=4.0 / 3.0 * e_star, normal_table=4.0 / 3.0 * e_star,
            shear_pair=8.0 * g_star, shear_table=8.0 * g_star,
            damping=damping_from_restitution(self.restitution), tangential_damping=float(self.tangential_damping),
            friction_pair=float(self.friction), friction_table=float(table_mu), table=bool(self.table),
            radii=context.radii_omm, masses=context.masses_omm,
            walls=tuple((*units.length_to_omm(np.array(w[:3])).tolist(), *w[3:]) for w in self.walls))]


__all__ = ["GranularContact", "damping_from_restitution", "effective_modulus", "effective_shear_modulus",
           "pair_hertz_constant", "table_hertz_constant", "DEFAULT_TANGENTIAL_DAMPING"]
