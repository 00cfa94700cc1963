"""Units: SI at the public surface, natural units for results, and OpenMM's internal mapping.

OpenMM's unit system (nm, ps, dalton, kJ/mol) is consistent under any relabelling of its base units, so
this package reads **nm as mm, ps as ms and dalton as g**. Derived internal units then are

==========  ===============  =========================
quantity    internal unit    SI value of one unit
==========  ===============  =========================
length      mm               1e-3 m
time        ms               1e-3 s
mass        g                1e-3 kg
velocity    mm/ms            1 m/s
energy      g mm^2/ms^2      1e-3 J (mJ)
force       mJ/mm            1 N
torque      mJ               1e-3 N m
==========  ===============  =========================

Natural units of a sphere of radius ``a``, remanence ``B = mu0 M`` and density ``rho``:
length ``a``, energy ``E0 = B^2 a^3 / mu0`` (= ``mu0 M^2 a^3``), time ``a sqrt(mu0 rho) / B``.
The magneto-gravitational number is ``G = mu0 rho g a / B^2``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from scipy import constants

#: Vacuum permeability, T m / A (CODATA; the paper's 4 pi 1e-7 differs by 5e-10 relative,
#: and every natural-unit result is independent of it).
MU0 = constants.mu_0
#: Standard gravity, m / s^2.
STANDARD_GRAVITY = constants.g
#: NdFeB density used when none is given, kg / m^3 (the paper gives none).
DEFAULT_DENSITY = 7500.0
#: Remanence of the paper's N42 spheres, T: every scene's default.
DEFAULT_REMANENCE = 1.195
#: The scenes' gravitational acceleration, m / s^2 (9.81 as the paper rounds it; :data:`STANDARD_GRAVITY` is
#: CODATA's 9.80665, used where a formula asks for standard gravity).
DEFAULT_GRAVITY = 9.81
#: Reference NdFeB elastic constants (sintered N42): Young's modulus, Pa, and Poisson ratio.
NDFEB_YOUNG_MODULUS = 160e9
NDFEB_POISSON_RATIO = 0.24

# One internal OpenMM unit expressed in SI.
OMM_LENGTH = 1e-3   # m
OMM_TIME = 1e-3     # s
OMM_MASS = 1e-3     # kg
OMM_ENERGY = OMM_MASS * OMM_LENGTH**2 / OMM_TIME**2   # J  (= 1e-3)
OMM_FORCE = OMM_ENERGY / OMM_LENGTH                    # N  (= 1)
OMM_VELOCITY = OMM_LENGTH / OMM_TIME                   # m/s (= 1)
OMM_ACCELERATION = OMM_LENGTH / OMM_TIME**2            # m/s^2 (= 1e3)


def length_to_omm(metres):
    return metres / OMM_LENGTH


def length_from_omm(value):
    return value * OMM_LENGTH


def time_to_omm(seconds):
    return seconds / OMM_TIME


def time_from_omm(value):
    return value * OMM_TIME


def mass_to_omm(kilograms):
    return kilograms / OMM_MASS


def energy_to_omm(joules):
    return joules / OMM_ENERGY


def energy_from_omm(value):
    return value * OMM_ENERGY


def velocity_from_omm(value):
    return value * OMM_VELOCITY


def acceleration_to_omm(metres_per_s2):
    return metres_per_s2 / OMM_ACCELERATION


def hertz_stiffness(radius, young_modulus=NDFEB_YOUNG_MODULUS, poisson_ratio=NDFEB_POISSON_RATIO):
    """Hertz constant ``k`` (N / m^1.5) of two equal elastic spheres, contact force ``F = k delta^1.5``.

    ``k = (4/3) E* sqrt(R*)`` with ``E* = E / (2 (1 - nu^2))`` and ``R* = a / 2``.
    For NdFeB spheres of radius 3 mm this is about 4.4e9 N/m^1.5 (1.4e5 N/mm^1.5).
    """
    e_star = young_modulus / (2.0 * (1.0 - poisson_ratio**2))
    return 4.0 / 3.0 * e_star * math.sqrt(radius / 2.0)


def hertz_stiffness_to_omm(k_si):
    """Convert a Hertz constant from N/m^1.5 to the internal N/mm^1.5."""
    return k_si * OMM_LENGTH**1.5 / OMM_FORCE


@dataclass(frozen=True)
class SphereUnits:
    """Natural units of a magnetic sphere.

    Parameters
    ----------
    radius : float
        Sphere radius ``a``, m (> 0).
    remanence : float
        Remanent field ``B = mu0 M``, T (> 0).
    density : float
        Mass density ``rho``, kg / m^3 (> 0).
    """

    radius: float
    remanence: float
    density: float = DEFAULT_DENSITY

    def __post_init__(self):
        for name in ("radius", "remanence", "density"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")

    @property
    def length(self) -> float:
        """Natural length ``a``, m."""
        return self.radius

    @property
    def energy(self) -> float:
        """Natural energy ``E0 = B^2 a^3 / mu0``, J."""
        return self.remanence**2 * self.radius**3 / MU0

    @property
    def time(self) -> float:
        """Natural time ``a sqrt(mu0 rho) / B``, s."""
        return self.radius * math.sqrt(MU0 * self.density) / self.remanence

    @property
    def velocity(self) -> float:
        """Natural velocity ``B / sqrt(mu0 rho)``, m/s."""
        return self.length / self.time

    @property
    def force(self) -> float:
        """Natural force ``E0 / a = B^2 a^2 / mu0``, N."""
        return self.energy / self.length

    @property
    def mass(self) -> float:
        """Sphere mass ``(4/3) pi a^3 rho``, kg."""
        return 4.0 / 3.0 * math.pi * self.radius**3 * self.density

    @property
    def moment_of_inertia(self) -> float:
        """Moment of inertia ``(2/5) m a^2`` of the uniform sphere, kg m^2."""
        return 0.4 * self.mass * self.radius**2

    @property
    def dipole_moment(self) -> float:
        """Magnetic moment ``|m| = (4 pi a^3 / 3) B / mu0``, A m^2."""
        return 4.0 * math.pi * self.radius**3 * self.remanence / (3.0 * MU0)

    @property
    def dipole_prefactor(self) -> float:
        """``mu0 |m|^2 / (4 pi) = (4 pi / 9) E0 a^3``, J m^3."""
        return MU0 * self.dipole_moment**2 / (4.0 * math.pi)

    def magneto_gravitational_number(self, gravity: float = STANDARD_GRAVITY) -> float:
        """``G = mu0 rho g a / B^2`` (dimensionless)."""
        return MU0 * self.density * gravity * self.radius / self.remanence**2


#: ``mu0 |m|^2 / (4 pi)`` in natural units (energy E0, length a).
DIPOLE_PREFACTOR_NATURAL = 4.0 * math.pi / 9.0


def natural_contact_stiffness(k_si: float, radius: float, remanence: float) -> float:
    r"""Hertz constant in natural units: ``k_nat = k a^{3/2} / (E0 / a) = k mu0 / (B^2 sqrt(a))``.

    ``k_si`` in N / m^1.5 (force ``k delta^1.5``), ``radius`` ``a`` in m, ``remanence`` ``B`` in T; the natural
    force unit is ``B^2 a^2 / mu0`` and the length unit ``a``.
    """
    return k_si * MU0 / (remanence**2 * math.sqrt(radius))
