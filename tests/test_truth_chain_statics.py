"""The clamped chain's model (:mod:`omm_magnets.theory.chain_statics`) against truth that does not share its code:
the spring chain's energy written here from its docstring's sum, the constraint derivatives by central finite
differences, and the mirror symmetry of the dipolar chain's energy, actually applied. Natural units (lengths ``a``,
energies ``E0``)."""
from __future__ import annotations

import numpy as np
import pytest

from omm_magnets.theory.chain_statics import ChainModel, SpringChainModel, chain_state, coordinates_of


def _bent_state(n, seed):
    rng = np.random.default_rng(seed)
    return 0.2 * rng.standard_normal(2 * n - 3)


def test_spring_chain_energy_is_the_discrete_elastica_sum_and_its_gradient_the_central_difference():
    """:class:`SpringChainModel`'s energy against its docstring's sum written here,
    ``(kappa/2) [theta_1^2 + sum_l (theta_{l+1} - theta_l)^2 + theta_{N-1}^2 + sum_k (phi_k - (theta_k +
    theta_{k+1})/2)^2]`` with ``kappa = K/2`` (1e-13: rounding), and its gradient against a central finite
    difference of that energy (step 1e-6: a quadratic form, so exact up to rounding, 1e-8)."""
    n, stiffness = 9, 0.24
    model = SpringChainModel(n, stiffness)
    q = _bent_state(n, 3)
    theta, phi = q[: n - 1], q[n - 1:]

    def energy(q):
        theta, phi = q[: n - 1], q[n - 1:]
        bends = np.concatenate([[theta[0]], np.diff(theta), [-theta[-1]]])
        ties = phi - 0.5 * (theta[:-1] + theta[1:])
        return 0.5 * (stiffness / 2) * (np.sum(bends**2) + np.sum(ties**2))
    value, gradient = model.energy_gradient(q)
    assert value == pytest.approx(energy(q), rel=1e-13)
    assert len(theta) == n - 1 and len(phi) == n - 2
    h = 1e-6
    eye = np.eye(len(q))
    difference = np.array([(energy(q + h * e) - energy(q - h * e)) / (2 * h) for e in eye])
    assert gradient == pytest.approx(difference, abs=1e-8)


def test_clamp_constraint_derivatives_are_central_differences_of_the_end_position():
    """The clamp ``c(q) = (x_{N-1} - D, y_{N-1})`` of :class:`ChainModel`: its value is the last centre from
    :func:`chain_state` minus ``(D, 0)``, its Jacobian and Hessians are the central finite differences of that end
    position (step 1e-5: truncation ``h^2 ~ 1e-10`` of the O(1) derivatives, hence 1e-8)."""
    n, separation = 8, 11.5
    model = ChainModel(n)
    q = _bent_state(n, 5)

    def end(q):
        return chain_state(n, q)[0][-1]
    value, jac = model.clamp(q, separation)
    assert value == pytest.approx(end(q) - [separation, 0.0], abs=1e-13)
    h = 1e-5
    eye = np.eye(len(q))
    numeric_jac = np.array([(end(q + h * e) - end(q - h * e)) / (2 * h) for e in eye]).T
    assert jac == pytest.approx(numeric_jac, abs=1e-8)
    hx, hy = model.clamp_hessians(q)
    numeric_h = np.array([(model.clamp(q + h * e, separation)[1] - model.clamp(q - h * e, separation)[1]) / (2 * h)
                          for e in eye])                                  # (k, constraint, l)
    assert hx == pytest.approx(numeric_h[:, 0, :], abs=1e-8)
    assert hy == pytest.approx(numeric_h[:, 1, :], abs=1e-8)


def test_dipolar_chain_energy_is_mirror_symmetric():
    """Symmetry: reflecting the planar chain in its axis (``y -> -y``) maps every bond angle and dipole angle to
    its negative; the dipole energy, a sum of scalar products, is unchanged and its gradient in ``q`` changes
    sign. The mirrored state is built here by reflecting the centres and dipoles and reading ``q`` back with
    :func:`coordinates_of`, so the test also exercises that inverse. 1e-12: rounding."""
    n = 10
    model = ChainModel(n)
    q = _bent_state(n, 7)
    centres, phi = chain_state(n, q)
    mirrored_centres = centres * [1.0, -1.0]
    mirrored_dipoles = np.stack([np.cos(phi), -np.sin(phi)], axis=1)
    q_mirror = coordinates_of(mirrored_centres, mirrored_dipoles)
    assert q_mirror == pytest.approx(-q, abs=1e-12)
    energy, gradient = model.energy_gradient(q)
    energy_m, gradient_m = model.energy_gradient(q_mirror)
    assert energy_m == pytest.approx(energy, rel=1e-12)
    assert gradient_m == pytest.approx(-gradient, abs=1e-12)
