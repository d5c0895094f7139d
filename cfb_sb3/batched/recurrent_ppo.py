"""One RecurrentPPO training call (sb3-contrib's ``RecurrentPPO.train()``) for K learners at once.

Per learner, exactly sb3-contrib's update (``sb3_contrib/ppo_recurrent/ppo_recurrent.py``): for each of
``n_epochs`` epochs the learner's own rotation of its flattened buffer (:mod:`cfb_sb3.batched.recurrent_buffer`),
cut into minibatches of ``batch_size`` consecutive frames, each run through the LSTM from the stored states at
its sequence starts (:meth:`~cfb_sb3.batched.recurrent_policy.StackedRecurrentActorCritic.sequence`); per
minibatch, over its real (unpadded, ``mask``) frames:

* advantages normalised, ``(A - mean) / (std + 1e-8)`` (unbiased std), when ``normalize_advantage``;
* ``ratio = exp(log π(x|h) - log π_old(x|h))``, policy loss ``-mean(min(A ratio, A clip(ratio, 1 ± ε)))``
  (Schulman et al. 2017, Eq. 7);
* value prediction (clipped to ``V_old ± ε_vf`` if ``clip_range_vf``), value loss ``mean((R - V)²)``;
* entropy loss ``-mean(H)``; ``loss = L_pi + c_ent L_ent + c_vf L_vf``;
* ``target_kl``: above ``1.5 target_kl`` the learner skips this step and the rest of the call;
* the learner's global gradient norm clipped to ``max_grad_norm``, then Adam
  (:class:`~cfb_sb3.batched.optim.StackedAdam`, SB3's ``eps=1e-5``).

The K losses are summed before the backward pass; learner ``k``'s parameters receive exactly its own gradient.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch as th

from cfb_sb3.batched.config import PPOConfig
from cfb_sb3.batched.optim import StackedAdam
from cfb_sb3.batched.policy import categorical
from cfb_sb3.batched.ppo import TrainStats, train_stats
from cfb_sb3.batched.recurrent_buffer import RecurrentRollout, rotations, sequence_starts
from cfb_sb3.batched.recurrent_policy import StackedRecurrentActorCritic

__all__ = ["recurrent_ppo_train"]


def _split_indices(
    epoch: int, n_learners: int, n_samples: int, generators: Sequence[np.random.Generator] | None, splits: np.ndarray | None
) -> np.ndarray:
    if splits is not None:
        return splits[:, epoch]
    if generators is None:
        raise ValueError("recurrent_ppo_train needs generators (one per learner) or explicit split_indices, got neither")
    return np.array([g.integers(n_samples) for g in generators], dtype=np.int64)


def recurrent_ppo_train(
    net: StackedRecurrentActorCritic,
    optimizer: StackedAdam,
    rollout: RecurrentRollout,
    config: PPOConfig,
    progress_remaining: float,
    *,
    generators: Sequence[np.random.Generator] | None = None,
    split_indices: np.ndarray | None = None,
    diagnostics: bool = True,
) -> TrainStats:
    """RecurrentPPO's update of K learners on their rollouts (sb3-contrib's ``RecurrentPPO.train()`` per learner).

    :param net: the K recurrent actor-critics (updated in place).
    :param optimizer: their Adam state.
    :param rollout: the data.
    :param config: hyperparameters (sb3-contrib's ``RecurrentPPO`` arguments of the same names).
    :param progress_remaining: SB3's ``_current_progress_remaining``.
    :param generators: one ``numpy.random.Generator`` per learner for the epochs' split indices.
    :param split_indices: ``(K, n_epochs)`` explicit split indices (e.g. sb3-contrib's), instead.
    :param diagnostics: fill the losses, clip fractions and gradient norms of the returned stats.
    """
    n_k = net.n_learners
    device = net.params.device
    n_samples = rollout.actions.size // n_k
    if split_indices is not None:
        split_indices = np.asarray(split_indices)
        if split_indices.shape != (n_k, config.n_epochs) or split_indices.min() < 0 or split_indices.max() >= n_samples:
            raise ValueError(
                f"split_indices must have shape {(n_k, config.n_epochs)} with values in [0, {n_samples}), "
                f"got shape {split_indices.shape}"
            )
    adv_np, ret_np = rollout.advantages_and_returns(config.gamma, config.gae_lambda)
    starts_flat = rollout.flat(rollout.episode_starts)  # (K, n) float32
    is_start = (starts_flat != 0) | rollout.env_change()[None, :]
    keep = th.as_tensor(1.0 - starts_flat, device=device)[..., None]
    stored_h = th.cat([th.as_tensor(rollout.flat(a), device=device) for a in (rollout.hidden_pi, rollout.hidden_vf)], 0)
    stored_c = th.cat([th.as_tensor(rollout.flat(a), device=device) for a in (rollout.cell_pi, rollout.cell_vf)], 0)
    keep2 = th.cat([keep, keep], 0)
    init_h_all, init_c_all = keep2 * stored_h, keep2 * stored_c  # sb3-contrib: (1 - episode_start) * state

    def tensor(a: np.ndarray, dtype: th.dtype) -> th.Tensor:
        return th.as_tensor(rollout.flat(a), dtype=dtype, device=device)

    data = [
        tensor(rollout.obs, th.float32),
        tensor(rollout.actions, th.int64),
        tensor(rollout.values, th.float32),
        tensor(rollout.log_probs, th.float32),
        tensor(adv_np, th.float32),
        tensor(ret_np, th.float32),
    ]
    rows_k = th.arange(n_k, device=device)[:, None]
    rows_2k = th.arange(2 * n_k, device=device)[:, None]
    lr = config.lr(progress_remaining)
    clip = config.clip(progress_remaining)
    clip_vf = config.clip_vf(progress_remaining)
    active = np.ones(n_k, dtype=bool)
    norms: list[np.ndarray] = []
    sums = np.zeros((4, n_k))
    n_minibatches = np.zeros(n_k)
    approx_kl = np.full(n_k, np.nan)
    for epoch in range(config.n_epochs):
        order_np = rotations(_split_indices(epoch, n_k, n_samples, generators, split_indices), n_samples)
        order = th.as_tensor(order_np, device=device)
        obs_e, act_e, oldv_e, oldlp_e, adv_e, ret_e = (d[rows_k, order] for d in data)
        order2 = th.cat([order, order], 0)
        init_h_e, init_c_e = init_h_all[rows_2k, order2], init_c_all[rows_2k, order2]
        kl_sum, kl_n = np.zeros(n_k), 0
        for start in range(0, n_samples, config.batch_size):
            sl = slice(start, start + config.batch_size)
            seq_start = sequence_starts(is_start, order_np[:, sl])
            start_any: list[bool] = np.asarray(seq_start.any(0), dtype=bool).tolist()
            start_t = th.as_tensor(np.concatenate([seq_start, seq_start]), device=device)
            logits, values = net.sequence(obs_e[:, sl], init_h_e[:, sl], init_c_e[:, sl], start_t, start_any)
            logp, entropy = categorical(logits)
            log_prob = logp.gather(2, act_e[:, sl, None])[..., 0]
            adv = adv_e[:, sl]
            if config.normalize_advantage:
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
                    kl = ((th.exp(log_ratio) - 1) - log_ratio).mean(1).cpu().numpy()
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
                row_norm = th.linalg.vector_norm(grad, dim=1)
                norm = th.hypot(row_norm[:n_k], row_norm[n_k:])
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
