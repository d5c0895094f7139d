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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cfb_sb3.core.cmdp import TabularModel

__all__ = ["TabularBatch", "TabularSampler", "collect_episodes", "collect_segments"]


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
    (``terminated``) or after ``max_steps`` decisions (``truncated``), and the row resets.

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
