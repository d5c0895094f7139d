"""What a worker does with a job: check the spec, set up the process, run one job or batch, write its files.

The runner (:mod:`cfb_sb3.experiments.runner`) decides what runs where; this module is what runs, in a worker
process, a Ray task, or the runner's own process with one worker.  A job's outputs are written atomically, the
run CSV last: a run counts as finished once its CSV exists.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, cast

import pandas as pd

from cfb_sb3.experiments.io import atomic_write_csv
from cfb_sb3.experiments.jobs import Batch, Job
from cfb_sb3.experiments.methods import METHODS
from cfb_sb3.experiments.spec import ExperimentSpec

__all__ = ["CURVE_COLUMNS", "SEED_LIMIT", "check_spec", "target_task_count"]

#: columns of a run CSV (wall_time goes to the .timing.csv sidecar so that runs are bit-reproducible)
CURVE_COLUMNS = ["method", "env_id", "task", "seed", "iteration", "timesteps", "ep_rew_mean", "ep_len_mean", "success_rate"]
#: the largest seed numpy's legacy seeding (used by SB3's ``set_random_seed``) accepts, plus one
SEED_LIMIT = 2**32


def target_task_count(env_id: str) -> int:
    """The size of ``env_id``'s target-domain task list."""
    import gymnasium as gym
    from windy_minigrid import WindyMiniGridEnv

    env = gym.make(env_id, domain="target")
    try:
        return len(cast(WindyMiniGridEnv, env.unwrapped).tasks)
    finally:
        env.close()


def check_spec(spec: ExperimentSpec) -> None:
    """Raise ``ValueError`` naming what is wrong with ``spec`` before any work starts.

    Beyond :class:`ExperimentSpec`'s own checks: no method, task or seed listed twice, seeds in
    ``[0, 2**32)``, task indices inside the target domain's task list, ``method_kwargs`` keyed by known
    methods (or ``<method>_adaptation``).
    """
    for name in ("methods", "target_tasks", "seeds"):
        values = list(getattr(spec, name))
        twice = sorted({v for v in values if values.count(v) > 1})
        if twice:
            raise ValueError(f"{name} lists {twice} more than once")
    bad_seeds = [s for s in spec.seeds if not 0 <= s < SEED_LIMIT]
    if bad_seeds:
        raise ValueError(f"seeds {bad_seeds} are out of range; expected integers in [0, 2**32)")
    n_tasks = target_task_count(spec.env_id)
    bad_tasks = [t for t in spec.target_tasks if not 0 <= t < n_tasks]
    if bad_tasks:
        raise ValueError(
            f"target tasks {bad_tasks} are out of range: {spec.env_id} has {n_tasks} target tasks (0..{n_tasks - 1})"
        )
    known = set(METHODS) | {f"{m}_adaptation" for m in METHODS}
    unknown = sorted(set(spec.method_kwargs) - known)
    if unknown:
        raise ValueError(
            f"method_kwargs has unknown keys {unknown}; expected a method of {sorted(METHODS)} or <method>_adaptation"
        )


def _worker_init() -> None:
    """Set up a process that runs jobs: one torch thread, and torch.distributions' argument checks off.

    The checks (``validate_args``) only test the policies' probabilities and actions, never change them, and
    cost about 7% of an adaptation run's CPU time (measured 2026-12-17, PPO on the tabular backend); the
    runs' bytes are the same with and without them (``tests/test_adaptation.py``).  A NaN in a policy's
    logits still fails its job: ``torch.multinomial`` rejects it when the action is sampled.
    """
    import torch as th

    th.set_num_threads(1)
    th.distributions.Distribution.set_default_validate_args(False)
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _run_job(spec: ExperimentSpec, job: Job | Batch, out_dir: str) -> dict[str, Any]:
    """Run one job or batch (in a worker process, or in-process with one worker) and write its outputs atomically."""
    start = time.time()
    method = METHODS[job.method]
    root = Path(out_dir)
    if isinstance(job, Batch):
        runs = [(_init_of(spec, j, root), cast(int, j.task), j.seed) for j in job.jobs]
        curves = method.adapt_many(spec, runs)
        for j, curve in zip(job.jobs, curves, strict=True):
            _write_run(spec, j, curve, root)
        return {"job": job.key, "seconds": time.time() - start, "jobs": [j.key for j in job.jobs]}
    if job.kind == "meta":
        path = root / job.relpath
        path.parent.mkdir(parents=True, exist_ok=True)
        method.meta_train(spec, job.seed, path)
        return {"job": job.key, "seconds": time.time() - start}
    assert job.task is not None
    curve = method.adapt(spec, _init_of(spec, job, root), job.task, job.seed)
    _write_run(spec, job, curve, root)
    return {"job": job.key, "seconds": time.time() - start}


def _init_of(spec: ExperimentSpec, job: Job, root: Path) -> Path | None:
    """The meta-initialisation an adaptation job starts from (None: from scratch)."""
    return root / Job("meta", job.method, job.seed).relpath if METHODS[job.method].needs_meta_training else None


def _write_run(spec: ExperimentSpec, job: Job, curve: pd.DataFrame, root: Path) -> None:
    curve = curve.assign(method=job.method, env_id=spec.env_id, task=job.task, seed=job.seed)
    timing = curve[["iteration", "wall_time"]] if "wall_time" in curve else pd.DataFrame()
    atomic_write_csv(root / "runs" / f"{job.key}.timing.csv", timing)
    atomic_write_csv(root / job.relpath, curve[CURVE_COLUMNS])  # last: the run counts once this exists
