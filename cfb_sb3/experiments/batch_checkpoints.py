"""What the runner does with the checkpoints of its batches (:mod:`cfb_sb3.batched.checkpoint`) before it runs them.

* :func:`checkpointed_batches`: a batch that a checkpoint holds is formed again with the same runs, whatever the
  split of this session would be (fewer methods left to run, so more batches per method, would otherwise cut the
  runs differently, and the checkpoint would never be looked at);
* :func:`checkpoint_notes`: what ``--dry-run`` says a rerun does with each batch's checkpoint, from its header.

Deleting the checkpoints of batches whose runs are all written is
:func:`cfb_sb3.experiments.execute._discard_served_checkpoints`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from cfb_sb3.experiments.execute import _batch_identity
from cfb_sb3.experiments.jobs import Batch, Job
from cfb_sb3.experiments.methods import METHODS
from cfb_sb3.experiments.spec import ExperimentSpec

__all__ = ["checkpoint_notes", "checkpointed_batches"]


def checkpointed_batches(
    spec: ExperimentSpec, out_dir: Path, method: str, jobs: Sequence[Job]
) -> tuple[list[Batch], list[Job]]:
    """The batches of ``method`` that a checkpoint in ``out_dir`` holds, of this spec and code, and whose runs are
    all among ``jobs`` (to do), in the checkpoint's order of runs, so that the batch's key and checkpoint file are
    the same again; and the jobs left over.  A checkpoint whose header cannot be read, of another spec or code, or
    that holds a run not to do, forms nothing (the batch that finds it says why it ignores it)."""
    from cfb_sb3.batched.checkpoint import read_header, saved_progress

    folder = out_dir / "checkpoints"
    left = {j.key: j for j in jobs}
    batches: list[Batch] = []
    if folder.is_dir():
        for path in sorted(folder.glob(f"{method}__batch__*.ckpt")):
            runs = ((read_header(path) or {}).get("identity") or {}).get("runs")
            if not isinstance(runs, list) or not runs or not all(isinstance(k, str) and k in left for k in runs):
                continue
            batch = Batch(tuple(left[k] for k in runs))
            if out_dir / batch.checkpoint_relpath != path:  # not this batch's file after all
                continue
            try:
                saved_progress(path, _batch_identity(spec, batch))
            except ValueError:
                continue
            batches.append(batch)
            for key in runs:
                del left[key]
    return batches, [j for j in jobs if j.key in left]


def checkpoint_notes(spec: ExperimentSpec, out_dir: Path, units: Sequence[Job | Batch]) -> dict[Job, str]:
    """For each run of a batch among ``units`` that has a checkpoint: ``"resumes from iteration N of M"``, or why the
    batch starts afresh (``"unreadable checkpoint: starts afresh"``, another batch's).  Read from the
    checkpoints' headers alone (:func:`~cfb_sb3.batched.checkpoint.saved_progress`): the rest is checked when the
    batch starts, which says so if it does not resume after all."""
    from cfb_sb3.batched.checkpoint import saved_progress

    notes: dict[Job, str] = {}
    for unit in units:
        if not isinstance(unit, Batch) or not METHODS[unit.method].checkpoints:
            continue
        path = out_dir / unit.checkpoint_relpath
        if not path.is_file():
            continue
        try:
            iteration, n_iterations = saved_progress(path, _batch_identity(spec, unit))
        except ValueError as exc:
            note = f"{exc}: starts afresh"
        else:
            note = f"resumes from iteration {iteration:,} of {n_iterations:,}"
        notes.update(dict.fromkeys(unit.jobs, note))
    return notes
