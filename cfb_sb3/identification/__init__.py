"""Partial identification of the interventional model from confounded demonstrations (paper §3.1, appendix C).

* :mod:`~cfb_sb3.identification.observations`: what a dataset must hold, the statistics / bounds protocols;
* :mod:`~cfb_sb3.identification.bounds`: Manski bounds (Eqs. 5–8) and weak-confounding bounds (Eqs. 13–14),
  dense, with the dense-or-sparse choice;
* :mod:`~cfb_sb3.identification.sparse`: the same identified set stored per ``(s, x)`` row, for large worlds;
* :mod:`~cfb_sb3.identification.reward_fit`: the potential-shaping reward model, fitted on the observed pairs;
* :mod:`~cfb_sb3.identification.reward_potential`: the fitted model (``PotentialFit``) and what it predicts;
* :mod:`~cfb_sb3.identification.reward_completion`: the potentials the fit leaves undetermined, drawn.

See ``docs/design.md`` for the assumptions each option makes.
"""

from __future__ import annotations

from cfb_sb3.identification.bounds import (
    DATA_COLUMNS,
    SPARSE_ABOVE,
    CausalBounds,
    ObservationalStatistics,
    bounds_from_statistics,
    exact_statistics,
    fit_landing_rewards,
    manski_bounds,
    statistics_from_data,
    weak_confounding_bounds,
    weak_confounding_constants,
)
from cfb_sb3.identification.observations import BoundsView, StatisticsView
from cfb_sb3.identification.sparse import SparseBounds, SparseStatistics

__all__ = [
    "DATA_COLUMNS",
    "SPARSE_ABOVE",
    "BoundsView",
    "CausalBounds",
    "ObservationalStatistics",
    "SparseBounds",
    "SparseStatistics",
    "StatisticsView",
    "bounds_from_statistics",
    "exact_statistics",
    "fit_landing_rewards",
    "manski_bounds",
    "statistics_from_data",
    "weak_confounding_bounds",
    "weak_confounding_constants",
]
