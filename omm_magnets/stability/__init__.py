r"""Stability of the time step (issue 15), in three modules:

* :mod:`omm_magnets.stability.rules`: the time-step rule of each route (contacts, loaded pairs, distance
  constraints, fields) and :func:`auto_time_step`, the least of them for a scene or a system, with its reason;
* :mod:`omm_magnets.stability.diagnosis`: :func:`diagnose_divergence`, one check per cause of a blow-up;
* :mod:`omm_magnets.stability.trials`: the trial runs of the stability map (:func:`run_trial`,
  :func:`largest_stable_dt`).

Their names are re-exported here (``from omm_magnets import stability; stability.auto_time_step(scene)``).
"""
from __future__ import annotations

from .diagnosis import *  # noqa: F401,F403
from .diagnosis import __all__ as _diagnosis
from .rules import *  # noqa: F401,F403
from .rules import __all__ as _rules
from .trials import *  # noqa: F401,F403
from .trials import __all__ as _trials

__all__ = [*_rules, *_diagnosis, *_trials]
