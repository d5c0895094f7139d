"""Gymnasium environments that act in models drawn from the identified set (the learner's ``do(x)``).

:class:`PosteriorCMDPEnv` steps one task's tabular model — a fresh posterior draw per episode by
default, or a fixed :class:`~cfb_sb3.core.cmdp.TabularModel` (the truth, the naive model) — and emits the
observation the real environment would (``obs_table[s]``).  :class:`MultiTaskPosteriorCMDPEnv` first
draws a source task, then a model of it.  Learners thus average over many draws, as Eq. (4) does.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np

from cfb_sb3.core.checks import check_resample, check_task_weights
from gymnasium import spaces

from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.core.sources import ModelSource, SizedModelSource, WorldModel
from cfb_sb3.core.sparse_model import SparseTabularModel

__all__ = ["MultiTaskPosteriorCMDPEnv", "PosteriorCMDPEnv"]


def _check_source(source: SizedModelSource | WorldModel) -> SizedModelSource | WorldModel:
    if hasattr(source, "sample") and callable(source.sample):
        return source
    if isinstance(source, TabularModel | SparseTabularModel):
        return source
    raise ValueError(f"expected a sampler with .sample(rng) or a TabularModel, got {type(source).__name__}")


def _n_states_actions(source: SizedModelSource | WorldModel) -> tuple[int, int]:
    return int(source.n_states), int(source.n_actions)


def _check_obs_table(obs_table: np.ndarray | None, n_states: int) -> np.ndarray:
    if obs_table is None:
        return np.eye(n_states, dtype=np.float32)
    table = np.asarray(obs_table, dtype=np.float32)
    if table.ndim != 2 or table.shape[0] != n_states:
        raise ValueError(f"obs_table must have shape (S={n_states}, obs_dim), got {table.shape}")
    if not np.all(np.isfinite(table)):
        raise ValueError("obs_table must be finite")
    return table


class _ModelStepper:
    """A tabular model prepared for fast stepping (cumulative rows; padded sparse rows for a SparseTabularModel)."""

    def __init__(self, model: TabularModel | SparseTabularModel) -> None:
        self.model = model
        self.sparse = isinstance(model, SparseTabularModel)
        if isinstance(model, SparseTabularModel):
            self.succ, prob, self.rows_reward = model.padded_rows()
            self.cdf = np.cumsum(prob, axis=-1).reshape(model.n_states, model.n_actions, -1)
            self.reward = None
        else:
            self.cdf = np.cumsum(model.transition, axis=-1)
            self.reward = model.transition_reward
        self.expected_reward = model.reward
        self.terminal = model.terminal
        self.initial_cdf = np.cumsum(model.initial)

    def reset(self, rng: np.random.Generator) -> int:
        return int(
            min(
                np.searchsorted(self.initial_cdf, rng.random() * self.initial_cdf[-1], side="right"), len(self.initial_cdf) - 1
            )
        )

    def step(self, state: int, action: int, rng: np.random.Generator) -> tuple[int, float]:
        cdf = self.cdf[state, action]
        k = int(min(np.searchsorted(cdf, rng.random() * cdf[-1], side="right"), cdf.shape[0] - 1))
        if self.sparse:
            row = state * self.cdf.shape[1] + action
            return int(self.succ[row, k]), float(self.rows_reward[row, k])
        nxt = k
        r = self.expected_reward[state, action] if self.reward is None else self.reward[state, action, nxt]
        return nxt, float(r)


class PosteriorCMDPEnv(gym.Env):
    """One task's posterior (or a fixed model) as a Gymnasium environment.

    ## Description
    Each episode acts in a tabular interventional model: by default a fresh draw from the
    :class:`~cfb_sb3.posterior.sampler.PosteriorSampler` at every reset.

    ## Action Space
    ``Discrete(X)``.

    ## Observation
    ``obs_table[s]`` as float32 (one-hot states when no table is given).

    ## Rewards
    ``transition_reward[s, x, s']`` when the model has it, else ``reward[s, x]``.

    ## Termination
    Entering a terminal state of the model terminates; ``max_steps`` decisions truncate.

    :param sampler_or_model: a sampler with ``sample(rng) -> TabularModel`` (``PosteriorSampler``,
        ``NaiveModel``) or a fixed :class:`~cfb_sb3.core.cmdp.TabularModel`.
    :param obs_table: (S, obs_dim) observation per state; ``None`` gives one-hot states.
    :param max_steps: time limit of an episode.
    :param resample: ``"reset"`` (a new model every episode), ``"never"`` (one model for the env's
        life, drawn at the first reset) or an int ``k`` (a new model every ``k`` episodes).
    :param seed: seeds ``np_random`` (also possible through ``reset(seed=...)``).
    :param success: optional (S,) bool; ``info["is_success"]`` flags entering such a state.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        sampler_or_model: SizedModelSource | WorldModel,
        obs_table: np.ndarray | None = None,
        max_steps: int = 512,
        resample: str | int = "reset",
        seed: int | None = None,
        success: np.ndarray | None = None,
    ) -> None:
        super().__init__()
        self.source = _check_source(sampler_or_model)
        n_s, n_x = _n_states_actions(self.source)
        self.n_states, self.n_actions = n_s, n_x
        self.obs_table = _check_obs_table(obs_table, n_s)
        if isinstance(max_steps, bool) or not isinstance(max_steps, int | np.integer) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
        self.max_steps = int(max_steps)
        self.resample = check_resample(resample)
        if success is not None:
            success = np.asarray(success, dtype=bool)
            if success.shape != (n_s,):
                raise ValueError(f"success must have shape ({n_s},), got {success.shape}")
        self.success = success
        low = min(0.0, float(self.obs_table.min()))
        high = max(1.0, float(self.obs_table.max()))
        self.observation_space = spaces.Box(low, high, shape=(self.obs_table.shape[1],), dtype=np.float32)
        self.action_space = spaces.Discrete(n_x)
        self.reward_range = (-float("inf"), float("inf"))
        self._stepper: _ModelStepper | None = None
        self._episodes_on_model = 0
        self.n_models_drawn = 0
        self.state = 0
        self.steps = 0
        if seed is not None:
            super().reset(seed=seed)

    @property
    def model(self) -> TabularModel | SparseTabularModel | None:
        """The model of the current episode."""
        return None if self._stepper is None else self._stepper.model

    def _draw(self) -> None:
        src = self.source
        fixed = isinstance(src, TabularModel | SparseTabularModel) and not hasattr(src, "sample")
        # fixed: a bare model (no .sample), checked just above; else a model source
        model = cast(WorldModel, src) if fixed else cast(ModelSource, src).sample(self.np_random)
        if model.n_states != self.n_states or model.n_actions != self.n_actions:
            raise ValueError(
                f"drawn model has (S, X)={(model.n_states, model.n_actions)}, expected {(self.n_states, self.n_actions)}"
            )
        self._stepper = _ModelStepper(model)
        self._episodes_on_model = 0
        self.n_models_drawn += 1

    def _need_draw(self, seeded: bool) -> bool:
        if self._stepper is None:
            return True
        if self.resample == "never":
            return False
        if self.resample == "reset" or seeded:
            return True
        return self._episodes_on_model >= int(self.resample)

    def _begin_episode(self, seeded: bool) -> int:
        """Draw a model if the resample rule asks for one, then an initial state (with ``self.np_random``)."""
        if self._need_draw(seeded):
            self._draw()
        assert self._stepper is not None
        self._episodes_on_model += 1
        self.state = self._stepper.reset(self.np_random)
        self.steps = 0
        return self.state

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        state = self._begin_episode(seed is not None)
        return self.obs_table[state].copy(), {"state": state}

    def step(self, action: int | np.integer) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._stepper is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        nxt, reward = self._stepper.step(self.state, int(action), self.np_random)
        self.state = nxt
        self.steps += 1
        terminated = bool(self._stepper.terminal[nxt])
        truncated = not terminated and self.steps >= self.max_steps
        info: dict[str, Any] = {"state": nxt}
        if self.success is not None:
            info["is_success"] = bool(self.success[nxt])
        return self.obs_table[nxt].copy(), reward, terminated, truncated, info


class MultiTaskPosteriorCMDPEnv(gym.Env):
    """Several source tasks' posteriors: each reset draws a task, then a model of that task.

    Tasks may differ in their number of states; they must share the action count and ``obs_dim``.

    :param samplers: one sampler (or fixed model) per source task.
    :param obs_tables: one (S_i, obs_dim) table per task (``None`` entries: one-hot, only if all tasks
        have the same number of states).
    :param task_weights: probability of each task (default uniform).
    :param max_steps: time limit of an episode.
    :param resample: as :class:`PosteriorCMDPEnv`, per task.
    :param seed: seeds ``np_random``.
    :param successes: optional per-task (S_i,) bool masks for ``info["is_success"]``.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        samplers: Sequence[SizedModelSource | WorldModel],
        obs_tables: Sequence[np.ndarray | None] | None = None,
        task_weights: Sequence[float] | None = None,
        max_steps: int = 512,
        resample: str | int = "reset",
        seed: int | None = None,
        successes: Sequence[np.ndarray | None] | None = None,
    ) -> None:
        super().__init__()
        samplers = list(samplers)
        if not samplers:
            raise ValueError("samplers must hold at least one task")
        n = len(samplers)
        obs_tables = [None] * n if obs_tables is None else list(obs_tables)
        successes = [None] * n if successes is None else list(successes)
        if len(obs_tables) != n or len(successes) != n:
            raise ValueError(f"got {n} samplers but {len(obs_tables)} obs_tables and {len(successes)} successes")
        self.envs = [
            PosteriorCMDPEnv(s, o, max_steps=max_steps, resample=resample, success=c)
            for s, o, c in zip(samplers, obs_tables, successes, strict=True)
        ]
        dims = {e.observation_space.shape for e in self.envs}
        acts = {e.n_actions for e in self.envs}
        if len(dims) != 1 or len(acts) != 1:
            raise ValueError(f"tasks must share obs_dim and action count; got shapes {dims} and action counts {acts}")
        self.task_weights = check_task_weights(task_weights, n)
        low = min(0.0, *(float(e.obs_table.min()) for e in self.envs))
        high = max(1.0, *(float(e.obs_table.max()) for e in self.envs))
        self.observation_space = spaces.Box(low, high, shape=(self.envs[0].obs_table.shape[1],), dtype=np.float32)
        self.action_space = spaces.Discrete(self.envs[0].n_actions)
        self.task = 0
        if seed is not None:
            super().reset(seed=seed)

    @property
    def current(self) -> PosteriorCMDPEnv:
        return self.envs[self.task]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.task = int(self.np_random.choice(len(self.envs), p=self.task_weights))
        env = self.current
        env.np_random = self.np_random  # one stream of randomness for every task
        state = env._begin_episode(seed is not None)
        return env.obs_table[state].copy(), {"state": state, "task": self.task}

    def step(self, action: int | np.integer) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.current.step(action)
        info["task"] = self.task
        return obs, reward, terminated, truncated, info
