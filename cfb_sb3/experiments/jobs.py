"""The runner's job model and time-left arithmetic.

A grid is a set of :class:`Job` s — a meta-training per (method, seed), an adaptation run per
(method, target task, seed) — each with one output file (a :class:`Batch` of adaptation jobs also keeps a
checkpoint while it runs); :class:`PlannedJob` is what a run would do with one (keep, run, or rerun a damaged
output).  :func:`weighted_time_left` turns finished jobs' durations and the cost table's expectations into an ETA.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["GRID_EXTENT", "Batch", "Job", "PlannedJob", "time_left", "weighted_time_left"]

#: spec fields a results folder may be resumed with other values of: which runs a grid holds, not what a run does
GRID_EXTENT = frozenset({"n_workers", "methods", "target_tasks", "seeds"})


@dataclass(frozen=True)
class Job:
    kind: str  # "meta" | "adapt"
    method: str
    seed: int
    task: int | None = None

    @property
    def key(self) -> str:
        return f"{self.method}__seed{self.seed}" if self.task is None else f"{self.method}__task{self.task}__seed{self.seed}"

    @property
    def relpath(self) -> str:
        """The job's output, relative to the results folder."""
        return f"models/{self.key}.zip" if self.kind == "meta" else f"runs/{self.key}.csv"


@dataclass(frozen=True)
class Batch:
    """Adaptation jobs of one method that the batched engine trains at once (``engine: batched``).

    Each job keeps its own output and its own record: a batch is how jobs run, not what a grid holds.

    :param jobs: the adaptation jobs, all of one method.
    """

    jobs: tuple[Job, ...]

    def __post_init__(self) -> None:
        if not self.jobs or any(j.kind != "adapt" for j in self.jobs) or len({j.method for j in self.jobs}) != 1:
            raise ValueError(f"a batch holds adaptation jobs of one method, got {[j.key for j in self.jobs]}")

    @property
    def kind(self) -> str:
        return "adapt"

    @property
    def method(self) -> str:
        return self.jobs[0].method

    @property
    def key(self) -> str:
        runs = "+".join(f"t{j.task}s{j.seed}" for j in self.jobs)
        return f"{self.method}__batch__{runs}"

    @property
    def checkpoint_relpath(self) -> str:
        """The batch's checkpoint while it runs (:mod:`cfb_sb3.batched.checkpoint`), relative to the results folder.

        Named by :attr:`key`; a key too long for a file name (a batch of some 30 runs or more) by its digest.
        """
        key = self.key
        if len(key) > 200:
            key = f"{self.method}__batch__{hashlib.sha256(key.encode()).hexdigest()[:16]}"
        return f"checkpoints/{key}.ckpt"


@dataclass(frozen=True)
class PlannedJob:
    """What a run would do with one job (:meth:`ExperimentRunner.plan`).

    :param job: the job.
    :param status: ``"done"`` (kept), ``"to run"`` (missing), ``"damaged"`` (moved aside and rerun) or ``"stale"``
        (made by other code, rerun with ``rerun_stale=True``).
    :param reason: why a damaged or stale output is rerun; for a run to do of a batch with a checkpoint, what the
        rerun does with it (``"resumes from iteration N of M"``, or why it starts afresh).
    """

    job: Job
    status: str
    reason: str | None = None


def time_left(done: Sequence[float], left: int, running: Sequence[float], n_workers: int) -> float | None:
    """Seconds until a stage's ``left`` unfinished jobs are done, from the ``done`` jobs' mean duration.

    The jobs running now have been at it for ``running`` seconds: each is counted as the mean less that (none
    if it has run past the mean).  ``None`` before any job is done.  (:func:`weighted_time_left` with every
    job of the same expected cost.)
    """
    pending = [1.0] * max(0, left - len(running))
    return weighted_time_left([(s, 1.0) for s in done], pending, [(s, 1.0) for s in running], n_workers)


def weighted_time_left(
    done: Sequence[tuple[float, float]],
    pending: Sequence[float],
    running: Sequence[tuple[float, float]],
    n_workers: int,
) -> float | None:
    """Seconds until a stage's jobs are done, for jobs of unequal cost (a 30-min MAML meta-training beside a
    5-min pretraining).

    :param done: ``(seconds, expected)`` of each finished job: how long it took and its expected cost (any
        unit: the cost table's estimate).  Their ratio calibrates the expectations to this machine and load.
    :param pending: the expected cost of each job not started.
    :param running: ``(seconds so far, expected)`` of each running job: counted as its calibrated cost less
        the time it has run (none if it has run past it).
    :param n_workers: the jobs that run at once.
    :return: ``None`` before any job is done.
    """
    expected = sum(w for _, w in done)
    if not done or expected <= 0:
        return None
    rate = sum(s for s, _ in done) / expected  # seconds per unit of expected cost
    rest = rate * sum(pending) + sum(max(0.0, rate * w - s) for s, w in running)
    return rest / max(1, n_workers)
