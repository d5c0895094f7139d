"""bench/curve_stats.py --against: two folders compared run for run, on synthetic grids with known answers."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

_SPEC = importlib.util.spec_from_file_location("curve_stats", Path(__file__).resolve().parents[1] / "bench" / "curve_stats.py")
assert _SPEC is not None and _SPEC.loader is not None
curve_stats = importlib.util.module_from_spec(_SPEC)
sys.modules["curve_stats"] = curve_stats
_SPEC.loader.exec_module(curve_stats)


def _grid(folder: Path, returns: dict[str, float]) -> None:
    (folder / "runs").mkdir(parents=True)
    for method, value in returns.items():
        for task in range(3):
            pd.DataFrame(
                {
                    "method": method,
                    "task": task,
                    "seed": 0,
                    "iteration": np.arange(1, 11),
                    "timesteps": 512 * np.arange(1, 11),
                    "ep_rew_mean": np.full(10, value + task),
                    "ep_len_mean": 10.0,
                    "success_rate": 1.0,
                }
            ).to_csv(folder / "runs" / f"{method}__task{task}__seed0.csv", index=False)


def test_against_pairs_each_shared_method_with_its_twin(tmp_path: Path) -> None:
    _grid(tmp_path / "a", {"maml": 1.0, "ppo": 0.5, "rl2": 0.0})
    _grid(tmp_path / "b", {"maml": 0.25, "ppo": 0.5, "causal_maml": 9.0})
    assert curve_stats.main([str(tmp_path / "a"), "--against", str(tmp_path / "b")]) == 0
    table = pd.read_csv(tmp_path / "a" / "curve_stats_vs_b.csv").set_index("method")
    assert table.loc["maml - maml@b", "mean_return"] == pytest.approx(0.75)
    assert table.loc["ppo - ppo@b", "mean_return"] == pytest.approx(0.0)
    assert table.loc["maml - maml@b", "n_runs"] == 3
    assert not any("rl2" in m or "causal_maml" in m for m in table.index)  # only the methods both folders ran


def test_against_rejects_pairs_and_disjoint_folders(tmp_path: Path) -> None:
    _grid(tmp_path / "a", {"maml": 1.0})
    _grid(tmp_path / "b", {"ppo": 1.0})
    with pytest.raises(SystemExit):
        curve_stats.main([str(tmp_path / "a"), "--against", str(tmp_path / "b"), "--pairs", "maml:ppo"])
    with pytest.raises(SystemExit):
        curve_stats.main([str(tmp_path / "a"), "--against", str(tmp_path / "b")])


def test_with_pairs_methods_across_folders(tmp_path: Path) -> None:
    _grid(tmp_path / "a", {"causal_pretrained_ppo": 2.0})
    _grid(tmp_path / "b", {"pretrained_ppo": 0.5, "ppo": 0.0})
    _grid(tmp_path / "c", {"oracle_pretrained_ppo": 2.25})
    argv = [str(tmp_path / "a"), "--with", str(tmp_path / "b"), str(tmp_path / "c"), "--pairs"]
    pairs = ["causal_pretrained_ppo:pretrained_ppo@b", "oracle_pretrained_ppo@c:causal_pretrained_ppo"]
    assert curve_stats.main([*argv, *pairs]) == 0
    table = pd.read_csv(tmp_path / "a" / "curve_stats_with_b+c.csv").set_index("method")
    assert table.loc["causal_pretrained_ppo - pretrained_ppo@b", "mean_return"] == pytest.approx(1.5)
    assert table.loc["oracle_pretrained_ppo@c - causal_pretrained_ppo", "mean_return"] == pytest.approx(0.25)
    assert "ppo@b" not in table.index  # the other folders contribute only the methods the pairs name
    with pytest.raises(SystemExit):  # a label no folder ran
        curve_stats.main([*argv, "causal_pretrained_ppo:maml@b"])
    with pytest.raises(SystemExit):  # --with without --pairs
        curve_stats.main([str(tmp_path / "a"), "--with", str(tmp_path / "b")])
