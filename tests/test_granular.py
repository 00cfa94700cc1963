"""Force-level tests of the granular Rayleigh functions (omm_magnets.granular).

Each force is evaluated alone on the Reference platform with the centres holding velocities, orientation particles
angular velocities and slots positions, exactly as the integrator's dissipative pass does. The checks: the energy is
the Rayleigh function of an independent numpy implementation; its forces and torques are its finite-difference
gradients; and its limits are Coulomb's law (sliding: force mu F_n against the slip; sticking: the impulse that
stops the slip in one step for zeta = 1), with momentum and angular momentum exchanged, not created.
"""
from __future__ import annotations

import numpy as np
import openmm
import pytest

from omm_magnets import granular

A = 3.0          # radius, mm
MASS = 0.85      # g
K = 2.0e3        # Hertz constant, N / mm^1.5 (soft; any value: the tests are algebraic)
DT = 1e-2        # ms
INERTIA = 0.4 * MASS * A**2


def evaluate(force, n, velocities, spins, positions, dt=DT):
    """(R, forces on centres, torques on orientation particles) of ``force`` for the given state."""
    system = openmm.System()
    for _ in range(3 * n):
        system.addParticle(1.0)
    system.addForce(force)
    context = openmm.Context(system, openmm.VerletIntegrator(1.0), openmm.Platform.getPlatformByName("Reference"))
    if "dt_friction" in context.getParameters():
        context.setParameter("dt_friction", dt)
    context.setPositions(np.concatenate([velocities, spins, positions]))
    state = context.getState(getEnergy=True, getForces=True)
    f = state.getForces(asNumpy=True)._value
    return state.getPotentialEnergy()._value, f[:n], f[n:2 * n]


def pair_state(overlap, rng):
    """Two spheres ``overlap`` mm into contact along a random normal, random velocities and spins."""
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    positions = np.array([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0] + (2 * A - overlap) * normal])
    return rng.normal(size=(2, 3)), rng.normal(size=(2, 3)), positions


def pair_reference(velocities, spins, positions, mu, relaxation=1.0, dt=DT):
    slip = granular.pair_slip(*velocities, *spins, *positions, A)
    overlap = max(0.0, 2 * A - np.linalg.norm(positions[1] - positions[0]))
    kappa = relaxation * granular.pair_mobility(np.linalg.norm(positions[1] - positions[0]), A, MASS)
    return float(granular.stick_slip_rayleigh(np.linalg.norm(slip), K * overlap**1.5, mu, kappa, dt)), slip


def pair_force(mu, relaxation=1.0):
    return granular.pair_friction_dissipation(2, A, K, mu, MASS, relaxation=relaxation)


def gradient(function, x, h=1e-6):
    """Central differences of a scalar function of an array."""
    x = np.array(x, float)
    result = np.zeros_like(x)
    for index in np.ndindex(x.shape):
        up, down = x.copy(), x.copy()
        up[index] += h
        down[index] -= h
        result[index] = (function(up) - function(down)) / (2 * h)
    return result


@pytest.mark.parametrize("seed, mu", [(0, 0.3), (1, 0.3), (2, 5.0), (3, 1e-3)])
def test_pair_friction_is_the_reference_rayleigh_function_and_its_gradient(seed, mu):
    rng = np.random.default_rng(seed)
    velocities, spins, positions = pair_state(0.05, rng)
    energy, forces, torques = evaluate(pair_force(mu), 2, velocities, spins, positions)
    reference, _ = pair_reference(velocities, spins, positions, mu)
    assert energy == pytest.approx(reference, rel=1e-10)
    # -dR/dv and -dR/domega by central differences of the numpy reference; h = 1e-6 on O(1) velocities leaves
    # a truncation error ~h^2 R''' and round-off ~1e-16 R / h: 1e-6 relative is well above both.
    dv = gradient(lambda v: pair_reference(v, spins, positions, mu)[0], velocities)
    dw = gradient(lambda w: pair_reference(velocities, w, positions, mu)[0], spins)
    scale = np.abs(dv).max()
    np.testing.assert_allclose(forces, -dv, atol=1e-6 * scale)
    np.testing.assert_allclose(torques, -dw, atol=1e-6 * scale * A)


def test_pair_friction_slides_at_mu_times_the_normal_load_against_the_slip():
    rng = np.random.default_rng(4)
    mu, overlap = 0.2, 0.04
    velocities, spins, positions = pair_state(overlap, rng)
    velocities *= 100.0            # far above the stick limit u_* = kappa mu F_n dt
    energy, forces, torques = evaluate(pair_force(mu), 2, velocities, spins, positions)
    _, slip = pair_reference(velocities, spins, positions, mu)
    normal_load = K * overlap**1.5
    assert np.linalg.norm(slip) > granular.PAIR_MOBILITY / MASS * mu * normal_load * DT * 1.1
    # Equal and opposite, magnitude mu F_n, along -u_t on j (the slip is j's contact point relative to i's).
    np.testing.assert_allclose(forces[0], -forces[1], atol=1e-12)
    np.testing.assert_allclose(forces[1], -mu * normal_load * slip / np.linalg.norm(slip), rtol=1e-10, atol=1e-12)
    # Torques are those of the contact forces at the contact point, the midpoint of the centres.
    half = 0.5 * (positions[1] - positions[0])
    np.testing.assert_allclose(torques[1], np.cross(-half, forces[1]), atol=1e-12)
    np.testing.assert_allclose(torques[0], np.cross(half, forces[0]), atol=1e-12)
    # Angular momentum about any point is exchanged, not created: sum of r x F + torques = 0.
    total = np.cross(positions[0], forces[0]) + np.cross(positions[1], forces[1]) + torques.sum(axis=0)
    np.testing.assert_allclose(total, 0.0, atol=1e-10 * np.abs(forces).max() * np.abs(positions).max())


def test_pair_friction_sticks_with_the_impulse_that_stops_the_slip_in_one_step():
    rng = np.random.default_rng(5)
    mu, overlap = 0.5, 0.1
    velocities, spins, positions = pair_state(overlap, rng)
    velocities *= 1e-3
    spins *= 1e-3
    _, forces, torques = evaluate(pair_force(mu), 2, velocities, spins, positions)
    _, slip = pair_reference(velocities, spins, positions, mu)
    assert np.linalg.norm(slip) < granular.PAIR_MOBILITY / MASS * mu * K * overlap**1.5 * DT
    # Apply the impulse dt F, dt tau with the true masses: the new slip is zero (to round-off).
    new_v = velocities + DT * forces / MASS
    new_w = spins + DT * torques / INERTIA
    new_slip = granular.pair_slip(*new_v, *new_w, *positions, A)
    assert np.linalg.norm(new_slip) < 1e-10 * np.linalg.norm(slip)


def test_relaxation_removes_one_zeta_th_of_the_slip_per_step():
    rng = np.random.default_rng(6)
    zeta = granular.DEFAULT_RELAXATION
    velocities, spins, positions = pair_state(0.1, rng)
    velocities *= 1e-4
    spins *= 1e-4
    _, forces, torques = evaluate(pair_force(0.5, relaxation=zeta), 2, velocities, spins, positions)
    slip = granular.pair_slip(*velocities, *spins, *positions, A)
    new_slip = granular.pair_slip(*(velocities + DT * forces / MASS), *(spins + DT * torques / INERTIA),
                                  *positions, A)
    np.testing.assert_allclose(new_slip, (1 - 1 / zeta) * slip, atol=1e-10 * np.linalg.norm(slip))


def test_no_friction_out_of_contact_nor_from_normal_relative_motion():
    rng = np.random.default_rng(7)
    velocities, spins, positions = pair_state(-0.01, rng)    # a gap: no normal load
    energy, forces, torques = evaluate(pair_force(0.5), 2, velocities, spins, positions)
    assert energy == 0 and np.all(forces == 0) and np.all(torques == 0)
    # In contact, but the spheres only approach along the normal without spin: no tangential force.
    _, _, positions = pair_state(0.05, rng)
    n_hat = (positions[1] - positions[0]) / np.linalg.norm(positions[1] - positions[0])
    energy, forces, _ = evaluate(pair_force(0.5), 2, np.array([n_hat, -n_hat]), np.zeros((2, 3)), positions)
    # Only round-off of the normal projection survives: slip ~ 1e-16 |v|, R ~ slip^2 / (kappa dt) ~ 1e-30.
    assert energy < 1e-25
    np.testing.assert_allclose(forces, 0.0, atol=1e-12)


def test_rolling_contact_of_two_spheres_has_no_slip():
    # Sphere j rolls on i: v_j = (r/2) (omega_i + omega_j) x n; no slip, no friction.
    positions = np.array([[0.0, 0.0, 0.0], [2 * A - 0.05, 0.0, 0.0]])
    spins = np.array([[0.0, 0.0, 0.3], [0.0, 0.0, 0.5]])
    v_j = 0.5 * positions[1, 0] * np.cross(spins.sum(axis=0), [1.0, 0.0, 0.0])
    velocities = np.array([[0.0, 0.0, 0.0], v_j])
    energy, forces, _ = evaluate(pair_force(0.5), 2, velocities, spins, positions)
    assert energy < 1e-25 and np.abs(forces).max() < 1e-12   # round-off only (see the test above)


def test_band_pairs_and_clamped_pairs():
    assert granular.band_pairs(5, 2) == [(0, 1), (0, 2), (1, 2), (1, 3), (2, 3), (2, 4), (3, 4)]
    force = granular.pair_friction_dissipation(4, A, K, 0.3, MASS, pairs=[(0, 1), (2, 3), (3, 2)], clamped=(2, 3))
    assert force.getNumBonds() == 1


@pytest.mark.parametrize("zeta", [1.0, granular.DEFAULT_RELAXATION])
def test_table_friction_with_zeta_one_is_the_engine_table_friction(zeta):
    from omm_magnets import forces

    rng = np.random.default_rng(8)
    n = 3
    positions = np.column_stack([rng.normal(size=(n, 2)) * 10, [A - 0.01, A - 0.002, A + 0.5]])
    scale = 0.01 if zeta == 1.0 else 1e-5     # zeta = 4 is compared in the sticking branch (slip << u_*)
    velocities, spins = rng.normal(size=(n, 3)) * scale, rng.normal(size=(n, 3)) * scale
    mine = evaluate(granular.table_friction_dissipation(n, A, K, 0.3, MASS, relaxation=zeta), n,
                    velocities, spins, positions)
    engine = evaluate(forces.table_friction_dissipation(n, A, K, 0.3, MASS), n, velocities, spins, positions)
    if zeta == 1.0:
        assert mine[0] == pytest.approx(engine[0], rel=1e-12)
        np.testing.assert_allclose(mine[1], engine[1], rtol=1e-12, atol=1e-15)
    else:   # sticking contacts: the impulse is 1/zeta of the full stick
        stuck = [0, 1]
        np.testing.assert_allclose(mine[1][stuck], engine[1][stuck] / zeta, rtol=1e-10)
    assert np.all(mine[1][2] == 0)     # the sphere off the table feels nothing


def test_table_damping_is_half_c_delta_quarter_vz_squared():
    n = 2
    positions = np.array([[0.0, 0.0, A - 0.02], [5.0, 0.0, A + 0.1]])
    velocities = np.array([[0.3, 0.1, -2.0], [0.0, 0.0, -2.0]])
    c = 7.0
    energy, forces, torques = evaluate(granular.table_damping_dissipation(n, A, c), n, velocities,
                                       np.zeros((n, 3)), positions)
    assert energy == pytest.approx(0.5 * c * 0.02**0.25 * 4.0, rel=1e-12)
    np.testing.assert_allclose(forces[0], [0, 0, -c * 0.02**0.25 * -2.0], rtol=1e-12)
    assert np.all(forces[1] == 0) and np.all(torques == 0)


def test_rolling_resistance_opposes_horizontal_spin_only():
    n = 1
    overlap = 0.05
    positions = np.array([[0.0, 0.0, A - overlap]])
    spins = np.array([[3.0, -4.0, 7.0]])           # sliding branch: large horizontal spin
    mu_r = 0.01
    energy, forces, torques = evaluate(
        granular.rolling_resistance_dissipation(n, A, K, mu_r, INERTIA), n, np.zeros((1, 3)), spins, positions)
    limit = mu_r * A * K * overlap**1.5
    np.testing.assert_allclose(torques[0], -limit * np.array([3.0, -4.0, 0.0]) / 5.0, rtol=1e-10)
    assert np.all(forces == 0)


def test_damping_coefficients_give_the_restitution_of_the_dimensionless_collision():
    from omm_magnets.restitution import restitution_from_damping

    for e in (0.3, 0.8):
        alpha = granular.table_damping_coefficient(e, MASS, K) / np.sqrt(MASS * K)
        assert restitution_from_damping(alpha) == pytest.approx(e, abs=1e-8)
        alpha = granular.pair_damping_coefficient(e, MASS, K) / np.sqrt(0.5 * MASS * K)
        assert restitution_from_damping(alpha) == pytest.approx(e, abs=1e-8)


def contact_mobility(centres, contacts):
    """Contact-space mobility G = J M^-1 J^T (tangential parts) of free spheres; a contact is (i, j) or (i, None)
    for the table. The slip of (i, j) is that of j's contact point relative to i's."""
    n = len(centres)

    def skew(x):
        return np.array([[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]])
    rows, kappas = [], []
    for i, j in contacts:
        n_hat = np.array([0.0, 0.0, -1.0]) if j is None else (centres[j] - centres[i]) / np.linalg.norm(
            centres[j] - centres[i])
        row = np.zeros((3, 6 * n))
        row[:, 6 * i:6 * i + 3] = -np.eye(3)             # -(v_i + omega_i x a n) = -v_i + a n x omega_i
        row[:, 6 * i + 3:6 * i + 6] = A * skew(n_hat)
        if j is not None:
            row[:, 6 * j:6 * j + 3] = np.eye(3)          # v_j + omega_j x (-a n) = v_j + a n x omega_j
            row[:, 6 * j + 3:6 * j + 6] = A * skew(n_hat)
        projector = np.eye(3) - np.outer(n_hat, n_hat)
        rows.append(projector @ row)
        kappas += [(granular.TABLE_MOBILITY if j is None else granular.PAIR_MOBILITY) / MASS] * 3
    jac = np.vstack(rows)
    inverse_mass = np.diag(np.tile([1 / MASS] * 3 + [1 / INERTIA] * 3, n))
    return jac @ inverse_mass @ jac.T, np.array(kappas)


def test_jacobi_step_is_unstable_at_zeta_one_and_stable_at_the_default_for_a_packed_raft_on_the_table():
    # A hexagonal raft of 7 spheres lying on the table (the worst case of the module docstring's bound: six
    # sphere contacts and the table on the centre sphere), every sphere free. The simultaneous stick impulses are
    # u <- (1 - G/kappa_e) u; stable iff the eigenvalues of G/kappa_e are below 2.
    angles = np.arange(6) * np.pi / 3
    centres = np.vstack([[0.0, 0.0, A], np.column_stack([2 * A * np.cos(angles), 2 * A * np.sin(angles),
                                                         np.full(6, A)])])
    contacts = [(0, k) for k in range(1, 7)] + [(k, k % 6 + 1) for k in range(1, 7)] + [(k, None) for k in range(7)]
    mobility, kappas = contact_mobility(centres, contacts)
    largest = {zeta: np.linalg.eigvalsh(mobility / np.sqrt(np.outer(kappas, kappas)) / zeta).max()
               for zeta in (1.0, granular.DEFAULT_RELAXATION)}
    assert largest[1.0] > 2.0
    # The Gershgorin bound of the docstring (7.4 / zeta) must hold, and the default must be stable.
    assert largest[granular.DEFAULT_RELAXATION] < 7.4 / granular.DEFAULT_RELAXATION < 2.0
