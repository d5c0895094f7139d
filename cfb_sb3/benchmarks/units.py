"""Timing units shared by the benchmarks: a free VecEnv, interleaved rate measurement, env and PPO units.

A *unit* is a callable that does a fixed piece of work and returns how many frames it processed;
:func:`interleaved_rates` runs several units round-robin so that they share the machine's load.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, cast

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv

__all__ = [
    "FRAMES_PER_ROLLOUT",
    "PPO_ENVS",
    "FreeVecEnv",
    "interleaved_rates",
    "minigrid_unit",
    "ppo_collect_seconds",
    "ppo_unit",
    "vec_unit",
]

FRAMES_PER_ROLLOUT = 512
PPO_ENVS = 8


class FreeVecEnv(VecEnv):
    """A VecEnv that costs nothing: constant observations, zero rewards, episodes of ``max_steps``.

    :param n_envs: number of copies.
    :param obs_dim: observation size.
    :param n_actions: number of discrete actions.
    :param max_steps: every episode ends after this many steps (all copies at once).
    """

    render_mode = None

    def __init__(self, n_envs: int, obs_dim: int, n_actions: int, max_steps: int = 512) -> None:
        self._obs = np.zeros((n_envs, obs_dim), dtype=np.float32)
        self._rew = np.zeros(n_envs, dtype=np.float32)
        self._t, self.max_steps = 0, max_steps
        super().__init__(n_envs, gym.spaces.Box(0.0, 1.0, (obs_dim,), np.float32), gym.spaces.Discrete(n_actions))

    def reset(self):
        self._t = 0
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        return None

    def step_wait(self):
        self._t += 1
        done = self._t >= self.max_steps
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done:
            self._t = 0
            for info in infos:
                info["terminal_observation"] = self._obs[0]
                info["TimeLimit.truncated"] = True
        return self._obs.copy(), self._rew.copy(), np.full(self.num_envs, done), infos

    def close(self) -> None:
        return None

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return [getattr(self, method_name)(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


# ------------------------------------------------------------------------------ timers
def interleaved_rates(units: dict[str, Callable[[], int]], rounds: int) -> dict[str, float]:
    """Frames per second of each unit of work, timed in round-robin so that load changes hit all alike.

    :param units: name -> callable doing one unit of work and returning the frames it produced.
    :param rounds: number of round-robin passes (one untimed warm-up pass comes first).
    """
    for unit in units.values():
        unit()
    frames = dict.fromkeys(units, 0)
    seconds = dict.fromkeys(units, 0.0)
    for _ in range(rounds):
        for name, unit in units.items():
            start = time.perf_counter()
            frames[name] += unit()
            seconds[name] += time.perf_counter() - start
    return {name: frames[name] / seconds[name] for name in units}


def minigrid_unit(env_id: str, n_steps: int, seed: int = 0) -> Callable[[], int]:
    """One unit = ``n_steps`` random-action steps of one MiniGrid env (reset on episode end)."""
    env = gym.make(env_id)
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(0, cast(gym.spaces.Discrete, env.action_space).n, n_steps).tolist()

    def unit() -> int:
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
        return n_steps

    return unit


def vec_unit(venv: VecEnv, n_frames: int, seed: int = 0) -> Callable[[], int]:
    """One unit = about ``n_frames`` frames (summed over copies) of random-action VecEnv steps."""
    venv.reset()
    n_steps = max(1, n_frames // venv.num_envs)
    actions = np.random.default_rng(seed).integers(0, cast(gym.spaces.Discrete, venv.action_space).n, (n_steps, venv.num_envs))

    def unit() -> int:
        for a in actions:
            venv.step(a)
        return n_steps * venv.num_envs

    return unit


def ppo_unit(venv: VecEnv, seed: int = 0) -> Callable[[], int]:
    """One unit = one SB3 PPO iteration: collect 512 frames, then 10 epochs of minibatches of 128."""
    model = PPO(
        "MlpPolicy", venv, n_steps=FRAMES_PER_ROLLOUT // venv.num_envs, batch_size=128, n_epochs=10, seed=seed, device="cpu"
    )

    def unit() -> int:
        model.learn(FRAMES_PER_ROLLOUT, reset_num_timesteps=False)
        return FRAMES_PER_ROLLOUT

    return unit


def ppo_collect_seconds(venv: VecEnv, repeats: int, seed: int = 0) -> float:
    """Seconds SB3 PPO takes to collect one 512-frame batch (policy inference + env steps)."""
    model = PPO("MlpPolicy", venv, n_steps=FRAMES_PER_ROLLOUT // venv.num_envs, seed=seed, device="cpu")
    _, callback = model._setup_learn(FRAMES_PER_ROLLOUT * (repeats + 1), callback=None)
    callback.on_training_start(locals(), globals())
    model.collect_rollouts(venv, callback, model.rollout_buffer, model.n_steps)  # warm-up
    start = time.perf_counter()
    for _ in range(repeats):
        model.collect_rollouts(venv, callback, model.rollout_buffer, model.n_steps)
    return (time.perf_counter() - start) / repeats
