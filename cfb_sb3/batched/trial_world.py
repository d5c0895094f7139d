"""K learners' RL² trial worlds, ``n_envs`` copies each, stepped together in numpy.

Each copy is :class:`~cfb_sb3.rl2.RL2TrialEnv` over one fixed task model (``make_rl2_adaptation_env``: the
task's true interventional model, :class:`~cfb_sb3.core.sources.FixedModelSource`) inside SB3's ``DummyVecEnv``:

* a step from ``s`` with action ``x`` inverts the CDF of ``T(· | s, x)`` over the model's sparse successor rows
  (``RL2TrialEnv``'s own rows: ``searchsorted(cdf, u, side="right")``, clamped) and pays
  ``transition_reward[s, x, s']``;
* an *inner* episode ends on entering a terminal state or after ``max_steps`` steps; the next inner episode
  starts from ``s_0 ~ initial`` in the same model, and the trial (the env's episode) ends with inner episode
  ``episodes_per_trial``: ``terminated`` if that one entered a terminal state, else ``truncated``;
* the observation is ``[obs_table[s], one_hot(a_prev), r_prev, d_prev]`` (float32): zeros for the previous
  action, reward and done at a trial's first step, ``d_prev = 1`` on the first step of every later inner
  episode;
* a finished trial restarts at once (``DummyVecEnv``'s auto-reset), its last observation reported as the
  terminal observation.

Tasks of different sizes are padded (padding successors have CDF 1, padding states are never entered).  The
uniforms are passed in by the caller, so the stepper holds no random state: uniform ``u_step`` draws the
successor and ``u_reset`` the initial state of a copy that starts a new inner episode or a new trial (it does
one or the other, never both), in the order ``RL2TrialEnv`` draws them from its ``np_random``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import gymnasium as gym
import numpy as np

from cfb_sb3 import TabularCMDP
from cfb_sb3.batched._compat_rl2 import FixedModelSource, TabularModel, model_rows

__all__ = ["BatchedTrialWorld", "TrialStep", "trial_observation_space"]


class TrialStep(NamedTuple):
    """What one step of all copies returns.

    :param obs: ``(N, obs_dim)`` float32 next observations (after any auto-reset).
    :param terminal_obs: ``(N, obs_dim)`` the observation the step produced before an auto-reset (equal to
        ``obs`` for the copies whose trial goes on).
    :param reward: ``(N,)`` float64 rewards.
    :param terminated: ``(N,)`` the trial ended with a terminal inner episode.
    :param truncated: ``(N,)`` the trial ended with an inner episode cut by the time limit.
    :param done: ``terminated | truncated``.
    :param inner_ended: indices of the copies whose inner episode ended.
    :param inner_return: undiscounted return of those inner episodes (float64).
    :param inner_length: their lengths.
    :param inner_index: their index within their trial.
    :param inner_success: whether each visited a success state (False for tasks without a success mask).
    """

    obs: np.ndarray
    terminal_obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    done: np.ndarray
    inner_ended: np.ndarray
    inner_return: np.ndarray
    inner_length: np.ndarray
    inner_index: np.ndarray
    inner_success: np.ndarray


def _as_model(task: TabularCMDP | TabularModel) -> TabularModel:
    return FixedModelSource(task).model


class BatchedTrialWorld:
    """``n_envs`` RL² trial envs over each of K fixed task models.

    :param tasks: learner ``k``'s task, a :class:`~cfb_sb3.TabularCMDP` (its true model, ``obs_table`` and
        ``success``, as ``make_rl2_adaptation_env`` reads them) or a :class:`~cfb_sb3.core.cmdp.TabularModel`
        (then give ``obs_tables``); learners may share one object.
    :param n_envs: copies per learner.
    :param episodes_per_trial: inner episodes per trial.
    :param max_steps: time limit of an inner episode.
    :param obs_tables: per learner ``(S, obs_dim)`` observations (default: each CMDP's ``obs_table``).
    :param success: per learner ``(S,)`` success masks (default: each CMDP's ``success``, if any).
    """

    def __init__(
        self,
        tasks: Sequence[TabularCMDP | TabularModel],
        n_envs: int,
        *,
        episodes_per_trial: int = 2,
        max_steps: int = 128,
        obs_tables: Sequence[np.ndarray] | None = None,
        success: Sequence[np.ndarray | None] | None = None,
    ) -> None:
        if len(tasks) < 1:
            raise ValueError("BatchedTrialWorld needs at least one task, got none")
        for name, value in (("n_envs", n_envs), ("episodes_per_trial", episodes_per_trial), ("max_steps", max_steps)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        for name, given in (("obs_tables", obs_tables), ("success", success)):
            if given is not None and len(given) != len(tasks):
                raise ValueError(f"{name} must hold one entry per learner ({len(tasks)}), got {len(given)}")
        self.n_learners, self.n_envs = len(tasks), int(n_envs)
        self.episodes_per_trial, self.max_steps = int(episodes_per_trial), int(max_steps)
        unique: list[int] = []  # first learner of each distinct task object
        task_of = []
        for k, obj in enumerate(tasks):
            found = next((i for i, u in enumerate(unique) if tasks[u] is obj), None)
            if found is None:
                unique.append(k)
                found = len(unique) - 1
            task_of.append(found)
        models, tables, masks = [], [], []
        for k in unique:
            task = tasks[k]
            if not isinstance(task, TabularCMDP | TabularModel):
                raise ValueError(f"every task must be a TabularCMDP or TabularModel, got {type(task).__name__}")
            table = getattr(task, "obs_table", None) if obs_tables is None else obs_tables[k]
            if table is None:
                raise ValueError(f"task of learner {k} carries no obs_table; pass obs_tables")
            mask = getattr(task, "success", None) if success is None else success[k]
            models.append(_as_model(task))
            tables.append(np.asarray(table, dtype=np.float32))
            masks.append(None if mask is None else np.asarray(mask, dtype=bool))
        n_actions = {m.n_actions for m in models}
        dims = {t.shape[1] for t in tables}
        if len(n_actions) != 1 or len(dims) != 1:
            raise ValueError(f"all tasks must share the actions and observation size, got {sorted(n_actions)}, {sorted(dims)}")
        self.n_actions, self.task_obs_dim = n_actions.pop(), dims.pop()
        for m, t in zip(models, tables, strict=True):
            if t.shape[0] != m.n_states:
                raise ValueError(f"an obs_table has {t.shape[0]} rows for a model of {m.n_states} states")
        self._build_tables(models, tables, masks)
        self.has_success = np.array([m is not None for m in masks])
        self.task_of = np.asarray(task_of, dtype=np.int64)
        n = self.n_copies
        self._copy_task = np.repeat(self.task_of, self.n_envs)
        self.state = np.zeros(n, dtype=np.int64)
        self.inner_index = np.zeros(n, dtype=np.int64)
        self.inner_t = np.zeros(n, dtype=np.int64)
        self.inner_return = np.zeros(n)
        self.inner_success = np.zeros(n, dtype=bool)

    def _build_tables(self, models: list[TabularModel], tables: list[np.ndarray], masks: list[np.ndarray | None]) -> None:
        """The padded ``(task, ...)`` tables: successor rows, terminal flags, initial CDFs, success, observations."""
        rows = [model_rows(m) for m in models]
        n_t, n_s, n_x = len(models), max(m.n_states for m in models), self.n_actions
        width = max(r[0].shape[1] for r in rows)
        self._succ = np.zeros((n_t, n_s * n_x, width), dtype=np.int64)
        self._cdf = np.ones((n_t, n_s * n_x, width))
        self._rew = np.zeros((n_t, n_s * n_x, width))
        self._terminal = np.zeros((n_t, n_s), dtype=bool)
        self._init_cdf = np.ones((n_t, n_s))
        self._success = np.zeros((n_t, n_s), dtype=bool)
        self._obs_table = np.zeros((n_t, n_s, self.task_obs_dim), dtype=np.float32)
        self._n_states = np.array([m.n_states for m in models], dtype=np.int64)
        self._width = np.array([r[0].shape[1] for r in rows], dtype=np.int64)
        for t, (m, (succ, cdf, rew)) in enumerate(zip(models, rows, strict=True)):
            s, w = m.n_states, succ.shape[1]
            self._succ[t, : s * n_x, :w], self._cdf[t, : s * n_x, :w], self._rew[t, : s * n_x, :w] = succ, cdf, rew
            self._terminal[t, :s] = m.terminal
            init = np.clip(m.initial, 0.0, None)
            if init.sum() <= 0:
                raise ValueError(f"the model of task {t} has an initial distribution without mass: {m.initial}")
            icdf = np.cumsum(init) / init.sum()
            icdf[-1] = 1.0
            self._init_cdf[t, :s] = icdf
            if masks[t] is not None:
                self._success[t, :s] = masks[t]
            self._obs_table[t, :s] = tables[t]

    @property
    def n_copies(self) -> int:
        """``K * n_envs``."""
        return self.n_learners * self.n_envs

    @property
    def obs_dim(self) -> int:
        """Observation size: the task's, plus the previous action (one-hot), reward and done."""
        return self.task_obs_dim + self.n_actions + 2

    def learner_has_success(self) -> np.ndarray:
        """``(K,)``: whether learner ``k``'s task has a success mask (``success_rate`` is NaN otherwise)."""
        return self.has_success[self.task_of]

    def _initial_states(self, ids: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
        task = self._copy_task[ids]
        s = (self._init_cdf[task] <= uniforms[:, None]).sum(1)
        return np.minimum(s, self._n_states[task] - 1)

    def _observe(self, state: np.ndarray, action: np.ndarray | None, reward: np.ndarray, done: np.ndarray) -> np.ndarray:
        d, n_x = self.task_obs_dim, self.n_actions
        obs = np.zeros((state.size, d + n_x + 2), dtype=np.float32)
        obs[:, :d] = self._obs_table[self._copy_task, state]
        if action is not None:
            obs[np.arange(state.size), d + action] = 1.0
        obs[:, -2] = reward
        obs[:, -1] = done
        return obs

    def _start_trials(self, ids: np.ndarray, uniforms: np.ndarray) -> None:
        self.state[ids] = self._initial_states(ids, uniforms)
        self.inner_index[ids] = 0
        self.inner_t[ids] = 0
        self.inner_return[ids] = 0.0
        self.inner_success[ids] = self._success[self._copy_task[ids], self.state[ids]]

    def reset(self, uniforms: np.ndarray) -> np.ndarray:
        """Start every copy's first trial; return the ``(N, obs_dim)`` observations.

        :param uniforms: ``(N,)`` uniforms in ``[0, 1)`` for the initial states.
        """
        ids = np.arange(self.n_copies)
        self._start_trials(ids, np.asarray(uniforms, dtype=np.float64))
        zeros = np.zeros(self.n_copies)
        return self._observe(self.state, None, zeros, zeros)

    def step(self, actions: np.ndarray, u_step: np.ndarray, u_reset: np.ndarray) -> TrialStep:
        """Step every copy with its action.

        :param actions: ``(N,)`` integer actions in ``[0, X)``.
        :param u_step: ``(N,)`` uniforms for the successors.
        :param u_reset: ``(N,)`` uniforms for the initial states of the copies that restart (others unused).
        """
        actions = np.asarray(actions, dtype=np.int64)
        task = self._copy_task
        row = self.state * self.n_actions + actions
        cdf = self._cdf[task, row]
        j = np.minimum((cdf <= u_step[:, None]).sum(1), self._width[task] - 1)
        nxt = self._succ[task, row, j]
        reward = self._rew[task, row, j]
        self.inner_t += 1
        self.inner_return += reward
        self.inner_success |= self._success[task, nxt]
        inner_term = self._terminal[task, nxt]
        inner_trunc = ~inner_term & (self.inner_t >= self.max_steps)
        ended_mask = inner_term | inner_trunc
        ended = np.flatnonzero(ended_mask)
        ret, length = self.inner_return[ended], self.inner_t[ended]
        index, succ = self.inner_index[ended], self.inner_success[ended]
        self.inner_index[ended] += 1
        trial_end = ended_mask & (self.inner_index >= self.episodes_per_trial)
        terminated, truncated = inner_term & trial_end, inner_trunc & trial_end
        self.state = nxt
        restart = np.flatnonzero(ended_mask & ~trial_end)
        if restart.size:  # the next inner episode of the same trial
            self.state[restart] = self._initial_states(restart, u_reset[restart])
            self.inner_t[restart] = 0
            self.inner_return[restart] = 0.0
            self.inner_success[restart] = self._success[task[restart], self.state[restart]]
        terminal_obs = self._observe(self.state, actions, reward, ended_mask)
        obs = terminal_obs
        finished = np.flatnonzero(trial_end)
        if finished.size:  # DummyVecEnv's auto-reset: a new trial
            obs = terminal_obs.copy()
            self._start_trials(finished, u_reset[finished])
            obs[finished] = 0.0
            obs[finished, : self.task_obs_dim] = self._obs_table[task[finished], self.state[finished]]
        return TrialStep(obs, terminal_obs, reward, terminated, truncated, trial_end, ended, ret, length, index, succ)


def trial_observation_space(low: float, high: float, obs_dim: int, n_actions: int) -> gym.spaces.Box:
    """``RL2TrialEnv``'s observation space ``[obs_table[s], one_hot(a_prev), r_prev, d_prev]`` for observation tables
    with values in ``[low, high]`` (the bounds do not affect the initial weights; the shape does)."""
    lows = np.concatenate([np.full(obs_dim, low), np.zeros(n_actions), [-np.inf], [0.0]]).astype(np.float32)
    highs = np.concatenate([np.full(obs_dim, high), np.ones(n_actions), [np.inf], [1.0]]).astype(np.float32)
    return gym.spaces.Box(lows, highs, dtype=np.float32)
