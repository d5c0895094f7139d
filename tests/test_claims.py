"""bench/claims.py: the mechanical verdicts of the paper's claims, on synthetic grids with known answers."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

_SPEC = importlib.util.spec_from_file_location("claims", Path(__file__).resolve().parents[1] / "bench" / "claims.py")
assert _SPEC is not None and _SPEC.loader is not None
claims = importlib.util.module_from_spec(_SPEC)
sys.modules["claims"] = claims  # dataclasses look their module up
_SPEC.loader.exec_module(claims)


def write_grid(folder: Path, returns: dict[str, np.ndarray], iterations: int = 300) -> None:
    """A grid of runs: ``returns[method][k]`` is the constant return of run k (task k % 5, seed k // 5)."""
    (folder / "runs").mkdir(parents=True)
    for method, values in returns.items():
        for k, value in enumerate(values):
            task, seed = k % 5, k // 5
            curve = pd.DataFrame(
                {
                    "method": method,
                    "env_id": "WindyPickUpKey-v0",
                    "task": task,
                    "seed": seed,
                    "iteration": np.arange(1, 11),
                    "timesteps": 512 * np.arange(1, 11),
                    "ep_rew_mean": np.full(10, float(value)),
                    "ep_len_mean": 10.0,
                    "success_rate": 1.0,
                }
            )
            curve.to_csv(folder / "runs" / f"{method}__task{task}__seed{seed}.csv", index=False)
            curve[["iteration"]].assign(wall_time=1.0).to_csv(
                folder / "runs" / f"{method}__task{task}__seed{seed}.timing.csv", index=False
            )
    (folder / "manifest.json").write_text(json.dumps({"spec": {"adaptation_iterations": iterations}}))


def test_verdicts_follow_the_intervals(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    base = rng.normal(size=10)
    write_grid(
        tmp_path / "g",
        {
            "b": base,
            "ahead": base + 1 + 0.1 * rng.normal(size=10),
            "behind": base - 1,
            "same": base + 0.3 * rng.normal(size=10),
        },
    )
    write_grid(tmp_path / "few", {"b": base[:6], "ahead": base[:6] + 1})
    write_grid(tmp_path / "short", {"b": base, "ahead": base + 1}, iterations=100)
    cases = [
        claims.Claim("F", "ahead", "g", "ahead", "b"),
        claims.Claim("F", "behind", "g", "behind", "b"),
        claims.Claim("F", "same", "g", "same", "b"),
        claims.Claim("F", "comparable", "g", "same", "b", "comparable"),
        claims.Claim("F", "comparable, behind", "g", "behind", "b", "comparable"),
        claims.Claim("F", "gap", "g", "ahead", "b", "gap"),
        claims.Claim("F", "few runs", "few", "ahead", "b"),
        claims.Claim("F", "short runs", "short", "ahead", "b"),
        claims.Claim("F", "missing method", "g", "nope", "b"),
        claims.Claim("F", "missing grid", "nowhere", "ahead", "b"),
    ]
    table = claims.evaluate(cases, tmp_path).set_index("claim")
    assert table.loc["ahead", "verdict"] == "reproduced" and table.loc["ahead", "n"] == 10
    assert table.loc["ahead", "whole"] == pytest.approx(1.0, abs=0.1)
    assert table.loc["behind", "verdict"] == "reversed"
    assert table.loc["behind", "whole"] == pytest.approx(-1.0)
    assert table.loc["same", "verdict"] == "not reproduced"
    assert table.loc["comparable", "verdict"] == "consistent"
    assert table.loc["comparable, behind", "verdict"] == "reversed"
    assert table.loc["gap", "verdict"] == "gap"
    assert table.loc["few runs", "verdict"] == "reproduced (interim, n = 6)"
    assert table.loc["short runs", "verdict"] == "reproduced (interim, n = 10)"
    assert table.loc["missing method", "verdict"] == table.loc["missing grid", "verdict"] == "not yet measured"
    markdown = claims.to_markdown(table.reset_index())
    assert markdown.count("\n") == len(cases) + 2 and "| not yet measured |" in markdown


def test_the_narrowing_gap_is_a_paired_difference_in_differences(tmp_path: Path) -> None:
    base = np.linspace(-1, 1, 10)
    write_grid(tmp_path / "strong", {"naive": base, "causal": base + 1.0})
    write_grid(tmp_path / "weak", {"naive": base, "causal": base + np.linspace(0.1, 0.2, 10)})
    write_grid(tmp_path / "wider", {"naive": base, "causal": base + 2.0})
    # no causal advantage under strong confounding: falling further behind under weak is not "narrowing"
    write_grid(tmp_path / "strong-behind", {"naive": base, "causal": base - 0.1})
    write_grid(tmp_path / "weak-behind", {"naive": base, "causal": base - 0.5})
    table = claims.evaluate(
        [
            claims.Claim("F", "narrows", "weak", "causal", "naive", "narrows", "strong"),
            claims.Claim("F", "widens", "wider", "causal", "naive", "narrows", "strong"),
            claims.Claim("F", "behind", "weak-behind", "causal", "naive", "narrows", "strong-behind"),
        ],
        tmp_path,
    ).set_index("claim")
    assert table.loc["narrows", "whole"] == pytest.approx(0.15 - 1.0)
    assert table.loc["narrows", "strong_whole"] == pytest.approx(1.0)
    assert table.loc["narrows", "verdict"] == "reproduced"
    assert table.loc["widens", "verdict"] == "reversed"
    assert table.loc["behind", "whole"] == pytest.approx(-0.4)
    assert table.loc["behind", "verdict"] == table.loc["behind", "verdict_early"]
    assert table.loc["behind", "verdict"].startswith("moot")


def test_unknown_kind_is_refused() -> None:
    with pytest.raises(ValueError, match="telepathy"):
        claims.verdict("telepathy", -1.0, 1.0)
