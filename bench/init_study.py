"""Initialisation study: exact init values of meta-policies on the target tasks, no adaptation.

Meta-trains each method once per (family, seed) with the experiment spec's settings and writes the
exact true value and passage-entry probability of the meta-policy on every target task
(:func:`cfb_sb3.experiments.diagnostics.init_diagnostics`) to ``OUT/init_diagnostics.csv``, one
(family, method, seed) at a time, so an interrupted study resumes where it stopped.

    python bench/init_study.py --out results/init-study --seeds 0 1 2 \
        --methods pretrained_ppo causal_pretrained_ppo oracle_pretrained_ppo
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import pandas as pd

import cfb_sb3  # noqa: F401
from cfb_sb3.experiments.diagnostics import init_diagnostics
from cfb_sb3.experiments.io import atomic_write_csv
from cfb_sb3.experiments.methods import METHODS
from cfb_sb3.experiments.spec import load_spec

FAMILIES = {"pick-up-key": "WindyPickUpKey-v0", "go-to-door": "WindyGoToDoor-v0", "go-to-goal": "WindyGoToGoal-v0"}


def run_one(family: str, method: str, seed: int, out: str, overrides: dict) -> pd.DataFrame:
    import torch as th

    th.set_num_threads(1)
    spec = load_spec(family).replace(methods=(method,), seeds=(seed,), target_tasks=(0, 1, 2, 3, 4), **overrides)
    root = Path(out) / family
    (root / "models").mkdir(parents=True, exist_ok=True)
    path = root / "models" / f"{method}__seed{seed}.zip"
    start = time.time()
    if METHODS[method].needs_meta_training and not path.is_file():
        METHODS[method].meta_train(spec, seed, path)
    rows = init_diagnostics(spec, root)
    rows.insert(0, "family", family)
    rows["meta_seconds"] = time.time() - start
    return rows


def summarise(rows: pd.DataFrame, n_boot: int = 10_000, seed: int = 0) -> pd.DataFrame:
    """Per family and method: the mean over seeds of the per-seed mean over target tasks, with a 95%
    bootstrap interval over seeds (the seed is the unit: one meta-training per seed)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    per_seed = rows.groupby(["family", "method", "seed"])[["init_value", "passage_prob"]].mean().reset_index()
    out = []
    for (family, method), g in per_seed.groupby(["family", "method"], sort=False):
        rec = {"family": family, "method": method, "n_seeds": len(g)}
        for col in ("init_value", "passage_prob"):
            v = g[col].to_numpy()
            boot = rng.choice(v, size=(n_boot, len(v))).mean(1)
            rec[col] = v.mean()
            rec[f"{col}_lo"], rec[f"{col}_hi"] = np.quantile(boot, [0.025, 0.975])
            rec[f"{col}_per_seed"] = " ".join(f"{x:.3f}" for x in v)
        out.append(rec)
    return pd.DataFrame(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True)
    p.add_argument("--families", nargs="+", default=list(FAMILIES), choices=list(FAMILIES))
    p.add_argument("--methods", nargs="+", required=True, choices=sorted(METHODS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--rediagnose", action="store_true", help="recompute every row from the saved models")
    p.add_argument("--overrides", default="{}", help="JSON of ExperimentSpec fields, e.g. '{\"meta_iterations\": 300}'")
    args = p.parse_args(argv)
    overrides = json.loads(args.overrides)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    csv = out / "init_diagnostics.csv"
    done = pd.read_csv(csv) if csv.is_file() and not args.rediagnose else pd.DataFrame()
    have = set() if done.empty else set(zip(done["family"], done["method"], done["seed"], strict=True))
    jobs = [(f, m, s) for s in args.seeds for f in args.families for m in args.methods if (f, m, s) not in have]
    print(f"{len(have)} (family, method, seed) kept, {len(jobs)} to run", flush=True)
    with ProcessPoolExecutor(args.workers, mp_context=mp.get_context("fork")) as pool:
        futures = {pool.submit(run_one, f, m, s, str(out), overrides): (f, m, s) for f, m, s in jobs}
        for fut in as_completed(futures):
            f, m, s = futures[fut]
            try:
                rows = fut.result()
            except Exception as err:
                print(f"FAILED {f} {m} seed {s}: {err!r}", file=sys.stderr, flush=True)
                continue
            done = pd.concat([done, rows], ignore_index=True) if not done.empty else rows
            atomic_write_csv(csv, done.sort_values(["family", "method", "seed", "task"]).reset_index(drop=True))
            print(
                f"{f} {m} seed {s}: mean init value {rows['init_value'].mean():.3f}, passage prob "
                f"{rows['passage_prob'].mean():.3f} ({rows['meta_seconds'].iloc[0]:.0f} s)",
                flush=True,
            )
    if not done.empty:
        atomic_write_csv(out / "summary.csv", summarise(done))
        print(f"wrote {out / 'summary.csv'}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
