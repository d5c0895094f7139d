"""Per-method statistics of a results folder's learning curves, with 95% bootstrap intervals over runs.

    python bench/curve_stats.py results/pick-up-key-pretrained-5tasks-2seeds [--pairs causal_pretrained_ppo:pretrained_ppo ...]

Per run (one CSV of ``runs/``): the mean return over the whole run (area under the curve), over the
first and the last 20% of iterations.  Per method: the mean over runs with a 95% percentile bootstrap
interval; per pair ``a:b``: the paired difference ``a − b`` over the (task, seed) runs both have.
Writes ``curve_stats.csv`` beside ``summary.csv`` and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd


def per_run(folder: Path) -> pd.DataFrame:
    rows = []
    for path in sorted((folder / "runs").glob("*.csv")):
        if path.name.endswith(".timing.csv"):
            continue
        c = pd.read_csv(path)
        n = len(c)
        k = max(1, n // 5)
        r = c["ep_rew_mean"].to_numpy(dtype=float)
        rows.append(dict(method=c["method"].iloc[0], task=int(c["task"].iloc[0]), seed=int(c["seed"].iloc[0]),
                         whole=np.nanmean(r), early=np.nanmean(r[:k]), final=np.nanmean(r[-k:])))  # fmt: skip
    return pd.DataFrame(rows)


def ci(values: np.ndarray, rng: np.random.Generator, n_boot: int = 10_000) -> tuple[float, float, float]:
    boot = rng.choice(values, size=(n_boot, len(values))).mean(1)
    lo, hi = np.quantile(boot, [0.025, 0.975])
    return float(values.mean()), float(lo), float(hi)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", type=Path)
    p.add_argument("--pairs", nargs="*", default=[])
    args = p.parse_args(argv)
    runs = per_run(args.folder)
    rng = np.random.default_rng(0)
    out = []
    print("| method | n | whole run [95% CI] | early 20% [95% CI] | final 20% [95% CI] |\n|---|---|---|---|---|")
    for method, g in runs.groupby("method", sort=False):
        rec: dict = {"method": method, "n": len(g)}
        cells = []
        for col in ("whole", "early", "final"):
            m, lo, hi = ci(g[col].to_numpy(), rng)
            rec.update({col: m, f"{col}_lo": lo, f"{col}_hi": hi})
            cells.append(f"{m:.2f} [{lo:.2f}, {hi:.2f}]")
        out.append(rec)
        print(f"| {method} | {len(g)} | " + " | ".join(cells) + " |")
    for pair in args.pairs:
        a, b = pair.split(":")
        merged = runs[runs.method == a].merge(runs[runs.method == b], on=["task", "seed"], suffixes=("_a", "_b"))
        rec = {"method": f"{a} - {b}", "n": len(merged)}
        cells = []
        for col in ("whole", "early", "final"):
            m, lo, hi = ci((merged[f"{col}_a"] - merged[f"{col}_b"]).to_numpy(), rng)
            rec.update({col: m, f"{col}_lo": lo, f"{col}_hi": hi})
            cells.append(f"{m:+.2f} [{lo:+.2f}, {hi:+.2f}]")
        out.append(rec)
        print(f"| {a} − {b} (paired) | {len(merged)} | " + " | ".join(cells) + " |")
    pd.DataFrame(out).to_csv(args.folder / "curve_stats.csv", index=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
