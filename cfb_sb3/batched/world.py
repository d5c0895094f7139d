"""K learners' tabular worlds, ``n_envs`` copies each, stepped together in numpy.

The dynamics are those of :class:`cfb_sb3.TabularVecEnv` over a :class:`cfb_sb3.TabularCMDP` (the env that
:func:`cfb_sb3.adapt` trains in with ``backend="tabular"``): a step from ``s`` with action ``x`` draws the
confounder ``u ~ P(u | s)`` by inverting its CDF with one uniform, moves to ``s' = f_S(s, x, u)`` and pays
``y = f_Y(s, x, u)``; an episode ends on entering a terminal state (``terminated``) or after ``max_steps``
steps (``truncated`` iff not terminated); a finished copy restarts from ``s_0 ~ initial`` at once, and its
episode's return, length and success (``success[s_final]``) are reported, as ``infos[i]["episode"]`` and
``infos[i]["is_success"]`` would be.

Worlds of different tasks are padded to the largest state count ``S`` and confounder count ``U`` (padding
confounders have CDF 1, so they are never drawn; padding states are never entered).  Copy ``n = k * n_envs + e``
is env ``e`` of learner ``k``.  The uniforms are passed in by the caller (:mod:`cfb_sb3.batched.rollout` draws
them from each learner's own generator), so the stepper holds no random state.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from cfb_sb3.core.cmdp import TabularCMDP

__all__ = ["BatchedTabularWorld", "StepResult"]


class StepResult(NamedTuple):
    """What one step of all copies returns.

    :param state: ``(N,)`` state of each copy after the step and any reset (the next observation's state).
    :param final_state: ``(N,)`` the state the step entered (before a reset; ``terminal_observation``'s state).
    :param reward: ``(N,)`` float64 rewards.
    :param terminated: ``(N,)`` entered a terminal state.
    :param truncated: ``(N,)`` cut by the time limit without terminating (SB3's ``TimeLimit.truncated``).
    :param done: ``terminated | truncated``.
    :param ended: indices of the copies whose episode ended (``np.flatnonzero(done)``).
    :param episode_return: undiscounted return of those episodes (float64).
    :param episode_length: their lengths.
    :param success: whether each ended in a success state (all False for worlds without a success mask).
    """

    state: np.ndarray
    final_state: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    done: np.ndarray
    ended: np.ndarray
    episode_return: np.ndarray
    episode_length: np.ndarray
    success: np.ndarray


class BatchedTabularWorld:
    """``n_envs`` copies of each of K tabular worlds (one :class:`~cfb_sb3.TabularCMDP` per learner).

    :param cmdps: learner ``k``'s world; learners may share one object (its tables are stored once).
    :param n_envs: copies per learner.
    :param max_steps: time limit per learner (default: each world's ``horizon``, as ``adapt()``'s env).
    """

    def __init__(self, cmdps: Sequence[TabularCMDP], n_envs: int, *, max_steps: Sequence[int] | None = None) -> None:
        if len(cmdps) < 1:
            raise ValueError("BatchedTabularWorld needs at least one world, got none")
        for c in cmdps:
            if not isinstance(c, TabularCMDP):
                raise ValueError(f"every world must be a TabularCMDP, got {type(c).__name__}")
        if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
            raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
        n_actions = {c.n_actions for c in cmdps}
        if len(n_actions) != 1:
            raise ValueError(f"all worlds must have the same number of actions, got {sorted(n_actions)}")
        self.n_learners, self.n_envs, self.n_actions = len(cmdps), int(n_envs), n_actions.pop()
        unique: list[TabularCMDP] = []
        task_of = []
        for c in cmdps:  # identical objects share tables
            found = next((i for i, u in enumerate(unique) if u is c), None)
            if found is None:
                unique.append(c)
                found = len(unique) - 1
            task_of.append(found)
        self.worlds = unique
        self.n_states = max(c.n_states for c in unique)
        n_s, n_x, n_u, n_t = self.n_states, self.n_actions, max(c.n_confounders for c in unique), len(unique)
        self._n_u = n_u
        succ = np.zeros((n_t, n_s, n_x, n_u), dtype=np.int64)
        rew = np.zeros((n_t, n_s, n_x, n_u))
        cdf = np.ones((n_t, n_s, n_x, n_u))
        terminal = np.zeros((n_t, n_s), dtype=bool)
        init_cdf = np.ones((n_t, n_s))
        success = np.zeros((n_t, n_s), dtype=bool)
        self.has_success = np.zeros(n_t, dtype=bool)
        for t, c in enumerate(unique):  # TabularVecEnv's rows: CDF of P(u | s), successor f_S, reward f_Y
            s, u = c.n_states, c.n_confounders
            succ[t, :s, :, :u] = c.next_state
            rew[t, :s, :, :u] = c.reward_fn
            row = np.cumsum(c.wind_probs, axis=1)
            row /= row[:, -1:]
            cdf[t, :s, :, :u] = row[:, None, :]
            terminal[t, :s] = c.terminal
            initial = np.asarray(c.initial, dtype=np.float64)
            init_cdf[t, :s] = np.cumsum(initial) / initial.sum()
            init_cdf[t, s - 1] = 1.0
            if c.success is not None:
                success[t, :s] = np.asarray(c.success, dtype=bool)
                self.has_success[t] = True
        self._succ = succ.reshape(-1)
        self._rew = rew.reshape(-1)
        self._cdf = cdf.reshape(n_t * n_s * n_x, n_u)
        self._terminal = terminal.reshape(-1)
        self._success = success.reshape(-1)
        self._init_cdf = init_cdf
        horizons = [int(c.horizon) for c in cmdps] if max_steps is None else [int(m) for m in max_steps]
        if len(horizons) != self.n_learners or min(horizons) < 1:
            raise ValueError(f"max_steps must hold one positive int per learner ({self.n_learners}), got {max_steps!r}")
        n = self.n_learners * self.n_envs
        #: task (index into :attr:`worlds`) of each learner, and of each copy
        self.task_of = np.asarray(task_of, dtype=np.int64)
        self._copy_task = np.repeat(self.task_of, self.n_envs)
        self._state_off = self._copy_task * n_s  # copy's offset into the flat (task, state) tables
        self._max_steps = np.repeat(np.asarray(horizons, dtype=np.int64), self.n_envs)
        self.state = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self.returns = np.zeros(n)

    @property
    def n_copies(self) -> int:
        """``K * n_envs``."""
        return self.n_learners * self.n_envs

    def obs_tables(self, dtype: type = np.float32) -> np.ndarray:
        """``(K, S, obs_dim)``: learner ``k``'s observation of each state (its world's ``obs_table``, else one-hot).

        Rows of padding states are zero.
        """
        tables: list[np.ndarray] = [
            np.eye(c.n_states, dtype=dtype) if c.obs_table is None else np.asarray(c.obs_table, dtype) for c in self.worlds
        ]
        dims = {t.shape[1] for t in tables}
        if len(dims) != 1:
            raise ValueError(f"all worlds must have the same observation size, got {sorted(dims)}")
        out = np.zeros((self.n_learners, self.n_states, dims.pop()), dtype=dtype)
        for k, t in enumerate(self.task_of.tolist()):
            out[k, : tables[t].shape[0]] = tables[t]
        return out

    def _initial_states(self, ids: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
        rows = self._init_cdf[self._copy_task[ids]]
        return (rows > uniforms[:, None]).argmax(1)

    def reset(self, uniforms: np.ndarray) -> np.ndarray:
        """Start every copy's first episode; return the ``(N,)`` initial states.

        :param uniforms: ``(N,)`` uniforms in ``[0, 1)`` (inverse-CDF draws of ``s_0``).
        """
        ids = np.arange(self.n_copies)
        self.state = self._initial_states(ids, np.asarray(uniforms, dtype=np.float64))
        self.steps[:] = 0
        self.returns[:] = 0.0
        return self.state.copy()

    def step(self, actions: np.ndarray, wind_uniforms: np.ndarray, reset_uniforms: np.ndarray) -> StepResult:
        """Step every copy with its action.

        :param actions: ``(N,)`` integer actions in ``[0, X)``.
        :param wind_uniforms: ``(N,)`` uniforms for the confounders ``u ~ P(u | s)``.
        :param reset_uniforms: ``(N,)`` uniforms for the initial states of the copies that restart (others unused).
        """
        row = (self._state_off + self.state) * self.n_actions + actions
        k = (self._cdf.take(row, 0) > wind_uniforms[:, None]).argmax(1)
        flat = row * self._n_u + k
        nxt = self._succ.take(flat)
        reward = self._rew.take(flat)
        self.returns += reward
        self.steps += 1
        g = nxt + self._state_off
        terminated = self._terminal.take(g)
        done = terminated | (self.steps >= self._max_steps)
        truncated = done & ~terminated
        ended = np.flatnonzero(done)
        ep_return = self.returns[ended]
        ep_length = self.steps[ended]
        success = self._success.take(g[ended])
        state = nxt.copy()
        if ended.size:
            state[ended] = self._initial_states(ended, reset_uniforms[ended])
            self.steps[ended] = 0
            self.returns[ended] = 0.0
        self.state = state
        return StepResult(state, nxt, reward, terminated, truncated, done, ended, ep_return, ep_length, success)

    def learner_has_success(self) -> np.ndarray:
        """``(K,)``: whether learner ``k``'s world reports success (``success_rate`` is NaN otherwise)."""
        return self.has_success[self.task_of]
