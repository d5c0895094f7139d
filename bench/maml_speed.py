"""MAML meta-iteration: the fast implementation against the reference, interleaved in one process.

``python bench/maml_speed.py [--iterations 60] [--env-id WindyPickUpKey-v0] [--n-envs 1]``

Two :class:`~cfb_sb3.maml.MAML` learners at the grids' setting (``estimator="gae"``, ``n_envs=1``, meta-batch of
the family's 4 causal source tasks, Table 1's other defaults), one with ``fast=True`` (the default) and one with
``fast=False`` (the reference code), each over its own copy of the same sources and seed.  They alternate one
meta-iteration (``train()``) at a time, the order swapped every pair, so both see the same load.  Prints CPU
milliseconds per meta-iteration (one torch thread), the ratio reference / fast of the totals, the median and
quartiles of the per-pair ratios, the load average before and after, and whether the two learners' parameters
are still byte-identical at the end.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch as th
from stable_baselines3.common.logger import configure

from cfb_sb3 import build_sources
from cfb_sb3.maml import MAML


def _learner(env_id: str, n_envs: int, fast: bool) -> MAML:
    sources, tables = build_sources(env_id, variant="causal")
    model = MAML("MlpPolicy", sources, tables, seed=0, n_envs=n_envs, estimator="gae", fast=fast)
    model.set_logger(configure(None, []))  # train() records into a logger; nothing is written
    return model


def _cpu_seconds(model: MAML) -> float:
    t0 = time.process_time()
    model.train()  # one meta-iteration of Algorithm 1
    return time.process_time() - t0


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-id", default="WindyPickUpKey-v0")
    parser.add_argument("--n-envs", type=int, default=1, help="rows per batch (the grids: 1)")
    parser.add_argument("--iterations", type=int, default=60, help="meta-iterations per learner")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    load_before = os.getloadavg()
    fast, ref = _learner(args.env_id, args.n_envs, True), _learner(args.env_id, args.n_envs, False)
    for model in (fast, ref):  # warm-up (the same iteration for both, so they stay in step)
        model.train()
    t_fast, t_ref = [], []
    for r in range(args.iterations):
        order = [(fast, t_fast), (ref, t_ref)] if r % 2 == 0 else [(ref, t_ref), (fast, t_fast)]
        for model, times in order:
            times.append(_cpu_seconds(model))
    load_after = os.getloadavg()
    q1, median, q3 = np.percentile(np.array(t_ref) / np.array(t_fast), [25, 50, 75])
    n = args.iterations
    identical = all(
        a.detach().numpy().tobytes() == b.detach().numpy().tobytes()
        for a, b in zip(fast.policy.parameters(), ref.policy.parameters(), strict=True)
    )
    print(f"{args.env_id} causal sources, gae, n_envs={args.n_envs}, meta-batch {fast.meta_batch_size}, torch threads 1")
    print(f"load average (1, 5, 15 min) before: {load_before[0]:.2f} {load_before[1]:.2f} {load_before[2]:.2f}")
    print(f"load average (1, 5, 15 min) after:  {load_after[0]:.2f} {load_after[1]:.2f} {load_after[2]:.2f}")
    print(f"reference: {sum(t_ref) / n * 1e3:.1f} ms CPU per meta-iteration ({n} iterations)")
    print(f"fast:      {sum(t_fast) / n * 1e3:.1f} ms CPU per meta-iteration ({n} iterations)")
    ratio = sum(t_ref) / sum(t_fast)
    print(f"ratio reference / fast: {ratio:.2f}x (per pair: median {median:.2f}x, quartiles {q1:.2f}-{q3:.2f}x)")
    print(f"parameters byte-identical after {n + 1} meta-iterations each: {identical}")


if __name__ == "__main__":
    main()
