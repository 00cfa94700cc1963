r"""Reductions of a self-assembling-cylinder trajectory (paper section 4b): spheres wound, axis speed, chain
consumption, terminal velocity with an uncertainty, rolled/stalled, energy budget.

Every function takes plain arrays: ``positions`` ``(frames, n, 3)`` in m, ``times`` ``(frames,)`` in s, and the
scene's numbers (``radius`` a, ``n_seed`` P, ``n_per_turn`` N). Spheres ``0..P-1`` are the seed, ``P..n-1`` the
straight chain in order, the last one clamped.

*Wound* is decided by contacts, not height (the free chain arches and wanders; the cylinder drifts): chain sphere
``i`` is wound once it touches a sphere of an earlier turn, i.e. some sphere ``j <= i - 2`` (its chain neighbour
``i - 1`` does not count). On the chain it touches only ``i +- 1``; wound, it touches ``i - N`` and ``i - N - 1``.
Joining means a centre distance below ``2a (1 + 1e-4)``: loaded contacts are compressed; a sphere once wound stays wound until
it is more than 2 % of the diameter away (hysteresis for a sphere bouncing off for a moment).

The cylinder's speed is that of its axis: the horizontal speed of the centroid of the wound spheres, measured as
the arc length of its (smoothed) path, so that a cylinder that turns as it rolls is followed
(:func:`path_positions`); :func:`axis_positions` gives the projection on a fixed direction instead. The axis direction is measured from the spheres themselves: in the contact helix
``r_{k+N} - r_k`` and ``r_{k+N+1} - r_k`` are one axial step (about ``2 sin(60 deg)`` a) up the axis with
azimuthal parts that cancel over a turn, so their mean over the wound spheres is along the axis.

Terminal velocity: the speed is averaged over a *steady window* (by default from the moment a quarter of the chain
is wound until 90 % of the chain is wound or the run ends), as the slope of a straight-line fit of the axis
position; its uncertainty is half the difference of the slopes fitted on the window's two halves (a cylinder still
accelerating shows up there), combined with the fits' standard errors. Because the cylinder's mass grows, the speed
approaches its limit only as the seed's share of the mass falls; :func:`terminal_velocity` also extrapolates
``v^2`` linearly in ``1/(wound spheres)`` to an infinitely long cylinder (the energy balance
``d(M v^2)/dx = const`` gives exactly ``v^2 = v_inf^2 (1 - M_0/M)``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, asdict

import numpy as np

from omm_magnets.units import MU0

DEFAULT_CONTACT_TOLERANCE = 0.02


# ------------------------------------------------------------------------------------------------ contacts
def contact_matrix(positions, radius, tolerance=DEFAULT_CONTACT_TOLERANCE):
    """Boolean ``(frames, n, n)``: centres closer than ``2a (1 + tolerance)`` (diagonal False)."""
    x = np.asarray(positions, float)
    if x.ndim == 2:
        x = x[None]
    distance = np.linalg.norm(x[:, :, None, :] - x[:, None, :, :], axis=-1)
    touching = distance < 2.0 * radius * (1.0 + tolerance)
    index = np.arange(x.shape[1])
    touching[:, index, index] = False
    return touching


def contact_numbers(positions, radius, tolerance=DEFAULT_CONTACT_TOLERANCE):
    """Contacts of each sphere, ``(frames, n)``."""
    return contact_matrix(positions, radius, tolerance).sum(axis=-1)


JOIN_TOLERANCE = 1e-4


def wound_mask(positions, radius, n_seed, tolerance=JOIN_TOLERANCE, release_tolerance=None):
    """``(frames, n)``: seed spheres always True; chain sphere ``i`` becomes True when it touches some
    ``j <= i - 2`` (centre distance below ``2a (1 + tolerance)``; default 1e-4: touching, loaded contacts are compressed), and
    stays True until that distance exceeds ``2a (1 + release_tolerance)`` (default ``tolerance + 0.02``;
    hysteresis: a wound sphere bouncing off for a moment stays wound). The join tolerance must stay below the initial gap between the first chain sphere
    and the seed's previous turn (``CylinderGeometry.min_gap``: 6e-4 of the diameter at N = 16, 3e-4 at N = 20)."""
    x = np.asarray(positions, float)
    if x.ndim == 2:
        x = x[None]
    frames, n, _ = x.shape
    if release_tolerance is None:
        release_tolerance = tolerance + DEFAULT_CONTACT_TOLERANCE
    index = np.arange(n)
    earlier = index[None, :] <= index[:, None] - 2          # [i, j]: j <= i - 2
    wound = np.zeros((frames, n), bool)
    state = np.zeros(n, bool)
    for f in range(frames):
        distance = np.linalg.norm(x[f, :, None] - x[f, None], axis=-1)
        closest = np.where(earlier, distance, np.inf).min(axis=1)
        join = closest < 2.0 * radius * (1.0 + tolerance)
        keep = closest < 2.0 * radius * (1.0 + release_tolerance)
        state = join | (state & keep)
        state[:n_seed] = True
        wound[f] = state
    return wound


def wound_count(wound, gap=2):
    """Spheres in the cylinder per frame: the seed plus the chain wound *in sequence* from it, up to the last
    wound sphere before a run of more than ``gap`` unwound ones (a sphere or two knocked loose inside the cylinder
    does not cut it short; a stray touch far down the chain is not counted)."""
    wound = np.atleast_2d(np.asarray(wound, bool))
    counts = np.zeros(wound.shape[0], int)
    for f, row in enumerate(wound):
        front, misses = 0, 0
        for i, is_wound in enumerate(row):
            if is_wound:
                front, misses = i + 1, 0
            else:
                misses += 1
                if misses > gap:
                    break
        counts[f] = front
    return counts


# ------------------------------------------------------------------------------------------------- axis
def axis_directions(positions, count, n_per_turn):
    """Unit axis direction per frame from the wound spheres ``0..count-1`` (module docstring), horizontal part
    oriented along ``-y`` (the scene's initial orientation; the sign is a convention)."""
    x = np.asarray(positions, float)
    n = int(n_per_turn)
    result = np.zeros((x.shape[0], 3))
    for f in range(x.shape[0]):
        c = int(count[f])
        if c < n + 2:
            result[f] = np.nan
            continue
        k = np.arange(0, c - n - 1)
        step = (x[f, k + n] - x[f, k]) + (x[f, k + n + 1] - x[f, k])
        axis = step.mean(axis=0)
        axis /= np.linalg.norm(axis)
        if axis[1] > 0:
            axis = -axis
        result[f] = axis
    return result


def rolling_directions(axes):
    """Horizontal unit vectors perpendicular to the axes, oriented towards ``+x`` (the chain)."""
    axes = np.asarray(axes, float)
    rolling = np.cross(axes, [0.0, 0.0, 1.0])
    rolling[:, 2] = 0.0
    rolling /= np.linalg.norm(rolling, axis=1, keepdims=True)
    rolling *= np.sign(rolling[:, :1] + 1e-300)
    return rolling


def axis_positions(positions, count, n_per_turn, rolling=None):
    """Position of the cylinder along its rolling direction, ``(frames,)`` m: the centroid of the wound spheres
    projected on the horizontal direction perpendicular to the axis. ``rolling`` fixes that direction (one vector
    for all frames); default: from the axis of each frame."""
    x = np.asarray(positions, float)
    count = np.asarray(count, int)
    centroids = np.array([x[f, :count[f]].mean(axis=0) for f in range(x.shape[0])])
    if rolling is None:
        directions = rolling_directions(axis_directions(x, count, n_per_turn))
    else:
        directions = np.broadcast_to(np.asarray(rolling, float), centroids.shape)
    return np.einsum("fi,fi->f", centroids, directions)


def path_positions(positions, count, smoothing=5):
    """Distance travelled by the cylinder, ``(frames,)`` m: the arc length of the horizontal path of the wound
    spheres' centroid (a moving average over ``smoothing`` frames first, so that rattling does not add length).
    Unlike :func:`axis_positions` with a fixed direction it follows a cylinder that turns as it rolls."""
    x = np.asarray(positions, float)
    count = np.asarray(count, int)
    centroids = np.array([x[f, :count[f], :2].mean(axis=0) for f in range(x.shape[0])])
    if smoothing > 1 and len(centroids) > smoothing:
        kernel = np.ones(smoothing) / smoothing
        padded = np.pad(centroids, ((smoothing // 2, smoothing - 1 - smoothing // 2), (0, 0)), mode="edge")
        centroids = np.column_stack([np.convolve(padded[:, k], kernel, mode="valid") for k in range(2)])
    steps = np.linalg.norm(np.diff(centroids, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def speed(times, values):
    """Time derivative by second-order finite differences (``numpy.gradient``)."""
    return np.gradient(np.asarray(values, float), np.asarray(times, float))


# ---------------------------------------------------------------------------------------- terminal velocity
@dataclass
class LineFit:
    slope: float
    slope_error: float
    intercept: float
    points: int


def line_fit(t, y) -> LineFit:
    """Least-squares straight line with the slope's standard error (residual-scaled)."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    if len(t) < 3:
        return LineFit(float("nan"), float("nan"), float("nan"), len(t))
    design = np.column_stack([t - t.mean(), np.ones_like(t)])
    coefficients, residual, *_ = np.linalg.lstsq(design, y, rcond=None)
    dof = max(len(t) - 2, 1)
    sigma2 = float(np.sum((y - design @ coefficients) ** 2) / dof)
    slope_error = math.sqrt(sigma2 / np.sum((t - t.mean()) ** 2))
    return LineFit(float(coefficients[0]), slope_error, float(coefficients[1] - coefficients[0] * t.mean()), len(t))


@dataclass
class TerminalVelocity:
    """Speed over the steady window and how it was obtained (SI)."""

    v_inf: float                  # slope of the axis position over the window, m/s
    v_inf_error: float            # half the two halves' difference and the fit errors, in quadrature
    first_half: float
    second_half: float
    consumption_speed: float      # 2a x (spheres wound per second) over the window, m/s
    consumption_speed_error: float
    v_inf_extrapolated: float | None   # sqrt of the v^2 vs 1/count extrapolation to an infinite cylinder
    window: tuple                 # (t_start, t_end), s
    window_counts: tuple          # wound spheres at the window's ends

    def as_dict(self) -> dict:
        return asdict(self)


#: A front that has not advanced for this many of its window's mean sphere times has stopped (steady_window).
STANDSTILL_SPHERES = 3.0


def steady_window(times, count, n_seed, n_chain, start_fraction=0.25, end_fraction=0.9):
    """``(i0, i1)`` frame indices of the steady window: from ``start_fraction`` of the chain wound to
    ``end_fraction`` (or the last frame), cut short at the front's first standstill: an advance after which the
    front does not advance again (or the record ends) for more than :data:`STANDSTILL_SPHERES` times the
    window's mean time per sphere ends the window there. ``None`` if the chain never reaches ``start_fraction``.

    Without the cut the window would average a cylinder's standstill into its rolling speed: a cylinder that stops
    short of ``end_fraction`` is kept running by the stop rule for at least its stall time, and one that stops and
    later winds a few more spheres at once (the chain's end near the clamp falling in) stretches the window over
    the pause; issue 20's sweep found both lowering V2 by up to 10x (docs/cylinder.md, "From the new model")."""
    times = np.asarray(times, float)
    wound_chain = np.asarray(count) - n_seed
    start = np.flatnonzero(wound_chain >= start_fraction * n_chain)
    if not len(start):
        return None
    i0 = int(start[0])
    end = np.flatnonzero(wound_chain >= end_fraction * n_chain)
    i1 = int(end[0]) if len(end) else len(times) - 1
    advances = [i0] + [int(i) for i in np.flatnonzero(np.diff(wound_chain[i0:i1 + 1]) > 0) + i0 + 1]
    last = advances[-1]
    if last > i0:
        per_sphere = (times[last] - times[i0]) / (wound_chain[last] - wound_chain[i0])
        for here, following in zip(advances, advances[1:] + [None]):
            until = times[following] if following is not None else times[i1]
            if until - times[here] > STANDSTILL_SPHERES * per_sphere and (following is not None or here < i1):
                i1 = here
                break
    if i1 - i0 < 6:
        return None
    return i0, i1


def terminal_velocity(times, axis_position, count, radius, n_seed, n_chain, window=None,
                      start_fraction=0.25, end_fraction=0.9) -> TerminalVelocity | None:
    """Terminal velocity from the steady window (module docstring); ``None`` if there is no such window."""
    times = np.asarray(times, float)
    window = window or steady_window(times, count, n_seed, n_chain, start_fraction, end_fraction)
    if window is None:
        return None
    i0, i1 = window
    t, s = times[i0:i1 + 1], np.asarray(axis_position, float)[i0:i1 + 1]
    c = np.asarray(count, float)[i0:i1 + 1]
    middle = len(t) // 2
    whole = line_fit(t, s)
    halves = line_fit(t[:middle + 1], s[:middle + 1]), line_fit(t[middle:], s[middle:])
    error = math.sqrt((0.5 * (halves[1].slope - halves[0].slope)) ** 2 + whole.slope_error**2)
    consumption = line_fit(t, 2.0 * radius * c)
    consumption_halves = line_fit(t[:middle + 1], 2 * radius * c[:middle + 1]), line_fit(t[middle:],
                                                                                       2 * radius * c[middle:])
    consumption_error = math.sqrt((0.5 * (consumption_halves[1].slope - consumption_halves[0].slope)) ** 2
                                  + consumption.slope_error**2)
    extrapolated = _extrapolate(t, s, c)
    return TerminalVelocity(whole.slope, error, halves[0].slope, halves[1].slope, consumption.slope,
                            consumption_error, extrapolated, (float(t[0]), float(t[-1])), (int(c[0]), int(c[-1])))


def _extrapolate(t, s, c, pieces=4):
    """``sqrt(A)`` of ``v^2 = A + B / count`` fitted to the speed of ``pieces`` consecutive parts of the window."""
    if len(t) < 4 * pieces:
        return None
    edges = np.linspace(0, len(t), pieces + 1).astype(int)
    v2, inverse = [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        fit = line_fit(t[lo:hi], s[lo:hi])
        v2.append(fit.slope**2)
        inverse.append(1.0 / np.mean(c[lo:hi]))
    slope, intercept = np.polyfit(inverse, v2, 1)
    return float(math.sqrt(intercept)) if intercept > 0 else None


# ------------------------------------------------------------------------------------------ rolled / stalled
def rolled(count, n_seed, n_per_turn) -> bool:
    """The cylinder rolled: it wound at least one full turn (``N`` spheres) of the chain."""
    return bool(np.max(count) - n_seed >= n_per_turn)


def stalled(times, count, stall_time, kinetic=None, rest_energy=None) -> bool:
    """No new sphere wound during the last ``stall_time`` seconds of the record (and the record is that long); with
    ``kinetic`` (J per frame) and ``rest_energy`` (J), also at rest (kinetic below ``rest_energy``) over the last
    quarter of it: the stop rule of ``runs/cylinder.py``."""
    times, count = np.asarray(times, float), np.asarray(count)
    if times[-1] - times[0] < stall_time:
        return False
    recent = times >= times[-1] - stall_time
    if not bool(np.max(count[recent]) <= count[recent][0]):
        return False
    if kinetic is None or rest_energy is None:
        return True
    resting = times >= times[-1] - 0.25 * stall_time
    return bool(np.all(np.asarray(kinetic, float)[resting] < rest_energy))


def reached_clamp(count, n_spheres, margin=2) -> bool:
    """The front is within ``margin`` spheres of the clamped end."""
    return bool(np.max(count) >= n_spheres - margin)


# ---------------------------------------------------------------------------------------------- energy budget
#: Energies of elastic deformation: the Hertz contacts, the table, the tangential springs of the DEM contact.
CONSERVATIVE_ELASTIC = ("contact", "table", "tangential_spring")


def energy_budget(energies: dict, dissipated: dict | None = None) -> dict:
    """Energy budget over time, J, each entry ``(frames,)``, relative to the first frame.

    Parameters
    ----------
    energies : dict of arrays
        ``dipole`` (required), ``kinetic_translational``, ``kinetic_rotational``, and any of ``gravity``,
        ``contact``, ``table``, ``field``.
    dissipated : dict of arrays, optional
        Cumulative energy removed by each dissipative mechanism (>= 0, J), e.g. from integrating each
        mechanism's power along the run.

    Returns ``magnetic_released`` (``U_dip(0) - U_dip(t)``), ``kinetic_translational``, ``kinetic_rotational``,
    ``potential_gravity``, ``elastic`` (contact + table, changes), ``dissipated_total`` (``E(0) - E(t)`` of the
    total energy), ``dissipated_<mechanism>``, ``unattributed`` (dissipated_total minus the mechanisms, if given)
    and ``closure``: ``released - (kinetic + gravity + elastic + field + dissipated_total)``, zero by construction
    when ``dissipated_total`` is taken from the energies; with mechanisms given, ``closure_mechanisms`` uses their
    sum instead, and ``closure_relative`` divides it by the larger of the magnetic energy released and the
    energy dissipated (their largest values over the run).
    """
    def delta(name):
        value = np.asarray(energies.get(name, 0.0), float)
        return value - (value[0] if value.ndim else value)

    released = -delta("dipole")
    kt, kr = delta("kinetic_translational"), delta("kinetic_rotational")
    gravity = delta("gravity")
    elastic = sum(delta(name) for name in CONSERVATIVE_ELASTIC)
    field = delta("field")
    stored = kt + kr + gravity + elastic + field
    # Every term per frame, also those of a scene without them (no gravity: the run's summary reads the last frame
    # of each; a missing term used to come out a scalar and be dropped).
    def frames(value):
        return np.broadcast_to(np.asarray(value, float), released.shape).copy()

    result = {
        "magnetic_released": released,
        "kinetic_translational": frames(kt),
        "kinetic_rotational": frames(kr),
        "potential_gravity": frames(gravity),
        "elastic": frames(elastic),
        "dissipated_total": frames(released - stored),
    }
    scale = max(float(np.max(np.abs(released))), float(np.max(np.abs(result["dissipated_total"])))) or 1.0
    if dissipated:
        total = np.zeros_like(released)
        for name, value in dissipated.items():
            value = np.asarray(value, float)
            result[f"dissipated_{name}"] = value
            total = total + value
        result["unattributed"] = result["dissipated_total"] - total
        result["closure_mechanisms"] = released - stored - total
        result["closure_relative"] = float(np.max(np.abs(result["closure_mechanisms"])) / scale)
    return result


def cumulative_work(times, power):
    """Trapezoidal cumulative integral of a sampled power, starting at 0 (J if power is in W)."""
    times, power = np.asarray(times, float), np.asarray(power, float)
    increments = 0.5 * (power[1:] + power[:-1]) * np.diff(times)
    return np.concatenate([[0.0], np.cumsum(increments)])


def v2_scaled(v_inf, remanence, density):
    """``v^2 mu0 rho / B^2``."""
    return float(v_inf) ** 2 * MU0 * density / remanence**2


def v2_line(ns, v2, errors=None, scale_errors=False) -> dict | None:
    r"""Least-squares line through the terminal speeds against ``N^-2``, the form of the paper's eq. 4.5:

    .. math:: V_2(N) = A + B N^{-2}, \qquad N_0 = \sqrt{-B / A} \quad (V_2(N_0) = 0: \text{the threshold}).

    ``ns`` seeds' spheres per turn, ``v2`` their ``v_inf^2 mu0 rho / B^2`` (dimensionless), ``errors`` their
    uncertainties (weights ``1/error^2``; a missing or non-positive one takes the largest of the others, the
    cautious choice; unweighted where none is given). The standard errors of ``A`` and ``B`` take the given errors
    as true; ``scale_errors`` scales them by the scatter about the line instead (``sqrt(chi^2/dof)``, from four
    points), as does an unweighted fit, which has no errors to take. Returns the intercept ``A``, slope ``B``,
    their standard errors, the zero crossing ``N_0`` (None unless ``A > 0 > B``) and the reduced chi^2 of the
    weighted fit; None below three points (a line through two says nothing of linearity).
    """
    x = np.asarray(ns, float) ** -2.0
    y = np.asarray(v2, float)
    if len(x) < 3:
        return None
    sigma = None if errors is None else np.array([np.nan if e is None else e for e in errors], float)
    if sigma is not None:
        known = np.isfinite(sigma) & (sigma > 0)
        sigma = np.where(known, sigma, np.max(sigma[known])) if known.any() else None
    weighted = sigma is not None
    w = 1.0 / sigma if weighted else np.ones_like(x)
    # from four points: with three, the one degree of freedom says little of the scatter
    scaled = len(x) > 3 and (scale_errors or not weighted)
    (slope, intercept), cov = np.polyfit(x, y, 1, w=w, cov=True if scaled else "unscaled")
    residual = (y - (intercept + slope * x)) * w
    return {"ns": [int(n) for n in ns], "intercept": float(intercept), "slope": float(slope),
            "intercept_error": float(math.sqrt(cov[1, 1])), "slope_error": float(math.sqrt(cov[0, 0])),
            "zero_crossing_n": float(math.sqrt(-slope / intercept)) if intercept > 0 > slope else None,
            "chi2_per_dof": float(np.sum(residual**2) / max(len(x) - 2, 1)), "weighted": bool(weighted)}
