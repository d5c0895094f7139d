"""Summary statistics of learning curves: per-run scores, bootstrap intervals and paired differences."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from cfb_sb3.experiments.statistics import bootstrap_interval, default_pairs, method_statistics, run_scores


def curves(method: str, returns: dict[tuple[int, int], list[float]]) -> pd.DataFrame:
    rows = [
        dict(method=method, task=task, seed=seed, iteration=i, ep_rew_mean=r, success_rate=float(r > 0))
        for (task, seed), rs in returns.items()
        for i, r in enumerate(rs)
    ]
    return pd.DataFrame(rows)


def test_run_scores_are_whole_early_and_final_means() -> None:
    c = curves("ppo", {(0, 0): [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]})
    row = run_scores(c).iloc[0]
    assert row["mean_return"] == pytest.approx(4.5)
    assert row["early_return"] == pytest.approx(0.5)  # first 20%: iterations 0, 1
    assert row["final_return"] == pytest.approx(8.5)  # last 20%: iterations 8, 9
    assert row["final_success_rate"] == pytest.approx(1.0)


def test_paired_difference_removes_the_task_spread() -> None:
    """Two methods whose runs differ by exactly +1 on every (task, seed): the paired interval is [1, 1],
    although the task-to-task spread makes each method's own interval wide."""
    base = {(t, s): [10.0 * t + s] * 5 for t in range(5) for s in range(2)}
    a = curves("causal_pretrained_ppo", {k: [v + 1 for v in vs] for k, vs in base.items()})
    b = curves("pretrained_ppo", base)
    summary = method_statistics(pd.concat([a, b]), order=["pretrained_ppo", "causal_pretrained_ppo"])
    assert list(summary["kind"]) == ["method", "method", "paired difference"]
    diff = summary.iloc[2]
    assert diff["method"] == "causal_pretrained_ppo - pretrained_ppo" and diff["n_runs"] == 10
    for s in ("mean_return", "early_return", "final_return"):
        assert (
            diff[s] == pytest.approx(1.0) and diff[f"{s}_lo"] == pytest.approx(1.0) and diff[f"{s}_hi"] == pytest.approx(1.0)
        )
    own = summary.iloc[0]
    assert own["mean_return_hi"] - own["mean_return_lo"] > 10
    # reproducible bytes: same input, same table
    again = method_statistics(pd.concat([a, b]), order=["pretrained_ppo", "causal_pretrained_ppo"])
    pd.testing.assert_frame_equal(summary, again)


def test_bootstrap_interval_covers_the_mean_and_shrinks_with_n() -> None:
    rng = np.random.default_rng(0)
    small = rng.normal(size=10)
    large = rng.normal(size=1000)
    lo_s, hi_s = bootstrap_interval(small, np.random.default_rng(1))
    lo_l, hi_l = bootstrap_interval(large, np.random.default_rng(1))
    assert lo_s <= small.mean() <= hi_s and lo_l <= large.mean() <= hi_l
    assert hi_l - lo_l < (hi_s - lo_s) / 3
    assert np.isnan(bootstrap_interval(np.array([]), rng)[0])


def test_default_pairs() -> None:
    methods = ["ppo", "pretrained_ppo", "causal_pretrained_ppo", "oracle_pretrained_ppo", "causal_maml"]
    assert default_pairs(methods) == [
        ("causal_pretrained_ppo", "pretrained_ppo"),
        ("causal_pretrained_ppo", "ppo"),
        ("causal_maml", "ppo"),
        ("oracle_pretrained_ppo", "causal_pretrained_ppo"),
    ]
    assert default_pairs(["ppo", "dpt", "causal_dpt", "oracle_dpt"]) == [
        ("causal_dpt", "dpt"),
        ("causal_dpt", "ppo"),
        ("oracle_dpt", "causal_dpt"),
    ]
    assert default_pairs(["ppo"]) == []
    # an ablation is reported against the method it varies
    assert ("causal_mean_pretrained_ppo", "causal_pretrained_ppo") in default_pairs(
        ["causal_pretrained_ppo", "causal_mean_pretrained_ppo"]
    )
