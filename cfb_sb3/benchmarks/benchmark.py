"""``cfb bench``: environment and SB3 PPO throughput, all measured in one run, printed as a Markdown table.

Measured (random actions drawn beforehand, so only stepping is timed):

* MiniGrid ``WindyPickUpKey-v0`` steps/s vs :class:`~cfb_sb3.tabular_envs.tabular_vec_env.TabularVecEnv` steps/s (over all
  copies) at 1, 16 and 256 copies of the compiled task, with the ratios;
* SB3 PPO frames/s (``n_steps * n_envs = 512`` per rollout, 10 epochs, batch 128, ``MlpPolicy``, CPU)
  on the MiniGrid env (``DummyVecEnv``), on ``TabularVecEnv`` and on a free VecEnv that does nothing
  (SB3's own ceiling), with the ratio tabular / free;
* if :mod:`cfb_sb3.posterior.sampler` and :mod:`cfb_sb3.identification.bounds` are importable: the time of one
  posterior draw on ``WindyGoToGoal-v0`` (the largest task) next to the time SB3 PPO takes to collect
  one 512-frame batch there, and :class:`~cfb_sb3.tabular_envs.posterior_vec_env.PosteriorVecEnv` steps/s next to
  ``TabularVecEnv``'s.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import time
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.vec_env import DummyVecEnv

import windy_minigrid  # noqa: F401  (registers the envs)
from cfb_sb3.benchmarks.units import (
    FRAMES_PER_ROLLOUT,
    PPO_ENVS,
    FreeVecEnv,
    interleaved_rates,
    minigrid_unit,
    ppo_collect_seconds,
    ppo_unit,
    vec_unit,
)
from cfb_sb3.tabular_envs.posterior_vec_env import PosteriorVecEnv
from cfb_sb3.tabular_envs.tabular_vec_env import TabularVecEnv, sparse_rows

__all__ = ["FreeVecEnv", "add_cli_arguments", "cli_help", "interleaved_rates", "run_benchmark", "run_cli"]

#: a stock MiniGrid env of similar size, whose step renders the egocentric observation as MiniGrid does
REFERENCE_TASK = "MiniGrid-LavaCrossingS9N1-v0"

cli_help = "measure MiniGrid vs tabular env stepping and SB3 PPO throughput; print a Markdown table"

TASK = "WindyPickUpKey-v0"
LARGEST_TASK = "WindyGoToGoal-v0"


def _posterior_samplers() -> tuple[Any, Any, Any] | None:
    try:
        from cfb_sb3.identification.bounds import exact_statistics, manski_bounds
        from cfb_sb3.posterior.sampler import PosteriorSampler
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
        add("posterior draw", "skipped", "", "cfb_sb3.posterior.sampler / cfb_sb3.identification.bounds not importable")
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
    parser.add_argument(
        "--engine",
        choices=["ppo", "recurrent"],
        default=None,
        help="instead: the batched engine's per-learner speed against SB3 (PPO) or sb3-contrib (RecurrentPPO, Table 3) "
        "at K = 1, 5, 15, 45, both interleaved in this process",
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
    engine = getattr(args, "engine", None)
    if engine is not None:
        return _run_engine_benchmark(engine, quick=bool(args.quick), load=load, out=args.out)
    if getattr(args, "large", False):
        from cfb_sb3.benchmarks.large import run_large  # a separate, slower benchmark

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


def _run_engine_benchmark(engine: str, *, quick: bool, load: float, out: Path | None) -> int:
    """``cfb bench --engine ppo|recurrent``: the batched engine against SB3, ratios measured in one run."""
    from cfb_sb3.batched.benchmark import engine_speed, recurrent_engine_speed, summarise

    ks = (1, 5) if quick else (1, 5, 15, 45)
    measure = engine_speed if engine == "ppo" else recurrent_engine_speed
    frame = measure(ks, n_iterations=2, repeats=1 if quick else 2)
    table = summarise(frame)
    text = (
        f"{table.to_string(index=False, float_format=lambda v: f'{v:.3g}')}\n\n{machine_line(load)}; "
        f"command: cfb bench --engine {engine}{' --quick' if quick else ''}\n"
    )
    print(text, end="")
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        if out.suffix.lower() == ".csv":
            frame.to_csv(out, index=False)
        else:
            out.write_text(text)
    return 0
