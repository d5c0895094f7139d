"""The PPO hyperparameters of a batch of learners, keyed and validated as SB3's ``PPO`` constructor arguments, and
the check of a batch's runs that every batched entry point shares."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

__all__ = ["PPOConfig", "Schedule", "check_runs"]


def check_runs(starts: Any, tasks: Any, seeds: Any, *, name: str = "inits") -> tuple[list[Any], list[int], list[int]]:
    """A batch's runs as three parallel lists: what each run starts from (``name``: its meta-initialisation, or the
    model it deploys), its task index and its seed; each a non-empty list of one length, tasks and seeds
    non-negative ints.

    :raises ValueError: naming the argument and the bad value.
    """
    for what, value in ((name, starts), ("tasks", tasks), ("seeds", seeds)):
        if isinstance(value, str | bytes | os.PathLike | Mapping) or not isinstance(value, Sequence):
            raise ValueError(f"{what} must be a list with one entry per run, got {type(value).__name__} {value!r:.80}")
    if not len(starts) == len(tasks) == len(seeds) or not starts:
        raise ValueError(
            f"{name}, tasks and seeds must be non-empty lists of one length (one entry per run), got lengths "
            f"{len(starts)}, {len(tasks)}, {len(seeds)}"
        )
    for what, values in (("task", tasks), ("seed", seeds)):
        for v in values:
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
                raise ValueError(f"every {what} must be a non-negative int, got {v!r}")
    return list(starts), [int(t) for t in tasks], [int(s) for s in seeds]


#: SB3's ``Schedule``: progress remaining (1 at the start of ``learn()``, 0 at the end) -> value
Schedule = Callable[[float], float]


def _schedule_value(value: float | Schedule, progress_remaining: float) -> float:
    out = value(progress_remaining) if callable(value) else value
    return float(out)


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters (the names and meanings of SB3's ``PPO``; defaults are Table 2's).

    :param learning_rate: Adam step size, a float or a schedule of the progress remaining.
    :param n_steps: frames per copy and iteration.
    :param batch_size: minibatch size.
    :param n_epochs: passes over the rollout per iteration.
    :param gamma: discount.
    :param gae_lambda: GAE λ.
    :param clip_range: PPO ratio clip ε (float or schedule).
    :param clip_range_vf: value clip (float or schedule), ``None`` for none.
    :param normalize_advantage: normalise advantages per minibatch.
    :param ent_coef: entropy coefficient.
    :param vf_coef: value loss coefficient.
    :param max_grad_norm: per-learner global gradient norm clip.
    :param target_kl: per-learner early stop of an iteration's epochs when the approximate KL exceeds
        ``1.5 * target_kl``; ``None`` for none.
    :param adam_eps: Adam's ε (SB3's ``ActorCriticPolicy`` sets 1e-5).
    """

    learning_rate: float | Schedule = 3e-4
    n_steps: int = 512
    batch_size: int = 128
    n_epochs: int = 10
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float | Schedule = 0.2
    clip_range_vf: float | Schedule | None = None
    normalize_advantage: bool = True
    ent_coef: float = 1e-4
    vf_coef: float = 1.0
    max_grad_norm: float = 0.5
    target_kl: float | None = None
    adam_eps: float = 1e-5

    def __post_init__(self) -> None:
        for name in ("n_steps", "batch_size", "n_epochs"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.batch_size < 2 and self.normalize_advantage:
            raise ValueError(f"batch_size must be > 1 with normalize_advantage (SB3 requires it), got {self.batch_size!r}")
        for name, low, high in (("gamma", 0.0, 1.0), ("gae_lambda", 0.0, 1.0)):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not low <= value <= high:
                raise ValueError(f"{name} must lie in [{low}, {high}], got {value!r}")
        for name in ("ent_coef", "vf_coef"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or value < 0:
                raise ValueError(f"{name} must be a non-negative number, got {value!r}")
        for name in ("max_grad_norm", "adam_eps"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or value <= 0:
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        for name in ("learning_rate", "clip_range", "clip_range_vf", "target_kl"):
            value = getattr(self, name)
            if value is None and name in ("clip_range_vf", "target_kl"):
                continue
            if callable(value) and name != "target_kl":
                continue
            if isinstance(value, bool) or not isinstance(value, int | float) or value <= 0:
                raise ValueError(
                    f"{name} must be a positive number{' or a schedule' if name != 'target_kl' else ''}, got {value!r}"
                )

    @classmethod
    def from_kwargs(cls, kwargs: Mapping[str, Any]) -> PPOConfig:
        """Build from SB3 ``PPO`` keyword arguments; an argument the engine does not implement is a ``ValueError``.

        :param kwargs: e.g. ``{**TABLE2_PPO_KWARGS, "n_steps": 512}``.
        """
        known = {f.name for f in fields(cls)} - {"adam_eps"}
        unknown = sorted(set(kwargs) - known)
        if unknown:
            raise ValueError(
                f"the batched PPO engine does not implement the PPO arguments {unknown}; it supports {sorted(known)}"
            )
        return cls(**dict(kwargs))

    def lr(self, progress_remaining: float) -> float:
        """The learning rate at ``progress_remaining`` (SB3's ``_update_learning_rate``)."""
        return _schedule_value(self.learning_rate, progress_remaining)

    def clip(self, progress_remaining: float) -> float:
        """``clip_range`` at ``progress_remaining``."""
        return _schedule_value(self.clip_range, progress_remaining)

    def clip_vf(self, progress_remaining: float) -> float | None:
        """``clip_range_vf`` at ``progress_remaining`` (``None`` when not set)."""
        if self.clip_range_vf is None:
            return None
        return _schedule_value(self.clip_range_vf, progress_remaining)
