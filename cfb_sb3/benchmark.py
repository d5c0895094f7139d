"""``cfb bench``: environment and SB3 PPO throughput, all measured in one run, printed as a Markdown table.

Measured (random actions drawn beforehand, so only stepping is timed):

* MiniGrid ``WindyPickUpKey-v0`` steps/s vs :class:`~cfb_sb3.vec_env.TabularVecEnv` steps/s (over all
  copies) at 1, 16 and 256 copies of the compiled task, with the ratios;
* SB3 PPO frames/s (``n_steps * n_envs = 512`` per rollout, 10 epochs, batch 128, ``MlpPolicy``, CPU)
  on the MiniGrid env (``DummyVecEnv``), on ``TabularVecEnv`` and on a free VecEnv that does nothing
  (SB3's own ceiling), with the ratio tabular / free;
* if :mod:`cfb_sb3.posterior` and :mod:`cfb_sb3.identification` are importable: the time of one
  posterior draw on ``WindyGoToGoal-v0`` (the largest task) next to the time SB3 PPO takes to collect
  one 512-frame batch there, and :class:`~cfb_sb3.vec_env.PosteriorVecEnv` steps/s next to
  ``TabularVecEnv``'s.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

import cfb_sb3  # noqa: F401  (registers the envs)
from cfb_sb3.vec_env import PosteriorVecEnv, TabularVecEnv, sparse_rows

__all__ = ["FreeVecEnv", "add_cli_arguments", "cli_help", "interleaved_rates", "run_benchmark", "run_cli"]

#: a stock MiniGrid env of similar size, whose step renders the egocentric observation as MiniGrid does
REFERENCE_TASK = "MiniGrid-LavaCrossingS9N1-v0"

cli_help = "measure MiniGrid vs tabular env stepping and SB3 PPO throughput; print a Markdown table"

TASK = "WindyPickUpKey-v0"
LARGEST_TASK = "WindyGoToGoal-v0"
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


def _posterior_samplers() -> tuple[Any, Any, Any] | None:
    try:
        from cfb_sb3.identification import exact_statistics, manski_bounds
        from cfb_sb3.posterior import PosteriorSampler
    except ImportError:
        return None
    return PosteriorSampler, manski_bounds, exact_statistics


# ------------------------------------------------------------------------------ report
def run_benchmark(quick: bool = False, seed: int = 0) -> list[dict[str, str]]:
    """Measure everything; return the table rows (``measurement``, ``value``, ``ratio``, ``note``)."""
    env_rounds = 2 if quick else 15
    ppo_rounds = 1 if quick else 8
    rows: list[dict[str, str]] = []

    def add(measurement: str, value: str, ratio: str = "", note: str = "") -> None:
        rows.append({"measurement": measurement, "value": value, "ratio": ratio, "note": note})

    cmdp = cast(Any, gym.make(TASK).unwrapped).to_cmdp(with_demonstrator=False)
    copies = (1, 16, 256)
    import minigrid  # noqa: F401  (registers MiniGrid's own envs: the reference for MiniGrid's stepping cost)

    units = {"minigrid": minigrid_unit(TASK, 2048, seed), "reference": minigrid_unit(REFERENCE_TASK, 2048, seed)}
    for n in copies:
        units[f"tab{n}"] = vec_unit(TabularVecEnv(cmdp, n, seed=seed), 2048 * n if n < 256 else 2**18, seed)
    rate = interleaved_rates(units, env_rounds)
    mg, ref = rate["minigrid"], rate["reference"]
    add(f"MiniGrid {TASK} steps/s", f"{mg:,.0f}", "1×", "gymnasium.make, one env, random actions")
    add(
        f"MiniGrid {REFERENCE_TASK} steps/s",
        f"{ref:,.0f}",
        f"{ref / mg:,.2f}× {TASK}",
        "MiniGrid's own stepping (egocentric image observation every step), for reference",
    )
    for n in copies:
        tab = rate[f"tab{n}"]
        add(
            f"TabularVecEnv steps/s, {n} cop{'y' if n == 1 else 'ies'}",
            f"{tab:,.0f}",
            f"{tab / mg:,.1f}× {TASK}; {tab / ref:,.0f}× {REFERENCE_TASK}",
            "summed over copies",
        )

    obs_dim = cmdp.obs_table.shape[1]
    fps = interleaved_rates(
        {
            "minigrid": ppo_unit(DummyVecEnv([lambda: gym.make(TASK)] * PPO_ENVS), seed),
            "tabular": ppo_unit(TabularVecEnv(cmdp, PPO_ENVS, seed=seed), seed),
            "free": ppo_unit(FreeVecEnv(PPO_ENVS, obs_dim, cmdp.n_actions), seed),
        },
        ppo_rounds,
    )
    ppo_note = f"{PPO_ENVS} envs × {FRAMES_PER_ROLLOUT // PPO_ENVS} steps, 10 epochs, batch 128"
    add(
        "PPO frames/s on MiniGrid (DummyVecEnv)",
        f"{fps['minigrid']:,.0f}",
        f"{fps['minigrid'] / fps['free']:.2f}× free",
        ppo_note,
    )
    add(
        "PPO frames/s on TabularVecEnv",
        f"{fps['tabular']:,.0f}",
        f"{fps['tabular'] / fps['free']:.2f}× free",
        "goal ≥ 0.85× free",
    )
    add("PPO frames/s on free VecEnv", f"{fps['free']:,.0f}", "1×", "SB3's own ceiling")

    found = _posterior_samplers()
    if found is None:
        add("posterior draw", "skipped", "", "cfb_sb3.posterior / cfb_sb3.identification not importable")
        return rows
    sampler_cls, manski_bounds, exact_statistics = found
    big_env = cast(Any, gym.make(LARGEST_TASK).unwrapped)
    big = big_env.to_cmdp()
    bounds = manski_bounds(
        exact_statistics(big), big.n_states, big.n_actions, big.reward_range, support=big_env.successor_support()
    )
    sampler = sampler_cls(bounds, seed=seed)
    n_draws = 5 if quick else 50
    sampler.sample()
    start = time.perf_counter()
    for _ in range(n_draws):
        sampler.sample()
    draw = (time.perf_counter() - start) / n_draws
    collect = ppo_collect_seconds(TabularVecEnv(big, PPO_ENVS, seed=seed), 2 if quick else 10, seed)
    add(
        f"posterior draw, {LARGEST_TASK} ({big.n_states} states)",
        f"{draw * 1e3:.2f} ms",
        f"{draw / collect:.3f}× one batch",
        "PosteriorSampler.sample(), Manski bounds, local support",
    )
    model = sampler.sample()
    start = time.perf_counter()
    for _ in range(n_draws):
        sparse_rows(model.transition, model.reward, model.terminal, model.transition_reward)
    store = (time.perf_counter() - start) / n_draws
    add(
        "PosteriorVecEnv: store one draw (sparse CDF rows)",
        f"{store * 1e3:.2f} ms",
        f"{store / collect:.3f}× one batch",
        "per draw, on top of the sampler",
    )
    collect_note = (
        f"collect_rollouts only (policy inference + TabularVecEnv), {PPO_ENVS} envs × {FRAMES_PER_ROLLOUT // PPO_ENVS}"
    )
    add(f"PPO collect one {FRAMES_PER_ROLLOUT}-frame batch, {LARGEST_TASK}", f"{collect * 1e3:.1f} ms", "1×", collect_note)
    obs = big.obs_table
    units = {"tabular": vec_unit(TabularVecEnv(big, 16, seed=seed), 2**14, seed)}
    posts: dict[str, PosteriorVecEnv] = {}
    for key, resample, lazy in (("never", "never", False), ("reset", "reset", False), ("lazy", "reset", True)):
        posts[key] = PosteriorVecEnv(
            sampler, 16, obs_tables=obs, max_steps=int(big.horizon), resample=resample, seed=seed, lazy=lazy
        )
        units[key] = vec_unit(posts[key], 2**14, seed)
    rate = interleaved_rates(units, env_rounds)
    frames = (env_rounds + 1) * 2**14  # the warm-up pass included
    add(f"TabularVecEnv steps/s, 16 copies, {LARGEST_TASK}", f"{rate['tabular']:,.0f}", "1×", "")
    notes = {
        "never": "stepping only",
        "reset": "a full draw at every reset; random actions end episodes often",
        "lazy": "lazy=True: a world per reset, its rows drawn when first stepped from; goal ≥ 0.5× resample='never'",
    }
    for key in ("never", "reset", "lazy"):
        draws = int(sum(posts[key].get_attr("n_draws")))
        resample = "never" if key == "never" else "reset"
        add(
            f"PosteriorVecEnv steps/s, 16 copies, resample={resample!r}{', lazy=True' if key == 'lazy' else ''}",
            f"{rate[key]:,.0f}",
            f"{rate[key] / rate['tabular']:.2f}× tabular; {rate[key] / rate['never']:.2f}× resample='never'",
            f"{notes[key]} ({frames / draws:,.0f} frames per draw)",
        )
    return rows


def to_markdown(rows: list[dict[str, str]]) -> str:
    lines = ["| measurement | value | ratio | note |", "|---|---:|---:|---|"]
    lines += [f"| {r['measurement']} | {r['value']} | {r['ratio']} | {r['note']} |" for r in rows]
    return "\n".join(lines)


def machine_line(load_at_start: float | None = None) -> str:
    """Versions, CPUs and the machine's load (1-minute load average; at the start of the run when given, and now)."""
    import stable_baselines3

    load = f"{load_at_start:.2f} at start, " if load_at_start is not None else ""
    return (
        f"python {platform.python_version()}, numpy {np.__version__}, torch {th.__version__} "
        f"({th.get_num_threads()} threads), stable-baselines3 {stable_baselines3.__version__}, "
        f"{os.cpu_count()} CPUs, {platform.machine()}; load average {load}{os.getloadavg()[0]:.2f} at end"
    )


def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``cfb bench``."""
    parser.add_argument("--quick", action="store_true", help="short timings (for tests); numbers are noisy")
    parser.add_argument(
        "--large",
        action="store_true",
        help="instead: the sparse generic pipeline on generated CMDPs of 1,000 / 10,000 / 100,000 states",
    )
    parser.add_argument("--out", type=Path, default=None, help="also write the table: .csv as CSV, else Markdown")
    parser.add_argument("--seed", type=int, default=0, help="seed of actions, envs and PPO")
    parser.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch.set_num_threads for the PPO runs (1: small MLPs, no oversubscription)",
    )


def run_cli(args: argparse.Namespace) -> int:
    """Run the benchmark, print the Markdown table, optionally write it to ``--out``."""
    if args.torch_threads < 1:
        raise ValueError(f"--torch-threads must be a positive integer, got {args.torch_threads}")
    th.set_num_threads(int(args.torch_threads))
    load = os.getloadavg()[0]
    if getattr(args, "large", False):
        from cfb_sb3.benchmark_large import run_large  # a separate, slower benchmark

        rows = run_large(seed=int(args.seed), quick=bool(args.quick))
    else:
        rows = run_benchmark(quick=bool(args.quick), seed=int(args.seed))
    flags = (" --large" if getattr(args, "large", False) else "") + (" --quick" if args.quick else "")
    text = f"{to_markdown(rows)}\n\n{machine_line(load)}; command: cfb bench{flags}\n"
    print(text, end="")
    if args.out is not None:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        if out.suffix.lower() == ".csv":
            with out.open("w", newline="") as handle:
                writer = csv.DictWriter(handle, fieldnames=["measurement", "value", "ratio", "note"])
                writer.writeheader()
                writer.writerows(rows)
        else:
            out.write_text(text)
    return 0
