r"""Coefficient of restitution of a damped Hertz contact.

With the normal force ``F = k delta^{3/2} + alpha sqrt(m* k) delta^{1/4} d(delta)/dt`` (Tsuji et al. 1992),
the scalings ``delta = (m* v0^2 / k)^{2/5} x`` and ``t = delta*/v0 tau`` give

.. math:: x'' = -x^{3/2} - \alpha\, x^{1/4} x', \qquad x(0) = 0,\ x'(0) = 1,

so the restitution ``e = -x'(tau_out)`` is a function of ``alpha`` alone, independent of impact speed.
This module integrates that equation once and inverts it.
"""
from __future__ import annotations

import functools

from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from .errors import require


def restitution_from_damping(alpha: float) -> float:
    """Restitution ``e`` of the dimensionless damped Hertz collision with damping ``alpha >= 0``."""
    def rhs(_, y):
        x, u = y
        xp = max(x, 0.0)
        return [u, -xp**1.5 - alpha * xp**0.25 * u]

    def separated(_, y):
        return y[0]
    separated.terminal = True
    separated.direction = -1
    # Start just inside contact: the x^{1/4} term is singular in its derivative at x = 0.
    solution = solve_ivp(rhs, (0.0, 50.0), [1e-12, 1.0], events=separated, rtol=1e-11, atol=1e-13)
    if not solution.t_events[0].size:   # overdamped: the spheres never separate
        return 0.0
    return float(-solution.y_events[0][0][1])


@functools.lru_cache(maxsize=64)
def damping_for_restitution(restitution: float) -> float:
    """``alpha`` such that :func:`restitution_from_damping` gives ``restitution`` (0 < e <= 1)."""
    require(0.0 < restitution <= 1.0, "restitution", "in (0, 1]", restitution)
    if restitution == 1.0:
        return 0.0
    return brentq(lambda a: restitution_from_damping(a) - restitution, 0.0, 20.0, xtol=1e-12)
