"""Rollout data of K learners and SB3's post-processing of it: truncation bootstrapping and GAE(λ).

Arrays are laid out as SB3's ``RolloutBuffer`` holds them, ``(n_steps, N)`` with ``N = K * n_envs`` copies
(copy ``k * n_envs + e``), in float32 where SB3 stores float32, and :func:`gae` runs SB3's own loop on them
(``RolloutBuffer.compute_returns_and_advantage``) with the same operations in the same order, so it is
bit-identical to SB3 on the same inputs.  :meth:`Rollout.flat` turns a ``(n_steps, N)`` array into the
``(K, n_envs * n_steps)`` env-major order of SB3's ``swap_and_flatten`` (index ``e * n_steps + t``), the
order minibatch indices refer to.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Rollout", "bootstrap_truncated", "gae"]


def bootstrap_truncated(reward: np.ndarray, truncated: np.ndarray, terminal_values: np.ndarray, gamma: float) -> np.ndarray:
    """SB3's timeout bootstrapping: ``r += γ V(terminal_obs)`` on the steps the time limit cut.

    ``OnPolicyAlgorithm.collect_rollouts`` (GitHub issue #633): for a ``done`` step whose info has
    ``TimeLimit.truncated``, ``rewards[idx] += self.gamma * terminal_value``, in float32 (the env's rewards
    are float32, the value a float32 tensor).

    :param reward: ``(N,)`` rewards of one step (any float dtype; returned as float32).
    :param truncated: ``(N,)`` bool, the copies whose episode the time limit cut at this step.
    :param terminal_values: ``(N,)`` float32 value of each copy's terminal observation (read where truncated).
    :param gamma: discount.
    """
    out = np.asarray(reward).astype(np.float32)
    if truncated.any():
        ids = np.flatnonzero(truncated)
        out[ids] += np.float32(gamma) * terminal_values[ids].astype(np.float32)
    return out


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    episode_starts: np.ndarray,
    last_values: np.ndarray,
    dones: np.ndarray,
    gamma: float,
    gae_lambda: float,
) -> tuple[np.ndarray, np.ndarray]:
    """GAE(λ) advantages and TD(λ) returns, SB3's ``RolloutBuffer.compute_returns_and_advantage``.

    ``δ_t = r_t + γ V(s_{t+1}) (1 - d_{t+1}) - V(s_t)``, ``A_t = δ_t + γ λ (1 - d_{t+1}) A_{t+1}``,
    ``R_t = A_t + V(s_t)`` (Schulman et al. 2016, Eq. 16; ``d_{t+1}`` is the next step's episode start, the
    last step's ``dones``).

    :param rewards: ``(T, N)`` float32 (bootstrapped) rewards.
    :param values: ``(T, N)`` float32 values of the observations.
    :param episode_starts: ``(T, N)`` float32, 1 where the observation starts an episode.
    :param last_values: ``(N,)`` float32 value of the observation after the last step.
    :param dones: ``(N,)`` bool dones of the last step.
    :param gamma: discount.
    :param gae_lambda: λ.
    :return: ``(advantages, returns)``, float32 ``(T, N)``.
    """
    n_steps = rewards.shape[0]
    advantages = np.zeros_like(rewards, dtype=np.float32)
    last_gae_lam: np.ndarray | float = 0
    for step in reversed(range(n_steps)):
        if step == n_steps - 1:
            next_non_terminal = 1.0 - dones.astype(np.float32)
            next_values = last_values
        else:
            next_non_terminal = 1.0 - episode_starts[step + 1]
            next_values = values[step + 1]
        delta = rewards[step] + gamma * next_values * next_non_terminal - values[step]
        last_gae_lam = delta + gamma * gae_lambda * next_non_terminal * last_gae_lam
        advantages[step] = last_gae_lam
    return advantages, advantages + values


@dataclass
class Rollout:
    """One iteration's data of K learners, ``(n_steps, N)`` arrays (SB3's ``RolloutBuffer`` fields).

    :param states: int64 state of each observation (the observation is ``obs_tables[k, state]``).
    :param actions: int64 actions.
    :param rewards: float32 rewards, truncation-bootstrapped.
    :param episode_starts: float32.
    :param values: float32 ``V(s_t)`` of the policy that collected the data.
    :param log_probs: float32 ``log π(x_t | s_t)`` of that policy.
    :param last_values: ``(N,)`` float32 value of the observation after the last step.
    :param last_dones: ``(N,)`` bool dones of the last step.
    :param n_learners: K.
    """

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    episode_starts: np.ndarray
    values: np.ndarray
    log_probs: np.ndarray
    last_values: np.ndarray
    last_dones: np.ndarray
    n_learners: int

    def advantages_and_returns(self, gamma: float, gae_lambda: float) -> tuple[np.ndarray, np.ndarray]:
        """:func:`gae` of this rollout, ``(T, N)`` each."""
        return gae(self.rewards, self.values, self.episode_starts, self.last_values, self.last_dones, gamma, gae_lambda)

    def flat(self, array: np.ndarray) -> np.ndarray:
        """``(T, N)`` -> ``(K, n_envs * T)`` in SB3's ``swap_and_flatten`` order (index ``e * T + t``)."""
        n_steps, n = array.shape
        n_envs = n // self.n_learners
        return np.ascontiguousarray(array.reshape(n_steps, self.n_learners, n_envs).transpose(1, 2, 0)).reshape(
            self.n_learners, n_envs * n_steps
        )
