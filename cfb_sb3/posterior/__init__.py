"""The counterfactual bootstrap's worlds: draws inside the identified set, the naive model, the model sources.

* :mod:`~cfb_sb3.posterior.sampler`: :class:`PosteriorSampler` (Eqs. 5–8 draws, ``mean_model()``) and :class:`NaiveModel`;
* :mod:`~cfb_sb3.posterior.row_draws`: the same draws state by state (lazy draws, large worlds);
* :mod:`~cfb_sb3.posterior.sources`: :func:`build_sources`, demonstrations -> bounds -> a source per task.
"""

from __future__ import annotations

from cfb_sb3.posterior.sampler import NaiveModel, PosteriorSampler, SparseNaiveModel
from cfb_sb3.posterior.sources import build_sources

__all__ = ["NaiveModel", "PosteriorSampler", "SparseNaiveModel", "build_sources"]
