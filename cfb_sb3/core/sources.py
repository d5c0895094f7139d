"""What a learner draws its worlds from: the :class:`ModelSource` protocol and the fixed-model source.

Every meta-learner (MAML, pretrained PPO, RL², DPT) and every tabular environment asks a *model source*
for the world of the next episode, task or iteration: a :class:`~cfb_sb3.posterior.sampler.PosteriorSampler`
(a fresh draw inside the identified set, Eq. 4), a naive plug-in model (:class:`~cfb_sb3.posterior.sampler.NaiveModel`,
its own point mass) or a fixed model (the truth, one posterior mean) — :class:`FixedModelSource`.
:class:`FixedRows` serves a fixed model behind the lazy per-state interface of
:class:`~cfb_sb3.posterior.row_draws.RowSampler`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, TypeAlias, TypeVar, cast, runtime_checkable

import numpy as np

from cfb_sb3.core.cmdp import TabularCMDP, TabularModel
from cfb_sb3.core.sparse_model import SparseTabularModel, sparse_rows

__all__ = [
    "FixedModelSource",
    "FixedRows",
    "LazyModelSource",
    "LazyRows",
    "ModelSource",
    "ModelSources",
    "PointMass",
    "SizedModelSource",
    "SourcesLike",
    "WorldModel",
]

#: a world to act in: a dense or a sparse interventional tabular model
WorldModel: TypeAlias = TabularModel | SparseTabularModel


@runtime_checkable
class ModelSource(Protocol):
    """A source of interventional worlds: ``sample(rng)`` returns the world to act in next.

    Sources with ``n_states`` / ``n_actions`` (:class:`SizedModelSource`) and ``lazy_rows()``
    (:class:`LazyModelSource`) also serve lazily drawing environments
    (:class:`~cfb_sb3.tabular_envs.posterior_vec_env.PosteriorVecEnv` with ``lazy=True``).
    """

    def sample(self, rng: np.random.Generator | None = None) -> WorldModel: ...


#: one source, or a list of them (one per task), as the learners and environments take them
ModelSources: TypeAlias = ModelSource | Sequence[ModelSource]
#: :data:`ModelSources` where a bare :class:`~cfb_sb3.core.cmdp.TabularModel` stands for a fixed source
SourcesLike: TypeAlias = ModelSource | TabularModel | Sequence[ModelSource | TabularModel]


class SizedModelSource(ModelSource, Protocol):
    """A :class:`ModelSource` that knows the sizes of its worlds before drawing one."""

    @property
    def n_states(self) -> int: ...

    @property
    def n_actions(self) -> int: ...


class LazyRows(Protocol):
    """The rows of a source's worlds drawn state by state (:class:`~cfb_sb3.posterior.row_draws.RowSampler`,
    :class:`FixedRows`): what a lazily drawing environment reads (see :mod:`cfb_sb3.posterior.row_draws`)."""

    @property
    def n_states(self) -> int: ...

    @property
    def n_actions(self) -> int: ...

    @property
    def width(self) -> int: ...

    @property
    def terminal(self) -> np.ndarray: ...

    @property
    def initial(self) -> np.ndarray: ...

    @property
    def has_potentials(self) -> bool: ...

    def draw_potentials(self, n: int, rng: np.random.Generator | None) -> np.ndarray | None: ...

    def draw_rows(
        self,
        states: np.ndarray,
        rng: np.random.Generator,
        potentials: np.ndarray | None = None,
        worlds: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]: ...


class LazyModelSource(SizedModelSource, Protocol):
    """A :class:`SizedModelSource` whose worlds can also be drawn state by state (``lazy_rows()``)."""

    def lazy_rows(self) -> LazyRows: ...


_Model = TypeVar("_Model", bound="PointMass")


class PointMass:
    """A model that is its own posterior: ``sample()`` and ``mean_model()`` return it (the naive models)."""

    def sample(self: _Model, rng: np.random.Generator | None = None) -> _Model:
        """The model itself (a point mass)."""
        return self

    def lazy_rows(self) -> FixedRows:
        """The model's rows behind the lazy-draw interface (:class:`FixedRows`)."""
        # a point mass is a model: its subclasses (NaiveModel, SparseNaiveModel) derive from one
        return FixedRows.from_model(cast(WorldModel, self))

    def mean_model(self: _Model) -> _Model:
        return self


class FixedModelSource:
    """A source that always returns the same model: the truth (oracle variants, adaptation), or one fixed
    world such as a posterior mean.

    :param model: the :class:`~cfb_sb3.core.cmdp.TabularModel` to return, or a
        :class:`~cfb_sb3.core.cmdp.TabularCMDP` whose true interventional model is used.
    """

    def __init__(self, model: TabularModel | TabularCMDP) -> None:
        if isinstance(model, TabularCMDP):
            model = TabularModel.from_cmdp(model)
        if not isinstance(model, TabularModel):
            raise ValueError(f"model must be a TabularModel or TabularCMDP, got {type(model).__name__}")
        self.model = model

    @property
    def n_states(self) -> int:
        return self.model.n_states

    @property
    def n_actions(self) -> int:
        return self.model.n_actions

    def sample(self, rng: np.random.Generator | None = None) -> TabularModel:
        """The fixed model (``rng`` is accepted for the :class:`ModelSource` protocol and unused)."""
        return self.model

    def mean_model(self) -> TabularModel:
        return self.model

    def lazy_rows(self) -> FixedRows:
        """The fixed model's rows behind the lazy-draw interface (``PosteriorVecEnv(lazy=True)``)."""
        return FixedRows.from_model(self.model)


class FixedRows:
    """A fixed model (the naive model, the truth) behind the :class:`RowSampler` interface: no randomness.

    :param succ: (S * X, K) successors (``sparse_rows`` layout).
    :param prob: (S * X, K) probabilities (pads 0).
    :param reward: (S * X, K) landing rewards.
    :param expected: (S, X) expected rewards.
    :param terminal: (S,) bool.
    :param initial: (S,) initial distribution.
    """

    has_potentials = False

    def __init__(
        self,
        succ: np.ndarray,
        prob: np.ndarray,
        reward: np.ndarray,
        expected: np.ndarray,
        terminal: np.ndarray,
        initial: np.ndarray,
    ) -> None:
        n_s, n_x = expected.shape
        self.n_states, self.n_actions = int(n_s), int(n_x)
        self.width = int(succ.shape[1])
        self._succ = succ.reshape(n_s, n_x, -1)
        self._prob = prob.reshape(n_s, n_x, -1)
        self._reward = reward.reshape(n_s, n_x, -1)
        self._expected = np.asarray(expected, dtype=np.float64)
        self.terminal = np.asarray(terminal, dtype=bool).copy()
        self.initial = np.asarray(initial, dtype=np.float64).copy()

    @classmethod
    def from_model(cls, model: WorldModel) -> FixedRows:
        """Rows of a :class:`~cfb_sb3.core.cmdp.TabularModel` (or any model with ``padded_rows()``)."""
        if hasattr(model, "padded_rows"):
            succ, prob, reward = model.padded_rows()
        else:
            succ, cdf, reward = sparse_rows(model.transition, model.reward, model.terminal, model.transition_reward)
            prob = np.diff(cdf, axis=1, prepend=0.0)
        return cls(succ, prob, reward, model.reward, model.terminal, model.initial)

    def draw_potentials(self, n: int, rng: np.random.Generator | None) -> None:
        return None

    def draw_rows(
        self,
        states: np.ndarray,
        rng: np.random.Generator,
        potentials: np.ndarray | None = None,
        worlds: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The (fixed) rows of ``states``: ``(succ, prob, reward, expected)`` as :meth:`RowSampler.draw_rows`."""
        states = np.asarray(states, dtype=np.int64)
        return self._succ[states], self._prob[states].copy(), self._reward[states].copy(), self._expected[states].copy()
