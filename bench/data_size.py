"""The data-size curve: where causal and naive pretrained PPO start, against the demonstrations per source task.

For each number of demonstrations ``N`` (per source task) and seed, :mod:`bench.init_study` meta-trains
naive and causal pretrained PPO (Algorithm 2, Table 2: 300 iterations) on one family and records the
exact init value, passage-entry and lava probabilities on the five target tasks (no adaptation).  Each
``N`` has its folder ``OUT/n{N}`` (resumable, as the init study); ``OUT/summary.csv`` gives per ``N``
and method the mean over seeds with a 95% bootstrap interval, and the paired difference causal − naive
(same seed, same data) with its interval.

    python bench/data_size.py --out results/data-size --sizes 100 300 1000 3000 10000 --seeds 0 1
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
import init_study

from cfb_sb3.experiments.io import atomic_write_csv

METHODS = ("causal_pretrained_ppo", "pretrained_ppo")
COLUMNS = ("init_value", "passage_prob", "lava_prob")


def _interval(values: np.ndarray, rng: np.random.Generator, n_boot: int = 10_000) -> tuple[float, float]:
    boot = rng.choice(values, size=(n_boot, len(values))).mean(1)
    lo, hi = np.quantile(boot, [0.025, 0.975])
    return float(lo), float(hi)


def summarise(rows: pd.DataFrame, seed: int = 0) -> pd.DataFrame:
    """Per (N, method): mean over seeds of the per-seed mean over target tasks, 95% bootstrap interval over
    seeds; per N also ``causal−naive``, the paired per-seed difference."""
    rng = np.random.default_rng(seed)
    per_seed = rows.groupby(["n_demo_episodes", "method", "seed"])[list(COLUMNS)].mean().reset_index()
    out = []
    for n, g in per_seed.groupby("n_demo_episodes"):
        wide = g.pivot(index="seed", columns="method", values=list(COLUMNS))
        for method in [*METHODS, "causal−naive"]:
            rec: dict[str, object] = {"n_demo_episodes": int(n), "method": method}
            for col in COLUMNS:
                if method == "causal−naive":
                    if not all((col, m) in wide for m in METHODS):
                        continue
                    v = (wide[(col, METHODS[0])] - wide[(col, METHODS[1])]).dropna().to_numpy()
                elif (col, method) in wide:
                    v = wide[(col, method)].dropna().to_numpy()
                else:
                    continue
                if len(v) == 0:
                    continue
                rec["n_seeds"] = len(v)
                rec[col] = float(v.mean())
                rec[f"{col}_lo"], rec[f"{col}_hi"] = _interval(v, rng)
                rec[f"{col}_per_seed"] = " ".join(f"{x:.3f}" for x in v)
            if "n_seeds" in rec:
                out.append(rec)
    return pd.DataFrame(out)


def plot(summary: pd.DataFrame, path: Path, oracle: float | None = None) -> None:
    """Init value against demonstrations per source task (log axis), causal and naive, 95% intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 3.6), dpi=120, layout="constrained")
    for method, label, colour in (("causal_pretrained_ppo", "causal", "C0"), ("pretrained_ppo", "naive", "C3")):
        g = summary[summary["method"] == method].sort_values("n_demo_episodes")
        if g.empty:
            continue
        x = g["n_demo_episodes"].to_numpy()
        y = g["init_value"].to_numpy()
        err = np.vstack([y - g["init_value_lo"].to_numpy(), g["init_value_hi"].to_numpy() - y])
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, color=colour, label=f"{label} pretrained PPO")
    if oracle is not None:
        ax.axhline(oracle, color="0.3", ls="--", lw=1, label="oracle pretrained PPO")
    ax.set_xscale("log")
    ax.set_xlabel("demonstrations per source task")
    ax.set_ylabel("exact init value (mean over target tasks)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path)
    plt.close(fig)


def collect(out: Path) -> pd.DataFrame:
    frames = []
    for folder in sorted(out.glob("n*")):
        csv = folder / "init_diagnostics.csv"
        if folder.is_dir() and csv.is_file():
            rows = pd.read_csv(csv)
            rows.insert(1, "n_demo_episodes", int(folder.name[1:]))
            frames.append(rows)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True)
    p.add_argument("--family", default="pick-up-key", choices=list(init_study.FAMILIES))
    p.add_argument("--sizes", nargs="+", type=int, default=[100, 300, 1000, 3000, 10000])
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    p.add_argument("--meta-iterations", type=int, default=300, help="pretraining iterations (Table 2: 300)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--summary-only", action="store_true", help="only rewrite OUT/summary.csv from what is there")
    p.add_argument("--oracle", type=float, default=None, help="the oracle's mean init value, drawn as a line")
    args = p.parse_args(argv)
    bad = [n for n in args.sizes if n < 1]
    if bad:
        p.error(f"--sizes must be positive, got {bad}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.summary_only:
        for seed in args.seeds:  # seed-major: every size gets a first seed before any gets a second
            for n in args.sizes:
                overrides = json.dumps({"meta_iterations": args.meta_iterations, "n_demo_episodes": n})
                init_study.main(
                    ["--out", str(out / f"n{n}"), "--families", args.family, "--methods", *METHODS,
                     "--seeds", str(seed), "--workers", str(args.workers), "--overrides", overrides]
                )  # fmt: skip
                rows = collect(out)
                if not rows.empty:
                    atomic_write_csv(out / "init_diagnostics.csv", rows)
                    atomic_write_csv(out / "summary.csv", summarise(rows))
    rows = collect(out)
    if not rows.empty:
        atomic_write_csv(out / "init_diagnostics.csv", rows)
        summary = summarise(rows)
        atomic_write_csv(out / "summary.csv", summary)
        plot(summary, out / "data_size.png", args.oracle)
        print(summary[["n_demo_episodes", "method", "n_seeds", "init_value", "init_value_lo", "init_value_hi"]].round(3))
    return 0


if __name__ == "__main__":
    sys.exit(main())
