"""The identified set's dense containers: :class:`ObservationalStatistics` and :class:`CausalBounds`.

Both estimators build them — the dense arrays of :mod:`cfb_sb3.identification.bounds` and the per-row
storage of :mod:`cfb_sb3.identification.sparse` (whose ``to_dense()`` returns them) — so they live below both.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from cfb_sb3.identification.observations import BoundsView, StatisticsView
from cfb_sb3.identification.reward_fit import PotentialFit

__all__ = ["CausalBounds", "ObservationalStatistics"]


@dataclass
class ObservationalStatistics(StatisticsView):
    """Observational quantities of one task, estimated from data or computed exactly.

    :param p_x: (S, X) ``p(x | s)``; zero rows for unvisited and terminal states.
    :param p_next: (S, X, S) ``p(s' | x, s)``; zero rows where ``p_x`` is zero.
    :param r: (S, X) ``r(s, x) = E[Y | s, x]`` (zero where unseen).
    :param landing_reward: (S, S) ``g(s, s') = E[Y | s, s']`` over every observed transition (any action).
    :param landing_seen: (S, S) bool, the pairs ``(s, s')`` with an observed transition.
    :param visited: (S,) bool, the non-terminal states with observed decisions.
    :param terminal: (S,) bool, absorbing zero-reward states.
    :param initial: (S,) initial state distribution.
    :param reward_range: ``(a, b)`` containing every reward.
    :param counts: optional (S, X, S) transition counts ``n(s, x, s')`` (finite-sample posterior).
    """

    p_x: np.ndarray
    p_next: np.ndarray
    r: np.ndarray
    landing_reward: np.ndarray
    landing_seen: np.ndarray
    visited: np.ndarray
    terminal: np.ndarray
    initial: np.ndarray
    reward_range: tuple[float, float]
    counts: np.ndarray | None = None

    @property
    def joint(self) -> np.ndarray:
        """(S, X, S) ``p(s', x | s)``."""
        return self.p_x[..., None] * self.p_next

    @property
    def observed_successors(self) -> np.ndarray:
        """(S, X, S) bool: ``p(s' | x, s) > 0``."""
        return self.p_next > 0


@dataclass
class CausalBounds(BoundsView):
    """The identified set of one task's interventional model, and what a sampler needs to draw from it.

    :param transition_lower: (S, X, S) lower bound on ``T`` (Eq. 5, or Eq. 13).
    :param transition_upper: (S, X, S) upper bound on ``T`` (Eq. 6, or Eq. 13).
    :param reward_lower: (S, X) lower bound on ``R`` (Eq. 7, or Eq. 14).
    :param reward_upper: (S, X) upper bound on ``R`` (Eq. 8, or Eq. 14).
    :param statistics: the observational statistics the bounds come from.
    :param support: (S, X, S) bool support of the misaligned mass (observed successors included).
    :param reward_model: ``"potential"``, ``"transition"`` or ``"manski"``.
    :param shrink: (S, X) factor ``λ`` with which a sampler mixes ``q`` into ``p(· | x, s)`` so that
        draws respect weak confounding (``1`` everywhere for Manski bounds).
    :param alpha: weak-confounding constant ``α`` (``None`` for Manski bounds).
    :param beta: weak-confounding constant ``β`` (``None`` for Manski bounds).
    :param potential_fit: the landing-reward fit of ``reward_model="potential"`` (its ``residual`` says how
        well the observed rewards follow the assumed form).
    """

    transition_lower: np.ndarray
    transition_upper: np.ndarray
    reward_lower: np.ndarray
    reward_upper: np.ndarray
    statistics: ObservationalStatistics
    support: np.ndarray
    reward_model: str
    shrink: np.ndarray
    alpha: float | None = None
    beta: float | None = None
    potential_fit: PotentialFit | None = None

    # the estimated quantities, by the names the paper uses (more in BoundsView)
    @property
    def p_next(self) -> np.ndarray:
        return self.statistics.p_next

    @property
    def joint(self) -> np.ndarray:
        """(S, X, S) ``p(s', x | s)``."""
        return self.statistics.joint

    @property
    def landing_reward(self) -> np.ndarray:
        """(S, S) ``g(s, s')`` (meaningful where :attr:`landing_seen`)."""
        return self.statistics.landing_reward

    @property
    def landing_seen(self) -> np.ndarray:
        return self.statistics.landing_seen

    @functools.cached_property
    def _identified_landing(self) -> tuple[np.ndarray, np.ndarray]:
        return _landing_known(self.statistics, self.potential_fit)

    @property
    def landing_known(self) -> np.ndarray:
        """(S, S) bool: the pairs whose landing reward is identified (observed, or reached by the potential fit)."""
        return self._identified_landing[0]

    @property
    def landing_value(self) -> np.ndarray:
        """(S, S) identified landing reward (observed ``g``, or the potential fit's prediction; 0 elsewhere)."""
        return self._identified_landing[1]

    def contains(self, transition: np.ndarray, reward: np.ndarray | None = None, atol: float = 1e-9) -> bool:
        """Whether a model ``(T, R)`` lies inside the bounds (elementwise, to ``atol``)."""
        ok = bool(np.all(transition >= self.transition_lower - atol) and np.all(transition <= self.transition_upper + atol))
        if reward is not None:
            ok &= bool(np.all(reward >= self.reward_lower - atol) and np.all(reward <= self.reward_upper + atol))
        return ok


def _landing_known(stats: ObservationalStatistics, fit: PotentialFit | None) -> tuple[np.ndarray, np.ndarray]:
    """``(known, value)``: the identified landing rewards (observed pairs, plus what ``fit`` reaches)."""
    if fit is None:
        return stats.landing_seen, stats.landing_reward
    predicted, reached = fit.predict()
    a, b = stats.reward_range
    predicted = np.clip(predicted, a, b)  # the reward range is part of the data's contract
    known = stats.landing_seen | reached
    return known, np.where(stats.landing_seen, stats.landing_reward, np.where(reached, predicted, 0.0))
