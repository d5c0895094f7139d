"""Does DPT learn anything? Oracle-DPT's accuracy on the target tasks' true optimal actions, and its return.

DPT (:mod:`cfb_sb3.dpt`) is pretrained in the sources of one variant (default ``oracle``: the true source
worlds, as the ``oracle_dpt`` method does; the spec's demonstrations for ``naive`` / ``causal``) with the
pretraining setting given on the command line, then measured on the family's *target* tasks:

* ``acc_ctx``: :func:`cfb_sb3.dpt.dpt_accuracy` with the target tasks' true models as the sources: the
  share of query states (reached by random-behaviour contexts of ``context_len`` transitions) where
  DPT's argmax is an optimal action of the true target task; ``chance`` is what a uniform guess scores
  there (ties make it more than 1/5), ``constant`` what the best single fixed action scores there (the
  optimal action of the start room dominates random contexts' queries); ``acc_noctx``: the same queries
  with the context masked out (what the context adds; ``dpt_accuracy(n_context=0)`` would ask only the
  initial state); ``*_mixed``: the
  same with ``behaviour="mixed"`` contexts, whose mostly optimal play reaches the keys (random contexts
  rarely leave the start room, where every task's optimal action is alike);
  ``acc_source_ctx*``: the same on the source tasks it was trained in (fitting vs generalising);
* ``dpt_return``: the Monte-Carlo mean episode return of deploying it in context
  (:func:`cfb_sb3.dpt.dpt_adapt`, ``--adapt-iterations`` rows of 512 frames per target task), beside the
  exact returns of the uniform random policy (``random_return``), of DPT's own empty-context policy
  (``empty_return``) and of the optimum (``optimal_return``), all undiscounted episode returns as the
  learning curves report them.

One row per (setting, seed, target task) is appended to ``OUT`` (CSV); the printed summary averages them.

    python bench/dpt_study.py --out /tmp/dpt_study.csv --label base --seeds 0
    python bench/dpt_study.py --out /tmp/dpt_study.csv --label it3000 --seeds 0 --n-iterations 3000
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch as th

import cfb_sb3  # noqa: F401  (registers the envs)
from cfb_sb3.core.cmdp import TabularModel, plan_optimal_policy
from cfb_sb3.dpt import DPT, ContextSampler, dpt_accuracy, dpt_adapt, pretrain_dpt
from cfb_sb3.experiments.methods import DPT_CONTEXT, _sources
from cfb_sb3.experiments.spec import load_spec
from cfb_sb3.core.sources import FixedModelSource
from cfb_sb3.windy.tasks import compile_task


def masked_accuracy(model: DPT, sources: list, tables: list, behaviour: str, seed: int) -> float:
    """:func:`~cfb_sb3.dpt.dpt_accuracy`'s queries (same stream, full contexts) answered with the context masked out."""
    sampler = ContextSampler(sources, tables, context_len=model.context_len, behaviour=behaviour)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 11]))
    acc = []
    for _ in range(4):
        batch = sampler.sample(256, rng, models_per_batch=32, n_context=model.context_len)
        batch["mask"] = th.zeros_like(batch["mask"])
        probs = model.action_probs(batch)
        acc.append((batch["labels"] > 0).gather(1, probs.argmax(1, keepdim=True)).float().mean().item())
    return float(np.mean(acc))


def constant_accuracy(sources: list, tables: list, context_len: int, behaviour: str, seed: int) -> float:
    """The best accuracy of one fixed action at :func:`masked_accuracy`'s queries (no model: the labels alone)."""
    sampler = ContextSampler(sources, tables, context_len=context_len, behaviour=behaviour)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 11]))
    optimal = [(sampler.sample(256, rng, models_per_batch=32, n_context=context_len)["labels"] > 0).numpy() for _ in range(4)]
    return float(np.concatenate(optimal).mean(0).max())


def study(args: argparse.Namespace, seed: int) -> list[dict[str, Any]]:
    th.set_num_threads(1)
    spec = load_spec(args.spec)
    env_id = spec.env_id
    sources, obs_tables = _sources(spec, args.variant, seed)
    kwargs: dict[str, Any] = json.loads(args.kwargs)
    kwargs.setdefault("context_len", DPT_CONTEXT)
    kwargs.setdefault("batch_size", 64)
    start = time.process_time()
    model = pretrain_dpt(sources, obs_tables, n_iterations=args.n_iterations, seed=seed, **kwargs)
    assert isinstance(model, DPT)
    train_cpu = time.process_time() - start
    last = pd.DataFrame(model.history[-100:])
    targets = [compile_task(env_id, t, domain="target", **spec.env_kwargs()) for t in args.tasks]
    truths = [FixedModelSource(TabularModel.from_cmdp(c)) for c in targets]
    tables = [np.asarray(c.obs_table, dtype=np.float32) for c in targets]
    if args.save_dir is not None:
        args.save_dir.mkdir(parents=True, exist_ok=True)
        model.save(args.save_dir / f"{args.label}__seed{seed}.zip")
    acc = {
        f"{name}ctx{suffix}": dpt_accuracy(model, srcs, tabs, n_context=model.context_len, behaviour=b, seed=1000 + seed)
        for name, srcs, tabs in (("", truths, tables), ("source_", sources, obs_tables))
        for b, suffix in (("random", ""), ("mixed", "_mixed"))
    }
    noctx = {b: masked_accuracy(model, truths, tables, b, 1000 + seed) for b in ("random", "mixed")}
    constant = {b: constant_accuracy(truths, tables, model.context_len, b, 1000 + seed) for b in ("random", "mixed")}
    rows = []
    for task, cmdp, table in zip(args.tasks, targets, tables, strict=True):
        T, R = cmdp.interventional()
        uniform = np.full((cmdp.n_states, cmdp.n_actions), 1.0 / cmdp.n_actions)
        optimal = plan_optimal_policy(T, R, int(cmdp.horizon), float(cmdp.gamma))
        start = time.process_time()
        curve = dpt_adapt(
            model, env_id, task, n_iterations=args.adapt_iterations, seed=seed, env_kwargs=spec.env_kwargs() or None
        )
        adapt_cpu = time.process_time() - start
        rows.append(
            dict(
                label=args.label,
                env_id=env_id,
                variant=args.variant,
                seed=seed,
                task=task,
                n_iterations=args.n_iterations,
                kwargs=json.dumps(kwargs, sort_keys=True),
                train_loss_last100=float(last["loss"].mean()),
                train_acc_last100=float(last["accuracy"].mean()),
                acc_ctx=acc["ctx"]["accuracy"],
                acc_noctx=noctx["random"],
                chance=acc["ctx"]["chance"],
                constant=constant["random"],
                acc_ctx_mixed=acc["ctx_mixed"]["accuracy"],
                acc_noctx_mixed=noctx["mixed"],
                chance_mixed=acc["ctx_mixed"]["chance"],
                constant_mixed=constant["mixed"],
                prob_optimal_ctx_mixed=acc["ctx_mixed"]["prob_optimal"],
                acc_source_ctx=acc["source_ctx"]["accuracy"],
                acc_source_ctx_mixed=acc["source_ctx_mixed"]["accuracy"],
                dpt_return=float(np.average(curve["ep_rew_mean"], weights=curve["n_episodes"])),
                dpt_episodes=int(curve["n_episodes"].sum()),
                dpt_success=float(curve["success_rate"].mean()),
                empty_return=cmdp.evaluate(model.empty_context_policy(table), gamma=1.0),
                random_return=cmdp.evaluate(uniform, gamma=1.0),
                optimal_return=cmdp.evaluate(optimal, gamma=1.0),
                train_cpu_s=round(train_cpu, 1),
                adapt_cpu_s=round(adapt_cpu, 1),
            )
        )
    return rows


def check(args: argparse.Namespace) -> None:
    """Reject bad arguments before any training (each error names the value)."""
    import inspect

    import gymnasium as gym

    for name in ("n_iterations", "adapt_iterations"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be a positive integer, got {getattr(args, name)!r}")
    try:
        kwargs = json.loads(args.kwargs)
    except json.JSONDecodeError as err:
        raise ValueError(f"--kwargs must be a JSON object, got {args.kwargs!r} ({err})") from None
    allowed = set(inspect.signature(pretrain_dpt).parameters) - {
        "sources",
        "obs_tables",
        "n_iterations",
        "seed",
        "model",
        "return_curve",
    }
    if not isinstance(kwargs, dict) or set(kwargs) - allowed:
        bad = sorted(set(kwargs) - allowed) if isinstance(kwargs, dict) else kwargs
        raise ValueError(
            f"--kwargs {args.kwargs!r}: {bad!r} are not pretrain_dpt arguments; expected some of {sorted(allowed)}"
        )
    n_targets = len(gym.make(load_spec(args.spec).env_id, domain="target").unwrapped.tasks)
    bad_tasks = [t for t in args.tasks if not 0 <= t < n_targets]
    if bad_tasks:
        raise ValueError(f"--tasks {bad_tasks} are not target tasks; expected indices in [0, {n_targets})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="CSV to append the rows to")
    parser.add_argument("--label", required=True, help="name of the setting in the table")
    parser.add_argument("--spec", default="pick-up-key", help="experiment spec of the family (env, demonstrations)")
    parser.add_argument("--variant", default="oracle", choices=["oracle", "naive", "causal"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--tasks", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="target tasks")
    parser.add_argument("--n-iterations", type=int, default=300, help="pretraining gradient steps")
    parser.add_argument("--kwargs", default="{}", help="further pretrain_dpt arguments (JSON)")
    parser.add_argument("--save-dir", type=Path, default=None, help="also save each pretrained DPT here")
    parser.add_argument("--adapt-iterations", type=int, default=4, help="dpt_adapt rows of 512 frames per task")
    args = parser.parse_args(argv)
    check(args)
    for seed in args.seeds:
        rows = study(args, seed)
        frame = pd.DataFrame(rows)
        frame.to_csv(args.out, mode="a", header=not args.out.exists(), index=False)
        cols = [
            "acc_ctx",
            "acc_noctx",
            "chance",
            "acc_ctx_mixed",
            "acc_noctx_mixed",
            "chance_mixed",
            "constant_mixed",
            "acc_source_ctx_mixed",
            "dpt_return",
            "empty_return",
            "random_return",
        ]
        print(f"{args.label} seed {seed}: " + ", ".join(f"{c} {frame[c].mean():.3f}" for c in cols), flush=True)
        print(f"  train loss {frame['train_loss_last100'].iloc[0]:.3f}, CPU {frame['train_cpu_s'].iloc[0]} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
