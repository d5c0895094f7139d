"""Decision-Pretrained Transformer (Lee et al., 2023) for the tabular worlds (paper Fig. 7 j–l).

DPT is a transformer that maps a *query observation* and an *in-context dataset* of transitions
``(o, x, r, o')`` collected in one task to a distribution over actions.  It is pretrained by
supervised learning: the label of a query state is the optimal action of the task the context came
from.  Here every pretraining context comes from a model drawn from a source — a
:class:`~cfb_sb3.posterior.sampler.PosteriorSampler` for Causal-DPT (the counterfactual bootstrap), the plug-in
:class:`~cfb_sb3.posterior.sampler.NaiveModel` for DPT — and the label is exact: the drawn model is planned
by backward induction (:func:`cfb_sb3.core.cmdp.q_values`, the same recursion as
:func:`~cfb_sb3.core.cmdp.plan_optimal_policy`), once per draw.

Architecture
------------
One token per context transition, ``[o, onehot(x), r, o', 0]``, and one query token ``[o_q, 0, 0, 0, 1]``,
embedded linearly and passed through a pre-norm :class:`torch.nn.TransformerEncoder` (no positional
encodings: the context is a *set*, so a ring buffer needs no reordering); the action logits are read
off the query token.  Padded context slots are excluded with ``src_key_padding_mask``, so the output
does not depend on what they hold.

Pretraining batch (:class:`ContextSampler`)
-------------------------------------------
``models_per_batch`` (task, model) draws per iteration, each planned once and reused for
``batch_size / models_per_batch`` contexts.  A context is a rollout of ``context_len`` steps of a
behaviour policy in the drawn model (all contexts stepped together in numpy; episodes restart at
terminal states and after ``max_steps``): ``behaviour="random"`` (uniform actions) or ``"mixed"``
(each context draws ``eps ~ U(0, 1)`` and plays optimally with probability ``1 - eps``).  Each
context keeps its first ``n ~ U{0..context_len}`` transitions (so DPT learns every context size, the
empty one included); its query is, with probability 1/2, the state right after them (what deployment
asks) and otherwise a state visited in them.  Labels are uniform over the optimal actions (ties are
kept, not broken towards action 0); the loss is cross-entropy.

Online deployment (:func:`dpt_adapt`)
--------------------------------------
In the true target task, DPT samples every action from its prediction given the agent's own most
recent ``context_len`` transitions in that task (accumulated across episodes).  There are no gradient
updates: all adaptation is in context.  The learning curve has the columns of
:func:`cfb_sb3.common.adaptation.adapt` (:data:`~cfb_sb3.common.adaptation.CURVE_COLUMNS`), one row per ``n_steps``
frames.  Deployment runs the encoder through :meth:`DPT.query_logits`, which caches what does not depend
on the query (each context token's embedding and first-layer projections, every state's query token)
and computes the last layer at the query only: the same logits up to float rounding, about 1.3x less
CPU per frame than :meth:`DPT.logits_from_embeddings`.

Saving
------
:meth:`DPT.save` writes SB3's zip format (:func:`~stable_baselines3.common.save_util.save_to_zip_file`):
``data`` holds the constructor arguments (JSON), ``params`` the module's ``state_dict`` under
``"policy"`` and the Adam state under ``"optimizer"``; :meth:`DPT.load` rebuilds the module from them.
"""

from __future__ import annotations

import pathlib
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
import scipy.sparse as sp
import torch as th
from stable_baselines3.common.save_util import load_from_zip_file, save_to_zip_file
from torch import nn
from torch.nn import functional as F

from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.tabular_envs.tabular_vec_env import sparse_rows

__all__ = ["DPT", "ContextSampler", "dpt_accuracy", "dpt_adapt", "optimal_action_sets", "pretrain_dpt"]

_BEHAVIOURS = ("random", "mixed")


def _positive(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _layer_norm(norm: nn.LayerNorm, x: th.Tensor) -> th.Tensor:
    return F.layer_norm(x, norm.normalized_shape, norm.weight, norm.bias, norm.eps)


def _attention(q: th.Tensor, k: th.Tensor, v: th.Tensor, n_heads: int) -> th.Tensor:
    """Multi-head scaled dot-product attention on (B, T, d) projections, heads concatenated back."""
    batch, t_q, d = q.shape
    head = d // n_heads

    def split(x: th.Tensor) -> th.Tensor:
        return x.reshape(batch, x.shape[1], n_heads, head).transpose(1, 2)

    return F.scaled_dot_product_attention(split(q), split(k), split(v)).transpose(1, 2).reshape(batch, t_q, d)


# ---------------------------------------------------------------------- the transformer
class DPT(nn.Module):
    """Decision-Pretrained Transformer over tabular observations, with its own Adam trainer.

    :param obs_dim: observation size (``obs_table.shape[1]``).
    :param n_actions: number of discrete actions.
    :param context_len: the largest in-context dataset (number of transitions) it is trained and deployed with.
    :param d_model: token embedding width.
    :param n_layers: transformer encoder layers.
    :param n_heads: attention heads (must divide ``d_model``).
    :param learning_rate: Adam step size of :meth:`train_step`.
    :param weight_decay: AdamW weight decay.
    :param seed: seed of the weight initialisation (the global torch RNG is left untouched).
    :param device: torch device.
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        *,
        context_len: int = 128,
        d_model: int = 64,
        n_layers: int = 2,
        n_heads: int = 2,
        learning_rate: float = 1e-3,
        weight_decay: float = 1e-4,
        seed: int = 0,
        device: str | th.device = "cpu",
    ) -> None:
        super().__init__()
        self.obs_dim = _positive("obs_dim", obs_dim)
        self.n_actions = _positive("n_actions", n_actions)
        self.context_len = _positive("context_len", context_len)
        d_model, n_layers, n_heads = (
            _positive("d_model", d_model),
            _positive("n_layers", n_layers),
            _positive("n_heads", n_heads),
        )
        if d_model % n_heads:
            raise ValueError(f"n_heads={n_heads} must divide d_model={d_model}")
        self.config: dict[str, Any] = dict(
            obs_dim=self.obs_dim,
            n_actions=self.n_actions,
            context_len=self.context_len,
            d_model=d_model,
            n_layers=n_layers,
            n_heads=n_heads,
            learning_rate=float(learning_rate),
            weight_decay=float(weight_decay),
            seed=int(seed),
        )
        self.token_dim = 2 * self.obs_dim + self.n_actions + 2
        with th.random.fork_rng(devices=[]):
            th.manual_seed(int(seed))
            self.embed = nn.Linear(self.token_dim, d_model)
            layer = nn.TransformerEncoderLayer(
                d_model, n_heads, dim_feedforward=4 * d_model, dropout=0.0, batch_first=True, norm_first=True
            )
            self.encoder = nn.TransformerEncoder(layer, n_layers, enable_nested_tensor=False)
            self.norm = nn.LayerNorm(d_model)
            self.head = nn.Linear(d_model, self.n_actions)
        self.device = th.device(device)
        self.to(self.device)
        self.optimizer = th.optim.AdamW(self.parameters(), lr=float(learning_rate), weight_decay=float(weight_decay))
        #: one dict per :func:`pretrain_dpt` iteration (``iteration``, ``loss``, ``accuracy``, ``wall_time``)
        self.history: list[dict[str, float]] = []

    # ---------------------------------------------------------------- forward
    def tokens(self, obs: th.Tensor, actions: th.Tensor, rewards: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
        """Context tokens ``[o, onehot(x), r, o', 0]`` of shape (B, L, token_dim).

        :param obs: (B, L, obs_dim) observations.
        :param actions: (B, L) integer actions (out-of-range values in padded slots are clamped).
        :param rewards: (B, L) rewards.
        :param next_obs: (B, L, obs_dim) next observations.
        """
        onehot = F.one_hot(actions.long().clamp(0, self.n_actions - 1), self.n_actions).to(obs.dtype)
        flag = th.zeros_like(rewards)[..., None]
        return th.cat([obs, onehot, rewards[..., None], next_obs, flag], -1)

    def forward(
        self,
        query_obs: th.Tensor,
        obs: th.Tensor,
        actions: th.Tensor,
        rewards: th.Tensor,
        next_obs: th.Tensor,
        mask: th.Tensor,
    ) -> th.Tensor:
        """Action logits (B, n_actions) at ``query_obs`` given the in-context datasets.

        :param query_obs: (B, obs_dim) query observations.
        :param obs: (B, L, obs_dim) context observations, ``L <= context_len`` (may be 0).
        :param actions: (B, L) context actions.
        :param rewards: (B, L) context rewards.
        :param next_obs: (B, L, obs_dim) context next observations.
        :param mask: (B, L) bool, True for the slots that hold a transition (others are padding).
        """
        if query_obs.ndim != 2 or query_obs.shape[1] != self.obs_dim:
            raise ValueError(f"query_obs must have shape (B, {self.obs_dim}), got {tuple(query_obs.shape)}")
        batch, length = actions.shape
        if length > self.context_len:
            raise ValueError(f"context has {length} slots, more than context_len={self.context_len}")
        ctx = self.tokens(obs, actions, rewards, next_obs)
        # padded slots are zeroed as well as masked: garbage (even NaN) there cannot reach the query
        ctx = th.where(mask[..., None], ctx, th.zeros((), dtype=ctx.dtype, device=ctx.device))
        pad = th.cat([th.zeros(batch, 1, dtype=th.bool, device=mask.device), ~mask.bool()], 1)
        return self.logits_from_embeddings(self.embed_query(query_obs), self.embed(ctx), pad)

    def embed_query(self, query_obs: th.Tensor) -> th.Tensor:
        """Embedded query tokens ``embed([o_q, 0, 0, 0, 1])``, shape (B, 1, d_model)."""
        query = th.zeros(query_obs.shape[0], 1, self.token_dim, dtype=query_obs.dtype, device=query_obs.device)
        query[:, 0, : self.obs_dim] = query_obs
        query[:, 0, -1] = 1.0
        return self.embed(query)

    def logits_from_embeddings(self, query_emb: th.Tensor, ctx_emb: th.Tensor, pad: th.Tensor | None = None) -> th.Tensor:
        """The encoder and head on already embedded tokens (deployment caches context embeddings).

        :param query_emb: (B, 1, d_model) from :meth:`embed_query`.
        :param ctx_emb: (B, L, d_model) ``self.embed(self.tokens(...))`` of the context.
        :param pad: (B, 1 + L) bool, True for padded positions; None when every slot is real.
        """
        h = self.encoder(th.cat([query_emb, ctx_emb], 1), src_key_padding_mask=pad)
        return self.head(self.norm(h[:, 0]))

    # ---------------------------------------------------------------- deployment (cached) path
    def context_projections(self, ctx_emb: th.Tensor) -> th.Tensor:
        """The first encoder layer's query/key/value projections of tokens, (B, L, 3 d_model).

        They depend on each token alone (pre-norm: ``in_proj(norm1(token))``), so deployment computes
        them once per transition and keeps them beside the embeddings for :meth:`query_logits`.
        """
        layer = self.encoder.layers[0]
        attn = layer.self_attn
        return F.linear(_layer_norm(layer.norm1, ctx_emb), attn.in_proj_weight, attn.in_proj_bias)

    def query_logits(
        self, query_emb: th.Tensor, ctx_emb: th.Tensor, ctx_proj: th.Tensor, query_proj: th.Tensor | None = None
    ) -> th.Tensor:
        """:meth:`logits_from_embeddings` without padding, in fewer operations (online deployment).

        The same pre-norm encoder written out layer by layer, with two savings that leave the result
        unchanged up to float rounding (``tests/test_dpt.py`` checks 1e-5): the first layer takes the
        context's projections from :meth:`context_projections` instead of recomputing them, and the
        last layer computes attention and the feed-forward block for the query token only, the one
        position the head reads.  About 1.6x faster than the fused encoder at 128 context tokens.

        :param query_emb: (B, 1, d_model) from :meth:`embed_query`.
        :param ctx_emb: (B, L, d_model) embedded context tokens (every slot real).
        :param ctx_proj: (B, L, 3 d_model) ``context_projections(ctx_emb)``.
        :param query_proj: (B, 1, 3 d_model) ``context_projections(query_emb)`` if already known (deployment
            tabulates it per state); computed when None.
        """
        x = th.cat([query_emb, ctx_emb], 1)
        layers = self.encoder.layers
        for index, layer in enumerate(layers):
            attn = layer.self_attn
            d = x.shape[-1]
            if index == 0:
                if query_proj is None:
                    query_proj = self.context_projections(query_emb)
                qkv = th.cat([query_proj, ctx_proj], 1)
            else:
                qkv = F.linear(_layer_norm(layer.norm1, x), attn.in_proj_weight, attn.in_proj_bias)
            q = qkv[..., :d]
            if index == len(layers) - 1:  # only the query token's output is read
                x, q = x[:, :1], q[:, :1]
            mixed = _attention(q, qkv[..., d : 2 * d], qkv[..., 2 * d :], attn.num_heads)
            x = x + F.linear(mixed, attn.out_proj.weight, attn.out_proj.bias)
            x = x + layer.linear2(layer.activation(layer.linear1(_layer_norm(layer.norm2, x))))
        return self.head(self.norm(x[:, 0]))

    # ---------------------------------------------------------------- training
    def train_step(self, batch: dict[str, th.Tensor], max_grad_norm: float = 1.0) -> tuple[float, float]:
        """One AdamW step of cross-entropy towards the label distributions.

        :param batch: tensors ``query_obs``, ``obs``, ``actions``, ``rewards``, ``next_obs``, ``mask`` (as
            :meth:`forward`) and ``labels`` (B, n_actions), a distribution over the optimal actions.
        :param max_grad_norm: gradient clipping norm.
        :return: ``(loss, accuracy)``, accuracy = fraction of argmax predictions that are optimal.
        """
        self.train()
        logits = self(batch["query_obs"], batch["obs"], batch["actions"], batch["rewards"], batch["next_obs"], batch["mask"])
        loss = F.cross_entropy(logits, batch["labels"])
        self.optimizer.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(self.parameters(), max_grad_norm)
        self.optimizer.step()
        with th.no_grad():
            acc = (batch["labels"].gather(1, logits.argmax(1, keepdim=True)) > 0).float().mean()
        return float(loss.item()), float(acc.item())

    @th.no_grad()
    def action_probs(self, batch: dict[str, th.Tensor]) -> th.Tensor:
        """Softmax of :meth:`forward` on a batch dict (eval mode, no gradients)."""
        self.eval()
        logits = self(batch["query_obs"], batch["obs"], batch["actions"], batch["rewards"], batch["next_obs"], batch["mask"])
        return th.softmax(logits, -1)

    @th.no_grad()
    def empty_context_policy(self, obs_table: np.ndarray) -> np.ndarray:
        """(S, X) action probabilities with an empty context: what DPT plays in a task before it has seen
        any transition of it (:func:`dpt_adapt`'s first step), a policy table the tabular core evaluates exactly.

        :param obs_table: (S, obs_dim) observation emitted in each state.
        """
        obs = th.as_tensor(np.asarray(obs_table, dtype=np.float32), device=self.device)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"obs_table must have shape (S, {self.obs_dim}), got {tuple(obs.shape)}")
        n = obs.shape[0]
        batch = dict(
            query_obs=obs,
            obs=obs.new_zeros(n, 0, self.obs_dim),
            actions=th.zeros(n, 0, dtype=th.long, device=self.device),
            rewards=obs.new_zeros(n, 0),
            next_obs=obs.new_zeros(n, 0, self.obs_dim),
            mask=th.zeros(n, 0, dtype=th.bool, device=self.device),
        )
        probs = self.action_probs(batch).double().cpu().numpy()
        return probs / probs.sum(-1, keepdims=True)

    # ---------------------------------------------------------------- persistence
    def save(self, path: str | pathlib.Path) -> None:
        """Save to an SB3-format zip (``data`` = constructor arguments, ``params`` = weights and optimiser).

        :param path: file path (``.zip`` is appended by SB3 if missing).
        """
        data = {**self.config, "class": "cfb_sb3.dpt.DPT"}
        save_to_zip_file(path, data=data, params={"policy": self.state_dict(), "optimizer": self.optimizer.state_dict()})

    @classmethod
    def load(cls, path: str | pathlib.Path, device: str | th.device = "cpu") -> DPT:
        """Rebuild a :class:`DPT` saved with :meth:`save`.

        :param path: the zip file.
        :param device: where to put the module.
        """
        data, params, _ = load_from_zip_file(path, device=device)
        if data is None or data.get("class") != "cfb_sb3.dpt.DPT":
            raise ValueError(f"{path} is not a saved DPT (data class {None if data is None else data.get('class')!r})")
        kwargs = {k: v for k, v in data.items() if k != "class"}
        model = cls(**kwargs, device=device)
        weights: dict[str, Any] = dict(params)
        model.load_state_dict(weights["policy"])
        if "optimizer" in weights:
            model.optimizer.load_state_dict(weights["optimizer"])
        return model


# ---------------------------------------------------------------------- labels
#: transition entries (S * X * S) up to which :func:`optimal_action_sets` backs up with the dense
#: product; above it with a CSR matrix (measured crossover: Pick-Up-Key's 38,720 dense is faster,
#: Go-To-Door's 131,220 sparse is, 24 vs 18 ms per draw).
DENSE_PLANNING_LIMIT = 65_536


def optimal_action_sets(
    transition: np.ndarray, reward: np.ndarray, horizon: int, gamma: float, *, tol: float = 1e-9
) -> np.ndarray:
    """Label distributions: uniform over the optimal first-step actions of each state, shape (S, X).

    Backward induction over ``horizon`` steps as :func:`cfb_sb3.core.cmdp.plan_optimal_policy` (which
    returns the first of them), stopped early once the value function has converged (sup-norm change
    below ``tol``; further steps could only move the Q-values by less than that).  Actions whose
    Q-value is within ``10 * tol`` of the best are all optimal.  Above :data:`DENSE_PLANNING_LIMIT`
    entries the backups multiply by the transition model as a sparse (CSR) matrix: a gridworld move
    has a handful of successors, so a sweep costs O(nonzeros) instead of O(S² X).  Causal-DPT plans
    every posterior draw; on Go-To-Goal (264 states, 1.1% nonzeros) a draw's planning drops from
    113 to 26–30 ms, while on Pick-Up-Key (88 states) the dense product is the faster one (11 vs 14 ms).
    Both paths give the same labels.

    :param transition: (S, X, S) transition model.
    :param reward: (S, X) expected rewards.
    :param horizon: planning horizon (the episode limit).
    :param gamma: discount factor.
    :param tol: convergence and tie tolerance.
    """
    T = np.asarray(transition, dtype=np.float64)
    R = np.asarray(reward, dtype=np.float64)
    n_s, n_x = R.shape
    T2: Any = T.reshape(n_s * n_x, n_s)
    if T2.size > DENSE_PLANNING_LIMIT:
        T2 = sp.csr_matrix(T2)
    value = np.zeros(n_s)
    q = R.copy()
    for _ in range(int(horizon)):
        q = R + gamma * (T2 @ value).reshape(n_s, n_x)
        new = q.max(1)
        done = np.max(np.abs(new - value), initial=0.0) < tol
        value = new
        if done:
            break
    best = q >= q.max(1, keepdims=True) - 10 * tol
    return best / best.sum(1, keepdims=True)


# ---------------------------------------------------------------------- pretraining data
class ContextSampler:
    """Batches of (context, query, label) drawn from model sources (see the module docstring).

    :param sources: one per task: an object with ``sample(rng) -> TabularModel`` (posterior sampler,
        naive model) or a plain :class:`~cfb_sb3.core.cmdp.TabularModel`.
    :param obs_tables: one (S_task, obs_dim) observation table per source.
    :param context_len: transitions per context.
    :param max_steps: episode limit of the rollouts (and planning horizon).
    :param gamma: discount factor of the labels.
    :param behaviour: ``"random"`` or ``"mixed"``.
    :param task_weights: task probabilities (default uniform).
    :param planning_horizon: backward-induction horizon (default ``max_steps``).
    :param cache_size: labels kept for models that are returned again (a naive model is one object).
    """

    def __init__(
        self,
        sources: Sequence[Any],
        obs_tables: Sequence[np.ndarray],
        *,
        context_len: int,
        max_steps: int = 512,
        gamma: float = 0.99,
        behaviour: str = "random",
        task_weights: Sequence[float] | None = None,
        planning_horizon: int | None = None,
        cache_size: int = 64,
    ) -> None:
        self.sources: list[Any] = list(sources) if isinstance(sources, list | tuple) else [sources]
        self.obs_tables = [np.asarray(t, dtype=np.float32) for t in obs_tables]
        if len(self.obs_tables) != len(self.sources):
            raise ValueError(f"got {len(self.sources)} sources but {len(self.obs_tables)} observation tables")
        if behaviour not in _BEHAVIOURS:
            raise ValueError(f"unknown behaviour {behaviour!r}; expected one of {list(_BEHAVIOURS)}")
        dims = {t.shape[1] for t in self.obs_tables}
        if len(dims) != 1:
            raise ValueError(f"all observation tables must have the same obs_dim, got {sorted(dims)}")
        self.obs_dim = dims.pop()
        self.context_len = _positive("context_len", context_len)
        self.max_steps = _positive("max_steps", max_steps)
        self.planning_horizon = self.max_steps if planning_horizon is None else _positive("planning_horizon", planning_horizon)
        self.gamma = float(gamma)
        self.behaviour = behaviour
        n = len(self.sources)
        if task_weights is None:
            self.task_p = np.full(n, 1.0 / n)
        else:
            w = np.asarray(task_weights, dtype=np.float64)
            if w.shape != (n,) or np.any(w < 0) or w.sum() <= 0:
                raise ValueError(f"task_weights must be {n} non-negative numbers with positive sum, got {task_weights!r}")
            self.task_p = w / w.sum()
        self.s_max = max(t.shape[0] for t in self.obs_tables)
        self._obs = np.zeros((n * self.s_max, self.obs_dim), dtype=np.float32)
        for i, t in enumerate(self.obs_tables):
            self._obs[i * self.s_max : i * self.s_max + t.shape[0]] = t
        self.n_actions: int | None = None
        self.cache_size = int(cache_size)
        self._cache: dict[int, tuple[TabularModel, tuple[np.ndarray, ...]]] = {}

    def _draw(self, task: int, rng: np.random.Generator) -> TabularModel:
        src = self.sources[task]
        model = src if isinstance(src, TabularModel) and not hasattr(src, "sample") else src.sample(rng)
        if not isinstance(model, TabularModel):
            raise ValueError(f"source {task} returned {type(model).__name__}, expected a TabularModel")
        if model.n_states != self.obs_tables[task].shape[0]:
            raise ValueError(
                f"source {task} has {model.n_states} states but its obs table {self.obs_tables[task].shape[0]} rows"
            )
        if self.n_actions is None:
            self.n_actions = model.n_actions
        elif model.n_actions != self.n_actions:
            raise ValueError(f"source {task} has {model.n_actions} actions, expected {self.n_actions}")
        return model

    def _compiled(self, model: TabularModel) -> tuple[np.ndarray, ...]:
        """(labels, succ, cdf, rew, initial CDF, terminal) of a drawn model, planned once per draw."""
        key = id(model)
        hit = self._cache.get(key)
        if hit is not None and hit[0] is model:
            return hit[1]
        labels = optimal_action_sets(model.transition, model.reward, self.planning_horizon, self.gamma)
        succ, cdf, rew = sparse_rows(model.transition, model.reward, model.terminal, model.transition_reward)
        init = np.cumsum(model.initial) / model.initial.sum()
        init[-1] = 1.0
        out = (labels, succ, cdf, rew, init, model.terminal.copy())
        if len(self._cache) >= self.cache_size:
            self._cache.pop(next(iter(self._cache)))
        self._cache[key] = (model, out)
        return out

    def sample(
        self,
        batch_size: int,
        rng: np.random.Generator,
        *,
        models_per_batch: int = 8,
        n_context: int | None = None,
        device: str | th.device = "cpu",
    ) -> dict[str, th.Tensor]:
        """One batch (tensors as :meth:`DPT.train_step` takes them, plus ``task`` and ``n_context``).

        :param batch_size: contexts in the batch.
        :param rng: numpy generator (all randomness).
        :param models_per_batch: distinct (task, model) draws; context ``b`` uses draw ``b % models_per_batch``.
        :param n_context: keep exactly this many transitions per context (default ``U{0..context_len}``).
        :param device: torch device of the tensors.
        """
        batch_size = _positive("batch_size", batch_size)
        m = min(_positive("models_per_batch", models_per_batch), batch_size)
        L, S = self.context_len, self.s_max
        tasks = rng.choice(len(self.sources), size=m, p=self.task_p)
        draws = [self._compiled(self._draw(int(t), rng)) for t in tasks]
        X = int(self.n_actions)  # type: ignore[arg-type]
        k = max(d[1].shape[1] for d in draws)
        succ = np.zeros((m * S * X, k), dtype=np.int64)
        cdf = np.ones((m * S * X, k))
        rew = np.zeros((m * S * X, k))
        labels = np.full((m * S, X), 1.0 / X)
        init = np.ones((m, S))
        terminal = np.ones(m * S, dtype=bool)
        for j, (lab, sc, cd, rw, ini, term) in enumerate(draws):
            n_s = lab.shape[0]
            rows = slice(j * S * X, j * S * X + n_s * X)
            succ[rows, : sc.shape[1]], cdf[rows, : cd.shape[1]], rew[rows, : rw.shape[1]] = sc, cd, rw
            labels[j * S : j * S + n_s] = lab
            init[j, :n_s] = ini
            terminal[j * S : j * S + n_s] = term
        slot = np.arange(batch_size) % m
        obs_off = tasks[slot] * S
        state = (init[slot] > rng.random(batch_size)[:, None]).argmax(1)
        steps = np.zeros(batch_size, dtype=np.int64)
        eps = rng.random(batch_size) if self.behaviour == "mixed" else np.ones(batch_size)
        s_hist = np.zeros((batch_size, L + 1), dtype=np.int64)
        a_hist = np.zeros((batch_size, L), dtype=np.int64)
        r_hist = np.zeros((batch_size, L))
        n_hist = np.zeros((batch_size, L), dtype=np.int64)
        for t in range(L + 1):
            s_hist[:, t] = state
            if t == L:
                break
            act = rng.integers(X, size=batch_size)
            if self.behaviour == "mixed":
                lab = labels[slot * S + state]
                greedy = (lab.cumsum(1) > rng.random(batch_size)[:, None]).argmax(1)
                act = np.where(rng.random(batch_size) < eps, act, greedy)
            row = (slot * S + state) * X + act
            j = (cdf[row] > rng.random(batch_size)[:, None]).argmax(1)
            nxt = succ[row, j]
            a_hist[:, t], r_hist[:, t], n_hist[:, t] = act, rew[row, j], nxt
            steps += 1
            done = terminal[slot * S + nxt] | (steps >= self.max_steps)
            state = nxt
            if done.any():
                ids = np.flatnonzero(done)
                state[ids] = (init[slot[ids]] > rng.random(ids.size)[:, None]).argmax(1)
                steps[ids] = 0
        if n_context is None:
            n_ctx = rng.integers(L + 1, size=batch_size)
        else:
            if not 0 <= int(n_context) <= L:
                raise ValueError(f"n_context must lie in [0, {L}], got {n_context!r}")
            n_ctx = np.full(batch_size, int(n_context))
        visited = (rng.random(batch_size) * n_ctx).astype(np.int64)
        pick = np.where((rng.random(batch_size) < 0.5) | (n_ctx == 0), n_ctx, visited)
        query = s_hist[np.arange(batch_size), pick]
        mask = np.arange(L)[None, :] < n_ctx[:, None]

        def tensor(a: np.ndarray, dtype: th.dtype = th.float32) -> th.Tensor:
            return th.as_tensor(a, dtype=dtype, device=device)

        return dict(
            query_obs=tensor(self._obs[obs_off + query]),
            obs=tensor(self._obs[obs_off[:, None] + s_hist[:, :L]]),
            actions=tensor(a_hist, th.long),
            rewards=tensor(r_hist),
            next_obs=tensor(self._obs[obs_off[:, None] + n_hist]),
            mask=tensor(mask, th.bool),
            labels=tensor(labels[slot * S + query]),
            task=tensor(tasks[slot], th.long),
            n_context=tensor(n_ctx, th.long),
        )


# ---------------------------------------------------------------------- meta-training
def pretrain_dpt(
    sources: Any,
    obs_tables: Sequence[np.ndarray],
    *,
    n_iterations: int = 2000,
    batch_size: int = 64,
    context_len: int = 128,
    max_steps: int = 512,
    gamma: float = 0.99,
    seed: int = 0,
    behaviour: str = "random",
    models_per_batch: int = 8,
    planning_horizon: int | None = None,
    task_weights: Sequence[float] | None = None,
    d_model: int = 64,
    n_layers: int = 2,
    n_heads: int = 2,
    learning_rate: float = 1e-3,
    weight_decay: float = 1e-4,
    model: DPT | None = None,
    torch_threads: int | None = 1,
    device: str = "cpu",
    verbose: int = 0,
    return_curve: bool = False,
) -> DPT | tuple[DPT, pd.DataFrame]:
    """Pretrain a :class:`DPT` on in-context datasets from models drawn from ``sources``.

    Causal-DPT passes the posterior samplers of :func:`cfb_sb3.posterior.sources.build_sources` (``variant="causal"``),
    DPT the naive models (``variant="naive"``).  Each iteration is one AdamW step on one
    :meth:`ContextSampler.sample` batch.  Deterministic given ``seed`` (and ``torch_threads``).

    :param sources: one source per task (``sample(rng) -> TabularModel``) or a plain TabularModel per task.
    :param obs_tables: one (S_task, obs_dim) observation table per source.
    :param n_iterations: gradient steps.
    :param batch_size: contexts per step.
    :param context_len: transitions per context (the deployment context length too).
    :param max_steps: episode limit of the context rollouts (Table 2: 512) and default planning horizon.
    :param gamma: discount of the optimal-action labels.
    :param seed: seed of the data stream and of the weight initialisation.
    :param behaviour: ``"random"`` or ``"mixed"`` context behaviour.
    :param models_per_batch: (task, model) draws per step, each planned once.
    :param planning_horizon: backward-induction horizon of the labels (default ``max_steps``).
    :param task_weights: task probabilities (default uniform).
    :param d_model: embedding width (ignored when ``model`` is given).
    :param n_layers: encoder layers (ignored when ``model`` is given).
    :param n_heads: attention heads (ignored when ``model`` is given).
    :param learning_rate: AdamW step size (ignored when ``model`` is given).
    :param weight_decay: AdamW weight decay (ignored when ``model`` is given).
    :param model: continue training this DPT instead of building a new one.
    :param torch_threads: torch CPU threads during training (restored afterwards); ``None`` leaves it.
    :param device: torch device of a new model.
    :param verbose: print loss/accuracy every 100 iterations when > 0.
    :param return_curve: also return the per-iteration ``iteration, loss, accuracy, wall_time`` frame.
    :return: the trained DPT (and the curve).
    """
    n_iterations = _positive("n_iterations", n_iterations)
    sampler = ContextSampler(
        sources,
        obs_tables,
        context_len=context_len,
        max_steps=max_steps,
        gamma=gamma,
        behaviour=behaviour,
        task_weights=task_weights,
        planning_horizon=planning_horizon,
    )
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7]))
    old_threads = th.get_num_threads()
    if torch_threads is not None:
        th.set_num_threads(_positive("torch_threads", torch_threads))
    try:
        first = sampler.sample(batch_size, rng, models_per_batch=models_per_batch, device=device)
        if model is None:
            model = DPT(
                sampler.obs_dim,
                int(sampler.n_actions),  # type: ignore[arg-type]
                context_len=context_len,
                d_model=d_model,
                n_layers=n_layers,
                n_heads=n_heads,
                learning_rate=learning_rate,
                weight_decay=weight_decay,
                seed=seed,
                device=device,
            )
        elif (model.obs_dim, model.n_actions) != (sampler.obs_dim, sampler.n_actions) or model.context_len < context_len:
            raise ValueError(
                f"model has obs_dim={model.obs_dim}, n_actions={model.n_actions}, context_len={model.context_len}; "
                f"the sources need obs_dim={sampler.obs_dim}, n_actions={sampler.n_actions}, context_len>={context_len}"
            )
        t0 = time.perf_counter()
        start = len(model.history)
        batch = first
        for it in range(n_iterations):
            if it:
                batch = sampler.sample(batch_size, rng, models_per_batch=models_per_batch, device=model.device)
            loss, acc = model.train_step(batch)
            row = dict(iteration=start + it + 1, loss=loss, accuracy=acc, wall_time=time.perf_counter() - t0)
            model.history.append(row)
            if verbose > 0 and (it + 1) % 100 == 0:
                print(f"dpt it {row['iteration']}: loss {loss:.4f} acc {acc:.3f} ({row['wall_time']:.1f}s)")
    finally:
        th.set_num_threads(old_threads)
    curve = pd.DataFrame(model.history[start:], columns=["iteration", "loss", "accuracy", "wall_time"])
    return (model, curve) if return_curve else model


def dpt_accuracy(
    model: DPT,
    sources: Any,
    obs_tables: Sequence[np.ndarray],
    *,
    n_context: int,
    n_batches: int = 4,
    batch_size: int = 256,
    max_steps: int = 512,
    gamma: float = 0.99,
    behaviour: str = "random",
    seed: int = 0,
) -> dict[str, float]:
    """Held-out label accuracy of ``model`` with contexts of exactly ``n_context`` transitions.

    :param model: the DPT.
    :param sources: as :func:`pretrain_dpt`.
    :param obs_tables: as :func:`pretrain_dpt`.
    :param n_context: transitions kept per context (0 = empty context).
    :param n_batches: batches drawn.
    :param batch_size: contexts per batch (one model draw per 8 contexts).
    :param max_steps: rollout episode limit and planning horizon.
    :param gamma: label discount.
    :param behaviour: context behaviour.
    :param seed: seed of the evaluation stream.
    :return: ``accuracy`` (argmax is optimal), ``prob_optimal`` (mean probability on optimal actions),
        ``max_prob`` (mean largest action probability) and ``chance`` (the accuracy of a uniform guess at the
        same queries: the mean share of optimal actions, above ``1 / n_actions`` where actions tie).
    """
    sampler = ContextSampler(
        sources, obs_tables, context_len=model.context_len, max_steps=max_steps, gamma=gamma, behaviour=behaviour
    )
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 11]))
    acc, p_opt, p_max, chance = [], [], [], []
    for _ in range(_positive("n_batches", n_batches)):
        batch = sampler.sample(
            batch_size, rng, models_per_batch=max(1, batch_size // 8), n_context=n_context, device=model.device
        )
        probs = model.action_probs(batch)
        opt = batch["labels"] > 0
        acc.append(opt.gather(1, probs.argmax(1, keepdim=True)).float().mean().item())
        p_opt.append((probs * opt).sum(1).mean().item())
        p_max.append(probs.max(1).values.mean().item())
        chance.append(opt.float().mean().item())
    return dict(
        accuracy=float(np.mean(acc)),
        prob_optimal=float(np.mean(p_opt)),
        max_prob=float(np.mean(p_max)),
        chance=float(np.mean(chance)),
    )


# ---------------------------------------------------------------------- online deployment
def dpt_adapt(
    model: DPT | str | pathlib.Path,
    env_id: str,
    task: int,
    *,
    domain: str = "target",
    n_iterations: int = 4000,
    n_steps: int = 512,
    seed: int = 0,
    method: str = "dpt",
    confounding: str = "strong",
    n_envs: int = 1,
    greedy: bool = False,
    env_kwargs: dict[str, Any] | None = None,
    torch_threads: int | None = 1,
) -> pd.DataFrame:
    """Deploy a pretrained DPT online in one task's true dynamics and return its learning curve.

    The task is compiled as ``gym.make(env_id, task=task, domain=domain, confounding=...).unwrapped
    .to_cmdp(with_demonstrator=False)`` (cached by :func:`cfb_sb3.windy.tasks.compile_task`) and stepped in
    :class:`~cfb_sb3.tabular_envs.tabular_vec_env.TabularVecEnv` (the structural model, wind hidden).  Every action is sampled
    from DPT's prediction at the current observation given the agent's own most recent ``context_len``
    transitions in this task (kept across episodes); DPT's weights never change.

    :param model: a :class:`DPT` or the path of one saved with :meth:`DPT.save`.
    :param env_id: a registered Windy MiniGrid id.
    :param task: index into ``domain``'s task list.
    :param domain: ``"target"`` (the paper's evaluation) or ``"source"``.
    :param n_iterations: rows of the curve.
    :param n_steps: frames per row and copy (512 in the paper).
    :param seed: seed of the env and of the action sampling (bit-reproducible except ``wall_time``).
    :param method: label of the ``method`` column (``"dpt"``, ``"causal-dpt"``).
    :param confounding: the env's wind level, ``"strong"`` or ``"weak"``.
    :param n_envs: independent deployments stepped (and run through DPT) together, each with its own
        context; a row then covers ``n_steps * n_envs`` frames and the episodes of all of them.
    :param greedy: take the argmax action instead of sampling.
    :param env_kwargs: further env constructor arguments (e.g. ``max_steps``).
    :param torch_threads: torch CPU threads (restored afterwards); ``None`` leaves it.
    :return: DataFrame with :data:`cfb_sb3.common.adaptation.CURVE_COLUMNS` and their dtypes.
    """
    from cfb_sb3.common.adaptation import CURVE_COLUMNS
    from cfb_sb3.windy.tasks import compile_task
    from cfb_sb3.tabular_envs.tabular_vec_env import TabularVecEnv

    if domain not in ("source", "target"):
        raise ValueError(f"unknown domain {domain!r}; expected one of ['source', 'target']")
    if isinstance(task, bool) or not isinstance(task, int | np.integer):
        raise ValueError(f"task must be an int index into the {domain} task list, got {task!r}")
    n_iterations, n_steps = _positive("n_iterations", n_iterations), _positive("n_steps", n_steps)
    n_envs = _positive("n_envs", n_envs)
    if not isinstance(model, DPT):
        model = DPT.load(model)
    kwargs = {"confounding": confounding, **(env_kwargs or {})}
    cmdp = compile_task(env_id, int(task), domain=domain, **kwargs)
    obs_table = np.asarray(cmdp.obs_table, dtype=np.float32)
    if (obs_table.shape[1], cmdp.n_actions) != (model.obs_dim, model.n_actions):
        raise ValueError(
            f"{env_id} has obs_dim={obs_table.shape[1]} and {cmdp.n_actions} actions; the DPT expects "
            f"obs_dim={model.obs_dim} and {model.n_actions}"
        )
    env = TabularVecEnv(cmdp, n_envs, seed=int(seed), obs_table=obs_table, max_steps=int(cmdp.horizon))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 13]))
    L = model.context_len
    dev = model.device
    # ring buffers of embedded context tokens, one per copy.  DPT is permutation-invariant over its
    # context, so slot order is irrelevant; copies step in lockstep, so the filled slots are the same
    # prefix for all of them and no padding mask is needed
    d_model = int(model.config["d_model"])
    c_emb = th.zeros(n_envs, L, d_model, device=dev)
    c_proj = th.zeros(n_envs, L, 3 * d_model, device=dev)  # their first-layer projections
    labels = dict(method=str(method), env_id=str(env_id), task=int(task), seed=int(seed))
    rows: list[dict[str, Any]] = []
    old_threads = th.get_num_threads()
    if torch_threads is not None:
        th.set_num_threads(_positive("torch_threads", torch_threads))
    model.eval()
    t0 = time.perf_counter()
    try:
        with th.inference_mode():  # every state's query token, embedded and projected once
            obs_t = th.as_tensor(obs_table, device=dev)
            q_emb_table = model.embed_query(obs_t)
            q_proj_table = model.context_projections(q_emb_table)
        env.reset()
        n_seen = 0
        for it in range(n_iterations):
            returns, lengths, successes = [], [], []
            for _ in range(n_steps):
                s = th.as_tensor(env.states, device=dev)
                q = obs_t[s]
                with th.inference_mode():
                    filled = min(n_seen, L)
                    logits = model.query_logits(
                        q_emb_table[s], c_emb[:, :filled], c_proj[:, :filled], q_proj_table[s]
                    ).double()
                if greedy:
                    actions = logits.argmax(1).cpu().numpy()
                else:
                    cdf = th.softmax(logits, 1).cumsum(1).cpu().numpy()
                    u = rng.random(n_envs)[:, None] * cdf[:, -1:]
                    actions = np.minimum((cdf <= u).sum(1), model.n_actions - 1)
                new_obs, reward, done, infos = env.step(actions)
                assert isinstance(new_obs, np.ndarray)  # TabularVecEnv observations are arrays
                next_o = new_obs.copy()
                for i in np.flatnonzero(done).tolist():
                    next_o[i] = infos[i]["terminal_observation"]
                    returns.append(float(infos[i]["episode"]["r"]))
                    lengths.append(int(infos[i]["episode"]["l"]))
                    if "is_success" in infos[i]:
                        successes.append(bool(infos[i]["is_success"]))
                with th.inference_mode():
                    token = model.tokens(
                        q[:, None],
                        th.as_tensor(actions, device=dev)[:, None],
                        th.as_tensor(reward, dtype=th.float32, device=dev)[:, None],
                        th.as_tensor(next_o, dtype=th.float32, device=dev)[:, None],
                    )
                    emb = model.embed(token)
                    c_emb[:, n_seen % L] = emb[:, 0]
                    c_proj[:, n_seen % L] = model.context_projections(emb)[:, 0]
                n_seen += 1
            n = len(returns)
            rows.append(
                dict(
                    iteration=it + 1,
                    timesteps=(it + 1) * n_steps * n_envs,
                    ep_rew_mean=float(np.mean(returns)) if n else np.nan,
                    ep_len_mean=float(np.mean(lengths)) if n else np.nan,
                    success_rate=float(np.mean(successes)) if successes else np.nan,
                    n_episodes=n,
                    wall_time=time.perf_counter() - t0,
                    **labels,
                )
            )
    finally:
        th.set_num_threads(old_threads)
    frame = pd.DataFrame(rows, columns=list(CURVE_COLUMNS))
    dtypes = dict(iteration="int64", timesteps="int64", n_episodes="int64", task="int64", seed="int64")
    dtypes.update({c: "float64" for c in ("ep_rew_mean", "ep_len_mean", "success_rate", "wall_time")})
    return frame.astype(dtypes)
