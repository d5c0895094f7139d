"""bench/timeouts.py: per-method and per-run shares of iterations at the episode limit, on synthetic runs."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pandas as pd

_SPEC = importlib.util.spec_from_file_location("timeouts", Path(__file__).resolve().parents[1] / "bench" / "timeouts.py")
assert _SPEC is not None and _SPEC.loader is not None
timeouts = importlib.util.module_from_spec(_SPEC)
sys.modules["timeouts"] = timeouts
_SPEC.loader.exec_module(timeouts)


def _write_run(folder: Path, method: str, task: int, seed: int, lengths: np.ndarray) -> None:
    n = len(lengths)
    pd.DataFrame(
        {
            "iteration": np.arange(1, n + 1),
            "timesteps": 512 * np.arange(1, n + 1),
            "ep_rew_mean": np.linspace(0.0, 1.0, n),
            "ep_len_mean": lengths.astype(float),
            "success_rate": 0.5,
            "method": method,
            "task": task,
            "seed": seed,
        }
    ).to_csv(folder / "runs" / f"{method}__task{task}__seed{seed}.csv", index=False)


def test_shares_diagnostics_and_associations(tmp_path: Path) -> None:
    (tmp_path / "runs").mkdir()
    # run k of causal_maml sits at the limit for its first k of 10 iterations; run 3 ends there too
    diag = []
    for k in range(4):
        lengths = np.where(np.arange(10) < k, 512, 40)
        if k == 3:
            lengths[-1] = 512
        _write_run(tmp_path, "causal_maml", k, 0, lengths)
        diag.append(
            {
                "method": "causal_maml",
                "seed": 0,
                "task": k,
                "init_value": -k,
                "init_entropy": 0.5,
                "passage_prob": k / 10,
                "lava_prob": 0.0,
                "optimum": 1.0,
            }
        )
    _write_run(tmp_path, "ppo", 0, 0, np.full(10, 40))
    (tmp_path / "runs" / "ppo__task0__seed0.timing.csv").write_text("iteration,wall_time\n")
    pd.DataFrame(diag).to_csv(tmp_path / "init_diagnostics.csv", index=False)

    per_method = timeouts.timeouts(tmp_path).set_index("method")
    assert per_method.loc["causal_maml", "n_runs"] == 4 and per_method.loc["causal_maml", "timeout_runs"] == 1
    # first 20% = iterations 1-2: at the limit in 0, 1, 2, 2 of them
    assert per_method.loc["causal_maml", "early_limit_share"] == 5 / 8
    assert per_method.loc["ppo", "limit_share"] == 0.0

    runs = timeouts.run_shares(tmp_path)
    assert len(runs) == 5  # the timing sidecar is not a run
    maml = runs[runs["method"] == "causal_maml"].sort_values("task")
    assert maml["early_limit_share"].tolist() == [0.0, 0.5, 1.0, 1.0]
    assert maml["limit_share"].tolist() == [0.0, 0.1, 0.2, 0.4]
    assert maml["ends_in_timeouts"].tolist() == [False, False, False, True]
    assert maml["init_value"].tolist() == [0, -1, -2, -3]
    assert runs.loc[runs["method"] == "ppo", "init_value"].isna().all()

    table = timeouts.associations(runs).set_index("method")
    assert table.loc["causal_maml", "rho_init_value"] < -0.9 and table.loc["causal_maml", "rho_passage_prob"] > 0.9
    assert np.isnan(table.loc["causal_maml", "rho_init_entropy"])  # a constant diagnostic has no rank correlation
    assert table.loc["all", "n_runs"] == 5


def test_main_writes_both_tables(tmp_path: Path, capsys) -> None:
    (tmp_path / "runs").mkdir()
    _write_run(tmp_path, "ppo", 0, 1, np.full(10, 512))
    assert timeouts.main([str(tmp_path), "--associations"]) == 0
    assert pd.read_csv(tmp_path / "timeouts.csv")["timeout_runs"].tolist() == [1]
    assert pd.read_csv(tmp_path / "timeouts_runs.csv")["seed"].tolist() == [1]
    assert "Spearman" in capsys.readouterr().out
