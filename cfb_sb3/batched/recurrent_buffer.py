"""Rollout data of K recurrent learners, as sb3-contrib's ``RecurrentRolloutBuffer`` holds it, and its minibatches.

Arrays are ``(n_steps, N, ...)`` with ``N = K * n_envs`` copies (copy ``k * n_envs + e``), float32 where the
buffer stores float32; the LSTM states are those *before* each step (``lstm_states=self._last_lstm_states`` in
``RecurrentPPO.collect_rollouts``), before any episode-start reset.  GAE is SB3's (:func:`~cfb_sb3.batched.buffer.gae`,
which ``RecurrentRolloutBuffer`` inherits).

Minibatches are sb3-contrib's (``RecurrentRolloutBuffer.get``): the buffer is flattened env-major
(``swap_and_flatten``, index ``e * n_steps + t``), *rotated* by a random split index drawn once per epoch
(``np.random.randint(n_steps * n_envs)``: ``indices = [split, ..., N - 1, 0, ..., split - 1]``) and cut into
consecutive blocks of ``batch_size``; inside a block a sequence starts at the block's first frame, at every
episode start and at every environment change (the first frame of each env, ``env_change``).
:func:`sequence_starts` gives those flags.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cfb_sb3.batched.buffer import gae

__all__ = ["RecurrentRollout", "rotations", "sequence_starts"]


@dataclass
class RecurrentRollout:
    """One iteration's data of K recurrent learners (``RecurrentRolloutBuffer``'s fields).

    :param obs: ``(T, N, obs_dim)`` float32 observations.
    :param actions: ``(T, N)`` int64 actions.
    :param rewards: ``(T, N)`` float32 rewards, truncation-bootstrapped.
    :param episode_starts: ``(T, N)`` float32.
    :param values: ``(T, N)`` float32 values of the collecting policy.
    :param log_probs: ``(T, N)`` float32 log-probabilities of the actions under it.
    :param hidden_pi: ``(T, N, H)`` float32 actor LSTM hidden state before each step.
    :param cell_pi: the actor's cell state.
    :param hidden_vf: the critic LSTM's hidden state.
    :param cell_vf: the critic's cell state.
    :param last_values: ``(N,)`` float32 value of the observation after the last step.
    :param last_dones: ``(N,)`` bool dones of the last step.
    :param n_learners: K.
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    episode_starts: np.ndarray
    values: np.ndarray
    log_probs: np.ndarray
    hidden_pi: np.ndarray
    cell_pi: np.ndarray
    hidden_vf: np.ndarray
    cell_vf: np.ndarray
    last_values: np.ndarray
    last_dones: np.ndarray
    n_learners: int

    @property
    def n_envs(self) -> int:
        """Copies per learner."""
        return self.actions.shape[1] // self.n_learners

    def advantages_and_returns(self, gamma: float, gae_lambda: float) -> tuple[np.ndarray, np.ndarray]:
        """SB3's GAE of this rollout, ``(T, N)`` each."""
        return gae(self.rewards, self.values, self.episode_starts, self.last_values, self.last_dones, gamma, gae_lambda)

    def flat(self, array: np.ndarray) -> np.ndarray:
        """``(T, N, ...)`` -> ``(K, n_envs * T, ...)`` in ``swap_and_flatten`` order (index ``e * T + t``)."""
        n_steps, n = array.shape[:2]
        rest = array.shape[2:]
        n_envs = n // self.n_learners
        moved = array.reshape(n_steps, self.n_learners, n_envs, *rest).swapaxes(0, 1).swapaxes(1, 2)
        return np.ascontiguousarray(moved).reshape(self.n_learners, n_envs * n_steps, *rest)

    def env_change(self) -> np.ndarray:
        """``(n_envs * T,)`` bool, the flat indices of each env's first frame (sb3-contrib's ``env_change``)."""
        n_steps = self.actions.shape[0]
        out = np.zeros(self.n_envs * n_steps, dtype=bool)
        out[::n_steps] = True
        return out


def rotations(split_indices: np.ndarray, n_samples: int) -> np.ndarray:
    """``(K, n_samples)`` flat indices of each learner's epoch order: ``arange`` rotated by its split index.

    :param split_indices: ``(K,)`` ints in ``[0, n_samples)`` (``np.random.randint(n_samples)`` in sb3-contrib).
    :param n_samples: ``n_envs * n_steps``.
    """
    split = np.asarray(split_indices, dtype=np.int64)
    return (np.arange(n_samples, dtype=np.int64)[None, :] + split[:, None]) % n_samples


def sequence_starts(is_start: np.ndarray, batch_inds: np.ndarray) -> np.ndarray:
    """``(K, b)`` bool: the frames of each learner's minibatch that start a sequence (``create_sequencers``).

    :param is_start: ``(K, n_samples)`` bool, episode start or env change of each flat index.
    :param batch_inds: ``(K, b)`` the minibatch's flat indices, in order.
    """
    out = np.take_along_axis(is_start, batch_inds, 1)
    out[:, 0] = True
    return out
