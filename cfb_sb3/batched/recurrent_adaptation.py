"""K RL² adaptation runs at once: the experiment runner's RL² adaptation (``adapt(..., algo="recurrent_ppo")`` in
``make_rl2_adaptation_env`` trials) batched over runs.

A run is ``(init, task, seed)``; the runs of a batch share the env family, the domain and every
hyperparameter.  Each run gets what the SB3 engine gives it: its initialisation (a meta-trained RL² policy, or
sb3-contrib's own random one for ``init=None``, drawn as ``RecurrentPPO(..., seed=seed)`` draws it), a fresh
Adam, trials of ``episodes_per_trial`` inner episodes of its task's true model (the LSTM state carried across a
trial's inner episodes and reset between trials), sb3-contrib's RecurrentPPO update per learner
(:mod:`cfb_sb3.batched.recurrent_ppo`; Adam is :class:`~cfb_sb3.batched.fused_optim.FusedStackedAdam`), and a
learning curve with :func:`cfb_sb3.adapt`'s columns and dtypes whose returns are those of the *inner* episodes,
as ``cfb_sb3.experiments.methods._adapt_rl2`` reports them:
``ep_rew_mean`` / ``ep_len_mean`` / ``success_rate`` over the inner episodes that ended in the iteration
(``InnerEpisodeCallback``), ``n_episodes`` the trials that ended in it (``LearningCurveCallback`` over SB3's
``Monitor``).

Reproducibility: every run draws from its own generators (``numpy.random.SeedSequence(seed).spawn(2)``: the
environment and actions, and the epochs' split indices) and every batched operation treats learners
independently, so a run's curve does not depend on which other runs share its batch; with the same inputs the
curves are the same bytes except ``wall_time``.  The random streams are not sb3-contrib's.

Checkpoints: with a :class:`~cfb_sb3.batched.checkpoint.BatchCheckpoint` the batch saves its whole state (the
trials mid-way and the LSTM states included) every few iterations and a rerun resumes from it, to the same curves.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
import torch as th
from stable_baselines3.common.torch_layers import FlattenExtractor

from cfb_sb3 import LearningCurveCallback, compile_task
from cfb_sb3.batched._compat import check_positive, default_method_label, load_init
from cfb_sb3.batched._compat_rl2 import TABLE3_POLICY_KWARGS, TABLE3_PPO_KWARGS
from cfb_sb3.batched.adaptation import _progress, _row
from cfb_sb3.batched.config import check_runs
from cfb_sb3.batched.checkpoint import (
    BatchCheckpoint,
    EngineState,
    active_checkpoint,
    engine_identity,
    generator_states,
    learner_arrays,
    restore_generators,
    restore_learners,
    resume,
    stable_identity,
    state_digest,
)
from cfb_sb3.batched.config import PPOConfig
from cfb_sb3.batched.fused_optim import FusedStackedAdam
from cfb_sb3.batched.recurrent_export import export_recurrent_ppo
from cfb_sb3.batched.recurrent_policy import StackedRecurrentActorCritic, recurrent_initial_state
from cfb_sb3.batched.recurrent_ppo import recurrent_ppo_train
from cfb_sb3.batched.recurrent_rollout import TrialRolloutCollector
from cfb_sb3.batched.trial_world import BatchedTrialWorld, trial_observation_space

__all__ = ["adapt_rl2_batch", "recurrent_architecture"]

#: the values of sb3-contrib's recurrent ``policy_kwargs`` that the engine implements (beyond the sizes)
_FIXED = dict(
    activation_fn=th.nn.Tanh,
    features_extractor_class=FlattenExtractor,
    share_features_extractor=True,
    n_lstm_layers=1,
    shared_lstm=False,
    enable_critic_lstm=True,
)


def recurrent_architecture(policy_kwargs: Mapping[str, Any]) -> tuple[list[int], int]:
    """``(hidden sizes, LSTM units)`` of an ``MlpLstmPolicy`` ``policy_kwargs`` the engine can stack; else ``ValueError``.

    Supported: sb3-contrib's ``MlpLstmPolicy`` with a one-layer LSTM per net (``shared_lstm=False``,
    ``enable_critic_lstm=True``), a ``FlattenExtractor``, Tanh and equal actor / critic hidden sizes, e.g. Table 3's.

    :param policy_kwargs: sb3-contrib ``policy_kwargs``.
    """
    known = {*_FIXED, "net_arch", "lstm_hidden_size", "features_extractor_kwargs"}
    unknown = sorted(set(policy_kwargs) - known)
    if unknown:
        raise ValueError(
            f"the batched RecurrentPPO engine does not implement the policy_kwargs {unknown}; it supports {sorted(known)}"
        )
    for key, value in _FIXED.items():
        if key in policy_kwargs and policy_kwargs[key] != value:
            raise ValueError(f"the batched RecurrentPPO engine implements {key}={value!r}, got {policy_kwargs[key]!r}")
    if policy_kwargs.get("features_extractor_kwargs"):
        extra = policy_kwargs["features_extractor_kwargs"]
        raise ValueError(f"the batched RecurrentPPO engine takes no features_extractor_kwargs, got {extra!r}")
    units = policy_kwargs.get("lstm_hidden_size", 256)
    if isinstance(units, bool) or not isinstance(units, int | np.integer) or units < 1:
        raise ValueError(f"lstm_hidden_size must be a positive integer, got {units!r}")
    arch = policy_kwargs.get("net_arch", dict(pi=[64, 64], vf=[64, 64]))
    if isinstance(arch, Mapping):
        pi, vf = list(arch.get("pi", [])), list(arch.get("vf", []))
        if pi != vf or not pi:
            raise ValueError(f"the batched engine needs the same non-empty hidden sizes for pi and vf, got net_arch={arch!r}")
        return [int(h) for h in pi], int(units)
    if isinstance(arch, list | tuple) and arch and all(isinstance(h, int) for h in arch):
        return [int(h) for h in arch], int(units)
    raise ValueError(f"net_arch must be dict(pi=H, vf=H) or a list of layer sizes, got {arch!r}")


def _resolve_inits(
    inits: Sequence[Any], policy_kwargs: Mapping[str, Any] | None
) -> tuple[list[dict[str, th.Tensor] | None], dict[str, Any], tuple[list[int], int]]:
    states, kwargs_list, archs = [], [], []
    for i, init in enumerate(inits):
        state, init_kwargs, init_class = load_init(init)
        if init_class is not None and "Recurrent" not in init_class:
            raise ValueError(f"run {i}: meta-initialisation is a {init_class}; RL² adaptation needs a recurrent policy")
        kwargs = policy_kwargs
        if kwargs is None:
            kwargs = TABLE3_POLICY_KWARGS if init_kwargs is None else init_kwargs
        kwargs = {k: v for k, v in kwargs.items() if k not in ("observation_space", "action_space")}
        states.append(state)
        kwargs_list.append(kwargs)
        archs.append(recurrent_architecture(kwargs))
    if any(a != archs[0] for a in archs):
        raise ValueError(f"the runs of a batch must share one architecture, got (hidden layers, LSTM units) {archs}")
    return states, kwargs_list[0], archs[0]


def _check_settings(
    n_runs: int,
    domain: str,
    values: Mapping[str, Any],
    ppo_kwargs: Mapping[str, Any] | None,
    methods: Sequence[str | None] | None,
    save_paths: Sequence[Any] | None,
    env_kwargs: Mapping[str, Any],
) -> PPOConfig:
    if domain not in ("source", "target"):
        raise ValueError(f"unknown domain {domain!r}; expected one of ['source', 'target']")
    for name, value in values.items():
        check_positive(name, value)
    if ppo_kwargs and "n_steps" in ppo_kwargs:
        raise ValueError(f"set n_steps through adapt_rl2_batch(n_steps=...), not ppo_kwargs (got {ppo_kwargs['n_steps']!r})")
    if methods is not None and len(methods) != n_runs:
        raise ValueError(f"methods must hold one label per run ({n_runs}), got {len(methods)}")
    if save_paths is not None and len(save_paths) != n_runs:
        raise ValueError(f"save_paths must hold one path per run ({n_runs}), got {len(save_paths)}")
    for key in ("task", "domain", "max_steps"):
        if key in env_kwargs:
            raise ValueError(f"pass {key!r} as adapt_rl2_batch()'s own argument, not in env_kwargs (got {env_kwargs[key]!r})")
    return PPOConfig.from_kwargs({**TABLE3_PPO_KWARGS, **(ppo_kwargs or {}), "n_steps": int(values["n_steps"])})


def adapt_rl2_batch(
    inits: Sequence[Any],
    env_id: str,
    tasks: Sequence[int],
    seeds: Sequence[int],
    n_iterations: int = 4000,
    *,
    domain: str = "target",
    n_steps: int = 512,
    n_envs: int = 1,
    episodes_per_trial: int = 2,
    max_steps: int = 128,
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
    """Adapt K RL² meta-initialisations to their tasks with RecurrentPPO at once; one learning curve per run.

    Run ``i`` is the runner's RL² adaptation (``_adapt_rl2``: ``adapt(inits[i], env_id, tasks[i],
    seed=seeds[i], algo="recurrent_ppo", env=make_rl2_adaptation_env(task's CMDP, ...))`` with the curve's
    returns read from the inner episodes), batched.

    :param inits: one meta-initialisation per run (anything :func:`cfb_sb3.adaptation.load_init` reads: ``None``
        for sb3-contrib's random initialisation, a ``state_dict``, a recurrent policy or model, a zip path).
    :param env_id: a registered Windy MiniGrid id (shared by the batch).
    :param tasks: one task index per run, into ``domain``'s task list.
    :param seeds: one non-negative seed per run.
    :param n_iterations: RecurrentPPO iterations (rows of each curve).
    :param domain: ``"target"`` or ``"source"``.
    :param n_steps: frames per iteration and copy (Table 3: 512).
    :param n_envs: trial envs per run (the runner's RL² adaptation uses 1).
    :param episodes_per_trial: inner episodes per trial (the runner's: 2).
    :param max_steps: inner time limit, also passed to the env (the runner's: 128).
    :param methods: ``method`` label per run (default :func:`cfb_sb3.adaptation.default_method_label` of its init).
    :param ppo_kwargs: overrides of Table 3's RecurrentPPO hyperparameters (not ``n_steps``).
    :param policy_kwargs: the architecture (default: each init's recorded one, else Table 3's); see
        :func:`recurrent_architecture`.
    :param env_kwargs: extra env constructor arguments (``confounding``, ...; not ``max_steps``).
    :param save_paths: one path per run: save its final policy (and Adam state) as a RecurrentPPO zip there.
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
    env_kwargs = dict(env_kwargs or {})
    sizes = dict(
        n_iterations=n_iterations,
        n_steps=n_steps,
        n_envs=n_envs,
        episodes_per_trial=episodes_per_trial,
        max_steps=max_steps,
        log_interval=log_interval,
    )
    config = _check_settings(n_runs, domain, sizes, ppo_kwargs, methods, save_paths, env_kwargs)
    states, arch_kwargs, (hidden, units) = _resolve_inits(inits_l, policy_kwargs)
    cmdps = [compile_task(env_id, t, domain=domain, max_steps=int(max_steps), **env_kwargs) for t in tasks_l]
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
        world = BatchedTrialWorld(cmdps, int(n_envs), episodes_per_trial=int(episodes_per_trial), max_steps=int(max_steps))
        net = StackedRecurrentActorCritic(n_runs, world.obs_dim, world.n_actions, hidden, units, device=device)
        space = _observation_space(world, cmdps)
        for k, state in enumerate(states):
            if state is None:
                state = recurrent_initial_state(space, world.n_actions, arch_kwargs, seeds_l[k])
            try:
                net.load_state_dict(k, state)
            except ValueError as exc:
                raise ValueError(f"run {k} (task {tasks_l[k]}, seed {seeds_l[k]}): meta-initialisation {exc}") from exc
        streams = [np.random.SeedSequence(s).spawn(2) for s in seeds_l]
        collector = TrialRolloutCollector(world, net, [np.random.default_rng(s[0]) for s in streams], config.gamma)
        split_rngs = [np.random.default_rng(s[1]) for s in streams]
        optimizer = FusedStackedAdam(net.params, eps=config.adam_eps)
        has_success = world.learner_has_success()
        rows: list[list[dict[str, Any]]] = [[] for _ in range(n_runs)]
        total = int(n_iterations) * int(n_steps) * int(n_envs)
        first, elapsed = 1, 0.0
        saved = resume(
            checkpoint,
            int(n_iterations),
            partial(_identity, env_id, domain, tasks_l, seeds_l, sizes, labels, config, arch_kwargs, env_kwargs, states, net),
            partial(_capture, 0, 0.0, net, optimizer, collector, split_rngs, rows, labels),
            partial(_restore, net=net, optimizer=optimizer, collector=collector, split_rngs=split_rngs),
        )
        if saved is not None:
            rows, first, elapsed = saved.rows, saved.iteration + 1, saved.elapsed
        t0 = time.perf_counter() - elapsed
        for it in range(first, int(n_iterations) + 1):
            rollout, episodes = collector.collect(int(n_steps))
            timesteps = it * int(n_steps) * int(n_envs)
            wall = time.perf_counter() - t0
            for k, (ret, length, success, trials) in enumerate(episodes.per_learner(int(n_envs), n_runs)):
                row = _row(it, timesteps, ret, length, success if has_success[k] else None, wall, labels[k])
                row["n_episodes"] = trials  # LearningCurveCallback counts Monitor's episodes: whole trials
                rows[k].append(row)
            progress = 1.0 - timesteps / total
            recurrent_ppo_train(net, optimizer, rollout, config, progress, generators=split_rngs, diagnostics=False)
            if verbose and (it % log_interval == 0 or it == n_iterations):
                _progress(it, int(n_iterations), rows, t0)
            if checkpoint is not None:
                now = time.perf_counter() - t0
                checkpoint.end_iteration(it, partial(_capture, it, now, net, optimizer, collector, split_rngs, rows, labels))
        if save_paths is not None:
            for k, path in enumerate(save_paths):
                export_recurrent_ppo(
                    net,
                    k,
                    path,
                    cmdps[k],
                    ppo_kwargs={**(ppo_kwargs or {}), "n_steps": int(n_steps)},
                    policy_kwargs=arch_kwargs,
                    episodes_per_trial=int(episodes_per_trial),
                    max_steps=int(max_steps),
                    optimizer=optimizer,
                )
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
    sizes: Mapping[str, int],
    labels: list[dict[str, Any]],
    config: PPOConfig,
    arch_kwargs: Mapping[str, Any],
    env_kwargs: Mapping[str, Any],
    states: Sequence[Mapping[str, th.Tensor] | None],
    net: StackedRecurrentActorCritic,
) -> dict[str, Any]:
    """The engine's half of a checkpoint's identity: everything the batch's curves depend on."""
    return engine_identity(
        "recurrent_ppo",
        env_id=str(env_id),
        domain=domain,
        tasks=tasks,
        seeds=seeds,
        sizes={k: int(v) for k, v in sizes.items() if k != "log_interval"},
        labels=labels,
        config=stable_identity(config),
        architecture=repr(dict(arch_kwargs)),
        env_kwargs=dict(env_kwargs),
        inits=[state_digest(s) for s in states],
        device=str(net.params.device),
        torch_recurrence=net.torch_recurrence,
    )


#: the trial worlds' per-copy state
_WORLD_ARRAYS = ("state", "inner_index", "inner_t", "inner_return", "inner_success")


def _capture(
    iteration: int,
    elapsed: float,
    net: StackedRecurrentActorCritic,
    optimizer: FusedStackedAdam,
    collector: TrialRolloutCollector,
    split_rngs: Sequence[np.random.Generator],
    rows: list[list[dict[str, Any]]],
    labels: list[dict[str, Any]],
) -> EngineState:
    """The batch at the end of ``iteration``: what a checkpoint saves (copies, so later steps do not change it)."""
    hidden, cell = collector.states
    arrays = {
        **learner_arrays(net, optimizer),
        "collector.obs": collector.obs.copy(),
        "collector.episode_starts": collector.episode_starts.copy(),
        "collector.lstm_hidden": hidden.copy(),
        "collector.lstm_cell": cell.copy(),
        **{f"world.{name}": getattr(collector.world, name).copy() for name in _WORLD_ARRAYS},
    }
    generators = generator_states(environment=collector.generators, minibatches=split_rngs)
    return EngineState(iteration, elapsed, arrays, generators, rows, labels)


def _restore(
    saved: EngineState,
    net: StackedRecurrentActorCritic,
    optimizer: FusedStackedAdam,
    collector: TrialRolloutCollector,
    split_rngs: Sequence[np.random.Generator],
) -> None:
    """Put a checkpoint's state into the batch (the tensors in place: the networks' leaves and numpy views share them)."""
    a = saved.arrays
    restore_learners(a, net, optimizer)
    collector.obs, collector.episode_starts = a["collector.obs"], a["collector.episode_starts"]
    collector.states = (a["collector.lstm_hidden"], a["collector.lstm_cell"])
    for name in _WORLD_ARRAYS:
        setattr(collector.world, name, a[f"world.{name}"])
    restore_generators(saved, environment=collector.generators, minibatches=split_rngs)


def _observation_space(world: BatchedTrialWorld, cmdps: Sequence[Any]) -> gym.spaces.Box:
    """``RL2TrialEnv``'s observation space over the tasks' observation tables."""
    low = min(float(np.min(c.obs_table)) for c in cmdps)
    high = max(float(np.max(c.obs_table)) for c in cmdps)
    return trial_observation_space(low, high, world.task_obs_dim, world.n_actions)
