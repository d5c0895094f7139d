"""K SB3 ``MlpPolicy`` actor-critics with their weights in one tensor, evaluated as batched matmuls.

SB3's ``ActorCriticPolicy`` with ``net_arch=dict(pi=H, vf=H)`` and ``Tanh`` (Table 2: ``H = [32, 32, 32]``) is
two MLPs over the flattened observation (``FlattenExtractor``, shared): ``mlp_extractor.policy_net`` followed
by ``action_net`` (the logits of a ``Categorical``) and ``mlp_extractor.value_net`` followed by ``value_net``
(see ``stable_baselines3/common/policies.py``, ``ActorCriticPolicy._build``).  Because the two MLPs have the
same hidden shapes, the K learners' actor and critic are stacked as ``2K`` networks: row ``k < K`` of
:attr:`StackedActorCritic.params` is learner ``k``'s actor (hidden layers, then ``action_net``), row ``K + k``
its critic (hidden layers, then ``value_net`` padded with zero rows to the action head's shape; the padding
gets zero gradients, so Adam leaves it at exactly zero).  A forward pass is then one ``th.baddbmm`` and one
``th.tanh`` per layer for all ``2K`` networks.

Initial weights come from SB3 itself (:func:`sb3_initial_state`: SB3's orthogonal initialisation, gains
``sqrt(2)`` for the hidden layers, 0.01 for ``action_net``, 1 for ``value_net``, zero biases, drawn exactly as
``PPO(..., seed=seed)`` draws them), or from meta-initialisations' SB3 state dicts
(:meth:`StackedActorCritic.load_state_dict`); :meth:`StackedActorCritic.state_dict` gives learner ``k``'s back
under SB3's parameter names.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy

__all__ = ["Segment", "StackedActorCritic", "categorical", "sb3_initial_state", "sb3_state_keys", "tanh"]


@dataclass(frozen=True)
class Segment:
    """One SB3 parameter's place in a row of the flat parameter tensor.

    :param offset: first column.
    :param shape: the parameter's shape in the stacked row (the critic head is padded to the actor head's).
    """

    offset: int
    shape: tuple[int, ...]

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))


def sb3_state_keys(n_hidden: int) -> tuple[list[str], list[str]]:
    """SB3's parameter names of an ``MlpPolicy`` with ``n_hidden`` Tanh layers per net: ``(actor, critic)``.

    In ``nn.Sequential(Linear, Tanh, Linear, Tanh, ...)`` the ``Linear`` layers are children ``0, 2, 4, ...``.
    """
    actor, critic = [], []
    for i in range(n_hidden):
        for p in ("weight", "bias"):
            actor.append(f"mlp_extractor.policy_net.{2 * i}.{p}")
            critic.append(f"mlp_extractor.value_net.{2 * i}.{p}")
    return [*actor, "action_net.weight", "action_net.bias"], [*critic, "value_net.weight", "value_net.bias"]


def sb3_initial_state(
    obs_dim: int, n_actions: int, hidden: Sequence[int], seed: int, *, obs_low: float = -np.inf, obs_high: float = np.inf
) -> dict[str, th.Tensor]:
    """The initial ``state_dict`` of SB3's ``MlpPolicy`` as ``PPO("MlpPolicy", env, seed=seed)`` builds it.

    ``PPO._setup_model`` calls ``set_random_seed(seed)`` (``th.manual_seed``) and constructs the policy with no
    torch draw in between; this replays that under ``th.random.fork_rng`` (the caller's torch stream is left
    untouched), so a random initialisation here equals :func:`cfb_sb3.adapt`'s for the same seed.

    :param obs_dim: observation size.
    :param n_actions: number of discrete actions.
    :param hidden: hidden layer sizes of both nets (Table 2: ``[32, 32, 32]``).
    :param seed: SB3's ``seed``.
    :param obs_low: lower bound of the observation ``Box`` (does not affect the weights).
    :param obs_high: upper bound of the observation ``Box``.
    """
    obs_space = gym.spaces.Box(low=obs_low, high=obs_high, shape=(int(obs_dim),), dtype=np.float32)
    net_arch = dict(pi=list(hidden), vf=list(hidden))
    with th.random.fork_rng(devices=[]):
        th.manual_seed(int(seed))
        policy = ActorCriticPolicy(obs_space, gym.spaces.Discrete(int(n_actions)), lambda _: 3e-4, net_arch=net_arch)
    return {k: v.detach().clone() for k, v in policy.state_dict().items()}


class _NumpyTanh(th.autograd.Function):
    """``tanh`` computed by numpy (CPU): torch's float32 ``tanh`` kernel is slower on small tensors (docs/costs.md).

    numpy's and torch's ``tanh`` differ by at most one unit in the last place; the backward pass is torch's
    ``tanh_backward``, ``grad * (1 - y * y)``.
    """

    @staticmethod
    def forward(ctx: Any, x: th.Tensor) -> th.Tensor:
        y = th.from_numpy(np.tanh(x.detach().numpy()))
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx: Any, grad: th.Tensor) -> th.Tensor:
        (y,) = ctx.saved_tensors
        return grad * (1 - y * y)


def tanh(x: th.Tensor) -> th.Tensor:
    """``th.tanh``, through numpy on CPU float32 tensors (:class:`_NumpyTanh`)."""
    if x.device.type == "cpu" and x.dtype == th.float32:
        return _NumpyTanh.apply(x)
    return th.tanh(x)


def categorical(logits: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """``(normalised log-probabilities, entropy)`` of ``Categorical(logits=logits)``, as torch computes them.

    ``torch.distributions.Categorical``: ``logits - logsumexp(logits)``; entropy ``-sum(clamp(l, finfo.min) * softmax(l))``.
    """
    logp = logits - logits.logsumexp(dim=-1, keepdim=True)
    probs = th.softmax(logp, dim=-1)
    entropy = -(th.clamp(logp, min=th.finfo(logp.dtype).min) * probs).sum(-1)
    return logp, entropy


class StackedActorCritic:
    """K independent SB3 ``MlpPolicy`` actor-critics (discrete actions) in one ``(2K, P)`` tensor.

    :param n_learners: K.
    :param obs_dim: observation size.
    :param n_actions: number of discrete actions.
    :param hidden: hidden layer sizes, the same for actor and critic (Table 2: ``[32, 32, 32]``).
    :param device: torch device of the parameters.
    """

    def __init__(
        self, n_learners: int, obs_dim: int, n_actions: int, hidden: Sequence[int] = (32, 32, 32), *, device: str = "cpu"
    ) -> None:
        for name, value in (("n_learners", n_learners), ("obs_dim", obs_dim), ("n_actions", n_actions)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        hidden = [int(h) for h in hidden]
        if not hidden or min(hidden) < 1:
            raise ValueError(f"hidden must be a non-empty list of positive layer sizes, got {hidden!r}")
        self.n_learners, self.obs_dim, self.n_actions, self.hidden = int(n_learners), int(obs_dim), int(n_actions), hidden
        self.device = th.device(device)
        segments: list[Segment] = []
        offset, fan_in = 0, self.obs_dim
        for width in [*hidden, self.n_actions]:  # weight (out, in), then bias (out,), per layer
            for seg_shape in ((width, fan_in), (width,)):
                segments.append(Segment(offset, seg_shape))
                offset += segments[-1].size
            fan_in = width
        self.segments = segments
        self.n_params = offset
        n = 2 * self.n_learners
        #: (2K, P): rows 0..K-1 the actors, rows K..2K-1 the critics (updated in place by the optimiser)
        self.params = th.zeros(n, self.n_params, device=self.device)
        #: the autograd leaves, one per layer weight ``(2K, out, in)`` and bias ``(2K, 1, out)``: views of
        #: :attr:`params` (the same memory), so the backward pass never materialises slices of the flat tensor
        self.leaves: list[th.Tensor] = []
        for seg in segments:
            shape: tuple[int, ...] = (n, *seg.shape) if len(seg.shape) == 2 else (n, 1, seg.shape[0])
            self.leaves.append(self.params[:, seg.offset : seg.offset + seg.size].view(shape).requires_grad_(True))

    # ------------------------------------------------------------------ SB3 state dicts
    def _keys(self) -> tuple[list[str], list[str]]:
        return sb3_state_keys(len(self.hidden))

    def load_state_dict(self, k: int, state: Mapping[str, th.Tensor]) -> None:
        """Set learner ``k``'s weights from an SB3 ``MlpPolicy`` ``state_dict``.

        :param k: learner index.
        :param state: SB3 parameter names to tensors (:func:`cfb_sb3.common.adaptation.load_init`'s first element).
        """
        self._check_index(k)
        actor, critic = self._keys()
        missing = sorted(set(actor + critic) - set(state))
        unexpected = sorted(set(state) - set(actor + critic))
        if missing or unexpected:
            raise ValueError(
                f"state_dict does not match an MlpPolicy with hidden layers {self.hidden}: "
                f"missing {missing[:4]}, unexpected {unexpected[:4]}"
            )
        with th.no_grad():
            for row, keys in ((k, actor), (self.n_learners + k, critic)):
                for key, seg in zip(keys, self.segments, strict=True):
                    value = state[key].detach().to(self.device, th.float32)
                    expected = seg.shape if key.startswith("mlp_") or row == k else (1, *seg.shape[1:])
                    if tuple(value.shape) != tuple(expected):
                        raise ValueError(f"parameter {key!r} has shape {tuple(value.shape)}, expected {tuple(expected)}")
                    block = self.params[row, seg.offset : seg.offset + seg.size].view(seg.shape)
                    block.zero_()
                    block[: value.shape[0]] = value

    def state_dict(self, k: int, source: th.Tensor | None = None) -> dict[str, th.Tensor]:
        """Learner ``k``'s weights under SB3's ``MlpPolicy`` parameter names (CPU copies).

        :param k: learner index.
        :param source: a ``(2K, P)`` tensor laid out as :attr:`params` to read instead (e.g. Adam's moments).
        """
        self._check_index(k)
        src = self.params if source is None else source
        actor, critic = self._keys()
        out: dict[str, th.Tensor] = {}
        with th.no_grad():
            for row, keys in ((k, actor), (self.n_learners + k, critic)):
                for key, seg in zip(keys, self.segments, strict=True):
                    value = src[row, seg.offset : seg.offset + seg.size].view(seg.shape)
                    if key.startswith("value_net."):  # the critic head: one output among the padding rows
                        value = value[:1]
                    out[key] = value.detach().to("cpu").clone()
        return out

    def _check_index(self, k: int) -> None:
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 0 <= k < self.n_learners:
            raise ValueError(f"learner index must be an int in [0, {self.n_learners}), got {k!r}")

    # ------------------------------------------------------------------ forward
    def forward(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Logits ``(K, B, X)`` and values ``(K, B)`` of every learner on its own batch of observations.

        :param obs: ``(K, B, obs_dim)`` float observations (learner ``k``'s batch in ``obs[k]``).
        """
        return self.forward_doubled(th.cat([obs, obs], 0))

    def forward_doubled(self, obs2: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """:meth:`forward` on observations already doubled for the ``2K`` nets: ``obs2 = cat([obs, obs])``.

        Each layer is ``tanh(b + x W^T)`` (SB3's ``nn.Linear`` + ``nn.Tanh``) as one ``baddbmm`` over the
        ``2K`` stacked nets; the heads have no activation.

        :param obs2: ``(2K, B, obs_dim)``; rows ``k`` and ``K + k`` hold learner ``k``'s batch.
        """
        x = obs2
        n_layers = len(self.hidden) + 1
        for i in range(n_layers):
            weight, bias = self.leaves[2 * i], self.leaves[2 * i + 1]
            x = th.baddbmm(bias, x, weight.transpose(1, 2))
            if i < n_layers - 1:
                x = tanh(x)
        return x[: self.n_learners], x[self.n_learners :, :, 0]

    def flat_grad(self, grads: Sequence[th.Tensor]) -> th.Tensor:
        """The ``(2K, P)`` gradient of :attr:`params` from the gradients of :attr:`leaves` (in their order)."""
        return th.cat([g.reshape(g.shape[0], -1) for g in grads], 1)

    def tables(self, obs_tables: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Every learner's policy on its own world as tables: log-probabilities ``(K, S, X)`` and values ``(K, S)``.

        A frozen feed-forward policy on a tabular world is a table, so a rollout needs only this one forward
        pass per iteration.

        :param obs_tables: ``(K, S, obs_dim)`` observation of each state of learner ``k``'s world.
        """
        with th.no_grad():
            logits, values = self.forward(obs_tables)
            logp, _ = categorical(logits)
        return logp, values
