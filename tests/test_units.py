"""The units (omm_magnets.units) against physics stated independently of the code: the field of a uniformly
magnetised sphere, the contact energy of two touching dipoles, the weight against the natural force, the Hertz law
in natural units, and OpenMM's own kinetic energy read through the internal mm/ms/g units."""
from __future__ import annotations

import math

import numpy as np
import openmm
import pytest
from scipy.constants import mu_0

from omm_magnets import units
from omm_magnets.dipolar import dipole_energy

A, B, RHO = 3e-3, 1.195, 7500.0
SPHERE = units.SphereUnits(A, B, RHO)


def test_the_moment_gives_the_known_surface_field_of_a_uniformly_magnetised_sphere():
    """Outside a uniformly magnetised sphere the field is its dipole's; at the pole it is (2/3) mu0 M = 2B/3 (the
    textbook closed form), so mu0 2 |m| / (4 pi a^3) must equal 2B/3 (1e-15: two roundings)."""
    assert mu_0 * 2 * SPHERE.dipole_moment / (4 * math.pi * A**3) == pytest.approx(2 * B / 3, rel=1e-15)


def test_two_touching_head_to_tail_dipoles_have_minus_pi_over_nine_e0():
    """U = -2 k m^2 / r^3 at r = 2a with k m^2 = (4 pi / 9) E0 a^3: exactly -pi/9 E0 (the nearest-neighbour term of
    the chain's -pi zeta(3)/9), through the natural prefactor and the SI one alike."""
    chain = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    along = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert dipole_energy(chain, along) == pytest.approx(-math.pi / 9, rel=1e-15)
    assert SPHERE.dipole_prefactor / (SPHERE.energy * A**3) == pytest.approx(units.DIPOLE_PREFACTOR_NATURAL,
                                                                           rel=1e-14)
    si = dipole_energy(chain * A, along, prefactor=SPHERE.dipole_prefactor)
    assert si / SPHERE.energy == pytest.approx(-math.pi / 9, rel=1e-14)


def test_the_magneto_gravitational_number_is_the_weight_over_the_natural_force():
    """m g / (E0 / a) = (4 pi / 3) a^3 rho g mu0 / (B^2 a^2) = (4 pi / 3) G, closed form (1e-14)."""
    g = 9.81
    assert SPHERE.mass * g / SPHERE.force == pytest.approx(4 * math.pi / 3 * SPHERE.magneto_gravitational_number(g),
                                                           rel=1e-14)
    # and the natural time makes the natural velocity B / sqrt(mu0 rho): rho v^2 mu0 / B^2 = 1
    assert RHO * SPHERE.velocity**2 * mu_0 / B**2 == pytest.approx(1.0, rel=1e-14)


def test_the_hertz_law_in_natural_units_is_the_si_law_rescaled():
    """k_nat delta_nat^{3/2} (in E0/a) = k delta^{3/2} (N) / (E0/a) for any overlap (closed form, 1e-14)."""
    k = units.hertz_stiffness(A)
    k_natural = units.natural_contact_stiffness(k, A, B)
    for delta in (1e-7, 3e-6, 1e-4):
        assert k_natural * (delta / A) ** 1.5 == pytest.approx(k * delta**1.5 / SPHERE.force, rel=1e-14)


def test_openmm_kinetic_energy_read_through_the_internal_units_is_half_m_v_squared():
    """A particle of the sphere's mass moving at v (SI) in OpenMM with the internal units (mm, ms, g: OpenMM's nm,
    ps, dalton): OpenMM's kinetic energy, converted back, is the closed form (1/2) m v^2 in J (OpenMM stores float velocities on
    some platforms: Reference is double, 1e-14)."""
    system = openmm.System()
    system.addParticle(units.mass_to_omm(SPHERE.mass))
    context = openmm.Context(system, openmm.VerletIntegrator(1e-6), openmm.Platform.getPlatformByName("Reference"))
    context.setPositions([[0.0, 0.0, 0.0]])
    v = np.array([0.3, -0.2, 0.05])                        # m/s
    context.setVelocities([v / units.OMM_VELOCITY])
    kinetic = context.getState(getEnergy=True).getKineticEnergy().value_in_unit(openmm.unit.kilojoule_per_mole)
    assert units.energy_from_omm(kinetic) == pytest.approx(0.5 * SPHERE.mass * v @ v, rel=1e-14)
