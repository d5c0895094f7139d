"""K DPT deployments in lockstep: :func:`~cfb_sb3.dpt.deployment.dpt_adapt` batched over runs.

A run is ``(model, task, seed)``; the runs of a batch share the env family, the domain and the settings (a
grid's runs of one DPT method are such a batch: its runs at seed ``s`` share the model pretrained at meta-seed
``s``).  Each run is deployed as :func:`dpt_adapt` deploys it: in its task's true dynamics, every action sampled
from DPT's prediction given the run's own most recent ``context_len`` transitions, no weight update.

Batching
--------
The K tasks are stepped together by :class:`~cfb_sb3.batched.world.BatchedTabularWorld`.  DPT's work of a step
(:meth:`DPT.query_logits` at the current states, then the embedding and first-layer projections of the new
transitions) runs once for all copies of the runs that share a model, stacked along the batch dimension: one
forward pass per distinct model and step instead of one per run.

Reproducibility
---------------
Each run draws from the generators :func:`dpt_adapt` uses for its seed, in the same order: its actions from
``default_rng(SeedSequence([seed, 13]))`` (one uniform per copy and step) and its env from ``default_rng(seed)``,
read as :class:`~cfb_sb3.tabular_envs.tabular_vec_env.TabularVecEnv` reads it (``n_envs`` initial states, then
per step ``n_envs`` wind draws and one draw per copy that restarts, in copy order).  The forward pass is
:meth:`DPT.query_logits`'s operations in its order, batched where that leaves every row's bits as they are alone:
layer norms, attention, softmaxes and element-wise operations are row by row; a matrix product is batched where
each run's part has at least :data:`_BATCHED_ROWS` rows (the full context), and computed run by run where it has
fewer (the last layer, which reads the query token only, and the new transitions' embeddings), because CPU BLAS
kernels (MKL's) round a product of a few rows differently from one of many.  So a run's curve does not depend on
which runs share its batch, and it is :func:`dpt_adapt`'s curve for the same ``(model, task, seed)`` except
``wall_time`` (tested bit for bit in ``tests/test_dpt_batched.py``; ``bench/dpt_speed.py`` checks it at the paper's
DPT size).

Checkpoints
-----------
Given a :class:`~cfb_sb3.batched.checkpoint.BatchCheckpoint` (as the batched PPO engines take one), the batch
saves, every few iterations, everything the rest of its curves depend on: the worlds mid-episode, each run's env
stream (the generator and the block read ahead) and action generator, every copy's context (its embedded tokens and
their first-layer projections, the ring's position) and the rows so far; a rerun with the same checkpoint resumes
at the next iteration, to the curves an uninterrupted batch gives (``wall_time`` aside).  The identity adds the
models' digests and DPT's own source to the engine's.
"""

from __future__ import annotations

import math
import os
import pathlib
import time
import warnings
from collections.abc import Mapping, Sequence
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
import torch as th
from torch.nn import functional as F

from cfb_sb3.dpt.network import DPT, _attention, _layer_norm, positive_int

if TYPE_CHECKING:
    from cfb_sb3.batched.checkpoint import BatchCheckpoint, EngineState
    from cfb_sb3.batched.world import StepResult

__all__ = ["batching_keeps_bits", "dpt_adapt_batch"]

#: uniforms of each run's env stream read ahead at a time
_READ_AHEAD = 4096
#: a matrix product is batched over runs when every run's part has at least this many rows; a smaller part is
#: multiplied alone, as dpt_adapt multiplies it.  MKL's kernels for 1-3 rows round differently from its kernel for
#: more, which gives each row the same bits whatever the number of rows (measured 2026-12-21, torch 2.13 with MKL,
#: 4 to 2,000 rows at DPT's shapes); 16 leaves a margin
_BATCHED_ROWS = 16
#: bytes: torch's CPU allocator aligns every tensor to 64
_ALIGNMENT = 64


class _EnvStreams:
    """Each run's env generator, ``TabularVecEnv(seed=seed)``'s stream, read ahead in blocks.

    ``Generator.random`` fills float64s one after another, so a block read in the env's order gives the numbers
    the env would have drawn one call at a time.

    :param seeds: the run's seeds.
    :param n_envs: copies per run (a step draws at most ``2 n_envs`` uniforms of a run).
    """

    def __init__(self, seeds: Sequence[int], n_envs: int) -> None:
        self.n_envs = n_envs
        self.size = max(_READ_AHEAD, 4 * n_envs)
        self._rngs = [np.random.default_rng(int(s)) for s in seeds]
        self.buffer = np.stack([rng.random(self.size) for rng in self._rngs])
        self.pos = np.zeros(len(self._rngs), dtype=np.int64)  # each run's next unread uniform

    def peek(self, runs: np.ndarray, offsets: np.ndarray | int) -> np.ndarray:
        """Run ``runs[i]``'s uniform ``offsets[i]`` places past its next unread one (nothing is consumed)."""
        return self.buffer[runs, self.pos[runs] + offsets]

    def consume(self, counts: np.ndarray | int) -> None:
        """Mark ``counts`` uniforms of each run read; read further ahead when a run might run out in the next step."""
        self.pos += counts
        if int(self.pos.max()) + 2 * self.n_envs > self.size:
            for k, rng in enumerate(self._rngs):
                p = int(self.pos[k])
                self.buffer[k] = np.concatenate([self.buffer[k, p:], rng.random(p)])
            self.pos[:] = 0


def _load_models(models: Sequence[DPT | str | pathlib.Path]) -> tuple[list[DPT], list[int]]:
    """The distinct models (a path loaded once however many runs name it) and each run's index into them."""
    unique: list[DPT] = []
    keys: dict[Any, int] = {}
    group_of = []
    for i, model in enumerate(models):
        if isinstance(model, DPT):
            key: Any = id(model)
        elif isinstance(model, str | os.PathLike):
            key = str(pathlib.Path(model).resolve())
        else:
            raise ValueError(f"run {i}: a model must be a DPT or the path of one saved with DPT.save, got {model!r:.80}")
        if key not in keys:
            keys[key] = len(unique)
            unique.append(model if isinstance(model, DPT) else DPT.load(model))
        group_of.append(keys[key])
    return unique, group_of


def _curve(rows: list[dict[str, Any]]) -> pd.DataFrame:
    """:func:`dpt_adapt`'s frame: :data:`~cfb_sb3.common.adaptation.CURVE_COLUMNS` with their dtypes."""
    from cfb_sb3.common.adaptation import CURVE_COLUMNS

    frame = pd.DataFrame(rows, columns=list(CURVE_COLUMNS))
    dtypes = dict(iteration="int64", timesteps="int64", n_episodes="int64", task="int64", seed="int64")
    dtypes.update({c: "float64" for c in ("ep_rew_mean", "ep_len_mean", "success_rate", "wall_time")})
    return frame.astype(dtypes)


def dpt_adapt_batch(
    models: Sequence[DPT | str | pathlib.Path],
    env_id: str,
    tasks: Sequence[int],
    seeds: Sequence[int],
    n_iterations: int = 4000,
    *,
    domain: str = "target",
    n_steps: int = 512,
    methods: Sequence[str] | None = None,
    confounding: str = "strong",
    n_envs: int = 1,
    greedy: bool = False,
    env_kwargs: Mapping[str, Any] | None = None,
    torch_threads: int | None = 1,
    checkpoint: BatchCheckpoint | None = None,
) -> list[pd.DataFrame]:
    """Deploy K pretrained DPTs online at once, each in its own task; one learning curve per run.

    Run ``i``'s curve is ``dpt_adapt(models[i], env_id, tasks[i], seed=seeds[i], method=methods[i], ...)``'s with the
    same remaining arguments, ``wall_time`` aside (the batch's seconds since its start).

    :param models: one :class:`DPT` or saved DPT path per run; runs naming the same object or file share one
        forward pass per step (a path is loaded once).
    :param env_id: a registered Windy MiniGrid id (shared by the batch).
    :param tasks: one task index per run, into ``domain``'s task list.
    :param seeds: one non-negative seed per run (its env's and its action sampling's).
    :param n_iterations: rows of each curve.
    :param domain: ``"target"`` (the paper's evaluation) or ``"source"``.
    :param n_steps: frames per row and copy (512 in the paper).
    :param methods: the ``method`` label of each run (default ``"dpt"``, as :func:`dpt_adapt`).
    :param confounding: the env's wind level, ``"strong"`` or ``"weak"`` (``env_kwargs`` may override it, as in
        :func:`dpt_adapt`).
    :param n_envs: independent deployments per run, each with its own context (:func:`dpt_adapt`'s ``n_envs``).
    :param greedy: take the argmax action instead of sampling.
    :param env_kwargs: further env constructor arguments (e.g. ``max_steps``).
    :param torch_threads: torch CPU threads (restored afterwards); ``None`` leaves it.
    :param checkpoint: save the batch's state there every few iterations, and resume from it if it holds this
        batch's (default: the one of an enclosing :func:`~cfb_sb3.batched.checkpoint.checkpointing` block, if any;
        see the module's "Checkpoints").  The caller deletes it once the curves are safe.
    :return: the K learning curves, in run order, with :data:`cfb_sb3.common.adaptation.CURVE_COLUMNS` and their dtypes.
    """
    from cfb_sb3.windy.tasks import compile_task

    from cfb_sb3.batched.checkpoint import active_checkpoint, resume
    from cfb_sb3.batched.config import check_runs

    models_l, tasks_l, seeds_l = check_runs(models, tasks, seeds, name="models")
    if domain not in ("source", "target"):
        raise ValueError(f"unknown domain {domain!r}; expected one of ['source', 'target']")
    n_iterations, n_steps = positive_int("n_iterations", n_iterations), positive_int("n_steps", n_steps)
    n_envs = positive_int("n_envs", n_envs)
    if methods is not None and (isinstance(methods, str) or len(methods) != len(models_l)):
        raise ValueError(f"methods must hold one label per run ({len(models_l)}), got {methods!r:.80}")
    labels_of = ["dpt"] * len(models_l) if methods is None else [str(m) for m in methods]
    nets, group_of = _load_models(models_l)
    kwargs = {"confounding": confounding, **(env_kwargs or {})}
    cmdps = [compile_task(env_id, t, domain=domain, **kwargs) for t in tasks_l]
    for i, (cmdp, g) in enumerate(zip(cmdps, group_of, strict=True)):
        obs_dim, model = np.asarray(cmdp.obs_table).shape[1], nets[g]
        if (obs_dim, cmdp.n_actions) != (model.obs_dim, model.n_actions):
            raise ValueError(
                f"run {i}: {env_id} has obs_dim={obs_dim} and {cmdp.n_actions} actions; the DPT expects "
                f"obs_dim={model.obs_dim} and {model.n_actions}"
            )
    # internal order: the runs of one model next to each other, so that a model's copies are one slice
    order = sorted(range(len(models_l)), key=lambda i: group_of[i])
    labels = [dict(method=labels_of[i], env_id=str(env_id), task=tasks_l[i], seed=seeds_l[i]) for i in order]
    rows: list[list[dict[str, Any]]] = [[] for _ in order]
    checkpoint = checkpoint if checkpoint is not None else active_checkpoint()
    old_threads = th.get_num_threads()
    if torch_threads is not None:
        th.set_num_threads(positive_int("torch_threads", torch_threads))
    try:
        with th.inference_mode():
            runs = _Lockstep(
                [cmdps[i] for i in order], [nets[group_of[i]] for i in order], [seeds_l[i] for i in order], n_envs
            )
            settings = dict(
                env_id=str(env_id),
                domain=domain,
                n_iterations=n_iterations,
                n_steps=n_steps,
                n_envs=n_envs,
                greedy=bool(greedy),
                env_kwargs=kwargs,
                labels=labels,
            )
            saved = resume(
                checkpoint,
                n_iterations,
                partial(_identity, settings, [nets[group_of[i]] for i in order], runs),
                partial(runs.capture, 0, 0.0, rows, labels),
                runs.restore,
            )
            first, elapsed = (0, 0.0) if saved is None else (saved.iteration, saved.elapsed)
            if saved is not None:
                rows = saved.rows
            t0 = time.perf_counter() - elapsed
            for it in range(first, n_iterations):
                for p, (ret, length, success) in enumerate(runs.iteration(n_steps, greedy)):
                    n = int(ret.size)
                    rows[p].append(
                        dict(
                            iteration=it + 1,
                            timesteps=(it + 1) * n_steps * n_envs,
                            ep_rew_mean=float(np.mean(ret)) if n else np.nan,
                            ep_len_mean=float(np.mean(length)) if n else np.nan,
                            success_rate=float(np.mean(success)) if n and runs.has_success[p] else np.nan,
                            n_episodes=n,
                            wall_time=time.perf_counter() - t0,
                            **labels[p],
                        )
                    )
                if checkpoint is not None:
                    now = time.perf_counter() - t0
                    checkpoint.end_iteration(it + 1, partial(runs.capture, it + 1, now, rows, labels))
    finally:
        th.set_num_threads(old_threads)
    curves: list[pd.DataFrame] = [pd.DataFrame()] * len(order)
    for p, i in enumerate(order):
        curves[i] = _curve(rows[p])
    return curves


def _model_identity(model: DPT) -> dict[str, Any]:
    """A DPT's identity in a checkpoint: its configuration (``n_heads`` and ``context_len`` are in no weight's
    shape) and the digest of its weights."""
    from cfb_sb3.batched.checkpoint import state_digest

    return {"config": dict(model.config), "weights": state_digest(model.state_dict())}


def _identity(settings: Mapping[str, Any], models: Sequence[DPT], runs: _Lockstep) -> dict[str, Any]:
    """The engine's half of a DPT batch's checkpoint identity: everything its curves depend on (``models``: each
    run's, in the batch's order; made only when there is a checkpoint)."""
    from cfb_sb3.batched.checkpoint import engine_identity, source_digest

    settings = {**settings, "models": [_model_identity(m) for m in models]}
    seeds = [int(s) for s in runs.seeds]
    dpt_source = source_digest(pathlib.Path(__file__).resolve().parent)  # the deployment's maths, beside the engine's
    return engine_identity("dpt", **settings, seeds=seeds, min_rows=str(runs.min_rows), dpt_source=dpt_source)


class _Lockstep:
    """K runs' worlds, random streams and contexts, stepped together (inside ``torch.inference_mode``).

    Copy ``n = k * n_envs + e`` is env ``e`` of run ``k``; the runs of one model are next to each other, so a
    model's copies are one slice, and its work of a step is one batch over them.

    :param cmdps: run ``k``'s task.
    :param models: run ``k``'s DPT (runs of one model consecutive).
    :param seeds: run ``k``'s seed.
    :param n_envs: copies per run.
    """

    def __init__(self, cmdps: Sequence[Any], models: Sequence[DPT], seeds: Sequence[int], n_envs: int) -> None:
        from cfb_sb3.batched.world import BatchedTabularWorld

        n_runs = len(cmdps)
        self.n_envs, self.n_runs = n_envs, n_runs
        self.world = BatchedTabularWorld(cmdps, n_envs)
        n_s = self.world.n_states
        self.run_of_copy = np.repeat(np.arange(n_runs), n_envs)
        self.env_of_copy = np.tile(np.arange(n_envs), n_runs)
        self.state_off = self.run_of_copy * n_s  # a copy's offset into the flat (run, state) tables
        #: whether run k's world reports success (success_rate is NaN otherwise)
        self.has_success = self.world.learner_has_success()
        self.slices: list[tuple[DPT, slice]] = []  # each model and its copies
        for k, model in enumerate(models):
            if k == 0 or model is not models[k - 1]:
                self.slices.append((model, slice(k * n_envs, k * n_envs)))
            self.slices[-1] = (model, slice(self.slices[-1][1].start, (k + 1) * n_envs))
        self.init_cdf = np.ones((n_runs, n_s))  # the world's initial-state CDFs, for restarts in copy order
        for k, cmdp in enumerate(cmdps):
            initial = np.asarray(cmdp.initial, dtype=np.float64)
            self.init_cdf[k, : initial.size] = np.cumsum(initial) / initial.sum()
            self.init_cdf[k, initial.size - 1] = 1.0
        self.obs = th.as_tensor(self.world.obs_tables(np.float32).reshape(n_runs * n_s, -1))
        # per model: every run's query tokens, embedded and projected per state as dpt_adapt does (its own
        # table, unpadded), and its copies' transformer inputs: row 0 the query (written at each step), row 1 + j
        # context slot j (a ring), as embedded tokens and as their first-layer projections
        self.query: list[tuple[th.Tensor, th.Tensor]] = []
        self.inputs: list[tuple[th.Tensor, th.Tensor]] = []
        for model, copies in self.slices:
            model.eval()
            d, dev = int(model.config["d_model"]), model.device
            emb, proj = th.zeros(n_runs * n_s, 1, d, device=dev), th.zeros(n_runs * n_s, 1, 3 * d, device=dev)
            for k in range(copies.start // n_envs, copies.stop // n_envs):
                table = th.as_tensor(np.asarray(cmdps[k].obs_table, dtype=np.float32), device=dev)
                rows = slice(k * n_s, k * n_s + table.shape[0])
                emb[rows] = model.embed_query(table)
                proj[rows] = model.context_projections(emb[rows])
            self.query.append((emb, proj))
            n, length = copies.stop - copies.start, 1 + model.context_len
            self.inputs.append((th.zeros(n, length, d, device=dev), th.zeros(n, length, 3 * d, device=dev)))
        #: a product is batched over runs from this many rows of each run (``inf`` where this BLAS would change bits)
        self.min_rows: float = _BATCHED_ROWS
        shared = [(model, (c.stop - c.start) // n_envs) for model, c in self.slices if c.stop - c.start > n_envs]
        if not all(batching_keeps_bits(model, n) for model, n in shared):
            self.min_rows = math.inf
            warnings.warn(
                "this BLAS rounds a batched matrix product of DPT's shapes differently from the runs' own products: "
                "dpt_adapt_batch multiplies every run alone (the curves stay dpt_adapt's, the batch is slower)",
                RuntimeWarning,
                stacklevel=3,
            )
        self.seeds = list(seeds)
        self.streams = _EnvStreams(seeds, n_envs)
        self.action_rngs = [np.random.default_rng(np.random.SeedSequence([int(s), 13])) for s in seeds]
        self.world.reset(self.streams.peek(self.run_of_copy, self.env_of_copy))
        self.streams.consume(n_envs)
        self.n_seen = 0

    def capture(
        self, iteration: int, elapsed: float, rows: list[list[dict[str, Any]]], labels: list[dict[str, Any]]
    ) -> EngineState:
        """The batch at the end of ``iteration``: what a checkpoint saves (copies, so later steps do not change it)."""
        from cfb_sb3.batched.checkpoint import EngineState, generator_states, world_arrays

        streams = self.streams
        arrays = {
            **world_arrays(self.world),
            "streams.buffer": streams.buffer.copy(),
            "streams.pos": streams.pos.copy(),
            "context.n_seen": np.array([self.n_seen], dtype=np.int64),
        }
        for g, (x, qkv) in enumerate(self.inputs):
            arrays[f"context.{g}.tokens"] = x.cpu().numpy().copy()
            arrays[f"context.{g}.projections"] = qkv.cpu().numpy().copy()
        generators = generator_states(environment=streams._rngs, actions=self.action_rngs)
        return EngineState(iteration, elapsed, arrays, generators, rows, labels)

    def restore(self, saved: EngineState) -> None:
        """Put a checkpoint's state into the batch (the contexts in place, inside ``torch.inference_mode``)."""
        from cfb_sb3.batched.checkpoint import restore_generators, restore_world

        a, streams = saved.arrays, self.streams
        restore_world(a, self.world)
        streams.buffer, streams.pos = a["streams.buffer"], a["streams.pos"]
        self.n_seen = int(a["context.n_seen"][0])
        for g, (x, qkv) in enumerate(self.inputs):
            x.copy_(th.from_numpy(a[f"context.{g}.tokens"]))
            qkv.copy_(th.from_numpy(a[f"context.{g}.projections"]))
        restore_generators(saved, environment=streams._rngs, actions=self.action_rngs)

    def iteration(self, n_steps: int, greedy: bool) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """``n_steps`` steps of every copy; each run's finished episodes' returns, lengths and successes."""
        # the row's action uniforms, (n_steps, K * n_envs): run k's draws in its columns, in dpt_adapt's order
        uniforms = None if greedy else np.concatenate([r.random((n_steps, self.n_envs)) for r in self.action_rngs], 1)
        log = []
        for step in range(n_steps):
            flat = th.as_tensor(self.state_off + self.world.state)
            actions = self._act(flat, None if uniforms is None else uniforms[step])
            result = self._step(actions)
            if result.ended.size:
                log.append((result.ended, result.episode_return, result.episode_length, result.success))
            self._remember(flat, actions, result)
        return _per_run(log, self.run_of_copy, self.n_runs)

    def _act(self, flat: th.Tensor, uniforms: np.ndarray | None) -> np.ndarray:
        """Each copy's action: sampled (inverse CDF, as dpt_adapt) from DPT's prediction, or its argmax."""
        parts = []
        for (model, copies), (q_emb, q_proj), (x, qkv) in zip(self.slices, self.query, self.inputs, strict=True):
            s = flat[copies].to(model.device)
            x[:, 0], qkv[:, 0] = q_emb[s, 0], q_proj[s, 0]
            seen = 1 + min(self.n_seen, model.context_len)
            n_runs = (copies.stop - copies.start) // self.n_envs
            logits = _query_logits(model, x[:, :seen], qkv[:, :seen], n_runs, self.min_rows)
            parts.append(logits.double().argmax(1) if uniforms is None else th.softmax(logits.double(), 1).cumsum(1))
        if uniforms is None:
            return np.concatenate([p.cpu().numpy() for p in parts])
        cdf = np.concatenate([p.cpu().numpy() for p in parts])
        u = uniforms[:, None] * cdf[:, -1:]
        return np.minimum((cdf <= u).sum(1), self.world.n_actions - 1)

    def _step(self, actions: np.ndarray) -> StepResult:
        """Step the worlds with the uniforms TabularVecEnv would draw: a wind draw per copy, then one per restart."""
        streams, runs = self.streams, self.run_of_copy
        result = self.world.step(actions, streams.peek(runs, self.env_of_copy), streams.peek(runs, self.n_envs))
        ended = result.ended
        if self.n_envs > 1 and ended.size > 1:
            # the world restarted each copy with its run's first restart uniform: the r-th restarting copy of a
            # run (in copy order) draws the r-th, so the copies after the first of their run restart again
            rank = np.arange(ended.size) - np.searchsorted(runs[ended], runs[ended], side="left")
            late = ended[rank > 0]
            if late.size:
                u = streams.peek(runs[late], self.n_envs + rank[rank > 0])
                self.world.state[late] = (self.init_cdf[runs[late]] > u[:, None]).argmax(1)
        streams.consume(self.n_envs + np.bincount(runs[ended], minlength=self.n_runs))
        return result

    def _remember(self, flat: th.Tensor, actions: np.ndarray, result: StepResult) -> None:
        """Write each copy's new transition into its context (the ring slot ``n_seen % context_len``)."""
        next_flat = th.as_tensor(self.state_off + result.final_state)
        actions_t = th.as_tensor(actions)
        rewards_t = th.as_tensor(result.reward, dtype=th.float32)
        for (model, copies), (x, qkv) in zip(self.slices, self.inputs, strict=True):
            dev, n_runs = model.device, (copies.stop - copies.start) // self.n_envs
            token = model.tokens(
                self.obs[flat[copies]].to(dev)[:, None],
                actions_t[copies].to(dev)[:, None],
                rewards_t[copies].to(dev)[:, None],
                self.obs[next_flat[copies]].to(dev)[:, None],
            )
            emb = _linear(token, model.embed.weight, model.embed.bias, n_runs, self.min_rows)  # DPT.embed
            first = model.encoder.layers[0]  # DPT.context_projections
            attn = first.self_attn
            proj = _linear(_layer_norm(first.norm1, emb), attn.in_proj_weight, attn.in_proj_bias, n_runs, self.min_rows)
            slot = 1 + self.n_seen % model.context_len
            x[:, slot], qkv[:, slot] = emb[:, 0], proj[:, 0]
        self.n_seen += 1


def _linear(x: th.Tensor, weight: th.Tensor, bias: th.Tensor, n_runs: int, min_rows: float = _BATCHED_ROWS) -> th.Tensor:
    """``F.linear`` of the stacked copies of ``n_runs`` runs (dimension 0), every run's rows with the bits they have
    when the run's copies are multiplied alone: batched where each run's part has at least ``min_rows`` rows
    (:data:`_BATCHED_ROWS`; ``inf``: never, see :func:`batching_keeps_bits`)."""
    if n_runs == 1 or x.numel() // (x.shape[-1] * n_runs) >= min_rows:
        return F.linear(x, weight, bias)
    # a run's part alone, aligned as dpt_adapt's freshly allocated tensors are (MKL's few-row kernels round by alignment)
    parts = [p if p.data_ptr() % _ALIGNMENT == 0 else p.clone() for p in x.chunk(n_runs)]
    return th.cat([F.linear(p, weight, bias) for p in parts])


def batching_keeps_bits(model: DPT, n_runs: int, rows: int | None = None) -> bool:
    """Whether every matrix product of ``model``'s shapes, batched over ``n_runs`` runs of ``rows`` rows each (default:
    a full context, ``1 + context_len``), gives each run's rows the bits that run's product alone gives.

    :func:`dpt_adapt_batch`'s curves equal :func:`dpt_adapt`'s only if it does: CPU BLAS kernels may round a product
    of many rows differently from one of few.  Checked at the start of every batch on inputs from a fixed generator
    (MKL, measured 2026-12-21: true from 4 rows on); where it fails the batch multiplies every run alone.
    """
    rows = 1 + model.context_len if rows is None else rows
    if rows < _BATCHED_ROWS or n_runs < 2:
        return True
    gen = th.Generator().manual_seed(0)
    weights = [(model.embed.weight, model.embed.bias), (model.head.weight, model.head.bias)]
    for layer in model.encoder.layers:
        attn = layer.self_attn
        weights += [(attn.in_proj_weight, attn.in_proj_bias), (attn.out_proj.weight, attn.out_proj.bias)]
        weights += [(layer.linear1.weight, layer.linear1.bias), (layer.linear2.weight, layer.linear2.bias)]
    with th.inference_mode():
        for weight, bias in weights:
            x = th.randn(n_runs, rows, weight.shape[1], generator=gen).to(weight.device, weight.dtype)
            together = F.linear(x, weight, bias)
            alone = th.cat([F.linear(p.clone(), weight, bias) for p in x.chunk(n_runs)])
            if not th.equal(together, alone):
                return False
    return True


def _query_logits(model: DPT, x: th.Tensor, qkv: th.Tensor, n_runs: int, min_rows: float = _BATCHED_ROWS) -> th.Tensor:
    """:meth:`DPT.query_logits` of stacked runs, the same operations with the products of :func:`_linear`.

    :param model: the DPT.
    :param x: (B, 1 + L, d_model) the query's embedded token, then the L context tokens.
    :param qkv: (B, 1 + L, 3 d_model) their first-layer projections.
    :param n_runs: the runs whose copies ``B`` stacks.
    :param min_rows: :func:`_linear`'s.
    """
    layers = model.encoder.layers
    for index, layer in enumerate(layers):
        attn = layer.self_attn
        d = x.shape[-1]
        if index:
            qkv = _linear(_layer_norm(layer.norm1, x), attn.in_proj_weight, attn.in_proj_bias, n_runs, min_rows)
        q = qkv[..., :d]
        if index == len(layers) - 1:  # only the query token's output is read
            x, q = x[:, :1], q[:, :1]
        mixed = _attention(q, qkv[..., d : 2 * d], qkv[..., 2 * d :], attn.num_heads)
        x = x + _linear(mixed, attn.out_proj.weight, attn.out_proj.bias, n_runs, min_rows)
        normed = _layer_norm(layer.norm2, x)
        hidden = layer.activation(_linear(normed, layer.linear1.weight, layer.linear1.bias, n_runs, min_rows))
        x = x + _linear(hidden, layer.linear2.weight, layer.linear2.bias, n_runs, min_rows)
    return _linear(_layer_norm(model.norm, x[:, 0]), model.head.weight, model.head.bias, n_runs, min_rows)


def _per_run(
    log: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], run_of_copy: np.ndarray, n_runs: int
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """A row's finished episodes split by run, each run's in :func:`dpt_adapt`'s order (by step, then by copy)."""
    if not log:
        empty = np.zeros(0)
        return [(empty, empty, empty)] * n_runs
    ids = np.concatenate([e[0] for e in log])
    runs = run_of_copy[ids]
    by_run = np.argsort(runs, kind="stable")
    bounds = np.cumsum(np.bincount(runs, minlength=n_runs))[:-1]
    returns, lengths, success = (np.split(np.concatenate([e[j] for e in log])[by_run], bounds) for j in (1, 2, 3))
    return list(zip(returns, lengths, success, strict=True))
