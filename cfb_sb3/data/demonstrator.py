"""The wind-sensing demonstrator that produces confounded demonstrations.

The demonstrator is a per-episode mixture of *types* (``docs/design.md``, "What made it work"):

* ``"bold"`` — the optimal policy of an agent that senses the wind, by exact planning over
  (state, wind) (:meth:`cfb_sb3.core.cmdp.TabularCMDP.optimal_confounded_policy`).  It crosses the
  windy passages, stopping whenever a gust would push it into lava;
* ``"cautious"`` — the wind-blind optimal policy (planned on the true interventional model),
  which takes the calm route.  Without it the data never visit the safe route and the bounds
  there are vacuous.

Each type also acts uniformly at random with probability ``epsilon``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cfb_sb3.core.cmdp import TabularCMDP

__all__ = ["DEFAULT_CAUTIOUS_FRACTION", "DEFAULT_EPSILON", "Demonstrator", "default_demonstrator"]

#: share of episodes demonstrated by the cautious (wind-blind) type
DEFAULT_CAUTIOUS_FRACTION = 0.3
#: probability of a uniformly random action, for every type
DEFAULT_EPSILON = 0.02


@dataclass
class Demonstrator:
    """A mixture of wind-reading behaviour policies, one type drawn per episode.

    :param policies: (K, S, U, X) action probabilities of each type given state and wind.
    :param weights: (K,) probability of each type.
    :param names: a name per type.
    """

    policies: np.ndarray
    weights: np.ndarray
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        self.policies = np.asarray(self.policies, dtype=np.float64)
        self.weights = np.asarray(self.weights, dtype=np.float64)
        if self.policies.ndim != 4 or self.policies.shape[0] != self.weights.shape[0]:
            raise ValueError(f"policies must be (K, S, U, X) with K = len(weights); got {self.policies.shape}")
        if np.any(self.weights < 0) or not np.isclose(self.weights.sum(), 1.0):
            raise ValueError(f"weights must be a probability vector, got {self.weights}")
        self._cdf = np.cumsum(self.policies, axis=-1)

    def mixture(self) -> list[tuple[float, np.ndarray]]:
        """``[(weight, (S, U, X) policy), ...]``, the form :class:`TabularCMDP` takes as ``behaviour``."""
        return [(float(w), p) for w, p in zip(self.weights, self.policies, strict=True) if w > 0]

    def draw_type(self, rng: np.random.Generator) -> int:
        return int(rng.choice(len(self.weights), p=self.weights))

    def act(self, state: int, wind: int, rng: np.random.Generator, demo_type: int = 0) -> int:
        cdf = self._cdf[demo_type, state, wind]
        return int(min(np.searchsorted(cdf, rng.random() * cdf[-1], side="right"), cdf.shape[0] - 1))


def default_demonstrator(
    cmdp: TabularCMDP,
    cautious_fraction: float = DEFAULT_CAUTIOUS_FRACTION,
    epsilon: float = DEFAULT_EPSILON,
) -> Demonstrator:
    """The default demonstrator of a task: bold wind-sensing expert mixed with a cautious one.

    :param cmdp: the task's structural model (its behaviour is ignored).
    :param cautious_fraction: share of episodes of the cautious, wind-blind type, in [0, 1].
    :param epsilon: probability of a uniformly random action, in [0, 1].
    """
    if not 0.0 <= cautious_fraction <= 1.0:
        raise ValueError(f"cautious_fraction must lie in [0, 1], got {cautious_fraction}")
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon must lie in [0, 1], got {epsilon}")
    n_s, n_x, n_u = cmdp.n_states, cmdp.n_actions, cmdp.n_confounders
    uniform = np.full((n_s, n_u, n_x), 1.0 / n_x)
    bold = cmdp.optimal_confounded_policy()
    blind = cmdp.optimal_policy()  # (S, X), ignores the wind
    cautious = np.broadcast_to(blind[:, None, :], (n_s, n_u, n_x))
    policies = np.stack([(1 - epsilon) * bold + epsilon * uniform, (1 - epsilon) * cautious + epsilon * uniform])
    weights = np.array([1.0 - cautious_fraction, cautious_fraction])
    return Demonstrator(policies=policies, weights=weights, names=("bold", "cautious"))
