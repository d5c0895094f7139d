"""``cfb bench --large``: the generic pipeline on generated confounded CMDPs of 1,000 to 100,000 states.

A generated world (:func:`generate_demonstrations`): ``S`` states on a ring, ``X = 5`` actions moving by
``-2 … +2`` cells, a hidden wind ``U ∈ {-1, 0, +1}`` adding to every move (so 7 successors per state), lava
cells (−1, terminal) and goal cells (+1, terminal) scattered at random, a step cost of −0.01.  The
demonstrator feels the wind: it steers towards the nearest goal counting the wind, waits when the wind
would blow it into lava, and acts at random 20% of the time; episodes start anywhere and last at most
``horizon`` steps.  Its logs (``n_rows`` rows) go through the pipeline a user with their own discrete logs
would run: a DataFrame → :func:`~cfb_sb3.identification.bounds.manski_bounds` (``support="observed"``, sparse) →
:class:`~cfb_sb3.posterior.sampler.PosteriorSampler` →
:class:`~cfb_sb3.tabular_envs.posterior_vec_env.PosteriorVecEnv` with lazily drawn
worlds, one per episode.  Measured per size, each in its own process (so that the peak resident memory is
that size's): bounds time, one full draw, the lazily drawing env's steps/s with ``resample="reset"``
(random actions), peak memory; and, at the largest size, SB3 PPO's frames/s in lazily drawn worlds next to
the same PPO on :class:`~cfb_sb3.benchmarks.units.FreeVecEnv` (round-robin timing).
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import time
from typing import Any

import numpy as np
import pandas as pd

__all__ = ["generate_demonstrations", "measure_size", "run_large"]

SIZES = (1_000, 10_000, 100_000)
N_ACTIONS = 5
MOVES = np.array([-2, -1, 0, 1, 2])
WINDS = np.array([-1, 0, 1])


def _world(n_states: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(lava, goal, wind_probs)`` of a generated ring world."""
    rng = np.random.default_rng(seed)
    kind = rng.random(n_states)
    lava, goal = kind < 0.02, kind > 0.99
    windy = rng.random(n_states) < 0.3  # gusty cells: the wind blows 70% of the time
    wind = np.where(windy[:, None], [0.35, 0.3, 0.35], [0.02, 0.96, 0.02])
    return lava, goal, wind


def generate_demonstrations(n_states: int, n_rows: int, horizon: int = 100, seed: int = 0) -> pd.DataFrame:
    """Logs of the wind-feeling demonstrator in a generated ring world (module docstring), ``n_rows`` rows at least.

    :param n_states: ``S``.
    :param n_rows: rows to generate (whole episodes: a few more).
    :param horizon: time limit of an episode.
    :param seed: seed of the world and of the demonstrations.
    """
    lava, goal, wind = _world(n_states, seed)
    terminal = lava | goal
    rng = np.random.default_rng(seed + 1)
    goals = np.flatnonzero(goal)
    pos = np.arange(n_states)
    # signed ring distance to the nearest goal, as the demonstrator's compass
    ahead = (goals[np.searchsorted(goals, pos) % len(goals)] - pos) % n_states
    behind = (pos - goals[np.searchsorted(goals, pos, side="right") - 1]) % n_states
    toward = np.where(ahead <= behind, 1, -1)
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("episode", "t", "state", "action", "reward", "next_state", "term")}
    n_par = max(1, min(20_000, n_rows // horizon))
    episode, done_rows = 0, 0
    while done_rows < n_rows:
        starts = rng.choice(np.flatnonzero(~terminal), n_par)
        s, alive, ep = starts, np.ones(n_par, dtype=bool), episode + np.arange(n_par)
        for t in range(horizon):
            idx = np.flatnonzero(alive)
            if idx.size == 0:
                break
            st = s[idx]
            u = WINDS[(rng.random(idx.size)[:, None] > np.cumsum(wind[st], 1)).sum(1)]
            want = np.clip(toward[st] * np.minimum(np.minimum(ahead[st], behind[st]), 2) - u, -2, 2)
            x = want + 2
            safe = ~lava[(st + want + u) % n_states]
            x = np.where(safe, x, 2)  # the wind would blow it into lava: wait
            x = np.where(rng.random(idx.size) < 0.2, rng.integers(0, N_ACTIONS, idx.size), x)
            moving = x != 2
            nxt = np.where(moving, (st + MOVES[x] + u) % n_states, st)
            r = np.where(lava[nxt], -1.0, np.where(goal[nxt], 1.0, -0.01))
            for key, val in (("episode", ep[idx]), ("t", np.full(idx.size, t)), ("state", st), ("action", x)):
                cols[key].append(val)
            cols["reward"].append(r)
            cols["next_state"].append(nxt)
            cols["term"].append(terminal[nxt])
            s = s.copy()
            s[idx] = nxt
            alive[idx[terminal[nxt]]] = False
            done_rows += idx.size
        episode += n_par
    out = {k: np.concatenate(v) for k, v in cols.items()}
    term = out.pop("term")
    df = pd.DataFrame(out)
    df.insert(0, "task", 0)
    df["terminated"] = term
    df["truncated"] = False
    return df.sort_values(["episode", "t"], kind="stable").reset_index(drop=True)


def binary_obs(n_states: int) -> np.ndarray:
    """(S, ceil(log2 S)) float32 binary code of every state: a compact observation for an MlpPolicy."""
    bits = max(1, int(np.ceil(np.log2(n_states))))
    return ((np.arange(n_states)[:, None] >> np.arange(bits)) & 1).astype(np.float32)


def _peak_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # kilobytes on Linux


def measure_size(n_states: int, n_rows: int, seed: int = 0, ppo: bool = False, quick: bool = False) -> dict[str, Any]:
    """One size's measurements (run in a fresh process for a meaningful peak memory)."""
    import torch as th

    from cfb_sb3.benchmarks.units import FreeVecEnv, interleaved_rates, ppo_unit, vec_unit
    from cfb_sb3.identification.bounds import manski_bounds
    from cfb_sb3.posterior.sampler import PosteriorSampler
    from cfb_sb3.tabular_envs.posterior_vec_env import PosteriorVecEnv

    th.set_num_threads(1)
    out: dict[str, Any] = {"states": n_states}
    start = time.perf_counter()
    df = generate_demonstrations(n_states, n_rows, seed=seed)
    out["rows"] = len(df)
    out["generate_s"] = time.perf_counter() - start
    start = time.perf_counter()
    bounds = manski_bounds(df, n_states, N_ACTIONS, (-1.0, 1.0), support="observed", sparse=True)
    out["bounds_s"] = time.perf_counter() - start
    out["support_entries"] = int(getattr(bounds, "nnz", 0))
    vacuous = getattr(bounds, "vacuous", None)
    out["vacuous_states"] = 0 if vacuous is None else int(vacuous.sum())
    del df
    start = time.perf_counter()
    sampler = PosteriorSampler(bounds, seed=seed)
    sampler.lazy_rows()  # (built by the constructor for sparse bounds)
    out["row_tables_s"] = time.perf_counter() - start
    start = time.perf_counter()
    try:
        sampler.sample()
        out["draw_s"] = time.perf_counter() - start
    except ValueError as err:  # the vacuous rows of a whole world would not fit (FULL_DRAW_MAX_ENTRIES)
        out["draw_error"] = str(err).split(";")[0]
    obs = binary_obs(n_states)
    env = PosteriorVecEnv(sampler, 16, obs_tables=obs, max_steps=100, resample="reset", seed=seed, lazy=True)
    rate = interleaved_rates({"lazy": vec_unit(env, 2**12 if quick else 2**14, seed)}, 1 if quick else 4)
    out["lazy_steps_per_s"] = rate["lazy"]
    out["frames_per_world"] = (2 if quick else 5) * (2**12 if quick else 2**14) / max(1, sum(env.get_attr("n_draws")))
    del env, rate
    if ppo:
        venv = PosteriorVecEnv(sampler, 8, obs_tables=obs, max_steps=100, resample="reset", seed=seed, lazy=True)
        fps = interleaved_rates(
            {"lazy": ppo_unit(venv, seed), "free": ppo_unit(FreeVecEnv(8, obs.shape[1], N_ACTIONS, max_steps=100), seed)},
            1 if quick else 6,
        )
        out["ppo_lazy_fps"], out["ppo_free_fps"] = fps["lazy"], fps["free"]
        out["ppo_worlds"] = int(sum(venv.get_attr("n_draws")))
    out["peak_gib"] = _peak_gib()
    return out


def _child(args: tuple[int, int, int, bool, bool], queue: mp.Queue) -> None:
    try:
        queue.put(measure_size(*args))
    except Exception as err:  # reported in the parent's table
        queue.put({"states": args[0], "error": f"{type(err).__name__}: {err}"})


def run_large(
    sizes: tuple[int, ...] = SIZES, rows: tuple[int, ...] | None = None, seed: int = 0, quick: bool = False
) -> list[dict[str, str]]:
    """Measure every size in its own process; return the table rows (``measurement``, ``value``, ``ratio``, ``note``)."""
    rows = rows or tuple(10 * n for n in sizes)
    if len(rows) != len(sizes):
        raise ValueError(f"give one row count per size, got sizes={sizes} and rows={rows}")
    ctx = mp.get_context("spawn")
    results = []
    for i, (n, k) in enumerate(zip(sizes, rows, strict=True)):
        queue = ctx.Queue()
        proc = ctx.Process(target=_child, args=((int(n), int(k), seed, i == len(sizes) - 1, quick), queue))
        proc.start()
        results.append(queue.get())
        proc.join()
    table: list[dict[str, str]] = []

    def add(measurement: str, value: str, ratio: str = "", note: str = "") -> None:
        table.append({"measurement": measurement, "value": value, "ratio": ratio, "note": note})

    for r in results:
        label = f"{r['states']:,} states"
        if "error" in r:
            add(f"{label}: failed", r["error"])
            continue
        add(
            f"{label}: bounds (manski_bounds, sparse)",
            f"{r['bounds_s']:.1f} s",
            "",
            f"{r['rows']:,} rows, {r['support_entries']:,} support entries, {r['vacuous_states']:,} states never left "
            f"(implicit rows)",
        )
        add(
            f"{label}: one full draw (sample())",
            f"{r['draw_s']:.2f} s" if "draw_s" in r else "refused",
            "",
            f"PosteriorSampler (its row tables) built once: {r['row_tables_s']:.1f} s"
            + (f"; ValueError: {r['draw_error']}" if "draw_error" in r else ""),
        )
        add(
            f"{label}: PosteriorVecEnv steps/s, resample='reset', lazy=True",
            f"{r['lazy_steps_per_s']:,.0f}",
            "",
            f"16 copies, random actions, {r['frames_per_world']:,.0f} frames per world",
        )
        add(f"{label}: peak memory", f"{r['peak_gib']:.2f} GiB", "", "resident, the whole process (data, bounds, tables, env)")
        if "ppo_lazy_fps" in r:
            add(
                f"{label}: PPO frames/s in lazily drawn worlds",
                f"{r['ppo_lazy_fps']:,.0f}",
                f"{r['ppo_lazy_fps'] / r['ppo_free_fps']:.2f}× free",
                f"a new world every episode ({r['ppo_worlds']:,} worlds); goal ≥ 0.8× free",
            )
            add(
                f"{label}: PPO frames/s on FreeVecEnv",
                f"{r['ppo_free_fps']:,.0f}",
                "1×",
                "8 envs × 64 steps, 10 epochs, batch 128",
            )
    return table
