"""The meta-gradient maths of Causal-MAML (paper §3.2): the DiCE surrogates of Eqs. (9)-(11) and their weights.

:class:`~cfb_sb3.maml.MAML` builds its objectives from these pieces; nothing here knows SB3.

Second-order terms are obtained by automatic differentiation of a DiCE ("magic box",
Foerster et al. 2018; Farquhar et al. 2019) inner surrogate through ``torch.func.functional_call`` (with
``fast=True``, the default, through the same layers called as functions on the parameter dict: the same
operations, without ``functional_call``'s module reparametrisation; :mod:`cfb_sb3.maml.heads`):

    L_in(θ) = 1/N Σ_τ Σ_t [□(Λ_t) − □(Λ_t − log π_t)] · W_t,    □(x) = exp(x − ⊥x),
    Λ_t = Σ_{t' ≤ t} λ^{t−t'} log π(x_t' | s_t'; θ)

Its value is 0, its gradient is ``1/N Σ_τ Σ_t ∇log π_t · W_t`` (Eq. 9 when ``W_t`` is the discounted
reward-to-go ``Σ_{t'≥t} γ^{t'} r_t'``) and, for ``λ = 1``, its Hessian is
``1/N Σ_τ Σ_t γ^t r_t (Σ_{t'≤t} ∇² log π_t' + ∇Λ_t ∇Λ_tᵀ)``: Eq. (11) in its causal form (each reward
scored only by the actions before it; same expectation, the exact ``∇² J``, lower variance).
Differentiating the outer surrogate at ``θ_i = θ + α ∇L_in(θ)`` with respect to ``θ`` then gives
``(I + α ∇̂² J) ∇̂ J(θ_i)``, the first term of Eq. (10).

A note on Eq. (10)'s second term ``Ĵ(θ_i) Σ_{D_in} ∇log π``: it is the score of ``D_in``'s own
distribution, and in expectation it equals ``α E[∇Λ ∇Aᵀ] ∇J(θ_i)`` (``A = Σ_t log π_t W_t``) -- the same
score-product part of the Hessian that Eq. (11) already contains, so using both counts that part twice.
The unbiased pairs are (a) Eq. (11)'s Hessian without the score term (``outer_score=False``, the default,
checked against the exact meta-gradient in ``tests/test_maml.py``) and (b) the score term with only the
``Σ ∇² log π · W`` part of the Hessian (``outer_score=True``; the score term uses ``Ĵ(θ_i) − b`` with ``b`` a
running mean of earlier ``Ĵ``, independent of ``D_in``).  (b) is unbiased in theory but its variance grows
with the batch size (``Σ`` over all of ``D_in``; why (a) is the default: ``docs/design.md``).

The weights ``W_t`` of the two estimators (:func:`frame_weights`):

* ``"reinforce"`` -- exact Eqs. (9)-(11): complete episodes, ``W_t`` the discounted reward-to-go from the
  episode start, ``λ = 1``.  Consistent, not unbiased at a finite batch: the inner step is taken on the batch's
  own estimate, so the expected meta-gradient differs from the exact one by a bias that shrinks with the
  trajectories per task ``D`` (measured in ``docs/theory.md``).
* ``"gae"`` -- truncated rows with resets, ``W_t`` the GAE(γ, λ) advantage from the value head (bootstrapped at
  truncation), per-frame mean instead of per-episode sum (as in SB3's PPO/A2C), no ``γ^t`` factor, and
  Loaded-DiCE discounting ``λ`` of the past log-probabilities in the score product (:func:`past_logprob_sum`).
  Biased like every actor-critic estimator, far lower variance.
"""

from __future__ import annotations

import functools
import itertools
import operator
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th

from cfb_sb3.maml.rollout import TabularBatch

__all__ = ["frame_weights", "past_logprob_sum"]


def _n_episodes(batch: TabularBatch) -> int:
    """Episodes (complete or cut by the batch) in a batch: the ``N`` of Eq. (9)."""
    ep = np.where(batch.valid, batch.episode, -1)
    return int(max((ep.max(1) + 1).sum(), 1))


def _tensor_sum(tensors: Sequence[th.Tensor]) -> th.Tensor:
    """``t_0 + t_1 + ...`` in order (Python's ``sum`` without its int start, so the type is a tensor)."""
    return functools.reduce(operator.add, tensors)


def _gae_rows(delta: np.ndarray, cont: np.ndarray, gamma_lambda: float) -> np.ndarray:
    """GAE(γ, λ) advantages ``A_t = δ_t + γλ·c_t·A_{t+1}`` row by row in Python floats.

    The same IEEE operations in the same order as the vectorised reference loop of :func:`frame_weights`
    (``δ + ((γλ · c) · A)``), hence the same bits, without a numpy call per frame.
    """
    out = []
    for d_row, c_row in zip(delta.tolist(), cont.tolist(), strict=True):
        acc = 0.0
        row = [0.0] * len(d_row)
        for t in range(len(d_row) - 1, -1, -1):
            acc = d_row[t] + gamma_lambda * c_row[t] * acc
            row[t] = acc
        out.append(row)
    return np.array(out, dtype=np.float64).reshape(delta.shape)


def _episode_blocks(decay: th.Tensor, episode: np.ndarray) -> th.Tensor:
    """``decay`` where frames ``s, t`` of a row belong to the same episode, +0 elsewhere, shape (n, L, L).

    Episodes of a row are contiguous runs of one counter value (a counter that never decreases), so the mask of
    equal counters is a block diagonal: copying the blocks is the masked product at a fraction of its cost.
    """
    if (np.diff(episode, axis=1) < 0).any():  # not runs: the plain mask
        same = th.as_tensor(episode, device=decay.device)
        return decay * (same[:, :, None] == same[:, None, :])
    out = th.zeros_like(decay)
    L = episode.shape[1]
    for i, row in enumerate(episode):
        edges = [0, *(np.flatnonzero(np.diff(row)) + 1).tolist(), L]
        for a, b in itertools.pairwise(edges):
            out[i, a:b, a:b] = decay[i, a:b, a:b]
    return out


def _magic_box(x: th.Tensor) -> th.Tensor:
    """DiCE's □(x) = exp(x − ⊥x): value 1, derivatives those of exp(x)."""
    return th.exp(x - x.detach())


def frame_weights(
    batch: TabularBatch,
    values: np.ndarray,
    estimator: str,
    gamma: float,
    gae_lambda: float,
    normalize_advantage: bool,
    fast: bool = True,
) -> tuple[np.ndarray, np.ndarray, float]:
    """``(W, value_targets, norm)``: the per-frame weights of the surrogates and their normaliser.

    :param batch: the frames.
    :param values: (S,) value of each state (the value head; read by ``"gae"``).
    :param estimator: ``"reinforce"`` (``W_t = Σ_{t'≥t} γ^{t'} r_t'``, Eq. 9; norm: the rows) or ``"gae"`` (the
        GAE(γ, λ) advantage; norm: the frames).
    :param gamma: discount γ.
    :param gae_lambda: GAE λ.
    :param normalize_advantage: standardise the GAE advantages over the batch.
    :param fast: the GAE recursion in Python floats (:func:`_gae_rows`; same bits) instead of the numpy loop.
    """
    valid = batch.valid
    r = batch.rewards * valid
    n, L = r.shape
    if estimator == "reinforce":
        disc = gamma ** batch.step.astype(np.float64)
        weights = np.cumsum((disc * r)[:, ::-1], axis=1)[:, ::-1] * valid  # Σ_{t'≥t} γ^{t'} r_t'  (Eq. 9)
        targets = np.zeros_like(r)
        acc = np.zeros(n)
        for t in reversed(range(L)):
            acc = r[:, t] + gamma * acc
            targets[:, t] = acc
        return weights, targets * valid, float(n)
    v = values[batch.states]
    v_next = values[batch.next_states] * ~batch.terminated
    delta = batch.rewards + gamma * v_next - v
    cont = ~(batch.terminated | batch.truncated)
    if fast:
        adv = _gae_rows(delta, cont, gamma * gae_lambda)
    else:
        adv = np.zeros_like(delta)
        acc = np.zeros(n)
        for t in reversed(range(L)):
            acc = delta[:, t] + gamma * gae_lambda * cont[:, t] * acc
            adv[:, t] = acc
    targets = adv + v
    if normalize_advantage and adv.size > 1:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    return adv, targets, float(batch.n_frames)


def past_logprob_sum(
    lp: th.Tensor, batch: TabularBatch, lam: float, cache: dict[tuple[Any, ...], Any], fast: bool = True
) -> th.Tensor:
    """``Λ_t = Σ_{t'≤t, same episode} λ^{t−t'} log π_t'`` for every frame, shape (n, L).

    :param lp: (n, L) per-frame ``log π``.
    :param batch: the frames (their episode counters).
    :param lam: the discount λ of past log-probabilities.
    :param cache: the DiCE decay matrix of the last shape, kept between calls when ``fast`` (one entry).
    :param fast: read and fill ``cache``; otherwise build the mixing matrix every call (the reference).
    """
    single_episode = bool((batch.episode == 0).all())
    if lam == 1.0 and single_episode:
        return th.cumsum(lp, dim=1)
    n, L = lp.shape
    key = (n, L, float(lam), lp.dtype, lp.device)
    if fast and key in cache:
        # the cached (n, L, L) decay in lp's dtype on the same-episode blocks, +0 elsewhere: exactly the
        # reference's as_tensor(decay * same) below; the cache is read-only in the graph
        mix = cache[key]
        if not single_episode:
            mix = _episode_blocks(mix, batch.episode)
        return th.einsum("es,est->et", lp, mix)
    t = np.arange(L)
    lag = t[None, :] - t[:, None]  # [t', t] -> t - t'
    decay = np.where(lag >= 0, float(lam) ** np.clip(lag, 0, None), 0.0)
    same = batch.episode[:, :, None] == batch.episode[:, None, :]
    mix = th.as_tensor(decay[None] * same, dtype=lp.dtype, device=lp.device)
    if fast:  # one entry: a gae batch's (n, L) is fixed, a reinforce batch's L varies
        cache.clear()
        cache[key] = th.as_tensor(np.repeat(decay[None], n, axis=0), dtype=lp.dtype, device=lp.device)
    return th.einsum("es,est->et", lp, mix)
