"""One conversion of parameters to JSON types, for everything a run writes (scene and term parameters, checkpoints).

Tuples, lists and arrays become lists, numpy scalars Python numbers, dicts keep their keys; everything else is
returned unchanged (``json.dumps(plain(x), default=str)`` then writes any other object as its text).
"""
from __future__ import annotations

import numpy as np


def plain(value):
    """``value`` with tuples, lists and arrays as (nested) lists and numpy scalars as Python numbers."""
    if isinstance(value, dict):
        return {key: plain(item) for key, item in value.items()}
    if isinstance(value, (tuple, list)):
        return [plain(item) for item in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


__all__ = ["plain"]
