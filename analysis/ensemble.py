r"""Statistics over perturbed starts: what an ensemble of runs of one point says, with its uncertainty.

For a quantity ``x`` measured in ``K`` starts (the runs that gave it: a cylinder's ``v2_scaled`` exists only for the
starts that rolled) :func:`describe` gives the mean, its standard error and the spread,

.. math:: \bar x = \frac1K \sum_k x_k, \qquad s = \sqrt{\frac{\sum_k (x_k - \bar x)^2}{K - 1}}, \qquad
          \mathrm{SE} = s / \sqrt K;

for an outcome (rolled or not) :func:`proportion` gives the fraction of starts with it and its Wilson score
interval (``scipy.stats.binomtest(...).proportion_ci(method="wilson")``), which, unlike ``p +- sqrt(p(1-p)/K)``,
stays inside [0, 1] and is not empty at 0 of K or K of K; and :func:`bootstrap_v2_line` the line
``V2 = A + B N^-2`` of :func:`omm_magnets.analysis.cylinder.v2_line` through the per-N means (weighted by their
standard errors) with percentile confidence intervals of ``A``, ``B`` and the zero crossing ``N_0 = sqrt(-B/A)``
from resampling the starts of every N with replacement.
"""
from __future__ import annotations

import math

import numpy as np

from .cylinder import v2_line

#: Confidence level of every interval, unless asked otherwise.
CONFIDENCE = 0.95
#: Bootstrap resamples: the percentile interval's ends move by about 1 % of its width between two seeds at 2000.
BOOTSTRAP_RESAMPLES = 2000
#: The random stream of the bootstrap (its numbers are part of the result: fixed, so a reduction is reproducible).
BOOTSTRAP_SEED = 20261223


def describe(values) -> dict:
    """Mean, standard error, standard deviation (``ddof = 1``), min and max of the finite ``values`` (None and NaN
    dropped); ``count`` of them. With one value the standard deviation and error are None; with none, all are."""
    x = np.array([np.nan if v is None else float(v) for v in values], float)
    x = x[np.isfinite(x)]
    if not len(x):
        return {"count": 0, "mean": None, "standard_error": None, "sd": None, "min": None, "max": None}
    sd = float(np.std(x, ddof=1)) if len(x) > 1 else None
    return {"count": int(len(x)), "mean": float(np.mean(x)),
            "standard_error": sd / math.sqrt(len(x)) if sd is not None else None,
            "sd": sd, "min": float(np.min(x)), "max": float(np.max(x))}


def wilson_interval(successes: int, trials: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    r"""The Wilson score interval of a binomial proportion (``successes`` of ``trials``):

    .. math:: \frac{\hat p + z^2/2n \pm z \sqrt{\hat p(1-\hat p)/n + z^2/4n^2}}{1 + z^2/n}

    with ``z`` the normal quantile of ``(1 + confidence)/2``; from scipy's ``binomtest``."""
    from scipy.stats import binomtest
    if trials < 1 or not 0 <= successes <= trials:
        raise ValueError(f"wilson_interval: need 0 <= successes <= trials and trials >= 1, got {successes} of "
                         f"{trials}")
    interval = binomtest(int(successes), int(trials)).proportion_ci(confidence, method="wilson")
    return float(interval.low), float(interval.high)


def proportion(outcomes, confidence: float = CONFIDENCE) -> dict:
    """How many of the ``outcomes`` (booleans; None dropped) are True, the fraction and its Wilson interval."""
    known = [bool(o) for o in outcomes if o is not None]
    if not known:
        return {"successes": 0, "trials": 0, "p": None, "low": None, "high": None, "confidence": confidence}
    k, n = sum(known), len(known)
    low, high = wilson_interval(k, n, confidence)
    return {"successes": k, "trials": n, "p": k / n, "low": low, "high": high, "confidence": confidence,
            "method": "Wilson score interval"}


def _line_of_starts(ns, samples):
    """:func:`v2_line` through the per-N means of ``samples`` (arrays over starts, NaN where a start gave none)
    weighted by their standard errors; the Ns with at least one value enter."""
    points = [(n, describe(s)) for n, s in zip(ns, samples)]
    points = [(n, d) for n, d in points if d["count"]]
    return v2_line([n for n, _ in points], [d["mean"] for _, d in points],
                   [d["standard_error"] for _, d in points])


def resampled_lines(ns, samples, indices) -> dict:
    """:func:`v2_line` of many resamples at once: ``indices[n]`` an ``(R, K_n)`` array of the starts each resample
    draws at ``ns[n]``. Each resample is weighted by its own standard errors (weights estimated again, as the
    estimate's were: keeping the full ensemble's weights misses their own scatter, and the intervals then cover a
    known line in 75 % of the cases asked to cover 90 %); an N whose resample holds fewer than two distinct starts
    with a value (one rolled start drawn several times claims a zero error) or none takes the largest of the
    others' errors, :func:`v2_line`'s rule. The same weighted least squares as :func:`v2_line`, in closed form over
    the ``R`` rows: ``{"intercept", "slope", "zero_crossing_n"}`` arrays, NaN where a resample has fewer than three
    Ns with a value (the zero crossing also where the line does not cross zero)."""
    x = np.asarray(ns, float) ** -2.0
    means, errors = [], []
    for sample, index in zip(samples, indices):
        drawn = sample[index]                                     # (R, K)
        finite = np.isfinite(drawn)
        count = finite.sum(axis=1)
        mean = np.where(count > 0, np.nansum(drawn, axis=1) / np.maximum(count, 1), np.nan)
        square = np.nansum((drawn - mean[:, None]) ** 2, axis=1)
        sd = np.where(count > 1, np.sqrt(square / np.maximum(count - 1, 1)), np.nan)
        ids = np.sort(np.where(finite, index, -1), axis=1)
        distinct = (ids[:, 0] >= 0) + ((np.diff(ids, axis=1) > 0) & (ids[:, 1:] >= 0)).sum(axis=1)
        means.append(mean)
        errors.append(np.where(distinct >= 2, sd / np.sqrt(np.maximum(count, 1)), np.nan))
    mean, sigma = np.column_stack(means), np.column_stack(errors)       # (R, len(ns))
    present = np.isfinite(mean)
    known = present & np.isfinite(sigma) & (sigma > 0)
    largest = np.max(np.where(known, sigma, -np.inf), axis=1, keepdims=True)
    weighted = known.any(axis=1, keepdims=True)
    sigma = np.where(known, sigma, largest)
    weight = np.where(present, np.where(weighted, 1.0 / np.where(present & weighted, sigma, 1.0) ** 2, 1.0), 0.0)
    y = np.where(present, mean, 0.0)
    s, sx, sy = weight.sum(1), (weight * x).sum(1), (weight * y).sum(1)
    sxx, sxy = (weight * x * x).sum(1), (weight * x * y).sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = (s * sxy - sx * sy) / (s * sxx - sx * sx)
        intercept = (sy - slope * sx) / s
        enough = present.sum(axis=1) >= 3
        slope, intercept = np.where(enough, slope, np.nan), np.where(enough, intercept, np.nan)
        crossing = np.where((intercept > 0) & (slope < 0), np.sqrt(-slope / intercept), np.nan)
    return {"intercept": intercept, "slope": slope, "zero_crossing_n": crossing}


def bootstrap_v2_line(samples_by_n: dict, resamples: int = BOOTSTRAP_RESAMPLES, confidence: float = CONFIDENCE,
                      seed: int = BOOTSTRAP_SEED) -> dict | None:
    """The line ``V2 = A + B N^-2`` through an ensemble and its bootstrap confidence intervals.

    Parameters
    ----------
    samples_by_n : dict
        ``N -> [V2 of each start]`` (dimensionless ``v_inf^2 mu0 rho / B^2``; None or NaN for a start that gave
        none: it did not roll). The estimate is :func:`~omm_magnets.analysis.cylinder.v2_line` through the mean V2
        of every N with a value, weighted by ``1/SE^2`` (a mean of one start takes the largest error of the others).
    resamples : int
        Bootstrap resamples: each draws, for every N, as many starts as it has with replacement (a start that did
        not roll may be drawn, so the number of rolled starts varies as it would in a repeat), and fits again,
        weighted by its own errors (:func:`resampled_lines`).
    confidence : float
        Level of the percentile intervals.
    seed : int
        The bootstrap's random stream (``numpy.random.default_rng(seed)``).

    Returns the fit of the full ensemble (``intercept``, ``slope``, ``zero_crossing_n``, their standard errors from
    the weights, ``chi2_per_dof``) with ``intercept_interval``, ``slope_interval``, ``zero_crossing_interval`` (over
    the resamples whose line crosses zero, ``zero_crossing_defined`` of them) and the bootstrap standard deviations;
    None when the full ensemble has fewer than three Ns with a value.
    """
    ns = sorted(samples_by_n)
    samples = [np.array([np.nan if v is None else float(v) for v in samples_by_n[n]], float) for n in ns]
    fit = _line_of_starts(ns, samples)
    if fit is None:
        return None
    rng = np.random.default_rng(seed)
    draws = resampled_lines(ns, samples, [rng.integers(0, len(s), (int(resamples), len(s))) for s in samples])
    tail = 100 * (1 - confidence) / 2
    result = {**fit, "resamples": int(resamples),
              "resamples_fitted": int(np.isfinite(draws["intercept"]).sum()), "confidence": confidence,
              "method": f"percentile bootstrap over starts ({int(resamples)} resamples, starts drawn with "
                        f"replacement within each N)"}
    for name, key in (("intercept", "intercept"), ("slope", "slope"), ("zero_crossing_n", "zero_crossing")):
        values = draws[name][np.isfinite(draws[name])]
        result[f"{key}_interval"] = ([float(np.percentile(values, tail)), float(np.percentile(values, 100 - tail))]
                                     if len(values) else None)
        result[f"{key}_bootstrap_sd"] = float(np.std(values, ddof=1)) if len(values) > 1 else None
    result["zero_crossing_defined"] = int(np.isfinite(draws["zero_crossing_n"]).sum())
    return result
