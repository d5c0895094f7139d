"""What a worker does with a job: check the spec, set up the process, run one job or batch, write its files.

The runner (:mod:`cfb_sb3.experiments.runner`) decides what runs where; this module is what runs, in a worker
process, a Ray task, or the runner's own process with one worker.  A job's outputs are written atomically, the
run CSV last: a run counts as finished once its CSV exists.

A batch (``engine: batched``) of a method whose batched adaptation takes one (PPO's, RL²'s and DPT's deployment:
:attr:`~cfb_sb3.experiments.methods.Method.checkpoints`) keeps a checkpoint,
``checkpoints/<batch key>.ckpt``, while it runs (:mod:`cfb_sb3.batched.checkpoint`): a batch stopped part-way
(SIGTERM, SIGKILL, a crash) and rerun resumes at its last checkpoint, to the same run CSVs.  Its identity is the
spec (less the grid's extent), the code fingerprint and the batch's runs; the checkpoint is deleted once the
batch's run CSVs are written.  How often it is saved: :data:`CHECKPOINT_ENV`.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Callable, Mapping
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import pandas as pd

from cfb_sb3.experiments.io import atomic_write_csv
from cfb_sb3.experiments.jobs import GRID_EXTENT, Batch, Job
from cfb_sb3.experiments.methods import METHODS
from cfb_sb3.experiments.provenance import code_fingerprint
from cfb_sb3.experiments.spec import ExperimentSpec

if TYPE_CHECKING:
    from cfb_sb3.batched.checkpoint import BatchCheckpoint

__all__ = ["CHECKPOINT_ENV", "CURVE_COLUMNS", "SEED_LIMIT", "check_spec", "checkpoint_interval", "target_task_count"]

#: columns of a run CSV (wall_time goes to the .timing.csv sidecar so that runs are bit-reproducible)
CURVE_COLUMNS = ["method", "env_id", "task", "seed", "iteration", "timesteps", "ep_rew_mean", "ep_len_mean", "success_rate"]
#: the largest seed numpy's legacy seeding (used by SB3's ``set_random_seed``) accepts, plus one
SEED_LIMIT = 2**32
#: environment variables of the workers that set how often a batch saves its checkpoint: every this many iterations
#: (default 250), every this many seconds (default 600), whichever comes first; ``0`` turns either off
CHECKPOINT_ENV = ("CFB_CHECKPOINT_EVERY", "CFB_CHECKPOINT_SECONDS")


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
    cost about 7% of an adaptation run's CPU time (docs/costs.md); the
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
        checkpoints = method.batches_on(spec) and method.checkpoints
        checkpoint = _batch_checkpoint(spec, job, root) if checkpoints else None
        curves = method.adapt_many(spec, runs, checkpoint=checkpoint)
        for j, curve in zip(job.jobs, curves, strict=True):
            _write_run(spec, j, curve, root)
        if checkpoint is not None:
            checkpoint.discard()  # the runs are written: it has served
            _discard_served_checkpoints(root, partial(_run_written, root), checkpoint.log or print, method=job.method)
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


def checkpoint_interval(environ: Mapping[str, str] | None = None) -> tuple[int | None, float | None]:
    """``(every_iterations, every_seconds)`` of a batch's checkpoint, from :data:`CHECKPOINT_ENV` (``None``: off).

    :param environ: the environment to read (default ``os.environ``).
    """
    from cfb_sb3.batched.checkpoint import CHECKPOINT_EVERY, CHECKPOINT_SECONDS

    env = os.environ if environ is None else environ
    every = _env_number(env, CHECKPOINT_ENV[0], integer=True)
    seconds = _env_number(env, CHECKPOINT_ENV[1], integer=False)
    return (
        CHECKPOINT_EVERY if every is None else int(every) or None,
        CHECKPOINT_SECONDS if seconds is None else seconds or None,
    )


def _env_number(env: Mapping[str, str], name: str, *, integer: bool) -> float | None:
    """The number ``>= 0`` the variable ``name`` holds (``None`` if unset or empty), else ``ValueError``."""
    text = env.get(name, "").strip()
    if not text:
        return None
    try:
        value = float(int(text)) if integer else float(text)
    except ValueError:
        value = -1.0
    if not 0 <= value < float("inf"):
        raise ValueError(f"{name} must be {'an integer' if integer else 'a number'} >= 0 (0 turns it off), got {text!r}")
    return value


def _batch_identity(spec: ExperimentSpec, batch: Batch) -> dict[str, Any]:
    """The caller's half of ``batch``'s checkpoint identity: the spec (less the grid's extent), the code, the runs."""
    settings = {k: v for k, v in spec.as_dict().items() if k not in GRID_EXTENT}
    return {
        "spec": json.loads(json.dumps(settings, sort_keys=True, default=str)),
        "code": code_fingerprint(),
        "runs": [j.key for j in batch.jobs],
    }


def _batch_checkpoint(spec: ExperimentSpec, batch: Batch, root: Path) -> BatchCheckpoint:
    """The checkpoint of ``batch`` in the results folder ``root``: of this spec, code and runs only."""
    from cfb_sb3.batched.checkpoint import BatchCheckpoint

    every, seconds = checkpoint_interval()
    identity = _batch_identity(spec, batch)

    def log(message: str) -> None:
        print(f"[cfb experiment {spec.name}] {message}", flush=True)

    path = root / batch.checkpoint_relpath
    return BatchCheckpoint(path, identity, every_iterations=every, every_seconds=seconds, name=batch.key, log=log)


def _discard_served_checkpoints(
    root: Path, finished: Callable[[str], bool], log: Callable[[str], None], method: str | None = None
) -> None:
    """Delete the checkpoints (``method``'s, default every method's) whose runs are all ``finished``, then the
    checkpoints folder if it is empty.

    They were left by a batch of another split of the runs (a session with other ``--workers``), or by a process
    that died between writing its batch's run CSVs and deleting the checkpoint.  A checkpoint whose header cannot
    be read, or that holds a run not finished, is kept.

    :param finished: whether the run of a job key (``METHOD__taskT__seedS``) is finished.
    """
    from cfb_sb3.batched.checkpoint import read_header

    folder = root / "checkpoints"
    if not folder.is_dir():
        return
    for path in sorted(folder.glob(f"{method or '*'}__batch__*.ckpt")):
        runs = ((read_header(path) or {}).get("identity") or {}).get("runs")
        if isinstance(runs, list) and runs and all(isinstance(key, str) and finished(key) for key in runs):
            path.unlink(missing_ok=True)
            log(f"removed checkpoint {path}: every run it holds is written")
    with contextlib.suppress(OSError):
        folder.rmdir()  # only if empty


def _run_written(root: Path, key: str) -> bool:
    """Whether the run CSV of the job key ``key`` exists in the results folder ``root``."""
    return (root / "runs" / f"{key}.csv").is_file()


def _init_of(spec: ExperimentSpec, job: Job, root: Path) -> Path | None:
    """The meta-initialisation an adaptation job starts from (None: from scratch)."""
    return root / Job("meta", job.method, job.seed).relpath if METHODS[job.method].needs_meta_training else None


def _write_run(spec: ExperimentSpec, job: Job, curve: pd.DataFrame, root: Path) -> None:
    curve = curve.assign(method=job.method, env_id=spec.env_id, task=job.task, seed=job.seed)
    timing = curve[["iteration", "wall_time"]] if "wall_time" in curve else pd.DataFrame()
    atomic_write_csv(root / "runs" / f"{job.key}.timing.csv", timing)
    atomic_write_csv(root / job.relpath, curve[CURVE_COLUMNS])  # last: the run counts once this exists
