"""Vectorised Stable-Baselines3 environments over tabular models, stepped in numpy.

:class:`TabularVecEnv` runs ``n_envs`` copies of one tabular world (a :class:`~cfb_sb3.core.cmdp.TabularCMDP`
or a :class:`~cfb_sb3.core.cmdp.TabularModel`); :class:`~cfb_sb3.tabular_envs.posterior_vec_env.PosteriorVecEnv`
(its own module, on the shared base :class:`_TabularVecEnvBase`) gives every copy its *own* model,
drawn from one or several posterior samplers (the counterfactual bootstrap's ``M̂_i``, Algorithm 2) and
redrawn at episode resets.  Both step all copies at once with a handful of numpy calls: a model is
stored as padded sparse rows ``(successors, CDF, rewards)`` per ``(state, action)``, a step draws one
uniform per copy and inverts the gathered CDF rows.

SB3 semantics are those of :class:`~stable_baselines3.common.vec_env.DummyVecEnv` over a
``Monitor``-wrapped env with a time limit:

* auto-reset on ``done = terminated or truncated``; the last observation is in
  ``infos[i]["terminal_observation"]`` and the returned observation is the first of the next episode;
* at episode end ``infos[i]["TimeLimit.truncated"]`` is ``True`` iff the time limit cut a
  non-terminated episode, ``infos[i]["is_success"]`` is set when a success mask is known, and
  ``infos[i]["episode"] = {"r": return, "l": length, "t": seconds since construction}`` is set, so
  SB3's ``ep_info_buffer`` fills without a monitor.  Wrapping in
  :class:`~stable_baselines3.common.vec_env.VecMonitor` is harmless: it recomputes the same ``r`` and
  ``l`` and overwrites ``"episode"`` with its own (its ``t`` counts from the monitor's creation); use it
  when you want a CSV log;
* one random stream (``numpy.random.Generator``) serves all copies: ``seed(s)`` (applied at the next
  ``reset()``, as in SB3) or ``seed=`` at construction make runs bit-reproducible for a given ``n_envs``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from cfb_sb3.core.cmdp import TabularCMDP, TabularModel
from cfb_sb3.core.sparse_model import SparseTabularModel, sparse_rows

__all__ = ["TabularVecEnv", "sparse_rows"]


def _cmdp_rows(cmdp: TabularCMDP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows over the confounder: successor ``f_S(s, x, u)``, CDF of ``P(u | s)``, reward ``f_Y(s, x, u)``."""
    n_s, n_x, n_u = cmdp.next_state.shape
    cdf = np.cumsum(cmdp.wind_probs, axis=1)
    cdf /= cdf[:, -1:]
    cdf = np.broadcast_to(cdf[:, None, :], (n_s, n_x, n_u)).reshape(n_s * n_x, n_u).copy()
    return cmdp.next_state.reshape(n_s * n_x, n_u).copy(), cdf, cmdp.reward_fn.reshape(n_s * n_x, n_u).copy()


def _initial_cdf(initial: np.ndarray, width: int) -> np.ndarray:
    initial = np.asarray(initial, dtype=np.float64)
    if initial.min() < 0 or initial.sum() <= 0:
        raise ValueError(f"initial must be a non-negative distribution with positive mass, got {initial}")
    out = np.ones(width)
    out[: initial.size] = np.cumsum(initial) / initial.sum()
    out[initial.size - 1] = 1.0
    return out


def _obs_space(tables: Sequence[np.ndarray]) -> spaces.Box:
    low = min(float(t.min()) for t in tables)
    high = max(float(t.max()) for t in tables)
    return spaces.Box(low=low, high=high, shape=(tables[0].shape[1],), dtype=np.float32)


class _TabularVecEnvBase(VecEnv):
    """Shared stepping machinery: ``n_slots`` padded models of ``S`` states, copies indexing a slot.

    Flat layout: the row of ``(slot, s, a)`` is ``(slot * S + s) * X + a``; the state ``(slot, s)`` is
    ``slot * S + s``; observations and success masks are indexed by ``(task, s)`` as ``task * S + s``.
    """

    render_mode = None

    def __init__(
        self,
        n_envs: int,
        n_states: int,
        n_actions: int,
        obs_tables: Sequence[np.ndarray],
        success: Sequence[np.ndarray | None] | None,
        max_steps: int,
        seed: int | None,
    ) -> None:
        if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
            raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
        if isinstance(max_steps, bool) or not isinstance(max_steps, int | np.integer) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
        self.n_states, self.n_actions, self.max_steps = int(n_states), int(n_actions), int(max_steps)
        dims = {t.shape[1] for t in obs_tables}
        if len(dims) != 1:
            raise ValueError(f"all observation tables must have the same obs_dim, got {sorted(dims)}")
        obs = np.zeros((len(obs_tables) * self.n_states, dims.pop()), dtype=np.float32)
        for i, table in enumerate(obs_tables):
            obs[i * self.n_states : i * self.n_states + table.shape[0]] = table
        self._obs = obs
        self._success: np.ndarray | None = None
        if success is not None and any(m is not None for m in success):
            mask = np.zeros(len(obs_tables) * self.n_states, dtype=bool)
            for i, (m, table) in enumerate(zip(success, obs_tables, strict=True)):
                if m is None:
                    continue
                m = np.asarray(m, dtype=bool)
                if m.shape != (table.shape[0],):
                    raise ValueError(f"success mask {i} must have shape ({table.shape[0]},), got {m.shape}")
                mask[i * self.n_states : i * self.n_states + table.shape[0]] = m
            self._success = mask
        self._rng = np.random.default_rng(seed)
        self._t_start = time.time()
        n = int(n_envs)
        self._state = np.zeros(n, dtype=np.int64)  # local state index of each copy
        self._steps = np.zeros(n, dtype=np.int64)
        self._return = np.zeros(n)
        self._actions = np.zeros(n, dtype=np.intp)
        self._action_ids = np.arange(self.n_actions, dtype=np.intp)
        super().__init__(n, _obs_space(obs_tables), spaces.Discrete(self.n_actions))

    # -------------------------------------------------------------- subclass hooks
    # _succ, _cdf, _rew: (n_slots * S * X, K) (lazy: (store slots * X, K)); _terminal: (n_slots * S,); _init_cdf: (n_slots, S)
    # _row_off, _state_off, _obs_off: per-copy offsets (None when all copies share slot / task 0)
    _succ: np.ndarray
    _cdf: np.ndarray
    _rew: np.ndarray
    _terminal: np.ndarray
    _init_cdf: np.ndarray
    _row_off: np.ndarray | None = None
    _state_off: np.ndarray | None = None
    _obs_off: np.ndarray | None = None
    # lazy draws (PosteriorVecEnv(lazy=True)): rows drawn when first needed, _lazy_step completes the step
    _slot: np.ndarray | None = None  # lazy: the store slot of each (world table, state); 0 = not drawn
    _vis_off: np.ndarray  # lazy: table * S of each copy

    def _lazy_step(
        self, keys: np.ndarray, u: np.ndarray, nxt: np.ndarray, reward: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _slots_of(self, ids: np.ndarray) -> np.ndarray:
        return np.zeros(ids.size, dtype=np.int64)

    def _before_reset(self, ids: np.ndarray) -> None:
        """Called with the copies about to start an episode (PosteriorVecEnv redraws models here)."""

    # ------------------------------------------------------------------ stepping
    def _reset_copies(self, ids: np.ndarray) -> np.ndarray:
        """Start new episodes in copies ``ids``; return their local initial states."""
        self._before_reset(ids)
        rows = self._init_cdf[self._slots_of(ids)]
        s0 = (rows > self._rng.random(ids.size)[:, None]).argmax(1)
        self._state[ids] = s0
        self._steps[ids] = 0
        self._return[ids] = 0.0
        return s0

    def _observe(self, states: np.ndarray, ids: np.ndarray | None = None) -> np.ndarray:
        if self._obs_off is None:
            return self._obs.take(states, 0)
        return self._obs.take(states + (self._obs_off if ids is None else self._obs_off[ids]), 0)

    def reset(self) -> VecEnvObs:
        seeds = [s for s in self._seeds if s is not None]
        if seeds:
            self._rng = np.random.default_rng(seeds[0])
        self._reset_seeds()
        self._reset_options()
        ids = np.arange(self.num_envs)
        self._reset_copies(ids)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._observe(self._state)

    def step_async(self, actions: np.ndarray) -> None:
        a = np.asarray(actions).reshape(self.num_envs)
        if a.dtype != np.intp:
            if a.dtype.kind not in "iu" and not np.array_equal(a, np.round(a)):
                raise ValueError(f"actions must be integers in [0, {self.n_actions}), got {a}")
            a = a.astype(np.intp)
        try:  # one cheap bounds check: negative actions become huge unsigned indices
            self._actions = self._action_ids.take(a.view(np.uintp), mode="raise")
        except IndexError:
            raise ValueError(f"actions must be integers in [0, {self.n_actions}), got {a}") from None

    def step_wait(self) -> VecEnvStepReturn:
        # inverse-CDF sampling of all copies at once; np.take is several times cheaper than fancy indexing
        keys = None
        if self._slot is not None:  # lazy draws: the copies' rows in the store of drawn rows
            keys = self._state + self._vis_off
            row = self._slot.take(keys) * self.n_actions + self._actions
        else:
            row = self._state * self.n_actions + self._actions
            if self._row_off is not None:
                row += self._row_off
        u = self._rng.random(self.num_envs)
        k = (self._cdf.take(row, 0) > u[:, None]).argmax(1)
        flat = row * self._cdf.shape[1] + k
        nxt = self._succ.take(flat)
        reward = self._rew.take(flat)
        if keys is not None:
            nxt, reward = self._lazy_step(keys, u, nxt, reward)
        self._return += reward
        self._steps += 1
        terminated = self._terminal.take(nxt if self._state_off is None else nxt + self._state_off)
        dones = terminated | (self._steps >= self.max_steps)
        obs = self._observe(nxt)
        self._state = nxt
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            ids = np.flatnonzero(dones)
            self._episode_infos(ids, infos, obs, terminated)
            s0 = self._reset_copies(ids)
            obs[ids] = self._observe(s0, ids)
        return obs, reward.astype(np.float32), dones, infos

    def _episode_infos(self, ids: np.ndarray, infos: list[dict[str, Any]], obs: np.ndarray, terminated: np.ndarray) -> None:
        elapsed = round(time.time() - self._t_start, 6)
        final_obs = obs[ids]  # a copy: its rows stay valid after obs is overwritten by the resets
        truncated = (~terminated[ids]).tolist()
        returns, lengths = self._return[ids].tolist(), self._steps[ids].tolist()
        for j, i in enumerate(ids.tolist()):
            infos[i] = {
                "terminal_observation": final_obs[j],
                "TimeLimit.truncated": truncated[j],
                "episode": {"r": returns[j], "l": lengths[j], "t": elapsed},
            }
        if self._success is not None:
            final = self._state[ids] if self._obs_off is None else self._state[ids] + self._obs_off[ids]
            for i, ok in zip(ids.tolist(), self._success[final].tolist(), strict=True):
                infos[i]["is_success"] = ok

    @property
    def states(self) -> np.ndarray:
        """The current local state of each copy (a copy; ``obs`` is ``obs_table[states]``)."""
        return self._state.copy()

    # ------------------------------------------------------------ VecEnv plumbing
    #: attributes whose get_attr/set_attr value is per copy, mapped to the array holding them
    _PER_COPY: ClassVar[dict[str, str]] = {"state": "_state", "elapsed_steps": "_steps", "episode_return": "_return"}

    def close(self) -> None:
        return None

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Per-copy attributes (``state``, ``elapsed_steps``, ``episode_return``; for the posterior env also
        ``task`` and ``model``) per index; any other attribute of this object, repeated per index."""
        idx = list(self._get_indices(indices))
        if attr_name in self._PER_COPY:
            values = getattr(self, self._PER_COPY[attr_name])
            return [values[i].item() if isinstance(values, np.ndarray) else values[i] for i in idx]
        value = getattr(self, attr_name)
        return [value for _ in idx]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set a per-copy attribute for the given copies, or any other attribute on this object."""
        if attr_name in self._PER_COPY:
            values = getattr(self, self._PER_COPY[attr_name])
            for i in self._get_indices(indices):
                values[i] = value
            return
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        """Call a method of this object once per target index and return the results (DummyVecEnv's contract)."""
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def render(self, mode: str | None = None) -> np.ndarray | None:
        return None


class TabularVecEnv(_TabularVecEnvBase):
    """``n_envs`` copies of one tabular world, stepped together in numpy.

    With a :class:`~cfb_sb3.core.cmdp.TabularCMDP` a step samples the confounder ``u ~ P(u | s)`` and applies
    ``f_S`` / ``f_Y``: realised rewards and successors are identical in distribution to the MiniGrid
    env the CMDP was compiled from.  With a :class:`~cfb_sb3.core.cmdp.TabularModel` a step samples
    ``s' ~ T[s, x]`` and emits ``transition_reward[s, x, s']`` if the model has it, else ``reward[s, x]``.
    An episode terminates on entering a terminal state and is truncated after ``max_steps`` steps.

    :param cmdp: the world, a :class:`~cfb_sb3.core.cmdp.TabularCMDP`, :class:`~cfb_sb3.core.cmdp.TabularModel` or
        :class:`~cfb_sb3.core.sparse_model.SparseTabularModel` (a draw from sparse bounds).
    :param n_envs: number of copies.
    :param seed: seed of the random stream shared by all copies.
    :param obs_table: (S, obs_dim) observation of each state (default: ``cmdp.obs_table``, else one-hot).
    :param max_steps: time limit (default ``cmdp.horizon``; required for a TabularModel).
    :param success: (S,) bool success mask for ``infos[i]["is_success"]`` (default: ``cmdp.success`` if
        the object has it, as compiled Windy MiniGrid tasks do).
    """

    def __init__(
        self,
        cmdp: TabularCMDP | TabularModel | SparseTabularModel,
        n_envs: int = 1,
        seed: int | None = None,
        *,
        obs_table: np.ndarray | None = None,
        max_steps: int | None = None,
        success: np.ndarray | None = None,
    ) -> None:
        if isinstance(cmdp, TabularCMDP):
            succ, cdf, rew = _cmdp_rows(cmdp)
            max_steps = int(cmdp.horizon) if max_steps is None else max_steps
            default_obs = cmdp.obs_table
        elif isinstance(cmdp, TabularModel | SparseTabularModel):
            if isinstance(cmdp, SparseTabularModel):
                succ, prob, rew = cmdp.padded_rows()
                cdf = np.cumsum(prob, axis=1)
                cdf /= cdf[:, -1:]
            else:
                succ, cdf, rew = sparse_rows(cmdp.transition, cmdp.reward, cmdp.terminal, cmdp.transition_reward)
            if max_steps is None:
                raise ValueError("max_steps is required for a TabularModel (it has no horizon), got None")
            default_obs = None
        else:
            raise ValueError(f"cmdp must be a TabularCMDP, a TabularModel or a SparseTabularModel, got {type(cmdp).__name__}")
        n_s = cmdp.n_states
        table = obs_table if obs_table is not None else default_obs
        table = np.eye(n_s, dtype=np.float32) if table is None else np.asarray(table, dtype=np.float32)
        if table.ndim != 2 or table.shape[0] != n_s:
            raise ValueError(f"obs_table must have shape ({n_s}, obs_dim), got {table.shape}")
        if success is None:
            success = getattr(cmdp, "success", None)
        self.cmdp = cmdp
        self._succ, self._cdf, self._rew = succ, cdf, rew
        self._terminal = np.asarray(cmdp.terminal, dtype=bool).copy()
        self._init_cdf = _initial_cdf(cmdp.initial, n_s)[None, :]
        super().__init__(n_envs, n_s, cmdp.n_actions, [table], [success], max_steps, seed)
