"""Time one MAML meta-iteration against one SB3 PPO iteration on the same tabular world.

``python -m cfb_sb3.benchmarks.maml [--threads N] [--iterations K]`` prints seconds per iteration and the
ratio, measured in one run: MAML with Table 1's defaults (meta-batch 4, 512 + 512 frames per task,
second order, GAE estimator) against PPO (512 frames, 10 epochs, batch 128) on a Gymnasium env that
steps the same :class:`~cfb_sb3.core.cmdp.TabularModel` (WindyPickUpKey-v0's true interventional model).
"""

from __future__ import annotations

import argparse
import time
from typing import cast

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import PPO
from windy_minigrid import WindyMiniGridEnv

from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.maml.maml import MAML, default_policy_kwargs


class TabularGymEnv(gym.Env):
    """A Gymnasium env stepping a :class:`TabularModel` one copy at a time (what PPO is timed on).

    :param model: the world.
    :param obs_table: (S, obs_dim) observation of each state.
    :param max_steps: time limit.
    """

    def __init__(self, model: TabularModel, obs_table: np.ndarray, max_steps: int = 512) -> None:
        self.model, self.obs_table, self.max_steps = model, np.asarray(obs_table, np.float32), max_steps
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.obs_table.shape[1],), np.float32)
        self.action_space = gym.spaces.Discrete(model.n_actions)
        self._t_cum = np.cumsum(model.transition, -1)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.s = int(self.np_random.choice(self.model.n_states, p=self.model.initial))
        self.t = 0
        return self.obs_table[self.s], {}

    def step(self, action):
        a = int(action)
        r = float(self.model.reward[self.s, a])
        self.s = min(int(np.searchsorted(self._t_cum[self.s, a], self.np_random.random())), self.model.n_states - 1)
        self.t += 1
        return self.obs_table[self.s], r, bool(self.model.terminal[self.s]), self.t >= self.max_steps, {}


def main(argv: list[str] | None = None) -> None:
    import windy_minigrid  # noqa: F401  (registers the envs)

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--env-id", default="WindyPickUpKey-v0")
    args = parser.parse_args(argv)
    if args.threads:
        th.set_num_threads(args.threads)
    cmdp = cast(WindyMiniGridEnv, gym.make(args.env_id).unwrapped).to_cmdp()
    model = TabularModel.from_cmdp(cmdp)
    obs = cmdp.obs_table

    maml = MAML("MlpPolicy", [model] * 4, [obs] * 4, meta_batch_size=4, seed=0)
    maml.learn(1)  # warm-up
    t0 = time.perf_counter()
    maml.learn(args.iterations)
    t_maml = (time.perf_counter() - t0) / args.iterations

    ppo = PPO(
        "MlpPolicy",
        TabularGymEnv(model, obs),
        n_steps=512,
        batch_size=128,
        n_epochs=10,
        policy_kwargs=default_policy_kwargs(),
        seed=0,
    )
    ppo.learn(512)  # warm-up
    t0 = time.perf_counter()
    ppo.learn(512 * args.iterations, reset_num_timesteps=False)
    t_ppo = (time.perf_counter() - t0) / args.iterations

    print(f"{args.env_id}: S={model.n_states}, obs_dim={obs.shape[1]}, torch threads={th.get_num_threads()}")
    print(f"MAML meta-iteration (meta-batch 4, 512+512 frames/task, second order): {t_maml:.3f} s")
    print(f"PPO iteration (512 frames, 10 epochs, batch 128):                    {t_ppo:.3f} s")
    print(f"ratio MAML / PPO: {t_maml / t_ppo:.2f}")


if __name__ == "__main__":
    main()
