"""Vectorised numpy rollouts of a tabular policy in a :class:`~cfb_sb3.core.cmdp.TabularModel`.

MAML needs many small batches of experimental trajectories (``D_exp,in`` and ``D_exp,out`` of
Algorithm 1) from many sampled worlds.  With a finite state space the policy is a table of action
probabilities (one forward pass of the network over the observation table), so every batch is
collected by array operations over all parallel episodes at once, without a Python loop per copy.

Two layouts, one :class:`TabularBatch`:

* :func:`collect_episodes` -- one complete episode per row (time limit ``max_steps``); what the
  exact REINFORCE estimator of Eqs. (9)-(11) needs.
* :func:`collect_segments` -- ``n_envs`` rows of ``n_steps`` frames, auto-resetting on termination
  and at the time limit, like an SB3 ``VecEnv`` rollout (truncated batches for GAE).

A segment rollout is sequential in time, and with few rows (the grids use one) a numpy step per frame is mostly
call overhead for one state.  :func:`collect_segments` therefore replays the reference
:func:`collect_segments_numpy` in a plain Python loop over frames: it draws a block of uniforms, consumes
them in the reference's order (per frame the rows' action uniforms, then their transition uniforms, then
two reset draws per finished row), finds each draw by bisection in the cumulative rows, and finally rewinds
the generator and advances it by exactly the draws it used.  The batch and the generator state are
byte-identical to the reference (``tests/test_maml_fast.py``; the speed-up: ``docs/costs.md``).
"""

from __future__ import annotations

from bisect import bisect_left
from dataclasses import dataclass

import numpy as np

from cfb_sb3.core.cmdp import TabularModel

__all__ = ["TabularBatch", "TabularSampler", "collect_episodes", "collect_segments", "collect_segments_numpy"]


@dataclass
class TabularBatch:
    """Frames of a tabular rollout laid out as (rows, time).

    :param states: (n, L) state index before each decision.
    :param actions: (n, L) action taken.
    :param rewards: (n, L) reward received.
    :param next_states: (n, L) state reached.
    :param terminated: (n, L) bool, the next state is terminal (absorbing; no bootstrap).
    :param truncated: (n, L) bool, the episode hit the time limit at this frame.
    :param valid: (n, L) bool, the frame exists (False for padding after an episode ended).
    :param episode: (n, L) episode counter within the row (a new value after every reset).
    :param step: (n, L) time index of the frame inside its episode (for ``gamma^t`` of Eq. (9)).
    :param episode_returns: undiscounted returns of the episodes that finished inside the batch.
    """

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_states: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    valid: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    episode_returns: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.valid.sum())


class TabularSampler:
    """Samples transitions of one :class:`TabularModel` for many parallel copies at once.

    :param model: the world to act in.
    :param rng: numpy random generator.
    """

    def __init__(self, model: TabularModel, rng: np.random.Generator) -> None:
        self.model = model
        self.rng = rng
        self._t_cum = np.cumsum(model.transition, axis=-1)
        self._t_cum[..., -1] = 1.0 + 1e-12  # guard against rows summing to 1 - eps
        self._i_cum = np.cumsum(model.initial)
        self._i_cum[-1] = 1.0 + 1e-12
        self._t_sorted: bool | None = None  # every cumulative row non-decreasing (bisection is exact); lazy
        self._t_rows: dict[int, list[float]] = {}  # (s * X + x) -> the cumulative row as a list (collect_segments)

    @property
    def sorted_rows(self) -> bool:
        """Whether every cumulative transition row is non-decreasing, so that bisection counts ``row < u``."""
        if self._t_sorted is None:
            self._t_sorted = bool((self._t_cum[..., 1:] >= self._t_cum[..., :-1]).all())
        return self._t_sorted

    def reset(self, n: int) -> np.ndarray:
        """Initial states of ``n`` episodes."""
        return np.searchsorted(self._i_cum, self.rng.random(n), side="right")

    def act(self, probs_cum: np.ndarray, states: np.ndarray) -> np.ndarray:
        """Actions drawn from the cumulative (S, X) policy table in each state."""
        u = self.rng.random(int(states.shape[0]))
        return (probs_cum[states] < u[:, None]).sum(1).clip(max=probs_cum.shape[1] - 1)

    def step(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(next_states, rewards, terminated)``; rewards from ``transition_reward`` if the model has it."""
        u = self.rng.random(int(states.shape[0]))
        rows = self._t_cum[states, actions]
        nxt = (rows < u[:, None]).sum(1).clip(max=self.model.n_states - 1)
        if self.model.transition_reward is not None:
            rew = self.model.transition_reward[states, actions, nxt]
        else:
            rew = self.model.reward[states, actions]
        return nxt, rew, self.model.terminal[nxt]


def _policy_cum(probs: np.ndarray) -> np.ndarray:
    cum = np.cumsum(np.asarray(probs, dtype=np.float64), axis=-1)
    cum[:, -1] = 1.0 + 1e-12
    return cum


def _transition_buffers(shape: tuple[int, int]) -> tuple[np.ndarray, ...]:
    """Zeroed (rows, steps) arrays for states, actions, rewards, next states and terminations."""
    ints = [np.zeros(shape, dtype=np.int64) for _ in range(3)]
    return ints[0], ints[1], np.zeros(shape), ints[2], np.zeros(shape, dtype=bool)


def collect_episodes(sampler: TabularSampler, probs: np.ndarray, n_episodes: int, max_steps: int) -> TabularBatch:
    """``n_episodes`` complete episodes (one per row, padded to the longest), time limit ``max_steps``.

    :param sampler: the world.
    :param probs: (S, X) action probabilities of the acting policy.
    :param n_episodes: number of episodes (rows).
    :param max_steps: time limit; an episode that reaches it is marked ``truncated``.
    """
    n, L = int(n_episodes), int(max_steps)
    cum = _policy_cum(probs)
    shape = (n, L)
    states, actions, rewards, next_states, terminated = _transition_buffers(shape)
    valid = np.zeros(shape, dtype=bool)
    s = sampler.reset(n)
    alive = ~sampler.model.terminal[s]
    length = 0
    for t in range(L):
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            break
        a = sampler.act(cum, s[idx])
        nxt, r, term = sampler.step(s[idx], a)
        states[idx, t], actions[idx, t], rewards[idx, t], next_states[idx, t] = s[idx], a, r, nxt
        terminated[idx, t] = term
        valid[idx, t] = True
        s[idx] = nxt
        alive[idx] = ~term
        length = t + 1
    sl = slice(0, max(length, 1))
    truncated = np.zeros(shape, dtype=bool)
    if length == L:
        truncated[:, L - 1] = valid[:, L - 1] & ~terminated[:, L - 1]
    step = np.broadcast_to(np.arange(L), shape)
    return TabularBatch(
        states[:, sl],
        actions[:, sl],
        rewards[:, sl],
        next_states[:, sl],
        terminated[:, sl],
        truncated[:, sl],
        valid[:, sl],
        np.zeros((n, sl.stop), dtype=np.int64),
        np.ascontiguousarray(step[:, sl]),
        (rewards * valid).sum(1),
    )


def collect_segments(sampler: TabularSampler, probs: np.ndarray, n_envs: int, n_steps: int, max_steps: int) -> TabularBatch:
    """``n_envs`` rows of ``n_steps`` frames with automatic resets (an SB3-style truncated rollout).

    Episodes start fresh at the beginning of the batch; an episode ends on entering a terminal state
    (``terminated``) or after ``max_steps`` decisions (``truncated``), and the row resets.  The result and the
    generator's state afterwards are those of :func:`collect_segments_numpy`, byte for byte (see the module
    doc); cumulative rows that are not sorted (not probability vectors) take the reference code.

    :param sampler: the world.
    :param probs: (S, X) action probabilities of the acting policy.
    :param n_envs: parallel copies (rows).
    :param n_steps: frames per row.
    :param max_steps: episode time limit.
    """
    n, L = int(n_envs), int(n_steps)
    cum = _policy_cum(probs)
    if not (sampler.sorted_rows and bool((cum[:, 1:] >= cum[:, :-1]).all())):
        return collect_segments_numpy(sampler, probs, n_envs, n_steps, max_steps)
    rng = sampler.rng
    saved = rng.bit_generator.state
    # the reference draws at most n (+ up to 100 n re-draws of terminal starts) and then per frame 2 n + 2 n
    u = rng.random(101 * n + 4 * n * L)
    loop = _one_row_loop if n == 1 else _rows_loop
    frames, used = loop(sampler, cum.tolist(), u, n, L, int(max_steps))
    rng.bit_generator.state = saved
    rng.random(used)  # advance by exactly the draws used

    def rows(values: list, dtype: type) -> np.ndarray:  # frame-major (t, row) lists to (row, t) arrays
        return np.ascontiguousarray(np.array(values, dtype=dtype).reshape(L, n).T)

    states, actions, next_states, episode, step = (rows(frames[k], np.int64) for k in range(5))
    terminated, truncated = rows(frames[5], bool), rows(frames[6], bool)
    if sampler.model.transition_reward is not None:
        rewards = sampler.model.transition_reward[states, actions, next_states]
    else:
        rewards = sampler.model.reward[states, actions]
    return TabularBatch(
        states,
        actions,
        np.ascontiguousarray(rewards, dtype=np.float64),
        next_states,
        terminated,
        truncated,
        np.ones((n, L), dtype=bool),
        episode,
        step,
        _episode_returns(rewards, terminated | truncated),
    )


_Frames = tuple[list[int], list[int], list[int], list[int], list[int], list[bool], list[bool]]


def _one_row_loop(
    sampler: TabularSampler, policy_rows: list[list[float]], u_arr: np.ndarray, n: int, L: int, max_steps: int
) -> tuple[_Frames, int]:
    """:func:`_rows_loop` for ``n = 1`` (the grids' setting) without the loop over rows: ~40% cheaper."""
    terminal, i_cum = sampler.model.terminal, sampler._i_cum
    is_terminal = terminal.tolist()
    x_max, s_max, n_actions = len(policy_rows[0]) - 1, sampler.model.n_states - 1, sampler.model.n_actions
    t_rows, t_cum = sampler._t_rows, sampler._t_cum
    u = u_arr.tolist()
    (s,), c = _start_states(i_cum, terminal, u_arr, 1)
    ep = ep_t = 0
    frames: _Frames = ([], [], [], [], [], [], [])
    states_l, actions_l, next_l, episode_l, step_l, term_l, trunc_l = frames
    for _ in range(L):
        a = bisect_left(policy_rows[s], u[c])  # = (cum[s] < u).sum(), as TabularSampler.act
        if a > x_max:
            a = x_max
        row = t_rows.get(s * n_actions + a)  # cached per sampler: D_in and D_out share it
        if row is None:
            row = t_rows[s * n_actions + a] = t_cum[s, a].tolist()
        nx = bisect_left(row, u[c + 1])  # = (T_cum[s, a] < u).sum(), as TabularSampler.step
        if nx > s_max:
            nx = s_max
        c += 2
        states_l.append(s)
        actions_l.append(a)
        next_l.append(nx)
        episode_l.append(ep)
        step_l.append(ep_t)
        ep_t += 1
        term = is_terminal[nx]
        trunc = not term and ep_t >= max_steps
        term_l.append(term)
        trunc_l.append(trunc)
        if term or trunc:  # reset: two draws, as the reference's np.where(terminal[fresh], reset(), fresh)
            fresh = np.searchsorted(i_cum, u_arr[c : c + 1], side="right")
            fresh = np.where(terminal[fresh], np.searchsorted(i_cum, u_arr[c + 1 : c + 2], side="right"), fresh)
            c += 2
            s, ep_t = int(fresh[0]), 0
            ep += 1
        else:
            s = nx
    return frames, c


def _rows_loop(
    sampler: TabularSampler, policy_rows: list[list[float]], u_arr: np.ndarray, n: int, L: int, max_steps: int
) -> tuple[_Frames, int]:
    """The frames of :func:`collect_segments_numpy` (frame-major lists) from its uniforms ``u_arr``, and the draws used.

    Per frame the rows' action uniforms, then their transition uniforms, then two reset draws per finished row,
    exactly as the reference consumes them.
    """
    terminal, i_cum = sampler.model.terminal, sampler._i_cum
    is_terminal = terminal.tolist()
    x_max, s_max, n_actions = len(policy_rows[0]) - 1, sampler.model.n_states - 1, sampler.model.n_actions
    t_rows, t_cum = sampler._t_rows, sampler._t_cum
    u = u_arr.tolist()
    s, c = _start_states(i_cum, terminal, u_arr, n)
    ep, ep_t = [0] * n, [0] * n
    frames: _Frames = ([], [], [], [], [], [], [])
    states_l, actions_l, next_l, episode_l, step_l, term_l, trunc_l = frames
    for _ in range(L):
        done: list[int] = []
        for i in range(n):
            si = s[i]
            a = bisect_left(policy_rows[si], u[c + i])  # = (cum[s] < u).sum(), as TabularSampler.act
            if a > x_max:
                a = x_max
            row = t_rows.get(si * n_actions + a)  # cached per sampler: D_in and D_out share it
            if row is None:
                row = t_rows[si * n_actions + a] = t_cum[si, a].tolist()
            nx = bisect_left(row, u[c + n + i])  # = (T_cum[s, a] < u).sum(), as TabularSampler.step
            if nx > s_max:
                nx = s_max
            states_l.append(si)
            actions_l.append(a)
            next_l.append(nx)
            episode_l.append(ep[i])
            step_l.append(ep_t[i])
            ep_t[i] += 1
            term = is_terminal[nx]
            trunc = not term and ep_t[i] >= max_steps
            term_l.append(term)
            trunc_l.append(trunc)
            s[i] = nx
            if term or trunc:
                done.append(i)
        c += 2 * n
        if done:
            k = len(done)
            fresh = np.searchsorted(i_cum, u_arr[c : c + k], side="right")
            fresh = np.where(terminal[fresh], np.searchsorted(i_cum, u_arr[c + k : c + 2 * k], side="right"), fresh)
            c += 2 * k
            for i, f in zip(done, fresh.tolist(), strict=True):
                s[i], ep_t[i] = f, 0
                ep[i] += 1
    return frames, c


def _start_states(i_cum: np.ndarray, terminal: np.ndarray, u: np.ndarray, n: int) -> tuple[list[int], int]:
    """:func:`collect_segments_numpy`'s ``n`` initial states from the uniforms ``u`` and the draws they used.

    The same calls on the same uniforms (``searchsorted`` with the reference's keys), so the same states even
    for an unsorted initial distribution.
    """
    s = np.searchsorted(i_cum, u[:n], side="right")
    c = n
    for _ in range(100):  # do not start an episode in a terminal state
        bad = terminal[s]
        if not bad.any():
            break
        k = int(bad.sum())
        s[bad] = np.searchsorted(i_cum, u[c : c + k], side="right")
        c += k
    return s.tolist(), c


def _episode_returns(rewards: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Undiscounted returns of the episodes ending in the batch, in the reference's order (by frame, then row).

    Accumulated frame by frame in float64 as the reference does (the same additions in the same order).
    """
    n, L = rewards.shape
    finished: list[float] = []
    ep_ret = [0.0] * n
    rew_l, end_l = rewards.T.tolist(), ends.T.tolist()
    for t in range(L):
        r_t, e_t = rew_l[t], end_l[t]
        for i in range(n):
            ep_ret[i] += r_t[i]
            if e_t[i]:
                finished.append(ep_ret[i])
                ep_ret[i] = 0.0
    return np.array(finished, dtype=np.float64)


def collect_segments_numpy(
    sampler: TabularSampler, probs: np.ndarray, n_envs: int, n_steps: int, max_steps: int
) -> TabularBatch:
    """The reference of :func:`collect_segments`: one vectorised numpy step over the rows per frame.

    :param sampler: the world.
    :param probs: (S, X) action probabilities of the acting policy.
    :param n_envs: parallel copies (rows).
    :param n_steps: frames per row.
    :param max_steps: episode time limit.
    """
    n, L = int(n_envs), int(n_steps)
    cum = _policy_cum(probs)
    shape = (n, L)
    states, actions, rewards, next_states, terminated = _transition_buffers(shape)
    truncated = np.zeros(shape, dtype=bool)
    episode = np.zeros(shape, dtype=np.int64)
    step = np.zeros(shape, dtype=np.int64)
    finished: list[np.ndarray] = []
    terminal = sampler.model.terminal
    s = sampler.reset(n)
    for _ in range(100):  # do not start an episode in a terminal state
        bad = terminal[s]
        if not bad.any():
            break
        s[bad] = sampler.reset(int(bad.sum()))
    ep = np.zeros(n, dtype=np.int64)
    ep_t = np.zeros(n, dtype=np.int64)
    ep_ret = np.zeros(n)
    for t in range(L):
        a = sampler.act(cum, s)
        nxt, r, term = sampler.step(s, a)
        states[:, t], actions[:, t], rewards[:, t], next_states[:, t] = s, a, r, nxt
        terminated[:, t] = term
        episode[:, t], step[:, t] = ep, ep_t
        ep_ret += r
        ep_t += 1
        trunc = ~term & (ep_t >= max_steps)
        truncated[:, t] = trunc
        done = term | trunc
        s = nxt
        if done.any():
            finished.append(ep_ret[done].copy())
            ep_ret[done] = 0.0
            ep_t[done] = 0
            ep[done] += 1
            fresh = sampler.reset(int(done.sum()))
            fresh = np.where(terminal[fresh], sampler.reset(fresh.shape[0]), fresh)
            s = s.copy()
            s[done] = fresh
    returns = np.concatenate(finished) if finished else np.zeros(0)
    return TabularBatch(
        states, actions, rewards, next_states, terminated, truncated, np.ones(shape, dtype=bool), episode, step, returns
    )
