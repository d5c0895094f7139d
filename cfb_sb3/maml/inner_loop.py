"""Algorithm 1's inner loop (lines 6-10): for one task, the inner step and the outer objective of Eq. (10).

:class:`InnerLoopMixin` is what :class:`~cfb_sb3.maml.MAML` does with one drawn world between drawing it and the
outer Adam step: the policy as tables at a parameter dict (:mod:`cfb_sb3.maml.heads`), the rollouts ``D_exp,in``
and ``D_exp,out`` (:mod:`cfb_sb3.maml.rollout`), the inner SGD step (Eq. 9) and the outer objective whose
θ-gradient is Eq. (10) (the surrogates of :mod:`cfb_sb3.maml.surrogate`).  It is a mixin of
:class:`~cfb_sb3.maml.MAML` alone: it holds no state of its own and reads MAML's (declared below).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from torch.func import functional_call

from cfb_sb3.core.cmdp import TabularModel, evaluate_policy
from cfb_sb3.maml.heads import Heads, Layers, direct_forward, mlp_layers
from cfb_sb3.maml.rollout import TabularBatch, TabularSampler, collect_episodes, collect_segments, collect_segments_numpy
from cfb_sb3.maml.surrogate import _magic_box, _n_episodes, frame_weights, past_logprob_sum

__all__ = ["InnerLoopMixin"]


class InnerLoopMixin:
    """Tables, rollouts and the per-task terms of Algorithm 1, for :class:`~cfb_sb3.maml.MAML` (see its parameters)."""

    # MAML's hyperparameters (its constructor's arguments)
    max_steps: int
    inner_lr: float
    frames_per_batch: int
    n_envs: int
    estimator: str
    outer_score: bool
    gamma: float
    gae_lambda: float
    dice_lambda: float | None
    ent_coef: float
    normalize_advantage: bool
    inner_normalization: str
    exact_interval: int
    fast: bool
    # MAML's state (set by ``set_tasks`` and ``_setup_model``; ``policy``, ``device``, ``_n_updates``: SB3's)
    obs_tables: list[np.ndarray] | None
    policy: ActorCriticPolicy
    device: th.device
    _n_updates: int
    _heads: Heads
    _mix_cache: dict[tuple[Any, ...], Any]
    _layers: Layers | None
    _layers_of: ActorCriticPolicy | None
    _rng: np.random.Generator
    _obs_tensors: dict[int, th.Tensor]
    _score_baseline: float

    # ------------------------------------------------------------------ networks
    def _params(self) -> dict[str, th.Tensor]:
        return {f"policy.{name}": p for name, p in self.policy.named_parameters()}

    def _forward(self, params: dict[str, th.Tensor], obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        if self.fast:
            if self._layers_of is not self.policy:  # the policy's layer list, found once per policy object
                self._layers, self._layers_of = mlp_layers(self.policy), self.policy
            if self._layers is not None:
                return direct_forward(self.policy, self._layers, params, obs)
        return functional_call(self._heads, params, (obs,))

    def _obs(self, task_index: int) -> th.Tensor:
        if task_index not in self._obs_tensors:
            assert self.obs_tables is not None
            self._obs_tensors[task_index] = th.as_tensor(self.obs_tables[task_index], device=self.device)
        return self._obs_tensors[task_index]

    def _tables(self, params: dict[str, th.Tensor], obs: th.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """Action-probability (S, X) and value (S,) tables of the policy at ``params`` (no gradient)."""
        with th.no_grad():
            logits, values = self._forward(params, obs)
            probs = th.softmax(logits.double(), -1)
        return probs.cpu().numpy(), values.double().cpu().numpy()

    def _evaluate(
        self, params: dict[str, th.Tensor], obs: th.Tensor, batch: TabularBatch
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Per-frame ``log π(x_t | s_t)``, entropy and value at ``params``, shape (n, L); zero on padding."""
        uniq, inv = np.unique(batch.states, return_inverse=True)
        logits, values = self._forward(params, obs[th.as_tensor(uniq, device=self.device)])
        logp = th.log_softmax(logits, -1)
        entropy = -(logp.exp() * logp).sum(-1)
        inv_t = th.as_tensor(inv.reshape(batch.states.shape), device=self.device)
        act = th.as_tensor(batch.actions, device=self.device)
        valid = th.as_tensor(batch.valid, device=self.device, dtype=logp.dtype)
        lp = logp[inv_t, act] * valid
        return lp, entropy[inv_t] * valid, values[inv_t] * valid

    # ------------------------------------------------------------------ data
    def _collect(self, sampler: TabularSampler, probs: np.ndarray) -> TabularBatch:
        if self.estimator == "reinforce":
            return collect_episodes(sampler, probs, self.frames_per_batch // self.max_steps, self.max_steps)
        collect = collect_segments if self.fast else collect_segments_numpy
        return collect(sampler, probs, self.n_envs, self.frames_per_batch // self.n_envs, self.max_steps)

    def _weights(self, batch: TabularBatch, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """``(W, value_targets, norm)``: :func:`~cfb_sb3.maml.surrogate.frame_weights` with this instance's settings."""
        return frame_weights(batch, values, self.estimator, self.gamma, self.gae_lambda, self.normalize_advantage, self.fast)

    def _past_logprob_sum(self, lp: th.Tensor, batch: TabularBatch, lam: float) -> th.Tensor:
        """``Λ_t`` of every frame: :func:`~cfb_sb3.maml.surrogate.past_logprob_sum` with this instance's cache."""
        return past_logprob_sum(lp, batch, lam, self._mix_cache, self.fast)

    # ------------------------------------------------------------------ Eqs. (9)-(11)
    def _task_terms(self, task_index: int, model: TabularModel, first_order: bool) -> dict[str, Any]:
        """One task of Algorithm 1 (lines 6-10): the outer objective whose θ-gradient is Eq. (10)."""
        obs = self._obs(task_index)
        if model.n_states != obs.shape[0]:
            raise ValueError(f"task {task_index}: model has {model.n_states} states, obs_table {obs.shape[0]} rows")
        sampler = TabularSampler(model, self._rng)
        theta = self._params()
        names = list(theta)
        dt = next(iter(theta.values())).dtype

        # D_exp,in with π_θ  (Alg. 1 line 7)
        probs, values = self._tables(theta, obs)
        d_in = self._collect(sampler, probs)
        w_in, tgt_in, norm_in = self._weights(d_in, values)
        lp_in, ent_in, val_in = self._evaluate(theta, obs, d_in)
        w_in_t = th.as_tensor(w_in, dtype=dt, device=self.device)
        valid_in = th.as_tensor(d_in.valid, dtype=dt, device=self.device)
        if self.estimator == "gae" and self.inner_normalization == "episode":
            norm_in = float(_n_episodes(d_in))  # Eq. (9): 1/N Σ_τ Σ_t
        if first_order or self.outer_score:
            # gradient = Eq. (9); Hessian = Σ ∇² log π · W only (the score product comes from Eq. 10's score term)
            inner = (lp_in * w_in_t).sum() / norm_in
        else:
            lam = (
                self.dice_lambda
                if self.dice_lambda is not None
                else (1.0 if self.estimator == "reinforce" else self.gae_lambda)
            )
            big_lambda = self._past_logprob_sum(lp_in, d_in, float(lam))
            # gradient = Eq. (9); Hessian = Eq. (11) (causal form)
            inner = ((_magic_box(big_lambda) - _magic_box(big_lambda - lp_in)) * w_in_t * valid_in).sum() / norm_in
        if self.ent_coef:
            inner = inner + self.ent_coef * ent_in.sum() / valid_in.sum()
        grads = th.autograd.grad(inner, [theta[n] for n in names], create_graph=not first_order, allow_unused=True)
        # θ_i = θ + α ∇̂J(θ, D_in)  (Alg. 1 line 9, SGD ascent on Eq. 9)
        theta_i = {}
        for n, g in zip(names, grads, strict=True):
            if g is None:
                theta_i[n] = theta[n]
            else:
                theta_i[n] = theta[n] + self.inner_lr * (g.detach() if first_order else g)

        # D_exp,out with π_θi  (Alg. 1 line 10)
        probs_i, values_i = self._tables(theta_i, obs)
        # how far the inner step moved the policy on D_in's states: mean KL(π_θ || π_θi)
        kl_s = (probs * (np.log(np.maximum(probs, 1e-300)) - np.log(np.maximum(probs_i, 1e-300)))).sum(-1)
        inner_kl = float(kl_s[d_in.states][d_in.valid].mean()) if d_in.valid.any() else 0.0
        gain = float("nan")
        if self.exact_interval and self._n_updates % self.exact_interval == 0:
            world = (model.transition, model.reward, model.initial, self.max_steps, self.gamma)
            gain = evaluate_policy(probs_i, *world) - evaluate_policy(probs, *world)
        d_out = self._collect(sampler, probs_i)
        w_out, tgt_out, norm_out = self._weights(d_out, values_i)
        lp_out, ent_out, val_out = self._evaluate(theta_i, obs, d_out)
        w_out_t = th.as_tensor(w_out, dtype=dt, device=self.device)
        valid_out = th.as_tensor(d_out.valid, dtype=dt, device=self.device)
        # ∇_θ of this = (I + α ∇̂²J(θ, D_in)) ∇̂J(θ_i, D_out)  (Eq. 10, first term)
        objective = (lp_out * w_out_t).sum() / norm_out
        if self.ent_coef:
            objective = objective + self.ent_coef * ent_out.sum() / valid_out.sum()
        j_out = float(w_out[:, 0].mean()) if self.estimator == "reinforce" else float("nan")
        if self.outer_score and not first_order:
            # + Ĵ(θ_i, D_out) Σ_{τ∈D_in} Σ_t ∇ log π(x_t | s_t; θ)  (Eq. 10, second term)
            objective = objective + (j_out - self._score_baseline) * lp_in.sum()
            self._score_baseline = 0.9 * self._score_baseline + 0.1 * j_out

        value_loss = (
            ((val_in - th.as_tensor(tgt_in, dtype=dt, device=self.device)) ** 2).sum()
            + ((val_out - th.as_tensor(tgt_out, dtype=dt, device=self.device)) ** 2).sum()
        ) / (valid_in.sum() + valid_out.sum())
        return {
            "objective": objective,
            "value_loss": value_loss,
            "inner_grad_norm": float(th.sqrt(sum(((g.detach() ** 2).sum() for g in grads if g is not None), th.zeros(())))),
            "entropy_in": float(ent_in.detach().sum() / valid_in.sum()),
            "frames": d_in.n_frames + d_out.n_frames,
            "returns_in": d_in.episode_returns,
            "returns_out": d_out.episode_returns,
            "reward_in": float((d_in.rewards * d_in.valid).sum() / max(d_in.n_frames, 1)),
            "reward_out": float((d_out.rewards * d_out.valid).sum() / max(d_out.n_frames, 1)),
            "j_out": j_out,
            "inner_kl": inner_kl,
            "inner_gain": gain,
        }
