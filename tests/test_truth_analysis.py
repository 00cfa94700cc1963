r"""The analysis reductions against answers known in closed form: each reduction is given a synthetic input whose
exact result is derived here (no simulation), and a second, independent method where one exists (scipy, the
standard library's ``statistics``).

The ring descriptors (omm_magnets.analysis.ring_frequency) of a ring pinched into its n = 2 mode,
``r_k = R (1 + q cos 2(theta_k - beta)) (cos theta_k, sin theta_k)`` at ``theta_k = 2 pi k / N``: with the sums
``sum_k e^{i m theta_k} = N`` if ``N | m`` and 0 otherwise, for ``N = 12`` (which divides none of 1 .. 6):

* centroid 0; ``S_xx - S_yy = (R^2 q / 2) cos 2 beta``, ``2 S_xy = (R^2 q / 2) sin 2 beta``,
  ``S_xx + S_yy = R^2 (1 + q^2 / 2)``, so the signed quadrupole is exactly ``q / (1 + q^2/2)`` and the eigenvalues of
  ``S`` are ``(R^2/2)(1 + q^2/2 +- q)``, the aspect ratio ``sqrt((1 + q^2/2 + q) / (1 + q^2/2 - q))``;
* the radial Fourier amplitude ``2 <r e^{-2 i theta}> / <r>`` is exactly ``q e^{-2 i beta}``: its projection is ``q``.

The frequency fit's error: for ``y_k = A cos(omega t_k + phi) + c + noise`` (real white noise of standard
deviation ``sigma``, ``N`` samples ``dt`` apart) the Fisher information of ``omega`` with the phase unknown is
``(A^2 / 2 sigma^2) dt^2 [sum k^2 - (sum k)^2 / N] = A^2 dt^2 N (N^2 - 1) / (24 sigma^2)`` (the ``sin^2`` averaging to
1/2 over many periods; the amplitude and the offset decouple), so the Cramer-Rao bound, which least squares attains,
is ``var(omega) = 24 sigma^2 / (A^2 N (N^2 - 1) dt^2)`` (Rife and Boorstyn 1974 give 12 for a complex signal of the
same noise power per component).
"""
from __future__ import annotations

import math
import statistics

import numpy as np
import pytest
from scipy import stats
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from omm_magnets.analysis import cylinder, ensemble, ring_frequency

N_RING = 12


def pinched_ring(q, beta, radius=1.7, n=N_RING, centre=(0.3, -0.2), rotate=0.0):
    """Centres ``(n, 2)`` of the ring ``r = R (1 + q cos 2(theta - beta))`` at ``theta_k = 2 pi k / n + rotate``."""
    theta = 2 * np.pi * np.arange(n) / n + rotate
    r = radius * (1 + q * np.cos(2 * (theta - beta)))
    return np.column_stack([r * np.cos(theta), r * np.sin(theta)]) + np.asarray(centre)


# ------------------------------------------------------------------------------------------- ring descriptors
@pytest.mark.parametrize("q", [0.002, 0.05, -0.08, 0.3])
@pytest.mark.parametrize("beta", [0.0, 0.4, -1.1])
def test_the_signed_quadrupole_of_a_pinched_ring_is_the_closed_form(q, beta):
    """``q / (1 + q^2/2)`` exactly (module docstring) along the pinch axis ``beta``, whatever the centroid; 1e-13:
    round-off of sums of 12 terms of order 1."""
    frames = np.stack([pinched_ring(q, beta), pinched_ring(-q, beta)])
    value = ring_frequency.quadrupole(frames, beta=beta)
    np.testing.assert_allclose(value, [q / (1 + q**2 / 2), -q / (1 + q**2 / 2)], rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("q", [0.01, 0.2, 0.45])
def test_the_aspect_ratio_of_a_pinched_ring_is_the_closed_form(q):
    """``sqrt((1 + q^2/2 + q)/(1 + q^2/2 - q))``: the square root of the ratio of the second-moment tensor's
    eigenvalues derived in the module docstring (1e-13: round-off), for a prolate and the same ring pinched the
    other way (it is even in q: why it oscillates at twice the mode's frequency)."""
    expected = math.sqrt((1 + q**2 / 2 + q) / (1 + q**2 / 2 - q))
    frames = np.stack([pinched_ring(q, 0.7), pinched_ring(-q, 0.7)])
    np.testing.assert_allclose(ring_frequency.aspect_ratio(frames), [expected, expected], rtol=1e-13)


@pytest.mark.parametrize("q", [0.01, -0.15, 0.4])
def test_the_radial_fourier_amplitude_of_a_pinched_ring_is_its_pinch(q):
    """The n = 2 radial Fourier amplitude projected on the pinch axis is exactly ``q`` (the closed form of the
    module docstring): the
    labels ``theta_k`` are read from the first frame, so the second frame is the ring with the opposite pinch at
    the same angles; 1e-13: round-off."""
    beta = 0.3
    frames = np.stack([pinched_ring(q, beta), pinched_ring(-q, beta)])
    # the second frame's polar angles are the first's: the same theta_k (no label mix-up)
    np.testing.assert_allclose(ring_frequency.radial_fourier2(frames, beta=beta), [q, -q], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("beta", [0.0, 0.3, 1.2, -0.7])
def test_the_pinch_axis_is_the_major_axis_of_the_pinched_ring(beta):
    """The major axis of ``S`` of a ring pinched along ``beta`` (q > 0) is ``beta`` modulo pi (the closed-form
    ``S`` of the module docstring: ``tan 2 beta = 2 S_xy / (S_xx - S_yy)``); 1e-12 rad: round-off."""
    found = ring_frequency.pinch_axis(pinched_ring(0.1, beta, rotate=0.05))
    assert math.remainder(found - beta, math.pi) == pytest.approx(0.0, abs=1e-12)


def test_the_second_moments_turn_as_a_tensor_and_ignore_translation():
    """Symmetry: ``S(R x + c) = R S(x) R^T`` for a rotation ``R`` and any shift ``c``; 1e-13 of ``|S|``:
    round-off."""
    rng = np.random.default_rng(5)
    x = rng.normal(size=(3, 9, 2))
    angle = 0.83
    rotation = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    moved = x @ rotation.T + np.array([4.0, -7.0])
    expected = rotation @ ring_frequency.second_moments(x) @ rotation.T
    np.testing.assert_allclose(ring_frequency.second_moments(moved), expected, atol=1e-13 * np.abs(expected).max())


def test_the_quadrupole_follows_the_mode_and_the_aspect_ratio_twice_its_frequency():
    """A ring breathing in its n = 2 mode, ``q(t) = q0 cos(omega t)``: the quadrupole's fit gives ``omega`` and the
    FFT peak of the aspect ratio (even in q) ``2 omega``. The fit is exact up to the ``q^2/2`` of the closed form
    (a 3rd harmonic of relative size q0^2/8 = 1.1e-4, orthogonal to the fundamental over whole periods: 1e-7 on omega);
    the FFT peak of 20 periods within 1e-3 of the padded-parabola's bias (measured 2e-5)."""
    omega, q0 = 2 * np.pi * 35.0, 0.03
    t = np.arange(0, 20 / 35.0, 1 / 35.0 / 40)
    frames = np.stack([pinched_ring(q0 * math.cos(omega * s), 0.25) for s in t])
    fit = ring_frequency.fit_frequency(t, ring_frequency.quadrupole(frames, beta=0.25))
    assert fit.omega == pytest.approx(omega, rel=1e-7)
    assert fit.amplitude == pytest.approx(q0, rel=1e-3)          # q0 / (1 + q0^2/2) on average: 4.5e-4 below
    assert ring_frequency.fft_peak(t, ring_frequency.aspect_ratio(frames)) == pytest.approx(2 * omega, rel=1e-3)


# ------------------------------------------------------------------------------------------ frequency fit
@pytest.mark.parametrize("frequency, periods", [(3.3, 10.4), (47.0, 30.4), (251.7, 120.4)])
def test_the_fft_peak_of_a_cosine_is_its_frequency(frequency, periods):
    """A cosine of ``P`` periods, off the FFT's bins, against its exact answer (the generating frequency): the
    zero-padded (64x) peak refined by a parabola lies within
    ``0.25 / P`` of an unpadded bin ``2 pi / T`` of ``omega``. What is left is the leakage of the image at
    ``-omega`` into the peak, which falls as ``1/P`` (measured at phase 0.4: 0.12/P of a bin at P = 10, 30, 60 and
    120; the parabola's own error on a 64x padded sinc is far smaller)."""
    omega = 2 * math.pi * frequency
    duration = periods / frequency
    t = np.linspace(0.0, duration, int(50 * periods), endpoint=False)
    found = ring_frequency.fft_peak(t, 0.7 * np.cos(omega * t + 0.4) + 0.2)
    assert abs(found - omega) < 0.25 / periods * 2 * math.pi / duration


def test_the_fit_recovers_every_parameter_of_an_exact_damped_cosine():
    """Noise-free ``A e^{-gamma t} cos(omega t + phi) + c``: least squares converges onto the exact answer, the
    generating values
    (relative 1e-8: the fit's convergence tolerance), with a residual of round-off."""
    amplitude, omega, phase, gamma, offset = 0.04, 2 * math.pi * 12.5, -0.9, 3.0, 0.011
    t = np.linspace(0.0, 0.5, 400)
    signal = amplitude * np.exp(-gamma * t) * np.cos(omega * t + phase) + offset
    fit = ring_frequency.fit_frequency(t, signal)
    assert fit.omega == pytest.approx(omega, rel=1e-8)
    assert fit.decay_rate == pytest.approx(gamma, rel=1e-6)       # gamma T = 1.5: its sensitivity is weaker
    assert fit.amplitude == pytest.approx(amplitude, rel=1e-8)
    assert fit.phase == pytest.approx(phase, abs=1e-8)
    assert fit.offset == pytest.approx(offset, abs=1e-10)
    assert fit.residual_rms < 1e-12
    assert fit.periods_observed == pytest.approx(omega * 0.5 / (2 * math.pi), rel=1e-8)


def test_the_fit_is_exact_on_a_record_shorter_than_two_periods_where_the_fft_peak_is_not():
    """1.3 periods: the FFT peak is pulled by the image at ``-omega`` by a good fraction of a bin (its docstring
    says so), the fit of the model is not: the exact answer (the generating omega) to 1e-8, while the FFT is off
    by more than 1e-3 of omega."""
    omega = 2 * math.pi * 9.0
    t = np.linspace(0.0, 1.3 / 9.0, 200)
    fit = ring_frequency.fit_frequency(t, 0.02 * np.cos(omega * t + 1.0))
    assert fit.omega == pytest.approx(omega, rel=1e-8)
    assert abs(fit.omega_fft / omega - 1) > 1e-3
    assert fit.fft_relative_difference == pytest.approx(fit.omega_fft / fit.omega - 1, rel=1e-12)


def cramer_rao_sd(amplitude, sigma, samples, dt):
    """``sqrt(24 sigma^2 / (A^2 N (N^2 - 1) dt^2))``, rad/s (module docstring)."""
    return math.sqrt(24 * sigma**2 / (amplitude**2 * samples * (samples**2 - 1) * dt**2))


def test_the_fits_frequency_error_is_the_cramer_rao_bound():
    """White noise of sd 0.1 A on 1000 samples of 25 periods: the covariance's omega error (scaled by the
    residuals) equals the closed-form bound to 10 % (the residuals' sd is estimated to 1/sqrt(2N) = 2 %, the
    damping and offset parameters correlate weakly with omega over 25 periods)."""
    rng = np.random.default_rng(11)
    omega, amplitude, sigma, dt = 2 * math.pi * 25.0, 1.0, 0.1, 1e-3
    t = np.arange(1000) * dt
    signal = amplitude * np.cos(omega * t + 0.3) + rng.normal(0.0, sigma, t.size)
    fit = ring_frequency.fit_frequency(t, signal)
    assert fit.omega_error == pytest.approx(cramer_rao_sd(amplitude, sigma, t.size, dt), rel=0.1)
    assert abs(fit.omega - omega) < 5 * fit.omega_error


def test_the_scatter_of_fitted_frequencies_is_the_reported_error():
    """120 noisy records of the same cosine: the spread of the fitted omegas equals the closed-form Cramer-Rao
    bound (and so the reported
    errors) within the chi-square scatter of a standard deviation from 120 values (sd 6.5 %: bound 25 %), and
    their mean is unbiased (within 4 standard errors of the mean)."""
    rng = np.random.default_rng(2)
    omega, sigma, dt = 2 * math.pi * 10.0, 0.2, 2e-3
    t = np.arange(400) * dt
    fitted = [ring_frequency.fit_frequency(t, np.cos(omega * t - 0.5) + rng.normal(0, sigma, t.size)).omega
              for _ in range(120)]
    bound = cramer_rao_sd(1.0, sigma, t.size, dt)
    assert np.std(fitted, ddof=1) == pytest.approx(bound, rel=0.25)
    assert abs(np.mean(fitted) - omega) < 4 * bound / math.sqrt(len(fitted))


# ------------------------------------------------------------------------------------------------ statistics
def score_interval(k, n, confidence):
    """The Wilson score interval written from its formula (ensemble.wilson_interval's docstring), with the normal
    quantile of the standard library (not scipy)."""
    z = statistics.NormalDist().inv_cdf(0.5 + confidence / 2)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


@pytest.mark.parametrize("confidence", [0.9, 0.95, 0.99])
def test_the_wilson_interval_is_the_score_formula_for_every_count(confidence):
    """Every k of every n up to 12, and of 20 and 45, at three levels: the package's interval (scipy's binomtest)
    against the closed form; 1e-12: round-off. At k = 0 the lower end is 0 and at k = n the upper is 1, exactly (the
    score test's boundary solutions)."""
    for n in [*range(1, 13), 20, 45]:
        for k in range(n + 1):
            low, high = ensemble.wilson_interval(k, n, confidence)
            expected = score_interval(k, n, confidence)
            assert (low, high) == pytest.approx(expected, abs=1e-12), (k, n)
        assert ensemble.wilson_interval(0, n, confidence)[0] == pytest.approx(0.0, abs=1e-15)
        assert ensemble.wilson_interval(n, n, confidence)[1] == pytest.approx(1.0, abs=1e-15)


def test_describe_is_the_textbook_mean_standard_deviation_and_error():
    """Against the standard library's ``statistics`` (a second implementation) and scipy's ``sem``; 1e-13:
    round-off. None and NaN are dropped before (K = the finite values)."""
    values = [2.5, None, 3.1, float("nan"), 2.9, 3.6, 2.2]
    finite = [2.5, 3.1, 2.9, 3.6, 2.2]
    result = ensemble.describe(values)
    assert result["count"] == 5
    assert result["mean"] == pytest.approx(statistics.fmean(finite), rel=1e-13)
    assert result["sd"] == pytest.approx(statistics.stdev(finite), rel=1e-13)
    assert result["standard_error"] == pytest.approx(stats.sem(finite), rel=1e-13)


def test_the_standard_error_covers_the_true_mean_at_the_t_level():
    """2000 samples of 12 normal values: ``mean +- t_{0.975, 11} SE`` covers the true mean in 95 % of them
    (Student's t, exact for normal data); 2000 trials: binomial sd 0.5 %, bound 4 sd."""
    rng = np.random.default_rng(9)
    t975 = stats.t.ppf(0.975, 11)
    covered = 0
    for _ in range(2000):
        d = ensemble.describe(rng.normal(5.0, 2.0, 12))
        covered += abs(d["mean"] - 5.0) <= t975 * d["standard_error"]
    assert covered / 2000 == pytest.approx(0.95, abs=0.02)


def test_the_proportion_of_outcomes_is_the_wilson_interval_of_the_known_ones():
    """7 of 9 known outcomes (None dropped): p = 7/9 and the closed-form score interval."""
    result = ensemble.proportion([True] * 7 + [False, None, False, None])
    assert (result["successes"], result["trials"]) == (7, 9)
    assert result["p"] == pytest.approx(7 / 9, rel=1e-15)
    assert (result["low"], result["high"]) == pytest.approx(score_interval(7, 9, 0.95), abs=1e-12)


# ---------------------------------------------------------------------------------------------- lines, speed
@pytest.mark.parametrize("points, scale_errors", [(3, False), (6, False), (6, True)])
def test_v2_line_weighted_fit_is_the_weighted_normal_equations(points, scale_errors):
    """Noisy points with errors: ``A, B`` and their standard errors against a numpy reference, the weighted least
    squares solved here, ``(X^T W X)^-1 X^T W y`` with ``W = 1/sigma^2``; the covariance is ``(X^T W X)^-1`` (the errors
    taken as true), scaled by ``chi^2/dof`` when asked from four points on (the function's rule); 1e-9: round-off
    of a 2 x 2 system with entries spanning N^-2 ~ 1e-2 .. 1."""
    rng = np.random.default_rng(points)
    ns = np.array([7, 8, 10, 12, 14, 16][:points], float)
    sigma = rng.uniform(1e-4, 4e-4, points)
    y = 0.003 - 0.19 / ns**2 + rng.normal(0, 1, points) * sigma
    fit = cylinder.v2_line(ns.astype(int), y, sigma, scale_errors=scale_errors)
    design = np.column_stack([np.ones(points), ns**-2])
    weight = np.diag(sigma**-2)
    covariance = np.linalg.inv(design.T @ weight @ design)
    intercept, slope = covariance @ design.T @ weight @ y
    chi2 = float(np.sum(((y - design @ [intercept, slope]) / sigma) ** 2)) / (points - 2)
    if scale_errors:
        covariance = covariance * chi2
    assert (fit["intercept"], fit["slope"]) == pytest.approx((intercept, slope), rel=1e-9)
    assert fit["intercept_error"] == pytest.approx(math.sqrt(covariance[0, 0]), rel=1e-9)
    assert fit["slope_error"] == pytest.approx(math.sqrt(covariance[1, 1]), rel=1e-9)
    assert fit["chi2_per_dof"] == pytest.approx(chi2, rel=1e-9)


def test_line_fit_is_scipys_linregress():
    """Slope, intercept and the slope's standard error against ``scipy.stats.linregress`` (a second
    implementation); 1e-10: round-off."""
    rng = np.random.default_rng(4)
    t = np.sort(rng.uniform(0.0, 2.0, 40))
    y = 0.31 * t - 0.05 + rng.normal(0.0, 0.01, t.size)
    fit, reference = cylinder.line_fit(t, y), stats.linregress(t, y)
    assert fit.slope == pytest.approx(reference.slope, rel=1e-10)
    assert fit.intercept == pytest.approx(reference.intercept, rel=1e-10)
    assert fit.slope_error == pytest.approx(reference.stderr, rel=1e-10)


def test_the_speed_of_a_uniformly_accelerated_path_is_exact_inside_and_first_order_at_the_ends():
    """``x = x0 + v0 t + g t^2 / 2`` on uneven times: numpy's second-order differences are exact for a quadratic at
    every inner point (``v0 + g t``); at the two ends the one-sided first-order difference is off by exactly
    ``g h / 2`` (the Taylor remainder of a parabola; ``h`` the end interval). 1e-10: round-off."""
    rng = np.random.default_rng(8)
    t = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, 60))
    v0, g = 0.2, -9.81
    v = cylinder.speed(t, 0.01 + v0 * t + 0.5 * g * t**2)
    np.testing.assert_allclose(v[1:-1], v0 + g * t[1:-1], rtol=1e-10, atol=1e-12)
    assert v[0] == pytest.approx(v0 + g * t[0] + 0.5 * g * (t[1] - t[0]), rel=1e-9)
    assert v[-1] == pytest.approx(v0 + g * t[-1] - 0.5 * g * (t[-1] - t[-2]), rel=1e-9)


def test_the_cumulative_work_is_exact_for_a_linear_power_and_off_by_the_trapezoid_error_for_a_quadratic():
    """The trapezoid rule against the analytic integrals: exact for ``P = a + b t`` (``a t + b t^2/2``), and for
    ``P = t^2`` off by
    exactly ``sum h^3 / 6`` (each interval's error ``h^3 P''/12``); uneven times; 1e-12: round-off."""
    rng = np.random.default_rng(1)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.01, 0.03, 50))])
    np.testing.assert_allclose(cylinder.cumulative_work(t, 2.0 - 3.0 * t), 2.0 * t - 1.5 * t**2, atol=1e-12)
    h = np.diff(t)
    excess = np.concatenate([[0.0], np.cumsum(h**3 / 6)])
    np.testing.assert_allclose(cylinder.cumulative_work(t, t**2), t**3 / 3 + excess, atol=1e-12)


# ------------------------------------------------------------------------------------------ terminal velocity
def test_the_terminal_velocity_of_a_uniformly_rolling_cylinder_is_its_speed():
    """A cylinder winding one sphere every ``2a / v`` s and moving at ``v``: the window's slope is ``v`` and the
    consumption speed ``2a x spheres per second`` is ``v`` too, both with no error (1e-9: a linear fit of exact
    data), and the two halves agree."""
    radius, v, n_seed, n_chain = 2.5e-3, 0.03, 12, 60
    t = np.linspace(0.0, 2 * radius * n_chain / v, 400)
    count = n_seed + np.floor(v * t / (2 * radius)).astype(int)
    result = cylinder.terminal_velocity(t, 0.004 + v * t, count, radius, n_seed, n_chain)
    assert result.v_inf == pytest.approx(v, rel=1e-9)
    assert result.first_half == pytest.approx(v, rel=1e-9) and result.second_half == pytest.approx(v, rel=1e-9)
    assert result.v_inf_error < 1e-9 * v
    assert result.consumption_speed == pytest.approx(v, rel=2e-3)   # a staircase fitted by a line: 1/(wound) steps


def test_the_extrapolation_recovers_the_speed_of_an_infinitely_long_cylinder():
    """A cylinder of growing mass ``M = M0 + m c`` driven by a constant force balances ``d(M v^2)/dx = const``, so
    ``v^2 = v_inf^2 (1 - c0/c)`` with ``c`` the wound spheres (the module's energy balance). The path is integrated
    here with scipy (``dx/dt = v_inf sqrt(1 - c0/c(x))``, ``c = c1 + x / 2a``); the extrapolation in ``1/c`` returns
    ``v_inf`` to 2 % (its four pieces' mean speeds average ``v^2`` over 1/c's curvature), the window's plain slope
    stays below it by the seed's share of the mass (> 5 %)."""
    radius, v_inf, c0, n_seed, n_chain = 2.5e-3, 0.05, 14.0, 16, 120

    def wound(x):
        return n_seed + 1.0 + x / (2 * radius)

    solution = solve_ivp(lambda _, x: [v_inf * math.sqrt(1 - c0 / wound(x[0]))], (0.0, 14.0), [0.0],
                         dense_output=True, rtol=1e-10, atol=1e-12, max_step=0.01)
    t = np.linspace(0.0, 14.0, 1400)
    x = solution.sol(t)[0]
    count = np.floor(wound(x)).astype(int)
    result = cylinder.terminal_velocity(t, x, count, radius, n_seed, n_chain)
    assert result.v_inf_extrapolated == pytest.approx(v_inf, rel=0.02)
    assert result.v_inf < 0.95 * v_inf


# ------------------------------------------------------------------------------------------------- contacts
def test_the_contacts_of_a_triangular_patch_are_its_bond_count():
    """An L x L rhombus of the triangular lattice of spacing 2a has the closed-form ``3 L^2 - 4 L + 1`` touching
    pairs (each
    interior sphere six); neighbours 0.5 % farther than 2a are within the 2 % tolerance, a second neighbour
    (2 sqrt(3) a) is not."""
    radius, side = 1e-3, 6
    i, j = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
    centres = 2 * radius * np.column_stack([(i + 0.5 * j).ravel(), (math.sqrt(3) / 2 * j).ravel(),
                                            np.zeros(side * side)])
    counts = cylinder.contact_numbers(centres * 1.005, radius)[0]       # 0.5 % apart: still touching
    assert counts.sum() // 2 == 3 * side**2 - 4 * side + 1
    interior = ((i > 0) & (i < side - 1) & (j > 0) & (j < side - 1)).ravel()
    assert np.all(counts[interior] == 6)


def test_the_centre_of_a_cuboctahedron_touches_twelve():
    """The exact answer of a close packing, 12 neighbours (fcc: the cuboctahedron's vertices at distance 2a): 12
    contacts for the centre, and each vertex touches the centre and 4 vertices (the cuboctahedron's edges are its
    circumradius)."""
    radius = 2e-3
    vertices = np.array([[s1, s2, 0] for s1 in (1, -1) for s2 in (1, -1)]
                        + [[s1, 0, s2] for s1 in (1, -1) for s2 in (1, -1)]
                        + [[0, s1, s2] for s1 in (1, -1) for s2 in (1, -1)], float)
    centres = np.vstack([[0.0, 0.0, 0.0], vertices * 2 * radius / math.sqrt(2)])
    counts = cylinder.contact_numbers(centres, radius)[0]
    assert counts[0] == 12 and np.all(counts[1:] == 5)


# --------------------------------------------------------------------------------------------- ring tracking
@pytest.mark.parametrize("n", [6, 12, 41])
def test_the_neighbour_spacing_of_a_regular_ring_is_its_chord(n):
    """The median nearest-neighbour distance of a regular N-gon of circumradius R is the closed-form chord
    ``2 R sin(pi/N)``;
    1e-12: round-off."""
    from omm_magnets.analysis.ring_track import neighbour_spacing
    ring = pinched_ring(0.0, 0.0, radius=2.3, n=n)
    assert neighbour_spacing(ring) == pytest.approx(2 * 2.3 * math.sin(math.pi / n), rel=1e-12)


@pytest.mark.parametrize("n", [8, 12, 20])
def test_the_pinch_quadrupole_per_amplitude_is_the_normal_modes_kappa(n):
    """The quadrupole of the ring ``run ring`` pinches, per unit pinch amplitude, tends to the first-order
    ``kappa`` that omm_magnets.theory.assay computes from the exact n = 2 normal mode: at eps = 1e-4 the next term
    (``-0.98 eps^2`` relative, ring_track's docstring) is 1e-8, bound 1e-6 (the projection onto touching contacts
    solved to its tolerance)."""
    from omm_magnets.analysis.ring_track import pinch_quadrupole
    from omm_magnets.theory.assay import quadrupole_per_amplitude
    eps = 1e-4
    assert pinch_quadrupole(n, eps) / eps == pytest.approx(quadrupole_per_amplitude(n), rel=1e-6)


# --------------------------------------------------------------------------------------------- cylinder axis
def test_the_path_of_a_centroid_circling_is_the_smoothed_chord_sum():
    """Against the closed form of a wound group whose centroid goes round a circle of radius R by ``dphi`` a frame:
    the moving average of 5
    frames lies on the circle of radius ``R (1 + 2 cos dphi + 2 cos 2 dphi) / 5`` (the mean of five unit vectors
    ``dphi`` apart), so each inner step of the path is the chord ``2 R' sin(dphi / 2)``; unsmoothed the path is the
    plain chord sum. 1e-12: round-off."""
    radius, dphi, frames = 0.02, 0.05, 60
    phi = dphi * np.arange(frames)
    centroid = np.column_stack([radius * np.cos(phi), radius * np.sin(phi), np.full(frames, 3e-3)])
    positions = centroid[:, None, :] + np.array([[[1e-3, 0, 0], [-1e-3, 0, 0]]])   # two spheres about it
    plain = cylinder.path_positions(positions, np.full(frames, 2), smoothing=1)
    np.testing.assert_allclose(plain, 2 * radius * math.sin(dphi / 2) * np.arange(frames), rtol=1e-12)
    smoothed = np.diff(cylinder.path_positions(positions, np.full(frames, 2), smoothing=5))
    inner = radius * (1 + 2 * math.cos(dphi) + 2 * math.cos(2 * dphi)) / 5
    np.testing.assert_allclose(smoothed[2:-3], 2 * inner * math.sin(dphi / 2), rtol=1e-12)


@pytest.mark.parametrize("n_per_turn", [6, 9])
def test_the_axis_of_a_turned_contact_helix_is_found_within_its_closed_form_residual(n_per_turn):
    """Spheres on the exact contact helix (systems.helix) about z, turned by a rotation and shifted: the axis is
    the turned z (with the module's sign convention). The mean of ``(r_{k+N} - r_k) + (r_{k+N+1} - r_k)`` over K
    spheres keeps an azimuthal residual of the geometric sum ``|sum_k e^{i k theta}| <= 1 / |sin(theta/2)|``, so the
    direction is off by at most ``R (|e^{iN theta} - 1| + |e^{i(N+1) theta} - 1|) / (K (2N+1) h |sin(theta/2)|)``
    rad (``theta`` the twist, ``h`` the rise): the bound computed here, and the error must be below it."""
    from omm_magnets.systems.helix import contact_helix, helix_positions
    helix = contact_helix(n_per_turn)
    count = 6 * n_per_turn
    rotation = Rotation.from_euler("xyz", [1.2, -0.3, 0.8]).as_matrix()
    x = helix_positions(helix, count) @ rotation.T + [0.5, -2.0, 0.7]
    axis = cylinder.axis_directions(x[None], [count], n_per_turn)[0]
    expected = rotation @ [0.0, 0.0, 1.0]
    expected = -expected if expected[1] > 0 else expected
    k = count - n_per_turn - 1
    theta, n = helix.twist, n_per_turn
    residual = helix.radius * (abs(np.exp(1j * n * theta) - 1) + abs(np.exp(1j * (n + 1) * theta) - 1)) \
        / (k * (2 * n + 1) * helix.rise * abs(math.sin(theta / 2)))
    error = math.acos(min(1.0, float(axis @ expected)))
    assert error <= residual
    assert residual < 0.05                                 # the bound itself says something


# ------------------------------------------------------------------------------------------------ energy budget
def test_the_energy_budget_of_a_bouncing_sliding_sphere_closes_on_the_ledger():
    """A sphere thrown spinning onto the table (gravity, DEM contact e = 0.6, mu = 0.3): energy_budget's closure
    with the ledger's mechanisms (omm_magnets.analysis.dissipation) is energy conservation, ``E(0) - E(t)`` equal
    to what the mechanisms dissipated plus the springs' store, to the conservative part's integration error: the
    impact at 0.3 m/s is resolved by about 110 steps of 2 us, where velocity Verlet's energy excursion is ~1.4e-4
    of the impact energy (test_truth_integrators: 100 steps a contact); measured 9e-5 of the energy lost, which
    stays after the impact (no drift), bound 5e-4. The split of the loss between the mechanisms is exact
    (dissipated_total is E(0) - E(t) less the springs' change, to round-off)."""
    from omm_magnets import granular
    from omm_magnets.analysis.dissipation import dissipation_by_mechanism
    from omm_magnets.assembly import SphereAssembly
    from omm_magnets.engine import EngineOptions, build_system, create_simulation
    from omm_magnets.terms import Gravity, Table

    a, e_modulus, nu = 3e-3, 1e9, 0.24
    assembly = SphereAssembly(np.array([[0.0, 0.0, a + 2e-5]]), np.array([[1.0, 0.0, 0.0]]), a, 1.195, 7500.0,
                              velocities=np.array([[0.2, 0.05, -0.3]]), angular_velocities=np.array([[10., -40, 5]]))
    terms = [Table(granular.table_hertz_constant(a, e_modulus, nu)), Gravity(9.81),
             granular.GranularContact(e_modulus, 0.6, 0.3, poisson_ratio=nu)]
    msys = build_system(assembly, terms, EngineOptions(platform="Reference", integrator="native"))
    simulation = create_simulation(msys, dt=2e-6)
    frames = []
    for _ in range(31):
        frames.append(msys.energies(simulation.context))
        simulation.step(50)
    energies = {name: np.array([f[name] for f in frames]) for name in frames[0]}
    energies["dipole"] = np.zeros(len(frames))
    mechanisms = dissipation_by_mechanism(energies)
    budget = cylinder.energy_budget(energies, mechanisms)
    lost = energies["total"][0] - energies["total"][-1]
    assert lost > 0 and mechanisms["table_normal_damping"][-1] > 0 and mechanisms["table_tangential"][-1] > 0
    assert budget["dissipated_total"][-1] == pytest.approx(lost - (energies["tangential_spring"][-1]
                                                                   - energies["tangential_spring"][0]), rel=1e-12)
    assert np.abs(budget["closure_mechanisms"]).max() < 5e-4 * lost


def test_a_camera_sampling_uniform_motion_records_it_exactly():
    """``camera_frames``: a ring moving at constant velocity (and breathing linearly in time) sampled at a frame
    rate not commensurate with the trajectory's frames: linear interpolation of linear motion is exact, so frame k
    shows the centres at ``k / rate`` from the closed form (1e-12: round-off), and the frame count is
    ``floor(T rate) + 1``."""
    from omm_magnets.analysis.ring_track import camera_frames
    t = np.linspace(0.0, 0.02, 57)
    ring = pinched_ring(0.0, 0.0, radius=3.0, n=8)
    velocity, growth = np.array([0.4, -0.1]), 5.0

    def at(time):
        return ring * (1 + growth * time) + velocity * time
    frames, sampled = camera_frames(t, np.stack([at(s) for s in t]), frame_rate=1234.5)
    assert len(frames) == math.floor(0.02 * 1234.5) + 1
    np.testing.assert_allclose(sampled, np.stack([at(k / 1234.5) for k in frames]), atol=1e-12)


def test_the_fit_is_unchanged_by_a_shift_of_time_and_an_affine_change_of_the_signal():
    """Symmetry of the model ``A e^{-gamma t} cos(omega t + phi) + c``: a record starting at t0 = 7.3 s instead of 0,
    and the signal scaled by 2.5 and shifted by 0.4, give the same omega and decay rate, the amplitude and offset
    transformed and the phase of the record's own start (1e-7: curve_fit's convergence tolerance on the
    parameters, 1.5e-8; measured 1.3e-9)."""
    t = np.linspace(0.0, 0.3, 300)
    rng = np.random.default_rng(12)
    signal = 0.05 * np.exp(-2.0 * t) * np.cos(2 * math.pi * 20 * t + 0.7) + rng.normal(0, 1e-3, t.size)
    plain = ring_frequency.fit_frequency(t, signal)
    moved = ring_frequency.fit_frequency(t + 7.3, 2.5 * signal + 0.4)
    assert moved.omega == pytest.approx(plain.omega, rel=1e-7)
    assert moved.decay_rate == pytest.approx(plain.decay_rate, rel=1e-7, abs=1e-9)
    assert moved.amplitude == pytest.approx(2.5 * plain.amplitude, rel=1e-7)
    assert moved.offset == pytest.approx(2.5 * plain.offset + 0.4, rel=1e-7)
    assert math.remainder(moved.phase - plain.phase, 2 * math.pi) == pytest.approx(0.0, abs=1e-7)


@pytest.mark.parametrize("descriptor", ["quadrupole", "fourier"])
def test_ring_frequency_of_a_breathing_ring_is_its_mode_frequency(descriptor):
    """``ring_frequency`` on a trajectory of a ring breathing in its n = 2 mode at a known omega with a known decay
    (the closed-form shape of the module docstring), through either descriptor: omega to 1e-7; the decay rate to
    1e-7 through the Fourier amplitude (exactly q) and to 5e-4 through the quadrupole, whose closed form
    ``q / (1 + q^2/2)`` has a ``-q^3/2`` term putting ``3 q0^2 / 8`` = 1.5e-4 of the amplitude at omega with the
    decay 3 gamma (measured: 1.5e-4 off)."""
    from types import SimpleNamespace
    omega, gamma, q0 = 2 * math.pi * 50.0, 3.0, 0.02
    t = np.arange(0, 0.3, 1 / 50.0 / 32)
    frames = np.stack([np.column_stack([pinched_ring(q0 * math.exp(-gamma * s) * math.cos(omega * s), 0.0),
                                        np.zeros(N_RING)]) for s in t])
    fit = ring_frequency.ring_frequency(SimpleNamespace(time=t, positions=frames), descriptor)
    assert fit.omega == pytest.approx(omega, rel=1e-7)
    assert fit.decay_rate == pytest.approx(gamma, rel=5e-4 if descriptor == "quadrupole" else 1e-7)


def test_the_slopes_standard_error_covers_the_true_slope_at_students_level():
    """600 noisy straight lines of 20 points: ``slope +- SE`` (line_fit's residual-scaled error) covers the true
    slope with Student's probability ``2 T_18(1) - 1`` = 0.670 (exact for normal noise); 600 trials, binomial sd
    1.9 %: bound 4 sd."""
    rng = np.random.default_rng(21)
    t = np.linspace(0.0, 1.0, 20)
    covered = 0
    for _ in range(600):
        fit = cylinder.line_fit(t, 0.8 * t + 0.1 + rng.normal(0.0, 0.05, t.size))
        covered += abs(fit.slope - 0.8) <= fit.slope_error
    assert covered / 600 == pytest.approx(2 * stats.t.cdf(1.0, 18) - 1, abs=0.076)
