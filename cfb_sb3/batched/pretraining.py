"""Algorithm 2 (pretrained PPO) on the batched engine: K pretrainings at once, each as the paper writes it.

Learner ``k`` pretrains on its own source tasks (its ``sources[k]``: posterior samplers, naive models, the true
models, ...) as :class:`~cfb_sb3.pretrained_ppo.algorithm.PretrainedPPO` does with ``draw="task"``: each outer
iteration draws a batch ``B`` of source tasks (every task once, in a fresh order, or ``meta_batch_size`` of
them), and for each task of ``B`` in turn draws a fresh world ``M̂_i ~ p(M | D_obs^i)``, starts new episodes in
it, samples ``n_steps`` frames per copy with the current policy and makes one PPO update (SB3's maths:
:func:`~cfb_sb3.batched.ppo.ppo_train`).  The K learners take their ``j``-th update of an iteration together:
one batched rollout, one batched update.

A learner's worlds are stepped as :class:`~cfb_sb3.tabular_envs.posterior_vec_env.PosteriorVecEnv` steps them
(each row's successors by inverse CDF, the transition's reward, episodes ending on entering a terminal state or
after ``max_steps`` steps, truncation bootstrapped as SB3 does).  The random streams are the engine's own
(``SeedSequence(seed).spawn(3)``: environment, minibatches, task batches and world draws), so a learner's
pretraining is not the SB3 path's for the same seed, only distributed as it; its initial weights are SB3's for
that seed.  Each learner's curve has one row per update; the result is a
:class:`~cfb_sb3.pretrained_ppo.algorithm.PretrainedPPO` per learner with the trained weights and Adam state, so
``save``, ``PPO.load`` and a further ``learn`` (on SB3) work as after :func:`~cfb_sb3.pretrained_ppo.pretrain_ppo`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import torch as th

from cfb_sb3.batched._compat import TABLE2_POLICY_KWARGS, TABLE2_PPO_KWARGS, check_positive
from cfb_sb3.batched.config import PPOConfig
from cfb_sb3.batched.optim import StackedAdam
from cfb_sb3.batched.policy import StackedActorCritic, sb3_initial_state
from cfb_sb3.batched.ppo import ppo_train
from cfb_sb3.batched.rollout import RolloutCollector
from cfb_sb3.batched.world import BatchedTabularWorld

__all__ = ["pretrain_ppo_batch"]


class SourceWorlds(BatchedTabularWorld):
    """K learners' current worlds (each a :class:`~cfb_sb3.TabularModel` or sparse model set from outside),
    ``n_envs`` copies each, with :class:`BatchedTabularWorld`'s stepping.

    Learner ``k``'s slot holds the rows of its current world, padded to ``n_states`` states and to the widest
    row's successor count seen so far.

    :param n_learners: K.
    :param n_states: the largest state count of any source task.
    :param n_actions: actions.
    :param n_envs: copies per learner.
    :param max_steps: the episode time limit.
    """

    def __init__(self, n_learners: int, n_states: int, n_actions: int, n_envs: int, max_steps: int) -> None:
        self.n_learners, self.n_envs, self.n_actions, self.n_states = n_learners, n_envs, n_actions, n_states
        self.worlds = []
        self._n_u = 1
        rows = n_learners * n_states * n_actions
        self._succ = np.zeros(rows, dtype=np.int64)
        self._rew = np.zeros(rows)
        self._cdf = np.ones((rows, 1))
        self._terminal = np.zeros(n_learners * n_states, dtype=bool)
        self._success = np.zeros(n_learners * n_states, dtype=bool)
        self._init_cdf = np.ones((n_learners, n_states))
        self.has_success = np.zeros(n_learners, dtype=bool)
        self.task_of = np.arange(n_learners, dtype=np.int64)
        self._copy_task = np.repeat(self.task_of, n_envs)
        self._state_off = self._copy_task * n_states
        n = n_learners * n_envs
        self._max_steps = np.full(n, int(max_steps), dtype=np.int64)
        self.state = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self.returns = np.zeros(n)

    def _widen(self, width: int) -> None:
        rows = self._cdf.shape[0]
        succ, rew, cdf = np.zeros((rows, width), dtype=np.int64), np.zeros((rows, width)), np.ones((rows, width))
        n_u = self._n_u
        succ[:, :n_u], rew[:, :n_u], cdf[:, :n_u] = self._succ.reshape(rows, n_u), self._rew.reshape(rows, n_u), self._cdf
        self._succ, self._rew, self._cdf, self._n_u = succ.reshape(-1), rew.reshape(-1), cdf, width

    def set_world(self, k: int, model: Any, success: np.ndarray | None) -> None:
        """Put learner ``k``'s copies in ``model`` (a ``TabularModel`` or ``SparseTabularModel``); ``success``: its
        task's success mask or ``None``.  Call :meth:`reset` (or the collector's ``restart``) next."""
        from cfb_sb3.core.sparse_model import inverse_cdf_rows
        from cfb_sb3.tabular_envs.tabular_vec_env import _initial_cdf

        succ, cdf, rew = inverse_cdf_rows(model)  # PosteriorVecEnv's rows of the model
        if succ.shape[1] > self._n_u:
            self._widen(succ.shape[1])
        n_s, n_x, n_u, width = model.n_states, self.n_actions, self._n_u, succ.shape[1]
        lo, hi = k * self.n_states * n_x, (k * self.n_states + n_s) * n_x
        end = (k + 1) * self.n_states * n_x
        succ_rows, rew_rows = self._succ.reshape(-1, n_u), self._rew.reshape(-1, n_u)
        succ_rows[lo:end], rew_rows[lo:end], self._cdf[lo:end] = 0, 0.0, 1.0
        succ_rows[lo:hi, :width], rew_rows[lo:hi, :width], self._cdf[lo:hi, :width] = succ, rew, cdf
        base = k * self.n_states
        self._terminal[base : base + self.n_states] = False
        self._terminal[base : base + n_s] = model.terminal
        self._success[base : base + self.n_states] = False
        if success is not None:
            self._success[base : base + n_s] = np.asarray(success, dtype=bool)
        self.has_success[k] = success is not None
        self._init_cdf[k] = _initial_cdf(model.initial, self.n_states)


class _Learners:
    """The K learners' inputs, checked: their sources, the SB3 path's env of each (which checks the sources against
    the tables and draws the worlds), their observation tables padded to ``(K, tasks, S, obs_dim)`` and masks."""

    def __init__(
        self,
        sources: Sequence[Any],
        obs_tables: Sequence[Sequence[np.ndarray]],
        seeds: Sequence[int],
        success: Sequence[Sequence[np.ndarray | None] | None] | None,
        max_steps: int,
    ) -> None:
        from cfb_sb3.pretrained_ppo.algorithm import TaskWorldVecEnv, as_sources

        self.seeds = [int(s) for s in seeds]
        n_k = len(self.seeds)
        if n_k < 1 or len(sources) != n_k or len(obs_tables) != n_k:
            raise ValueError(
                f"give one entry of sources and obs_tables per seed ({n_k}), got {len(sources)} and {len(obs_tables)}"
            )
        if success is not None and len(success) != n_k:
            raise ValueError(f"success must hold one entry per learner ({n_k}), got {len(success)}")
        self.sources = [as_sources(s) for s in sources]
        n_tasks = {len(s) for s in self.sources}
        if len(n_tasks) != 1:
            raise ValueError(f"every learner must have the same number of source tasks, got {sorted(n_tasks)}")
        self.n_tasks = n_t = n_tasks.pop()
        masks = [None if success is None else _task_masks(success[k], obs_tables[k]) for k in range(n_k)]
        self.envs = [
            TaskWorldVecEnv(
                self.sources[k], 1, obs_tables=list(obs_tables[k]), max_steps=max_steps, seed=self.seeds[k], success=masks[k]
            )
            for k in range(n_k)
        ]
        obs_dims = {np.asarray(t).shape[1] for tabs in obs_tables for t in tabs}
        n_actions = {int(e.action_space.n) for e in self.envs}  # type: ignore[attr-defined]
        if len(obs_dims) != 1 or len(n_actions) != 1:
            raise ValueError(
                f"the learners' tasks must share one observation size and action count, got {obs_dims}, {n_actions}"
            )
        self.obs_dim, self.n_actions = obs_dims.pop(), n_actions.pop()
        self.n_states = max(np.asarray(t).shape[0] for tabs in obs_tables for t in tabs)
        self.obs = np.zeros((n_k, n_t, self.n_states, self.obs_dim), dtype=np.float32)
        for k, tabs in enumerate(obs_tables):
            for t, table in enumerate(tabs):
                self.obs[k, t, : np.asarray(table).shape[0]] = np.asarray(table, dtype=np.float32)
        self.masks: list[list[np.ndarray | None]] = [[None] * n_t if m is None else m for m in masks]


def _task_masks(mask: Any, tables: Sequence[np.ndarray]) -> list[np.ndarray | None] | None:
    """One learner's success masks, one per task, as the SB3 envs read them: ``None``; one ``(S,)`` mask shared by
    every task; or one entry per task, where a task without a mask beside tasks with one never succeeds (its mask
    is all False, as :class:`~cfb_sb3.tabular_envs.tabular_vec_env.TabularVecEnv` builds it)."""
    if mask is None:
        return None
    if isinstance(mask, np.ndarray) and mask.ndim == 1:
        return [np.asarray(mask, dtype=bool)] * len(tables)
    entries = list(mask)
    if all(m is None for m in entries):
        return None
    return [
        np.zeros(np.asarray(t).shape[0], dtype=bool) if m is None else np.asarray(m, dtype=bool)
        for m, t in zip(entries, tables, strict=False)
    ]


def check_task_schedule(meta_batch_size: int | None, task_weights: Sequence[float] | None) -> None:
    """Algorithm 2/3's batch arguments, checked before any training (as ``PretrainedPPO`` and ``RL2`` check them)."""
    if meta_batch_size is not None:
        check_positive("meta_batch_size", meta_batch_size)
    elif task_weights is not None:
        raise ValueError(
            f"task_weights={list(task_weights)!r} need meta_batch_size with draw='task' "
            "(without it every iteration visits every source task once)"
        )


def _task_batch(rng: np.random.Generator, n_tasks: int, meta_batch_size: int | None, weights: np.ndarray | None) -> np.ndarray:
    """Algorithm 2's batch ``B`` (as :meth:`PretrainedPPO._task_batch` draws it)."""
    if meta_batch_size is None:
        return rng.permutation(n_tasks)
    return rng.choice(n_tasks, size=meta_batch_size, replace=meta_batch_size > n_tasks, p=weights)


def pretrain_ppo_batch(
    sources: Sequence[Any],
    obs_tables: Sequence[Sequence[np.ndarray]],
    seeds: Sequence[int],
    *,
    n_iterations: int = 300,
    draw: str = "task",
    meta_batch_size: int | None = None,
    max_steps: int = 512,
    n_envs: int = 1,
    n_steps: int = 512,
    policy_kwargs: Mapping[str, Any] | None = None,
    ppo_kwargs: Mapping[str, Any] | None = None,
    task_weights: Sequence[float] | None = None,
    success: Sequence[Sequence[np.ndarray | None] | None] | None = None,
    device: str = "cpu",
    torch_threads: int | None = 1,
    verbose: int = 0,
    log_interval: int = 50,
) -> tuple[list[Any], list[pd.DataFrame]]:
    """Pretrain K learners with Algorithm 2 (``draw="task"``) at once; each learner's model and curve.

    :param sources: per learner, its source tasks' sources (anything
        :func:`~cfb_sb3.pretrained_ppo.pretrain_ppo` takes as ``sources``); every learner has the same number of
        tasks, of the same action count and observation size.
    :param obs_tables: per learner, one (S_task, obs_dim) observation table per source task.
    :param seeds: one seed per learner (its initial weights are SB3's ``PPO(seed=seed)``'s).
    :param n_iterations: outer iterations (Table 2: 300): ``n_iterations · |B|`` updates per learner.
    :param draw: ``"task"`` only (Algorithm 2 as written; the per-episode reading runs on SB3).
    :param meta_batch_size: tasks per iteration (``None``: every source task once, in a fresh order).
    :param max_steps: episode time limit in the drawn worlds (Table 2: 512).
    :param n_envs: copies per learner, all in the update's world.
    :param n_steps: frames per rollout and copy.
    :param policy_kwargs: the architecture (default Table 2's; ``MlpPolicy`` with Tanh, equal actor and critic).
    :param ppo_kwargs: overrides of Table 2's PPO hyperparameters (SB3 names; not ``n_steps``).
    :param task_weights: the batch draw's task probabilities (with ``meta_batch_size``; default uniform).
    :param success: per learner, an optional success mask per task.
    :param device: torch device of the networks.
    :param torch_threads: torch CPU threads during the run (restored afterwards); ``None`` leaves it.
    :param verbose: 1 prints a progress line every ``log_interval`` outer iterations.
    :param log_interval: outer iterations between progress lines.
    :return: the K :class:`~cfb_sb3.pretrained_ppo.algorithm.PretrainedPPO` models (trained weights and Adam
        state, their sources attached) and the K curves (one row per update, ``pretrain_ppo``'s columns).
    """
    from cfb_sb3.batched.adaptation import hidden_layers
    from cfb_sb3.core.checks import check_task_weights

    n_iterations, n_envs, n_steps = (
        check_positive(n, v) for n, v in (("n_iterations", n_iterations), ("n_envs", n_envs), ("n_steps", n_steps))
    )
    check_positive("max_steps", max_steps)
    if ppo_kwargs and "n_steps" in ppo_kwargs:
        raise ValueError(
            f"set n_steps through pretrain_ppo_batch(n_steps=...), not ppo_kwargs (got {ppo_kwargs['n_steps']!r})"
        )
    config = PPOConfig.from_kwargs({**TABLE2_PPO_KWARGS, **(ppo_kwargs or {}), "n_steps": n_steps})
    if draw != "task":
        raise ValueError(f"the batched engine runs Algorithm 2 as written (draw='task'), got draw={draw!r}")
    check_task_schedule(meta_batch_size, task_weights)
    learners = _Learners(sources, obs_tables, seeds, success, max_steps)
    seeds_l, n_k, n_t = learners.seeds, len(learners.seeds), learners.n_tasks
    envs, padded, masks = learners.envs, learners.obs, learners.masks
    obs_dim, n_x, n_s = learners.obs_dim, learners.n_actions, learners.n_states
    weights = check_task_weights(task_weights, n_t) if meta_batch_size is not None else None
    hidden = hidden_layers(dict(policy_kwargs) if policy_kwargs is not None else TABLE2_POLICY_KWARGS)

    old_threads = th.get_num_threads()
    if torch_threads is not None:
        th.set_num_threads(check_positive("torch_threads", torch_threads))
    try:
        net = StackedActorCritic(n_k, obs_dim, n_x, hidden, device=device)
        for k, seed in enumerate(seeds_l):
            net.load_state_dict(k, sb3_initial_state(obs_dim, n_x, hidden, seed))
        streams = [np.random.SeedSequence(s).spawn(3) for s in seeds_l]
        world = SourceWorlds(n_k, n_s, n_x, n_envs, max_steps)
        world_rngs = [np.random.default_rng(s[2]) for s in streams]
        minibatch_rngs = [np.random.default_rng(s[1]) for s in streams]
        env_rngs = [np.random.default_rng(s[0]) for s in streams]
        optimizer = StackedAdam(net.params, eps=config.adam_eps)
        collector: RolloutCollector | None = None
        batches = [
            [_task_batch(world_rngs[k], n_t, meta_batch_size, weights) for _ in range(n_iterations)] for k in range(n_k)
        ]
        per_iteration = len(batches[0][0])
        total = n_iterations * per_iteration * n_steps * n_envs
        rows: list[list[dict[str, Any]]] = [[] for _ in range(n_k)]
        t0, update = time.perf_counter(), 0
        epochs = np.zeros(n_k, dtype=np.int64)  # SB3's _n_updates: epochs begun, per learner
        per_epoch = -(-n_steps * n_envs // config.batch_size)
        for it in range(n_iterations):  # while not done do
            for j in range(per_iteration):  # for all task M_i in B do (the K learners' j-th tasks together)
                tasks = [int(batches[k][it][j]) for k in range(n_k)]
                for k, task in enumerate(tasks):
                    # Sample a new environment M̂_i from the posterior p(M | D_obs^i)
                    world.set_world(k, envs[k].draw_world(task, world_rngs[k]), masks[k][task])
                # new episodes in the new worlds, as PretrainedPPO resets its env before each rollout
                collector = RolloutCollector(world, env_rngs, config.gamma)
                obs = th.as_tensor(padded[np.arange(n_k), tasks], device=net.params.device)
                log_probs, values = net.tables(obs)
                # Sample experimental trajectories D̂_exp^i using π(· | ·; θ) in M̂_i
                rollout, episodes = collector.collect(log_probs.cpu().numpy(), values.cpu().numpy(), n_steps)
                update += 1
                timesteps = update * n_steps * n_envs
                wall = time.perf_counter() - t0
                for k, (ret, length, succ) in enumerate(episodes.per_learner(n_envs, n_k)):
                    rows[k].append(
                        _row(
                            update, timesteps, ret, length, succ if world.has_success[k] else None, wall, seeds_l[k], tasks[k]
                        )
                    )
                # Compute the gradient of J_i on D̂_exp^i; update θ (one PPO update: n_epochs over the rollout)
                stats = ppo_train(
                    net, optimizer, obs, rollout, config, 1.0 - timesteps / total, generators=minibatch_rngs, diagnostics=False
                )
                epochs += -(-stats.n_steps // per_epoch)
            if verbose and ((it + 1) % log_interval == 0 or it + 1 == n_iterations):
                mean = np.nanmean([r[-1]["ep_rew_mean"] for r in rows])
                done = f"iteration {it + 1}/{n_iterations} ({update} updates)"
                print(f"pretrain_ppo_batch: {done}, mean return {mean:+.3f}, {wall:.0f} s", flush=True)
        settings: dict[str, Any] = dict(meta_batch_size=meta_batch_size, max_steps=max_steps, n_envs=n_envs)
        settings.update(n_steps=n_steps, task_weights=task_weights, device=device)
        models = [
            _to_pretrained(net, optimizer, k, learners, obs_tables[k], settings, hidden, ppo_kwargs or {}, (total, epochs[k]))
            for k in range(n_k)
        ]
    finally:
        th.set_num_threads(old_threads)
    return models, [_curve(r) for r in rows]


def _row(
    update: int,
    timesteps: int,
    returns: np.ndarray,
    lengths: np.ndarray,
    success: np.ndarray | None,
    wall: float,
    seed: int,
    task: int,
) -> dict[str, Any]:
    """One update's curve row: :func:`~cfb_sb3.batched.adaptation.adapt_batch`'s, labelled as ``pretrain_ppo``'s."""
    from cfb_sb3.batched.adaptation import _row as curve_row

    labels = dict(method="pretrain", env_id="", task=-1, seed=seed)
    return {**curve_row(update, timesteps, returns, lengths, success, wall, labels), "source_task": task}


def _curve(rows: list[dict[str, Any]]) -> pd.DataFrame:
    from cfb_sb3.batched._compat import CURVE_COLUMNS

    frame = pd.DataFrame(rows)
    return frame[[*CURVE_COLUMNS, "source_task"]] if len(frame) else pd.DataFrame(columns=[*CURVE_COLUMNS, "source_task"])


def _to_pretrained(
    net: StackedActorCritic,
    optimizer: StackedAdam,
    k: int,
    learners: _Learners,
    obs_tables: Sequence[np.ndarray],
    settings: dict[str, Any],
    hidden: list[int],
    ppo_kwargs: Mapping[str, Any],
    counters: tuple[int, int],
) -> Any:
    """Learner ``k`` as the :class:`PretrainedPPO` ``pretrain_ppo`` builds, with the trained weights, Adam state and
    counters (frames, epochs)."""
    from cfb_sb3.batched.export import _copy_adam, set_counters
    from cfb_sb3.pretrained_ppo.algorithm import PretrainedPPO

    masks = learners.masks[k]
    with th.random.fork_rng(devices=[]):  # the throwaway initial weights leave the caller's torch stream alone
        model = PretrainedPPO(
            "MlpPolicy",
            learners.sources[k],
            list(obs_tables),
            draw="task",
            policy_kwargs=dict(net_arch=dict(pi=list(hidden), vf=list(hidden))),
            seed=learners.seeds[k],
            success=None if all(m is None for m in masks) else masks,
            **settings,
            **{key: value for key, value in {**TABLE2_PPO_KWARGS, **ppo_kwargs}.items() if key != "n_steps"},
        )
    model.policy.load_state_dict(net.state_dict(k))
    _copy_adam(net, optimizer, k, model)
    set_counters(model, *counters)
    return model
