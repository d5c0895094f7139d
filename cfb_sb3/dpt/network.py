"""The Decision-Pretrained Transformer network (Lee et al., 2023) for the tabular worlds, and its saving.

Architecture
------------
One token per context transition, ``[o, onehot(x), r, o', 0]``, and one query token ``[o_q, 0, 0, 0, 1]``,
embedded linearly and passed through a pre-norm :class:`torch.nn.TransformerEncoder` (no positional
encodings: the context is a *set*, so a ring buffer needs no reordering); the action logits are read
off the query token.  Padded context slots are excluded with ``src_key_padding_mask``, so the output
does not depend on what they hold.

Saving
------
:meth:`DPT.save` writes SB3's zip format (:func:`~stable_baselines3.common.save_util.save_to_zip_file`):
``data`` holds the constructor arguments (JSON), ``params`` the module's ``state_dict`` under
``"policy"`` and the Adam state under ``"optimizer"``; :meth:`DPT.load` rebuilds the module from them.
"""

from __future__ import annotations

import pathlib
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.save_util import load_from_zip_file, save_to_zip_file
from torch import nn
from torch.nn import functional as F


__all__ = ["DPT", "positive_int"]


def positive_int(name: str, value: object) -> int:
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
        self.obs_dim = positive_int("obs_dim", obs_dim)
        self.n_actions = positive_int("n_actions", n_actions)
        self.context_len = positive_int("context_len", context_len)
        d_model, n_layers, n_heads = (
            positive_int("d_model", d_model),
            positive_int("n_layers", n_layers),
            positive_int("n_heads", n_heads),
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
