"""Speed of the batched engine against SB3, measured in one process (not a test; ``bench/engine_speed.py``).

:func:`engine_speed` times PPO adaptation iterations (512 frames, Table 2) per learner: SB3's
:func:`cfb_sb3.adapt` (one run) and :func:`~cfb_sb3.batched.adapt_batch` with K runs, interleaved (for every
repeat and K: SB3, then batched), one torch thread, the 1-minute load average recorded with each pair, so a
ratio compares two engines under the same load.  An iteration's time is read from the curves' ``wall_time``
(``(last - first) / (rows - 1)``: full iterations, rollout and update, without the setup).

:func:`grad_backends` compares the two ways to batch the update's gradient: ``torch.func`` (``vmap`` of
``grad`` of a ``functional_call`` of SB3's own policy over stacked parameters) and the stacked networks'
batched matmuls (:class:`~cfb_sb3.batched.policy.StackedActorCritic`), per gradient step.

:func:`recurrent_engine_speed` does for RL²'s RecurrentPPO adaptation at Table 3's settings what
:func:`engine_speed` does for PPO (sb3-contrib against :func:`~cfb_sb3.batched.adapt_rl2_batch`).
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
import torch as th

from cfb_sb3 import adapt
from cfb_sb3.batched.adaptation import adapt_batch
from cfb_sb3.batched.policy import StackedActorCritic, categorical, sb3_initial_state

__all__ = ["engine_speed", "grad_backends", "recurrent_engine_speed", "summarise"]


def _per_iteration(curve: pd.DataFrame) -> float:
    wall = curve["wall_time"].to_numpy()
    return float((wall[-1] - wall[0]) / (len(wall) - 1))


def engine_speed(
    ks: Sequence[int] = (1, 5, 15, 45),
    *,
    env_id: str = "WindyPickUpKey-v0",
    n_iterations: int = 4,
    repeats: int = 3,
    n_steps: int = 512,
) -> pd.DataFrame:
    """Per-learner seconds per PPO adaptation iteration, SB3 and batched, interleaved; one row per (repeat, K).

    Columns: ``repeat``, ``k``, ``sb3_s`` (one SB3 run's seconds per iteration), ``batched_s`` (the batch's
    seconds per iteration), ``batched_per_learner_s``, ``ratio`` (``sb3_s / batched_per_learner_s``),
    ``load_1min`` (mean of the load averages before and after the pair), ``threads``.

    :param ks: batch sizes.
    :param env_id: the Windy family (target tasks ``k % 5``).
    :param n_iterations: iterations per measurement (at least 2; the first is the reference point).
    :param repeats: interleaved repeats.
    :param n_steps: frames per iteration.
    """
    if n_iterations < 2:
        raise ValueError(f"n_iterations must be at least 2 (times are differences of rows), got {n_iterations!r}")
    old = th.get_num_threads()
    th.set_num_threads(1)
    rows: list[dict[str, Any]] = []
    try:
        adapt_batch([None], env_id, [0], [0], 2, n_steps=n_steps)  # warm-up: compile the tasks, import paths
        adapt(None, env_id, 0, seed=0, n_iterations=2, n_steps=n_steps)
        for rep in range(repeats):
            for k in ks:
                load0 = os.getloadavg()[0]
                sb3 = _per_iteration(adapt(None, env_id, rep % 5, seed=rep, n_iterations=n_iterations, n_steps=n_steps))
                curves = adapt_batch(
                    [None] * k,
                    env_id,
                    [(rep + i) % 5 for i in range(k)],
                    [rep * 1000 + i for i in range(k)],
                    n_iterations,
                    n_steps=n_steps,
                )
                batched = _per_iteration(curves[0])
                load1 = os.getloadavg()[0]
                rows.append(
                    dict(
                        repeat=rep,
                        k=int(k),
                        sb3_s=sb3,
                        batched_s=batched,
                        batched_per_learner_s=batched / k,
                        ratio=sb3 / (batched / k),
                        load_1min=(load0 + load1) / 2,
                        threads=th.get_num_threads(),
                    )
                )
    finally:
        th.set_num_threads(old)
    return pd.DataFrame(rows)


def summarise(frame: pd.DataFrame) -> pd.DataFrame:
    """Per K: median and range of the per-learner ratio over repeats, median seconds, mean load."""
    g = frame.groupby("k")
    return pd.DataFrame(
        dict(
            ratio_median=g["ratio"].median(),
            ratio_min=g["ratio"].min(),
            ratio_max=g["ratio"].max(),
            sb3_s=g["sb3_s"].median(),
            batched_per_learner_s=g["batched_per_learner_s"].median(),
            load_1min=g["load_1min"].mean(),
        )
    ).reset_index()


# ---------------------------------------------------------------------- torch.func against batched matmuls
def _loss_terms(
    logits: th.Tensor, values: th.Tensor, act: th.Tensor, adv: th.Tensor, ret: th.Tensor, old: th.Tensor
) -> th.Tensor:
    logp, entropy = categorical(logits)
    log_prob = logp.gather(-1, act[..., None]).squeeze(-1)
    a = (adv - adv.mean(-1, keepdim=True)) / (adv.std(-1, keepdim=True) + 1e-8)
    ratio = th.exp(log_prob - old)
    policy_loss = -th.min(a * ratio, a * th.clamp(ratio, 0.8, 1.2)).mean(-1)
    return policy_loss - 1e-4 * entropy.mean(-1) + ((ret - values) ** 2).mean(-1)


def grad_backends(
    k: int = 15, *, obs_dim: int = 125, n_actions: int = 5, batch: int = 128, n_steps: int = 50
) -> dict[str, float]:
    """Milliseconds per PPO gradient step of K learners: ``torch.func`` vmap against batched matmuls.

    Both compute the same per-learner gradients of the same loss on the same minibatches (Table 2 networks).

    :param k: learners.
    :param obs_dim: observation size.
    :param n_actions: actions.
    :param batch: minibatch size.
    :param n_steps: timed steps (after 5 warm-up steps).
    """
    from stable_baselines3.common.policies import ActorCriticPolicy
    from torch.func import functional_call, grad, stack_module_state, vmap

    hidden = [32, 32, 32]
    states = [sb3_initial_state(obs_dim, n_actions, hidden, seed) for seed in range(k)]
    net = StackedActorCritic(k, obs_dim, n_actions, hidden)
    for i, s in enumerate(states):
        net.load_state_dict(i, s)
    space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    policies = []
    for s in states:
        p = ActorCriticPolicy(space, gym.spaces.Discrete(n_actions), lambda _: 3e-4, net_arch=dict(pi=hidden, vf=hidden))
        p.load_state_dict(s)
        policies.append(p)
    params, _ = stack_module_state(policies)
    base = policies[0]
    gen = th.Generator().manual_seed(0)
    obs = th.rand(k, batch, obs_dim, generator=gen)
    act = th.randint(0, n_actions, (k, batch), generator=gen)
    adv, ret, old = (th.randn(k, batch, generator=gen) for _ in range(3))

    def one(
        p: dict[str, th.Tensor], o: th.Tensor, a: th.Tensor, ad: th.Tensor, r: th.Tensor, ol: th.Tensor
    ) -> dict[str, th.Tensor]:
        def loss(pp: dict[str, th.Tensor]) -> th.Tensor:
            latent_pi, latent_vf = functional_call(base.mlp_extractor, _sub(pp, "mlp_extractor."), (o,))
            logits = functional_call(base.action_net, _sub(pp, "action_net."), (latent_pi,))
            values = functional_call(base.value_net, _sub(pp, "value_net."), (latent_vf,)).squeeze(-1)
            return _loss_terms(logits, values, a, ad, r, ol)

        return grad(loss)(p)

    vmapped = vmap(one)

    def step_func() -> None:
        vmapped(params, obs, act, adv, ret, old)

    def step_bmm() -> None:
        logits, values = net.forward(obs)
        loss = _loss_terms(logits, values, act, adv, ret, old)
        th.autograd.grad(loss.sum(), net.leaves)

    out = {}
    for name, fn in (("torch_func_ms", step_func), ("batched_matmul_ms", step_bmm)):
        for _ in range(5):
            fn()
        t0 = time.perf_counter()
        for _ in range(n_steps):
            fn()
        out[name] = (time.perf_counter() - t0) / n_steps * 1e3
    out["k"] = float(k)
    return out


def _sub(params: dict[str, th.Tensor], prefix: str) -> dict[str, th.Tensor]:
    return {name[len(prefix) :]: value for name, value in params.items() if name.startswith(prefix)}


# ---------------------------------------------------------------------- RecurrentPPO (RL² adaptation, Table 3)
def recurrent_engine_speed(
    ks: Sequence[int] = (1, 5, 15, 45),
    *,
    env_id: str = "WindyPickUpKey-v0",
    n_iterations: int = 2,
    repeats: int = 1,
    n_steps: int = 512,
    ppo_kwargs: dict[str, Any] | None = None,
) -> pd.DataFrame:
    """Per-learner seconds per RL² adaptation iteration at Table 3's settings, sb3-contrib and batched, interleaved.

    sb3-contrib's side is the runner's RL² adaptation (``adapt(..., algo="recurrent_ppo",
    env=make_rl2_adaptation_env(...))``, RecurrentPPO with Table 3's 30 epochs x batch 32, LSTM 64, 512 frames,
    inner time limit 128, 2 inner episodes per trial); the batched side is
    :func:`~cfb_sb3.batched.recurrent_adaptation.adapt_rl2_batch` with K runs.  For every repeat and K: sb3-contrib
    (one run), then batched; one torch thread; the 1-minute load average recorded with each pair.  Columns as
    :func:`engine_speed`'s.

    :param ks: batch sizes.
    :param env_id: the Windy family (target tasks ``k % 5``).
    :param n_iterations: iterations per measurement (at least 2; the first is the reference point).
    :param repeats: interleaved repeats.
    :param n_steps: frames per iteration.
    :param ppo_kwargs: overrides of Table 3's RecurrentPPO hyperparameters, for both engines.
    """
    from cfb_sb3.batched._compat_rl2 import make_rl2_adaptation_env
    from cfb_sb3.batched.recurrent_adaptation import adapt_rl2_batch

    if n_iterations < 2:
        raise ValueError(f"n_iterations must be at least 2 (times are differences of rows), got {n_iterations!r}")

    def sb3_run(task: int, seed: int, iterations: int) -> pd.DataFrame:
        from cfb_sb3 import compile_task

        cmdp = compile_task(env_id, task, domain="target", max_steps=128)
        env = make_rl2_adaptation_env(cmdp, episodes_per_trial=2, max_steps=128)
        return adapt(
            None, env_id, task, seed=seed, n_iterations=iterations, n_steps=n_steps, algo="recurrent_ppo", env=env,
            ppo_kwargs=ppo_kwargs,
        )  # fmt: skip

    old = th.get_num_threads()
    th.set_num_threads(1)
    rows: list[dict[str, Any]] = []
    try:
        adapt_rl2_batch([None], env_id, [0], [0], 2, n_steps=64, ppo_kwargs={**(ppo_kwargs or {}), "n_epochs": 1})
        sb3_run(0, 0, 1)  # warm-up: compile the task, import paths
        for rep in range(repeats):
            for k in ks:
                load0 = os.getloadavg()[0]
                sb3 = _per_iteration(sb3_run(rep % 5, rep, n_iterations))
                curves = adapt_rl2_batch(
                    [None] * k,
                    env_id,
                    [(rep + i) % 5 for i in range(k)],
                    [rep * 1000 + i for i in range(k)],
                    n_iterations,
                    n_steps=n_steps,
                    ppo_kwargs=ppo_kwargs,
                )
                batched = _per_iteration(curves[0])
                load1 = os.getloadavg()[0]
                rows.append(
                    dict(
                        repeat=rep,
                        k=int(k),
                        sb3_s=sb3,
                        batched_s=batched,
                        batched_per_learner_s=batched / k,
                        ratio=sb3 / (batched / k),
                        load_1min=(load0 + load1) / 2,
                        threads=th.get_num_threads(),
                    )
                )
    finally:
        th.set_num_threads(old)
    return pd.DataFrame(rows)
