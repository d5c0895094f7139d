"""MAML inner-step sweep on a Windy family (issue: "MAML as the paper specifies it").

For each inner step size α and seed: Causal-MAML (Algorithm 1, Table 1 otherwise: outer Adam 3e-4,
512 frames per batch, 512-step episodes in one rollout row) meta-trains, and at each outer budget in
``--budgets`` the exact init value and passage-entry probability of the meta-policy on the five target
tasks are recorded, with the mean ``meta/inner_kl`` and the exact ``meta/inner_return_gain`` of the
inner step over the preceding iterations.  Rows are appended per (α, seed) so the sweep resumes.

    python bench/maml_sweep.py --out results/maml-inner-step --inner-lrs 1e-4 1e-3 1e-2 1e-1 --seeds 0 1 2 3 4
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
import pandas as pd
from stable_baselines3.common.callbacks import BaseCallback

import cfb_sb3  # noqa: F401
from cfb_sb3.experiments.diagnostics import TargetTask
from cfb_sb3.experiments.io import atomic_write_csv


class _Record(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.kl: list[float] = []
        self.gain: list[float] = []

    def _on_step(self) -> bool:
        values = self.model.logger.name_to_value
        self.kl.append(float(values.get("meta/inner_kl", np.nan)))
        if "meta/inner_return_gain" in values:
            self.gain.append(float(values["meta/inner_return_gain"]))
        return True


def run_one(env_id: str, variant: str, lr: float, seed: int, budgets: list[int], n_envs: int, norm: str) -> pd.DataFrame:
    import torch as th

    from cfb_sb3.maml import MAML
    from cfb_sb3.posterior.sources import build_sources

    th.set_num_threads(1)
    sources, tables = build_sources(env_id, variant=variant, seed=seed)
    model = MAML("MlpPolicy", sources, tables, seed=seed, inner_lr=lr, n_envs=n_envs, inner_normalization=norm,
                 exact_interval=25)  # fmt: skip
    targets = [TargetTask(env_id, t) for t in range(5)]
    rows, done, start = [], 0, time.time()
    for budget in budgets:
        rec = _Record()
        model.learn(budget - done, callback=rec, log_interval=0, reset_num_timesteps=done == 0)
        done = budget
        for t, target in enumerate(targets):
            m = target.measure(model.policy)
            rows.append(dict(env_id=env_id, variant=variant, inner_lr=lr, inner_normalization=norm, n_envs=n_envs,
                             seed=seed, budget=budget, task=t, init_value=m["init_value"],
                             passage_prob=m["passage_prob"], optimum=m["optimum"],
                             inner_kl=float(np.nanmean(rec.kl)), inner_return_gain=float(np.mean(rec.gain)),
                             seconds=time.time() - start))  # fmt: skip
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True)
    p.add_argument("--env-id", default="WindyPickUpKey-v0")
    p.add_argument("--variant", default="causal", choices=["causal", "naive", "oracle"])
    p.add_argument("--inner-lrs", nargs="+", type=float, default=[1e-4, 1e-3, 1e-2, 1e-1])
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    p.add_argument("--budgets", nargs="+", type=int, default=[300, 1000])
    p.add_argument("--n-envs", type=int, default=1)
    p.add_argument("--inner-normalization", default="frame", choices=["frame", "episode"])
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    csv = out / "sweep.csv"
    done = pd.read_csv(csv) if csv.is_file() else pd.DataFrame()
    key = ("variant", "inner_lr", "inner_normalization", "n_envs", "seed")
    have = set() if done.empty else set(map(tuple, done[list(key)].itertuples(index=False)))
    jobs = [(lr, s) for s in args.seeds for lr in args.inner_lrs
            if (args.variant, lr, args.inner_normalization, args.n_envs, s) not in have]  # fmt: skip
    print(f"{len(have)} runs kept, {len(jobs)} to run", flush=True)
    with ProcessPoolExecutor(args.workers, mp_context=mp.get_context("fork")) as pool:
        common = (args.budgets, args.n_envs, args.inner_normalization)
        futures = {pool.submit(run_one, args.env_id, args.variant, lr, s, *common): (lr, s) for lr, s in jobs}
        for fut in as_completed(futures):
            lr, s = futures[fut]
            try:
                rows = fut.result()
            except Exception as err:
                print(f"FAILED lr={lr} seed={s}: {err!r}", file=sys.stderr, flush=True)
                continue
            done = rows if done.empty else pd.concat([done, rows], ignore_index=True)
            atomic_write_csv(csv, done)
            summary = rows.groupby("budget")[["init_value", "passage_prob", "inner_kl", "inner_return_gain"]].mean()
            print(f"lr={lr} seed={s} ({rows['seconds'].max():.0f} s)\n{summary.round(4).to_string()}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
