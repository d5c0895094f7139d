"""One PPO training call (``PPO.train()``) for K learners at once.

Per learner, exactly SB3's update (``stable_baselines3/ppo/ppo.py``, ``PPO.train``): for each of ``n_epochs``
epochs a fresh permutation of the ``n_envs * n_steps`` samples (the learner's own), cut into minibatches of
``batch_size`` (the last one shorter if it does not divide); per minibatch

* advantages normalised over the minibatch, ``(A - mean) / (std + 1e-8)`` (unbiased std), when
  ``normalize_advantage``;
* ``ratio = exp(log π(x|s) - log π_old(x|s))``, policy loss ``-mean(min(A ratio, A clip(ratio, 1 ± ε)))``
  (Schulman et al. 2017, Eq. 7);
* value prediction, clipped to ``V_old ± ε_vf`` if ``clip_range_vf``; value loss ``mean((R - V)²)``;
* entropy loss ``-mean(H(π(·|s)))``; ``loss = L_pi + c_ent L_ent + c_vf L_vf``;
* ``target_kl``: the approximate KL ``mean((ratio - 1) - log ratio)`` is computed before the step; above
  ``1.5 target_kl`` the learner skips this step and the rest of the call;
* gradient of the learner's loss, its global norm clipped to ``max_grad_norm`` (``clip_grad_norm_``:
  ``g *= min(1, max_norm / (‖g‖ + 1e-6))``), then Adam (:class:`~cfb_sb3.batched.optim.StackedAdam`).

A rollout of a tabular world visits few distinct states (about 30 in 512 frames of a Windy task), and the
loss depends on an observation only through its state: the networks are evaluated once per gradient step
on each learner's distinct states of the rollout (padded to the batch's largest count), and every sample
reads its state's logits and value (``gather``; the backward pass sums the samples of a state, SB3 sums
them in the weight gradient: the same sum, reassociated).

The K losses are summed before the backward pass: learner ``k``'s parameters receive exactly the gradient
of its own loss (the other terms do not depend on them, and ``d(sum)/d(loss_k) = 1`` leaves it unrounded).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch as th

from cfb_sb3.batched.buffer import Rollout
from cfb_sb3.batched.config import PPOConfig
from cfb_sb3.batched.optim import StackedAdam
from cfb_sb3.batched.policy import StackedActorCritic, categorical

__all__ = ["TrainStats", "ppo_train"]


@dataclass
class TrainStats:
    """What one training call did, per learner (``(K,)`` arrays; the SB3 logger's ``train/`` keys).

    :param n_steps: gradient steps taken.
    :param grad_norms: ``(n_minibatch_steps, K)`` global gradient norm before clipping (NaN once a learner stopped).
    :param clip_fraction: mean fraction of samples whose ratio left ``1 ± ε``.
    :param approx_kl: mean approximate KL of the last epoch.
    :param policy_loss: mean policy loss.
    :param value_loss: mean value loss.
    :param entropy_loss: mean entropy loss.
    :param stopped: whether ``target_kl`` stopped the learner early.
    """

    n_steps: np.ndarray
    grad_norms: np.ndarray
    clip_fraction: np.ndarray
    approx_kl: np.ndarray
    policy_loss: np.ndarray
    value_loss: np.ndarray
    entropy_loss: np.ndarray
    stopped: np.ndarray


def train_stats(
    sums: np.ndarray,
    n_minibatches: np.ndarray,
    norms: list[np.ndarray],
    approx_kl: np.ndarray,
    active: np.ndarray,
    diagnostics: bool,
) -> TrainStats:
    """An update's :class:`TrainStats` from its running sums (either engine): the per-learner means over the
    minibatches each learner took (NaN without ``diagnostics``)."""
    n_k = active.shape[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        means = sums / n_minibatches if diagnostics else np.full((4, n_k), np.nan)
    return TrainStats(
        n_steps=n_minibatches.astype(np.int64),
        grad_norms=np.asarray(norms).reshape(-1, n_k),
        clip_fraction=means[0],
        approx_kl=approx_kl,
        policy_loss=means[1],
        value_loss=means[2],
        entropy_loss=means[3],
        stopped=~active,
    )


def _permutations(
    epoch: int,
    n_learners: int,
    n_samples: int,
    generators: Sequence[np.random.Generator] | None,
    permutations: np.ndarray | None,
) -> np.ndarray:
    if permutations is not None:
        return permutations[:, epoch]
    if generators is None:
        raise ValueError("ppo_train needs generators (one per learner) or explicit permutations, got neither")
    return np.stack([g.permutation(n_samples) for g in generators])


def ppo_train(
    net: StackedActorCritic,
    optimizer: StackedAdam,
    obs_tables: th.Tensor,
    rollout: Rollout,
    config: PPOConfig,
    progress_remaining: float,
    *,
    generators: Sequence[np.random.Generator] | None = None,
    permutations: np.ndarray | None = None,
    diagnostics: bool = True,
) -> TrainStats:
    """PPO's update of K learners on their rollouts (SB3's ``PPO.train()`` per learner).

    :param net: the K actor-critics (updated in place).
    :param optimizer: their Adam state.
    :param obs_tables: ``(K, S, obs_dim)`` float32 tensor, learner ``k``'s observation of state ``s``.
    :param rollout: the data (collected by the current weights, or any other: only the buffer is read).
    :param config: hyperparameters.
    :param progress_remaining: SB3's ``_current_progress_remaining`` (schedules' argument).
    :param generators: one ``numpy.random.Generator`` per learner for the minibatch permutations.
    :param permutations: ``(K, n_epochs, n_envs * n_steps)`` explicit permutations (e.g. SB3's), instead.
    :param diagnostics: compute the losses, clip fractions and gradient norms of :class:`TrainStats` (a few
        device synchronisations per step); without, only ``n_steps``, ``approx_kl`` (with ``target_kl``) and
        ``stopped`` are filled, the rest NaN.
    """
    n_k = net.n_learners
    device = net.params.device
    adv_np, ret_np = rollout.advantages_and_returns(config.gamma, config.gae_lambda)
    n_samples = rollout.states.size // n_k
    if permutations is not None and permutations.shape != (n_k, config.n_epochs, n_samples):
        raise ValueError(f"permutations must have shape {(n_k, config.n_epochs, n_samples)}, got {permutations.shape}")

    def tensor(a: np.ndarray, dtype: th.dtype) -> th.Tensor:
        return th.as_tensor(rollout.flat(a), dtype=dtype, device=device)

    n_s = obs_tables.shape[1]
    states_flat = rollout.flat(rollout.states)
    distinct = [np.unique(row, return_inverse=True) for row in states_flat]
    n_u = max(u.size for u, _ in distinct)
    padded = np.stack([np.pad(u, (0, n_u - u.size), mode="edge") for u, _ in distinct])  # (K, U) states
    position = th.as_tensor(np.stack([inv.reshape(-1) for _, inv in distinct]), dtype=th.int64, device=device)
    rows = th.as_tensor(padded, device=device) + th.arange(n_k, device=device)[:, None] * n_s
    obs_u = obs_tables.reshape(n_k * n_s, -1).index_select(0, rows.reshape(-1)).view(n_k, n_u, -1)
    obs2 = th.cat([obs_u, obs_u], 0)  # actor and critic rows of the stacked nets read the same observation
    data = [
        position,
        tensor(rollout.actions, th.int64),
        tensor(rollout.values, th.float32),
        tensor(rollout.log_probs, th.float32),
        tensor(adv_np, th.float32),
        tensor(ret_np, th.float32),
    ]
    n_x = net.n_actions
    lr = config.lr(progress_remaining)
    clip = config.clip(progress_remaining)
    clip_vf = config.clip_vf(progress_remaining)
    active = np.ones(n_k, dtype=bool)
    norms: list[np.ndarray] = []
    sums = np.zeros((4, n_k))  # clip fraction, policy, value, entropy losses
    n_minibatches = np.zeros(n_k)
    approx_kl = np.full(n_k, np.nan)
    for epoch in range(config.n_epochs):
        idx = th.as_tensor(_permutations(epoch, n_k, n_samples, generators, permutations), device=device)
        pos_e, act_e, oldv_e, oldlp_e, adv_e, ret_e = (d.gather(1, idx) for d in data)
        flat_e = pos_e * n_x + act_e  # (state position, action) in the flattened (K, U * X) log-probabilities
        kl_sum, kl_n = np.zeros(n_k), 0
        for start in range(0, n_samples, config.batch_size):
            sl = slice(start, start + config.batch_size)
            pos = pos_e[:, sl]
            b = pos.shape[1]
            logits_u, values_u = net.forward_doubled(obs2)
            logp_u, entropy_u = categorical(logits_u)
            log_prob = logp_u.reshape(n_k, n_u * n_x).gather(1, flat_e[:, sl])
            values = values_u.gather(1, pos)
            entropy = entropy_u.gather(1, pos)
            adv = adv_e[:, sl]
            if config.normalize_advantage and b > 1:
                adv = (adv - adv.mean(1, keepdim=True)) / (adv.std(1, keepdim=True) + 1e-8)
            log_ratio = log_prob - oldlp_e[:, sl]
            ratio = th.exp(log_ratio)
            policy_loss = -th.min(adv * ratio, adv * th.clamp(ratio, 1 - clip, 1 + clip)).mean(1)
            old_v = oldv_e[:, sl]
            values_pred = values if clip_vf is None else old_v + th.clamp(values - old_v, -clip_vf, clip_vf)
            value_loss = ((ret_e[:, sl] - values_pred) ** 2).mean(1)
            entropy_loss = -entropy.mean(1)
            loss = policy_loss + config.ent_coef * entropy_loss + config.vf_coef * value_loss
            if diagnostics or config.target_kl is not None:
                with th.no_grad():
                    kl = ((ratio - 1) - log_ratio).mean(1).cpu().numpy()
                if config.target_kl is not None:
                    active &= ~(kl > 1.5 * config.target_kl)
                    if not active.any():
                        break
                kl_sum += kl
                kl_n += 1
            if diagnostics:
                with th.no_grad():
                    clip_frac = (th.abs(ratio - 1) > clip).float().mean(1)
                    stats = th.stack([clip_frac, policy_loss, value_loss, entropy_loss]).cpu().numpy()
                sums[:, active] += stats[:, active]
            n_minibatches[active] += 1
            grad = net.flat_grad(th.autograd.grad(loss.sum(), net.leaves))
            with th.no_grad():  # clip_grad_norm_ per learner: rows k (actor) and K + k (critic)
                sq = grad.square().sum(1)
                norm = (sq[:n_k] + sq[n_k:]).sqrt()
                coef = th.clamp(config.max_grad_norm / (norm + 1e-6), max=1.0)
                grad.mul_(coef.repeat(2)[:, None])
            if diagnostics:
                norms.append(np.where(active, norm.cpu().numpy(), np.nan))
            optimizer.step(grad, lr, None if active.all() else active)
        if kl_n:
            approx_kl = kl_sum / kl_n
        if not active.any():
            break
    return train_stats(sums, n_minibatches, norms, approx_kl, active, diagnostics)
