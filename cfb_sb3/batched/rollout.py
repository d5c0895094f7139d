"""Collect one iteration of K learners' rollouts as ``OnPolicyAlgorithm.collect_rollouts`` does, in numpy.

The policies are frozen during a rollout, and a feed-forward policy on a tabular world is a table: one
forward pass over every learner's observation table gives ``log π(x | s)`` and ``V(s)``
(:meth:`~cfb_sb3.batched.policy.StackedActorCritic.tables`), and each frame is a handful of numpy look-ups
for all ``N = K * n_envs`` copies at once.  Per frame, as SB3: sample ``x ~ π(· | s)`` (inverse CDF of the
action probabilities), step, bootstrap truncated steps with ``γ V(s_final)``
(:func:`~cfb_sb3.batched.buffer.bootstrap_truncated`), store ``(s, x, r, episode_start, V(s), log π(x | s))``;
the episode start of a frame is the previous frame's ``done`` (all True at the first frame of ``learn()``).

Randomness: every learner draws its own uniforms (one ``(n_steps, 3, n_envs)`` block per iteration, for the
action, the confounder and a possible reset) from its own ``numpy.random.Generator``, so a learner's
trajectory depends only on its seed and its own policy, never on the other runs of the batch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from cfb_sb3.batched.buffer import Rollout, bootstrap_truncated
from cfb_sb3.batched.world import BatchedTabularWorld

__all__ = ["EpisodeLog", "RolloutCollector"]


@dataclass
class EpisodeLog:
    """The episodes that ended during one iteration, in SB3's order (frame, then copy).

    :param copy: copy index of each episode.
    :param returns: undiscounted returns (float64, the ``info["episode"]["r"]`` of the tabular envs).
    :param lengths: lengths.
    :param success: success flags.
    """

    copy: list[np.ndarray] = field(default_factory=list)
    returns: list[np.ndarray] = field(default_factory=list)
    lengths: list[np.ndarray] = field(default_factory=list)
    success: list[np.ndarray] = field(default_factory=list)

    def per_learner(self, n_envs: int, n_learners: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """``(returns, lengths, success)`` of each learner's episodes, in order."""
        if not self.copy:
            empty = (np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
            return [empty for _ in range(n_learners)]
        learner = np.concatenate(self.copy) // n_envs
        returns, lengths, success = (np.concatenate(a) for a in (self.returns, self.lengths, self.success))
        masks = [learner == k for k in range(n_learners)]
        return [(returns[m], lengths[m], success[m]) for m in masks]


class RolloutCollector:
    """Steps K learners' worlds with their frozen policies and fills :class:`~cfb_sb3.batched.buffer.Rollout` s.

    :param world: the worlds (``n_envs`` copies per learner).
    :param generators: one ``numpy.random.Generator`` per learner (its environment stream).
    :param gamma: discount (for the truncation bootstrap).
    """

    def __init__(self, world: BatchedTabularWorld, generators: Sequence[np.random.Generator], gamma: float) -> None:
        if len(generators) != world.n_learners:
            raise ValueError(f"need one generator per learner ({world.n_learners}), got {len(generators)}")
        self.world, self.generators, self.gamma = world, list(generators), float(gamma)
        n_envs = world.n_envs
        first = np.concatenate([g.random(n_envs) for g in self.generators])
        self.state = world.reset(first)
        self.episode_starts = np.ones(world.n_copies, dtype=bool)  # SB3's _last_episode_starts after reset
        #: offset of each copy's learner in the flat (learner, state) tables
        self._table_off = np.repeat(np.arange(world.n_learners, dtype=np.int64) * world.n_states, n_envs)

    def collect(self, log_probs: np.ndarray, values: np.ndarray, n_steps: int) -> tuple[Rollout, EpisodeLog]:
        """One iteration of ``n_steps`` frames per copy.

        :param log_probs: ``(K, S, X)`` float32 ``log π(x | s)`` of the frozen policies.
        :param values: ``(K, S)`` float32 ``V(s)``.
        :param n_steps: frames per copy.
        """
        world, n = self.world, self.world.n_copies
        n_k, n_s, n_x = log_probs.shape
        probs = np.exp(log_probs.astype(np.float64))
        cdf = np.cumsum(probs, axis=-1).reshape(n_k * n_s, n_x)
        cdf[:, -1] = 2.0  # the last action takes whatever rounding leaves above the cumulative sum
        logp_flat = np.ascontiguousarray(log_probs, dtype=np.float32).reshape(-1)
        v_flat = np.ascontiguousarray(values, dtype=np.float32).reshape(-1)
        # one block of uniforms per learner: (n_steps, 3, n_envs) -> (n_steps, 3, N)
        u = np.concatenate([g.random((n_steps, 3, world.n_envs)) for g in self.generators], axis=2)
        states = np.empty((n_steps, n), dtype=np.int64)
        actions = np.empty((n_steps, n), dtype=np.int64)
        rewards = np.empty((n_steps, n), dtype=np.float32)
        starts = np.empty((n_steps, n), dtype=np.float32)
        vals = np.empty((n_steps, n), dtype=np.float32)
        logps = np.empty((n_steps, n), dtype=np.float32)
        log = EpisodeLog()
        state, episode_starts, done = self.state, self.episode_starts, self.episode_starts
        for t in range(n_steps):
            idx = self._table_off + state
            a = (cdf.take(idx, 0) > u[t, 0][:, None]).argmax(1)
            res = world.step(a, u[t, 1], u[t, 2])
            terminal_values = v_flat.take(self._table_off + res.final_state)
            states[t], actions[t], starts[t] = state, a, episode_starts
            rewards[t] = bootstrap_truncated(res.reward, res.truncated, terminal_values, self.gamma)
            vals[t] = v_flat.take(idx)
            logps[t] = logp_flat.take(idx * n_x + a)
            if res.ended.size:
                log.copy.append(res.ended)
                log.returns.append(res.episode_return)
                log.lengths.append(res.episode_length)
                log.success.append(res.success)
            state, episode_starts, done = res.state, res.done, res.done
        self.state, self.episode_starts = state, episode_starts
        rollout = Rollout(
            states=states,
            actions=actions,
            rewards=rewards,
            episode_starts=starts,
            values=vals,
            log_probs=logps,
            last_values=v_flat.take(self._table_off + state),
            last_dones=np.asarray(done, dtype=bool),
            n_learners=world.n_learners,
        )
        return rollout, log
