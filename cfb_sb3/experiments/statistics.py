"""Statistics of an experiment's learning curves: per-run scores and bootstrap intervals over runs.

The unit is the *run* (one method adapted on one target task with one seed).  Per run:

* ``mean_return``: the mean of ``ep_rew_mean`` over all iterations (the area under the learning curve,
  divided by its length);
* ``early_return`` / ``final_return``: the mean over the first / last 20% of iterations.

Per method, the mean over runs with a 95% percentile-bootstrap interval (``*_lo``, ``*_hi``; 10,000
resamples of the runs, a fixed generator, so the summary's bytes are reproducible).  Per pair of methods
(causal − naive, causal − PPO from scratch, oracle − causal: :func:`default_pairs`), the *paired*
difference over the (task, seed) runs both have, with its interval: both runs adapt on the same target
task with the same seed, so the pairing removes the task-to-task spread.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

__all__ = ["N_BOOT", "SCORES", "bootstrap_interval", "default_pairs", "method_statistics", "run_scores"]

#: per-run scores (columns of :func:`run_scores`)
SCORES = ("mean_return", "early_return", "final_return")
#: bootstrap resamples
N_BOOT = 10_000
#: a causal method and its naive twin (the paper's comparison)
_NAIVE = {
    "causal_pretrained_ppo": "pretrained_ppo",
    "causal_maml": "maml",
    "causal_rl2": "rl2",
    "causal_dpt": "dpt",
}
_ORACLE = {"oracle_pretrained_ppo": "causal_pretrained_ppo", "oracle_maml": "causal_maml", "oracle_dpt": "causal_dpt"}
#: an ablation and the method it varies (reported as ablation − method)
_ABLATION = {"causal_mean_pretrained_ppo": "causal_pretrained_ppo"}


def default_pairs(methods: Sequence[str]) -> list[tuple[str, str]]:
    """``(a, b)`` pairs whose difference ``a − b`` the summary reports, among ``methods``: causal − naive,
    causal − PPO from scratch (``ppo``), oracle − causal, and an ablation − the method it varies."""
    have = set(methods)
    pairs = [(c, n) for c, n in _NAIVE.items() if c in have and n in have]
    pairs += [(c, "ppo") for c in _NAIVE if c in have and "ppo" in have]
    pairs += [(o, c) for o, c in _ORACLE.items() if o in have and c in have]
    pairs += [(a, c) for a, c in _ABLATION.items() if a in have and c in have]
    return pairs


def bootstrap_interval(values: np.ndarray, rng: np.random.Generator, n_boot: int = N_BOOT) -> tuple[float, float]:
    """95% percentile-bootstrap interval of the mean of ``values`` (NaN for no values)."""
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    if len(v) == 0:
        return float("nan"), float("nan")
    boot = v[rng.integers(0, len(v), size=(n_boot, len(v)))].mean(axis=1)
    lo, hi = np.quantile(boot, [0.025, 0.975])
    return float(lo), float(hi)


def run_scores(curves: pd.DataFrame) -> pd.DataFrame:
    """One row per (method, task, seed) run: :data:`SCORES` and ``final_success_rate``."""
    rows = []
    for (method, task, seed), c in curves.groupby(["method", "task", "seed"], sort=False):
        c = c.sort_values("iteration")
        r = c["ep_rew_mean"].to_numpy(dtype=float)
        k = max(1, len(r) // 5)
        success = c["success_rate"].to_numpy(dtype=float)[-k:] if "success_rate" in c else np.array([np.nan])

        def mean(x: np.ndarray) -> float:
            x = x[~np.isnan(x)]
            return float(x.mean()) if len(x) else float("nan")

        rows.append(
            {
                "method": method,
                "task": int(task),
                "seed": int(seed),
                "mean_return": mean(r),
                "early_return": mean(r[:k]),
                "final_return": mean(r[-k:]),
                "final_success_rate": mean(success),
            }
        )
    return pd.DataFrame(rows, columns=["method", "task", "seed", *SCORES, "final_success_rate"])


def method_statistics(
    curves: pd.DataFrame, order: Sequence[str] | None = None, pairs: Sequence[tuple[str, str]] | None = None, seed: int = 0
) -> pd.DataFrame:
    """The summary table: one ``kind="method"`` row per method, one ``kind="paired difference"`` row per pair.

    :param curves: concatenated learning curves (``method, task, seed, iteration, ep_rew_mean, success_rate``).
    :param order: method order (default: sorted).
    :param pairs: ``(a, b)`` pairs (default :func:`default_pairs` of the methods present).
    :param seed: the bootstrap generator's seed.
    """
    score_cols = [c for s in SCORES for c in (s, f"{s}_lo", f"{s}_hi")]
    cols = ["method", "kind", "n_runs", *score_cols, "final_success_rate"]
    if curves.empty:
        return pd.DataFrame(columns=cols)
    runs = run_scores(curves)
    present = [m for m in (order or sorted(runs["method"].unique())) if (runs["method"] == m).any()]
    rng = np.random.default_rng(seed)
    out = []
    for method in present:
        r = runs[runs["method"] == method]
        rec: dict[str, object] = {"method": method, "kind": "method", "n_runs": len(r)}
        for s in SCORES:
            rec[s] = float(r[s].mean())
            rec[f"{s}_lo"], rec[f"{s}_hi"] = bootstrap_interval(r[s].to_numpy(), rng)
        success = r["final_success_rate"].dropna()
        rec["final_success_rate"] = float(success.mean()) if len(success) else float("nan")
        out.append(rec)
    for a, b in default_pairs(present) if pairs is None else pairs:
        merged = runs[runs["method"] == a].merge(runs[runs["method"] == b], on=["task", "seed"], suffixes=("_a", "_b"))
        if merged.empty:
            continue
        rec = {"method": f"{a} - {b}", "kind": "paired difference", "n_runs": len(merged)}
        for s in SCORES:
            d = (merged[f"{s}_a"] - merged[f"{s}_b"]).to_numpy()
            rec[s] = float(np.nanmean(d))
            rec[f"{s}_lo"], rec[f"{s}_hi"] = bootstrap_interval(d, rng)
        rec["final_success_rate"] = float("nan")
        out.append(rec)
    return pd.DataFrame(out, columns=cols)
