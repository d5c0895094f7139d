"""Learnability: SB3 PPO from a random initialisation reaches the wind-blind optimum (expensive).

For source task 0 of each family (strong confounding), stepped exactly through
:class:`~cfb_sb3.tabular_envs.tabular_vec_env.TabularVecEnv`, PPO with Table 2's hyperparameters must bring the mean
undiscounted return of its last 100 episodes (SB3's ``ep_info_buffer``) within 0.1 of the exact
undiscounted value of the wind-blind optimal policy (planned with the env's discount, 0.99) inside
the paper's adaptation budget of 4,000 iterations × 512 frames.  Training stops as soon as it gets
there; the frames it took are printed and written to ``results/learnability.csv`` with the command,
the PPO hyperparameters and the library versions.

Hyperparameters: Table 2's, unchanged (:data:`LEARNABILITY_PPO_KWARGS`).  History: with the first
shaping potential (plain lava-free path length, which runs *through* the windy passages) PPO stalled
at a 100-episode mean of 0.10 on WindyPickUpKey-v0 (optimum 1.348 then) through 435k frames, at
every entropy coefficient tried (1e-4, 0.01, 0.05): it walked to the mouth of the passage and
stopped, because crossing is lethal and the calm detour first lost shaping reward.  The potential
now counts a passage cell as five cells, so it points along the calm corridor (``envs/core.py``).

Run: ``pytest -m expensive tests/test_learnability.py -s``.
"""

from __future__ import annotations

import csv
import fcntl
import platform
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import sb3_contrib
import stable_baselines3
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from cfb_sb3.common.adaptation import adapt
from cfb_sb3.common.policies import TABLE2_PPO_KWARGS
from cfb_sb3.windy.tasks import compile_task

ENV_IDS = ["WindyPickUpKey-v0", "WindyGoToDoor-v0", "WindyGoToGoal-v0"]
BUDGET_ITERATIONS = 4000  # paper: 4,000 adaptation iterations of 512 frames
TOLERANCE = 0.1
WINDOW = 100  # episodes in SB3's ep_info_buffer
#: Table 2's PPO hyperparameters
LEARNABILITY_PPO_KWARGS = dict(TABLE2_PPO_KWARGS)
RESULTS = Path(__file__).resolve().parents[1] / "results" / "learnability.csv"
FIELDS = [
    "env_id",
    "task",
    "confounding",
    "optimum_return",
    "threshold",
    "reached",
    "frames",
    "iterations",
    "final_window_return",
    "fps",
    "wall_time_s",
    "seed",
    "ppo_kwargs",
    "command",
    "versions",
]


class StopAtReturn(BaseCallback):
    """Stop once the mean return of the last ``window`` episodes reaches ``threshold``."""

    def __init__(self, threshold: float, window: int = WINDOW) -> None:
        super().__init__()
        self.threshold = threshold
        self.window = window
        self.reached_at: int | None = None
        self.last_mean = float("nan")

    def _on_step(self) -> bool:
        return self.reached_at is None

    def _on_rollout_end(self) -> None:
        buffer = self.model.ep_info_buffer
        if buffer is None or len(buffer) < self.window:
            return
        self.last_mean = float(np.mean([ep["r"] for ep in buffer]))
        if self.n_calls % (50 * 512) == 0:  # progress, visible with -s
            print(f"  {self.num_timesteps} frames: {self.window}-episode mean return {self.last_mean:.3f}", file=sys.stderr)
        if self.last_mean >= self.threshold:
            self.reached_at = int(self.num_timesteps)


def _write_row(row: dict) -> None:
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    with open(RESULTS.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        rows = []
        if RESULTS.exists():
            with open(RESULTS, newline="") as handle:
                rows = [r for r in csv.DictReader(handle) if r["env_id"] != row["env_id"]]
        rows.append({k: row[k] for k in FIELDS})
        rows.sort(key=lambda r: ENV_IDS.index(r["env_id"]) if r["env_id"] in ENV_IDS else len(ENV_IDS))
        tmp = RESULTS.with_suffix(".tmp")
        with open(tmp, "w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=FIELDS)
            writer.writeheader()
            writer.writerows(rows)
        tmp.replace(RESULTS)


@pytest.mark.expensive
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_ppo_reaches_wind_blind_optimum(env_id: str) -> None:
    cmdp = compile_task(env_id, 0, domain="source", confounding="strong")
    optimum = cmdp.evaluate(cmdp.optimal_policy(), gamma=1.0)
    threshold = optimum - TOLERANCE
    stopper = StopAtReturn(threshold)
    seed = 0
    start = time.perf_counter()
    curve = adapt(
        None,
        env_id,
        0,
        domain="source",
        seed=seed,
        n_iterations=BUDGET_ITERATIONS,
        method="ppo",
        env_kwargs={"confounding": "strong"},
        ppo_kwargs={k: v for k, v in LEARNABILITY_PPO_KWARGS.items() if k != "n_steps"},
        callback=stopper,
    )
    wall = time.perf_counter() - start
    frames = stopper.reached_at if stopper.reached_at is not None else int(curve["timesteps"].iloc[-1])
    row = dict(
        env_id=env_id,
        task=0,
        confounding="strong",
        optimum_return=f"{optimum:.4f}",
        threshold=f"{threshold:.4f}",
        reached=stopper.reached_at is not None,
        frames=frames,
        iterations=frames // TABLE2_PPO_KWARGS["n_steps"],
        final_window_return=f"{stopper.last_mean:.4f}",
        fps=f"{frames / wall:.0f}",
        wall_time_s=f"{wall:.1f}",
        seed=seed,
        ppo_kwargs=repr(LEARNABILITY_PPO_KWARGS),
        command="pytest -m expensive tests/test_learnability.py -s",
        versions=(
            f"python {platform.python_version()}; stable-baselines3 {stable_baselines3.__version__}; "
            f"sb3-contrib {sb3_contrib.__version__}; torch {th.__version__}; numpy {np.__version__}"
        ),
    )
    _write_row(row)
    print(f"\n{env_id}: {row}", file=sys.stderr)
    assert stopper.reached_at is not None, (
        f"{env_id}: PPO's {WINDOW}-episode mean return {stopper.last_mean:.3f} did not reach {threshold:.3f} "
        f"(optimum {optimum:.3f} − {TOLERANCE}) within {BUDGET_ITERATIONS} × 512 frames"
    )
