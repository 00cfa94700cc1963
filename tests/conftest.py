"""Shared fixtures: random non-overlapping dipole configurations, the test platforms."""
from __future__ import annotations

import numpy as np
import pytest

#: Platforms every engine test runs on (both double precision for the compound-bond forces).
DOUBLE_PLATFORMS = ("Reference", "CPU")


def _random_configuration(rng, n, low=-6.0, high=6.0, min_distance=2.2, unit=True):
    """``n`` centres uniform in the cube ``[low, high]^3`` no two closer than ``min_distance`` (rejection, natural
    units), and ``n`` random directions (unit vectors unless ``unit=False``)."""
    centres = []
    while len(centres) < n:
        trial = rng.uniform(low, high, 3)
        if all(np.linalg.norm(trial - c) >= min_distance for c in centres):
            centres.append(trial)
    directions = rng.normal(size=(n, 3))
    if unit:
        directions /= np.linalg.norm(directions, axis=1)[:, None]
    return np.array(centres), directions


@pytest.fixture(scope="session")
def random_configuration():
    """``random_configuration(rng, n, low, high, min_distance, unit)``: see :func:`_random_configuration`."""
    return _random_configuration
