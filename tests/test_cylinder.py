"""The cylinder scene's geometry, theory and trajectory analysis, on constructed states with known answers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from omm_magnets.analysis import cylinder as analysis
from omm_magnets.systems import cylinder
from omm_magnets.systems.helix import contact_helix

A = 3e-3


# ------------------------------------------------------------------------------------------------ geometry
@pytest.mark.parametrize("n", [5, 7, 10, 16])
def test_geometry_touches_the_table_chain_and_helix_without_overlap(n):
    geometry = cylinder.cylinder_geometry(n)
    x, p, m = geometry.positions, geometry.n_seed, geometry.n_straight
    assert p == 3 * n and m == cylinder.DEFAULT_STRAIGHT and geometry.clamped == (p + m - 1,)
    # The lowest spheres rest on the table (z = a) and nothing is below it.
    assert x[:, 2].min() == pytest.approx(1.0, abs=1e-12)
    assert x[p - 1, 2] == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(x[p:, 2], 1.0, atol=1e-12)
    # Helix contacts k+-1, N, N+1 inside the seed; the chain touches the last seed sphere and itself.
    d = np.linalg.norm(np.diff(x, axis=0), axis=1)
    np.testing.assert_allclose(d, 2.0, atol=1e-9)
    for step in (n, n + 1):
        np.testing.assert_allclose(np.linalg.norm(x[step:p] - x[:p - step], axis=1), 2.0, atol=1e-9)
    # No overlap anywhere else (the geometry reports the smallest gap of the other pairs).
    assert geometry.min_gap >= 0
    # Dipoles: unit, along the chain, and along the helix tangent at the join (head to tail, no kink).
    np.testing.assert_allclose(np.linalg.norm(geometry.directions, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(geometry.directions[p:], [[1.0, 0.0, 0.0]] * m, atol=1e-12)
    np.testing.assert_allclose(geometry.directions[p - 1], [1.0, 0.0, 0.0], atol=1e-12)
    # The axis is horizontal, perpendicular to the radius of the last sphere, at height R + a.
    axis = geometry.axis_direction
    assert axis[2] == pytest.approx(0.0, abs=1e-12)
    helix = contact_helix(n)
    radial = x[:p] - geometry.axis_point
    radial -= np.outer(radial @ axis, axis)
    np.testing.assert_allclose(np.linalg.norm(radial, axis=1), helix.radius, atol=1e-9)
    # The tilt of the axis from -y is the helix pitch: the chain joins as the next turn.
    assert math.degrees(math.atan2(axis[0], -axis[1])) == pytest.approx(math.degrees(helix.tangent_pitch), abs=1e-9)


def test_geometry_rejects_a_seed_without_a_full_turn_of_contacts():
    from omm_magnets.errors import InputError

    with pytest.raises(InputError, match="seed"):
        cylinder.cylinder_geometry(8, n_seed=9)


# -------------------------------------------------------------------------------------------------- theory
def test_theory_reproduces_the_paper_threshold_and_exact_energetics():
    # eq. (4.5) vanishes at N_c = 6.17: negative at 6, positive at 7 (the paper's "N = 7")
    assert cylinder.paper_v2_scaled(6) < 0 < cylinder.paper_v2_scaled(7)
    zeta3 = 1.2020569031595942
    n_c = math.pi * math.sqrt((6 * zeta3 + 1) / (6 * 0.295 * zeta3))
    assert n_c == pytest.approx(cylinder.PAPER["critical_turn_theory"], abs=0.005)
    assert cylinder.paper_v2_scaled(n_c) == pytest.approx(0.0, abs=1e-12)
    # Linear in N^-2 with the paper's slope -pi^2 (6 zeta3 + 1) / 144.
    slope = (cylinder.paper_v2_scaled(10) - cylinder.paper_v2_scaled(20)) / (10**-2 - 20**-2)
    assert slope == pytest.approx(-math.pi**2 * (6 * zeta3 + 1) / 144, rel=1e-12)
    # The exact energetics' threshold (docs/energetics.md: 4.21)
    assert cylinder.exact_critical_turn() == pytest.approx(cylinder.EXACT_CRITICAL_TURN, abs=0.005)
    theory = cylinder.theory(10, 1.195, 7500.0)
    unit = 1.195 / math.sqrt(4e-7 * math.pi * 7500.0)
    assert theory["v_inf_paper_m_s"] == pytest.approx(unit * math.sqrt(theory["v2_scaled_paper"]))
    assert theory["v2_scaled_paper_efficiency"] < theory["v2_scaled_paper"] < theory["v2_scaled_exact_energetics"]


# ------------------------------------------------------------------------------------ synthetic trajectories
def rolled_frames(n, p, m, wound_per_frame):
    """Frames of the exact geometry with ``P + f`` spheres already wound at frame ``f`` (front at x = 2f a)."""
    frames = []
    for f in wound_per_frame:
        g = cylinder.cylinder_geometry(n, n_seed=p + f, n_straight=m - f)
        frames.append((g.positions + [2.0 * f, 0.0, 0.0]) * A)
    return np.array(frames), g


def test_wound_spheres_are_counted_by_contacts():
    n, p, m = 8, 24, 30
    counts = [0, 1, 2, 5, 9, 13]
    frames, _ = rolled_frames(n, p, m, counts)
    wound = analysis.wound_mask(frames, A, p)
    np.testing.assert_array_equal(analysis.wound_count(wound), np.array(counts) + p)
    # Contacts: a wound sphere deep in the cylinder has 6, a chain sphere 2, the clamp end 1.
    numbers = analysis.contact_numbers(frames[-1], A)[0]
    assert numbers[p] == 6 and numbers[-3] == 2 and numbers[-1] == 1


def test_a_lifted_chain_sphere_is_not_wound_and_a_stray_touch_does_not_advance_the_front():
    n, p, m = 8, 24, 30
    frames, _ = rolled_frames(n, p, m, [3])
    lifted = frames.copy()
    lifted[0, p + 10:, 2] += 5 * A           # the free chain arches far above the table: still not wound
    assert analysis.wound_count(analysis.wound_mask(lifted, A, p))[0] == p + 3
    stray = frames.copy()
    stray[0, p + 20] = stray[0, 5] + [0.0, 0.0, 2.0 * A]   # a far chain sphere touching the seed from above
    wound = analysis.wound_mask(stray, A, p)
    assert wound[0, p + 20] and analysis.wound_count(wound)[0] == p + 3
    # A sphere knocked loose inside the cylinder (up to two in a row) does not cut the count short.
    frames, _ = rolled_frames(n, p, m, [12])
    wound = analysis.wound_mask(frames, A, p)
    wound[0, p + 4] = wound[0, p + 5] = False
    assert analysis.wound_count(wound)[0] == p + 12
    wound[0, p + 6] = False
    assert analysis.wound_count(wound)[0] == p + 4


def test_axis_direction_and_speed_of_a_rolling_cylinder():
    n, p, m = 10, 30, 40
    counts = np.arange(0, 31)
    dt = 2e-3
    times = dt * counts
    frames, geometry = rolled_frames(n, p, m, counts)
    count = analysis.wound_count(analysis.wound_mask(frames, A, p))
    np.testing.assert_array_equal(count, p + counts)
    axes = analysis.axis_directions(frames, count, n)
    # The axis measured from the spheres is the geometry's to the accuracy of a helix of a few turns: the
    # azimuthal parts of r_{k+N} - r_k cancel over whole turns only, leaving O(R / (turns h)) ~ 1 degree.
    tilt = np.degrees(np.arccos(np.clip(axes @ geometry.axis_direction, -1, 1)))
    assert tilt.max() < 1.5
    # Front speed 2a per frame; the axis moves perpendicular to itself at 2a cos(psi) per frame.
    rolling = analysis.rolling_directions(geometry.axis_direction[None])[0]
    s = analysis.axis_positions(frames, count, n, rolling=rolling)
    velocity = analysis.terminal_velocity(times, s, count, A, p, m, window=(0, len(times) - 1))
    expected = 2 * A / dt * math.cos(contact_helix(n).tangent_pitch)
    # The centroid of an incomplete turn wobbles around the axis by up to ~R / P per sphere added: 2 %.
    assert velocity.v_inf == pytest.approx(expected, rel=0.02)
    assert velocity.consumption_speed == pytest.approx(2 * A / dt, rel=1e-12)
    assert velocity.consumption_speed_error < 1e-9


def test_terminal_velocity_of_a_steady_cylinder_and_the_extrapolation_of_an_accelerating_one():
    rng = np.random.default_rng(1)
    times = np.linspace(0, 0.1, 401)
    v = 1.3
    count = 20 + (v * times / (2 * A)).astype(int)
    s = v * times + rng.normal(scale=1e-6, size=times.shape)
    result = analysis.terminal_velocity(times, s, count, A, 20, 60)
    assert result.v_inf == pytest.approx(v, rel=1e-3)
    assert result.v_inf_error < 1e-3 * v
    assert result.consumption_speed == pytest.approx(v, rel=0.02)   # integer counts: +-1 sphere over the window
    # v^2 = v_inf^2 (1 - M0/M), M = M0 + x/(2a): the two halves differ and the extrapolation recovers v_inf.
    m0, v_inf = 20.0, 1.0
    x = np.linspace(0.0, 60 * 2 * A, 4001)
    mass = m0 + x / (2 * A)
    speed = v_inf * np.sqrt(1 - m0 / mass[1:])
    t = np.concatenate([[0.0], np.cumsum(np.diff(x) / speed)])
    count = (mass).astype(int)
    result = analysis.terminal_velocity(t, x, count, A, 20, 60)
    assert result.second_half > result.first_half
    assert result.v_inf_error > 0.5 * (result.second_half - result.first_half) * 0.99
    assert result.v_inf_extrapolated == pytest.approx(v_inf, rel=0.01)   # 4 piecewise slopes of a curve: 1 %


def test_the_steady_window_ends_where_the_front_last_advanced():
    # A cylinder rolls at v, winds 40 of the 60 chain spheres (short of the window's 90 %), then stands still for
    # the rest of the record (the stop rule's stall time): the window must end at the last advance, so the speed is
    # v, not v diluted by the standstill (ending at the last frame gives 0.28 v here).
    times = np.linspace(0, 0.2, 801)
    v = 2.6
    stop = 40 * 2 * A / v                    # 0.092 s: the 40th sphere wound, then at rest to 0.2 s
    s = v * np.minimum(times, stop)
    count = 20 + np.minimum((v * times / (2 * A)).astype(int), 40)
    i0, i1 = analysis.steady_window(times, count, 20, 60)
    assert count[i1] == count.max() and count[i1 - 1] < count.max()
    assert times[i1] <= stop + (times[1] - times[0])
    result = analysis.terminal_velocity(times, s, count, A, 20, 60)
    assert result.v_inf == pytest.approx(v, rel=1e-3)     # integer counts: the window ends within one sphere
    # The same cylinder stands still for 0.06 s, then winds 8 more spheres at once (the chain's end falling in)
    # and stands still again: the window still ends at the first standstill.
    late = times > stop + 0.06
    count_late = np.where(late, count + 8, count)
    s_late = np.where(late, s + 8 * 2 * A, s)
    i0_late, i1_late = analysis.steady_window(times, count_late, 20, 60)
    assert (i0_late, i1_late) == (i0, i1)
    assert analysis.terminal_velocity(times, s_late, count_late, A, 20, 60).v_inf == pytest.approx(v, rel=1e-3)


def test_rolled_stalled_and_reached_clamp():
    times = np.linspace(0, 1, 101)
    p, n = 30, 10
    stuck = np.full(101, p + 2)
    assert not analysis.rolled(stuck, p, n) and analysis.stalled(times, stuck, 0.3)
    rolling = p + (times * 50).astype(int)
    assert analysis.rolled(rolling, p, n) and not analysis.stalled(times, rolling, 0.3)
    assert not analysis.stalled(times[:20], stuck[:20], 0.3)     # too short a record to call it stalled
    assert analysis.reached_clamp(rolling, p + 51) and not analysis.reached_clamp(rolling, p + 60)
    assert analysis.steady_window(times, stuck, p, 80) is None


def test_energy_budget_of_a_scene_without_gravity_has_every_term_per_frame():
    # A gravity-free run records no gravity energy: the budget must still give a gravity term (zero) per frame,
    # and close: 1 J released, 0.25 J kinetic, the rest dissipated.
    t = np.linspace(0, 1, 11)
    energies = {"dipole": -t, "kinetic_translational": 0.25 * t, "kinetic_rotational": 0.0 * t}
    budget = analysis.energy_budget(energies)
    for name in ("magnetic_released", "kinetic_translational", "kinetic_rotational", "potential_gravity", "elastic",
                 "dissipated_total"):
        assert isinstance(budget[name], np.ndarray) and budget[name].shape == t.shape, name
    np.testing.assert_array_equal(budget["potential_gravity"], 0.0)
    np.testing.assert_allclose(budget["dissipated_total"], 0.75 * t, rtol=0, atol=1e-15)


def test_energy_budget_closes_and_attributes_the_dissipation():
    """Synthetic energies whose budget is known: the exact answer (2 J/s released, 1.2 J/s dissipated, split as
    given), closed to round-off."""
    t = np.linspace(0, 1, 11)
    dipole = -2.0 * t                  # 2 J released per second
    kinetic_t, kinetic_r = 0.5 * t, 0.2 * t
    gravity = 0.1 * t
    contact = 0.05 * np.sin(t)
    friction, damping = 0.6 * t, 0.6 * t - 0.05 * np.sin(t)   # 2 - 0.8 = 1.2 J/s, minus the stored contact energy
    budget = analysis.energy_budget(
        {"dipole": dipole, "kinetic_translational": kinetic_t, "kinetic_rotational": kinetic_r,
         "gravity": gravity, "contact": contact}, {"friction": friction, "damping": damping})
    np.testing.assert_allclose(budget["magnetic_released"], 2.0 * t)
    np.testing.assert_allclose(budget["dissipated_total"], friction + damping, atol=1e-15)
    np.testing.assert_allclose(budget["unattributed"], 0.0, atol=1e-15)
    assert budget["closure_relative"] < 1e-14
    assert analysis.cumulative_work(t, np.full_like(t, 3.0))[-1] == pytest.approx(3.0)
    assert analysis.v2_scaled(1.0, 1.195, 7500.0) == pytest.approx(4e-7 * math.pi * 7500 / 1.195**2)


def test_path_follows_a_cylinder_that_turns():
    """A quarter circle at constant speed: the path length is the closed-form arc, the fixed projection falls
    behind it."""
    # Centroids on a quarter circle of radius 0.1 m at constant speed: the path length grows at that speed while
    # the projection on the initial direction falls behind.
    frames = 200
    angle = np.linspace(0, np.pi / 2, frames)
    positions = np.zeros((frames, 3, 3))
    positions[:, :, 0] = (0.1 * np.sin(angle))[:, None]
    positions[:, :, 1] = (0.1 * (1 - np.cos(angle)))[:, None]
    path = analysis.path_positions(positions, np.full(frames, 3))
    # Away from the ends (where the moving average is padded) the smoothing shortens a curved path by ~ (the angle
    # of the smoothing window)^2 / 24 = 1e-5 here.
    step = 0.1 * np.pi / 2 / (frames - 1)
    assert path[150] - path[50] == pytest.approx(100 * step, rel=1e-4)
    assert analysis.axis_positions(positions, np.full(frames, 3), 8, rolling=[1.0, 0, 0])[-1] == pytest.approx(0.1)


@pytest.mark.parametrize("errors", [None, [1e-4, 2e-4, 1e-4, 3e-4, 1e-4]])
def test_v2_line_recovers_an_exact_line_and_its_zero_crossing(errors):
    """Exact samples of V2 = A + B N^-2: the fit is the exact answer, A, B and N_0 = sqrt(-B/A)."""
    from omm_magnets.analysis.cylinder import v2_line
    ns = [8, 10, 12, 14, 16]
    a, b = 0.003, -0.2                       # V2 = a + b N^-2 vanishes at N0 = sqrt(-b/a) = 8.165
    fit = v2_line(ns, [a + b / n**2 for n in ns], errors)
    assert fit["intercept"] == pytest.approx(a, rel=1e-10)     # exact data: round-off of a 5-point solve only
    assert fit["slope"] == pytest.approx(b, rel=1e-10)
    assert fit["zero_crossing_n"] == pytest.approx(math.sqrt(-b / a), rel=1e-10)
    assert fit["chi2_per_dof"] < 1e-20
    assert fit["weighted"] is (errors is not None)


def test_v2_line_needs_three_points_and_a_positive_intercept_for_a_threshold():
    """None below three points, no threshold where A < 0, and the weighted chi^2 of a point off the line against
    the sum written out by hand."""
    from omm_magnets.analysis.cylinder import v2_line
    assert v2_line([10, 12], [1e-3, 2e-3]) is None
    falling = v2_line([8, 10, 12], [-1e-3 + 0.01 / n**2 for n in (8, 10, 12)])   # A < 0: no N with V2 = 0 above
    assert falling["zero_crossing_n"] is None
    # a point off the line: the weighted chi^2 is its squared residual over its error, spread over 1 dof
    fit = v2_line([8, 10, 12], [0.0, 1e-3, 1.5e-3], [1e-4, 1e-4, 1e-4])
    residual = (np.array([0.0, 1e-3, 1.5e-3]) - (fit["intercept"] + fit["slope"] * np.array([8, 10, 12]) ** -2.0))
    assert fit["chi2_per_dof"] == pytest.approx(np.sum((residual / 1e-4) ** 2), rel=1e-12)


def test_v2_line_gives_a_missing_error_the_largest_known_one():
    from omm_magnets.analysis.cylinder import v2_line
    ns, v2 = [8, 10, 12, 14], [1e-4, 8e-4, 1.3e-3, 1.9e-3]
    filled = v2_line(ns, v2, [None, 1e-4, 2e-4, 1e-4])
    explicit = v2_line(ns, v2, [2e-4, 1e-4, 2e-4, 1e-4])
    assert filled == explicit


def test_v2_line_scaled_errors_are_the_unscaled_ones_times_the_scatter():
    # scale_errors: the standard errors from the scatter about the line, sqrt(chi^2/dof) times those the given
    # errors imply (numpy's cov=True), so the two fits agree on the line and differ only by that factor.
    from omm_magnets.analysis.cylinder import v2_line
    ns, v2, errors = [8, 10, 12, 14, 16], [1e-4, 9e-4, 1.2e-3, 1.9e-3, 2.2e-3], [1e-4, 1e-4, 2e-4, 1e-4, 1e-4]
    given, scaled = v2_line(ns, v2, errors), v2_line(ns, v2, errors, scale_errors=True)
    assert (scaled["intercept"], scaled["slope"]) == (given["intercept"], given["slope"])
    factor = math.sqrt(given["chi2_per_dof"])
    assert scaled["intercept_error"] == pytest.approx(factor * given["intercept_error"], rel=1e-10)
    assert scaled["slope_error"] == pytest.approx(factor * given["slope_error"], rel=1e-10)
