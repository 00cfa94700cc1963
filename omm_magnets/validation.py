"""One home for checking values: each check raises :class:`~omm_magnets.errors.InputError` naming the parameter,
its allowed range and its unit. Scenes, terms and the engine use these; the CLI's ``bounded`` type uses the same
wording."""
from __future__ import annotations

import math
import numbers

import numpy as np

from .errors import require


def _is_real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _unit(unit: str) -> str:
    return f" ({unit})" if unit else ""


def positive(name: str, value, unit: str = "") -> float:
    """``value`` as a float, which must be finite and > 0."""
    require(_is_real(value) and math.isfinite(value) and value > 0, name, f"a finite number > 0{_unit(unit)}", value)
    return float(value)


def non_negative(name: str, value, unit: str = "") -> float:
    """``value`` as a float, which must be finite and >= 0."""
    require(_is_real(value) and math.isfinite(value) and value >= 0, name, f"a finite number >= 0{_unit(unit)}",
            value)
    return float(value)


def unit_interval(name: str, value, open_high: bool = True) -> float:
    """``value`` in (0, 1) or, with ``open_high=False``, in (0, 1]."""
    ok = _is_real(value) and math.isfinite(value) and 0 < value and (value < 1 if open_high else value <= 1)
    require(ok, name, "in (0, 1)" if open_high else "in (0, 1]", value)
    return float(value)


def integer_at_least(name: str, value, low: int) -> int:
    """``value`` as an int, which must be an integer >= ``low``."""
    require(isinstance(value, numbers.Integral) and not isinstance(value, bool) and value >= low, name,
            f"an integer >= {low}", value)
    return int(value)


def finite_vector(name: str, value, length: int, unit: str = "") -> np.ndarray:
    """``value`` as a float array of shape ``(length,)`` with finite entries."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        array = None
    require(array is not None and array.shape == (length,) and bool(np.all(np.isfinite(array))), name,
            f"a finite {length}-vector{_unit(unit)}", value)
    return array


def one_of(name: str, value, allowed) -> str:
    """``value``, which must be one of ``allowed``."""
    require(value in allowed, name, f"one of {', '.join(map(str, allowed))}", value)
    return value
