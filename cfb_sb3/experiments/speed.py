"""How fast this machine runs our jobs, against the machine the cost table was measured on.

Machines of the same kind differ (by up to a factor 4: docs/costs.md), so a table of CPU seconds measured on
one machine can be far off on the next.  :func:`probe_seconds` times a fixed piece of the work our jobs do (one
SB3 PPO iteration: 512 frames collected with an MLP policy, then 10 epochs of 64-frame minibatches, on an
environment that costs nothing, in one torch thread as the runner's workers use), and ``cfb experiment NAME
--dry-run`` scales the table by

    speed factor = probe seconds here / probe seconds where the table was measured

(``costs.yml``'s ``conditions.speed_probe``).  The probe takes a few seconds; its CPU time
(``time.process_time``), the least of its repeats, is far less sensitive than the wall-clock time to other
processes on the machine, though not blind to them: cores shared with busy processes still slow it.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["PROBE_FRAMES", "NullEnv", "probe_seconds"]

#: frames of the probe's one PPO iteration (SB3's ``n_steps``)
PROBE_FRAMES = 512


class NullEnv(gym.Env[np.ndarray, np.int64]):
    """An environment that costs nothing: a constant 16-float observation, 4 actions, reward 0, 64-step episodes."""

    observation_space = gym.spaces.Box(0.0, 1.0, (16,), np.float32)
    action_space = gym.spaces.Discrete(4)

    def __init__(self) -> None:
        self._obs = np.full(16, 0.5, np.float32)
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._t = 0
        return self._obs, {}

    def step(self, action: np.int64) -> tuple[np.ndarray, float, bool, bool, dict]:
        self._t += 1
        return self._obs, 0.0, False, self._t >= 64, {}


def probe_seconds(repeats: int = 2) -> float:
    """CPU seconds of one PPO iteration on :class:`NullEnv`: the least over ``repeats`` fresh models.

    Runs in this process with one torch thread and torch.distributions' argument checks off (as the
    runner's workers do); both settings are restored afterwards.

    :raises ValueError: if ``repeats`` is not positive.
    """
    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, got {repeats}")
    import torch as th
    from stable_baselines3 import PPO

    threads, validate = th.get_num_threads(), th.distributions.Distribution._validate_args
    th.set_num_threads(1)
    th.distributions.Distribution.set_default_validate_args(False)
    try:
        best = float("inf")
        for seed in range(repeats + 1):  # the first pass warms the caches and is not counted
            model = PPO("MlpPolicy", NullEnv(), n_steps=PROBE_FRAMES, batch_size=64, n_epochs=10, seed=seed, device="cpu")
            start = time.process_time()
            model.learn(total_timesteps=PROBE_FRAMES)
            if seed:
                best = min(best, time.process_time() - start)
        return best
    finally:
        th.set_num_threads(threads)
        th.distributions.Distribution.set_default_validate_args(validate)
