"""bench/claims.py's kinds of claim and the statistics behind them, on synthetic grids whose answers are known.

Every grid here is written in ``tmp_path`` from curves built to a known answer: a run that first reaches 90% of
its task's optimum at a known iteration, a final success rate, an across-run SD ratio of exactly 2, a seed
effect that a one-level interval leaves out.  The optima are the real tasks' (WindyPickUpKey-v0, compiled).
"""

from __future__ import annotations

import importlib.util
import json
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cfb_sb3.experiments.statistics import (
    bootstrap_interval,
    sd_ratio,
    sd_ratio_interval,
    time_to_threshold,
    two_level_interval,
    two_level_resamples,
)


def _load_claims():
    if "claims" in sys.modules and hasattr(sys.modules["claims"], "evaluate_kinds"):
        return sys.modules["claims"]
    spec = importlib.util.spec_from_file_location("claims", Path(__file__).resolve().parents[1] / "bench" / "claims.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["claims"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


claims = _load_claims()

ENV = "WindyPickUpKey-v0"
TASKS = (0, 1, 2, 3, 4)
ITERATIONS = 300
#: a curve of one run: (task, seed, the task's undiscounted optimum) -> (returns, success rates), each (ITERATIONS,)
Curve = Callable[[int, int, float], tuple[np.ndarray, np.ndarray]]


@pytest.fixture(scope="module")
def optima(tmp_path_factory: pytest.TempPathFactory) -> dict[int, float]:
    """The undiscounted wind-blind optimum of each target task (strong confounding, the default shaping)."""
    folder = tmp_path_factory.mktemp("optima")
    write_manifest(folder, seeds=(0,))
    table = claims.task_optima(folder, list(TASKS))
    return dict(zip(table["task"], table["optimum_undiscounted"], strict=True))


def write_manifest(folder: Path, seeds: tuple[int, ...], iterations: int = ITERATIONS) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    spec = {
        "env_id": ENV,
        "confounding": "strong",
        "passage_cost": 5.0,
        "target_tasks": list(TASKS),
        "seeds": list(seeds),
        "adaptation_iterations": iterations,
    }
    (folder / "manifest.json").write_text(json.dumps({"spec": spec}))


def write_grid(
    folder: Path,
    methods: dict[str, Curve],
    optima: dict[int, float],
    seeds: tuple[int, ...] = (0, 1),
    planned_seeds: tuple[int, ...] | None = None,
) -> None:
    """A grid of runs ``runs/{method}__task{t}__seed{s}.csv`` with the curves ``methods[method](t, s, optimum)``."""
    write_manifest(folder, planned_seeds or seeds)
    (folder / "runs").mkdir()
    its = np.arange(1, ITERATIONS + 1)
    for method, curve in methods.items():
        for seed in seeds:
            for task in TASKS:
                returns, success = curve(task, seed, optima[task])
                pd.DataFrame(
                    {
                        "method": method,
                        "env_id": ENV,
                        "task": task,
                        "seed": seed,
                        "iteration": its,
                        "timesteps": 512 * its,
                        "ep_rew_mean": returns,
                        "ep_len_mean": 20.0,
                        "success_rate": success,
                    }
                ).to_csv(folder / "runs" / f"{method}__task{task}__seed{seed}.csv", index=False)


def step(at: int | None, low: float = 0.2) -> Curve:
    """``low`` × the optimum before iteration ``at``, the optimum from it on (never with ``at=None``).

    The 10-iteration moving mean first reaches 90% of the optimum at ``at + 8`` (9 of 10 at the optimum:
    0.92) and 50% at ``at + 3`` (0.52), never on the boundary.
    """

    def curve(task: int, seed: int, optimum: float) -> tuple[np.ndarray, np.ndarray]:
        its = np.arange(1, ITERATIONS + 1)
        high = its >= at if at is not None else np.zeros(ITERATIONS, dtype=bool)
        return np.where(high, optimum, low * optimum), high.astype(float)

    return curve


def constant(values: Callable[[int, int], float], success: float = 1.0) -> Curve:
    """A flat curve at ``values(task, seed)`` with a flat success rate."""

    def curve(task: int, seed: int, optimum: float) -> tuple[np.ndarray, np.ndarray]:
        return np.full(ITERATIONS, values(task, seed)), np.full(ITERATIONS, success)

    return curve


def final_success(level: float) -> Curve:
    """Success 0 for the first 90% of iterations and ``level`` over the last 10% (the final level's window)."""

    def curve(task: int, seed: int, optimum: float) -> tuple[np.ndarray, np.ndarray]:
        s = np.where(np.arange(ITERATIONS) >= ITERATIONS - ITERATIONS // 10, level, 0.0)
        return s * optimum, s

    return curve


def rows(table: pd.DataFrame, measure: str) -> pd.DataFrame:
    return table[table.measure == measure].set_index("claim")


# ------------------------------------------------------------------------------------------- the statistics
def test_time_to_threshold_is_the_first_full_window_and_censored_at_the_end() -> None:
    its = np.arange(1, 101)
    r = np.where(its >= 22, 1.0, 0.2)
    assert time_to_threshold(r, its, 0.9) == (30.0, True)
    assert time_to_threshold(r, its, 0.5) == (25.0, True)
    assert time_to_threshold(r, its, 1.01) == (100.0, False)  # censored at the run's last iteration
    early = np.r_[np.ones(5), np.zeros(95)]  # above the threshold only before the first full window
    assert time_to_threshold(early, its, 0.9) == (100.0, False)
    assert time_to_threshold(np.ones(5), its[:5], 0.5) == (5.0, False)  # shorter than the window: censored
    gaps = r.copy()
    gaps[22:24] = np.nan  # NaN iterations are left out of their windows
    assert time_to_threshold(gaps, its, 0.9) == (30.0, True)
    with pytest.raises(ValueError, match="window"):
        time_to_threshold(r, its, 0.9, window=0)


def test_two_level_resamples_draw_whole_clusters_then_rows_within_them() -> None:
    clusters = np.array([7, 7, 7, 3, 3, 9, 9, 9, 9])
    index, mask = two_level_resamples(clusters, np.random.default_rng(0), n_boot=500)
    assert index.shape == mask.shape == (500, 3 * 4)
    sizes = {7: 3, 3: 2, 9: 4}
    for i, m in zip(index, mask, strict=True):
        for rows_, keep in zip(i.reshape(3, 4), m.reshape(3, 4), strict=True):
            drawn = clusters[rows_[keep]]
            assert len(set(drawn)) == 1 and keep.sum() == sizes[int(drawn[0])]  # one cluster per block, its own size
    picked = clusters[index[:, 0]]
    assert set(picked) == {3, 7, 9}  # every cluster gets drawn


def test_the_two_level_interval_carries_the_seed_spread() -> None:
    rng = np.random.default_rng(1)
    seeds = np.repeat(np.arange(6), 5)
    effect = np.array([-1.0, 0.5, 2.0, -0.5, 1.5, 0.0])
    values = effect[seeds] + 0.05 * rng.normal(size=30)
    lo1, hi1 = bootstrap_interval(values, np.random.default_rng(2))
    lo2, hi2 = two_level_interval(values, seeds, np.random.default_rng(2))
    assert lo2 < values.mean() < hi2
    assert (hi2 - lo2) > 1.8 * (hi1 - lo1)  # theory: sqrt((5/6) * 5) = 2.0 for a pure seed effect
    iid = rng.normal(size=30)
    w_iid = np.subtract(*two_level_interval(iid, seeds, np.random.default_rng(3))[::-1])
    w_one = np.subtract(*bootstrap_interval(iid, np.random.default_rng(3))[::-1])
    assert w_iid / w_one < (hi2 - lo2) / (hi1 - lo1)


def test_the_sd_ratio_and_its_interval() -> None:
    rng = np.random.default_rng(4)
    za, zb = rng.normal(size=40), rng.normal(size=40)
    a = 2 * (za - za.mean()) / za.std(ddof=1)  # independent runs, sample SDs exactly 2 and 1
    b = (zb - zb.mean()) / zb.std(ddof=1)
    assert sd_ratio(a, b) == pytest.approx(2.0)
    seeds = np.repeat(np.arange(8), 5)
    for clusters in (None, seeds):
        lo, hi = sd_ratio_interval(a, b, np.random.default_rng(5), clusters=clusters)
        assert 1.0 < lo < 2.0 < hi
    lo, hi = sd_ratio_interval(2 * b + 3, b, np.random.default_rng(6))  # a = 2b + 3 pair by pair: every resample is 2
    assert lo == pytest.approx(2.0) and hi == pytest.approx(2.0)
    assert np.isnan(sd_ratio(a[:1], b[:1])) and sd_ratio(a, np.zeros(40)) == np.inf
    with pytest.raises(ValueError, match="paired"):
        sd_ratio_interval(a, b[:-1], np.random.default_rng(0))


# ---------------------------------------------------------------------------------- the claims' kinds of row
def test_early_speed_rows_are_censored_restricted_means(tmp_path: Path, optima: dict[int, float]) -> None:
    write_grid(
        tmp_path / "g",
        {
            "fast": step(22),  # reaches 90% at iteration 30, 50% at 25
            "slow": step(52),  # 60 and 55
            "never": step(None),  # censored at 300
            "half": lambda t, s, o: step(22 if s == 0 else None)(t, s, o),  # seed 0 as fast, seed 1 never
        },
        optima,
    )
    cases = [
        claims.Claim("F", "fast beats slow", "g", "fast", "slow"),
        claims.Claim("F", "never beats fast", "g", "never", "fast"),
        claims.Claim("F", "half beats never", "g", "half", "never"),
    ]
    table = claims.evaluate_kinds(cases, tmp_path)
    t90, t50 = rows(table, "speed_90"), rows(table, "speed_50")
    r = t90.loc["fast beats slow"]
    assert (r.a_value, r.b_value, r.a_reached, r.b_reached, r.n) == (30.0, 60.0, 1.0, 1.0, 10)
    assert r.value == r.lo == r.hi == r.lo_2l == r.hi_2l == 30.0 and r.verdict == r.verdict_2l == "reproduced"
    assert t50.loc["fast beats slow", "value"] == 30.0 and t50.loc["fast beats slow", "a_value"] == 25.0
    r = t90.loc["never beats fast"]
    assert (r.a_value, r.a_reached, r.value) == (300.0, 0.0, 30.0 - 300.0) and r.verdict_2l == "reversed"
    r = t90.loc["half beats never"]  # the restricted mean over one reaching seed and one censored
    assert r.a_value == (30.0 + 300.0) / 2 and r.a_reached == 0.5 and r.value == pytest.approx(135.0)
    # one level treats the 10 runs as independent; two levels see 2 seeds, one of which never gets there
    assert r.lo > 0 and r.verdict == "reproduced"
    assert (r.lo_2l, r.hi_2l) == (0.0, 270.0) and r.verdict_2l == "not reproduced"


def test_final_level_and_fails_to_learn(tmp_path: Path, optima: dict[int, float]) -> None:
    rng = np.random.default_rng(7)
    noise = {(t, s): 0.05 * rng.normal() for t in TASKS for s in (0, 1)}
    write_grid(
        tmp_path / "g",
        {
            "ppo": final_success(0.9),
            "naive": final_success(0.2),
            "good": final_success(0.95),
            "level": lambda t, s, o: (np.full(ITERATIONS, o), np.full(ITERATIONS, 0.9 + noise[t, s])),
        },
        optima,
    )
    cases = [
        claims.Claim("F", "naive fails", "g", "naive", "ppo", "fails"),
        claims.Claim("F", "good fails", "g", "good", "ppo", "fails"),
        claims.Claim("F", "level fails", "g", "level", "ppo", "fails"),
        claims.Claim("F", "ppo beats naive", "g", "ppo", "naive"),
    ]
    table = claims.evaluate_kinds(cases, tmp_path)
    fails = rows(table, "fails_to_learn")
    assert set(table.loc[table.claim == "naive fails", "measure"]) == {"fails_to_learn"}
    r = fails.loc["naive fails"]
    assert (r.a_value, r.b_value) == (pytest.approx(0.2), pytest.approx(0.9))  # the last 10%, not the last 20%
    assert r.value == pytest.approx(-0.7) and r.hi_2l == pytest.approx(-0.7) and r.verdict_2l == "reproduced"
    assert fails.loc["good fails", "verdict_2l"] == "reversed"
    assert fails.loc["level fails", "verdict_2l"] == "not reproduced"
    final = rows(table, "final_return").loc["ppo beats naive"]
    assert final.value == pytest.approx(0.7 * np.mean([optima[t] for t in TASKS])) and final.verdict_2l == "reproduced"
    assert rows(table, "final_success").loc["ppo beats naive", "value"] == pytest.approx(0.7)


def test_variance_rows_and_the_comparable_rule(tmp_path: Path, optima: dict[int, float]) -> None:
    seeds = tuple(range(8))
    rng = np.random.default_rng(8)
    za, zb = rng.normal(size=40), rng.normal(size=40)
    za, zb = (za - za.mean()) / za.std(ddof=1), (zb - zb.mean()) / zb.std(ddof=1)
    k = {(t, s): i for i, (s, t) in enumerate((s, t) for s in seeds for t in TASKS)}
    write_grid(
        tmp_path / "g",
        {"wide": constant(lambda t, s: 1 + 0.2 * za[k[t, s]]), "narrow": constant(lambda t, s: 1 + 0.1 * zb[k[t, s]])},
        optima,
        seeds=seeds,
    )
    cases = [
        claims.Claim("F", "wide beats narrow", "g", "wide", "narrow"),
        claims.Claim("F", "narrow beats wide", "g", "narrow", "wide"),
        claims.Claim("F", "wide comparable", "g", "wide", "narrow", "comparable"),
    ]
    table = claims.evaluate_kinds(cases, tmp_path)
    sd = rows(table, "sd_whole")
    r = sd.loc["wide beats narrow"]
    assert r.value == pytest.approx(2.0) and r.a_value == pytest.approx(0.2) and r.b_value == pytest.approx(0.1)
    assert 1.0 < r.lo < 2.0 < r.hi and 1.0 < r.lo_2l < 2.0 < r.hi_2l
    assert r.verdict_2l == "reversed" and sd.loc["narrow beats wide", "verdict_2l"] == "reproduced"
    assert sd.loc["narrow beats wide", "value"] == pytest.approx(0.5)
    assert sd.loc["wide comparable", "verdict_2l"] == "reversed"  # a significantly higher SD is not "comparable"
    assert rows(table, "sd_early").loc["wide beats narrow", "value"] == pytest.approx(2.0)
    assert set(table.loc[table.claim == "wide beats narrow", "measure"]) == set(claims.KIND_MEASURES["beats"])


def test_seed_spread_widens_the_two_level_intervals(tmp_path: Path, optima: dict[int, float]) -> None:
    seeds = tuple(range(6))
    effect = dict(zip(seeds, (-1.0, 0.5, 2.0, -0.5, 1.5, 0.0), strict=True))
    rng = np.random.default_rng(9)
    noise = {(t, s): 0.05 * rng.normal() for t in TASKS for s in seeds}
    write_grid(
        tmp_path / "g",
        {"b": constant(lambda t, s: 0.0), "a": constant(lambda t, s: effect[s] + noise[t, s])},
        optima,
        seeds=seeds,
    )
    claim = claims.Claim("F", "a beats b", "g", "a", "b")
    auc = claims.evaluate([claim], tmp_path).iloc[0]
    assert (auc.whole_hi_2l - auc.whole_lo_2l) > 1.8 * (auc.whole_hi - auc.whole_lo)
    assert auc.whole_lo > 0 and auc.verdict == "reproduced"  # one level: the seeds' spread is left out
    assert auc.whole_lo_2l < 0 and auc.verdict_2l == "not reproduced"
    kinds = claims.evaluate_kinds([claim], tmp_path)
    ratios = claims.width_ratios(claims.evaluate([claim], tmp_path), kinds)
    assert ratios.set_index("measure").loc["final_return", "ratio"] > 1.8


def test_narrowing_of_a_speed_gap_is_a_difference_in_differences(tmp_path: Path, optima: dict[int, float]) -> None:
    write_grid(tmp_path / "strong", {"causal": step(22), "naive": step(122)}, optima)  # causal 100 iterations ahead
    write_grid(tmp_path / "weak", {"causal": step(22), "naive": step(42)}, optima)  # 20 ahead
    write_grid(tmp_path / "strong-level", {"causal": step(22), "naive": step(22)}, optima)  # no advantage to narrow
    table = claims.evaluate_kinds(
        [
            claims.Claim("F", "narrows", "weak", "causal", "naive", "narrows", "strong"),
            claims.Claim("F", "moot", "weak", "causal", "naive", "narrows", "strong-level"),
        ],
        tmp_path,
    )
    t90 = rows(table, "speed_90")
    assert t90.loc["narrows", "value"] == -80.0 and t90.loc["narrows", "strong_value"] == 100.0
    assert t90.loc["narrows", "verdict_2l"] == "reproduced"
    assert t90.loc["moot", "verdict_2l"].startswith("moot")
    assert "sd_whole" not in set(table.measure)  # the SD ratio has no per-run difference to narrow


def test_incomplete_missing_and_miscompiled_grids(tmp_path: Path, optima: dict[int, float]) -> None:
    # a -paper-like grid planning 3 seeds with 2 run: interim although it has MIN_RUNS runs
    write_grid(tmp_path / "partial", {"a": step(22), "b": step(52)}, optima, planned_seeds=(0, 1, 2))
    cases = [claims.Claim("F", "partial", "partial", "a", "b"), claims.Claim("F", "missing", "nowhere", "a", "b")]
    kinds = claims.evaluate_kinds(cases, tmp_path)
    auc = claims.evaluate(cases, tmp_path).set_index("claim")
    assert auc.loc["partial", "verdict"] == auc.loc["partial", "verdict_2l"] == "reproduced (interim, n = 10)"
    assert set(kinds.loc[kinds.claim == "partial", "verdict_2l"]) >= {"reproduced (interim, n = 10)"}
    missing = kinds[kinds.claim == "missing"]
    assert len(missing) == len(claims.KIND_MEASURES["beats"]) and set(missing.verdict_2l) == {"not yet measured"}
    # a recorded optimum that the compiled task does not reproduce is an error, not a silent threshold
    pd.DataFrame({"method": ["a"], "seed": [0], "task": [0], "optimum": [optima[0] + 1.0]}).to_csv(
        tmp_path / "partial" / "init_diagnostics.csv", index=False
    )
    with pytest.raises(ValueError, match="recorded optimum"):
        claims.evaluate_kinds(cases[:1], tmp_path)
    with pytest.raises(ValueError, match="has no kinds of row"):
        claims.evaluate_kinds([claims.Claim("F", "gap", "partial", "a", "b", "gap")], tmp_path)


def test_main_writes_every_kind_and_keeps_the_area_table(tmp_path: Path, optima: dict[int, float]) -> None:
    write_grid(
        tmp_path / "pick-up-key-fig",
        {"ppo": step(52), "causal_maml": step(22), "maml": final_success(0.2)},
        optima,
    )
    assert claims.main(["--results", str(tmp_path)]) == 0
    table = pd.read_csv(tmp_path / "claims.csv")
    area = [c for c in claims.AREA_COLUMNS if c in table.columns]  # no strong_* without a narrowing claim measured
    assert list(table.columns[: len(area)]) == area and "measure" in table.columns[len(area) :]
    row = table[
        (table.claim == "Pick-Up-Key: Causal-MAML adapts faster than PPO from scratch") & (table.measure == "speed_90")
    ]
    assert row.value.item() == 30.0 and row.verdict_2l.item() == "reproduced"
    fails = table[table.claim == "Pick-Up-Key: MAML fails to learn (final success below PPO's)"]
    assert fails.measure.item() == "fails_to_learn" and fails.verdict_2l.item() == "reproduced"
    paper = table[table.grid == "pick-up-key-paper"]
    assert len(paper) > 0 and set(paper.verdict) == {"not yet measured"}
    md = (tmp_path / "claims.md").read_text()
    for section in ("## Verdicts at a glance", "## Early speed", "## Final level", "## Fails to learn", "## Variance"):
        assert section in md
    assert "median width ratio" in md and "`pick-up-key-paper`" in md
    old = md.split("## Area under the curve (one-level intervals, as before)\n\n")[1].split("\n\n")[0]
    assert old.count("\n") == len(claims.paper_claims()) + 1  # the old table: its header and one line per claim


def test_a_claim_across_two_grids_pairs_their_runs_per_task_and_seed(tmp_path: Path, optima: dict[int, float]) -> None:
    # the same method name in two grids (one learner under two kinds of bounds): reaching 90% at 30 against 150
    write_grid(tmp_path / "mech", {"causal_maml": step(22)}, optima)
    write_grid(tmp_path / "manski", {"causal_maml": step(142), "ppo": step(52)}, optima)
    across = claims.Claim("B", "mech vs manski", "mech", "causal_maml", "causal_maml", "describe", b_grid="manski")
    to_ppo = claims.Claim("B", "mech vs ppo", "mech", "causal_maml", "ppo", "describe", b_grid="manski")
    assert across.grids == "mech vs manski"
    kinds = claims.evaluate_kinds([across, to_ppo], tmp_path)
    assert set(kinds.measure) == set(claims.KIND_MEASURES["describe"]) and set(kinds.grid) == {"mech vs manski"}
    r = rows(kinds, "speed_90").loc["mech vs manski"]
    assert (r.n, r.value, r.lo_2l, r.hi_2l) == (10, 120.0, 120.0, 120.0) and r.verdict_2l == "causal ahead"
    assert rows(kinds, "speed_90").loc["mech vs ppo", "value"] == 30.0
    # within one grid the same claim would compare the method with itself: nothing to show
    same = claims.evaluate_kinds([claims.Claim("B", "self", "manski", "causal_maml", "causal_maml", "describe")], tmp_path)
    assert set(same.value) == {0.0} and set(same.verdict_2l) == {"no difference shown"}
    auc = claims.evaluate([across], tmp_path).set_index("claim")
    assert auc.loc["mech vs manski", "whole"] > 0 and auc.loc["mech vs manski", "verdict_2l"] == "causal ahead"
    # interim while either grid has fewer runs than it plans; only the (task, seed) pairs both grids hold count
    write_grid(tmp_path / "manski3", {"causal_maml": step(142)}, optima, seeds=(0,), planned_seeds=(0, 1))
    short = claims.Claim("B", "short", "mech", "causal_maml", "causal_maml", "describe", b_grid="manski3")
    auc = claims.evaluate([short], tmp_path).set_index("claim")
    assert auc.loc["short", "n"] == 5 and auc.loc["short", "verdict"] == "causal ahead (interim, n = 5)"


def test_the_bounds_claims_pair_the_mechanism_grid_with_the_manski_grid() -> None:
    from claims_catalogue import MANSKI_GRID, MECHANISM_GRID

    bounds = claims.bounds_claims()
    assert {c.grids for c in bounds} == {f"{MECHANISM_GRID} vs {MANSKI_GRID}", f"{MANSKI_GRID} vs {MECHANISM_GRID}"}
    assert {(c.a, c.b) for c in bounds if c.a == c.b} == {("causal_maml",) * 2, ("causal_pretrained_ppo",) * 2}
    assert all(c.kind in ("describe", "gap") for c in bounds)
    assert {c.statement for c in claims.kind_claims()} >= {c.statement for c in bounds if c.kind == "describe"}
