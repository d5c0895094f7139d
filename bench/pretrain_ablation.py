"""Causal pretrained PPO: is its starting point limited by the worlds or by the optimisation in them?

``results/gap-study`` shows that the oracle's meta-policy scores higher than the causal one *under the
causal posterior* too, so causal PPO does not reach the best policy for its own objective in Table 2's
300 iterations. This study varies one thing at a time and measures the exact init value and passage
probability on the five target tasks (:class:`cfb_sb3.experiments.diagnostics.TargetTask`):

* ``causal``: the default (a posterior draw at every episode reset, Algorithm 2, 300 iterations);
* ``causal_mean``: the same PPO in the posterior *mean* model of each source task (no redraws): the
  draws' noise removed, the identified set's centre kept;
* ``causal_x{K}``: the default with K times Table 2's 300 iterations (the optimisation budget);
* ``oracle``: the true source worlds (the ceiling), at 300 iterations.

Rows go to ``OUT/init_values.csv`` one (family, variant, seed) at a time; an interrupted study resumes.

    python bench/pretrain_ablation.py --out results/pretrain-ablation --families pick-up-key \
        --variants causal_mean causal_x3 --seeds 0 1 2 3 4
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

import cfb_sb3  # noqa: F401
from cfb_sb3.experiments.diagnostics import TargetTask
from cfb_sb3.experiments.io import atomic_write_csv
from cfb_sb3.experiments.methods import _sources
from cfb_sb3.experiments.spec import load_spec
from cfb_sb3.pretrained_ppo.pretrain import pretrain_ppo


def parse_variant(name: str) -> tuple[str, int]:
    """``(build_sources variant, iteration multiple)`` of a variant name (``causal_x3`` -> ``("causal", 3)``)."""
    if name in ("causal", "causal_mean", "oracle", "naive"):
        return name, 1
    if name.startswith("causal_x") and name[len("causal_x") :].isdigit() and int(name[len("causal_x") :]) >= 1:
        return "causal", int(name[len("causal_x") :])
    raise ValueError(f"unknown variant {name!r}; expected causal, causal_mean, causal_xK (K >= 1), naive or oracle")


def run_one(family: str, variant: str, seed: int, targets: list[TargetTask], iterations: int) -> list[dict]:
    import torch as th

    th.set_num_threads(1)
    spec = load_spec(family)
    source_variant, multiple = parse_variant(variant)
    sources, obs_tables = _sources(spec, source_variant, seed)  # causal_mean: the posterior mean models
    start = time.time()
    model = pretrain_ppo(sources, obs_tables, n_iterations=multiple * iterations, seed=seed)
    seconds = time.time() - start
    return [
        {"family": family, "variant": variant, "seed": seed, "task": k, **t.measure(model.policy), "seconds": seconds}
        for k, t in enumerate(targets)
    ]


REFERENCE_METHODS = {"causal_pretrained_ppo": "causal", "oracle_pretrained_ppo": "oracle"}


def summarise(rows: pd.DataFrame, reference: Path | None, seed: int = 0) -> pd.DataFrame:
    """Per family and variant: the mean over seeds of the per-seed mean over target tasks, with a 95% bootstrap
    interval over seeds; and each variant's paired difference to the default ``causal`` (same seeds)."""
    from cfb_sb3.experiments.statistics import bootstrap_interval

    rng = np.random.default_rng(seed)
    cols = ["init_value", "passage_prob"]
    frames = [rows[["family", "variant", "seed", "task", *cols]]]
    if reference is not None and reference.is_file():
        ref = pd.read_csv(reference)
        ref = ref[ref.method.isin(list(REFERENCE_METHODS)) & ref.family.isin(rows.family.unique())]
        frames.append(ref.assign(variant=ref.method.map(REFERENCE_METHODS))[["family", "variant", "seed", "task", *cols]])
    per_seed = pd.concat(frames).groupby(["family", "variant", "seed"])[cols].mean().reset_index()
    out = []
    for (family, variant), g in per_seed.groupby(["family", "variant"], sort=False):
        rec: dict = {"family": family, "variant": variant, "n_seeds": len(g)}
        for col in cols:
            lo, hi = bootstrap_interval(g[col].to_numpy(), rng)
            rec.update({col: g[col].mean(), f"{col}_lo": lo, f"{col}_hi": hi})
        base = per_seed[(per_seed.family == family) & (per_seed.variant == "causal")]
        paired = g.merge(base[["seed", "init_value"]], on="seed", suffixes=("", "_causal"))
        if variant != "causal" and len(paired):
            diff = (paired["init_value"] - paired["init_value_causal"]).to_numpy()
            lo, hi = bootstrap_interval(diff, rng)
            rec.update({"minus_causal": diff.mean(), "minus_causal_lo": lo, "minus_causal_hi": hi, "n_paired": len(diff)})
        out.append(rec)
    return pd.DataFrame(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/pretrain-ablation")
    parser.add_argument("--families", nargs="+", default=["pick-up-key"])
    parser.add_argument("--variants", nargs="+", default=["causal_mean", "causal_x3"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--iterations", type=int, default=300, help="the base budget (Table 2: 300)")
    parser.add_argument(
        "--reference",
        default="results/init-study/init_diagnostics.csv",
        help="init_diagnostics.csv of the default methods (causal, oracle) to compare with, same seeds ('' for none)",
    )
    args = parser.parse_args(argv)
    for v in args.variants:
        parse_variant(v)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "init_values.csv"
    rows = pd.read_csv(path) if path.is_file() else pd.DataFrame()
    for family in args.families:
        spec = load_spec(family)
        targets = [TargetTask(spec.env_id, k, **spec.env_kwargs()) for k in range(5)]
        for variant in args.variants:
            for seed in args.seeds:
                done = not rows.empty and ((rows.family == family) & (rows.variant == variant) & (rows.seed == seed)).any()
                if done:
                    continue
                new = pd.DataFrame(run_one(family, variant, seed, targets, args.iterations))
                rows = pd.concat([rows, new], ignore_index=True)
                atomic_write_csv(path, rows)
                print(
                    f"[pretrain-ablation] {family} {variant} seed {seed}: init {new.init_value.mean():.3f} "
                    f"passage {new.passage_prob.mean():.3f} ({new.seconds.iloc[0]:.0f} s)",
                    file=sys.stderr,
                    flush=True,
                )
    atomic_write_csv(out / "summary.csv", summarise(rows, Path(args.reference) if args.reference else None))
    print(pd.read_csv(out / "summary.csv").round(3).to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
