"""Policy architectures shared by the meta-learners and the adaptation runs (paper appendix D).

Every meta-learner and every adaptation run must build the *same* SB3 policy, or a meta-initialisation
cannot be loaded into the learner that adapts it.  The ``policy_kwargs`` here are the single source:

* :data:`TABLE1_POLICY_KWARGS` (Causal-MAML) and :data:`TABLE2_POLICY_KWARGS` (Causal-pretrained-PPO):
  separate actor and critic MLPs of [32, 32, 32] Tanh units;
* :data:`TABLE3_POLICY_KWARGS` (Causal-RL², for sb3-contrib's ``MlpLstmPolicy``): an LSTM of 64 units
  in front of [32, 32] Tanh actor and critic MLPs;
* :data:`TWO_HEADED_POLICY_KWARGS`: the main text's two-headed MLP, one shared 64-unit Tanh layer
  (:class:`SharedMlpExtractor`, a features extractor shared by actor and critic) followed by one
  64-unit Tanh hidden layer per head (also :data:`MAIN_TEXT_POLICY_KWARGS`, name ``"main_text"``).

Use :func:`get_policy_kwargs` to obtain a fresh copy by name; the module-level dicts should be
treated as read-only.

The PPO hyperparameters of Tables 2 and 3 live here too (:data:`TABLE2_PPO_KWARGS`,
:data:`TABLE3_PPO_KWARGS`), keyed exactly as SB3's ``PPO`` / sb3-contrib's ``RecurrentPPO`` constructor
arguments, so that pretraining and adaptation cannot drift apart.
"""

from __future__ import annotations

import copy
from typing import Any, TypeAlias, cast

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.distributions import CategoricalDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

__all__ = [
    "MAIN_TEXT_POLICY_KWARGS",
    "POLICY_KWARGS",
    "TABLE1_POLICY_KWARGS",
    "TABLE2_POLICY_KWARGS",
    "TABLE2_PPO_KWARGS",
    "TABLE3_POLICY_KWARGS",
    "TABLE3_PPO_KWARGS",
    "TWO_HEADED",
    "TWO_HEADED_POLICY_KWARGS",
    "PolicyLike",
    "SharedMlpExtractor",
    "action_probabilities",
    "get_policy_kwargs",
]


#: a feed-forward SB3 policy, or an algorithm (``PPO``, ``MAML``) holding one as ``.policy``
PolicyLike: TypeAlias = ActorCriticPolicy | BaseAlgorithm


class SharedMlpExtractor(BaseFeaturesExtractor):
    """Flatten, then one shared ``Linear(obs_dim, features_dim)`` + activation layer.

    With ``share_features_extractor=True`` this is the shared trunk of the main text's two-headed MLP.

    :param observation_space: a flat ``Box`` observation space.
    :param features_dim: width of the shared layer (64 in the paper's main text).
    :param activation_fn: activation class applied after the shared layer.
    """

    def __init__(
        self, observation_space: gym.spaces.Box, features_dim: int = 64, activation_fn: type[th.nn.Module] = th.nn.Tanh
    ) -> None:
        if features_dim < 1:
            raise ValueError(f"features_dim must be a positive integer, got {features_dim!r}")
        super().__init__(observation_space, features_dim)
        n_input = int(gym.spaces.utils.flatdim(observation_space))
        self.net = th.nn.Sequential(th.nn.Flatten(), th.nn.Linear(n_input, features_dim), activation_fn())

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.net(observations)


#: Table 1 (Causal-MAML): actor and value MLPs [32, 32, 32], Tanh.
TABLE1_POLICY_KWARGS: dict[str, Any] = dict(net_arch=dict(pi=[32, 32, 32], vf=[32, 32, 32]), activation_fn=th.nn.Tanh)
#: Table 2 (Causal-pretrained-PPO): actor and value MLPs [32, 32, 32], Tanh.
TABLE2_POLICY_KWARGS: dict[str, Any] = dict(net_arch=dict(pi=[32, 32, 32], vf=[32, 32, 32]), activation_fn=th.nn.Tanh)
#: Table 3 (Causal-RL², sb3-contrib ``MlpLstmPolicy``): LSTM 64, actor and value MLPs [32, 32], Tanh.
TABLE3_POLICY_KWARGS: dict[str, Any] = dict(
    net_arch=dict(pi=[32, 32], vf=[32, 32]),
    activation_fn=th.nn.Tanh,
    lstm_hidden_size=64,
    n_lstm_layers=1,
    shared_lstm=False,
    enable_critic_lstm=True,
)
#: The main text's two-headed MLP: a shared 64-unit Tanh layer, then 64 Tanh units per head.
TWO_HEADED_POLICY_KWARGS: dict[str, Any] = dict(
    features_extractor_class=SharedMlpExtractor,
    features_extractor_kwargs=dict(features_dim=64, activation_fn=th.nn.Tanh),
    share_features_extractor=True,
    net_arch=dict(pi=[64], vf=[64]),
    activation_fn=th.nn.Tanh,
)
#: alias of :data:`TWO_HEADED_POLICY_KWARGS`
TWO_HEADED = TWO_HEADED_POLICY_KWARGS
#: the main text's network under the name of its source (alias of :data:`TWO_HEADED_POLICY_KWARGS`;
#: ``get_policy_kwargs("main_text")``), beside Tables 1–3's separate [32, 32, 32] nets
MAIN_TEXT_POLICY_KWARGS = TWO_HEADED_POLICY_KWARGS

#: the named architectures accepted by :func:`get_policy_kwargs`
POLICY_KWARGS: dict[str, dict[str, Any]] = {
    "table1": TABLE1_POLICY_KWARGS,
    "table2": TABLE2_POLICY_KWARGS,
    "table3": TABLE3_POLICY_KWARGS,
    "two_headed": TWO_HEADED_POLICY_KWARGS,
    "main_text": MAIN_TEXT_POLICY_KWARGS,
}


#: Table 2 PPO hyperparameters (frames per batch 512, batch 128, lr 3e-4 Adam, clip 0.2, γ .99, λ .95,
#: entropy 1e-4, critic 1.0).  The paper does not list the number of epochs nor the gradient clip:
#: SB3's defaults (``n_epochs=10``, ``max_grad_norm=0.5``) are used.
TABLE2_PPO_KWARGS: dict[str, Any] = dict(
    learning_rate=3e-4,
    n_steps=512,
    batch_size=128,
    n_epochs=10,
    gamma=0.99,
    gae_lambda=0.95,
    clip_range=0.2,
    ent_coef=1e-4,
    vf_coef=1.0,
    max_grad_norm=0.5,
)
#: Table 3 (RL²) hyperparameters for ``RecurrentPPO``: lr 3e-4, 30 epochs ("batch epochs 30"),
#: minibatches of 32 steps (the BPTT length 32), clip 0.2, γ .99, λ .95, entropy 1e-4, critic 1.0 —
#: the reading of :func:`cfb_sb3.rl2.rl2.rl2_hyperparameters`, kept identical to it.
TABLE3_PPO_KWARGS: dict[str, Any] = dict(TABLE2_PPO_KWARGS, batch_size=32, n_epochs=30)


def get_policy_kwargs(name: str = "table2") -> dict[str, Any]:
    """A fresh (deep-copied) ``policy_kwargs`` dict for a named architecture.

    :param name: ``"table1"``, ``"table2"``, ``"table3"`` (recurrent), ``"two_headed"`` or its alias ``"main_text"``.
    """
    if name not in POLICY_KWARGS:
        raise ValueError(f"unknown policy architecture {name!r}; expected one of {sorted(POLICY_KWARGS)}")
    return copy.deepcopy(POLICY_KWARGS[name])


def action_probabilities(policy: PolicyLike, obs_table: np.ndarray) -> np.ndarray:
    """The (S, X) action probabilities of an SB3 policy on every row of an observation table.

    With a tabular world's ``obs_table`` this is the policy as a tabular one, ready for exact
    evaluation (:meth:`cfb_sb3.core.cmdp.TabularCMDP.evaluate`).  Feed-forward policies only.

    :param policy: an SB3 ``ActorCriticPolicy`` or a model holding one (``model.policy``).
    :param obs_table: (S, obs_dim) observations.
    """
    pol = cast(ActorCriticPolicy, getattr(policy, "policy", policy))
    if not hasattr(pol, "get_distribution"):
        raise ValueError(f"policy must be an SB3 ActorCriticPolicy or a model holding one, got {type(pol).__name__}")
    table = np.asarray(obs_table, dtype=np.float32)
    if table.ndim != 2:
        raise ValueError(f"obs_table must have shape (S, obs_dim), got {table.shape}")
    with th.no_grad():
        obs = th.as_tensor(table, device=pol.device)
        probs = cast(CategoricalDistribution, pol.get_distribution(obs)).distribution.probs
    return probs.cpu().double().numpy()
