"""Argument checks shared by the environments that draw tasks and models (one message per rule)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["check_resample", "check_task_weights"]


def check_task_weights(task_weights: Sequence[float] | np.ndarray | None, n_tasks: int) -> np.ndarray:
    """Normalised task probabilities: uniform when ``None``, else ``n_tasks`` non-negative numbers."""
    if task_weights is None:
        return np.full(n_tasks, 1.0 / n_tasks)
    weights = np.asarray(task_weights, dtype=np.float64)
    if weights.shape != (n_tasks,) or not np.all(np.isfinite(weights)) or weights.min() < 0 or weights.sum() <= 0:
        raise ValueError(f"task_weights must be {n_tasks} non-negative numbers with a positive sum, got {task_weights!r}")
    return weights / weights.sum()


def check_resample(resample: str | int) -> str | int:
    """``"reset"`` (a new model every episode), ``"never"``, or a positive int k (every k resets)."""
    if isinstance(resample, str):
        if resample not in ("reset", "never"):
            raise ValueError(f"resample must be 'reset', 'never' or a positive int, got {resample!r}")
        return resample
    if isinstance(resample, bool) or not isinstance(resample, int | np.integer) or resample < 1:
        raise ValueError(f"resample must be 'reset', 'never' or a positive int, got {resample!r}")
    return int(resample)
