"""The clamped-clamped elastica solver against the closed form (elliptic integrals) and the virtual work."""
from __future__ import annotations

import math

import numpy as np
import pytest

from omm_magnets.errors import InputError
from omm_magnets.theory.elastica import EULER_CLAMPED, clamped_elastica, clamped_elastica_exact

COMPRESSIONS = (0.19, 0.56, 0.68, 0.80)   # figure 1 of the paper


@pytest.fixture(scope="module")
def shapes():
    return clamped_elastica(COMPRESSIONS)


def test_end_force_equals_the_closed_form(shapes):
    # solve_bvp at tol 1e-8 on 200 intervals: the force is good to ~1e-6 relative.
    for shape, compression in zip(shapes, COMPRESSIONS):
        exact, _ = clamped_elastica_exact(compression)
        assert shape.force == pytest.approx(exact, rel=1e-5)


def test_small_compression_is_euler_and_boundary_conditions_hold():
    (shape,) = clamped_elastica([1e-4])
    assert shape.force == pytest.approx(EULER_CLAMPED, rel=1e-3)   # P = 4 pi^2 (1 + dL/(2L) + ...): 1e-4 / 2
    for shape in clamped_elastica(COMPRESSIONS):
        assert shape.theta[0] == pytest.approx(0, abs=1e-9) and shape.theta[-1] == pytest.approx(0, abs=1e-9)
        assert shape.x[-1] == pytest.approx(1 - shape.compression, abs=1e-9)
        assert shape.y[-1] == pytest.approx(0, abs=1e-9)
        # the symmetric mode: mirror symmetric about s = 1/2
        np.testing.assert_allclose(shape.y, shape.y[::-1], atol=1e-6)


def test_force_is_the_derivative_of_the_bending_energy():
    # Virtual work: P = dE/d(dL). Central difference with h = 5e-3: truncation h^2 P''/(6 P) ~ 1e-5 relative;
    # the energy by the trapezoidal rule on 4001 points of the collocation solution (tol 1e-8): ~1e-6.
    c, h = 0.5, 5e-3
    low, mid, high = clamped_elastica([c - h, c, c + h], n_points=4001)
    derivative = (high.bending_energy() - low.bending_energy()) / (2 * h)
    assert derivative == pytest.approx(mid.force, rel=1e-4)


def test_bad_compression_names_the_parameter():
    for bad in (0.0, -0.1, 0.95, math.nan):
        with pytest.raises(InputError, match="compression"):
            clamped_elastica([bad])
