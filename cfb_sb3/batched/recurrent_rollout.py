"""Collect one iteration of K recurrent learners' trials as ``RecurrentPPO.collect_rollouts`` does.

Per frame, for all copies at once: one LSTM step of every learner's actor and critic
(:meth:`~cfb_sb3.batched.recurrent_policy.StackedRecurrentActorCritic.step`, the states of copies whose
observation starts an episode reset first), an action drawn from ``π(· | h)`` by inverting its CDF with one
uniform of the learner's own generator, one step of the trial worlds; the buffer stores the LSTM states from
*before* the step.  A trial cut by the time limit is bootstrapped as sb3-contrib does: ``r += γ V(terminal_obs)``
with the critic LSTM stepped once more from the state after the step (``episode_starts=False``).  The value
after the last frame uses the dones of the last step as episode starts.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from cfb_sb3.batched.buffer import bootstrap_truncated
from cfb_sb3.batched.recurrent_buffer import RecurrentRollout
from cfb_sb3.batched.recurrent_policy import StackedRecurrentActorCritic
from cfb_sb3.batched.trial_world import BatchedTrialWorld

__all__ = ["InnerEpisodeLog", "TrialRolloutCollector"]


@dataclass
class InnerEpisodeLog:
    """The inner episodes and trials that ended during one rollout (what ``InnerEpisodeCallback`` and
    ``LearningCurveCallback`` see).

    :param copy: per step, the copies whose inner episode ended.
    :param returns: their returns.
    :param lengths: their lengths.
    :param success: their success flags.
    :param index: their index within their trial.
    :param trials: ``(N,)`` trials ended per copy.
    """

    copy: list[np.ndarray] = field(default_factory=list)
    returns: list[np.ndarray] = field(default_factory=list)
    lengths: list[np.ndarray] = field(default_factory=list)
    success: list[np.ndarray] = field(default_factory=list)
    index: list[np.ndarray] = field(default_factory=list)
    trials: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def per_learner(self, n_envs: int, n_learners: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, int]]:
        """``(inner returns, inner lengths, inner success, trials ended)`` of each learner, in order."""
        trials = self.trials.reshape(n_learners, n_envs).sum(1) if self.trials.size else np.zeros(n_learners, np.int64)
        if not self.copy:
            empty = (np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
            return [(*empty, int(trials[k])) for k in range(n_learners)]
        learner = np.concatenate(self.copy) // n_envs
        returns, lengths, success = (np.concatenate(a) for a in (self.returns, self.lengths, self.success))
        masks = [learner == k for k in range(n_learners)]
        return [(returns[m], lengths[m], success[m], int(trials[k])) for k, m in enumerate(masks)]

    def indices_per_learner(self, n_envs: int, n_learners: int) -> list[np.ndarray]:
        """Each learner's ended inner episodes' indices within their trials, in :meth:`per_learner`'s order."""
        if not self.copy:
            return [np.zeros(0, dtype=np.int64)] * n_learners
        learner = np.concatenate(self.copy) // n_envs
        index = np.concatenate(self.index)
        return [index[learner == k] for k in range(n_learners)]


class TrialRolloutCollector:
    """Steps K learners' trial worlds with their recurrent policies and fills
    :class:`~cfb_sb3.batched.recurrent_buffer.RecurrentRollout` s.

    :param world: the trial worlds (``n_envs`` copies per learner).
    :param net: the learners' policies (read, not updated).
    :param generators: one ``numpy.random.Generator`` per learner (actions, successors, initial states).
    :param gamma: discount (for the truncation bootstrap).
    """

    def __init__(
        self,
        world: BatchedTrialWorld,
        net: StackedRecurrentActorCritic,
        generators: Sequence[np.random.Generator],
        gamma: float,
    ) -> None:
        if len(generators) != world.n_learners or net.n_learners != world.n_learners:
            raise ValueError(
                f"need one generator and one policy per learner ({world.n_learners}), "
                f"got {len(generators)} and {net.n_learners}"
            )
        if net.obs_dim != world.obs_dim or net.n_actions != world.n_actions:
            raise ValueError(
                f"the policies read {net.obs_dim} inputs and act in {net.n_actions} actions; "
                f"the worlds give {world.obs_dim} and {world.n_actions}"
            )
        self.world, self.net, self.generators, self.gamma = world, net, list(generators), float(gamma)
        first = np.concatenate([g.random(world.n_envs) for g in self.generators])
        self.obs = world.reset(first)
        self.episode_starts = np.ones(world.n_copies, dtype=bool)  # OnPolicyAlgorithm._setup_learn
        self.states = net.zero_states(world.n_envs)  # RecurrentPPO._setup_model

    def _view(self, a: np.ndarray) -> np.ndarray:
        return a.reshape(self.world.n_learners, self.world.n_envs, *a.shape[1:])

    def collect(self, n_steps: int) -> tuple[RecurrentRollout, InnerEpisodeLog]:
        """One iteration of ``n_steps`` frames per copy.

        :param n_steps: frames per copy.
        """
        world, net = self.world, self.net
        n, n_envs, n_x, hidden = world.n_copies, world.n_envs, world.n_actions, net.lstm_hidden_size
        u = np.concatenate([g.random((n_steps, 3, n_envs)) for g in self.generators], axis=2)
        obs_buf = np.empty((n_steps, n, world.obs_dim), dtype=np.float32)
        actions = np.empty((n_steps, n), dtype=np.int64)
        rewards = np.empty((n_steps, n), dtype=np.float32)
        starts = np.empty((n_steps, n), dtype=np.float32)
        vals = np.empty((n_steps, n), dtype=np.float32)
        logps = np.empty((n_steps, n), dtype=np.float32)
        lstm = [np.empty((n_steps, n, hidden), dtype=np.float32) for _ in range(4)]
        log = InnerEpisodeLog(trials=np.zeros(n, dtype=np.int64))
        obs, episode_starts, states = self.obs, self.episode_starts, self.states
        n_k = world.n_learners
        done = episode_starts
        for t in range(n_steps):
            es = episode_starts.astype(np.float32)
            logp, values, new_states = net.step(self._view(obs), states, self._view(es))
            logp_np = logp.reshape(n, n_x)
            cdf = np.cumsum(np.exp(logp_np.astype(np.float64)), axis=1)
            cdf[:, -1] = 2.0
            a = (cdf > u[t, 0][:, None]).argmax(1)
            res = world.step(a, u[t, 1], u[t, 2])
            terminal_values = np.zeros(n, dtype=np.float32)
            if res.truncated.any():  # predict_values(terminal_obs, lstm_states.vf, episode_starts=False)
                _, tv, _ = net.step(self._view(res.terminal_obs), new_states, np.zeros((n_k, n_envs), dtype=np.float32))
                terminal_values = tv.reshape(n)
            rewards[t] = bootstrap_truncated(res.reward, res.truncated, terminal_values, self.gamma)
            obs_buf[t], actions[t], starts[t] = obs, a, es
            vals[t] = values.reshape(n)
            logps[t] = logp_np[np.arange(n), a]
            h, c = states
            for buf, src in zip(lstm, (h[:n_k], c[:n_k], h[n_k:], c[n_k:]), strict=True):
                buf[t] = src.reshape(n, hidden)
            if res.inner_ended.size:
                log.copy.append(res.inner_ended)
                log.returns.append(res.inner_return)
                log.lengths.append(res.inner_length)
                log.success.append(res.inner_success)
                log.index.append(res.inner_index)
            log.trials += res.done
            obs, episode_starts, states, done = res.obs, res.done, new_states, res.done
        self.obs, self.episode_starts, self.states = obs, episode_starts, states
        _, last_values, _ = net.step(self._view(obs), states, self._view(done.astype(np.float32)))
        rollout = RecurrentRollout(
            obs=obs_buf,
            actions=actions,
            rewards=rewards,
            episode_starts=starts,
            values=vals,
            log_probs=logps,
            hidden_pi=lstm[0],
            cell_pi=lstm[1],
            hidden_vf=lstm[2],
            cell_vf=lstm[3],
            last_values=last_values.reshape(n),
            last_dones=np.asarray(done, dtype=bool),
            n_learners=n_k,
        )
        return rollout, log
