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

For the claims of ``bench/claims.py``:

* :func:`two_level_resamples` / :func:`two_level_interval`: a two-level bootstrap that resamples the
  *clusters* (the meta-training seeds: every run of a seed adapts from that seed's one meta-initialisation)
  with replacement, then the members (the target tasks) within each drawn cluster with replacement, so the
  interval carries the seed-to-seed spread that a one-level resample of runs leaves out;
* :func:`time_to_threshold`: iterations until a run's trailing ``window``-iteration moving mean first
  reaches a threshold, censored at the run's end (a run that never reaches it counts as its last
  iteration: the mean over runs is then the *restricted* mean time to the threshold, restricted to the
  run length);
* :func:`adaptation_measures`: per run, those times at fractions of the run's task optimum and the final
  level (mean return and success rate over the last 10% of iterations);
* :func:`sd_ratio` / :func:`sd_ratio_interval`: the across-run standard deviation of ``a``'s runs over
  ``b``'s (``ddof=1``), with a percentile-bootstrap interval that resamples the pairs (one level) or
  seeds then pairs (two levels).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

__all__ = [
    "N_BOOT",
    "SCORES",
    "adaptation_measures",
    "bootstrap_interval",
    "default_pairs",
    "method_statistics",
    "run_scores",
    "sd_ratio",
    "sd_ratio_interval",
    "time_to_threshold",
    "two_level_interval",
    "two_level_resamples",
]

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


# ----------------------------------------------------------------------------- claims' statistics (added)
#: trailing window of the moving mean that :func:`time_to_threshold` compares with its threshold
WINDOW = 10
#: fraction of a run's last iterations that make its final level
FINAL_FRACTION = 0.1
#: fractions of the task optimum whose times :func:`adaptation_measures` reports
FRACTIONS = (0.5, 0.9)


def two_level_resamples(
    clusters: np.ndarray | Sequence[object], rng: np.random.Generator, n_boot: int = N_BOOT
) -> tuple[np.ndarray, np.ndarray]:
    """Row indices of ``n_boot`` two-level bootstrap resamples: clusters with replacement, then rows within each.

    Each resample draws as many clusters as there are (with replacement) and, within each drawn cluster,
    as many of its rows as it has (with replacement).  Clusters of unequal size give resamples of unequal
    size: the second output masks the padding.

    :param clusters: (n,) cluster label of each row (the meta-training seed of each run).
    :param rng: the generator (its draws decide the resamples).
    :param n_boot: resamples.
    :return: ``(index, mask)``, both (n_boot, G * m): row indices into ``clusters`` and which of them count
        (G clusters, m rows in the largest).
    """
    labels = np.asarray(clusters)
    if labels.ndim != 1 or len(labels) == 0:
        raise ValueError(f"clusters must be a non-empty 1-d sequence of labels, got shape {labels.shape}")
    _, inverse = np.unique(labels, return_inverse=True)
    members = [np.flatnonzero(inverse == g) for g in range(inverse.max() + 1)]
    sizes = np.array([len(m) for m in members])
    n_clusters, largest = len(members), int(sizes.max())
    padded = np.zeros((n_clusters, largest), dtype=np.int64)
    for g, m in enumerate(members):
        padded[g, : len(m)] = m
    pick = rng.integers(0, n_clusters, size=(n_boot, n_clusters))
    within = rng.integers(0, sizes[pick][..., None], size=(n_boot, n_clusters, largest))
    index = padded[pick[..., None], within]
    mask = np.broadcast_to(np.arange(largest) < sizes[pick][..., None], index.shape)
    return index.reshape(n_boot, -1), mask.reshape(n_boot, -1)


def _quantiles(boot: np.ndarray) -> tuple[float, float]:
    boot = boot[~np.isnan(boot)]
    if len(boot) == 0:
        return float("nan"), float("nan")
    lo, hi = np.quantile(boot, [0.025, 0.975])
    return float(lo), float(hi)


def two_level_interval(
    values: np.ndarray, clusters: np.ndarray | Sequence[object], rng: np.random.Generator, n_boot: int = N_BOOT
) -> tuple[float, float]:
    """95% percentile interval of the mean of ``values`` by :func:`two_level_resamples` (NaN values dropped).

    :param values: (n,) one value per run (e.g. a paired difference per (task, seed)).
    :param clusters: (n,) the cluster of each run (its meta-training seed).
    """
    v = np.asarray(values, dtype=float)
    c = np.asarray(clusters)
    if v.shape != c.shape:
        raise ValueError(f"values and clusters must have one entry per run, got shapes {v.shape} and {c.shape}")
    keep = ~np.isnan(v)
    if not keep.any():
        return float("nan"), float("nan")
    v, c = v[keep], c[keep]
    index, mask = two_level_resamples(c, rng, n_boot)
    boot = np.where(mask, v[index], 0.0).sum(axis=1) / mask.sum(axis=1)
    return _quantiles(boot)


def _masked_sd(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    n = mask.sum(axis=1)
    mean = np.where(mask, x, 0.0).sum(axis=1) / n
    ss = np.where(mask, (x - mean[:, None]) ** 2, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(ss / (n - 1))


def sd_ratio(a: np.ndarray, b: np.ndarray) -> float:
    """The across-run standard deviation of ``a`` over that of ``b`` (``ddof=1``; NaN with fewer than 2 runs)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if len(a) < 2 or len(b) < 2:
        return float("nan")
    sb = float(np.std(b, ddof=1))
    sa = float(np.std(a, ddof=1))
    return sa / sb if sb > 0 else (float("nan") if sa == 0 else float("inf"))


def sd_ratio_interval(
    a: np.ndarray,
    b: np.ndarray,
    rng: np.random.Generator,
    clusters: np.ndarray | Sequence[object] | None = None,
    n_boot: int = N_BOOT,
) -> tuple[float, float]:
    """95% percentile-bootstrap interval of :func:`sd_ratio` over paired runs.

    Row ``i`` of ``a`` and of ``b`` are one pair (same task and seed) and are resampled together; with
    ``clusters`` the resample is two-level (:func:`two_level_resamples`), else one-level over the pairs.
    Pairs with a NaN are dropped.  A resample whose ``b`` runs are all equal has no ratio and is left out.

    :param a: (n,) the numerator method's per-run values.
    :param b: (n,) the denominator method's per-run values, paired with ``a``.
    :param clusters: (n,) the cluster (meta-training seed) of each pair, for the two-level interval.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        raise ValueError(f"a and b must be paired runs of equal length, got shapes {a.shape} and {b.shape}")
    keep = ~(np.isnan(a) | np.isnan(b))
    if keep.sum() < 2:
        return float("nan"), float("nan")
    a, b = a[keep], b[keep]
    if clusters is None:
        index = rng.integers(0, len(a), size=(n_boot, len(a)))
        mask = np.ones(index.shape, dtype=bool)
    else:
        c = np.asarray(clusters)
        if c.shape != keep.shape:
            raise ValueError(f"clusters must have one entry per pair, got shape {c.shape} for {keep.shape} pairs")
        index, mask = two_level_resamples(c[keep], rng, n_boot)
    sa, sb = _masked_sd(a[index], mask), _masked_sd(b[index], mask)
    with np.errstate(invalid="ignore", divide="ignore"):
        boot = np.where(sb > 0, sa / sb, np.nan)
    return _quantiles(boot)


def time_to_threshold(
    returns: np.ndarray, iterations: np.ndarray, threshold: float, window: int = WINDOW
) -> tuple[float, bool]:
    """Iterations until the trailing ``window``-iteration moving mean of ``returns`` first reaches ``threshold``.

    The moving mean at row ``i`` is the mean of rows ``i - window + 1 .. i`` (NaN entries left out); rows
    before the first full window have none.  The time is the ``iterations`` entry of the first row whose
    moving mean is ``>= threshold``; a run that never reaches it is *censored* at its last iteration.

    :param returns: (n,) the run's ``ep_rew_mean``, in iteration order.
    :param iterations: (n,) the iteration numbers (1-based: the first full window ends at ``window``).
    :return: ``(time, reached)``.
    """
    r = np.asarray(returns, dtype=float)
    its = np.asarray(iterations, dtype=float)
    if r.shape != its.shape or r.ndim != 1 or len(r) == 0:
        raise ValueError(f"returns and iterations must be equal non-empty 1-d arrays, got {r.shape} and {its.shape}")
    if window < 1:
        raise ValueError(f"window must be a positive number of iterations, got {window}")
    if len(r) >= window:
        ok = ~np.isnan(r)
        sums = np.convolve(np.where(ok, r, 0.0), np.ones(window), mode="valid")
        counts = np.convolve(ok.astype(float), np.ones(window), mode="valid")
        with np.errstate(invalid="ignore", divide="ignore"):
            moving = sums / counts
        hit = np.flatnonzero(moving >= threshold)
        if len(hit):
            return float(its[hit[0] + window - 1]), True
    return float(its[-1]), False


def adaptation_measures(
    curves: pd.DataFrame,
    optima: dict[int, float],
    fractions: Sequence[float] = FRACTIONS,
    window: int = WINDOW,
    final_fraction: float = FINAL_FRACTION,
) -> pd.DataFrame:
    """One row per (method, task, seed) run: times to fractions of its task's optimum and its final level.

    Columns ``time_to_{p}`` and ``reached_{p}`` for each fraction (``p`` in percent, e.g. ``time_to_90``:
    :func:`time_to_threshold` at ``0.9 * optima[task]``, censored at the run's end), ``final_level_return`` and
    ``final_level_success`` (means over the last ``final_fraction`` of the run's iterations, at least one).

    :param curves: concatenated learning curves (``method, task, seed, iteration, ep_rew_mean, success_rate``).
    :param optima: the undiscounted optimal return of each target task the curves hold.
    """
    pct = [round(100 * f) for f in fractions]
    times = [c for p in pct for c in (f"time_to_{p}", f"reached_{p}")]
    cols = ["method", "task", "seed", *times, "final_level_return", "final_level_success"]
    rows = []
    for (method, task, seed), c in curves.groupby(["method", "task", "seed"], sort=False):
        if int(task) not in optima:
            raise ValueError(f"no optimum for task {int(task)}; have tasks {sorted(optima)}")
        c = c.sort_values("iteration")
        r = c["ep_rew_mean"].to_numpy(dtype=float)
        its = c["iteration"].to_numpy(dtype=float)
        k = max(1, int(len(r) * final_fraction))
        success = c["success_rate"].to_numpy(dtype=float)[-k:] if "success_rate" in c else np.array([np.nan])
        rec: dict[str, object] = {"method": method, "task": int(task), "seed": int(seed)}
        for f, p in zip(fractions, pct, strict=True):
            rec[f"time_to_{p}"], rec[f"reached_{p}"] = time_to_threshold(r, its, f * optima[int(task)], window)
        rec["final_level_return"] = float(np.nanmean(r[-k:])) if (~np.isnan(r[-k:])).any() else float("nan")
        rec["final_level_success"] = float(np.nanmean(success)) if (~np.isnan(success)).any() else float("nan")
        rows.append(rec)
    return pd.DataFrame(rows, columns=cols)
