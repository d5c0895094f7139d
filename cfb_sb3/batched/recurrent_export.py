"""A recurrent learner of a batch as an sb3-contrib ``RecurrentPPO`` model (and zip) that ``RecurrentPPO.load`` reads."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch as th
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from cfb_sb3 import TabularCMDP
from cfb_sb3.batched._compat_rl2 import TABLE3_POLICY_KWARGS, TABLE3_PPO_KWARGS, make_rl2_adaptation_env
from cfb_sb3.batched.optim import StackedAdam
from cfb_sb3.batched.recurrent_policy import StackedRecurrentActorCritic

if TYPE_CHECKING:  # sb3-contrib loads when a model is built
    from sb3_contrib import RecurrentPPO

__all__ = ["export_recurrent_ppo", "to_recurrent_ppo"]


def to_recurrent_ppo(
    net: StackedRecurrentActorCritic,
    k: int,
    cmdp: TabularCMDP,
    *,
    ppo_kwargs: Mapping[str, Any] | None = None,
    policy_kwargs: Mapping[str, Any] | None = None,
    episodes_per_trial: int = 2,
    max_steps: int = 128,
    optimizer: StackedAdam | None = None,
) -> RecurrentPPO:
    """Learner ``k`` as an sb3-contrib ``RecurrentPPO("MlpLstmPolicy", ...)`` over its RL² adaptation env.

    The model's env is ``make_rl2_adaptation_env(cmdp, ...)`` in a ``DummyVecEnv`` over a ``Monitor`` (the env
    :func:`cfb_sb3.adapt` trains RL² in), so ``learn()`` can continue from it; with ``optimizer`` its Adam
    moments and step count are copied into the model's optimizer.

    :param net: the stacked recurrent actor-critics.
    :param k: learner index.
    :param cmdp: learner ``k``'s task.
    :param ppo_kwargs: RecurrentPPO hyperparameters (default Table 3's).
    :param policy_kwargs: the architecture (default Table 3's).
    :param episodes_per_trial: inner episodes per trial of the env.
    :param max_steps: inner time limit of the env.
    :param optimizer: the batch's Adam state, or ``None`` for a fresh optimizer.
    """
    from sb3_contrib import RecurrentPPO

    env = make_rl2_adaptation_env(cmdp, episodes_per_trial=episodes_per_trial, max_steps=max_steps)
    venv = DummyVecEnv([lambda: Monitor(env)])
    kwargs = {**TABLE3_PPO_KWARGS, **(ppo_kwargs or {})}
    pk = dict(TABLE3_POLICY_KWARGS if policy_kwargs is None else policy_kwargs)
    with th.random.fork_rng(devices=[]):  # the throwaway initial weights leave the caller's torch stream alone
        model = RecurrentPPO("MlpLstmPolicy", venv, policy_kwargs=pk, device="cpu", **kwargs)
    model.policy.load_state_dict(net.state_dict(k))
    if optimizer is not None:
        from cfb_sb3.batched.export import _copy_adam

        _copy_adam(net, optimizer, k, model)
    return model


def export_recurrent_ppo(
    net: StackedRecurrentActorCritic,
    k: int,
    path: str | os.PathLike[str],
    cmdp: TabularCMDP,
    **kwargs: Any,
) -> Path:
    """Save learner ``k`` as a RecurrentPPO zip (``model.save``); ``RecurrentPPO.load(path)`` reads it.

    :param net: the stacked recurrent actor-critics.
    :param k: learner index.
    :param path: the zip's path (``.zip`` is added when missing).
    :param cmdp: learner ``k``'s task.
    :param kwargs: :func:`to_recurrent_ppo`'s keyword arguments.
    """
    model = to_recurrent_ppo(net, k, cmdp, **kwargs)
    out = Path(path)
    model.save(out)
    return out if out.suffix else Path(f"{out}.zip")
