r"""Shape and frequency of an oscillating ring from a trajectory (paper section 4a, figure 6).

Shape descriptors (centres ``r_i`` in the plane, centroid ``c``):

* second-moment tensor ``S = <(r_i - c)(r_i - c)^T>``. For a ring ``r = R (1 + q cos 2(theta - beta))`` the
  *signed* quadrupole projected on the pinch axis ``beta``,

  .. math:: q(t) = \frac{(S_{xx} - S_{yy})\cos 2\beta + 2 S_{xy}\sin 2\beta}{S_{xx} + S_{yy}} = q_0\cos\omega t + O(q^2),

  follows the mode itself and oscillates at the mode frequency ``omega``: this is the descriptor that is fitted.
* the aspect ratio ``sqrt(lambda_max / lambda_min)`` of ``S`` is ``1 + |q| + ...``: it peaks at both the prolate
  and the oblate extreme, so it oscillates at ``2 omega`` (shown for information, never fitted).
* the n = 2 Fourier amplitude of the radius, ``c_2 = (2/N) sum_i |r_i - c| e^{-2 i theta_i}`` projected on
  ``beta``: the same linear signal as ``q`` by a second route (``theta_i`` the polar angle of sphere i).

Frequency: a least-squares fit of ``q(t) = A e^{-gamma t} cos(omega t + phi) + c`` (:func:`scipy.optimize.curve_fit`;
the uncertainty is the square root of the covariance's ``omega`` entry, scaled by the residuals), started from
the peak of the zero-padded FFT, which is reported as an independent check (parabolic interpolation of the
log-magnitude around the highest bin).
"""
from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy.optimize import OptimizeWarning, curve_fit

from omm_magnets.errors import InputError


def second_moments(positions):
    """In-plane second-moment tensors ``S`` (frames, 2, 2) of centres (frames, n, 2 or 3) about their centroid."""
    xy = np.asarray(positions, float)[..., :2]
    rel = xy - xy.mean(axis=-2, keepdims=True)
    return np.einsum("...ik,...il->...kl", rel, rel) / xy.shape[-2]


def pinch_axis(positions) -> float:
    """Angle ``beta`` (rad) of the major axis of one frame's second-moment tensor."""
    s = second_moments(positions)
    return 0.5 * math.atan2(2.0 * s[0, 1], s[0, 0] - s[1, 1])


def quadrupole(positions, beta: float | None = None):
    """Signed anisotropy ``q(t)`` of the ring along ``beta`` (default: the first frame's major axis)."""
    positions = np.asarray(positions, float)
    if beta is None:
        beta = pinch_axis(positions[0])
    s = second_moments(positions)
    return ((s[:, 0, 0] - s[:, 1, 1]) * math.cos(2 * beta) + 2 * s[:, 0, 1] * math.sin(2 * beta)) \
        / (s[:, 0, 0] + s[:, 1, 1])


def aspect_ratio(positions):
    """``sqrt(lambda_max / lambda_min)`` of the second-moment tensor per frame (oscillates at ``2 omega``)."""
    eig = np.linalg.eigvalsh(second_moments(positions))
    return np.sqrt(eig[..., 1] / eig[..., 0])


def radial_fourier2(positions, beta: float | None = None):
    """n = 2 Fourier amplitude of the radius over the mean radius, projected on the pinch axis ``beta``.

    Uses each sphere's polar angle in the first frame as its label ``theta_i`` (the ring does not rotate).
    """
    positions = np.asarray(positions, float)
    if beta is None:
        beta = pinch_axis(positions[0])
    rel = positions[..., :2] - positions[..., :2].mean(axis=-2, keepdims=True)
    radius = np.linalg.norm(rel, axis=-1)
    theta = np.arctan2(rel[0, :, 1], rel[0, :, 0])
    c2 = 2.0 * np.mean(radius * np.exp(-2j * theta), axis=-1) / np.mean(radius, axis=-1)
    return np.real(c2 * np.exp(2j * beta))


def fft_peak(time, signal, pad: int = 64) -> float:
    """Angular frequency (rad/s) of the highest peak of the zero-padded FFT (mean removed, no window).

    The peak is refined by a parabola through the log-magnitudes of the three highest padded bins.
    """
    t = np.asarray(time, float)
    y = np.asarray(signal, float) - np.mean(signal)
    dt = float(np.median(np.diff(t)))
    n_fft = int(2 ** math.ceil(math.log2(len(y) * pad)))
    spectrum = np.abs(np.fft.rfft(y, n_fft))
    k = int(np.argmax(spectrum[1:-1])) + 1
    a, b, c = np.log(spectrum[k - 1: k + 2] + 1e-300)
    shift = 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) != 0 else 0.0
    return 2.0 * math.pi * (k + shift) / (n_fft * dt)


def _damped_cosine(t, amplitude, omega, phase, gamma, offset):
    return amplitude * np.exp(-gamma * t) * np.cos(omega * t + phase) + offset


@dataclass
class FrequencyFit:
    """Result of :func:`fit_frequency` (SI: rad/s, 1/s)."""

    omega: float
    omega_error: float
    amplitude: float
    phase: float
    decay_rate: float
    offset: float
    omega_fft: float
    fft_relative_difference: float
    fft_resolution: float
    residual_rms: float
    periods_observed: float

    def as_dict(self) -> dict:
        return {k: float(v) for k, v in asdict(self).items()}


def fit_frequency(time, signal, omega_guess: float | None = None) -> FrequencyFit:
    """Fit ``A e^{-gamma t} cos(omega t + phi) + c`` to ``signal(time)``.

    Parameters
    ----------
    time : (frames,) array
        Times, s (uniformly spaced).
    signal : (frames,) array
        Descriptor, dimensionless (e.g. :func:`quadrupole`).
    omega_guess : float, optional
        Starting angular frequency, rad/s (default: the FFT peak).

    Returns
    -------
    FrequencyFit
        ``omega_error`` is one standard deviation from the fit covariance (residual-scaled). ``fft_resolution``
        is the un-padded FFT bin ``2 pi / T``; the FFT peak of a record of only a few periods is biased by a
        fraction of a bin (the negative-frequency image leaks into it), the fit is not.
    """
    t = np.asarray(time, float)
    y = np.asarray(signal, float)
    if t.shape != y.shape or len(t) < 8:
        raise InputError(f"fit_frequency needs matching time and signal arrays of >= 8 frames, got {len(t)}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise InputError("fit_frequency: time and signal must be finite")
    t = t - t[0]
    duration = t[-1]
    omega_fft = fft_peak(t, y)
    omega0 = omega_guess if omega_guess else omega_fft
    amplitude0 = 0.5 * (np.max(y) - np.min(y))
    offset0 = float(np.mean(y))
    phase0 = math.atan2(-np.sum((y - offset0) * np.sin(omega0 * t)), np.sum((y - offset0) * np.cos(omega0 * t)))
    p0 = [amplitude0, omega0, phase0, 0.0, offset0]
    with warnings.catch_warnings():
        # A degenerate Jacobian gives an infinite covariance; it is reported as a NaN error, not a warning.
        warnings.simplefilter("ignore", OptimizeWarning)
        params, cov = curve_fit(_damped_cosine, t, y, p0=p0, maxfev=20000)
    amplitude, omega, phase, gamma, offset = params
    if amplitude < 0:   # the same curve with a positive amplitude
        amplitude, phase = -amplitude, phase + math.pi
    phase = (phase + math.pi) % (2 * math.pi) - math.pi
    omega = abs(omega)
    if not omega * duration > math.pi:
        raise InputError(f"the trajectory covers {omega * duration / (2 * math.pi):.2f} periods of the fitted "
                         f"frequency; at least half a period is needed (run longer: --periods)")
    residual = y - _damped_cosine(t, *params)
    return FrequencyFit(
        omega=float(omega), omega_error=float(math.sqrt(cov[1, 1])) if np.isfinite(cov[1, 1]) and cov[1, 1] >= 0 else math.nan, amplitude=float(amplitude),
        phase=float(phase), decay_rate=float(gamma), offset=float(offset), omega_fft=float(omega_fft),
        fft_relative_difference=float(omega_fft / omega - 1.0), fft_resolution=float(2 * math.pi / duration),
        residual_rms=float(np.sqrt(np.mean(residual**2))), periods_observed=float(omega * duration / (2 * math.pi)))


def ring_frequency(trajectory, descriptor: str = "quadrupole", omega_guess: float | None = None) -> FrequencyFit:
    """Frequency of the n = 2 oscillation of a ring trajectory (:class:`~omm_magnets.trajectory.MagnetTrajectory`)."""
    signals = {"quadrupole": quadrupole, "fourier": radial_fourier2}
    if descriptor not in signals:
        raise InputError(f"descriptor must be one of {sorted(signals)}, got {descriptor!r}")
    return fit_frequency(trajectory.time, signals[descriptor](trajectory.positions), omega_guess)


def frequency_figure(trajectory, fit: FrequencyFit, out_png, title: str = "") -> None:
    """The descriptor against time with the fitted damped cosine, and the residual (PNG)."""
    t = trajectory.time - trajectory.time[0]
    q = quadrupole(trajectory.positions)
    model = _damped_cosine(t, fit.amplitude, fit.omega, fit.phase, fit.decay_rate, fit.offset)
    fig = Figure(figsize=(6, 4.2), dpi=100)
    FigureCanvasAgg(fig)
    top, bottom = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": (3, 1)})
    top.plot(t * 1e3, q, ".", ms=3, label="simulated quadrupole")
    top.plot(t * 1e3, model, "-", lw=1,
             label=rf"fit: $\omega$ = {fit.omega:.5g} $\pm$ {fit.omega_error:.2g} rad/s")
    top.set_ylabel("signed quadrupole")
    top.legend(fontsize=8)
    top.set_title(title, fontsize=9)
    bottom.plot(t * 1e3, q - model, ".", ms=2, color="0.4")
    bottom.set_xlabel("time (ms)")
    bottom.set_ylabel("residual")
    fig.tight_layout()
    fig.savefig(out_png)
