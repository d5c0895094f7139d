"""Init study of Algorithm 2 as written: exact init values of pretrained PPO on the target tasks, by world draw.

For every family, variant (``causal``: the counterfactual bootstrap; ``oracle``: the true source worlds;
``causal_mean``: the posterior-mean world, the certainty-equivalence ablation), world draw (``task``: Algorithm 2 as
the paper writes it, a fresh world per task and update, Table 2's 300 iterations = 300 · |B| updates; ``episode``:
the earlier reading, a world per episode and one update per iteration) and seed, pretrain PPO through the grid's
own method plug-in (:data:`cfb_sb3.experiments.methods.METHODS`, the spec's data and bounds, ``draw`` passed as a
method keyword) and measure the exact discounted value of the pretrained policy on every target task in its true
interventional model (:func:`cfb_sb3.experiments.diagnostics.init_diagnostics`; no rollouts).

Writes, in ``--out`` (default ``results/algorithm2-init-study``):

* ``init_values.csv``: one row per family × variant × draw × seed × target task (rewritten after every run, so
  an interrupted study resumes where it stopped; its models stay in ``models/``);
* ``summary.csv``: per family × variant × draw the mean over seeds of the per-seed mean over target tasks with a
  95% bootstrap interval over seeds, and the ratio of its mean to the oracle's (same family and draw) with a
  bootstrap interval (seeds resampled independently per variant); ``miss`` = 1 − ratio, ``within_10pct``.

    OMP_NUM_THREADS=1 nohup python bench/algorithm2_init_study.py > results/algorithm2-init-study/log.txt 2>&1 &
    python bench/algorithm2_init_study.py --iterations 10 --out /tmp/a2-estimate   # the cost estimate
    python bench/algorithm2_init_study.py --engine batched --draws task --out results/algorithm2-init-study-batched
"""

from __future__ import annotations

import argparse
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pandas as pd

import cfb_sb3  # noqa: F401  (registers the Windy envs)
from cfb_sb3.experiments.diagnostics import init_diagnostics
from cfb_sb3.experiments.io import atomic_write_csv
from cfb_sb3.experiments.methods import METHODS
from cfb_sb3.experiments.spec import load_spec

FAMILIES = {"pick-up-key": "WindyPickUpKey-v0", "go-to-door": "WindyGoToDoor-v0", "go-to-goal": "WindyGoToGoal-v0"}
VARIANTS = {"causal": "causal_pretrained_ppo", "oracle": "oracle_pretrained_ppo", "causal_mean": "causal_mean_pretrained_ppo"}
DRAWS = ("task", "episode")
KEYS = ["family", "variant", "draw", "seed"]
TARGET_TASKS = (0, 1, 2, 3, 4)


def run_one(family: str, variant: str, draw: str, seed: int, out: Path, iterations: int, engine: str = "sb3") -> pd.DataFrame:
    """Pretrain one (family, variant, draw, seed) and return its init values on the target tasks (``engine``: the
    method keyword of :func:`cfb_sb3.pretrained_ppo.pretrain_ppo`, ``"batched"`` for Algorithm 2 on the batched engine)."""
    method = VARIANTS[variant]
    spec = load_spec(family).replace(methods=(method,), seeds=(seed,), target_tasks=TARGET_TASKS, meta_iterations=iterations)
    extra = {"draw": draw} if engine == "sb3" else {"draw": draw, "engine": engine}
    spec = spec.replace(method_kwargs={**spec.method_kwargs, method: {**spec.method_kwargs.get(method, {}), **extra}})
    root = out / "models" / draw / family
    (root / "models").mkdir(parents=True, exist_ok=True)
    path = root / "models" / f"{method}__seed{seed}.zip"
    start = time.perf_counter()
    if not path.is_file():
        METHODS[method].meta_train(spec, seed, path)
    seconds = time.perf_counter() - start
    rows = init_diagnostics(spec, root)
    rows = rows.drop(columns="method")
    rows.insert(0, "family", family)
    rows.insert(1, "variant", variant)
    rows.insert(2, "draw", draw)
    rows["n_iterations"] = iterations
    rows["meta_seconds"] = seconds
    return rows


def _boot_means(values: np.ndarray, rng: np.random.Generator, n_boot: int) -> np.ndarray:
    return rng.choice(values, size=(n_boot, values.size)).mean(1)


def _group_rng(seed: int, *key: str) -> np.random.Generator:
    """A generator of its own per (family, variant, draw), so that a group's interval stays put when rows of other
    groups are added."""
    return np.random.default_rng([seed, zlib.crc32("/".join(key).encode())])


def summarise(rows: pd.DataFrame, n_boot: int = 10_000, seed: int = 0) -> pd.DataFrame:
    """Means over seeds (the unit: one pretraining per seed) with 95% bootstrap CIs, and ratios to the oracle."""
    per_seed = rows.groupby(KEYS)["init_value"].mean().reset_index()
    boots: dict[tuple[str, str, str], np.ndarray] = {}
    out = []
    for (family, variant, draw), g in per_seed.groupby(["family", "variant", "draw"], sort=True):
        v = g.sort_values("seed")["init_value"].to_numpy()
        boots[family, variant, draw] = _boot_means(v, _group_rng(seed, family, variant, draw), n_boot)
        lo, hi = np.quantile(boots[family, variant, draw], [0.025, 0.975])
        out.append(
            dict(
                family=family,
                variant=variant,
                draw=draw,
                n_seeds=v.size,
                init_value=v.mean(),
                init_value_lo=lo,
                init_value_hi=hi,
                per_seed=" ".join(f"{x:.3f}" for x in v),
            )
        )
    frame = pd.DataFrame(out)
    ratios = []
    for rec in out:
        oracle = frame[(frame.family == rec["family"]) & (frame.variant == "oracle") & (frame.draw == rec["draw"])]
        if oracle.empty:
            ratios.append((np.nan, np.nan, np.nan))
            continue
        ratio_boot = boots[rec["family"], rec["variant"], rec["draw"]] / boots[rec["family"], "oracle", rec["draw"]]
        lo, hi = np.quantile(ratio_boot, [0.025, 0.975])
        ratios.append((rec["init_value"] / float(oracle["init_value"].iloc[0]), lo, hi))
    frame["ratio_to_oracle"], frame["ratio_lo"], frame["ratio_hi"] = zip(*ratios, strict=True) if ratios else ((), (), ())
    frame["miss"] = 1.0 - frame["ratio_to_oracle"]
    frame["within_10pct"] = frame["ratio_to_oracle"] >= 0.9
    return frame


def compare_engines(ours: pd.DataFrame, reference: pd.DataFrame, n_boot: int = 10_000, seed: int = 0) -> pd.DataFrame:
    """Per family x variant x draw both studies hold: each one's mean over seeds of the per-seed mean init value and
    the difference (this study − the reference) with an unpaired 95% bootstrap interval (seeds resampled within each
    study): whether Algorithm 2 on the batched engine starts where the SB3 path starts.

    With a handful of seeds per study the percentile bootstrap is too narrow (three tightly clustered values give a
    tight interval whatever the spread of the population), so Welch's t interval and its two-sided p-value stand
    beside it (``welch_lo``, ``welch_hi``, ``welch_p``; unequal variances, Welch-Satterthwaite degrees of freedom)."""
    per = [r.groupby(KEYS)["init_value"].mean().reset_index() for r in (ours, reference)]
    out = []
    for key, g in per[0].groupby(["family", "variant", "draw"], sort=True):
        ref = per[1][(per[1].family == key[0]) & (per[1].variant == key[1]) & (per[1].draw == key[2])]
        if ref.empty:
            continue
        a, b = g["init_value"].to_numpy(), ref["init_value"].to_numpy()
        rng = _group_rng(seed, *key)
        diffs = _boot_means(a, rng, n_boot) - _boot_means(b, rng, n_boot)
        lo, hi = np.quantile(diffs, [0.025, 0.975])
        welch = _welch(a, b)
        out.append(dict(family=key[0], variant=key[1], draw=key[2], n_seeds=a.size, n_seeds_reference=b.size,
                        init_value=a.mean(), init_value_reference=b.mean(), difference=a.mean() - b.mean(),
                        difference_lo=lo, difference_hi=hi, welch_lo=welch[0], welch_hi=welch[1],
                        welch_p=welch[2]))  # fmt: skip
    return pd.DataFrame(out)


def _welch(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """Welch's 95% interval of ``mean(a) - mean(b)`` and its two-sided p-value (NaN with fewer than 2 values a side)."""
    from scipy import stats

    if a.size < 2 or b.size < 2:
        return (np.nan, np.nan, np.nan)
    test = stats.ttest_ind(a, b, equal_var=False)
    interval = test.confidence_interval(0.95)
    return (float(interval.low), float(interval.high), float(test.pvalue))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="results/algorithm2-init-study")
    p.add_argument("--families", nargs="+", default=list(FAMILIES), choices=list(FAMILIES))
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--draws", nargs="+", default=list(DRAWS), choices=list(DRAWS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--iterations", type=int, default=300, help="outer iterations of Algorithm 2 (Table 2: 300)")
    p.add_argument(
        "--engine",
        default="sb3",
        choices=["sb3", "batched"],
        help="what pretrains (batched: draw=task only; give it its own --out, e.g. results/algorithm2-init-study-batched)",
    )
    p.add_argument(
        "--against",
        type=Path,
        default=None,
        help="another study's folder (e.g. the SB3 one): write engine_comparison.csv, this study's mean init values "
        "minus that one's with bootstrap intervals",
    )
    args = p.parse_args(argv)
    import torch as th

    th.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    csv = out / "init_values.csv"
    rows = pd.read_csv(csv) if csv.is_file() else pd.DataFrame()
    done = set() if rows.empty else set(map(tuple, rows[KEYS].drop_duplicates().itertuples(index=False)))
    # Algorithm 2 as written first (the acceptance), every family per seed, then the per-episode reading beside it
    plan = [(f, v, d, s) for d in args.draws for s in args.seeds for f in args.families for v in args.variants]
    t0 = time.perf_counter()
    for i, (family, variant, draw, seed) in enumerate(plan, 1):
        if (family, variant, draw, seed) in done:
            continue
        new = run_one(family, variant, draw, seed, out, args.iterations, args.engine)
        rows = pd.concat([rows, new], ignore_index=True) if not rows.empty else new
        atomic_write_csv(csv, rows)
        atomic_write_csv(out / "summary.csv", summarise(rows))
        print(
            f"[{i}/{len(plan)}] {family} {variant} draw={draw} seed {seed}: mean init value {new['init_value'].mean():.3f} "
            f"({new['meta_seconds'].iloc[0]:.0f} s pretraining; {time.perf_counter() - t0:.0f} s so far)",
            flush=True,
        )
    if not rows.empty:
        atomic_write_csv(out / "summary.csv", summarise(rows))
        print(f"wrote {csv} and {out / 'summary.csv'}", flush=True)
    if args.against is not None and not rows.empty:
        comparison = compare_engines(rows, pd.read_csv(args.against / "init_values.csv"))
        atomic_write_csv(out / "engine_comparison.csv", comparison)
        print(comparison.to_string(index=False), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
