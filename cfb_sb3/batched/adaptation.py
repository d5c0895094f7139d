"""K adaptation runs at once: :func:`cfb_sb3.adapt` (``algo="ppo"``, ``backend="tabular"``) batched over runs.

A run is ``(init, task, seed)``; the runs of a batch share the env family, the domain and every
hyperparameter (a grid's runs of one method are such a batch).  Each run gets what ``adapt()`` gives it:
its initialisation (a meta-initialisation, or SB3's own random one for ``init=None``, drawn exactly as
``adapt()`` draws it for that seed), a fresh Adam, its task's true dynamics stepped in ``n_envs`` copies, SB3's
PPO update per learner (:mod:`cfb_sb3.batched.ppo`) and its learning curve with ``adapt()``'s columns and
dtypes (one row per iteration, recorded before that iteration's update).

Reproducibility: every run draws from its own generators (``numpy.random.SeedSequence(seed).spawn(2)``: the
environment and the minibatch permutations), and every batched operation treats learners independently, so
a run's curve depends on ``(init, task, seed)`` and the settings only, not on which other runs share its
batch (tested); with the same inputs the curves are the same bytes except ``wall_time``.  The random streams
are not SB3's: a run's trajectory differs from ``adapt()``'s for the same seed, its distribution does not.

Checkpoints: with a :class:`~cfb_sb3.batched.checkpoint.BatchCheckpoint` the batch saves its whole state every
few iterations and a rerun resumes from it, to the same curves (:mod:`cfb_sb3.batched.checkpoint`).
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from functools import partial
from typing import Any

import numpy as np
import pandas as pd
import torch as th
from stable_baselines3.common.torch_layers import FlattenExtractor

from cfb_sb3 import LearningCurveCallback, compile_task
from cfb_sb3.batched._compat import TABLE2_POLICY_KWARGS, TABLE2_PPO_KWARGS, check_positive, default_method_label, load_init
from cfb_sb3.batched.checkpoint import (
    BatchCheckpoint,
    EngineState,
    active_checkpoint,
    engine_identity,
    generator_states,
    learner_arrays,
    restore_generators,
    restore_world,
    restore_learners,
    resume,
    stable_identity,
    state_digest,
    world_arrays,
)
from cfb_sb3.batched.config import PPOConfig, check_runs
from cfb_sb3.batched.export import export_ppo
from cfb_sb3.batched.optim import StackedAdam
from cfb_sb3.batched.policy import StackedActorCritic, sb3_initial_state
from cfb_sb3.batched.ppo import ppo_train
from cfb_sb3.batched.rollout import RolloutCollector
from cfb_sb3.batched.world import BatchedTabularWorld

__all__ = ["adapt_batch", "hidden_layers"]

#: policy_kwargs keys the engine understands (anything else is a ValueError)
_POLICY_KEYS = (
    "net_arch",
    "activation_fn",
    "features_extractor_class",
    "features_extractor_kwargs",
    "share_features_extractor",
)


def hidden_layers(policy_kwargs: Mapping[str, Any]) -> list[int]:
    """The hidden layer sizes of an ``MlpPolicy`` ``policy_kwargs`` the engine can stack; else ``ValueError``.

    Supported: SB3's ``MlpPolicy`` with a ``FlattenExtractor``, ``Tanh`` and the same hidden sizes for actor and
    critic (``net_arch=dict(pi=H, vf=H)`` or ``net_arch=H``), e.g. Table 2's.

    :param policy_kwargs: SB3 ``policy_kwargs``.
    """
    unknown = sorted(set(policy_kwargs) - set(_POLICY_KEYS))
    if unknown:
        raise ValueError(
            f"the batched engine does not implement the policy_kwargs {unknown}; it supports {list(_POLICY_KEYS)}"
        )
    act = policy_kwargs.get("activation_fn", th.nn.Tanh)
    if act is not th.nn.Tanh:
        raise ValueError(f"the batched engine implements activation_fn=th.nn.Tanh, got {act!r}")
    extractor = policy_kwargs.get("features_extractor_class", FlattenExtractor)
    if extractor is not FlattenExtractor or policy_kwargs.get("features_extractor_kwargs"):
        raise ValueError(
            f"the batched engine implements SB3's FlattenExtractor without arguments, got {extractor!r} "
            f"with {policy_kwargs.get('features_extractor_kwargs')!r}"
        )
    arch = policy_kwargs.get("net_arch", dict(pi=[64, 64], vf=[64, 64]))
    if isinstance(arch, Mapping):
        pi, vf = list(arch.get("pi", [])), list(arch.get("vf", []))
        if pi != vf or not pi:
            raise ValueError(f"the batched engine needs the same non-empty hidden sizes for pi and vf, got net_arch={arch!r}")
        return [int(h) for h in pi]
    if isinstance(arch, list | tuple) and arch and all(isinstance(h, int) for h in arch):
        return [int(h) for h in arch]
    raise ValueError(f"net_arch must be dict(pi=H, vf=H) or a list of layer sizes, got {arch!r}")


def _resolve_inits(
    inits: Sequence[Any], policy_kwargs: Mapping[str, Any] | None
) -> tuple[list[dict[str, th.Tensor] | None], list[int]]:
    """Load every init; return their state dicts and the batch's hidden sizes (one architecture for all)."""
    states, archs = [], []
    for i, init in enumerate(inits):
        state, init_kwargs, init_class = load_init(init)
        if init_class is not None and "Recurrent" in init_class:
            raise ValueError(f"run {i}: meta-initialisation is a {init_class}; the batched PPO engine trains MlpPolicy only")
        kwargs = policy_kwargs
        if kwargs is None:
            kwargs = TABLE2_POLICY_KWARGS if init_kwargs is None else init_kwargs
        kwargs = {k: v for k, v in kwargs.items() if k not in ("observation_space", "action_space")}
        states.append(state)
        archs.append(hidden_layers(kwargs))
    if any(a != archs[0] for a in archs):
        raise ValueError(f"the runs of a batch must share one architecture, got hidden layers {archs}")
    return states, archs[0]


def adapt_batch(
    inits: Sequence[Any],
    env_id: str,
    tasks: Sequence[int],
    seeds: Sequence[int],
    n_iterations: int = 4000,
    *,
    domain: str = "target",
    n_steps: int = 512,
    n_envs: int = 1,
    methods: Sequence[str | None] | None = None,
    ppo_kwargs: Mapping[str, Any] | None = None,
    policy_kwargs: Mapping[str, Any] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    save_paths: Sequence[str | os.PathLike[str]] | None = None,
    device: str = "cpu",
    torch_threads: int | None = 1,
    verbose: int = 0,
    log_interval: int = 100,
    checkpoint: BatchCheckpoint | None = None,
) -> list[pd.DataFrame]:
    """Adapt K meta-initialisations to their tasks with PPO at once; one learning curve per run.

    Run ``i`` is ``adapt(inits[i], env_id, tasks[i], seed=seeds[i], ...)`` with the same remaining arguments
    (PPO, ``backend="tabular"``), batched; the curves have :func:`cfb_sb3.adapt`'s columns and dtypes.

    :param inits: one meta-initialisation per run (anything :func:`cfb_sb3.adaptation.load_init` reads:
        ``None`` for SB3's random initialisation, a policy ``state_dict``, an SB3 policy or model, a zip path).
    :param env_id: a registered Windy MiniGrid id (shared by the batch).
    :param tasks: one task index per run, into ``domain``'s task list.
    :param seeds: one non-negative seed per run.
    :param n_iterations: PPO iterations (rows of each curve).
    :param domain: ``"target"`` or ``"source"``.
    :param n_steps: frames per iteration and copy.
    :param n_envs: copies per run.
    :param methods: ``method`` label per run (default :func:`cfb_sb3.adaptation.default_method_label` of its init).
    :param ppo_kwargs: overrides of Table 2's PPO hyperparameters (SB3 ``PPO`` names; not ``n_steps``).
    :param policy_kwargs: the architecture (default: each init's recorded one, else Table 2's); SB3
        ``MlpPolicy`` with Tanh and equal actor / critic hidden sizes only (:func:`hidden_layers`).
    :param env_kwargs: extra env constructor arguments (``confounding``, ``max_steps``, ...).
    :param save_paths: one path per run: save its final policy (and Adam state) as an SB3 PPO zip there.
    :param device: torch device of the networks.
    :param torch_threads: torch CPU threads during the run (restored afterwards); ``None`` leaves it.
    :param verbose: 1 prints a progress line every ``log_interval`` iterations.
    :param log_interval: iterations between progress lines.
    :param checkpoint: save the batch's state there every few iterations, and resume from it if it holds this
        batch's (default: the one of an enclosing :func:`~cfb_sb3.batched.checkpoint.checkpointing` block, if any).
        The caller deletes it (:meth:`~cfb_sb3.batched.checkpoint.BatchCheckpoint.discard`) once the curves are safe.
    :return: the K learning curves, in run order.
    """
    inits_l, tasks_l, seeds_l = check_runs(inits, tasks, seeds)
    n_runs = len(inits_l)
    checkpoint = checkpoint if checkpoint is not None else active_checkpoint()
    config = _check_settings(n_runs, domain, n_iterations, n_steps, n_envs, log_interval, ppo_kwargs, methods, save_paths)
    env_kwargs = dict(env_kwargs or {})
    for key in ("task", "domain"):
        if key in env_kwargs:
            raise ValueError(f"pass {key!r} as adapt_batch()'s own argument, not in env_kwargs (got {env_kwargs[key]!r})")
    states, hidden = _resolve_inits(inits_l, policy_kwargs)
    cmdps = [compile_task(env_id, t, domain=domain, **env_kwargs) for t in tasks_l]
    labels = [
        dict(
            method=default_method_label(init) if methods is None or methods[i] is None else str(methods[i]),
            env_id=str(env_id),
            task=tasks_l[i],
            seed=seeds_l[i],
        )
        for i, init in enumerate(inits_l)
    ]

    old_threads = th.get_num_threads()
    if torch_threads is not None:
        th.set_num_threads(check_positive("torch_threads", torch_threads))
    try:
        world = BatchedTabularWorld(cmdps, n_envs)
        obs_np = world.obs_tables()
        net = StackedActorCritic(n_runs, obs_np.shape[2], world.n_actions, hidden, device=device)
        for k, state in enumerate(states):
            if state is None:
                state = sb3_initial_state(obs_np.shape[2], world.n_actions, hidden, seeds_l[k])
            try:
                net.load_state_dict(k, state)
            except ValueError as exc:
                raise ValueError(f"run {k} (task {tasks_l[k]}, seed {seeds_l[k]}): meta-initialisation {exc}") from exc
        streams = [np.random.SeedSequence(s).spawn(2) for s in seeds_l]
        collector = RolloutCollector(world, [np.random.default_rng(s[0]) for s in streams], config.gamma)
        minibatch_rngs = [np.random.default_rng(s[1]) for s in streams]
        optimizer = StackedAdam(net.params, eps=config.adam_eps)
        obs_tables = th.as_tensor(obs_np, device=net.params.device)
        has_success = world.learner_has_success()
        rows: list[list[dict[str, Any]]] = [[] for _ in range(n_runs)]
        total = n_iterations * n_steps * n_envs
        first, elapsed = 1, 0.0
        saved = resume(
            checkpoint,
            n_iterations,
            partial(
                _identity,
                env_id,
                domain,
                tasks_l,
                seeds_l,
                (n_iterations, n_steps, n_envs),
                labels,
                config,
                hidden,
                env_kwargs,
                states,
                device,
            ),
            partial(_capture, 0, 0.0, net, optimizer, collector, minibatch_rngs, rows, labels),
            partial(_restore, net=net, optimizer=optimizer, collector=collector, minibatch_rngs=minibatch_rngs),
        )
        if saved is not None:
            rows, first, elapsed = saved.rows, saved.iteration + 1, saved.elapsed
        t0 = time.perf_counter() - elapsed
        for it in range(first, n_iterations + 1):
            log_probs, values = net.tables(obs_tables)
            rollout, episodes = collector.collect(log_probs.cpu().numpy(), values.cpu().numpy(), n_steps)
            timesteps = it * n_steps * n_envs
            wall = time.perf_counter() - t0
            for k, (ret, length, success) in enumerate(episodes.per_learner(n_envs, n_runs)):
                rows[k].append(_row(it, timesteps, ret, length, success if has_success[k] else None, wall, labels[k]))
            # OnPolicyAlgorithm.learn: progress is updated after the rollout, before train()
            progress = 1.0 - timesteps / total
            ppo_train(net, optimizer, obs_tables, rollout, config, progress, generators=minibatch_rngs, diagnostics=False)
            if verbose and (it % log_interval == 0 or it == n_iterations):
                _progress(it, n_iterations, rows, t0)
            if checkpoint is not None:
                now = time.perf_counter() - t0
                checkpoint.end_iteration(
                    it, partial(_capture, it, now, net, optimizer, collector, minibatch_rngs, rows, labels)
                )
        if save_paths is not None:
            for k, path in enumerate(save_paths):
                export_ppo(net, k, path, cmdps[k], ppo_kwargs={**(ppo_kwargs or {}), "n_steps": n_steps}, optimizer=optimizer)
    finally:
        th.set_num_threads(old_threads)
    curves = []
    for k in range(n_runs):
        recorder = LearningCurveCallback(labels[k])
        recorder.rows = rows[k]
        curves.append(recorder.to_dataframe())
    return curves


def _identity(
    env_id: str,
    domain: str,
    tasks: list[int],
    seeds: list[int],
    sizes: tuple[int, int, int],
    labels: list[dict[str, Any]],
    config: PPOConfig,
    hidden: list[int],
    env_kwargs: Mapping[str, Any],
    states: Sequence[Mapping[str, th.Tensor] | None],
    device: str,
) -> dict[str, Any]:
    """The engine's half of a checkpoint's identity: everything the batch's curves depend on."""
    n_iterations, n_steps, n_envs = sizes
    return engine_identity(
        "ppo",
        env_id=str(env_id),
        domain=domain,
        tasks=tasks,
        seeds=seeds,
        n_iterations=int(n_iterations),
        n_steps=int(n_steps),
        n_envs=int(n_envs),
        labels=labels,
        config=stable_identity(config),
        hidden=hidden,
        env_kwargs=dict(env_kwargs),
        inits=[state_digest(s) for s in states],
        device=str(th.device(device)),
    )


def _capture(
    iteration: int,
    elapsed: float,
    net: StackedActorCritic,
    optimizer: StackedAdam,
    collector: RolloutCollector,
    minibatch_rngs: Sequence[np.random.Generator],
    rows: list[list[dict[str, Any]]],
    labels: list[dict[str, Any]],
) -> EngineState:
    """The batch at the end of ``iteration``: what a checkpoint saves (copies, so later steps do not change it)."""
    world = collector.world
    arrays = {
        **learner_arrays(net, optimizer),
        "collector.state": collector.state.copy(),
        "collector.episode_starts": collector.episode_starts.copy(),
        **world_arrays(world),
    }
    generators = generator_states(environment=collector.generators, minibatches=minibatch_rngs)
    return EngineState(iteration, elapsed, arrays, generators, rows, labels)


def _restore(
    saved: EngineState,
    net: StackedActorCritic,
    optimizer: StackedAdam,
    collector: RolloutCollector,
    minibatch_rngs: Sequence[np.random.Generator],
) -> None:
    """Put a checkpoint's state into the batch (the tensors in place: the networks' leaves are views of them)."""
    a, world = saved.arrays, collector.world
    restore_learners(a, net, optimizer)
    collector.state, collector.episode_starts = a["collector.state"], a["collector.episode_starts"]
    restore_world(a, world)
    restore_generators(saved, environment=collector.generators, minibatches=minibatch_rngs)


def _check_settings(
    n_runs: int,
    domain: str,
    n_iterations: int,
    n_steps: int,
    n_envs: int,
    log_interval: int,
    ppo_kwargs: Mapping[str, Any] | None,
    methods: Sequence[str | None] | None,
    save_paths: Sequence[Any] | None,
) -> PPOConfig:
    """Validate :func:`adapt_batch`'s settings (``ValueError`` naming the value); return the PPO configuration."""
    if domain not in ("source", "target"):
        raise ValueError(f"unknown domain {domain!r}; expected one of ['source', 'target']")
    for name, value in (
        ("n_iterations", n_iterations),
        ("n_steps", n_steps),
        ("n_envs", n_envs),
        ("log_interval", log_interval),
    ):
        check_positive(name, value)
    if ppo_kwargs and "n_steps" in ppo_kwargs:
        raise ValueError(f"set n_steps through adapt_batch(n_steps=...), not ppo_kwargs (got {ppo_kwargs['n_steps']!r})")
    if methods is not None and len(methods) != n_runs:
        raise ValueError(f"methods must hold one label per run ({n_runs}), got {len(methods)}")
    if save_paths is not None and len(save_paths) != n_runs:
        raise ValueError(f"save_paths must hold one path per run ({n_runs}), got {len(save_paths)}")
    return PPOConfig.from_kwargs({**TABLE2_PPO_KWARGS, **(ppo_kwargs or {}), "n_steps": int(n_steps)})


def _row(
    iteration: int,
    timesteps: int,
    returns: np.ndarray,
    lengths: np.ndarray,
    success: np.ndarray | None,
    wall: float,
    labels: Mapping[str, Any],
) -> dict[str, Any]:
    """One learning-curve row, as :class:`cfb_sb3.LearningCurveCallback` records it (``success=None``: none reported)."""
    n = int(returns.size)
    return dict(
        iteration=iteration,
        timesteps=timesteps,
        ep_rew_mean=float(np.mean(returns)) if n else np.nan,
        ep_len_mean=float(np.mean(lengths)) if n else np.nan,
        success_rate=float(np.mean(success)) if n and success is not None else np.nan,
        n_episodes=n,
        wall_time=wall,
        **labels,
    )


def _progress(it: int, n_iterations: int, rows: list[list[dict[str, Any]]], t0: float) -> None:
    last = [r[-1] for r in rows]
    returns = np.array([r["ep_rew_mean"] for r in last], dtype=np.float64)
    success = np.array([r["success_rate"] for r in last], dtype=np.float64)
    elapsed = time.perf_counter() - t0
    mean_ret = float(np.nanmean(returns)) if np.isfinite(returns).any() else float("nan")
    mean_succ = float(np.nanmean(success)) if np.isfinite(success).any() else float("nan")
    print(
        f"adapt_batch: iteration {it}/{n_iterations}, {len(rows)} runs, mean ep_rew_mean {mean_ret:.3f}, "
        f"mean success_rate {mean_succ:.3f}, {elapsed:.1f} s ({elapsed / it:.3f} s per iteration)",
        flush=True,
    )
