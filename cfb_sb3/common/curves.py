"""Learning curves of SB3 runs: one row per PPO iteration (shared by adaptation and pretraining).

The columns are documented in :mod:`cfb_sb3.common.adaptation`.  This module sits below both
:mod:`cfb_sb3.common.adaptation` and :mod:`cfb_sb3.pretrained_ppo.pretrain`, which each record curves with it.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd
from stable_baselines3.common.callbacks import BaseCallback

__all__ = ["CURVE_COLUMNS", "LearningCurveCallback", "check_positive"]

#: the columns of :func:`adapt`'s DataFrame, in order
CURVE_COLUMNS: tuple[str, ...] = (
    "iteration",
    "timesteps",
    "ep_rew_mean",
    "ep_len_mean",
    "success_rate",
    "n_episodes",
    "wall_time",
    "method",
    "env_id",
    "task",
    "seed",
)


class LearningCurveCallback(BaseCallback):
    """Record one learning-curve row per PPO iteration (see the module docstring for the columns).

    Episodes are read from ``infos[i]["episode"]`` (set by ``Monitor`` or the tabular VecEnvs) of the
    copies whose ``done`` is True; success from ``infos[i]["is_success"]``.

    :param labels: constant columns added to every row (``method``, ``env_id``, ``task``, ``seed``).
    """

    def __init__(self, labels: Mapping[str, Any] | None = None, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.labels = dict(labels or {})
        self.rows: list[dict[str, Any]] = []
        self._returns: list[float] = []
        self._lengths: list[int] = []
        self._successes: list[bool] = []
        self._t0 = 0.0

    def _on_training_start(self) -> None:
        self._t0 = time.perf_counter()

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
            if not done or "episode" not in info:
                continue
            self._returns.append(float(info["episode"]["r"]))
            self._lengths.append(int(info["episode"]["l"]))
            if "is_success" in info:
                self._successes.append(bool(info["is_success"]))
        return True

    def _on_rollout_end(self) -> None:
        n = len(self._returns)
        self.rows.append(
            dict(
                iteration=len(self.rows) + 1,
                timesteps=int(self.num_timesteps),
                ep_rew_mean=float(np.mean(self._returns)) if n else np.nan,
                ep_len_mean=float(np.mean(self._lengths)) if n else np.nan,
                success_rate=float(np.mean(self._successes)) if self._successes else np.nan,
                n_episodes=n,
                wall_time=time.perf_counter() - self._t0,
                **self.labels,
            )
        )
        self._returns, self._lengths, self._successes = [], [], []

    def to_dataframe(self) -> pd.DataFrame:
        """The rows so far, with the documented columns and dtypes."""
        frame = pd.DataFrame(self.rows, columns=list(dict.fromkeys([*CURVE_COLUMNS, *self.labels])))
        dtypes = dict(iteration="int64", timesteps="int64", n_episodes="int64", task="int64", seed="int64")
        dtypes.update({c: "float64" for c in ("ep_rew_mean", "ep_len_mean", "success_rate", "wall_time")})
        return frame.astype({c: t for c, t in dtypes.items() if c in frame.columns})


def check_positive(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)
