"""The clamped-clamped elastica solver against the closed form (elliptic integrals) and the virtual work."""
from __future__ import annotations

import math

import numpy as np
import pytest

from omm_magnets.errors import InputError
from omm_magnets.theory.elastica import (EULER_CLAMPED, MAX_COMPRESSION, clamped_elastica, clamped_elastica_exact,
                                         nearest_approach, self_contact_compression)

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


def test_nearest_approach_of_the_loop():
    # Points less than 0.25 L apart along the rod are excluded (their chords are ~0.2 L on this curve). At
    # dL/L = 0.5 the neck is wide open, so the minimum is such a chord; just below MAX_COMPRESSION the loop of a
    # thin rod has nearly closed (the neck is ~(MAX_COMPRESSION - c)^(1/2)-narrow: 5.5e-5 L at 1e-3 below).
    assert nearest_approach(0.5, 0.25) > 0.15
    assert nearest_approach(MAX_COMPRESSION - 1e-3, 0.25) < 1e-3


@pytest.mark.slow
def test_self_contact_compression_of_a_thick_rod():
    # A rod as thick as the chain of figure 1 (2a / L = 1/25) first touches itself near dL/L = 0.80; a thinner rod
    # later, towards MAX_COMPRESSION. At the returned compression the nearest approach is the thickness.
    thick = self_contact_compression(0.04)
    thin = self_contact_compression(0.005)
    assert 0.7 < thick < thin < MAX_COMPRESSION
    assert nearest_approach(thick, 0.08) == pytest.approx(0.04, abs=1e-4)
