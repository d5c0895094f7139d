"""K sb3-contrib ``MlpLstmPolicy`` actor-critics, as RL² configures them, with their weights in one tensor.

sb3-contrib's ``RecurrentActorCriticPolicy`` with Table 3's ``policy_kwargs`` (``lstm_hidden_size=64``,
``n_lstm_layers=1``, ``shared_lstm=False``, ``enable_critic_lstm=True``, ``net_arch=dict(pi=[32, 32],
vf=[32, 32])``, Tanh; see ``sb3_contrib/common/recurrent/policies.py``) is: the flattened observation, then a
separate LSTM for the actor (``lstm_actor``) and for the critic (``lstm_critic``), then SB3's two MLPs
(``mlp_extractor.policy_net`` / ``value_net``) and the heads (``action_net``, a ``Categorical``'s logits;
``value_net``).  As in :mod:`cfb_sb3.batched.policy`, the K learners' actor and critic are stacked as ``2K``
networks of one shape: row ``k < K`` of :attr:`StackedRecurrentActorCritic.params` is learner ``k``'s actor
(LSTM, hidden layers, ``action_net``), row ``K + k`` its critic (LSTM, hidden layers, ``value_net`` padded with
zero rows to the action head's shape).

The LSTM is PyTorch's (``aten/src/ATen/native/RNN.cpp``, ``LSTMCell``); the recurrence over a training
minibatch is one autograd node with its backward pass through time written out (:mod:`cfb_sb3.batched.lstm`,
numpy on CPU), and a rollout step is computed in numpy on CPU (:meth:`StackedRecurrentActorCritic.step`).
``W_ih`` is stored transposed in a row, so that its gradient (the largest block) arrives contiguous.

Episode starts reset the state as sb3-contrib's ``_process_sequence`` does (``(1 - episode_start) * state``
before the step), and a training minibatch is sb3-contrib's sequence minibatch in another layout: sb3-contrib
cuts the minibatch's consecutive frames into sequences at episode starts and environment changes and runs each
from the LSTM state stored in the rollout; here the minibatch is one chain in which the state is *replaced* by
the stored one (times ``1 - episode_start``) at every sequence start, which computes the same values, and no
gradient flows into a stored state in either (padding steps of sb3-contrib come after a sequence's end and are
masked out of the losses, so they change nothing).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from cfb_sb3.batched.lstm import LSTMRecurrence, LSTMRecurrenceNumpy, sigmoid_into
from cfb_sb3.batched.policy import Segment, categorical, tanh

__all__ = [
    "StackedRecurrentActorCritic",
    "recurrent_initial_state",
    "recurrent_state_keys",
]

_LSTM_NAMES = ("weight_ih_l0", "weight_hh_l0", "bias_ih_l0", "bias_hh_l0")


def recurrent_state_keys(n_hidden: int) -> tuple[list[str], list[str]]:
    """sb3-contrib's parameter names of an ``MlpLstmPolicy`` (separate critic LSTM): ``(actor, critic)``."""
    actor = [f"lstm_actor.{n}" for n in _LSTM_NAMES]
    critic = [f"lstm_critic.{n}" for n in _LSTM_NAMES]
    for i in range(n_hidden):
        for p in ("weight", "bias"):
            actor.append(f"mlp_extractor.policy_net.{2 * i}.{p}")
            critic.append(f"mlp_extractor.value_net.{2 * i}.{p}")
    return [*actor, "action_net.weight", "action_net.bias"], [*critic, "value_net.weight", "value_net.bias"]


def recurrent_initial_state(
    observation_space: gym.spaces.Box, n_actions: int, policy_kwargs: Mapping[str, Any], seed: int
) -> dict[str, th.Tensor]:
    """The initial ``state_dict`` of sb3-contrib's ``MlpLstmPolicy`` as ``RecurrentPPO(..., seed=seed)`` builds it.

    ``RecurrentPPO._setup_model`` calls ``set_random_seed(seed)`` and constructs the policy with no torch draw in
    between (SB3's orthogonal initialisation of the MLPs and heads, then PyTorch's default initialisation of the
    LSTMs); this replays that under ``th.random.fork_rng``, leaving the caller's torch stream untouched.

    :param observation_space: the trial env's observation space.
    :param n_actions: number of discrete actions.
    :param policy_kwargs: the policy's ``policy_kwargs`` (Table 3's).
    :param seed: RecurrentPPO's ``seed``.
    """
    from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy

    with th.random.fork_rng(devices=[]):
        th.manual_seed(int(seed))
        policy = RecurrentActorCriticPolicy(
            observation_space, gym.spaces.Discrete(int(n_actions)), lambda _: 3e-4, **dict(policy_kwargs)
        )
    return {k: v.detach().clone() for k, v in policy.state_dict().items()}


class StackedRecurrentActorCritic:
    """K independent sb3-contrib ``MlpLstmPolicy`` actor-critics (separate critic LSTM) in one ``(2K, P)`` tensor.

    :param n_learners: K.
    :param obs_dim: observation size (the trial env's: task observation, previous action, reward and done).
    :param n_actions: number of discrete actions.
    :param hidden: hidden layer sizes of the actor and critic MLPs after the LSTM (Table 3: ``[32, 32]``).
    :param lstm_hidden_size: LSTM units (Table 3: 64).
    :param device: torch device of the parameters.
    """

    def __init__(
        self,
        n_learners: int,
        obs_dim: int,
        n_actions: int,
        hidden: Sequence[int] = (32, 32),
        lstm_hidden_size: int = 64,
        *,
        device: str = "cpu",
    ) -> None:
        for name, value in (
            ("n_learners", n_learners),
            ("obs_dim", obs_dim),
            ("n_actions", n_actions),
            ("lstm_hidden_size", lstm_hidden_size),
        ):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        hidden = [int(h) for h in hidden]
        if not hidden or min(hidden) < 1:
            raise ValueError(f"hidden must be a non-empty list of positive layer sizes, got {hidden!r}")
        self.n_learners, self.obs_dim, self.n_actions = int(n_learners), int(obs_dim), int(n_actions)
        self.hidden, self.lstm_hidden_size = hidden, int(lstm_hidden_size)
        self.device = th.device(device)
        #: run the training recurrence in torch ops even on CPU (the numpy one is the default there)
        self.torch_recurrence = False
        h4 = 4 * self.lstm_hidden_size
        # W_ih is stored transposed, (D, 4H): its gradient then arrives contiguous (it is the largest block)
        shapes: list[tuple[int, ...]] = [(self.obs_dim, h4), (h4, self.lstm_hidden_size), (h4,), (h4,)]
        fan_in = self.lstm_hidden_size
        for width in [*hidden, self.n_actions]:
            shapes += [(width, fan_in), (width,)]
            fan_in = width
        segments, offset = [], 0
        for shape in shapes:
            segments.append(Segment(offset, shape))
            offset += segments[-1].size
        self.segments: list[Segment] = segments
        self.n_params = offset
        n = 2 * self.n_learners
        #: (2K, P): rows 0..K-1 the actors, rows K..2K-1 the critics (updated in place by the optimiser)
        self.params = th.zeros(n, self.n_params, device=self.device)
        #: autograd leaves, views of :attr:`params`: ``W_ih^T (2K, D, 4H)``, ``W_hh (2K, 4H, H)``, ``b_ih``, ``b_hh``
        #: ``(2K, 1, 4H)``, then per MLP layer a weight ``(2K, out, in)`` and a bias ``(2K, 1, out)``
        self.leaves: list[th.Tensor] = []
        for seg in segments:
            view: tuple[int, ...] = (n, *seg.shape) if len(seg.shape) == 2 else (n, 1, seg.shape[0])
            self.leaves.append(self.params[:, seg.offset : seg.offset + seg.size].view(view).requires_grad_(True))

    # ------------------------------------------------------------------ sb3-contrib state dicts
    def _keys(self) -> tuple[list[str], list[str]]:
        return recurrent_state_keys(len(self.hidden))

    def load_state_dict(self, k: int, state: Mapping[str, th.Tensor]) -> None:
        """Set learner ``k``'s weights from an sb3-contrib ``MlpLstmPolicy`` ``state_dict``.

        :param k: learner index.
        :param state: parameter names to tensors (``RecurrentPPO.policy.state_dict()``).
        """
        self._check_index(k)
        actor, critic = self._keys()
        missing = sorted(set(actor + critic) - set(state))
        unexpected = sorted(set(state) - set(actor + critic))
        if missing or unexpected:
            raise ValueError(
                f"state_dict does not match an MlpLstmPolicy with a separate critic LSTM of {self.lstm_hidden_size} "
                f"units and hidden layers {self.hidden}: missing {missing[:4]}, unexpected {unexpected[:4]}"
            )
        with th.no_grad():
            for row, keys in ((k, actor), (self.n_learners + k, critic)):
                for key, seg in zip(keys, self.segments, strict=True):
                    value = state[key].detach().to(self.device, th.float32)
                    if key.endswith("weight_ih_l0"):
                        value = value.T
                    expected = (1, *seg.shape[1:]) if key.startswith("value_net.") else seg.shape
                    if tuple(value.shape) != tuple(expected):
                        raise ValueError(f"parameter {key!r} has shape {tuple(value.shape)}, expected {tuple(expected)}")
                    block = self.params[row, seg.offset : seg.offset + seg.size].view(seg.shape)
                    block.zero_()
                    block[: value.shape[0]] = value

    def state_dict(self, k: int, source: th.Tensor | None = None) -> dict[str, th.Tensor]:
        """Learner ``k``'s weights under sb3-contrib's parameter names (CPU copies).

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
                    if key.startswith("value_net."):
                        value = value[:1]
                    if key.endswith("weight_ih_l0"):
                        value = value.T.contiguous()
                    out[key] = value.detach().to("cpu").clone()
        return out

    def _check_index(self, k: int) -> None:
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 0 <= k < self.n_learners:
            raise ValueError(f"learner index must be an int in [0, {self.n_learners}), got {k!r}")

    # ------------------------------------------------------------------ forward
    def zero_states(self, n_envs: int) -> tuple[np.ndarray, np.ndarray]:
        """Zero hidden and cell states ``(2K, n_envs, H)`` (rows ``k``: actor LSTM, ``K + k``: critic LSTM)."""
        shape = (2 * self.n_learners, int(n_envs), self.lstm_hidden_size)
        return np.zeros(shape, dtype=np.float32), np.zeros(shape, dtype=np.float32)

    def heads(self, latent: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Logits ``(K, B, X)`` and values ``(K, B)`` from LSTM outputs ``(2K, B, H)`` (SB3's MLPs and heads)."""
        x = latent
        leaves = self.leaves[4:]
        n_layers = len(self.hidden) + 1
        for i in range(n_layers):
            x = th.baddbmm(leaves[2 * i + 1], x, leaves[2 * i].transpose(1, 2))
            if i < n_layers - 1:
                x = tanh(x)
        return x[: self.n_learners], x[self.n_learners :, :, 0]

    def _numpy_leaves(self) -> list[np.ndarray]:
        """numpy views of :attr:`leaves` (CPU; the same memory, so they follow the optimiser's in-place updates)."""
        views = getattr(self, "_np_views", None)
        if views is None:
            views = [leaf.detach().numpy() for leaf in self.leaves]
            self._np_views = views
        return views

    def step(
        self, obs: np.ndarray, states: tuple[np.ndarray, np.ndarray], episode_starts: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """One step of every learner's ``n`` copies (rollout collection; no gradient), in numpy arrays.

        sb3-contrib's ``forward`` with sequences of length 1: the states of the copies that start an episode are
        multiplied by 0, then one LSTM step of the actor and critic (gates ``(b_hh + h W_hh^T) + (b_ih + x
        W_ih^T)``), then the heads.  Computed in numpy on CPU (float32 rounding of torch's), else in torch.

        :param obs: ``(K, n, obs_dim)`` float32 observations.
        :param states: hidden and cell states ``(2K, n, H)`` before the step.
        :param episode_starts: ``(K, n)`` float32, 1 where the observation starts an episode.
        :return: normalised log-probabilities ``(K, n, X)``, values ``(K, n)``, the states after the step.
        """
        if self.device.type != "cpu":
            return self._step_torch(obs, states, episode_starts)
        leaves = self._numpy_leaves()
        w_ih, w_hh, b_ih, b_hh = leaves[:4]
        hid = self.lstm_hidden_size
        h, c = states
        if (episode_starts != 0).any():
            keep = (1.0 - np.concatenate([episode_starts, episode_starts]))[..., None].astype(np.float32)
            h, c = keep * h, keep * c
        x2 = np.concatenate([obs, obs])
        gates = np.matmul(h, w_hh.transpose(0, 2, 1))
        gates += b_hh
        gates += np.matmul(x2, w_ih) + b_ih
        a = sigmoid_into(gates, np.empty_like(gates))
        np.tanh(gates[..., 2 * hid : 3 * hid], out=a[..., 2 * hid : 3 * hid])
        c = a[..., hid : 2 * hid] * c + a[..., :hid] * a[..., 2 * hid : 3 * hid]
        h = a[..., 3 * hid :] * np.tanh(c)
        x = h
        mlp = leaves[4:]
        n_layers = len(self.hidden) + 1
        for i in range(n_layers):
            x = np.matmul(x, mlp[2 * i].transpose(0, 2, 1)) + mlp[2 * i + 1]
            if i < n_layers - 1:
                x = np.tanh(x)
        logits = x[: self.n_learners]
        top = logits.max(-1, keepdims=True)
        logp = logits - (np.log(np.exp(logits - top).sum(-1, keepdims=True)) + top)
        return logp, x[self.n_learners :, :, 0], (h, c)

    def _step_torch(
        self, obs: np.ndarray, states: tuple[np.ndarray, np.ndarray], episode_starts: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
        with th.no_grad():
            dev = self.device
            h, c = (th.as_tensor(a, device=dev) for a in states)
            es = th.as_tensor(episode_starts, device=dev)
            keep = (1.0 - th.cat([es, es], 0))[..., None]
            h, c = keep * h, keep * c
            w_ih, w_hh, b_ih, b_hh = self.leaves[:4]
            x2 = th.as_tensor(np.concatenate([obs, obs]), device=dev)
            hidden = self.lstm_hidden_size
            gates = th.baddbmm(b_hh, h, w_hh.transpose(1, 2)).add_(th.baddbmm(b_ih, x2, w_ih))
            i = th.sigmoid(gates[..., :hidden])
            f = th.sigmoid(gates[..., hidden : 2 * hidden])
            g = th.tanh(gates[..., 2 * hidden : 3 * hidden])
            o = th.sigmoid(gates[..., 3 * hidden :])
            c = (f * c).add_(i * g)
            h = o * th.tanh(c)
            logits, values = self.heads(h)
            logp, _ = categorical(logits)
        return logp.cpu().numpy(), values.cpu().numpy(), (h.cpu().numpy(), c.cpu().numpy())

    def sequence(
        self, obs: th.Tensor, init_h: th.Tensor, init_c: th.Tensor, start: th.Tensor, start_any: list[bool]
    ) -> tuple[th.Tensor, th.Tensor]:
        """Logits ``(K, T, X)`` and values ``(K, T)`` over a minibatch of ``T`` consecutive frames per learner.

        :param obs: ``(K, T, obs_dim)`` observations.
        :param init_h: ``(2K, T, H)`` the stored hidden state of each frame times ``1 - episode_start`` (read where
            a sequence starts).
        :param init_c: the same for the cell state.
        :param start: ``(2K, T)`` bool, the frames that start a sequence (frame 0 always does).
        :param start_any: ``T`` bools, ``start[:, t].any()``.
        """
        w_ih, w_hh, b_ih, b_hh = self.leaves[:4]
        x2 = th.cat([obs, obs], 0)
        xproj = th.baddbmm(b_ih, x2, w_ih)
        numpy_path = self.device.type == "cpu" and xproj.dtype == th.float32 and not self.torch_recurrence
        recurrence = LSTMRecurrenceNumpy if numpy_path else LSTMRecurrence
        latent = recurrence.apply(xproj, w_hh, b_hh, init_h, init_c, start, start_any)
        return self.heads(latent)

    def flat_grad(self, grads: Sequence[th.Tensor]) -> th.Tensor:
        """The ``(2K, P)`` gradient of :attr:`params` from the gradients of :attr:`leaves` (in their order).

        Each gradient is copied once into its block (some arrive transposed: a reshape and a concatenation
        would copy those twice).
        """
        out = th.empty_like(self.params)
        for g, leaf, seg in zip(grads, self.leaves, self.segments, strict=True):
            out[:, seg.offset : seg.offset + seg.size].view(leaf.shape).copy_(g)
        return out
