"""Algorithm 3 (RL² / Causal-RL² meta-training) on the batched engine: K meta-trainings at once, as written.

Learner ``k`` meta-trains on its own source tasks as :class:`~cfb_sb3.rl2.RL2` does with ``draw="task"``: each
outer iteration draws a batch ``B`` of source tasks (every task once, in a fresh order, or ``meta_batch_size`` of
them); for each task of ``B`` in turn it draws a fresh world ``M̂_i`` from the task's source, starts new trials in
it in every copy (the LSTM state reset, as RecurrentPPO resets it where an episode starts), collects
``frames_per_iteration`` frames and makes one RecurrentPPO update (sb3-contrib's maths:
:func:`~cfb_sb3.batched.recurrent_ppo.recurrent_ppo_train`).  The K learners take their ``j``-th update of an
iteration together.  The trials are :class:`~cfb_sb3.rl2.RL2TrialEnv`'s (:class:`~cfb_sb3.batched.trial_world
.BatchedTrialWorld` steps the same rows); the random streams are the engine's own
(``SeedSequence(seed).spawn(3)``: trials, minibatch splits, task batches and world draws), the initial weights
sb3-contrib's for the seed.  The result is an :class:`~cfb_sb3.rl2.RL2` per learner with the trained weights and
Adam state: ``save`` writes the RecurrentPPO zip that the RL² adaptation reads.

Each update is tested against the SB3 path's pieces (the trial world against ``RL2TrialEnv``, the update against
sb3-contrib's); whole meta-trainings of the two have not yet been compared statistically (``docs/design.md``).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch as th

from cfb_sb3.batched._compat import check_positive
from cfb_sb3.batched._compat_rl2 import TABLE3_POLICY_KWARGS, TABLE3_PPO_KWARGS
from cfb_sb3.batched.config import PPOConfig
from cfb_sb3.batched.fused_optim import FusedStackedAdam
from cfb_sb3.batched.pretraining import _task_batch, check_task_schedule
from cfb_sb3.batched.recurrent_policy import StackedRecurrentActorCritic, recurrent_initial_state
from cfb_sb3.batched.recurrent_ppo import recurrent_ppo_train
from cfb_sb3.batched.recurrent_rollout import TrialRolloutCollector
from cfb_sb3.batched.trial_world import BatchedTrialWorld, trial_observation_space

__all__ = ["meta_train_rl2_batch"]


def meta_train_rl2_batch(
    sources: Sequence[Any],
    obs_tables: Sequence[Sequence[np.ndarray]],
    seeds: Sequence[int],
    n_iterations: int = 300,
    *,
    draw: str = "task",
    meta_batch_size: int | None = None,
    n_envs: int = 4,
    episodes_per_trial: int = 2,
    max_steps: int = 128,
    frames_per_iteration: int = 512,
    task_weights: Sequence[float] | None = None,
    success: Sequence[Sequence[np.ndarray | None] | None] | None = None,
    policy_kwargs: Mapping[str, Any] | None = None,
    device: str = "cpu",
    torch_threads: int | None = 1,
    verbose: int = 0,
    log_interval: int = 50,
    sequence_lstm: bool = False,
    **ppo_kwargs: Any,
) -> list[Any]:
    """Meta-train K RL² learners with Algorithm 3 (``draw="task"``) at once.

    :param sources: per learner, its source tasks' sources (what :class:`~cfb_sb3.rl2.RL2` takes); every learner
        has the same number of tasks, of one action count and observation size.
    :param obs_tables: per learner, one (S_task, obs_dim) observation table per source task.
    :param seeds: one seed per learner (its initial weights are ``RL2(..., seed=seed)``'s).
    :param n_iterations: outer iterations (Table 3: 300): ``n_iterations · |B|`` updates per learner.
    :param draw: ``"task"`` only (Algorithm 3 as written; the per-trial reading runs on SB3).
    :param meta_batch_size: tasks per iteration (``None``: every source task once, in a fresh order).
    :param n_envs: trial copies per learner, all in the update's world (RL2's default 4).
    :param episodes_per_trial: inner episodes per trial.
    :param max_steps: inner time limit (Table 3: 128).
    :param frames_per_iteration: frames per update over a learner's copies (512).
    :param task_weights: the batch draw's task probabilities (with ``meta_batch_size``; default uniform).
    :param success: per learner, an optional success mask per task.
    :param policy_kwargs: the architecture (default Table 3's).
    :param device: torch device of the networks.
    :param torch_threads: torch CPU threads during the run (restored afterwards); ``None`` leaves it.
    :param verbose: 1 prints a progress line every ``log_interval`` outer iterations.
    :param log_interval: outer iterations between progress lines.
    :param sequence_lstm: set on the returned :class:`~cfb_sb3.rl2.RL2` (for training it further on SB3); the engine
        has its own LSTM, so it does not change this training.
    :param ppo_kwargs: RecurrentPPO arguments overriding Table 3's.
    :return: the K trained :class:`~cfb_sb3.rl2.RL2` (their ``history``: one row per update).
    """
    from cfb_sb3.batched.pretraining import _Learners
    from cfb_sb3.core.checks import check_task_weights
    from cfb_sb3.core.sparse_model import SparseTabularModel

    if draw != "task":
        raise ValueError(f"the batched engine runs Algorithm 3 as written (draw='task'), got draw={draw!r}")
    if not isinstance(sequence_lstm, bool):
        raise ValueError(f"sequence_lstm must be True or False, got {sequence_lstm!r}")
    check_task_schedule(meta_batch_size, task_weights)
    for name, value in (("n_iterations", n_iterations), ("n_envs", n_envs), ("frames_per_iteration", frames_per_iteration)):
        check_positive(name, value)
    if frames_per_iteration % n_envs:
        raise ValueError(f"frames_per_iteration must be a positive multiple of n_envs={n_envs}, got {frames_per_iteration}")
    if "n_steps" in ppo_kwargs:
        raise ValueError(f"pass frames_per_iteration instead of n_steps (got n_steps={ppo_kwargs['n_steps']!r})")
    n_steps = frames_per_iteration // n_envs
    config = PPOConfig.from_kwargs({**TABLE3_PPO_KWARGS, **ppo_kwargs, "n_steps": n_steps})
    learners = _Learners(sources, obs_tables, seeds, success, max_steps)
    n_k, n_t = len(learners.seeds), learners.n_tasks
    weights = check_task_weights(task_weights, n_t) if meta_batch_size is not None else None
    arch = {**TABLE3_POLICY_KWARGS, **(policy_kwargs or {})}
    from cfb_sb3.batched.recurrent_adaptation import recurrent_architecture

    hidden, units = recurrent_architecture(arch)
    tables = [[np.asarray(t, dtype=np.float32) for t in tabs] for tabs in obs_tables]
    space = _observation_space(tables, learners.obs_dim, learners.n_actions)
    old_threads = th.get_num_threads()
    if torch_threads is not None:
        th.set_num_threads(check_positive("torch_threads", torch_threads))
    try:
        net = StackedRecurrentActorCritic(n_k, space.shape[0], learners.n_actions, hidden, units, device=device)
        for k, seed in enumerate(learners.seeds):
            net.load_state_dict(k, recurrent_initial_state(space, learners.n_actions, arch, seed))
        streams = [np.random.SeedSequence(s).spawn(3) for s in learners.seeds]
        trial_rngs = [np.random.default_rng(s[0]) for s in streams]
        split_rngs = [np.random.default_rng(s[1]) for s in streams]
        world_rngs = [np.random.default_rng(s[2]) for s in streams]
        optimizer = FusedStackedAdam(net.params, eps=config.adam_eps)
        batches = [
            [_task_batch(world_rngs[k], n_t, meta_batch_size, weights) for _ in range(n_iterations)] for k in range(n_k)
        ]
        per_iteration = len(batches[0][0])
        total = n_iterations * per_iteration * frames_per_iteration
        histories: list[list[dict[str, float]]] = [[] for _ in range(n_k)]
        t0, update = time.perf_counter(), 0
        epochs = np.zeros(n_k, dtype=np.int64)  # sb3-contrib's _n_updates: epochs begun, per learner
        per_epoch = -(-frames_per_iteration // config.batch_size)
        for it in range(n_iterations):  # while not done do
            for j in range(per_iteration):  # for all task M_i in B do (the K learners' j-th tasks together)
                tasks = [int(batches[k][it][j]) for k in range(n_k)]
                # Sample a new environment M̂_i from the posterior p(M | D_obs^i)
                drawn = [learners.envs[k].draw_world(t, world_rngs[k]) for k, t in enumerate(tasks)]
                models = [m.to_dense() if isinstance(m, SparseTabularModel) else m for m in drawn]
                world = BatchedTrialWorld(
                    models,
                    n_envs,
                    episodes_per_trial=episodes_per_trial,
                    max_steps=max_steps,
                    obs_tables=[tables[k][t] for k, t in enumerate(tasks)],
                    success=[learners.masks[k][t] for k, t in enumerate(tasks)],
                )
                # Initialize RNN hidden state h; sample D̂_exp^i and update h using π(· | ·; θ) in M̂_i
                collector = TrialRolloutCollector(world, net, trial_rngs, config.gamma)
                rollout, episodes = collector.collect(n_steps)
                update += 1
                frames = update * frames_per_iteration
                has_success, indices = world.learner_has_success(), episodes.indices_per_learner(n_envs, n_k)
                for k, (ret, length, succ, _) in enumerate(episodes.per_learner(n_envs, n_k)):
                    row = _history_row(update, frames, ret, length, succ if has_success[k] else None, indices[k])
                    histories[k].append(row)
                # ∇_θ J_i(θ, D̂_exp^i) and θ ← θ + α ∇_θ J_i (one RecurrentPPO update)
                progress = 1.0 - frames / total
                stats = recurrent_ppo_train(
                    net, optimizer, rollout, config, progress, generators=split_rngs, diagnostics=False
                )
                epochs += -(-stats.n_steps // per_epoch)
            if verbose and ((it + 1) % log_interval == 0 or it + 1 == n_iterations):
                mean = np.nanmean([h[-1]["inner_ep_rew_mean"] for h in histories])
                done = f"iteration {it + 1}/{n_iterations} ({update} updates)"
                print(f"meta_train_rl2_batch: {done}, inner return {mean:+.3f}, {time.perf_counter() - t0:.0f} s", flush=True)
        settings = dict(
            meta_batch_size=meta_batch_size,
            n_envs=n_envs,
            episodes_per_trial=episodes_per_trial,
            max_steps=max_steps,
            frames_per_iteration=frames_per_iteration,
            task_weights=task_weights,
            verbose=verbose,
            device=device,
            sequence_lstm=sequence_lstm,
        )
        models_out = [
            _to_rl2(net, optimizer, k, learners, obs_tables[k], settings, arch, ppo_kwargs, histories[k], (total, epochs[k]))
            for k in range(n_k)
        ]
    finally:
        th.set_num_threads(old_threads)
    return models_out


def _history_row(
    update: int,
    timesteps: int,
    returns: np.ndarray,
    lengths: np.ndarray,
    success: np.ndarray | None,
    index: np.ndarray,
) -> dict[str, float]:
    """One update's row of :attr:`RL2.history`, with :class:`~cfb_sb3.rl2.InnerEpisodeCallback`'s keys (the inner
    episodes that ended in the update's rollout; ``inner_ep_rew_mean_<k>`` per index ``k`` within the trial)."""
    n = int(returns.size)
    row = dict(
        iteration=float(update),
        timesteps=float(timesteps),
        inner_ep_rew_mean=float(np.mean(returns)) if n else float("nan"),
        inner_ep_len_mean=float(np.mean(lengths)) if n else float("nan"),
        inner_episodes=float(n),
    )
    for k in sorted(set(index.tolist())):
        row[f"inner_ep_rew_mean_{k}"] = float(np.mean(returns[index == k]))
    if success is not None and n:
        row["inner_success_rate"] = float(np.mean(success))
    return row


def _observation_space(tables: list[list[np.ndarray]], obs_dim: int, n_actions: int) -> Any:
    """``RL2TrialEnv``'s observation space over every source world's observation table."""
    low = min(float(t.min()) for tabs in tables for t in tabs)
    high = max(float(t.max()) for tabs in tables for t in tabs)
    return trial_observation_space(low, high, obs_dim, n_actions)


def _to_rl2(
    net: StackedRecurrentActorCritic,
    optimizer: FusedStackedAdam,
    k: int,
    learners: Any,
    obs_tables: Sequence[np.ndarray],
    settings: Mapping[str, Any],
    arch: Mapping[str, Any],
    ppo_kwargs: Mapping[str, Any],
    history: list[dict[str, float]],
    counters: tuple[int, int],
) -> Any:
    """Learner ``k`` as the :class:`RL2` that ``RL2(sources, obs_tables, seed=...)`` builds, with the trained weights,
    Adam state, counters (frames, epochs) and history."""
    from cfb_sb3.batched.export import _copy_adam, set_counters
    from cfb_sb3.rl2 import RL2

    masks = learners.masks[k]
    with th.random.fork_rng(devices=[]):  # the throwaway initial weights leave the caller's torch stream alone
        model = RL2(
            learners.sources[k],
            list(obs_tables),
            seed=learners.seeds[k],
            success=None if all(m is None for m in masks) else masks,
            policy_kwargs=dict(arch),
            **settings,
            **ppo_kwargs,
        )
    model.model.policy.load_state_dict(net.state_dict(k))
    _copy_adam(net, optimizer, k, model.model)
    set_counters(model.model, *counters)
    model.inner_stats.history.extend(history)
    return model
