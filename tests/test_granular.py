"""The DEM contact (omm_magnets.granular, GranularContactTerm in native/magnet_integrator.cpp) against LAMMPS's
formulas evaluated independently here in numpy.

The reference below is written from LAMMPS 22Jul2025 src/GRANULAR (granular_model.cpp: geometry, relative
velocities, torques; gran_sub_mod_normal.cpp: hertz/material, E* by mix_stiffnessE; gran_sub_mod_damping.cpp:
coeff_restitution, the Tsuji prefactor; gran_sub_mod_tangential.cpp: mindlin with k = 8 G* from NULL, the history
rotated onto the tangent plane, the Coulomb rescale) and does not share code with the kernel. With only the DEM term
in the system (no conservative force), one native step is LAMMPS's velocity Verlet (fix nve/sphere): a half kick,
a full drift, the contact forces at the new positions with the half-step velocities (history advanced), the second
half kick; the first forces are evaluated without advancing the history (LAMMPS's setup). The reference replays
those steps, carrying its own history.
"""
from __future__ import annotations

import math

import numpy as np
import openmm
import pytest

from omm_magnets import granular, units
from omm_magnets.assembly import SphereAssembly
from omm_magnets.engine import EngineOptions, build_system, create_simulation
from omm_magnets.errors import InputError
from omm_magnets.terms import HertzContact
from omm_magnets.native.integrator import Dissipation, GranularContact, native_rigid_dipole_integrator
from omm_magnets.restitution import damping_for_restitution, restitution_from_damping

A = 3e-3
E = 1e9
NU = 0.24
RHO = 7500.0


def lammps_contact(xi, xj, vi, vj, wi, wj, history, radius, mass_i, mass_j, E, nu, e, mu, dt, wall=False,
                   update=True):
    """LAMMPS's GranularModel::calculate_forces for hertz/material + coeff_restitution + mindlin NULL 1.0 mu (SI).

    Returns (force on i, torque on i, torque on j, new history). ``wall``: xj is the wall point (z = 0 below i),
    radius of j infinite, mass of j infinite."""
    dx = xi - xj
    r = np.linalg.norm(dx)
    if wall:
        radsum, reff, meff = radius, radius, mass_i
        e_mix = E / (2 * (1 - nu**2))                        # mix_stiffnessE_wall
        g_mix = E / (4 * (2 - nu) * (1 + nu))                # mix_stiffnessG_wall
    else:
        radsum, reff, meff = 2 * radius, radius / 2, mass_i * mass_j / (mass_i + mass_j)
        e_mix = 1 / ((1 - nu**2) / E + (1 - nu**2) / E)      # mix_stiffnessE
        g_mix = 1 / (2 * (2 - nu) * (1 + nu) / E * 2)        # mix_stiffnessG: 1/(factor1 + factor2)
    delta = radsum - r
    nx = dx / r
    vr = vi - vj
    vnnr = vr @ nx
    vt = vr - vnnr * nx
    wr = radius * wi + (0.0 if wall else radius) * wj
    vtr = vt - np.cross(wr, nx)
    contact_radius = math.sqrt(delta * reff)
    k_normal = 4.0 / 3.0 * e_mix
    fne = k_normal * contact_radius * delta
    log = math.log(e)
    damp = -math.sqrt(1.5) * 2 * math.sqrt(5 / 6) * log / math.sqrt(math.pi**2 + log**2)
    damp_prefactor = damp * math.sqrt(max(0.0, meff * fne / delta))
    fdamp = -damp_prefactor * vnnr
    fntot = fne + fdamp
    fscrit = mu * abs(fntot)
    k_scaled = 8.0 * g_mix * contact_radius
    history = np.array(history, float)
    if update:                                               # history_update (0 in LAMMPS's setup)
        rsht = history @ nx
        if abs(rsht) * k_scaled > 1e-10 * fscrit:            # rotate_rescale_vec
            length = np.linalg.norm(history)
            history = history - rsht * nx
            projected = np.linalg.norm(history)
            history = history * (length / projected if projected > 0 else 0.0)
        history = history + dt * vtr
    fs_damp = -1.0 * damp_prefactor * vtr
    fs = -k_scaled * history + fs_damp
    if np.linalg.norm(fs) > fscrit:
        if np.linalg.norm(history) != 0:
            fs = fs * fscrit / np.linalg.norm(fs)
            history = -(fs - fs_damp) / k_scaled
        else:
            fs = np.zeros(3)
    force = fntot * nx + fs
    torque_i = -np.cross(nx, fs) * (radius if wall else radius - 0.5 * delta)
    torque_j = -np.cross(nx, fs) * (radius - 0.5 * delta)
    return force, torque_i, torque_j, history, fne * nx


def native_run(positions, velocities, spins, steps, dt, table, mu=0.3, e=0.5, clamped=()):
    """Run only the GranularContact term natively (no conservative force); positions etc. per step, SI."""
    n = len(positions)
    assembly = SphereAssembly(np.asarray(positions, float), np.tile([0.0, 0.0, 1.0], (n, 1)), A, 1.195, RHO,
                              velocities=np.asarray(velocities, float), angular_velocities=np.asarray(spins, float),
                              clamped=clamped, allowed_overlap=0.5 * A)
    terms = [granular.GranularContact(E, e, mu, poisson_ratio=NU, table=table)]
    simulation = create_simulation(build_system(assembly, terms, EngineOptions(platform="Reference")), dt=dt)
    frames = []
    for step in range(steps + 1):
        if step:
            simulation.step(1)
        state = simulation.context.getState(getPositions=True, getVelocities=True)
        x = state.getPositions(asNumpy=True)._value
        v = state.getVelocities(asNumpy=True)._value
        frames.append((x[:n] * units.OMM_LENGTH, v[:n] * units.OMM_VELOCITY, v[n:2 * n] / units.OMM_TIME))
    return frames, simulation


def reference_run(positions, velocities, spins, steps, dt, table, mu=0.3, e=0.5):
    """The same steps with lammps_contact (pairs in increasing (i, j), then the table), numpy."""
    x, v, w = (np.array(a, float) for a in (positions, velocities, spins))
    n = len(x)
    mass = 4 / 3 * math.pi * A**3 * RHO
    inertia = 0.4 * mass * A**2

    def forces(x, v, w, histories, update):
        force, torque = np.zeros((n, 3)), np.zeros((n, 3))
        new = {}
        for i in range(n):
            for j in range(i + 1, n):
                if np.linalg.norm(x[i] - x[j]) < 2 * A:
                    f, ti, tj, h, _ = lammps_contact(x[i], x[j], v[i], v[j], w[i], w[j],
                                                     histories.get((i, j), np.zeros(3)), A, mass, mass, E, NU, e,
                                                     mu, dt, update=update)
                    force[i] += f - _elastic(x[i], x[j], False)
                    force[j] -= f - _elastic(x[i], x[j], False)
                    torque[i] += ti
                    torque[j] += tj
                    new[(i, j)] = h
        if table:
            for i in range(n):
                if 0 < x[i, 2] < A:
                    wall = np.array([x[i, 0], x[i, 1], 0.0])
                    f, ti, _, h, _ = lammps_contact(x[i], wall, v[i], np.zeros(3), w[i], np.zeros(3),
                                                    histories.get((i, "table"), np.zeros(3)), A, mass, None, E,
                                                    NU, e, mu, dt, wall=True, update=update)
                    force[i] += f - _elastic(x[i], wall, True)
                    torque[i] += ti
                    new[(i, "table")] = h
        return force, torque, new

    force, torque, histories = forces(x, v, w, {}, update=False)
    frames = [(x.copy(), v.copy(), w.copy())]
    for _ in range(steps):
        v = v + 0.5 * dt * force / mass
        w = w + 0.5 * dt * torque / inertia
        x = x + dt * v
        force, torque, histories = forces(x, v, w, histories, update=True)
        v = v + 0.5 * dt * force / mass
        w = w + 0.5 * dt * torque / inertia
        frames.append((x.copy(), v.copy(), w.copy()))
    return frames


def _elastic(xi, xj, wall):
    """The elastic normal force LAMMPS includes and this term leaves to the conservative Hertz terms."""
    r = np.linalg.norm(xi - xj)
    reff, radsum = (A, A) if wall else (A / 2, 2 * A)
    delta = radsum - r
    e_star = E / (2 * (1 - NU**2))
    return 4.0 / 3.0 * e_star * math.sqrt(reff * delta) * delta * (xi - xj) / r


@pytest.mark.parametrize("mu", [0.3, 0.02])
def test_the_kernel_force_is_lammps_formula_for_two_spheres_and_the_table(mu):
    """Two spheres touching each other (and the lower one the table), sliding and spinning: 40 steps of the kernel
    against the numpy reference of LAMMPS's formulas. mu = 0.3: the springs load (stick); mu = 0.02: they saturate
    and are rescaled (slip). Agreement to 1e-9 of the velocities (round-off over 40 steps: the two sum in other
    orders)."""
    positions = [[0.0, 0.0, 0.998 * A], [1.997 * A * 0.8, 1.997 * A * 0.6, 1.0 * A]]
    velocities = [[0.02, -0.01, 0.0], [-0.03, 0.02, 0.001]]
    spins = [[1.0, -2.0, 3.0], [-4.0, 0.5, 1.5]]
    dt = 2e-7
    native, _ = native_run(positions, velocities, spins, 40, dt, table=True, mu=mu)
    reference = reference_run(positions, velocities, spins, 40, dt, table=True, mu=mu)
    for (xn, vn, wn), (xr, vr, wr) in zip(native, reference):
        np.testing.assert_allclose(xn, xr, rtol=0, atol=1e-15)
        np.testing.assert_allclose(vn, vr, rtol=0, atol=1e-9 * 0.05)
        np.testing.assert_allclose(wn, wr, rtol=0, atol=1e-9 * 5.0)
    # the step changed the velocities (the check is not vacuous)
    assert np.max(np.abs(native[-1][1] - native[0][1])) > 1e-4


@pytest.mark.parametrize("mu,speed", [(0.02, 0.5), (0.3, 1e-5)])
def test_the_kernel_caps_the_tangential_force_at_mu_times_the_normal_one(mu, speed):
    """The kernel itself (elastic Hertz term + GranularContact), two spheres overlapping by 0.01 a, one sliding at
    0.5 m/s across the other with mu = 0.02: steps of 1e-9 s; the tangential force is at the Coulomb cap in both
    evaluations of the second step, so its impulse on the sphere is tangential/normal = mu (1e-5: the normal force
    changes between the two evaluations as the overlap does; measured 6e-6). Sliding at 1e-5 m/s with mu = 0.3,
    the spring and its damping stay below the cap (a ratio below mu/2)."""
    positions = np.array([[0.0, 0.0, 0.01], [1.99 * A, 0.0, 0.01]])
    velocities = np.array([[0.0, speed, 0.0], [0.0, 0.0, 0.0]])
    assembly = SphereAssembly(positions, np.tile([0.0, 0.0, 1.0], (2, 1)), A, 1.195, RHO, velocities=velocities,
                              allowed_overlap=0.02 * A)
    terms = [HertzContact(granular.pair_hertz_constant(A, E, NU)),
             granular.GranularContact(E, 0.5, mu, poisson_ratio=NU, table=False)]
    msys = build_system(assembly, terms, EngineOptions(platform="Reference", integrator="native"))
    simulation = create_simulation(msys, dt=1e-9)
    # the first step's first half kick has no tangential force: the start's history is zero, and LAMMPS's cap
    # sets F_s = 0 for a zero history over the cap (gran_sub_mod_tangential.cpp); the second step is capped twice
    simulation.step(1)
    v1 = msys.read_state(simulation.context).velocities[0]
    simulation.step(1)
    dv = msys.read_state(simulation.context).velocities[0] - v1
    normal, tangential = abs(dv[0]), np.hypot(dv[1], dv[2])
    assert normal > 0
    if mu == 0.02:
        assert tangential / normal == pytest.approx(mu, rel=1e-5)
    else:
        assert tangential / normal < 0.5 * mu


def test_the_slip_case_saturates_the_springs():
    """mu = 0.02 with these velocities: the Coulomb cap binds at the pair contact (|F_s| = mu |F_n| after the
    rescale), checked on the reference itself so the parametrised test above covers the rescale branch (the kernel's
    own cap: the test before)."""
    mass = 4 / 3 * math.pi * A**3 * RHO
    xi, xj = np.zeros(3), np.array([1.99 * A, 0.0, 0.0])
    f, _, _, h, elastic = lammps_contact(xi, xj, np.array([0.0, 0.5, 0.0]), np.zeros(3), np.zeros(3), np.zeros(3),
                                         np.zeros(3), A, mass, mass, E, NU, 0.5, 0.02, 1e-6)
    normal = f @ (xi - xj) / np.linalg.norm(xi - xj)
    tangential = f - normal * (xi - xj) / np.linalg.norm(xi - xj)
    assert np.linalg.norm(tangential) == pytest.approx(0.02 * abs(normal), rel=1e-12)
    assert np.linalg.norm(elastic) > 0


def test_lammps_damping_from_restitution_is_the_exact_tsuji_damping():
    """coeff_restitution's d = -sqrt(5) ln e / sqrt(pi^2 + ln^2 e) gives the restitution e of the damped Hertz
    impact exactly: the dimensionless collision integrated by omm_magnets.restitution (1e-8: its ODE tolerance)."""
    for e in (0.1, 0.3, 0.5, 0.7, 0.9):
        d = granular.damping_from_restitution(e)
        assert restitution_from_damping(d) == pytest.approx(e, abs=1e-8)
        assert d == pytest.approx(damping_for_restitution(e), rel=1e-8)
    assert granular.damping_from_restitution(1.0) == 0.0


def test_effective_moduli_are_lammps_mixing_rules():
    e_star = 1 / ((1 - NU**2) / E + (1 - NU**2) / E)
    g_star = 1 / (2 * 2 * (2 - NU) * (1 + NU) / E)
    assert granular.effective_modulus(E, NU) == pytest.approx(e_star, rel=1e-15)
    assert granular.effective_shear_modulus(E, NU) == pytest.approx(g_star, rel=1e-15)
    # the conservative Hertz constants are (4/3) E* sqrt(R*): pair R* = a/2, table R* = a
    assert granular.pair_hertz_constant(A, E, NU) == pytest.approx(4 / 3 * e_star * math.sqrt(A / 2), rel=1e-14)
    assert granular.table_hertz_constant(A, E, NU) == pytest.approx(4 / 3 * e_star * math.sqrt(A), rel=1e-14)


def test_the_dem_contact_is_refused_on_the_custom_force_path():
    """The custom-force path (every GPU platform, --integrator custom) cannot hold per-contact history: the scene is
    refused with one line saying why, never run with another law."""
    assembly = SphereAssembly(np.array([[0.0, 0, 0.01], [0.007, 0, 0.01]]), np.tile([1.0, 0, 0], (2, 1)), A, 1.195)
    with pytest.raises(InputError, match="tangential spring per contact.*native integrator"):
        build_system(assembly, [granular.GranularContact(E)], EngineOptions(platform="Reference", integrator="custom"))


def test_the_node_survives_serialisation_and_bad_values_are_refused():
    node = GranularContact(3.0, 0.85, 700.0, 700.0, 900.0, 900.0, 0.48, 1.0, 0.3, 0.2, True)
    integrator = native_rigid_dipole_integrator(1e-3, 2, dissipation=Dissipation(node))
    xml = openmm.XmlSerializer.serialize(integrator)
    assert 'frictionTable="0.2"' in xml and "<GranularContact" in xml
    again = openmm.XmlSerializer.deserialize(xml)
    assert openmm.XmlSerializer.serialize(again) == xml
    with pytest.raises(InputError, match="granular_contact.mass"):
        GranularContact(3.0, -1.0, 700.0, 700.0, 900.0, 900.0, 0.48)
    with pytest.raises(InputError, match="restitution"):
        granular.GranularContact(E, restitution=0.0)
    with pytest.raises(InputError, match="poisson_ratio"):
        granular.GranularContact(E, poisson_ratio=0.6)
