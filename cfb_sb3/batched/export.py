"""A learner of a batch as an SB3 ``PPO`` model (and zip), so that ``PPO.load`` and every SB3 tool read it."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

from cfb_sb3 import TabularCMDP, TabularVecEnv
from cfb_sb3.batched._compat import TABLE2_PPO_KWARGS
from cfb_sb3.batched.optim import StackedAdam
from cfb_sb3.batched.policy import StackedActorCritic

if TYPE_CHECKING:
    from cfb_sb3.batched.recurrent_policy import StackedRecurrentActorCritic

__all__ = ["export_ppo", "to_sb3"]


def to_sb3(
    net: StackedActorCritic,
    k: int,
    cmdp: TabularCMDP,
    *,
    ppo_kwargs: Mapping[str, Any] | None = None,
    optimizer: StackedAdam | None = None,
    n_envs: int = 1,
) -> PPO:
    """Learner ``k`` as an SB3 ``PPO("MlpPolicy", ...)`` over its tabular world.

    The model's env is a :class:`~cfb_sb3.TabularVecEnv` of ``cmdp`` (its ``obs_table``, time limit
    ``horizon``), the env :func:`cfb_sb3.adapt` trains in, so ``learn()`` can continue from it.  With
    ``optimizer`` its Adam moments and step count are copied into the model's optimizer too.

    :param net: the stacked actor-critics.
    :param k: learner index.
    :param cmdp: learner ``k``'s world (for the spaces and the env).
    :param ppo_kwargs: PPO hyperparameters (default Table 2's).
    :param optimizer: the batch's Adam state, or ``None`` for a fresh optimizer.
    :param n_envs: copies in the model's env.
    """
    kwargs = {**TABLE2_PPO_KWARGS, **(ppo_kwargs or {})}
    env = TabularVecEnv(cmdp, n_envs, obs_table=cmdp.obs_table, max_steps=int(cmdp.horizon))
    policy_kwargs = dict(net_arch=dict(pi=list(net.hidden), vf=list(net.hidden)))
    with th.random.fork_rng(devices=[]):  # the throwaway initial weights leave the caller's torch stream alone
        model = PPO("MlpPolicy", env, policy_kwargs=policy_kwargs, device="cpu", **kwargs)
    state = net.state_dict(k)
    if tuple(state["mlp_extractor.policy_net.0.weight"].shape[1:]) != tuple(model.observation_space.shape or ()):
        raise ValueError(
            f"learner {k} reads observations of size {net.obs_dim}, but the world's are {model.observation_space.shape}"
        )
    model.policy.load_state_dict(state)
    if optimizer is not None:
        _copy_adam(net, optimizer, k, model)
    return model


def _copy_adam(
    net: StackedActorCritic | StackedRecurrentActorCritic, optimizer: StackedAdam, k: int, model: OnPolicyAlgorithm
) -> None:
    """Write learner ``k``'s Adam moments into ``model.policy.optimizer`` (SB3's parameter order; PPO or
    RecurrentPPO)."""
    names = [name for name, _ in model.policy.named_parameters()]
    moments = {"exp_avg": net.state_dict(k, optimizer.exp_avg), "exp_avg_sq": net.state_dict(k, optimizer.exp_avg_sq)}
    state = model.policy.optimizer.state_dict()
    step = float(optimizer.steps[k])
    for i, name in enumerate(names):
        state["state"][i] = {
            "step": th.tensor(step, dtype=th.float32),
            "exp_avg": moments["exp_avg"][name].clone(),
            "exp_avg_sq": moments["exp_avg_sq"][name].clone(),
        }
    model.policy.optimizer.load_state_dict(state)


def set_counters(model: OnPolicyAlgorithm, num_timesteps: int, n_updates: int) -> None:
    """Leave ``model``'s training counters where SB3's ``learn()`` leaves them after training as the batch did:
    ``num_timesteps`` frames, ``n_updates`` epochs (SB3's ``_n_updates``), the progress at its end (0)."""
    model.num_timesteps = int(num_timesteps)
    model._n_updates = int(n_updates)
    model._current_progress_remaining = 0.0


def export_ppo(
    net: StackedActorCritic,
    k: int,
    path: str | os.PathLike[str],
    cmdp: TabularCMDP,
    *,
    ppo_kwargs: Mapping[str, Any] | None = None,
    optimizer: StackedAdam | None = None,
) -> Path:
    """Save learner ``k`` as an SB3 PPO zip (``model.save``); ``PPO.load(path)`` reads it.

    :param net: the stacked actor-critics.
    :param k: learner index.
    :param path: the zip's path (``.zip`` is added by SB3 when missing).
    :param cmdp: learner ``k``'s world.
    :param ppo_kwargs: the PPO hyperparameters to record (default Table 2's).
    :param optimizer: the batch's Adam state, saved as the zip's ``policy.optimizer``; ``None``: a fresh one.
    :return: the path written.
    """
    model = to_sb3(net, k, cmdp, ppo_kwargs=ppo_kwargs, optimizer=optimizer)
    out = Path(path)
    model.save(out)
    return out if out.suffix else Path(f"{out}.zip")  # SB3 adds ".zip" to a path without a suffix
