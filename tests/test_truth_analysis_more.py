r"""More analysis reductions against answers known in closed form or by construction (a second file beside
tests/test_truth_analysis.py, which it does not repeat).

Ring descriptors of a ring in its n = 3 mode, ``r_k = R (1 + q cos 3 theta_k)`` at ``theta_k = 2 pi k / 12``: the
second moments hold ``r^2 e^{2 i theta}`` and the centroid ``r e^{i theta}``, whose harmonics ``e^{i m theta}`` are
``m = 2, 5, -1, 8, -4`` and ``1, 4, -2``; 12 divides none of them, so the centroid is 0 and ``S`` is isotropic,
exactly: the quadrupole is 0 and the aspect ratio 1 whatever ``q``.

Noise of the quadrupole: each tracked centre off by independent normal errors of sd ``sigma`` in x and y moves
``S_xx - S_yy`` by ``(2/N) sum_i (x_i dx_i - y_i dy_i)`` (the centroid's own error drops out: ``sum_i x_i = 0``) and
``2 S_xy`` by ``(2/N) sum_i (x_i dy_i + y_i dx_i)``, both of variance ``4 sigma^2 <r^2> / N``; over
``S_xx + S_yy = <r^2>`` the quadrupole's noise has the sd ``sigma_q = 2 sigma / sqrt(N <r^2>)``, whatever the axis it is
projected on. The Cramer-Rao bound of a cosine's frequency in white noise is then tests/test_truth_analysis.py's
``var(omega) = 24 sigma_q^2 / (A^2 F (F^2 - 1) dt^2)`` (``F`` frames ``dt`` apart).
"""
from __future__ import annotations

import math
import statistics

import numpy as np
import pytest
from scipy import integrate, stats

from omm_magnets.analysis import confinement, cylinder, ensemble, ring_frequency, ring_track
from omm_magnets.analysis.dissipation import dissipation_by_mechanism


def ring_of_mode(q, mode, radius=1.7, n=12, beta=0.0, centre=(0.3, -0.2)):
    """Centres ``(n, 2)`` of ``r = R (1 + q cos(mode (theta - beta)))`` at ``theta_k = 2 pi k / n``."""
    theta = 2 * np.pi * np.arange(n) / n
    r = radius * (1 + q * np.cos(mode * (theta - beta)))
    return np.column_stack([r * np.cos(theta), r * np.sin(theta)]) + np.asarray(centre)


def cramer_rao_sd(amplitude, sigma, samples, dt):
    """``sqrt(24 sigma^2 / (A^2 F (F^2 - 1) dt^2))``, rad/s (module docstring)."""
    return math.sqrt(24 * sigma**2 / (amplitude**2 * samples * (samples**2 - 1) * dt**2))


# ------------------------------------------------------------------------------------------- ring descriptors
@pytest.mark.parametrize("q", [0.05, -0.2, 0.4])
def test_a_ring_in_its_n3_mode_has_exactly_no_quadrupole(q):
    """The closed form of the module docstring: an n = 3 shape on 12 spheres has an isotropic second-moment tensor,
    so the quadrupole along any axis is 0 and the aspect ratio 1 (1e-13: round-off of 12 terms), and its n = 2 radial
    Fourier amplitude is 0 too (``r e^{-2i theta}`` has the harmonics ``-2, 1, -5``)."""
    frames = ring_of_mode(q, 3)[None]
    for beta in (0.0, 0.4, -1.2):
        assert abs(ring_frequency.quadrupole(frames, beta=beta)[0]) < 1e-13
        assert abs(ring_frequency.radial_fourier2(frames, beta=beta)[0]) < 1e-13
    assert ring_frequency.aspect_ratio(frames)[0] == pytest.approx(1.0, abs=1e-13)


@pytest.mark.parametrize("angle", [0.3, -1.9])
def test_the_quadrupole_is_unchanged_by_turning_scaling_and_moving_the_ring(angle):
    """Symmetry: a ring turned by ``alpha``, scaled by 37 and moved has, along the turned axis ``beta + alpha``, the
    quadrupole and Fourier amplitude it had along ``beta`` (1e-12: round-off); the pinch axis turns by ``alpha``
    (modulo pi)."""
    ring = ring_of_mode(0.12, 2, beta=0.25)
    rotation = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    moved = 37.0 * ring @ rotation.T + np.array([-5.0, 11.0])
    assert ring_frequency.quadrupole(moved[None], beta=0.25 + angle)[0] == pytest.approx(
        ring_frequency.quadrupole(ring[None], beta=0.25)[0], rel=1e-12)
    assert ring_frequency.radial_fourier2(moved[None], beta=0.25 + angle)[0] == pytest.approx(
        ring_frequency.radial_fourier2(ring[None], beta=0.25)[0], rel=1e-12)
    turned = ring_frequency.pinch_axis(moved) - ring_frequency.pinch_axis(ring)
    assert math.remainder(turned - angle, math.pi) == pytest.approx(0.0, abs=1e-12)


# --------------------------------------------------------------------------------------------- ring tracking
def tracked_ring(q_of_t, n, a, scale, centre_px=(640.0, 360.0)):
    """Frames (len(q_of_t), n, 2) in pixels of a touching ring of spheres of radius ``a`` (m) pinched by
    ``q(t)`` (the n = 2 shape), ``scale`` m per pixel."""
    radius_px = a / math.sin(math.pi / n) / scale
    return np.stack([ring_of_mode(q, 2, radius=radius_px, n=n, centre=centre_px) for q in q_of_t])


def test_a_tracked_ring_in_pixels_is_fitted_to_the_cramer_rao_bound_of_its_pixel_noise(tmp_path):
    """A synthetic video: N = 12 spheres of 3 mm, 20 um per pixel, 1000 frames/s, the ring breathing at 31 Hz with
    ``q0 = 0.02``; each tracked centre carries normal pixel noise of sd 0.3 px (the CSV's 6 digits round to 1e-3 px,
    1e-3 of that). ``assay_track`` reads the frames back through the CSV and fits the frequency: the error it reports
    equals the closed-form Cramer-Rao bound of the module docstring to 10 % (the residuals estimate the noise to
    ``1/sqrt(2F)`` = 2.5 %, the free decay and offset correlate weakly with omega over 25 periods; measured 0.98) and
    the fitted frequency is within 5 of those errors of the truth (measured 0.23); the time axis is
    ``frame / rate`` and the spacing ``2a`` (the chord ``2 R sin(pi/N)`` of the construction, within the pinch)."""
    n, a, scale, rate, omega, q0, sigma_px = 12, 3e-3, 2e-5, 1000.0, 2 * math.pi * 31.0, 0.02, 0.3
    frames = np.arange(800)
    rng = np.random.default_rng(29)
    pixels = tracked_ring(q0 * np.cos(omega * frames / rate + 0.6), n, a, scale)
    pixels = pixels + rng.normal(0.0, sigma_px, pixels.shape)
    path = ring_track.write_track_csv(tmp_path / "track.csv", frames, pixels)
    result = ring_track.assay_track(path, n, a, frame_rate=rate, scale=scale)
    np.testing.assert_allclose(result.track.time, frames / rate, rtol=1e-15)
    radius_px = a / math.sin(math.pi / n) / scale
    sigma_q = 2 * sigma_px / math.sqrt(n * radius_px**2)
    bound = cramer_rao_sd(q0, sigma_q, len(frames), 1 / rate)
    assert result.fit.omega_error == pytest.approx(bound, rel=0.1)
    assert abs(result.fit.omega - omega) < 5 * result.fit.omega_error
    assert result.spacing_over_2a == pytest.approx(1.0, abs=2e-2)     # 1 + q0 cos(...) at the nearest pair
    assert result.fit.residual_rms == pytest.approx(sigma_q, rel=0.1)


def write_timed_track(path, time, positions):
    """A tracked ring as ``time,sphere,x,y`` rows at full precision (``repr``: no rounding)."""
    rows = ["time,sphere,x,y"] + [f"{s!r},{k},{x!r},{y!r}" for s, frame in zip(time.tolist(), positions)
                                  for k, (x, y) in enumerate(frame.tolist())]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_a_damped_tracked_ring_gives_the_undamped_natural_frequency_and_b_scales_with_it(tmp_path):
    """A viscously damped mode ``q0 e^{-gamma t} cos(sqrt(w0^2 - gamma^2) t)`` (the exact solution of
    ``q'' + 2 gamma q' + w0^2 q = 0``), noise-free, in a file of times: the assay's natural frequency is ``w0``
    (2e-7: the quadrupole's ``-q^3/2`` term biases the fitted decay by ~1e-4, which enters ``w0`` times
    ``(gamma/w0)^2`` = 6e-4), and ``B``, proportional to the frequency at a fixed pinch (the dimensionless frequency
    ``omega a sqrt(mu0 rho) / B`` of a ring depends on N and eps alone: a scaling law), doubles exactly when the
    same track is played twice as fast (1e-6: the two fits converge onto the same quadrupole amplitude and brentq
    then inverts it alike, measured 4e-11)."""
    n, a, w0, gamma, q0 = 10, 3e-3, 2 * math.pi * 40.0, 6.0, 0.015
    t = np.arange(600) / 2000.0
    q = q0 * np.exp(-gamma * t) * np.cos(math.sqrt(w0**2 - gamma**2) * t + 0.2)
    positions = tracked_ring(q, n, a, 1.0, centre_px=(0.0, 0.0))
    slow = ring_track.assay_track(write_timed_track(tmp_path / "slow.csv", t, positions), n, a)
    fast = ring_track.assay_track(write_timed_track(tmp_path / "fast.csv", t / 2, positions), n, a)
    assert slow.natural_omega == pytest.approx(w0, rel=2e-7)
    assert fast.natural_omega == pytest.approx(2 * w0, rel=2e-7)
    assert fast.amplitude == pytest.approx(slow.amplitude, rel=1e-6)
    assert fast.assay.remanence == pytest.approx(2 * slow.assay.remanence, rel=1e-6)


def test_a_camera_sampling_a_sinusoid_misses_it_by_at_most_the_interpolation_bound():
    """``camera_frames`` interpolates linearly between the trajectory's frames: the error of linear interpolation
    of ``f`` over an interval ``h`` is at most ``h^2 max|f''| / 8`` (the closed-form remainder), here
    ``h^2 omega^2 A / 8`` for a centre moving as ``A sin(omega t)``; a camera rate incommensurate with the frames
    comes close to the bound (more than half of it) and never passes it (1e-12 of A: round-off)."""
    amplitude, omega = 2e-3, 2 * math.pi * 50.0
    t = np.linspace(0.0, 0.1, 201)
    h = t[1] - t[0]
    positions = np.stack([np.column_stack([amplitude * np.sin(omega * s + np.arange(3)), np.zeros(3)]) for s in t])
    frames, sampled = ring_track.camera_frames(t, positions, frame_rate=3137.7)
    exact = np.stack([np.column_stack([amplitude * np.sin(omega * k / 3137.7 + np.arange(3)), np.zeros(3)])
                      for k in frames])
    error = np.abs(sampled - exact).max()
    bound = h**2 * omega**2 * amplitude / 8
    assert error <= bound + 1e-12 * amplitude
    assert error > 0.5 * bound


# ----------------------------------------------------------------------------------------------- cylinder
def test_the_contacts_of_a_contact_helix_are_its_closed_form_chords():
    """Spheres on the exact contact helix (systems.helix, natural units a = 1): sphere i touches j where the
    closed-form chord ``d_m = sqrt(4 R^2 sin^2(m theta / 2) + m^2 h^2)`` of ``m = |i - j|`` is within the 2 % contact
    tolerance; that is ``m = 1, N, N + 1`` (d = 2) and no other m (the chords computed here), so an interior sphere
    has 6 contacts and the counts near the ends are those of the index arithmetic."""
    from omm_magnets.systems.helix import contact_helix, helix_positions
    for n_per_turn in (7, 12):
        helix = contact_helix(n_per_turn)
        count = 5 * n_per_turn
        chords = {m: math.sqrt(4 * helix.radius**2 * math.sin(m * helix.twist / 2) ** 2 + (m * helix.rise) ** 2)
                  for m in range(1, count)}
        touching = {m for m, d in chords.items() if d < 2 * 1.02}
        assert touching == {1, n_per_turn, n_per_turn + 1}
        expected = [sum(1 for j in range(count) if abs(i - j) in touching) for i in range(count)]
        counts = cylinder.contact_numbers(helix_positions(helix, count), 1.0)[0]
        np.testing.assert_array_equal(counts, expected)
        assert np.all(counts[n_per_turn + 1:-n_per_turn - 1] == 6)


def growing_helix(n_per_turn, n_seed, n_chain, wound_per_frame):
    """Frames of a cylinder winding its chain by construction: at frame f the first ``n_seed + w_f`` spheres lie on
    the contact helix and the rest run straight out, radially from the last helix sphere, touching only their
    chain neighbours (natural units, a = 1)."""
    from omm_magnets.systems.helix import contact_helix, helix_positions
    helix = contact_helix(n_per_turn)
    total = n_seed + n_chain
    on_helix = helix_positions(helix, total)
    frames = []
    for wound in wound_per_frame:
        last = n_seed + wound - 1
        outward = np.array([on_helix[last, 0], on_helix[last, 1], 0.0])
        outward /= np.linalg.norm(outward)
        straight = on_helix[last] + 2.0 * np.arange(1, total - last)[:, None] * outward
        frames.append(np.vstack([on_helix[:last + 1], straight]))
    return np.stack(frames)


def test_the_wound_count_of_a_cylinder_winding_by_construction_is_the_exact_answer():
    """A chain wound onto the contact helix one sphere a frame (``growing_helix``): the exact answer is known by
    construction, ``P + w_f`` spheres wound at frame f, since a helix sphere touches ``i - N`` and ``i - N - 1``
    exactly (d = 2) and a straight-chain sphere only its neighbours (d >= 2 sqrt(2) to the helix below it); the
    contact rule's count must be that, frame by frame."""
    n_per_turn, n_seed, n_chain = 8, 10, 30
    wound = np.array([0, 1, 2, 3, 5, 8, 8, 9, 13, 20])
    positions = growing_helix(n_per_turn, n_seed, n_chain, wound)
    mask = cylinder.wound_mask(positions, 1.0, n_seed)
    np.testing.assert_array_equal(cylinder.wound_count(mask), n_seed + wound)
    np.testing.assert_array_equal(mask.sum(axis=1), n_seed + wound)       # none of the straight part


def test_rolled_and_stalled_decide_the_exact_answer_of_a_constructed_winding():
    """The decisions on the constructed winding (exact answer by construction): it rolled once a full turn of N
    chain spheres is wound and not before; it stalled when no sphere was wound in the last ``stall_time`` (the
    record's frames inside it hold one count), and it has not when one is wound inside it (the counts from the
    contact rule on the constructed frames, times 1 ms apart)."""
    n_per_turn, n_seed, n_chain = 8, 10, 30
    times = 1e-3 * np.arange(12)
    before_turn = np.array([0, 1, 2, 3, 4, 5, 6, 7, 7, 7, 7, 7])
    count = cylinder.wound_count(cylinder.wound_mask(growing_helix(n_per_turn, n_seed, n_chain, before_turn), 1.0,
                                                      n_seed))
    assert not cylinder.rolled(count, n_seed, n_per_turn)
    # the last advance happens between the frames at 6 and 7 ms, 4 to 5 ms before the end at 11 ms
    assert cylinder.stalled(times, count, stall_time=3.5e-3)
    assert not cylinder.stalled(times, count, stall_time=5.5e-3)
    full_turn = before_turn.copy()
    full_turn[-1] = 8
    count = cylinder.wound_count(cylinder.wound_mask(growing_helix(n_per_turn, n_seed, n_chain, full_turn), 1.0,
                                                      n_seed))
    assert cylinder.rolled(count, n_seed, n_per_turn)
    assert not cylinder.stalled(times, count, stall_time=3.5e-3)


# the count is constant here, so the extrapolation in 1/count has nothing to fit (numpy says so; it is not asserted)
@pytest.mark.filterwarnings("ignore:Polyfit may be poorly conditioned")
def test_the_speed_of_a_helix_rolling_and_turning_is_its_drift_within_the_closed_form_bound():
    """A contact helix lying along ``-y`` (the scene's orientation) drifts along x at ``v`` while turning about its
    axis at ``Omega``: the centroid of its K spheres sits ``rho = R |sum_k e^{i k theta}| / K`` off the axis and goes
    round it, so the axis position is ``v t + rho cos(Omega t + alpha)``. Over whole turns the least-squares slope of
    that cosine is at most ``12 rho / (Omega T^2)`` (``int (t - T/2) cos(Omega t + alpha) dt = -(T/Omega) sin alpha``
    over ``T^3/12``): the terminal velocity must be ``v`` within it (and within the bound of half the record for each
    half); the axis found per frame is ``-y`` to the helix's closed-form residual."""
    from omm_magnets.systems.helix import contact_helix, helix_positions
    n_per_turn, count, a = 9, 40, 3e-3
    helix = contact_helix(n_per_turn)
    lying = helix_positions(helix, count)[:, [0, 2, 1]] * [1, -1, 1] * a            # the axis along -y
    v, spin, turns = 0.05, 2 * math.pi * 7.0, 3
    times = np.linspace(0.0, turns * 2 * math.pi / spin, 301)
    frames = []
    for s in times:
        c, d = math.cos(spin * s), math.sin(spin * s)
        turn = np.array([[c, 0, -d], [0, 1, 0], [d, 0, c]])            # about y
        frames.append(lying @ turn.T + [v * s, 0.0, 10 * a])
    frames = np.stack(frames)
    counts = np.full(len(times), count)
    axis = cylinder.axis_directions(frames, counts, n_per_turn)
    assert np.all(axis[:, 1] < -0.99)
    position = cylinder.axis_positions(frames, counts, n_per_turn, rolling=[1.0, 0.0, 0.0])
    rho = helix.radius * a * abs(np.exp(1j * helix.twist * np.arange(count)).sum()) / count
    result = cylinder.terminal_velocity(times, position, counts, a, count, 1, window=(0, len(times) - 1))
    duration = times[-1]
    assert abs(result.v_inf - v) <= 12 * rho / (spin * duration**2) * 1.02 + 1e-12   # 2 %: the sum for the integral
    assert abs(result.first_half - v) <= 12 * rho / (spin * (duration / 2) ** 2) * 1.05 + 1e-12


def damped_oscillator(t, mass=2e-3, stiffness=30.0, damping=0.01, x0=1e-3):
    """``x(t), v(t)`` of ``m x'' + c x' + k x = 0`` from rest at ``x0``: ``x = x0 e^{-g t}(cos w t + (g/w) sin w t)``,
    ``g = c/2m``, ``w = sqrt(k/m - g^2)``; ``v = -x0 (w^2 + g^2)/w e^{-g t} sin w t``."""
    g = damping / (2 * mass)
    w = math.sqrt(stiffness / mass - g * g)
    x = x0 * np.exp(-g * t) * (np.cos(w * t) + g / w * np.sin(w * t))
    v = -x0 * (w * w + g * g) / w * np.exp(-g * t) * np.sin(w * t)
    return x, v


def test_the_energy_budget_of_a_damped_oscillator_closes_with_its_dissipation_integral():
    """A damped oscillator in closed form (``damped_oscillator``), its spring as the ``contact`` energy: the
    mechanism's dissipated energy is ``int c v^2 dt``, integrated here with scipy's ``quad`` from the closed-form
    ``v(t)`` (and handed over as a ledger with an arbitrary start, 3 J, that dissipation_by_mechanism removes). The
    budget must close, ``closure_mechanisms`` zero to quad's tolerance (1e-10 of the energy lost), and its
    ``dissipated_total`` be the closed-form energy lost."""
    mass, stiffness, damping = 2e-3, 30.0, 0.01
    t = np.linspace(0.0, 0.5, 60)
    x, v = damped_oscillator(t, mass, stiffness, damping)
    loss = [integrate.quad(lambda s: damping * damped_oscillator(np.array(s), mass, stiffness, damping)[1] ** 2,
                           0.0, end, epsabs=1e-16, epsrel=1e-12, limit=200)[0] for end in t]
    energies = {"dipole": np.zeros_like(t), "kinetic_translational": 0.5 * mass * v**2,
                "kinetic_rotational": np.zeros_like(t), "contact": 0.5 * stiffness * x**2,
                "dissipated_viscous": 3.0 + np.array(loss)}
    mechanisms = dissipation_by_mechanism(energies)
    budget = cylinder.energy_budget(energies, mechanisms)
    lost = 0.5 * stiffness * 1e-3**2 - (0.5 * mass * v**2 + 0.5 * stiffness * x**2)
    np.testing.assert_allclose(budget["dissipated_total"], lost, atol=1e-14)
    assert np.abs(budget["closure_mechanisms"]).max() < 1e-10 * lost[-1]
    assert budget["closure_relative"] < 1e-10


def test_the_work_of_the_damping_power_is_the_oscillators_energy_change_to_the_trapezoid_bound():
    """``cumulative_work`` of the damping power ``-c v^2`` of the closed-form oscillator: the energy change
    ``E(t) - E(0)`` (the energy law of the damped oscillator) to the trapezoid rule's error, at most
    ``sum h^3 max|P''| / 12`` with ``|P''| <= c (2 max|v'|^2 + 2 max|v v''|)`` bounded from the closed form
    (``|v'| <= x0 (w^2 + g^2)``-ish, taken here as its sampled maximum on a 20x finer grid, times 1.1)."""
    mass, stiffness, damping = 2e-3, 30.0, 0.01
    t = np.linspace(0.0, 0.3, 3001)
    x, v = damped_oscillator(t, mass, stiffness, damping)
    energy = 0.5 * mass * v**2 + 0.5 * stiffness * x**2
    work = cylinder.cumulative_work(t, -damping * v**2)
    fine = np.linspace(0.0, 0.3, 60001)
    power = -damping * damped_oscillator(fine, mass, stiffness, damping)[1] ** 2
    second = np.abs(np.gradient(np.gradient(power, fine), fine))[2:-2].max() * 1.1
    bound = (t[-1] - t[0]) * (t[1] - t[0]) ** 2 * second / 12
    assert np.abs(work - (energy - energy[0])).max() <= bound
    assert bound < 1e-3 * (energy[0] - energy[-1])                    # the bound itself says something


def test_the_unweighted_v2_line_is_scipys_linregress_in_n_to_the_minus_two():
    """Without errors, from four points, ``v2_line`` is the ordinary least-squares line with residual-scaled errors:
    intercept, slope and both standard errors against ``scipy.stats.linregress`` of ``V2`` on ``N^-2`` (a second
    implementation), and the zero crossing ``sqrt(-B/A)``; 1e-10: round-off."""
    rng = np.random.default_rng(3)
    ns = np.array([8, 10, 12, 14, 16, 20])
    v2 = 0.004 - 0.25 / ns**2 + rng.normal(0.0, 2e-4, ns.size)
    fit = cylinder.v2_line(ns, v2)
    reference = stats.linregress(ns.astype(float) ** -2, v2)
    assert fit["intercept"] == pytest.approx(reference.intercept, rel=1e-10)
    assert fit["slope"] == pytest.approx(reference.slope, rel=1e-10)
    assert fit["slope_error"] == pytest.approx(reference.stderr, rel=1e-10)
    assert fit["intercept_error"] == pytest.approx(reference.intercept_stderr, rel=1e-10)
    assert fit["zero_crossing_n"] == pytest.approx(math.sqrt(-reference.slope / reference.intercept), rel=1e-10)


# --------------------------------------------------------------------------------------------- statistics
def test_describe_is_exact_for_values_on_a_large_offset():
    """The standard deviation of ``1e8 + x`` (values 1e-7 of their size apart): against the standard library's
    ``statistics``, which sums exact fractions (an exact sum, no cancellation); a one-pass ``E[x^2] - E[x]^2`` would
    lose every digit here, the package's two-pass formula keeps them (1e-8 relative)."""
    rng = np.random.default_rng(17)
    values = (1e8 + rng.normal(0.0, 3.0, 50)).tolist()
    result = ensemble.describe(values)
    assert result["sd"] == pytest.approx(statistics.stdev(values), rel=1e-8)
    assert result["mean"] == pytest.approx(statistics.fmean(values), rel=1e-15)
    assert result["standard_error"] == pytest.approx(statistics.stdev(values) / math.sqrt(50), rel=1e-8)


def weighted_line(x, y, sigma):
    """``(A, B), covariance`` of the line ``y = A + B x`` by the weighted normal equations ``(X^T W X)^-1 X^T W y``,
    ``W = 1/sigma^2`` (the textbook formula: the test's numpy reference)."""
    design = np.column_stack([np.ones_like(x), x])
    weight = np.diag(1.0 / np.asarray(sigma) ** 2)
    covariance = np.linalg.inv(design.T @ weight @ design)
    return covariance @ design.T @ weight @ y, covariance


def test_the_bootstrap_spread_of_the_v2_line_is_the_textbook_standard_error_at_large_ensembles():
    """400 normal starts at each of four N about a known line: the bootstrap standard deviations of ``A`` and ``B``
    equal the weighted least-squares standard errors ``sqrt((X^T W X)^-1)`` with ``W`` the per-N ``K / s^2`` (the
    textbook formula, the test's numpy reference), and the 95 % percentile interval is ``+- 1.96`` of them (the
    normal limit). 10 %: the bootstrap's sd from 2000 resamples is good to 1.6 %, the per-N sds to 3.5 %
    (measured: within 1.5 %)."""
    rng = np.random.default_rng(41)
    ns, starts = [8, 10, 12, 16], 400
    spread = {8: 4e-4, 10: 3e-4, 12: 5e-4, 16: 2e-4}
    samples = {n: (0.004 - 0.2 / n**2 + rng.normal(0.0, spread[n], starts)).tolist() for n in ns}
    result = ensemble.bootstrap_v2_line(samples)
    x = np.array(ns, float) ** -2
    means = np.array([np.mean(samples[n]) for n in ns])
    errors = np.array([np.std(samples[n], ddof=1) / math.sqrt(starts) for n in ns])
    (intercept, slope), covariance = weighted_line(x, means, errors)
    assert result["intercept"] == pytest.approx(intercept, rel=1e-9)
    assert result["slope"] == pytest.approx(slope, rel=1e-9)
    for key, value, variance in (("intercept", intercept, covariance[0, 0]), ("slope", slope, covariance[1, 1])):
        assert result[f"{key}_bootstrap_sd"] == pytest.approx(math.sqrt(variance), rel=0.1)
        low, high = result[f"{key}_interval"]
        assert (high - low) / 2 == pytest.approx(1.96 * math.sqrt(variance), rel=0.1)
        assert low < value < high


def score_interval(k, n, confidence=0.95):
    """The Wilson score interval from its formula, the normal quantile from the standard library (not scipy)."""
    z = statistics.NormalDist().inv_cdf(0.5 + confidence / 2)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def ensemble_records(values_by_n, outcomes_by_n, extra=None):
    """Sweep records as ``run_sweep`` returns them (one a start, ``status`` done) for the reduction."""
    records = []
    for n, values in values_by_n.items():
        for start, (value, outcome) in enumerate(zip(values, outcomes_by_n[n]), start=1):
            results = {"v2_scaled": value, "rolled": outcome, "ending": "clamp" if outcome else "stalled",
                       **(extra or {})}
            records.append({"options": {"n": n, "start": start, "dt": 1e-6}, "status": "done",
                            "summary": {"results": results}})
    return records


def test_the_ensemble_reduction_is_the_textbook_statistics_of_each_point():
    """``reduce_ensemble`` of hand-made records: each point's mean, sd and standard error against the standard
    library's ``statistics`` over the starts that gave a value (None dropped), each boolean and each text outcome's
    probability against the Wilson score formula written here; 1e-12: round-off."""
    from omm_magnets.ensemble import reduce_ensemble
    values = {8: [None, 0.0011, None, 0.0009, 0.0014], 12: [0.0021, 0.0025, 0.0019, None, 0.0024, 0.0022]}
    outcomes = {n: [v is not None for v in vs] for n, vs in values.items()}
    reduction = reduce_ensemble(ensemble_records(values, outcomes), "spheres", resamples=50)
    assert len(reduction["points"]) == 2
    for point in reduction["points"]:
        n = point["options"]["n"]
        known = [v for v in values[n] if v is not None]
        q = point["quantities"]["v2_scaled"]
        assert q["count"] == len(known)
        assert q["mean"] == pytest.approx(statistics.fmean(known), rel=1e-12)
        assert q["sd"] == pytest.approx(statistics.stdev(known), rel=1e-12)
        assert q["standard_error"] == pytest.approx(statistics.stdev(known) / math.sqrt(len(known)), rel=1e-12)
        k, trials = len(known), len(values[n])
        rolled = point["probabilities"]["rolled"]
        assert (rolled["successes"], rolled["trials"]) == (k, trials)
        assert (rolled["low"], rolled["high"]) == pytest.approx(score_interval(k, trials), abs=1e-12)
        stalled = point["probabilities"]["ending = stalled"]
        assert (stalled["low"], stalled["high"]) == pytest.approx(score_interval(trials - k, trials), abs=1e-12)


def test_the_cylinder_ensembles_v2_line_is_the_weighted_normal_equations_of_its_means():
    """For the cylinder, the reduction's V2 line over N is the weighted least squares of the per-N means with
    weights ``1/SE^2`` (the textbook normal equations, solved here), and its zero crossing ``sqrt(-B/A)``;
    1e-9: round-off of a 2 x 2 system."""
    from omm_magnets.ensemble import reduce_ensemble
    rng = np.random.default_rng(6)
    values = {n: (0.003 - 0.17 / n**2 + rng.normal(0.0, 3e-4, 6)).tolist() for n in (8, 10, 12, 16)}
    outcomes = {n: [True] * 6 for n in values}
    reduction = reduce_ensemble(ensemble_records(values, outcomes), "cylinder", resamples=50)
    (line,) = reduction["v2_lines"]
    fit = line["v2_line"]
    ns = sorted(values)
    means = np.array([statistics.fmean(values[n]) for n in ns])
    errors = np.array([statistics.stdev(values[n]) / math.sqrt(6) for n in ns])
    (intercept, slope), covariance = weighted_line(np.array(ns, float) ** -2, means, errors)
    assert fit["intercept"] == pytest.approx(intercept, rel=1e-9)
    assert fit["slope"] == pytest.approx(slope, rel=1e-9)
    assert fit["intercept_error"] == pytest.approx(math.sqrt(covariance[0, 0]), rel=1e-9)
    assert fit["zero_crossing_n"] == pytest.approx(math.sqrt(-slope / intercept), rel=1e-9)


# -------------------------------------------------------------------------------------------- confinement
def arc_chain(n, bend, radius=1.0):
    """Centres ``(n, 2)`` of ``n`` touching spheres (centre spacing ``2a``) on a circular arc turning by ``bend``
    rad between bonds, symmetric about the y axis."""
    k = np.arange(n) - (n - 1) / 2
    if bend == 0:
        return np.column_stack([2 * radius * k, np.zeros(n)])
    rho = radius / math.sin(bend / 2)                                # a chord 2a subtends the angle bend
    return np.column_stack([rho * np.sin(k * bend), rho * np.cos(k * bend) - rho * math.cos(k[-1] * bend)])


@pytest.mark.parametrize("bend", [0.0, 0.05, 0.3])
def test_the_compression_of_a_chain_on_an_arc_is_its_closed_form_chord(bend):
    """A chain of N touching spheres on an arc of radius ``rho = a / sin(bend/2)``: the clamps are the chord
    ``D = 2 rho sin((N-1) bend / 2)`` apart, so the compression is ``(2a(N-1) - D) / 2aN`` in closed form (1e-12:
    round-off), and the centre-line through the centres plus ``a`` beyond each end is ``2aN`` long, its ends at
    ``(-a, 0)`` and ``(D + a, 0)``."""
    n, a = 11, 1.5e-3
    centres = arc_chain(n, bend, a)
    chord = 2 * a * (n - 1) if bend == 0 else 2 * (a / math.sin(bend / 2)) * math.sin((n - 1) * bend / 2)
    assert confinement.compression_of(centres, a) == pytest.approx((2 * a * (n - 1) - chord) / (2 * a * n),
                                                                   abs=1e-12)
    vertices, arc = confinement.chain_centreline(centres, a)
    assert arc[-1] == pytest.approx(2 * a * n, rel=1e-12)
    np.testing.assert_allclose(vertices[[0, -1]], [[-a, 0.0], [chord + a, 0.0]], atol=1e-12 * a)


def test_the_clamp_frame_is_unchanged_by_turning_and_moving_the_chain():
    """Symmetry: the clamp frame of a chain turned by any angle and moved is the frame of the chain itself, and the
    dipoles turn with it (1e-12: round-off); the frame puts sphere 0 at the origin and sphere N-1 on +x."""
    rng = np.random.default_rng(2)
    centres = np.cumsum(np.column_stack([np.cos(rng.normal(0, 0.4, 9)), np.sin(rng.normal(0, 0.4, 9))]), axis=0)
    dipoles = rng.normal(size=(9, 2))
    frame, turned_dipoles = confinement.clamp_frame(centres, dipoles)
    assert frame[0] == pytest.approx([0.0, 0.0], abs=1e-15) and abs(frame[-1, 1]) < 1e-12
    angle = 2.1
    rotation = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    moved, moved_dipoles = confinement.clamp_frame(centres @ rotation.T + [3.0, -4.0], dipoles @ rotation.T)
    np.testing.assert_allclose(moved, frame, atol=1e-12)
    np.testing.assert_allclose(moved_dipoles, turned_dipoles, atol=1e-12)


def test_the_shape_distance_to_a_rod_shifted_sideways_is_the_shift_and_a_mirrored_rod_is_the_same():
    """The rod taken as the chain's own centre-line moved by ``delta`` sideways: at equal arc length the two curves
    are ``delta`` apart everywhere, so the RMS distance over ``L`` is exactly ``delta / L`` (1e-9: the two grids'
    interpolation of straight pieces is exact, round-off); the same rod mirrored ``y -> -y`` is mirrored back to the
    chain's side first (the buckle's side is a symmetry of the problem), and the rod itself gives 0."""
    n, a = 9, 1.0
    centres = arc_chain(n, 0.25, a)
    vertices, arc = confinement.chain_centreline(centres, a)
    delta = 0.03
    length = 2 * a * n
    assert confinement.shape_distance(centres, a, arc, vertices[:, 0], vertices[:, 1]) == pytest.approx(0, abs=1e-12)
    shifted = confinement.shape_distance(centres, a, arc, vertices[:, 0], vertices[:, 1] + delta)
    assert shifted == pytest.approx(delta / length, rel=1e-9)
    mirrored = confinement.shape_distance(centres, a, arc, vertices[:, 0], -(vertices[:, 1] + delta))
    assert mirrored == pytest.approx(delta / length, rel=1e-9)


@pytest.mark.parametrize("n", [8, 13])
def test_the_gaps_of_a_closed_ring_are_its_chords_and_only_the_ends_touch(n):
    """N touching spheres closed into a regular ring (circumradius ``a / sin(pi/N)``): the non-neighbour gap of
    ``i, j`` is the closed-form chord ``2 R sin(pi |i - j| / N) - 2a`` (1e-12: round-off), so among the chain's
    non-neighbours only the pair closing the ring, ``(0, N-1)``, touches: the ring is a self-contact."""
    a = 2e-3
    ring = ring_of_mode(0.0, 2, radius=a / math.sin(math.pi / n), n=n, centre=(0.0, 0.0))
    pairs, gaps = confinement.nonneighbour_gaps(ring, a)
    expected = 2 * a / math.sin(math.pi / n) * np.sin(math.pi * (pairs[:, 1] - pairs[:, 0]) / n) - 2 * a
    np.testing.assert_allclose(gaps, expected, atol=1e-12 * a)
    assert confinement.touching_pairs(ring, a) == [(0, n - 1)]
    assert confinement.self_contact(ring, a)


@pytest.mark.parametrize("distance", [4.0, 7.5])
def test_the_clamp_pair_force_is_the_closed_form_force_of_two_coaxial_dipoles(distance):
    """Two clamped spheres ``D`` apart (natural units: length a, energy ``B^2 a^3 / mu0``, so the pair constant
    ``mu0 m^2 / 4 pi`` is ``k = 4 pi / 9`` with ``m = 4 pi a^3 B / 3 mu0``), the rest of the chain between them: head to
    tail ``U = -2k/D^3``, so the other clamp pulls sphere N-1 inwards, ``-dU/dD = -6k/D^4``; side by side (both dipoles
    along y) ``U = +k/D^3`` pushes it out with ``3k/D^4`` (closed forms; 1e-12: round-off)."""
    k = 4 * math.pi / 9
    centres = np.column_stack([np.linspace(0.0, distance, 4), [0.0, 0.7, 0.7, 0.0]])
    along = np.tile([1.0, 0.0], (4, 1))
    across = np.tile([0.0, 1.0], (4, 1))
    assert confinement.clamp_pair_force(centres, along) == pytest.approx(-6 * k / distance**4, rel=1e-12)
    assert confinement.clamp_pair_force(centres, across) == pytest.approx(3 * k / distance**4, rel=1e-12)


def test_the_contact_matrix_is_scipys_pair_search():
    """Random centres: the pairs closer than ``2a (1 + tolerance)`` against scipy's ``cKDTree.query_pairs`` (a
    second implementation of the same search), frame by frame."""
    from scipy.spatial import cKDTree
    rng = np.random.default_rng(13)
    a = 1e-3
    frames = rng.uniform(0.0, 12 * a, size=(3, 60, 3))
    touching = cylinder.contact_matrix(frames, a, tolerance=0.05)
    for frame, matrix in zip(frames, touching):
        expected = cKDTree(frame).query_pairs(2 * a * 1.05)
        found = {(int(i), int(j)) for i, j in zip(*np.nonzero(np.triu(matrix)))}
        assert found == expected and len(found) > 10


def test_the_steady_window_of_a_constant_winding_is_its_exact_quarter_to_nine_tenths():
    """A chain wound at a constant rate, one sphere every 2 frames: the exact answer of the window rule is known by
    construction, from the first frame with a quarter of the chain wound (``ceil(n_chain / 4)`` spheres) to the
    first with 90 % (``ceil(0.9 n_chain)``), with no standstill in between."""
    n_seed, n_chain = 12, 40
    times = 1e-3 * np.arange(100)
    count = n_seed + np.minimum(np.arange(100) // 2, n_chain)
    i0, i1 = cylinder.steady_window(times, count, n_seed, n_chain)
    assert i0 == 2 * math.ceil(n_chain / 4) and i1 == 2 * math.ceil(0.9 * n_chain)


def test_the_fit_recovers_a_growing_oscillation_exactly():
    """Noise-free ``A e^{+2 t} cos(omega t + phi)`` (a negative decay rate: an unstable mode): the exact answer, the
    generating values, to the fit's convergence (1e-8 on omega, 1e-6 on the rate)."""
    omega = 2 * math.pi * 8.0
    t = np.linspace(0.0, 0.8, 500)
    fit = ring_frequency.fit_frequency(t, 0.01 * np.exp(2.0 * t) * np.cos(omega * t - 2.0))
    assert fit.omega == pytest.approx(omega, rel=1e-8)
    assert fit.decay_rate == pytest.approx(-2.0, rel=1e-6)
    assert fit.amplitude == pytest.approx(0.01, rel=1e-7)
    assert fit.phase == pytest.approx(-2.0, abs=1e-7)


@pytest.mark.parametrize("q4", [0.0, 0.05, -0.1])
def test_the_radial_fourier_amplitude_ignores_an_n4_component_exactly(q4):
    """A ring ``r = R (1 + q2 cos 2 theta + q4 cos 4 theta)`` on 12 spheres: ``<r> = R`` and ``<r e^{-2i theta}>``
    hold the harmonics ``-2, 0, 2, -6`` of which only 0 survives (12 divides no other), so the n = 2 Fourier amplitude
    is exactly ``q2`` whatever ``q4`` (closed form; 1e-13: round-off)."""
    theta = 2 * np.pi * np.arange(12) / 12
    r = 1.3 * (1 + 0.07 * np.cos(2 * theta) + q4 * np.cos(4 * theta))
    ring = np.column_stack([r * np.cos(theta), r * np.sin(theta)])
    assert ring_frequency.radial_fourier2(ring[None], beta=0.0)[0] == pytest.approx(0.07, abs=1e-13)


@pytest.mark.parametrize("semi_axes", [(2.0, 1.0), (1.3, 1.25)])
def test_the_descriptors_of_twelve_points_on_an_ellipse_are_its_closed_form(semi_axes):
    """Points ``(p cos theta_k, s sin theta_k)`` at ``theta_k = 2 pi k / 12``: ``sum cos^2 = sum sin^2 = N/2`` and
    ``sum cos sin = 0``, so ``S = diag(p^2, s^2) / 2`` exactly: the aspect ratio is ``p / s`` and the quadrupole along
    x is ``(p^2 - s^2) / (p^2 + s^2)`` (closed form; 1e-13: round-off)."""
    p, s = semi_axes
    theta = 2 * np.pi * np.arange(12) / 12
    ellipse = np.column_stack([p * np.cos(theta), s * np.sin(theta)])[None]
    assert ring_frequency.aspect_ratio(ellipse)[0] == pytest.approx(p / s, rel=1e-13)
    assert ring_frequency.quadrupole(ellipse, beta=0.0)[0] == pytest.approx((p**2 - s**2) / (p**2 + s**2), rel=1e-13)
    assert ring_frequency.pinch_axis(ellipse[0]) == pytest.approx(0.0, abs=1e-13)


def test_a_camera_slower_than_twice_the_ring_frequency_sees_the_alias():
    """A ring breathing at 100 Hz filmed at 90 frames/s (``camera_frames`` of a finely sampled trajectory): the
    closed form of aliasing puts the sampled oscillation at ``|f - F round(f/F)|`` = 10 Hz, which the fit must
    return (1e-4: the linear interpolation between the trajectory's frames, 40 a period, leaves a smooth error at the
    same alias frequency that shifts the amplitude, not the frequency; measured 5e-7)."""
    f, rate = 100.0, 90.0
    t = np.linspace(0.0, 2.0, 8001)
    frames = np.stack([ring_of_mode(0.02 * math.cos(2 * math.pi * f * s), 2) for s in t])
    camera, sampled = ring_track.camera_frames(t, frames, rate)
    fit = ring_frequency.fit_frequency(camera / rate, ring_frequency.quadrupole(sampled, beta=0.0))
    assert fit.omega == pytest.approx(2 * math.pi * abs(f - rate * round(f / rate)), rel=1e-4)


def test_the_smoothed_path_of_a_uniformly_moving_cylinder_loses_the_closed_form_edge_length():
    """A centroid moving by ``h`` a frame along a line: the 5-frame moving average is exact inside, and at each end
    the edge padding puts the first smoothed point at ``x0 + (0 + 0 + 0 + 1 + 2) h / 5 = x0 + 0.6 h`` (and the last
    0.6 h short), so the path is ``(F - 1 - 1.2) h`` long in closed form (1e-12: round-off); unsmoothed it is
    ``(F - 1) h``."""
    frames, h = 40, 1.5e-4
    centroid = np.column_stack([0.3 * h * np.arange(frames), -0.4 * h * np.arange(frames)]) / 0.5
    base = np.column_stack([centroid, np.full(frames, 1e-3)])
    positions = base[:, None, :] + np.array([[1e-3, 0, 0], [-1e-3, 0, 0], [0, 0, 2e-3]])[None]   # xy centroid: base
    count = np.full(frames, 3)
    assert cylinder.path_positions(positions, count, smoothing=1)[-1] == pytest.approx((frames - 1) * h, rel=1e-12)
    smoothed = cylinder.path_positions(positions, count, smoothing=5)
    assert smoothed[-1] == pytest.approx((frames - 1 - 1.2) * h, rel=1e-12)
    np.testing.assert_allclose(np.diff(smoothed)[2:-2], h, rtol=1e-12)


def test_the_budget_of_a_conservative_closed_form_motion_dissipates_nothing():
    """Energy conservation in closed form: a sphere falling freely (``z = z0 - g t^2/2``) while its dipole librates
    harmonically in a field (``U_field = -m B cos theta`` with ``theta = theta0 cos(w t)``, the kinetic
    ``I theta'^2 / 2`` with ``I w^2 = m B``, kept to the same small-angle order: ``U_field ~ -m B (1 - theta^2/2)``)
    and its magnetic energy does not change: the budget's ``dissipated_total`` is zero (1e-12 of the energies), the
    gravity's drop is the kinetic gain, ``-potential_gravity = kinetic_translational``."""
    g, mass, moment, field, theta0 = 9.81, 1e-3, 0.1, 0.02, 0.05
    inertia = 4e-9
    w = math.sqrt(moment * field / inertia)
    t = np.linspace(0.0, 0.2, 50)
    theta, spin = theta0 * np.cos(w * t), -theta0 * w * np.sin(w * t)
    energies = {"dipole": np.full_like(t, -3e-3), "kinetic_translational": 0.5 * mass * (g * t) ** 2,
                "kinetic_rotational": 0.5 * inertia * spin**2, "gravity": mass * g * (0.05 - 0.5 * g * t**2),
                "field": -moment * field * (1 - theta**2 / 2)}
    budget = cylinder.energy_budget(energies)
    scale = 0.5 * mass * (g * t[-1]) ** 2
    assert np.abs(budget["dissipated_total"]).max() < 1e-12 * scale
    np.testing.assert_allclose(-budget["potential_gravity"], budget["kinetic_translational"], atol=1e-15 * scale)
    assert np.abs(budget["magnetic_released"]).max() == 0.0


@pytest.mark.parametrize("azimuth, tilt", [(0.0, 0.0), (0.4, 0.2), (-1.1, -0.5)])
def test_the_rolling_direction_of_a_tilted_axis_is_its_closed_form_horizontal_normal(azimuth, tilt):
    """An axis ``(sin phi cos psi, -cos phi cos psi, sin psi)`` (turned by ``phi`` from the scene's ``-y``, tilted
    ``psi`` out of the table): ``axis x z = -cos psi (cos phi, sin phi, 0)``, so the rolling direction, horizontal,
    unit and oriented to +x, is ``(cos phi, sin phi, 0)`` in closed form (1e-15: round-off)."""
    axis = np.array([[math.sin(azimuth) * math.cos(tilt), -math.cos(azimuth) * math.cos(tilt), math.sin(tilt)]])
    np.testing.assert_allclose(cylinder.rolling_directions(axis)[0], [math.cos(azimuth), math.sin(azimuth), 0.0],
                               atol=1e-15)


def test_a_track_with_lost_spheres_drops_those_frames_and_still_fits_the_exact_frequency(tmp_path):
    """A noise-free tracked ring (N = 12, at 500 frames/s, breathing at 23 Hz) with one sphere lost by the tracker in
    40 random frames of 400: ``read_track`` drops exactly those (the count by construction), keeps the times
    ``frame / rate`` of the others, and the fit over the uneven record returns the exact answer, the generating
    frequency, within 5 Cramer-Rao deviations of the CSV's rounding (6 digits of centres within 600 px of the
    origin: steps of at most 1e-3 px, a uniform error of sd ``1e-3 / sqrt(12)`` px, the module docstring's bound
    for it; about 4e-8 of omega: measured 0.2 of it; the closed form's ``q/(1 + q^2/2)`` adds a third harmonic of
    ``q0^3 / 8``, larger than the rounding's noise but orthogonal to the fundamental)."""
    n, a, scale, rate, omega, q0 = 12, 3e-3, 2e-5, 500.0, 2 * math.pi * 23.0, 0.02
    frames = np.arange(400)
    pixels = tracked_ring(q0 * np.cos(omega * frames / rate + 1.1), n, a, scale, centre_px=(0.0, 0.0))
    lost = np.sort(np.random.default_rng(5).choice(400, 40, replace=False))
    path = tmp_path / "lossy.csv"
    rows = ["frame,sphere,x,y"]
    for frame, centres in zip(frames, pixels):
        for sphere, (x, y) in enumerate(centres):
            if not (frame in lost and sphere == 3):
                rows.append(f"{frame},{sphere},{x:.6g},{y:.6g}")
    path.write_text("\n".join(rows) + "\n")
    track = ring_track.read_track(path, n, frame_rate=rate, scale=scale)
    assert track.dropped == 40
    np.testing.assert_allclose(track.time, np.setdiff1d(frames, lost) / rate, rtol=1e-15)
    fit = ring_frequency.fit_frequency(track.time, ring_frequency.quadrupole(track.positions))
    radius_px = a / math.sin(math.pi / n) / scale
    sigma_q = 2 * (1e-3 / math.sqrt(12)) / math.sqrt(n * radius_px**2)
    assert abs(fit.omega - omega) < 5 * cramer_rao_sd(q0, sigma_q, len(track.time), 1 / rate)


def test_the_speed_of_a_circling_centre_is_the_central_difference_closed_form():
    """``cylinder.speed`` of ``x = R cos(W t)`` on an even grid ``h``: numpy's central difference of a sinusoid is
    exactly ``(x(t + h) - x(t - h)) / 2h = -R W sin(W t) sin(W h) / (W h)`` at every inner point (closed form, the
    sum-to-product identity: the second-order error ``(W h)^2 / 6`` in one factor); 1e-10: round-off of a difference
    of two values ``W h`` = 0.05 apart."""
    radius, spin = 0.02, 2 * math.pi * 3.0
    t = np.linspace(0.0, 1.0, 377)
    h = t[1] - t[0]
    v = cylinder.speed(t, radius * np.cos(spin * t))
    expected = -radius * spin * np.sin(spin * t[1:-1]) * math.sin(spin * h) / (spin * h)
    np.testing.assert_allclose(v[1:-1], expected, atol=1e-10 * radius * spin)


def test_the_cumulative_work_of_a_cosine_power_is_the_trapezoid_rules_closed_form():
    """``cumulative_work`` of ``P = cos(W t)`` on an even grid ``h``: the trapezoid sum telescopes to exactly
    ``(h/2) cot(W h / 2) sin(W t_n)`` (closed form; the exact integral is ``sin(W t_n) / W``, the rule's relative
    error ``-(W h)^2 / 12`` from the cotangent's expansion); 1e-12: round-off."""
    spin = 2 * math.pi * 5.0
    t = np.linspace(0.0, 0.7, 211)
    h = t[1] - t[0]
    work = cylinder.cumulative_work(t, np.cos(spin * t))
    np.testing.assert_allclose(work, h / 2 / math.tan(spin * h / 2) * np.sin(spin * t), atol=1e-12)
    assert abs(work[-1] - math.sin(spin * t[-1]) / spin) > 1e-4 * abs(work[-1])      # the rule's error is visible
