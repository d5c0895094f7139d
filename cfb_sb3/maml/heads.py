"""The actor-critic's logits and values at a given parameter dict (what Eqs. 9-11 differentiate through).

Two ways to the same numbers: :class:`Heads` (``forward`` of SB3's :class:`ActorCriticPolicy` pieces, for
``torch.func.functional_call``, any policy) and :func:`direct_forward` (the layers of SB3's MLP policy called as
functions on the parameter dict: the same torch operations on the same tensors, without ``functional_call``'s
module reparametrisation, which costs more than the tiny matrix products themselves).
"""

from __future__ import annotations

import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import MlpExtractor
from torch import nn

__all__ = ["Heads", "Layers", "direct_forward", "mlp_layers"]

Layers = tuple[list[tuple[str, nn.Module]], ...]
"""The actor, critic, action and value layers, each as ``(parameter prefix, module)`` pairs."""


class Heads(nn.Module):
    """Logits and values of an :class:`ActorCriticPolicy`, as one ``forward`` for ``functional_call``."""

    def __init__(self, policy: ActorCriticPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        pol = self.policy
        features = pol.extract_features(obs)
        if pol.share_features_extractor:
            latent_pi, latent_vf = pol.mlp_extractor(features)
        else:
            pi_features, vf_features = features
            latent_pi = pol.mlp_extractor.forward_actor(pi_features)
            latent_vf = pol.mlp_extractor.forward_critic(vf_features)
        return pol.action_net(latent_pi), pol.value_net(latent_vf).squeeze(-1)


def _sequential_layers(net: nn.Module, prefix: str) -> list[tuple[str, nn.Module]] | None:
    """``(parameter prefix, module)`` of an ``nn.Sequential`` of Linear and parameter-free layers, else ``None``."""
    if not isinstance(net, nn.Sequential):
        return None
    layers = []
    for name, module in net.named_children():
        if type(module) is not nn.Linear and any(True for _ in module.parameters()):
            return None
        layers.append((f"{prefix}.{name}", module))
    return layers


def mlp_layers(policy: ActorCriticPolicy) -> Layers | None:
    """The actor, critic, action and value layers of an SB3 MLP policy with parameter-free feature extractors.

    ``None`` when the policy is anything else (then :class:`Heads` runs through ``functional_call``).
    """
    extractors = [policy.features_extractor, getattr(policy, "pi_features_extractor", None)]
    extractors.append(getattr(policy, "vf_features_extractor", None))
    if any(e is not None and any(True for _ in e.parameters()) for e in extractors):
        return None
    mlp = policy.mlp_extractor
    if type(mlp) is not MlpExtractor:  # a subclass may route its forward differently
        return None
    pi = _sequential_layers(mlp.policy_net, "policy.mlp_extractor.policy_net")
    vf = _sequential_layers(mlp.value_net, "policy.mlp_extractor.value_net")
    if pi is None or vf is None or type(policy.action_net) is not nn.Linear or type(policy.value_net) is not nn.Linear:
        return None
    return pi, vf, [("policy.action_net", policy.action_net)], [("policy.value_net", policy.value_net)]


def _run_layers(layers: list[tuple[str, nn.Module]], params: dict[str, th.Tensor], x: th.Tensor) -> th.Tensor:
    for name, module in layers:
        if type(module) is nn.Linear:
            x = th.nn.functional.linear(x, params[f"{name}.weight"], params.get(f"{name}.bias"))  # nn.Linear.forward
        else:
            x = module(x)
    return x


def direct_forward(
    policy: ActorCriticPolicy, layers: Layers, params: dict[str, th.Tensor], obs: th.Tensor
) -> tuple[th.Tensor, th.Tensor]:
    """:class:`Heads`'s forward at ``params`` with the layers called as functions (no module reparametrisation).

    The same torch operations on the same tensors as ``functional_call(Heads(policy), params, (obs,))``.
    """
    pi_layers, vf_layers, action_layer, value_layer = layers
    features = policy.extract_features(obs)  # parameter-free (checked by mlp_layers)
    if isinstance(features, th.Tensor):  # shared extractor
        pi_features = vf_features = features
    else:
        pi_features, vf_features = features
    latent_pi = _run_layers(pi_layers, params, pi_features)
    latent_vf = _run_layers(vf_layers, params, vf_features)
    return _run_layers(action_layer, params, latent_pi), _run_layers(value_layer, params, latent_vf).squeeze(-1)
