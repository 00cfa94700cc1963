"""Normal modes of the discrete magnetic ring (omm_magnets/theory/ring_modes.py) against independent checks."""
import json
import math

import numpy as np
import pytest

from omm_magnets import dipolar
from omm_magnets.theory import ring_modes as rm
from omm_magnets.cli import main as cli_main
from omm_magnets.units import SphereUnits


def _as_3d(positions, angles):
    return (np.c_[positions, np.zeros(len(angles))],
            np.c_[np.cos(angles), np.sin(angles), np.zeros(len(angles))])


def _reference_gradient(q, n):
    """dU/dq from omm_magnets.dipolar: minus forces (x, y) and minus z torques (dU/dphi = -tau_z)."""
    pos3, dir3 = _as_3d(q[: 2 * n].reshape(n, 2), q[2 * n:])
    return np.r_[-dipolar.dipole_forces(pos3, dir3)[:, :2].ravel(), -dipolar.dipole_torques(pos3, dir3)[:, 2]]


@pytest.fixture
def perturbed_ring():
    rng = np.random.default_rng(3)
    positions, angles, _ = rm.regular_ring(7)
    return positions + 0.1 * rng.standard_normal(positions.shape), angles + 0.3 * rng.standard_normal(7)


def test_natural_mass_and_inertia():
    # Mass unit E0 tau^2 / a^2 = (B^2 a^3/mu0)(a^2 mu0 rho/B^2)/a^2 = rho a^3, checked numerically in SI.
    units = SphereUnits(radius=3e-3, remanence=1.195, density=7500.0)
    mass_unit = units.energy * units.time**2 / units.length**2
    assert units.mass / mass_unit == pytest.approx(rm.SPHERE_MASS, rel=1e-13)        # float rounding only
    assert units.moment_of_inertia / (mass_unit * units.length**2) == pytest.approx(rm.SPHERE_INERTIA, rel=1e-13)


def test_continuum_constant_is_hoppe_with_paper_parameters():
    # pi^2 sqrt((3/5)(zeta(3)+1/6)) from Hoppe's formula with K_eff, rho_l = 2 pi rho a^2/3, R = N a/pi.
    assert rm.hoppe_omega_n2(2) == pytest.approx(rm.OMEGA_N2_CONTINUUM, rel=1e-14)   # same number, two routes
    assert rm.OMEGA_N2_CONTINUUM == pytest.approx(8.944, abs=5e-4)                   # the paper's 3 decimals


def test_energy_and_gradient_match_dipolar(perturbed_ring):
    positions, angles = perturbed_ring
    pos3, dir3 = _as_3d(positions, angles)
    n = len(angles)
    # Same sums, different code: agreement to rounding.
    assert rm.dipole_energy_2d(positions, angles) == pytest.approx(dipolar.dipole_energy(pos3, dir3), rel=1e-13)
    np.testing.assert_allclose(rm.dipole_gradient_2d(positions, angles),
                               _reference_gradient(np.r_[positions.ravel(), angles], n), atol=1e-13)


def test_hessian_matches_finite_differences_of_dipolar(perturbed_ring):
    positions, angles = perturbed_ring
    n = len(angles)
    q = np.r_[positions.ravel(), angles]
    h = 1e-5
    fd = np.array([(_reference_gradient(q + h * e, n) - _reference_gradient(q - h * e, n)) / (2 * h)
                   for e in np.eye(3 * n)])
    hess = rm.dipole_hessian_2d(positions, angles)
    # Central differences: error ~ h^2 |U'''| ~ 1e-9 relative to entries of order 1.
    np.testing.assert_allclose(hess, fd, atol=1e-7 * np.abs(hess).max())
    assert np.abs(hess - hess.T).max() < 1e-14 * np.abs(hess).max()


def test_hertz_hessian_matches_finite_differences():
    positions, _, _ = rm.regular_ring(6, spacing=1.99)
    positions = positions + 1e-3 * np.random.default_rng(1).standard_normal(positions.shape)
    k, h = 5e3, 1e-6
    q0 = positions.ravel()
    energy = lambda q: rm.hertz_energy(q.reshape(-1, 2), k)   # noqa: E731
    fd = np.empty((q0.size, q0.size))
    for a in range(q0.size):
        for b in range(q0.size):
            ea, eb = np.eye(q0.size)[a] * h, np.eye(q0.size)[b] * h
            fd[a, b] = (energy(q0 + ea + eb) - energy(q0 + ea - eb) - energy(q0 - ea + eb)
                        + energy(q0 - ea - eb)) / (4 * h * h)
    # Second differences of an energy ~1e-3 with h = 1e-6: rounding error ~ eps U / h^2 ~ 1e-7 of entries ~ 10.
    np.testing.assert_allclose(rm.hertz_hessian(positions, k), fd, atol=1e-5 * np.abs(fd).max())


def test_regular_ring_is_a_constrained_equilibrium():
    positions, angles, _ = rm.regular_ring(11)
    grad = rm.dipole_gradient_2d(positions, angles)
    jac = rm.constraint_jacobian(positions)
    lam, *_ = np.linalg.lstsq(jac.T, grad[:22], rcond=None)
    # Torques vanish and the forces are pure contact forces, equal at every contact (symmetry): rounding only.
    assert np.abs(grad[22:]).max() < 1e-13
    assert np.abs(jac.T @ lam - grad[:22]).max() < 1e-13
    assert np.ptp(lam) < 1e-13 and lam.min() > 0


def test_hertz_ring_is_an_equilibrium():
    k = 1e4
    s = rm.hertz_equilibrium_spacing(9, k)
    positions, angles, _ = rm.regular_ring(9, s)
    jac = rm.constraint_jacobian(positions)
    grad = rm.dipole_gradient_2d(positions, angles)
    grad[:18] -= jac.T @ np.full(9, k * (2 - s) ** 1.5)     # Hertz force pushes the bond apart
    assert np.abs(grad).max() < 1e-12                      # root found to 1e-15 in s


@pytest.mark.parametrize("contact", ["constraint", "hertz"])
@pytest.mark.parametrize("dipoles", ["free", "clamped"])
def test_three_zero_modes(contact, dipoles):
    ring = rm.ring_normal_modes(10, contact=contact, contact_stiffness=1e5 if contact == "hertz" else None,
                                dipoles=dipoles)
    rigid = ring.of_kind("rigid")
    assert len(rigid) == 3
    n2 = ring.mode(2).Omega
    # omega^2 of an exact symmetry is zero up to eps * |K| (|K| ~ k_H for Hertz): 1e-10 of the n = 2 omega^2.
    assert max(abs(m.Omega) for m in rigid) < 1e-5 * n2
    assert all(m.Omega > 0.5 * n2 for m in ring.modes if m.kind != "rigid")
    if contact == "constraint":
        # 3N coordinates - N contacts (- N clamped angles) = 3 rigid + (N - 3) bending (+ N tilt).
        assert len(ring.of_kind("bending")) == 7
        assert len(ring.of_kind("tilt")) == (10 if dipoles == "free" else 0)


def test_zero_modes_need_the_multiplier_term():
    # Without sum lambda_k d^2 g_k the projected Hessian is not the second variation on the constraint
    # manifold: the rigid rotation then costs energy.  This guards the sign and size of the lambda term.
    positions, angles, _ = rm.regular_ring(10)
    n = 10
    jac = rm.constraint_jacobian(positions)
    grad = rm.dipole_gradient_2d(positions, angles)
    lam, *_ = np.linalg.lstsq(jac.T, grad[: 2 * n], rcond=None)
    hess = rm.dipole_hessian_2d(positions, angles)
    rotation = np.r_[np.stack([-positions[:, 1], positions[:, 0]], axis=1).ravel(), np.ones(n)]
    assert abs(jac @ rotation[: 2 * n]).max() < 1e-12          # rotation is tangent to the manifold
    with_lambda = hess.copy()
    with_lambda[: 2 * n, : 2 * n] -= rm.constraint_curvature(positions, lam)
    assert abs(rotation @ with_lambda @ rotation) < 1e-10 * abs(rotation @ hess @ rotation)


@pytest.mark.parametrize("n_spheres", [8, 13, 20])
def test_n2_mode_is_cos_2theta(n_spheres):
    ring = rm.ring_normal_modes(n_spheres)
    mode = ring.mode(2)
    assert ring.modes[3] is mode                                   # lowest non-rigid mode
    _, _, theta = rm.regular_ring(n_spheres)
    radial = mode.displacement[:, 0] * np.cos(theta) + mode.displacement[:, 1] * np.sin(theta)
    basis = np.stack([np.cos(2 * theta), np.sin(2 * theta)], axis=1)
    coef, *_ = np.linalg.lstsq(basis, radial, rcond=None)
    # C_N symmetry makes each mode a single harmonic: the fit residual is rounding.
    assert np.linalg.norm(radial - basis @ coef) < 1e-10 * np.linalg.norm(radial)
    assert mode.purity > 1 - 1e-12


@pytest.mark.parametrize("n_spheres", [9, 12])
def test_degenerate_pairs(n_spheres):
    ring = rm.ring_normal_modes(n_spheres)
    for kind in ("bending", "tilt"):
        for harmonic in range(1 if kind == "tilt" else 2, (n_spheres + 1) // 2):
            omegas = [m.Omega for m in ring.modes if m.kind == kind and m.n == harmonic]
            # n and N - n are complex-conjugate irreps of C_N: exactly degenerate, to eigensolver rounding.
            assert len(omegas) == 2, (kind, harmonic, omegas)
            assert omegas[1] == pytest.approx(omegas[0], rel=1e-9)
    if n_spheres % 2 == 0:
        assert len([m for m in ring.modes if m.kind == "bending" and m.n == n_spheres // 2]) == 1


def test_hertz_converges_to_constraint():
    # Compressed ring of spacing s = 2 - delta0: a ring scaled by s/2 at fixed masses has Omega ~ s^{-5/2}
    # (K ~ s^-2, rho_l ~ 1/s, L ~ s), so Omega_hertz/Omega_constraint - 1 -> 2.5 delta0/2 as k -> infinity.
    # Only the moment of inertia does not scale (it is ~1 % of the kinetic energy at N = 20): 2 % tolerance.
    reference = rm.ring_normal_modes(20).Omega_N2
    shifts = []
    for k in (1e4, 1e5, 1e6):
        ring = rm.ring_normal_modes(20, contact="hertz", contact_stiffness=k)
        delta0 = 2.0 - ring.spacing
        shift = ring.Omega_N2 / reference - 1.0
        assert shift / (delta0 / 2.0) == pytest.approx(2.5, rel=0.02)
        # 3N = 3 rigid + (N - 3) bending + N tilt + N stretch (the constrained bond lengths, now springs).
        assert [len(ring.of_kind(kind)) for kind in ("rigid", "bending", "tilt", "stretch")] == [3, 17, 20, 20]
        shifts.append(shift)
    assert shifts[0] > shifts[1] > shifts[2] > 0


def test_clamped_dipoles_have_no_tilt():
    ring = rm.ring_normal_modes(10, dipoles="clamped")
    assert not ring.of_kind("tilt") and max(m.tilt_rms for m in ring.modes) < 1e-12


def test_rotational_inertia_matches_continuum_estimate():
    # Spin of the spheres following the tangent: omega drops by (1 + (I/mR^2)(n^2-1)^2/(n^2+1))^{-1/2}.
    # The clamped ring is exactly that; the estimate is leading order in 1/N^2, so 1e-4 at N = 40.
    with_spin = rm.ring_normal_modes(40, dipoles="clamped").Omega_N2
    without = rm.ring_normal_modes(40, dipoles="clamped", rotational_inertia=False).Omega_N2
    assert with_spin / without == pytest.approx(rm.rotational_inertia_factor(40), rel=1e-4)


def test_variants_order_at_moderate_n():
    v = rm.omega_n2_variants(20)
    # Every effect that the brief names slows the full model: free tilt and spin each lower the frequency.
    assert v["free_inertia"] < v["free_no_inertia"] < v["clamped_no_inertia"]
    assert v["free_inertia"] < v["clamped_inertia"] < v["clamped_no_inertia"]
    assert v["free_inertia"] < rm.OMEGA_N2_CONTINUUM


def test_large_n_trend_to_paper_value():
    ns = [20, 30, 40, 60, 80]
    values = [rm.ring_normal_modes(n).Omega_N2 for n in ns]
    assert all(np.diff(values) > 0) and values[-1] < rm.OMEGA_N2_CONTINUUM
    fit = rm.fit_large_n(ns, values, (0, 2, 4))
    # Three-term fit on N = 20..80: the omitted N^-6 term (c6 ~ 1e4) biases c0 by ~1e-5; 1e-4 tolerance.
    assert fit[0] == pytest.approx(rm.OMEGA_N2_CONTINUUM, rel=1e-4)
    # Discrete elastic ring (no magnetism) tends to the same constant: Hoppe's limit, independently.
    elastic = [rm.discrete_elastic_ring_modes(n).Omega_N2 for n in ns]
    assert rm.fit_large_n(ns, elastic, (0, 2, 4))[0] == pytest.approx(rm.OMEGA_N2_CONTINUUM, rel=1e-5)


def test_uniform_ring_stiffness_tends_to_keff():
    # Paper eq. 2.12: Delta U_N = K_eff pi^2 / N (1 + O(N^-2)); at N = 200 the correction is ~ 2.4/N^2 = 6e-5.
    assert rm.uniform_ring_stiffness(200) == pytest.approx(rm.K_EFF_NATURAL, rel=1e-4)


def test_cli_json(capsys):
    assert cli_main(["modes", "ring", "--n", "12", "--json", "--count", "4"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["Omega_N2"] == pytest.approx(rm.ring_normal_modes(12).Omega_N2, rel=1e-12)
    assert out["Omega_N2_continuum"] == pytest.approx(rm.OMEGA_N2_CONTINUUM)
    assert [m["n"] for m in out["modes"]] == [2, 2, 3, 3]
    units = SphereUnits(3e-3, 1.195, 7500.0)
    assert out["omega_rad_s"] == pytest.approx(out["Omega"] / units.time, rel=1e-12)
    assert out["zero_modes"]["count"] == 3


def test_cli_hertz_and_bad_input(capsys):
    assert cli_main(["modes", "ring", "--n", "10", "--contact", "hertz", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    k = rm.ndfeb_contact_stiffness_natural(3e-3, 1.195)
    assert out["contact_stiffness_natural"] == pytest.approx(k)
    assert math.isclose(out["Omega_N2"], rm.ring_normal_modes(10, "hertz", k).Omega_N2, rel_tol=1e-12)
    assert cli_main(["modes", "ring", "--n", "3"]) == 2
    assert "--n" in capsys.readouterr().err
