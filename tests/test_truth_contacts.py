r"""The contact laws against their closed forms: the Hertz normal force and energy of pairs, of unequal spheres, of
the table and of walls; statics under gravity; the largest overlap of an impact; the exchange of momentum; the
damping's dissipated energy; the Mindlin tangential spring's stiffness and damping from the oscillation it drives;
Coulomb sliding, its end in rolling at the speed the angular momentum fixes, and oblique impacts in gross sliding.

The material constants are written here from the theory of two elastic bodies, not read from the package
(omm_magnets.granular must agree with them): for two spheres (or a sphere and a flat) of one material of Young's
modulus ``E``, Poisson ratio ``nu`` and shear modulus ``G = E / (2 (1 + nu))``,

.. math:: \frac{1}{E^*} = \frac{2 (1 - \nu^2)}{E}, \qquad \frac{1}{G^*} = \frac{2 (2 - \nu)}{G}, \qquad
          F_n = \tfrac43 E^* \sqrt{R^*}\, \delta^{3/2}, \qquad k_t = 8 G^* \sqrt{R^* \delta},

``R* = a_i a_j / (a_i + a_j)`` (``a`` at a flat), ``U = (2/5) k delta^{5/2}``. The normal damping is LAMMPS's
``coeff_restitution`` form ``eta = d sqrt(m* F_n / delta)``, ``d = -sqrt5 ln e / sqrt(pi^2 + ln^2 e)``, and the
tangential damping ``x_t eta`` (``x_t = 1``).

Rolling on the table (contact point at ``-a z``): a horizontal force ``F`` at the contact changes the centre's
velocity by ``F/m`` and the spin by ``-a z x F / I``, so the slip ``u = v - a omega x z`` changes by
``F (1/m + a^2/I) = F / m_eff``, ``m_eff = 2m/7``, and the angular momentum about the contact point,
``L = I omega + m a z x v``, does not change at all (gravity and the normal force act along the line through it).
Hence: sliding decelerates at ``mu g`` and spins up at ``5 mu g / 2a`` until the slip vanishes at
``t* = 2 |u0| / (7 mu g)``, after which the sphere rolls at ``v_x = (5 v0 + 2 a omega0) / 7`` (``L`` fixed; ``v0``
along x, ``omega0`` about y, rolling being ``v_x = a omega_y``);
and in sticking the Mindlin spring and the effective mass make a damped oscillator
``m_eff xi'' + x_t eta xi' + k_t xi = 0``.
"""
from __future__ import annotations

import math

import numpy as np
import openmm
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from omm_magnets import granular, units
from omm_magnets.assembly import SphereAssembly
from omm_magnets.engine import EngineOptions, build_system, create_simulation
from omm_magnets.terms import ContactDamping, Dipoles, Gravity, HertzContact, Table, TableFriction, Walls

A, RHO, E, NU, G = 3e-3, 7500.0, 1e9, 0.24, 9.81
MASS = 4.0 / 3.0 * math.pi * A**3 * RHO
INERTIA = 0.4 * MASS * A**2
E_STAR = E / (2 * (1 - NU**2))
G_STAR = E / (2 * (1 + NU)) / (2 * (2 - NU))
K_PAIR = 4.0 / 3.0 * E_STAR * math.sqrt(A / 2)
K_TABLE = 4.0 / 3.0 * E_STAR * math.sqrt(A)
#: The overlap at which the table carries one sphere's weight, K_TABLE delta^{3/2} = m g.
REST_OVERLAP = (MASS * G / K_TABLE) ** (2 / 3)
#: Unit conversions (mm, ms, g) and the sums of a force evaluation: relative round-off of a force or an energy.
ROUND_OFF = 1e-9


def lammps_damping(restitution):
    """``d(e) = -sqrt5 ln e / sqrt(pi^2 + ln^2 e)``: LAMMPS's coeff_restitution for a Hertz law."""
    log = math.log(restitution)
    return -math.sqrt(5) * log / math.sqrt(math.pi**2 + log**2)


def assembly_of(positions, velocities=None, spins=None, **options):
    n = len(positions)
    zeros = np.zeros((n, 3))
    return SphereAssembly(np.asarray(positions, float), np.tile([0.0, 0.0, 1.0], (n, 1)), A, 1.195, RHO,
                          velocities=zeros if velocities is None else np.asarray(velocities, float),
                          angular_velocities=zeros if spins is None else np.asarray(spins, float),
                          allowed_overlap=0.02 * A, **options)


def static_forces(assembly, terms, engine="auto"):
    """Forces on the centres (N, ``(n, 3)``) and the energy (J) of every conservative term at this state, with the
    dipole and Hertz kernels ``engine`` (``native``: the compiled pair kernels; ``custom``: OpenMM custom forces)."""
    msys = build_system(assembly, terms, EngineOptions(platform="Reference", dipole_engine=engine))
    context = openmm.Context(msys.system, openmm.VerletIntegrator(1e-9), openmm.Platform.getPlatformByName("Reference"))
    msys.set_state(context, assembly)
    state = context.getState(getForces=True, groups=set(msys.force_groups.values()))
    forces = state.getForces(asNumpy=True)._value[:assembly.n_spheres] * units.OMM_FORCE
    energies = {name: units.energy_from_omm(context.getState(getEnergy=True, groups={group}).getPotentialEnergy()
                                            .value_in_unit(openmm.unit.kilojoule_per_mole))
                for name, group in msys.force_groups.items()}
    return forces, energies


def simulation_of(assembly, terms, dt, integrator="native"):
    msys = build_system(assembly, terms, EngineOptions(platform="Reference", integrator=integrator))
    return msys, create_simulation(msys, dt=dt)


def record(msys, simulation, steps, every=1):
    """States every ``every`` steps: ``(x, v, w)``, each ``(frames, n, 3)``, SI."""
    frames = []
    for step in range(0, steps + 1, every):
        if step:
            simulation.step(every)
        s = msys.read_state(simulation.context)
        frames.append((s.positions, s.velocities, s.angular_velocities))
    return tuple(np.array([f[k] for f in frames]) for k in range(3))


def hertz_contact_time(m_star, r_star, speed):
    """Elastic ``t_c = 2.868 (m*^2 / (R* E*^2 v))^{1/5}`` (tests/test_collision.py derives the constant), s."""
    return 2.868 * (m_star**2 / (r_star * E_STAR**2 * speed)) ** 0.2


# --------------------------------------------------------------------------------------- the normal force law
@pytest.mark.parametrize("engine", ["native", "custom"])
@pytest.mark.parametrize("geometry", ["pair", "table"])
def test_the_hertz_force_and_energy_are_the_closed_form_at_every_overlap(geometry, engine):
    """Over three decades of overlap (1e-8 to 1e-5 m, the exponent 3/2 and the constant both pinned): force
    ``(4/3) E* sqrt(R*) delta^{3/2}`` along the normal (``R* = a/2`` for a pair, ``a`` at the table; the pair along
    an oblique line), energy ``(2/5) k delta^{5/2}``; none at a gap; on the compiled pair kernel and on the custom
    force alike. Relative 1e-9: round-off (the overlap is a
    difference of centres 6 mm apart, 1e-18 m of round-off: 1e-10 of the smallest overlap)."""
    normal = np.array([0.3, -0.5, 0.81]) / np.linalg.norm([0.3, -0.5, 0.81])
    for delta in (1e-8, 1e-7, 1e-6, 1e-5, -1e-7):
        if geometry == "pair":
            positions, k = [[0.0, 0.0, 0.0], (2 * A - delta) * normal], K_PAIR
            terms = [HertzContact(granular.pair_hertz_constant(A, E, NU))]
            direction, name = normal, "contact"
        else:
            positions, k = [[0.0, 0.0, A - delta]], K_TABLE
            terms = [Table(granular.table_hertz_constant(A, E, NU))]
            direction, name = np.array([0.0, 0.0, 1.0]), "table"
        forces, energies = static_forces(assembly_of(positions), terms, engine)
        expected = k * max(delta, 0.0) ** 1.5
        np.testing.assert_allclose(forces[-1], expected * direction, rtol=ROUND_OFF, atol=ROUND_OFF * expected)
        if geometry == "pair":
            np.testing.assert_allclose(forces[0], -forces[1], atol=ROUND_OFF * expected)     # Newton's third law
        assert energies[name] == pytest.approx(0.4 * k * max(delta, 0.0) ** 2.5, rel=ROUND_OFF, abs=1e-30)


@pytest.mark.parametrize("geometry", ["pair", "table", "wall"])
def test_unequal_spheres_press_with_the_reduced_radius(geometry):
    """Spheres of 3 and 1.2 mm: the pair's constant is ``(4/3) E* sqrt(a_1 a_2 / (a_1 + a_2))`` at overlap
    ``a_1 + a_2 - r``; the small sphere on the table, or on a tilted wall, ``(4/3) E* sqrt(a_2)`` at ``a_2 - d``.
    1e-9: round-off."""
    a_small, delta = 1.2e-3, 2e-6
    if geometry == "wall":
        normal = np.array([0.2, -0.3, 1.0]) / np.linalg.norm([0.2, -0.3, 1.0])
        point = np.array([0.0, 0.0, 0.004])
        positions = [[0.0, 0.03, 0.02], point + (a_small - delta) * normal]
        terms = [Walls(planes=((*point, *normal),), stiffness=granular.table_hertz_constant(A, E, NU))]
        expected = 4 / 3 * E_STAR * math.sqrt(a_small) * delta**1.5 * normal
    elif geometry == "pair":
        positions = [[0.0, 0.0, 0.01], [0.0, A + a_small - delta, 0.01]]
        terms, k = [HertzContact(granular.pair_hertz_constant(A, E, NU))], \
            4 / 3 * E_STAR * math.sqrt(A * a_small / (A + a_small))
        expected = np.array([0.0, k * delta**1.5, 0.0])
    else:
        positions = [[0.0, 0.0, 0.01], [0.0, 0.02, a_small - delta]]
        terms, k = [Table(granular.table_hertz_constant(A, E, NU))], 4 / 3 * E_STAR * math.sqrt(a_small)
        expected = np.array([0.0, 0.0, k * delta**1.5])
    forces, _ = static_forces(assembly_of(positions, radii=[A, a_small]), terms)
    np.testing.assert_allclose(forces[1], expected, rtol=ROUND_OFF, atol=ROUND_OFF * np.abs(expected).max())


def test_a_wall_pushes_along_its_normal_with_the_flat_law():
    """Two tilted walls at once and the sphere touching both: each pushes ``(4/3) E* sqrt(a) (a - d)^{3/2}`` along
    its own unit normal, ``d = (x - p) . n`` (the Hertz law of a sphere on a flat, ``R* = a``), and the forces
    add. 1e-9: round-off."""
    n1 = np.array([1.0, 0.2, 0.3]) / np.linalg.norm([1.0, 0.2, 0.3])
    n2 = np.array([-0.4, 1.0, 0.1]) / np.linalg.norm([-0.4, 1.0, 0.1])
    p1, p2 = np.array([0.001, -0.002, 0.003]), np.array([0.0, 0.004, 0.0])
    d1, d2 = A - 3e-6, A - 1e-6
    # the centre x with (x - p1).n1 = d1, (x - p2).n2 = d2 and no motion along n1 x n2 from p1's foot
    system = np.array([n1, n2, np.cross(n1, n2)])
    centre = np.linalg.solve(system, [d1 + p1 @ n1, d2 + p2 @ n2, 0.0])
    terms = [Walls(planes=((*p1, *n1), (*p2, *n2)), stiffness=granular.table_hertz_constant(A, E, NU))]
    forces, energies = static_forces(assembly_of([centre]), terms)
    expected = K_TABLE * ((A - d1) ** 1.5 * n1 + (A - d2) ** 1.5 * n2)
    np.testing.assert_allclose(forces[0], expected, rtol=ROUND_OFF, atol=ROUND_OFF * np.abs(expected).max())
    assert energies["wall"] == pytest.approx(0.4 * K_TABLE * ((A - d1) ** 2.5 + (A - d2) ** 2.5), rel=ROUND_OFF)


def test_the_contact_offset_moves_the_contact_distance():
    """``HertzContact(offset=s)``: ``F = k (2a + s - r)^{3/2}``, so at ``r = 2a`` a pair with ``s > 0`` is loaded by
    ``k s^{3/2}`` and at ``r = 2a + s`` by nothing (the loaded ring's rest at exactly 2a). 1e-9: round-off."""
    offset = 4e-6
    terms = [HertzContact(K_PAIR, offset=offset)]
    for r, overlap in ((2 * A, offset), (2 * A - 1e-6, offset + 1e-6), (2 * A + offset, 0.0)):
        forces, _ = static_forces(assembly_of([[0.0, 0.0, 0.0], [r, 0.0, 0.0]]), terms)
        assert forces[1, 0] == pytest.approx(K_PAIR * overlap**1.5, rel=ROUND_OFF, abs=1e-20)


def test_a_stack_of_unequal_spheres_rests_at_the_overlaps_that_carry_the_weight():
    """Statics: a 1.5 mm sphere on a 3 mm one on the table under gravity, at the overlaps where each contact carries
    the weight above it, ``(m_2 g / k_12)^{2/3}`` between them (``R* = a_1 a_2 / (a_1 + a_2)``) and
    ``((m_1 + m_2) g / k_1)^{2/3}`` at the table (``R* = a_1``), masses from ``(4/3) pi a^3 rho``: the net force on
    each sphere is zero to 1e-8 of its weight (round-off of the force sums)."""
    a_top = 1.5e-3
    m_bottom, m_top = MASS, 4 / 3 * math.pi * a_top**3 * RHO
    k_pair = 4 / 3 * E_STAR * math.sqrt(A * a_top / (A + a_top))
    table_overlap = ((m_bottom + m_top) * G / K_TABLE) ** (2 / 3)
    pair_overlap = (m_top * G / k_pair) ** (2 / 3)
    z_bottom = A - table_overlap
    positions = [[0.0, 0.0, z_bottom], [0.0, 0.0, z_bottom + A + a_top - pair_overlap]]
    terms = [HertzContact(granular.pair_hertz_constant(A, E, NU)), Table(granular.table_hertz_constant(A, E, NU)),
             Gravity(G)]
    forces, energies = static_forces(assembly_of(positions, radii=[A, a_top]), terms)
    assert np.abs(forces[0]).max() < 1e-8 * m_bottom * G
    assert np.abs(forces[1]).max() < 1e-8 * m_top * G
    # and the energies of the stack: m g z of each sphere, (2/5) k delta^{5/2} of each contact
    assert energies["gravity"] == pytest.approx(G * (m_bottom * positions[0][2] + m_top * positions[1][2]), rel=1e-12)
    assert energies["table"] == pytest.approx(0.4 * K_TABLE * table_overlap**2.5, rel=1e-8)
    assert energies["contact"] == pytest.approx(0.4 * k_pair * pair_overlap**2.5, rel=1e-8)


# ---------------------------------------------------------------------------------------------- the impact
@pytest.mark.parametrize("geometry", ["pair", "table", "pair_offset"])
@pytest.mark.parametrize("speed", [0.01, 1.0])
def test_the_largest_overlap_of_an_elastic_impact_is_the_energy_balance(geometry, speed):
    """Head-on at ``v`` (two decades): the overlap peaks at ``delta_m = (15 m* v^2 / (16 E* sqrt(R*)))^{2/5}``, the
    kinetic energy ``m* v^2 / 2`` all stored as ``(8/15) E* sqrt(R*) delta_m^{5/2}`` (``pair_offset``: a Hertz
    contact with an offset of 5 um, the overlap counted from ``2a + s``). 400 steps per contact; the
    peak read from a parabola through the three deepest steps (its error O(dt^4)) and the integration error of
    velocity Verlet, O(dt^2) (3e-6 on the contact time, tests/test_collision.py): bound 1e-5."""
    if geometry.startswith("pair"):
        m_star, r_star = MASS / 2, A / 2
    else:
        m_star, r_star = MASS, A
    t_c = hertz_contact_time(m_star, r_star, speed)
    dt = t_c / 400
    approach = 5 * dt * speed
    offset = 5e-6 if geometry == "pair_offset" else 0.0
    if geometry.startswith("pair"):
        assembly = assembly_of([[0.0, 0.0, 0.0], [2 * A + offset + approach, 0.0, 0.0]],
                               [[speed / 2, 0, 0], [-speed / 2, 0, 0]])
        terms = [HertzContact(granular.pair_hertz_constant(A, E, NU), offset=offset)]
    else:
        assembly = assembly_of([[0.0, 0.0, A + approach]], [[0.0, 0.0, -speed]])
        terms = [Table(granular.table_hertz_constant(A, E, NU))]
    msys, simulation = simulation_of(assembly, terms, dt)
    x, _, _ = record(msys, simulation, 300)
    gap = x[:, 1, 0] - x[:, 0, 0] - 2 * A - offset if geometry.startswith("pair") else x[:, 0, 2] - A
    k = int(np.argmin(gap))
    a, b, c = gap[k - 1:k + 2]
    deepest = b - (a - c) ** 2 / (8 * (a - 2 * b + c))
    expected = (15 * m_star * speed**2 / (16 * E_STAR * math.sqrt(r_star))) ** 0.4
    assert -deepest == pytest.approx(expected, rel=1e-5)


@pytest.mark.parametrize("restitution", [1.0, 0.5])
def test_a_sphere_hitting_one_at_rest_passes_on_the_momentum_the_restitution_fixes(restitution):
    """Equal spheres, one at rest: momentum conservation and ``v_2' - v_1' = e v_0`` give ``v_1' = (1 - e) v_0 / 2``
    and ``v_2' = (1 + e) v_0 / 2`` (the DEM contact, no friction involved head-on). Momentum to 1e-12 (round-off:
    the pair forces cancel exactly); the speeds to 1e-5 elastic (second order, 400 steps a contact) and 2e-3 damped
    (the damping on the half-step velocities is first order: tests/test_collision.py measured 2e-4)."""
    v0 = 0.2
    t_c = hertz_contact_time(MASS / 2, A / 2, v0)
    dt = t_c / 400
    assembly = assembly_of([[0.0, 0.0, 0.0], [-(2 * A + 5 * dt * v0), 0.0, 0.0]], [[0, 0, 0], [v0, 0, 0]])
    terms = [HertzContact(granular.pair_hertz_constant(A, E, NU)),
             granular.GranularContact(E, restitution, 0.3, poisson_ratio=NU, table=False)]
    msys, simulation = simulation_of(assembly, terms, dt)
    _, v, _ = record(msys, simulation, 700, every=700)
    assert np.abs(v[-1].sum(axis=0) - [v0, 0, 0]).max() < 1e-12 * v0
    tolerance = 1e-5 if restitution == 1 else 2e-3
    assert v[-1, 1, 0] == pytest.approx((1 - restitution) / 2 * v0, abs=tolerance * v0)
    assert v[-1, 0, 0] == pytest.approx((1 + restitution) / 2 * v0, abs=tolerance * v0)


@pytest.mark.parametrize("geometry", ["pair", "table", "pair_tsuji"])
def test_the_damping_dissipates_one_minus_e_squared_of_the_impact_energy(geometry):
    """e = 0.5 head-on: the ledger's normal damping holds ``(1 - e^2) m* v^2 / 2`` after the impact (the kinetic
    energy of the relative motion that is not given back), to 1e-3 (the rebound's 2e-4 doubled, the ledger
    counts the kick's exact change); and the ledger and the kinetic energy left add up to the impact's energy to
    1e-5 (the conservative part's integration error over one contact of 400 steps); nothing is credited to the
    tangential mechanism of a head-on impact. ``pair_tsuji``: the ContactDamping term (the Tsuji damping with
    the coefficient from omm_magnets.restitution) instead of the DEM contact."""
    v0, e = 0.1, 0.5
    if geometry == "pair_tsuji":
        m_star, r_star = MASS / 2, A / 2
        dt = hertz_contact_time(m_star, r_star, v0) / 400
        assembly = assembly_of([[0.0, 0.0, 0.0], [2 * A + 5 * dt * v0, 0.0, 0.0]], [[v0 / 2, 0, 0], [-v0 / 2, 0, 0]])
        k = granular.pair_hertz_constant(A, E, NU)
        terms = [HertzContact(k), ContactDamping(e, k)]
        ledger, tangential = "dissipated_contact_damping", None
    elif geometry == "pair":
        m_star, r_star = MASS / 2, A / 2
        dt = hertz_contact_time(m_star, r_star, v0) / 400
        assembly = assembly_of([[0.0, 0.0, 0.0], [2 * A + 5 * dt * v0, 0.0, 0.0]], [[v0 / 2, 0, 0], [-v0 / 2, 0, 0]])
        terms = [HertzContact(granular.pair_hertz_constant(A, E, NU)),
                 granular.GranularContact(E, e, 0.3, poisson_ratio=NU, table=False)]
        ledger, tangential = "dissipated_sphere_normal_damping", "dissipated_sphere_tangential"
    else:
        m_star, r_star = MASS, A
        dt = hertz_contact_time(m_star, r_star, v0) / 400
        assembly = assembly_of([[0.0, 0.0, A + 5 * dt * v0]], [[0.0, 0.0, -v0]])
        terms = [Table(granular.table_hertz_constant(A, E, NU)), granular.GranularContact(E, e, 0.3, poisson_ratio=NU)]
        ledger, tangential = "dissipated_table_normal_damping", "dissipated_table_tangential"
    msys, simulation = simulation_of(assembly, terms, dt)
    impact = 0.5 * m_star * v0**2
    simulation.step(700)
    energies = msys.energies(simulation.context)
    assert energies[ledger] == pytest.approx((1 - e**2) * impact, rel=1e-3)
    assert energies[ledger] + energies["kinetic"] == pytest.approx(impact, rel=1e-5)
    if tangential:
        assert abs(energies[tangential]) < 1e-12 * impact


# ----------------------------------------------------------------------------------- tangential: Mindlin, Coulomb
def resting_sphere(velocity, spin, law, mu=0.3, restitution=0.5):
    """A sphere resting on the table at the overlap that carries its weight, with ``velocity`` and ``spin``; the
    tangential law ``granular`` (GranularContact, native step), ``table_friction`` (TableFriction's exact stick-slip
    impulse, native step) or ``table_friction_custom`` (the same on the CustomIntegrator)."""
    assembly = assembly_of([[0.0, 0.0, A - REST_OVERLAP]], [velocity], [spin])
    terms = [Table(granular.table_hertz_constant(A, E, NU)), Gravity(G)]
    if law == "granular":
        terms.append(granular.GranularContact(E, restitution, mu, poisson_ratio=NU))
    else:
        terms.append(TableFriction(mu, granular.table_hertz_constant(A, E, NU)))
    return assembly, terms, "custom" if law == "table_friction_custom" else "native"


@pytest.mark.parametrize("restitution", [1.0, 0.5])
def test_the_mindlin_spring_of_a_resting_sphere_oscillates_at_its_stiffness(restitution):
    """A sphere resting on the table nudged sideways at ``v0`` (too slowly to slide: ``k_t xi < mu m g``): the
    slip obeys ``m_eff xi'' + x_t eta xi' + k_t xi = 0`` (module docstring) with ``k_t = 8 G* sqrt(a delta_0)`` and
    ``eta = d(e) sqrt(m k_table delta_0^{1/2})``, so ``v(t) = 5 v0 / 7 + (2/7) u(t)``,
    ``u = v0 e^{-gamma t} (cos w t - (gamma/w) sin w t)``, ``gamma = x_t eta / 2 m_eff``,
    ``w^2 = k_t / m_eff - gamma^2``;
    over three periods. The angular momentum about the contact point is exact (1e-12: each kick conserves it);
    the velocity to 1e-4 of ``v0`` elastic (velocity Verlet's phase error ``(w dt)^2 / 24`` per radian:
    5e-6 over three periods at 570 steps a period) and 2e-3 damped (the damping reads half-step velocities:
    first order, ``gamma dt`` ~ 4e-3 of the decay's exponent). A ``k_t`` of ``4 G* a_c`` moves the frequency by
    sqrt 2."""
    v0, dt = 2e-4, 1e-6
    assembly, terms, integrator = resting_sphere([v0, 0, 0], [0, 0, 0], "granular", restitution=restitution)
    msys, simulation = simulation_of(assembly, terms, dt, integrator)
    k_t = 8 * G_STAR * math.sqrt(A * REST_OVERLAP)
    m_eff = 2 * MASS / 7
    eta = lammps_damping(restitution) * math.sqrt(MASS * K_TABLE * math.sqrt(REST_OVERLAP)) if restitution < 1 else 0
    gamma = eta / (2 * m_eff)
    w = math.sqrt(k_t / m_eff - gamma**2)
    steps = int(3 * 2 * math.pi / w / dt)
    x, v, spin = record(msys, simulation, steps)
    t = np.arange(steps + 1) * dt
    u = v0 * np.exp(-gamma * t) * (np.cos(w * t) - gamma / w * np.sin(w * t))
    assert k_t * v0 / math.sqrt(k_t / m_eff) < 0.3 * MASS * G            # the spring's force stays below the cap
    tolerance = 1e-4 if restitution == 1 else 2e-3
    np.testing.assert_allclose(v[:, 0, 0], 5 * v0 / 7 + 2 / 7 * u, atol=tolerance * v0)
    contact_momentum = INERTIA * spin[:, 0, 1] + MASS * A * v[:, 0, 0]
    np.testing.assert_allclose(contact_momentum, MASS * A * v0, rtol=1e-12)
    # the normal is not excited: what moves it is the round-off of the closed-form rest overlap (1e-16 of m g),
    # integrated over the run (1e-16 g t ~ 1e-17 m/s a step)
    assert np.abs(v[:, 0, 2]).max() < 1e-9 * v0


LAWS = ["granular", "table_friction", "table_friction_custom"]


@pytest.mark.parametrize("law", LAWS)
def test_a_sliding_sphere_decelerates_at_mu_g_and_spins_up_at_five_mu_g_over_2a(law):
    """0.05 m/s along x, no spin, mu = 0.3: while it slides the friction is exactly ``mu m g`` (the normal is at
    rest: ``F_n = m g``), so ``v = v0 - mu g t``, ``omega_y = 5 mu g t / 2a``, ``x = v0 t - mu g t^2 / 2``, to 1e-9
    of ``v0`` (a constant force is integrated exactly; the granular law reaches its cap on the first step because
    its damping ``x_t eta u`` alone exceeds it), up to 0.9 t*.

    The granular law's contact exists only from the first force evaluation of the run on, so the first step's
    opening half kick carries no tangential force and the motion lags by half a step's impulse,
    ``v = v0 - mu g (t - h/2)``: LAMMPS does the same (its setup evaluation, ``run 0``, gives a contact present at
    the start no tangential force; measured on this scene: LAMMPS's first step takes exactly half of
    ``mu g h``). The exact stick-slip impulse of TableFriction kicks once a step, mid-step, and has no lag."""
    v0, dt, mu = 0.05, 2e-6, 0.3
    assembly, terms, integrator = resting_sphere([v0, 0, 0], [0, 0, 0], law, mu=mu)
    msys, simulation = simulation_of(assembly, terms, dt, integrator)
    t_star = 2 * v0 / (7 * mu * G)
    steps = int(0.9 * t_star / dt) // 10 * 10
    x, v, spin = record(msys, simulation, steps, every=10)
    t = np.arange(0, steps + 1, 10) * dt
    lag = np.where(t > 0, 0.5 * dt, 0.0) if law == "granular" else 0.0
    np.testing.assert_allclose(v[:, 0, 0], v0 - mu * G * (t - lag), atol=1e-9 * v0)
    np.testing.assert_allclose(spin[:, 0, 1], 5 * mu * G * (t - lag) / (2 * A), atol=1e-9 * v0 / A)
    np.testing.assert_allclose(x[:, 0, 0], v0 * t - 0.5 * mu * G * t**2 + mu * G * lag * t, atol=1e-9 * v0 * t[-1])


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("start", ["slide", "spin", "draw"])
def test_a_slipping_sphere_ends_rolling_at_the_speed_its_angular_momentum_fixes(start, law):
    """Sliding without spin, spinning in place, and sliding with backspin strong enough to come back ("draw"):
    the angular momentum about the contact point ``I omega_y + m a v_x`` is kept (module docstring), so the sphere
    ends rolling (``v = a omega``) at ``v = (5 v0 + 2 a omega0) / 7``, reached at ``t* = 2 |u0| / (7 mu g)``. Read
    4 ms after t*: the granular spring's stick oscillation (amplitude ``(2/7) mu m g / sqrt(k_t m_eff)`` ~ 3e-4
    m/s) has decayed by e^-17 (its damping rate ``x_t eta / 2 m_eff`` = 4400/s; measured 1.5 ms after t*, e^-6.6
    of it was left, 4e-7 m/s), and the exact stick-slip impulse leaves none: bound 1e-6 of ``|v0| + a |omega0|``
    on ``v`` and on the slip; ``L`` itself to 1e-12 (round-off)."""
    v0, omega0 = {"slide": (0.05, 0.0), "spin": (0.0, 20.0), "draw": (0.02, -20.0)}[start]
    dt, mu = 2e-6, 0.3
    assembly, terms, integrator = resting_sphere([v0, 0, 0], [0, omega0, 0], law, mu=mu)
    msys, simulation = simulation_of(assembly, terms, dt, integrator)
    slip = v0 - A * omega0
    t_star = 2 * abs(slip) / (7 * mu * G)
    simulation.step(int((t_star + 4e-3) / dt))
    state = msys.read_state(simulation.context)
    scale = abs(v0) + A * abs(omega0)
    contact_momentum = INERTIA * state.angular_velocities[0, 1] + MASS * A * state.velocities[0, 0]
    assert contact_momentum == pytest.approx(INERTIA * omega0 + MASS * A * v0, abs=1e-12 * MASS * A * scale)
    rolling = (5 * v0 + 2 * A * omega0) / 7
    assert state.velocities[0, 0] == pytest.approx(rolling, abs=1e-6 * scale)
    assert state.velocities[0, 0] - A * state.angular_velocities[0, 1] == pytest.approx(0.0, abs=1e-6 * scale)
    if start == "draw":
        assert rolling < 0                                      # it comes back


@pytest.mark.parametrize("law", LAWS)
def test_a_rolling_sphere_keeps_rolling_and_dissipates_nothing(law):
    """Rolling without slip (``v_x = a omega_y``, the slip ``v - a omega x z`` zero): no friction acts, so the
    analytic answer is uniform motion: speed and spin unchanged to 1e-12 over 2000 steps and the dissipation
    ledger zero (a
    wrong sign of the rolling term would brake it at mu g at once)."""
    v0 = 0.05
    assembly, terms, integrator = resting_sphere([v0, 0, 0], [0, v0 / A, 0], law)
    msys, simulation = simulation_of(assembly, terms, 2e-6, integrator)
    simulation.step(2000)
    state = msys.read_state(simulation.context)
    assert state.velocities[0] == pytest.approx([v0, 0, 0], abs=1e-12 * v0)
    assert state.angular_velocities[0] == pytest.approx([0, v0 / A, 0], abs=1e-12 * v0 / A)
    assert state.positions[0, 0] == pytest.approx(v0 * 2000 * 2e-6, rel=1e-12)
    energies = msys.energies(simulation.context)
    for name, value in energies.items():
        if name.startswith("dissipated_"):
            assert abs(value) < 1e-15, name


def test_an_oblique_impact_on_the_table_in_gross_sliding_takes_mu_of_the_normal_impulse():
    """Elastic (e = 1), mu = 0.05, 0.5 m/s along the table and 0.1 m/s onto it: the slip (~5 v_n) stays far above
    what sticking would need (``(7/2) mu (1 + e) v_n``), so every step of the contact is at the cap and the
    tangential impulse is exactly ``mu`` times the normal one: ``Delta v_x = -mu Delta v_z`` (1e-9: the two sums
    of the same forces), ``omega_y = -(5/2) Delta v_x / a`` (the torque arm a: 1e-9), and the rebound ``v_z = v_n``
    (1e-5: the elastic impact's integration error) so ``Delta v_x = -2 mu v_n``."""
    v_t, v_n, mu = 0.5, 0.1, 0.05
    dt = hertz_contact_time(MASS, A, v_n) / 400
    assembly = assembly_of([[0.0, 0.0, A + 5 * dt * v_n]], [[v_t, 0.0, -v_n]])
    terms = [Table(granular.table_hertz_constant(A, E, NU)), granular.GranularContact(E, 1.0, mu, poisson_ratio=NU)]
    msys, simulation = simulation_of(assembly, terms, dt)
    simulation.step(700)
    state = msys.read_state(simulation.context)
    dv_x, dv_z = state.velocities[0, 0] - v_t, state.velocities[0, 2] + v_n
    assert dv_x == pytest.approx(-mu * dv_z, rel=1e-9)
    assert state.angular_velocities[0, 1] == pytest.approx(-2.5 * dv_x / A, rel=1e-9)
    assert state.velocities[0, 2] == pytest.approx(v_n, rel=1e-5)
    assert dv_x == pytest.approx(-2 * mu * v_n, rel=1e-5)


def test_an_elastic_ball_bounces_back_to_the_height_it_fell_from():
    """Dropped from 0.1 mm above the table (e = 1, gravity): energy conservation brings it back to the same apex
    (1e-4 of the drop: velocity Verlet's energy error over a Hertz contact of 100 steps, second order), and the
    flight between the two contacts is the free parabola's ``2 v / g`` with ``v = sqrt(2 g h)`` (1e-3: the
    contact's start and end interpolated between steps of 1/100 of t_c, 3e-6 s against 9 ms)."""
    drop = 1e-4
    v_impact = math.sqrt(2 * G * drop)
    dt = hertz_contact_time(MASS, A, v_impact) / 100
    assembly = assembly_of([[0.0, 0.0, A + drop]])
    terms = [Table(granular.table_hertz_constant(A, E, NU)), Gravity(G),
             granular.GranularContact(E, 1.0, 0.3, poisson_ratio=NU)]
    msys, simulation = simulation_of(assembly, terms, dt)
    flight = 2 * v_impact / G
    x, _, _ = record(msys, simulation, int(2.3 * flight / dt), every=2)
    height = x[:, 0, 2] - A
    touching = np.flatnonzero(height < 0)
    ends = np.flatnonzero(np.diff(touching) > 1)
    assert len(ends) >= 1, "one bounce expected"
    last_of_first, first_of_second = touching[ends[0]], touching[ends[0] + 1]

    def crossing(k):
        return (k + height[k] / (height[k] - height[k + 1])) * 2 * dt
    measured = crossing(first_of_second - 1) - crossing(last_of_first)
    assert measured == pytest.approx(flight, rel=1e-3)
    apex = height[last_of_first:first_of_second].max()
    assert apex == pytest.approx(drop, rel=1e-4)


# ------------------------------------------------------------------------------------------------- more closed forms
@pytest.mark.parametrize("geometry", ["pair", "table"])
@pytest.mark.parametrize("restitution", [1.0, 0.5])
def test_unequal_spheres_collide_with_their_reduced_mass_and_radius(restitution, geometry):
    """A 3 mm sphere and a 1.5 mm one of twice the density head-on at 0.2 m/s (or the small one alone onto the
    table): the contact lasts the elastic ``t_c = 2.868 (m*^2 / (R* E*^2 v))^{1/5}`` with
    ``m* = m_1 m_2 / (m_1 + m_2)``, ``R* = a_1 a_2 / (a_1 + a_2)`` (the table: ``m* = m_2``, ``R* = a_2``) (e = 1:
    1e-4, the contact's ends interpolated between 400 steps a contact, tests/test_collision.py), and the relative
    speed comes back multiplied by e (the damping's ``sqrt(m* F / delta)`` with the contact's own m*: 2e-3, first
    order through the half-step velocities); the pair's momentum is kept to 1e-12."""
    a_small, rho_small, v0 = 1.5e-3, 2 * RHO, 0.2
    m_small = 4 / 3 * math.pi * a_small**3 * rho_small
    if geometry == "pair":
        m_star, r_star = MASS * m_small / (MASS + m_small), A * a_small / (A + a_small)
    else:
        m_star, r_star = m_small, a_small
    t_c = hertz_contact_time(m_star, r_star, v0)
    dt = t_c / 400
    gap = 5 * dt * v0
    if geometry == "pair":
        assembly = assembly_of([[0.0, 0.0, 0.0], [A + a_small + gap, 0.0, 0.0]], [[0, 0, 0], [-v0, 0, 0]],
                               radii=[A, a_small], densities=[RHO, rho_small])
        terms = [HertzContact(granular.pair_hertz_constant(A, E, NU)),
                 granular.GranularContact(E, restitution, 0.3, poisson_ratio=NU, table=False)]
    else:
        assembly = assembly_of([[0.0, 0.0, a_small + gap]], [[0, 0, -v0]], radii=[a_small], densities=[rho_small])
        terms = [Table(granular.table_hertz_constant(A, E, NU)),
                 granular.GranularContact(E, restitution, 0.3, poisson_ratio=NU)]
    msys, simulation = simulation_of(assembly, terms, dt)
    x, v, _ = record(msys, simulation, 640)
    if geometry == "pair":
        gaps = x[:, 1, 0] - x[:, 0, 0] - (A + a_small)
        rebound = (v[-1, 1, 0] - v[-1, 0, 0]) / v0
        momentum = MASS * v[:, 0, 0] + m_small * v[:, 1, 0]
        assert np.abs(momentum - m_small * -v0).max() < 1e-12 * m_small * v0
    else:
        gaps, rebound = x[:, 0, 2] - a_small, v[-1, 0, 2] / v0
    inside = np.flatnonzero(gaps < 0)
    first, last = inside[0], inside[-1]

    def crossing(k):
        return (k + gaps[k] / (gaps[k] - gaps[k + 1])) * dt
    if restitution == 1:
        assert crossing(last) - crossing(first - 1) == pytest.approx(t_c, rel=1e-4)
        assert rebound == pytest.approx(1.0, rel=1e-4)
    else:
        assert rebound == pytest.approx(restitution, rel=2e-3)


def test_a_sphere_bounces_off_a_clamped_one_as_off_an_immovable_mass():
    """Hertz alone, sphere 0 clamped: the moving sphere meets an infinite mass, so the reduced mass is its own
    ``m`` (not m/2) while ``R* = a/2``: the contact lasts ``2.868 (m^2 / (R* E*^2 v))^{1/5}`` and it leaves at the
    speed it came (1e-4: interpolated ends, 400 steps a contact); the clamped sphere does not move at all."""
    v0 = 0.1
    t_c = hertz_contact_time(MASS, A / 2, v0)
    dt = t_c / 400
    assembly = assembly_of([[0.0, 0.0, 0.0], [2 * A + 5 * dt * v0, 0.0, 0.0]], [[0, 0, 0], [-v0, 0, 0]],
                           clamped=(0,))
    msys, simulation = simulation_of(assembly, [HertzContact(granular.pair_hertz_constant(A, E, NU))], dt)
    x, v, _ = record(msys, simulation, 640)
    gaps = x[:, 1, 0] - 2 * A
    inside = np.flatnonzero(gaps < 0)
    first, last = inside[0], inside[-1]

    def crossing(k):
        return (k + gaps[k] / (gaps[k] - gaps[k + 1])) * dt
    assert crossing(last) - crossing(first - 1) == pytest.approx(t_c, rel=1e-4)
    assert v[-1, 1, 0] == pytest.approx(v0, rel=1e-4)
    assert np.all(x[:, 0] == 0.0) and np.all(v[:, 0] == 0.0)


@pytest.mark.parametrize("angle_deg", [20.0, 45.0])
def test_a_sphere_in_a_v_groove_rests_where_each_wall_carries_its_share(angle_deg):
    """Two walls through the origin with normals ``(+-sin theta, 0, cos theta)`` and gravity: by symmetry each
    carries ``m g / (2 cos theta)`` along its normal, at the overlap ``(m g / (2 k cos theta))^{2/3}``, the sphere's
    centre at ``z = (a - delta) / cos theta``: the net force there vanishes to 1e-8 of the weight (round-off of
    the sum of two wall forces and gravity)."""
    theta = math.radians(angle_deg)
    n1, n2 = (math.sin(theta), 0.0, math.cos(theta)), (-math.sin(theta), 0.0, math.cos(theta))
    delta = (MASS * G / (2 * K_TABLE * math.cos(theta))) ** (2 / 3)
    centre = [0.0, 0.0, (A - delta) / math.cos(theta)]
    terms = [Walls(planes=((0, 0, 0, *n1), (0, 0, 0, *n2)), stiffness=granular.table_hertz_constant(A, E, NU)),
             Gravity(G)]
    forces, energies = static_forces(assembly_of([centre]), terms)
    assert np.abs(forces[0]).max() < 1e-8 * MASS * G
    assert energies["wall"] == pytest.approx(2 * 0.4 * K_TABLE * delta**2.5, rel=1e-8)


def test_two_magnets_head_to_tail_rest_where_the_hertz_force_carries_the_dipole_pull():
    """Two touching magnets with their moments along the line of centres attract with ``6 mu0 m^2 / (4 pi r^4)``
    (the pair energy ``-2 mu0 m^2 / (4 pi r^3)``, |m| = B V / mu0); the Hertz force ``k delta^{3/2}`` carries it at
    the overlap that solves ``k delta^{3/2} = 6 mu0 m^2 / (4 pi (2a - delta)^4)`` (brentq here): the net force on
    each sphere is zero there, to 1e-8 of the pull (round-off), and a tenth of that overlap off it is not."""
    moment = 1.195 * 4 / 3 * math.pi * A**3 / units.MU0
    pull = lambda r: 6 * units.MU0 * moment**2 / (4 * math.pi * r**4)       # noqa: E731
    delta = brentq(lambda d: K_PAIR * d**1.5 - pull(2 * A - d), 1e-12, 1e-4, xtol=1e-22, rtol=1e-15)
    terms = [Dipoles(), HertzContact(granular.pair_hertz_constant(A, E, NU))]
    for overlap, balanced in ((delta, True), (1.1 * delta, False)):
        positions = [[0.0, 0.0, 0.0], [0.0, 0.0, 2 * A - overlap]]
        forces, _ = static_forces(assembly_of(positions), terms)
        if balanced:
            assert np.abs(forces).max() < 1e-8 * pull(2 * A)
        else:
            assert np.abs(forces[1, 2]) > 0.1 * pull(2 * A)


def test_the_mindlin_spring_stores_and_returns_the_slip_energy():
    """e = 1 (no damping anywhere): a resting sphere nudged at ``v0`` oscillates in sticking with the energy of its
    slip mode ``m_eff v0^2 / 2`` passed back and forth between the motion and the spring. The reported spring
    energy ``(1/2) k_t |xi|^2`` peaks at that (1e-3: the largest stretch falls between steps, 570 a period), the
    total energy (kinetic, spring, table, gravity) stays within 3e-5 of ``m v0^2 / 2`` of its start (velocity
    Verlet's bounded energy error, ``(w dt)^2 / 4`` = 3e-5 of the oscillation's energy; measured 9e-6 over 6 ms,
    oscillating, no drift), and nothing is dissipated: the ledger's tangential share (the kicks' kinetic-energy
    change less what the spring stores) carries an integration error only: 5e-5 of the slip energy (measured:
    it oscillates, no drift, peaking at 3.1e-5 over 6 ms, and at dt/2 at 7.7e-6: second order)."""
    v0, dt = 2e-4, 1e-6
    assembly, terms, integrator = resting_sphere([v0, 0, 0], [0, 0, 0], "granular", restitution=1.0)
    msys, simulation = simulation_of(assembly, terms, dt, integrator)
    m_eff = 2 * MASS / 7
    slip_energy = 0.5 * m_eff * v0**2
    start = msys.energies(simulation.context)["total"]
    total, spring, dissipated = [], [], []
    for _ in range(1200):
        simulation.step(1)
        energies = msys.energies(simulation.context)
        total.append(energies["total"] + energies["tangential_spring"])
        spring.append(energies["tangential_spring"])
        dissipated.append(energies["dissipated_table_tangential"])
    total, spring = np.array(total), np.array(spring)
    assert spring.max() == pytest.approx(slip_energy, rel=1e-3)
    assert np.abs(total - start).max() < 3e-5 * 0.5 * MASS * v0**2
    assert np.abs(dissipated).max() < 5e-5 * slip_energy


@pytest.mark.parametrize("law", LAWS)
def test_the_table_friction_exerts_no_torque_about_the_vertical(law):
    """A sphere sliding on the table with spin (8, -5, 60) rad/s: the friction acts at the contact point directly
    below the centre, ``tau = (-a z) x F`` with F horizontal, whose analytic z component is zero: omega_z stays
    60 rad/s to
    round-off (1e-12) while the horizontal spin and the velocity change (no twisting resistance in the laws)."""
    assembly, terms, integrator = resting_sphere([0.02, -0.01, 0.0], [8.0, -5.0, 60.0], law)
    msys, simulation = simulation_of(assembly, terms, 2e-6, integrator)
    _, v, spin = record(msys, simulation, 1000, every=100)
    assert np.abs(spin[:, 0, 2] - 60.0).max() < 1e-12 * 60.0
    assert abs(spin[-1, 0, 0] - 8.0) > 0.1 and abs(v[-1, 0, 0] - 0.02) > 1e-3          # the friction acted


@pytest.mark.parametrize("law", ["granular", "table_friction_custom"])
def test_a_small_dense_sphere_ends_rolling_at_five_sevenths_at_the_time_its_own_inertia_gives(law):
    """A 1.2 mm sphere of twice the density next to a 3 mm one (a polydisperse assembly, the per-sphere masses,
    radii and moments of inertia in the friction laws), sliding at 0.04 m/s on the table: the closed forms do not
    depend on the size (``I = (2/5) m a^2``), so it rolls at ``5 v0 / 7`` from ``t* = 2 v0 / (7 mu g)``, while it
    slides its speed falls as ``v0 - mu g t`` (1e-9 of v0: constant force; the granular law's half-step lag of its
    first step as in the sliding test above), and its rolling speed is reached to 1e-6 (4 ms after t*: the stick
    oscillation decayed). The big sphere, at rest and far away, stays at rest."""
    a_small, rho_small, v0, mu, dt = 1.2e-3, 2 * RHO, 0.04, 0.3, 1e-6
    m_small = 4 / 3 * math.pi * a_small**3 * rho_small
    k_small = 4 / 3 * E_STAR * math.sqrt(a_small)
    positions = [[0.0, 0.0, A - REST_OVERLAP], [0.05, 0.0, a_small - (m_small * G / k_small) ** (2 / 3)]]
    assembly = assembly_of(positions, [[0, 0, 0], [v0, 0, 0]], radii=[A, a_small], densities=[RHO, rho_small])
    terms = [Table(granular.table_hertz_constant(A, E, NU)), Gravity(G)]
    terms.append(granular.GranularContact(E, 0.5, mu, poisson_ratio=NU) if law == "granular"
                 else TableFriction(mu, granular.table_hertz_constant(A, E, NU)))
    msys, simulation = simulation_of(assembly, terms, dt, "native" if law == "granular" else "custom")
    t_star = 2 * v0 / (7 * mu * G)
    steps = int(0.9 * t_star / dt) // 100 * 100
    _, v, _ = record(msys, simulation, steps, every=100)
    t = np.arange(0, steps + 1, 100) * dt
    lag = np.where(t > 0, 0.5 * dt, 0.0) if law == "granular" else 0.0
    np.testing.assert_allclose(v[:, 1, 0], v0 - mu * G * (t - lag), atol=1e-9 * v0)
    simulation.step(int((t_star + 4e-3) / dt) - steps)
    state = msys.read_state(simulation.context)
    assert state.velocities[1, 0] == pytest.approx(5 * v0 / 7, abs=1e-6 * v0)
    assert state.velocities[1, 0] - a_small * state.angular_velocities[1, 1] == pytest.approx(0.0, abs=1e-6 * v0)
    assert np.abs(state.velocities[0]).max() < 1e-9 * v0


def test_the_tsuji_damping_of_unequal_spheres_gives_the_requested_restitution():
    """ContactDamping (the Tsuji form with omm_magnets.restitution's coefficient, on the CustomIntegrator) for a
    3 mm and a 1.5 mm sphere of twice the density at 0.2 m/s: the coefficient scales with the pair's own
    ``sqrt(m* k_ij)``, so the rebound is e = 0.5 as for equal spheres (2e-3: first order through the mid-step
    velocities, measured 9e-4 at 400 steps a contact)."""
    a_small, rho_small, v0 = 1.5e-3, 2 * RHO, 0.2
    m_small = 4 / 3 * math.pi * a_small**3 * rho_small
    m_star, r_star = MASS * m_small / (MASS + m_small), A * a_small / (A + a_small)
    dt = hertz_contact_time(m_star, r_star, v0) / 400
    assembly = assembly_of([[0.0, 0.0, 0.0], [A + a_small + 5 * dt * v0, 0.0, 0.0]], [[0, 0, 0], [-v0, 0, 0]],
                           radii=[A, a_small], densities=[RHO, rho_small])
    k = granular.pair_hertz_constant(A, E, NU)
    msys, simulation = simulation_of(assembly, [HertzContact(k), ContactDamping(0.5, k)], dt, "custom")
    _, v, _ = record(msys, simulation, 640, every=640)
    assert (v[-1, 1, 0] - v[-1, 0, 0]) / v0 == pytest.approx(0.5, rel=2e-3)


@pytest.mark.parametrize("restitution", [0.5, 0.8])
def test_a_damped_bounce_off_a_clamped_sphere_has_the_requested_restitution(restitution):
    """A clamped sphere is an infinite mass: the moving sphere's collision has ``m* = m``, and the DEM law's damping
    ``eta = d sqrt(m* F / delta)`` must take that m* for the scaled collision ``x'' = -x^{3/2} - d x^{1/4} x'`` to
    hold, whose restitution is e (tests/test_collision.py). It took ``m/2`` from the two masses (as LAMMPS's
    pair granular does for an atom merely left out of the integration, but not for one in ``fix freeze``), so the
    scaled damping was ``d / sqrt 2`` and an e = 0.5 asked came out 0.616 (the restitution of that equation, scipy
    here): fixed in the kernel (a pair with a clamped sphere takes the other's mass as m*). To 2e-3 (first order
    through the half-step velocities)."""
    d = lammps_damping(restitution) / math.sqrt(2)

    def rhs(_, y):
        x = max(y[0], 0.0)
        return [y[1], -x**1.5 - d * x**0.25 * y[1]]

    def separated(_, y):
        return y[0]
    separated.terminal, separated.direction = True, -1
    solution = solve_ivp(rhs, (0.0, 20.0), [0.0, 1.0], events=separated, rtol=1e-12, atol=1e-14, first_step=1e-6)
    old_law = -solution.y_events[0][0][1]
    v0 = 0.1
    dt = hertz_contact_time(MASS, A / 2, v0) / 400
    assembly = assembly_of([[0.0, 0.0, 0.0], [2 * A + 5 * dt * v0, 0.0, 0.0]], [[0, 0, 0], [-v0, 0, 0]],
                           clamped=(0,))
    terms = [HertzContact(granular.pair_hertz_constant(A, E, NU)),
             granular.GranularContact(E, restitution, 0.3, poisson_ratio=NU, table=False)]
    msys, simulation = simulation_of(assembly, terms, dt)
    _, v, _ = record(msys, simulation, 700, every=700)
    assert v[-1, 1, 0] / v0 == pytest.approx(restitution, rel=2e-3)
    assert abs(old_law - restitution) > 0.03                   # what the m/2 law gave is far outside that


@pytest.mark.parametrize("integrator", ["native", "custom"])
def test_table_friction_stops_a_small_slip_in_one_exact_impulse(integrator):
    """TableFriction's impulse is ``-min(mu N h, |s| / kappa) s_hat``, ``kappa = 7 / 2m``: a slip of 1e-7 m/s,
    far below what one step's friction can stop (``(7/2) mu g h`` = 2e-5 m/s), is stopped in the first step
    exactly: the sphere then rolls at the closed form ``v0 - (2/7) s`` (the centre takes 2/7 of the slip change,
    ``1/(m kappa)``), to round-off (1e-15 of v0)."""
    v0, slip = 0.02, 1e-7
    assembly, terms, _ = resting_sphere([v0, 0, 0], [0, (v0 - slip) / A, 0], "table_friction")
    msys, simulation = simulation_of(assembly, terms, 2e-6, integrator)
    simulation.step(1)
    state = msys.read_state(simulation.context)
    assert state.velocities[0, 0] - A * state.angular_velocities[0, 1] == pytest.approx(0.0, abs=1e-15 * v0)
    assert state.velocities[0, 0] == pytest.approx(v0 - 2 / 7 * slip, abs=1e-15 * v0)


def test_the_normal_restitution_of_an_oblique_spinning_impact_on_the_table_is_e():
    """e = 0.5, mu = 0.3, 0.1 m/s onto the table with 0.3 m/s along it and spin (40, -70, 20) rad/s: the table's
    normal is fixed, the tangential force has no normal component, so the normal rebound is ``e v_n`` whatever the
    sliding and spinning (2e-3: the damping on the half-step velocities, first order, as head-on), while the
    tangential motion did change."""
    v_n = 0.1
    dt = hertz_contact_time(MASS, A, v_n) / 400
    assembly = assembly_of([[0.0, 0.0, A + 5 * dt * v_n]], [[0.3, -0.1, -v_n]], [[40.0, -70.0, 20.0]])
    terms = [Table(granular.table_hertz_constant(A, E, NU)), granular.GranularContact(E, 0.5, 0.3, poisson_ratio=NU)]
    msys, simulation = simulation_of(assembly, terms, dt)
    simulation.step(700)
    state = msys.read_state(simulation.context)
    assert state.velocities[0, 2] == pytest.approx(0.5 * v_n, rel=2e-3)
    assert abs(state.velocities[0, 0] - 0.3) > 1e-3


def test_three_spheres_meeting_at_once_keep_momentum_and_energy():
    """A Newton's cradle of three equal spheres, the first thrown at the touching other two (Hertz only, e = 1):
    two contacts act at once and the Hertz chain does not pass the momentum on cleanly (no closed form for the
    final speeds), but momentum is conserved to 1e-12 (the pair forces cancel exactly) and the kinetic energy
    after the contacts equals the start's to 1e-5 (velocity Verlet's error through contacts of 400 steps)."""
    v0 = 0.1
    dt = hertz_contact_time(MASS / 2, A / 2, v0) / 400
    positions = [[-(2 * A + 5 * dt * v0), 0.0, 0.0], [0.0, 0.0, 0.0], [2 * A, 0.0, 0.0]]
    assembly = assembly_of(positions, [[v0, 0, 0], [0, 0, 0], [0, 0, 0]])
    msys, simulation = simulation_of(assembly, [HertzContact(granular.pair_hertz_constant(A, E, NU))], dt)
    _, v, _ = record(msys, simulation, 2000, every=20)
    assert np.abs(v.sum(axis=1) - [v0, 0, 0]).max() < 1e-12 * v0
    final = msys.energies(simulation.context)
    assert final["contact"] == 0.0                                      # all apart again
    assert final["kinetic"] == pytest.approx(0.5 * MASS * v0**2, rel=1e-5)
    assert v[-1, 2, 0] > 0.9 * v0 and 0 < v[-1, 1, 0] < 0.1 * v0 and v[-1, 0, 0] < 0   # passed on, not cleanly


@pytest.mark.parametrize("engine", ["native", "custom"])
@pytest.mark.parametrize("n", [3, 6])
def test_a_chain_of_magnets_rests_where_each_contact_carries_the_pull_across_it(n, engine):
    """N magnets head to tail along z (no gravity): contact c (between spheres c and c+1) carries the pull of every
    pair it separates, ``sum_{i <= c < j} 6 mu0 m^2 / (4 pi r_ij^4)``, with ``r_ij`` the sum of the centre
    distances between them; the N - 1 overlaps solving ``k delta_c^{3/2} = load_c`` (scipy's fsolve of those
    equations, written here) are the rest: there the package's net force on every sphere vanishes to 1e-8 of the
    nearest-neighbour pull (round-off of the sums; the compiled kernels and the custom forces alike), while the end
    contacts carry less than the middle one."""
    from scipy.optimize import fsolve
    moment = 1.195 * 4 / 3 * math.pi * A**3 / units.MU0
    pull = 6 * units.MU0 * moment**2 / (4 * math.pi)

    def loads(overlaps):
        gaps = 2 * A - np.asarray(overlaps)
        z = np.concatenate([[0.0], np.cumsum(gaps)])
        return np.array([sum(pull / (z[j] - z[i]) ** 4 for i in range(c + 1) for j in range(c + 1, n))
                         for c in range(n - 1)])
    guess = (loads(np.zeros(n - 1)) / K_PAIR) ** (2 / 3)
    overlaps = fsolve(lambda d: K_PAIR * np.abs(d) ** 1.5 - loads(d), guess, xtol=1e-14)
    z = np.concatenate([[0.0], np.cumsum(2 * A - overlaps)])
    positions = np.column_stack([np.zeros(n), np.zeros(n), z])
    forces, _ = static_forces(assembly_of(positions), [Dipoles(), HertzContact(granular.pair_hertz_constant(A, E, NU))],
                              engine)
    assert np.abs(forces).max() < 1e-8 * pull / (2 * A) ** 4
    if n > 3:
        assert overlaps[0] < overlaps[n // 2 - 1]


def test_two_magnets_lying_on_the_table_rest_where_table_and_contact_carry_weight_and_pull():
    """Two magnets head to tail along x lying on the table under gravity: each table contact carries its weight,
    ``delta_t = (m g / k_t)^{2/3}``, and the pair contact the dipole pull ``6 mu0 m^2 / (4 pi r^4)`` (brentq); the
    dipoles are horizontal, so the pull has no vertical part: there the net force on each sphere is zero to 1e-8
    of the pull (round-off)."""
    moment = 1.195 * 4 / 3 * math.pi * A**3 / units.MU0
    pull = lambda r: 6 * units.MU0 * moment**2 / (4 * math.pi * r**4)       # noqa: E731
    delta = brentq(lambda d: K_PAIR * d**1.5 - pull(2 * A - d), 1e-12, 1e-4, xtol=1e-22, rtol=1e-15)
    z = A - REST_OVERLAP
    positions = [[0.0, 0.0, z], [2 * A - delta, 0.0, z]]
    assembly = SphereAssembly(np.array(positions), np.tile([1.0, 0.0, 0.0], (2, 1)), A, 1.195, RHO,
                              allowed_overlap=0.02 * A)
    terms = [Dipoles(), HertzContact(granular.pair_hertz_constant(A, E, NU)),
             Table(granular.table_hertz_constant(A, E, NU)), Gravity(G)]
    forces, _ = static_forces(assembly, terms)
    assert np.abs(forces).max() < 1e-8 * pull(2 * A)


def test_a_head_on_impact_leaves_spins_about_the_line_of_centres_untouched():
    """Two spheres meeting head on, each spinning about the line of centres (40 and -25 rad/s): the contact
    point's relative velocity ``v_t - (a omega_i + a omega_j) x n`` has no part from spins along n, so no
    tangential force acts (the laws have no twisting resistance): the spins come out as they went in, to 1e-12,
    and the rebound is the head-on one (e = 0.5: 2e-3)."""
    v0 = 0.1
    dt = hertz_contact_time(MASS / 2, A / 2, v0) / 400
    assembly = assembly_of([[0.0, 0.0, 0.0], [2 * A + 5 * dt * v0, 0.0, 0.0]], [[v0 / 2, 0, 0], [-v0 / 2, 0, 0]],
                           [[40.0, 0, 0], [-25.0, 0, 0]])
    terms = [HertzContact(granular.pair_hertz_constant(A, E, NU)),
             granular.GranularContact(E, 0.5, 0.3, poisson_ratio=NU, table=False)]
    msys, simulation = simulation_of(assembly, terms, dt)
    simulation.step(700)
    state = msys.read_state(simulation.context)
    np.testing.assert_allclose(state.angular_velocities, [[40.0, 0, 0], [-25.0, 0, 0]], rtol=1e-12, atol=1e-12)
    assert (state.velocities[1, 0] - state.velocities[0, 0]) / v0 == pytest.approx(0.5, rel=2e-3)


@pytest.mark.parametrize("law", ["granular", "table_friction"])
def test_two_rolling_spheres_colliding_head_on_end_rolling_back_at_two_minus_five_e_sevenths(law):
    """Two spheres rolling towards each other on the table at 0.1 m/s meet head on (e = 0.5) and bounce back with
    their spins unchanged (the pair contact sees no tangential slip: the spins cancel there), then slide until the
    table's friction makes them roll again. About each sphere's table contact point the angular momentum
    ``I omega_y + m a v_x`` is changed only by the pair impulse ``J = -(1 + e) m v`` acting at the centres' height
    ``a``: ``(7/5) m a v + a J = (2/5 - e) m a v``, and rolling at the end, ``(7/5) m a v_f``, so
    ``v_f = (2 - 5e) v / 7`` (-0.0714 v here: they drift back slowly), for the granular law and for TableFriction
    with the Tsuji damping. 1e-2 of v: the pair impulse is ``(1 + e) m v`` only up to the table's friction acting
    during the pair contact, ``mu g t_c`` = 6e-3 of v here (measured: 4.1e-3 v off on the granular law, 2.4e-3 v
    on TableFriction); had the impact taken the spins away, it would be (5/7)(-e v) = -0.36 v."""
    v, e, mu, dt = 0.1, 0.5, 0.3, 2e-6
    z = A - REST_OVERLAP
    gap = 3e-5
    assembly = assembly_of([[-(A + gap / 2), 0.0, z], [A + gap / 2, 0.0, z]], [[v, 0, 0], [-v, 0, 0]],
                           [[0, v / A, 0], [0, -v / A, 0]])
    terms = [HertzContact(granular.pair_hertz_constant(A, E, NU)), Table(granular.table_hertz_constant(A, E, NU)),
             Gravity(G)]
    if law == "granular":
        terms.append(granular.GranularContact(E, e, mu, poisson_ratio=NU))
    else:
        k = granular.pair_hertz_constant(A, E, NU)
        terms += [TableFriction(mu, granular.table_hertz_constant(A, E, NU)), ContactDamping(e, k)]
    msys, simulation = simulation_of(assembly, terms, dt)
    t_star = 2 * (1 + e) * v / (7 * mu * G)
    simulation.step(int((t_star + 4e-3) / dt))
    state = msys.read_state(simulation.context)
    v_final = (2 - 5 * e) * v / 7
    np.testing.assert_allclose(state.velocities[:, 0], [v_final, -v_final], atol=1e-2 * v)
    np.testing.assert_allclose(state.velocities[:, 0] - A * state.angular_velocities[:, 1], 0.0, atol=1e-6 * v)


def test_a_sphere_rolling_down_an_incline_presses_it_with_m_g_cos_theta():
    """A sphere released on a 25-degree incline (a tilted wall with the granular law, mu = 0.5 > (2/7) tan theta:
    it rolls): the wall carries the normal part of the weight, ``m g cos theta``, so it stays at the overlap
    ``(m g cos theta / k)^{2/3}`` where it was put (the tangential force lies in the plane): the wall's energy stays
    ``(2/5) k delta^{5/2}`` to 1e-6 (the normal is not excited: round-off), while the sphere rolls down at
    ``(5/7) g sin theta`` (1e-3: the Mindlin spring's stick oscillation superposed on the start)."""
    theta = math.radians(25.0)
    normal = np.array([-math.sin(theta), 0.0, math.cos(theta)])
    delta = (MASS * G * math.cos(theta) / K_TABLE) ** (2 / 3)
    assembly = assembly_of([(A - delta) * normal + [0.0, 0.0, 0.05]])
    point = (0.0, 0.0, 0.05)
    terms = [Walls(planes=((*point, *normal),), stiffness=granular.table_hertz_constant(A, E, NU)), Gravity(G),
             granular.GranularContact(E, 0.5, 0.5, poisson_ratio=NU, table=False, walls=((*point, *normal, 0.5),))]
    msys, simulation = simulation_of(assembly, terms, 2e-6)
    downhill = np.array([-math.cos(theta), 0.0, -math.sin(theta)])
    speeds, times = [], []
    for k in range(1, 11):
        simulation.step(200)
        state = msys.read_state(simulation.context)
        speeds.append(state.velocities[0] @ downhill)
        times.append(k * 200 * 2e-6)
        assert msys.energies(simulation.context)["wall"] == pytest.approx(0.4 * K_TABLE * delta**2.5, rel=1e-6)
    acceleration = np.polyfit(times, speeds, 1)[0]
    assert acceleration == pytest.approx(5 / 7 * G * math.sin(theta), rel=1e-3)
