"""The exact point-dipole sums of :mod:`omm_magnets.dipolar` (the reference every OpenMM force is checked against)
against truth that does not share their code: closed forms of a pair written here, central finite differences of
the energy, the symmetries and conservation laws of the pair interaction exercised on random configurations,
zeta-function limits of the long chain, and magpylib's field of a dipole.

Natural units throughout (length ``a``, energy ``E0``, ``k = mu0 |m|^2 / 4 pi = 4 pi / 9``)."""
from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest
from scipy.constants import mu_0
from scipy.spatial.transform import Rotation

from omm_magnets.dipolar import dipole_energy, dipole_fields, dipole_forces, dipole_torques
from omm_magnets.theory.constants import CHAIN_CONTACT_LOAD, INFINITE_CHAIN_ENERGY_PER_SPHERE

K = 4.0 * math.pi / 9.0


def random_cluster(seed, n=6):
    """``n`` centres at least 2.2 a apart in a cube of side 12 a and unit dipoles (rejection sampling)."""
    rng = np.random.default_rng(seed)
    centres = []
    while len(centres) < n:
        trial = rng.uniform(-6.0, 6.0, 3)
        if all(np.linalg.norm(trial - c) >= 2.2 for c in centres):
            centres.append(trial)
    m = rng.normal(size=(n, 3))
    return np.array(centres), m / np.linalg.norm(m, axis=1)[:, None]


# ----------------------------------------------------------------------------------------------- one pair
@pytest.mark.parametrize("m1, m2, closed_form", [
    ((1, 0, 0), (1, 0, 0), -2.0),     # head to tail along the axis: k (1 - 3) / r^3
    ((-1, 0, 0), (1, 0, 0), 2.0),     # head to head: k (-1 + 3) / r^3
    ((0, 0, 1), (0, 0, 1), 1.0),      # side by side, parallel: k / r^3
    ((0, 1, 0), (0, -1, 0), -1.0),    # side by side, antiparallel: -k / r^3
    ((1, 0, 0), (0, 1, 0), 0.0),      # T: both dot products vanish
])
def test_pair_energy_closed_forms_of_the_five_textbook_configurations(m1, m2, closed_form):
    """Two dipoles on the x axis, ``r`` apart: the closed forms ``c k / r^3`` worked out by hand from
    ``k [m1.m2 - 3 (m1.r^)(m2.r^)] / r^3`` (coefficient ``c`` in the parameter list)."""
    for r in (2.0, 3.7, 11.0):
        energy = dipole_energy([[0, 0, 0], [r, 0, 0]], [m1, m2])
        # rel 1e-14: a handful of float64 operations
        assert energy == pytest.approx(closed_form * K / r**3, rel=1e-14, abs=1e-15 * K / r**3)


def test_parallel_pair_energy_is_one_minus_three_cos_squared_and_vanishes_at_the_magic_angle():
    """Two parallel dipoles along z, the bond at polar angle theta: ``U = k (1 - 3 cos^2 theta) / r^3`` (closed
    form), zero at the magic angle ``arccos(1/sqrt 3)``, attractive inside the cone, repulsive outside."""
    r = 2.5
    theta = np.linspace(0.0, math.pi, 37)
    energies = np.array([dipole_energy([[0, 0, 0], [r * math.sin(t), 0, r * math.cos(t)]], [[0, 0, 1], [0, 0, 1]])
                         for t in theta])
    np.testing.assert_allclose(energies, K * (1 - 3 * np.cos(theta) ** 2) / r**3, rtol=0, atol=1e-15)  # round-off
    magic = math.acos(1 / math.sqrt(3))
    at_magic = dipole_energy([[0, 0, 0], [r * math.sin(magic), 0, r * math.cos(magic)]], [[0, 0, 1], [0, 0, 1]])
    assert abs(at_magic) < 1e-15                   # cos^2 = 1/3 to round-off


def test_pair_force_closed_form_on_the_axis_and_side_by_side():
    """Head to tail on the axis the pair attracts with ``6 k / r^4`` (``-dU/dr`` of ``-2k/r^3``); side by side
    and parallel it repels with ``3 k / r^4`` (of ``k / r^3``): closed forms differentiated by hand."""
    r = 2.3
    axial = dipole_forces([[0, 0, 0], [r, 0, 0]], [[1, 0, 0], [1, 0, 0]])
    np.testing.assert_allclose(axial[1], [-6 * K / r**4, 0, 0], rtol=1e-14, atol=1e-16)   # pulls j towards i
    side = dipole_forces([[0, 0, 0], [r, 0, 0]], [[0, 0, 1], [0, 0, 1]])
    np.testing.assert_allclose(side[1], [3 * K / r**4, 0, 0], rtol=1e-14, atol=1e-16)     # pushes j away


def test_pair_torque_closed_form_of_a_perpendicular_pair():
    """Dipole 1 along x at the origin, dipole 2 along y at (r, 0, 0): the field of 1 at 2 is ``2k x^ / r^3`` (on
    its axis) and the torque on 2 is ``m2 x B = -2k z^ / r^3``; the field of 2 at 1 is ``-k y^ / r^3`` (broadside)
    and the torque on 1 is ``-k z^ / r^3``. Closed forms; the sum is not zero: the pair force's moment makes up the
    rest (see the angular-momentum test)."""
    r = 3.0
    torques = dipole_torques([[0, 0, 0], [r, 0, 0]], [[1, 0, 0], [0, 1, 0]])
    np.testing.assert_allclose(torques, [[0, 0, -K / r**3], [0, 0, -2 * K / r**3]], rtol=1e-14, atol=1e-16)


# ------------------------------------------------------------------------------------ finite differences
@pytest.mark.parametrize("seed", [0, 1])
def test_forces_are_minus_the_central_difference_of_the_energy(seed):
    """``dipole_forces`` against ``-dU/dr_i`` by central differences of ``dipole_energy`` (step 1e-5 a)."""
    x, m = random_cluster(seed)
    forces = dipole_forces(x, m)
    h = 1e-5
    numeric = np.zeros_like(x)
    for i in range(len(x)):
        for c in range(3):
            plus, minus = x.copy(), x.copy()
            plus[i, c] += h
            minus[i, c] -= h
            numeric[i, c] = -(dipole_energy(plus, m) - dipole_energy(minus, m)) / (2 * h)
    # truncation h^2 U''' / 6 ~ 1e-10 |F| at r >= 2.2; round-off eps |U| / h ~ 1e-11
    np.testing.assert_allclose(forces, numeric, rtol=0, atol=1e-8 * np.abs(forces).max())


def test_fields_are_minus_the_gradient_of_the_energy_in_each_moment():
    """``dipole_fields`` (``k B_i``) against ``-dU/dm_i`` by central differences in the moment's components; the
    energy is linear in each ``m_i`` so the difference is exact up to round-off."""
    x, m = random_cluster(2)
    fields = dipole_fields(x, m)
    h = 1e-4
    numeric = np.zeros_like(m)
    for i in range(len(x)):
        for c in range(3):
            plus, minus = m.copy(), m.copy()
            plus[i, c] += h
            minus[i, c] -= h
            numeric[i, c] = -(dipole_energy(x, plus) - dipole_energy(x, minus)) / (2 * h)
    np.testing.assert_allclose(fields, numeric, rtol=0, atol=1e-10 * np.abs(fields).max())  # round-off / h


def test_torques_are_minus_the_derivative_of_the_energy_under_a_rotation_of_one_dipole():
    """``tau_i . n = -dU/d alpha`` for a rotation of ``m_i`` alone by ``alpha`` about ``n`` (Rodrigues' formula,
    exact rotation), by central differences with step 1e-5 rad."""
    x, m = random_cluster(3)
    torques = dipole_torques(x, m)
    h = 1e-5
    numeric = np.zeros_like(m)
    for i in range(len(x)):
        for c in range(3):
            turned = []
            for angle in (h, -h):
                rotated = m.copy()
                rotated[i] = Rotation.from_rotvec(angle * np.eye(3)[c]).apply(m[i])
                turned.append(dipole_energy(x, rotated))
            numeric[i, c] = -(turned[0] - turned[1]) / (2 * h)
    # truncation h^2 |tau| / 6 ~ 2e-11 |tau|; round-off eps |U| / h ~ 1e-11
    np.testing.assert_allclose(torques, numeric, rtol=0, atol=1e-8 * np.abs(torques).max())


# ------------------------------------------------------------------------------- conservation and symmetry
@pytest.mark.parametrize("seed", [4, 5, 6])
def test_newtons_third_law_the_dipole_forces_sum_to_zero(seed):
    """Internal forces: ``sum_i F_i = 0`` (total momentum is conserved); to round-off of the largest force."""
    x, m = random_cluster(seed, n=9)
    forces = dipole_forces(x, m)
    assert np.abs(forces.sum(axis=0)).max() < 1e-13 * np.abs(forces).max()


@pytest.mark.parametrize("seed", [7, 8])
def test_total_angular_momentum_is_conserved_torques_plus_moments_of_forces_vanish(seed):
    """The pair energy is invariant under a rigid rotation of centres and moments together, so the total torque
    about the origin, ``sum_i (r_i x F_i + tau_i)``, vanishes; neither part alone does (spin and orbit trade)."""
    x, m = random_cluster(seed, n=7)
    orbital = np.cross(x, dipole_forces(x, m)).sum(axis=0)
    spin = dipole_torques(x, m).sum(axis=0)
    scale = np.abs(spin).max()
    assert scale > 1e-3 and np.abs(orbital).max() > 1e-3          # both parts are there
    assert np.abs(orbital + spin).max() < 1e-12 * scale            # cancel to round-off


def test_energy_is_invariant_and_forces_and_torques_rotate_under_a_rotation_of_space():
    """``U(R r, R m) = U(r, m)``, ``F(R r, R m) = R F``, ``tau(R r, R m) = R tau`` for a random rotation (scipy) and a
    translation: the interaction is built of dot products of separations and moments."""
    x, m = random_cluster(9)
    rotation = Rotation.random(random_state=3)
    shift = np.array([3.0, -7.0, 1.5])
    xr, mr = rotation.apply(x) + shift, rotation.apply(m)
    assert dipole_energy(xr, mr) == pytest.approx(dipole_energy(x, m), rel=1e-13)   # round-off of the sum
    np.testing.assert_allclose(dipole_forces(xr, mr), rotation.apply(dipole_forces(x, m)), rtol=0,
                               atol=1e-13 * np.abs(dipole_forces(x, m)).max())
    np.testing.assert_allclose(dipole_torques(xr, mr), rotation.apply(dipole_torques(x, m)), rtol=0,
                               atol=1e-13 * np.abs(dipole_torques(x, m)).max())


def test_reversing_every_dipole_and_mirroring_space_leave_the_energy_unchanged():
    """``U`` is bilinear in the moments, so ``m -> -m`` (all at once) leaves it and the forces unchanged and flips
    the fields; a mirror applied to centres and moments alike (an orthogonal map of det -1) leaves it unchanged."""
    x, m = random_cluster(10)
    assert dipole_energy(x, -m) == pytest.approx(dipole_energy(x, m), rel=1e-14)
    np.testing.assert_allclose(dipole_forces(x, -m), dipole_forces(x, m), rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(dipole_fields(x, -m), -dipole_fields(x, m), rtol=1e-14, atol=1e-16)
    mirror = np.diag([1.0, -1.0, 1.0])
    assert dipole_energy(x @ mirror, m @ mirror) == pytest.approx(dipole_energy(x, m), rel=1e-13)


def test_energy_is_homogeneous_of_degree_minus_three_and_its_virial_is_three_u():
    """``U(lambda r) = lambda^-3 U(r)``, so by Euler's theorem ``sum_i r_i . F_i = -sum_i r_i . dU/dr_i = 3 U``
    (the virial of an inverse-cube interaction): two exact consequences of the ``1/r^3`` law."""
    x, m = random_cluster(11, n=8)
    energy = dipole_energy(x, m)
    for scale in (0.5, 1.7, 4.0):
        assert dipole_energy(scale * x, m) == pytest.approx(energy / scale**3, rel=1e-13)
    virial = float(np.sum(x * dipole_forces(x, m)))
    assert virial == pytest.approx(3.0 * energy, rel=1e-12)          # round-off of forces times |r| ~ 10


def test_energy_is_the_sum_of_pair_energies_and_minus_half_sum_m_dot_b():
    """Superposition: the all-pairs energy is the sum of the two-sphere energies (each written here by hand), and
    it is ``-(1/2) sum_i m_i . B_i`` with the field of the others at each sphere (per sphere as well)."""
    x, m = random_cluster(12, n=5)
    pairs = 0.0
    for i in range(5):
        for j in range(i + 1, 5):
            r = x[j] - x[i]
            d = np.linalg.norm(r)
            pairs += K * (m[i] @ m[j] / d**3 - 3 * (m[i] @ r) * (m[j] @ r) / d**5)
    assert dipole_energy(x, m) == pytest.approx(pairs, rel=1e-13)
    field_energy = -0.5 * np.einsum("ij,ij->i", m, dipole_fields(x, m))
    np.testing.assert_allclose(dipole_energy(x, m, per_sphere=True), field_energy, rtol=1e-13, atol=1e-16)


def test_ring_field_is_tangent_equal_at_every_sphere_and_gives_the_ring_energy():
    """Regular ring of N = 11 touching spheres with tangent dipoles: the mirror through a sphere's radius maps the
    ring onto itself with every dipole reversed, so the field at that sphere has no radial component; rotation
    makes it the same at every sphere; and ``-(1/2) N m.B`` is the ring's energy, eq. (2.13) written out here."""
    n = 11
    theta = 2 * np.pi * np.arange(n) / n
    radius = 1.0 / math.sin(math.pi / n)
    x = radius * np.stack([np.cos(theta), np.sin(theta), np.zeros(n)], axis=1)
    m = np.stack([-np.sin(theta), np.cos(theta), np.zeros(n)], axis=1)
    field = dipole_fields(x, m)
    radial = np.einsum("ij,ij->i", field, x / radius)
    tangential = np.einsum("ij,ij->i", field, m)
    assert np.abs(radial).max() < 1e-14 and np.abs(field[:, 2]).max() < 1e-16
    np.testing.assert_allclose(tangential, tangential[0], rtol=1e-13)
    y = np.pi * np.arange(1, n) / n
    eq_2_13 = -math.pi / 36 * n * math.sin(math.pi / n) ** 3 * np.sum((1 + np.cos(y) ** 2) / np.sin(y) ** 3)
    assert -0.5 * n * tangential[0] == pytest.approx(eq_2_13, rel=1e-13)
    assert np.abs(dipole_torques(x, m)).max() < 1e-14         # the field is along every dipole: no torque


# -------------------------------------------------------------------------------- the long chain's limits
def test_field_in_the_middle_of_a_long_chain_tends_to_k_zeta3_over_two():
    """Head-to-tail chain of 2 M + 1 touching spheres: the field at the middle one is ``2 sum_{j<=M} 2k/(2j)^3
    = (k/2) H_M^(3)`` and tends to ``(k/2) zeta(3)`` (mpmath); the missing tail is ``(k/2) zeta(3, M + 1)``."""
    half = 500
    z = 2.0 * np.arange(-half, half + 1)
    x = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1)
    m = np.tile([0.0, 0.0, 1.0], (len(z), 1))
    field = dipole_fields(x, m)[half]
    with mpmath.workdps(30):
        exact = K / 2 * (mpmath.zeta(3) - mpmath.zeta(3, half + 1))
    assert field[2] == pytest.approx(float(exact), rel=1e-13)        # float64 sum of 1000 terms
    assert abs(field[0]) + abs(field[1]) < 1e-16
    # the middle sphere's energy -(1/2) m.B against the package's infinite-chain constant -pi zeta(3)/9 (eq. 2.8):
    # above it by exactly the missing tail (k/4) zeta(3, M + 1) = 4e-7
    with mpmath.workdps(30):
        tail = float(K / 4 * mpmath.zeta(3, half + 1))
    assert -0.5 * field[2] - INFINITE_CHAIN_ENERGY_PER_SPHERE == pytest.approx(tail, rel=1e-6)  # 1e-13 of 1 E0


def test_chain_contact_load_is_the_pull_between_the_two_halves_of_a_long_chain():
    """The force with which the upper half of a straight head-to-tail chain of 2 M touching spheres pulls on the
    lower half, summed from ``dipole_forces``, against ``CHAIN_CONTACT_LOAD = (pi/6) zeta(3)`` of the infinite chain.

    Exact sum here: pairs ``d`` apart straddle the cut ``min(d, 2M - d)`` times, each pulling with ``6k/(2d)^4``, so
    ``F_M = (3k/8) sum_d min(d, 2M - d) d^-4``; the infinite chain has ``d`` straddling pairs for every ``d``,
    ``(3k/8) zeta(3) = (pi/6) zeta(3)``, and the finite one lacks at most ``(3k/8) d^-3`` for each ``d > M``: its
    deficit lies in ``(0, (3k/8) zeta(3, M + 1)]``."""
    half = 300
    z = 2.0 * np.arange(2 * half)
    x = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1)
    m = np.tile([0.0, 0.0, 1.0], (len(z), 1))
    pull = dipole_forces(x, m)[:half, 2].sum()           # force on the lower half, towards the upper (+z)
    d = np.arange(1, 2 * half, dtype=float)
    straddling = np.minimum(d, 2 * half - d)
    exact = float(np.sum(straddling * 6 * K / (2 * d) ** 4))
    assert pull == pytest.approx(exact, rel=1e-12)        # float64 sums of 600^2 / 2 pair forces
    with mpmath.workdps(30):
        bound = float(3 * K / 8 * mpmath.zeta(3, half + 1))  # the deficit's bound, 2.3e-6 of the load
    assert CHAIN_CONTACT_LOAD == pytest.approx(3 * K / 8 * float(mpmath.zeta(3)), rel=1e-15)
    assert 0 < CHAIN_CONTACT_LOAD - pull <= bound


def test_dipole_field_matches_magpylib():
    """The field at each sphere of a random cluster from ``dipole_fields`` against magpylib's field of the other
    spheres as uniformly magnetised balls (exactly point dipoles outside themselves), in SI.

    ``dipole_fields`` returns ``k B`` with ``k = mu0 |m|^2 / 4 pi`` in E0 a^3, so ``B = (dipole_fields / k) *
    (mu0 |m| / 4 pi) / a^3`` and ``|m| = 4 pi a^3 B_r / (3 mu0)``: ``B = dipole_fields * B_r / (3 k)``."""
    import magpylib as magpy     # a declared test dependency: missing, this fails rather than skips
    a, remanence = 3e-3, 1.195
    x, m = random_cluster(13, n=4)
    ours = dipole_fields(x, m) * remanence / (3 * K)
    for i in range(4):
        others = [magpy.magnet.Sphere(diameter=2 * a, polarization=remanence * m[j], position=x[j] * a)
                  for j in range(4) if j != i]
        theirs = magpy.getB(others, x[i] * a, sumup=True)
        # magpylib's closed-form sphere field in float64: agreement to round-off of the largest field
        np.testing.assert_allclose(ours[i], theirs, rtol=1e-10, atol=1e-10 * np.abs(theirs).max())


# ------------------------------------------------------------------------------ the pair tensor and Maxwell
def test_pair_energy_lies_between_minus_and_plus_two_k_over_r_cubed():
    """``U = (k/r^3) m_1^T (I - 3 r^ r^T) m_2`` and the tensor's eigenvalues are ``1, 1, -2``: for unit moments
    ``|U| <= 2k/r^3``, the bounds reached head to tail (-) and head to head (+); 2000 random pairs stay inside."""
    rng = np.random.default_rng(14)
    r = 2.7
    bound = 2 * K / r**3
    separations = rng.normal(size=(2000, 3))
    separations *= r / np.linalg.norm(separations, axis=1)[:, None]
    moments = rng.normal(size=(2000, 2, 3))
    moments /= np.linalg.norm(moments, axis=2)[..., None]
    energies = np.array([dipole_energy([[0, 0, 0], d], m) for d, m in zip(separations, moments)])
    assert np.abs(energies).max() <= bound * (1 + 1e-14)
    d_hat = separations[0] / r
    assert dipole_energy([[0, 0, 0], separations[0]], [d_hat, d_hat]) == pytest.approx(-bound, rel=1e-14)
    assert dipole_energy([[0, 0, 0], separations[0]], [-d_hat, d_hat]) == pytest.approx(bound, rel=1e-14)


def test_pair_tensor_is_traceless_the_orientational_average_vanishes():
    """``tr(I - 3 r^ r^T) = 0``: for any separation the energies of the three pairs ``m_1 = m_2 = e_x, e_y, e_z``
    sum to zero, so a dipole averaged over all orientations (or three orthogonal ones) feels no mean energy."""
    rng = np.random.default_rng(15)
    for _ in range(20):
        d = rng.normal(size=3) * 3 + np.array([3.0, 0, 0])
        total = sum(dipole_energy([[0, 0, 0], d], [e, e]) for e in np.eye(3))
        assert abs(total) < 1e-14 * K / np.linalg.norm(d) ** 3       # three terms of size k/r^3: round-off


def test_dipole_field_is_divergence_free_and_curl_free_away_from_the_spheres():
    """Maxwell in vacuum: the field of the others at a probe (a sphere of zero moment, which adds nothing) has
    ``div B = 0`` and ``curl B = 0`` (a gradient of ``1/r^2`` potentials); by central differences of
    ``dipole_fields`` in the probe's position, step 1e-4 a, against the field's own gradient scale ``|B| / r``."""
    x, m = random_cluster(16, n=5)
    probe = np.array([0.3, -0.4, 0.2])
    while np.linalg.norm(x - probe, axis=1).min() < 2.0:
        probe += 0.7
    h = 1e-4
    jacobian = np.zeros((3, 3))                          # d B_a / d x_b
    for b in range(3):
        fields = []
        for sign in (1, -1):
            shifted = probe + sign * h * np.eye(3)[b]
            fields.append(dipole_fields(np.vstack([x, shifted]), np.vstack([m, np.zeros(3)]))[-1])
        jacobian[:, b] = (fields[0] - fields[1]) / (2 * h)
    scale = np.abs(jacobian).max()
    assert scale > 1e-3
    # truncation h^2 B''' / 6 ~ 1e-9 of the gradient at distance >= 2; round-off eps |B| / h ~ 1e-12
    assert abs(np.trace(jacobian)) < 1e-7 * scale
    assert np.abs(jacobian - jacobian.T).max() < 1e-7 * scale


def test_each_pair_energy_is_bilinear_in_its_two_moments():
    """For moments of their own sizes ``s_i m^_i`` (polydisperse spheres) the pair energy is
    ``s_1 s_2 U(m^_1, m^_2)``, and it is additive in either moment: ``U(m_1 + m_1', m_2) = U(m_1, m_2) +
    U(m_1', m_2)``: the interaction is a bilinear form."""
    x, m = random_cluster(17, n=2)
    other = np.random.default_rng(18).normal(size=3)
    base = dipole_energy(x, m)
    assert dipole_energy(x, m * [[2.5], [0.3]]) == pytest.approx(0.75 * base, rel=1e-14)
    summed = dipole_energy(x, [m[0] + other, m[1]])
    assert summed == pytest.approx(base + dipole_energy(x, [other, m[1]]), rel=1e-13)


def test_forces_and_torques_on_a_cluster_match_magpylib():
    """Every sphere of a random cluster of four: the numpy reference's force and torque against magpylib's
    ``getFT`` on that sphere from the other three (uniformly magnetised balls, an independent code), in SI:
    forces in ``E0/a = B_r^2 a^2 / mu0``, torques in ``E0``."""
    import magpylib as magpy     # a declared test dependency: missing, this fails rather than skips
    a, remanence = 3e-3, 1.195
    x, m = random_cluster(19, n=4)
    e0 = remanence**2 * a**3 / mu_0
    forces, torques = dipole_forces(x, m) * e0 / a, dipole_torques(x, m) * e0
    balls = [magpy.magnet.Sphere(diameter=2 * a, polarization=remanence * m[j], position=x[j] * a) for j in range(4)]
    for i in range(4):
        force, torque = magpy.getFT([balls[j] for j in range(4) if j != i], balls[i], eps=1e-5 * a)
        assert force.shape == (3, 3)                  # one row per source: their sum is the force on ball i
        force, torque = force.sum(axis=0), torque.sum(axis=0)
        # magpylib differentiates its field by central differences with step 1e-5 a: 1e-6 relative
        np.testing.assert_allclose(forces[i], force, rtol=1e-6, atol=1e-6 * np.abs(forces).max())
        np.testing.assert_allclose(torques[i], torque, rtol=1e-6, atol=1e-6 * np.abs(torques).max())


def test_energy_of_a_dipole_moved_through_the_others_field_is_harmonic_earnshaw():
    """Each component of a vacuum field is harmonic, so the energy ``-m . B(r)`` of a dipole of fixed orientation
    moved through the field of fixed others has zero Laplacian in its position: no stable point (Earnshaw). The
    trace of the position Hessian by central differences of ``dipole_energy`` (step 1e-3 a) vanishes, though its
    eigenvalues do not."""
    x, m = random_cluster(23, n=5)
    h = 1e-3
    hessian = np.zeros((3, 3))
    for a in range(3):
        for b in range(3):
            values = []
            for sa, sb in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                moved = x.copy()
                moved[0] += h * (sa * np.eye(3)[a] + sb * np.eye(3)[b])
                values.append(sa * sb * dipole_energy(moved, m))
            hessian[a, b] = sum(values) / (4 * h * h)
    scale = np.abs(np.linalg.eigvalsh(hessian)).max()
    assert scale > 1e-4
    # truncation h^2 U'''' ~ 1e-7 of the curvature at distance >= 2.2; round-off eps |U| / h^2 ~ 1e-10
    assert abs(np.trace(hessian)) < 1e-5 * scale


def test_far_field_of_a_cluster_is_that_of_its_total_moment():
    """Multipole expansion: far from a compact cluster its field is the point dipole of the total moment
    ``M = sum m_i`` with a relative correction ``O(d / R)`` (d the cluster's size): the miss halves when the
    distance doubles (measured 0.138, 0.070, 0.035 at R = 100, 200, 400 a). Probes are spheres of zero moment."""
    x, m = random_cluster(24, n=6)
    x -= x.mean(axis=0)
    direction = np.array([0.3, -0.5, 0.81])
    direction /= np.linalg.norm(direction)
    misses = []
    for distance in (100.0, 200.0, 400.0):
        probe = distance * direction
        field = dipole_fields(np.vstack([x, probe]), np.vstack([m, np.zeros(3)]))[-1]
        total = m.sum(axis=0)
        point = K * (3 * (total @ direction) * direction - total) / distance**3
        misses.append(np.linalg.norm(field - point) / np.linalg.norm(point))
    assert misses[2] < 0.05
    # the next order, O((d/R)^2), changes the halving by ~1 % at R = 100
    assert misses[0] / misses[1] == pytest.approx(2.0, rel=0.03)
    assert misses[1] / misses[2] == pytest.approx(2.0, rel=0.015)


@pytest.mark.parametrize("n", [4, 6])
def test_ring_of_tangent_dipoles_has_no_multipole_below_order_n(n):
    """A regular ring of N tangent dipoles is a discrete toroid. Its scalar potential's multipole ``(l, m)`` is
    ``sum_i t_i . grad(r^l Y*_lm)(r_i)``; along the tangent ``grad`` is ``(1/rho) d/dphi``, which gives
    ``-i m rho^{l-1} Y*_lm(pi/2, 0) sum_i e^{-i m phi_i}``: zero unless ``m`` is a nonzero multiple of N, so the
    first multipole is ``l = N`` and the field falls as ``R^-(N+2)`` (a dipole's ``R^-3``), with a relative
    correction ``(rho/R)^2`` from ``l = N + 2``. The local exponent between 8 and 16 ring radii."""
    theta = 2 * np.pi * np.arange(n) / n
    radius = 1.0 / math.sin(math.pi / n)
    ring = radius * np.stack([np.cos(theta), np.sin(theta), np.zeros(n)], axis=1)
    tangent = np.stack([-np.sin(theta), np.cos(theta), np.zeros(n)], axis=1)
    direction = np.array([0.3, -0.5, 0.81]) / np.linalg.norm([0.3, -0.5, 0.81])
    fields = [np.linalg.norm(dipole_fields(np.vstack([ring, d * radius * direction]),
                                           np.vstack([tangent, np.zeros(3)]))[-1]) for d in (8.0, 16.0)]
    assert abs(tangent.sum(axis=0)).max() < 1e-15                       # no total moment
    # measured 5.95 (N = 4) and 7.93 (N = 6): the (rho/R)^2 correction of the next multipole
    assert math.log2(fields[0] / fields[1]) == pytest.approx(n + 2, abs=0.1)


def test_ring_with_radial_dipoles_in_closed_form():
    """N touching spheres on a regular polygon with every dipole pointing outwards: a pair ``j`` steps apart is
    ``d = 2 R sin y`` apart (``y = pi j / N``, ``R = csc(pi/N)``) with ``r^_i . r^_j = cos 2y`` and
    ``(r^_i . d^)(r^_j . d^) = -sin^2 y``, so ``U = (pi/36) N sin^3(pi/N) sum_j (1 + sin^2 y) / sin^3 y`` (derived
    here; the tangent ring's eq. 2.13 has ``-(1 + cos^2 y)``). Radial dipoles repel: positive energy."""
    for n in (3, 8, 25):
        theta = 2 * np.pi * np.arange(n) / n
        radius = 1.0 / math.sin(math.pi / n)
        x = radius * np.stack([np.cos(theta), np.sin(theta), np.zeros(n)], axis=1)
        m = np.stack([np.cos(theta), np.sin(theta), np.zeros(n)], axis=1)
        y = np.pi * np.arange(1, n) / n
        closed = math.pi / 36 * n * math.sin(math.pi / n) ** 3 * np.sum((1 + np.sin(y) ** 2) / np.sin(y) ** 3)
        assert dipole_energy(x, m) == pytest.approx(closed, rel=1e-13) and closed > 0
