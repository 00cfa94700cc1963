"""The reductions of benchmarks/cylinder_sensitivity.py (issue 20's second part) on records with a known answer."""
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "cylinder_sensitivity.py"
spec = importlib.util.spec_from_file_location("cylinder_sensitivity", SCRIPT)
sensitivity = importlib.util.module_from_spec(spec)
spec.loader.exec_module(sensitivity)


def records(ns, v2, error, rolled=None):
    rolled = rolled if rolled is not None else [True] * len(ns)
    return [{"n": n, "v2_scaled": v if ok else None, "v2_scaled_error": e if ok else None, "rolled": ok}
            for n, v, e, ok in zip(ns, v2, error, rolled)]


def test_the_fit_recovers_an_exact_line_and_its_zero_crossing():
    ns = np.arange(8, 17)
    a, b = 0.003, -0.19
    v2 = a + b * ns**-2.0
    line = sensitivity.line_in_n2(records(ns, v2, 0.1 * v2))
    # An exact line: coefficients to rounding, chi^2 zero, N_0 = sqrt(-b/a).
    assert line["intercept"] == pytest.approx(a, rel=1e-10)
    assert line["slope"] == pytest.approx(b, rel=1e-10)
    assert line["chi2"] == pytest.approx(0.0, abs=1e-15)
    assert line["zero_crossing_n"] == pytest.approx(math.sqrt(-b / a), rel=1e-10)
    assert line["dof"] == len(ns) - 2


def test_the_fit_errors_and_chi2_follow_the_weights():
    # Noise drawn with the stated errors: the mean of chi^2 is the degrees of freedom (7); over 400 lines its sd is
    # sqrt(2 * 7 / 400) = 0.19, so 5 of them bound it.
    rng = np.random.default_rng(3)
    ns = np.arange(8, 17)
    truth = 0.003 - 0.19 * ns**-2.0
    error = 0.2 * truth                      # above the scatter floor (7.5 %), so the weights are these errors
    chi2 = [sensitivity.line_in_n2(records(ns, truth + rng.normal(scale=error), error))["chi2"] for _ in range(400)]
    assert abs(np.mean(chi2) - 7) < 5 * math.sqrt(2 * 7 / 400)


def test_threshold_is_the_smallest_n_that_rolled():
    data = records([6, 7, 8, 9, 10], [0, 0, 1e-4, 4e-4, 1e-3], [0, 0, 1e-5, 1e-5, 1e-5],
                   rolled=[False, False, True, True, True])
    result = sensitivity.threshold(data)
    assert result["threshold"] == 8 and result["largest_stalled"] == 7 and result["all_above_roll"]
    data[3]["rolled"] = False
    assert not sensitivity.threshold(data)["all_above_roll"]
