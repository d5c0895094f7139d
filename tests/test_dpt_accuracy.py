"""bench/dpt_accuracy.py: a results folder's DPT initialisations measured on the true target tasks."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch as th

from cfb_sb3.dpt import DPT
from cfb_sb3.windy.tasks import compile_task

_BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(_BENCH))
_SPEC = importlib.util.spec_from_file_location("dpt_accuracy", _BENCH / "dpt_accuracy.py")
assert _SPEC is not None and _SPEC.loader is not None
dpt_accuracy = importlib.util.module_from_spec(_SPEC)
sys.modules["dpt_accuracy"] = dpt_accuracy
_SPEC.loader.exec_module(dpt_accuracy)

SPEC_YAML = """
tiny-dpt:
  env_id: WindyPickUpKey-v0
  methods: [dpt]
  target_tasks: [0]
  seeds: [0]
"""


def _constant_dpt(obs_dim: int, n_actions: int, action: int) -> DPT:
    """A DPT whose logits ignore everything and favour ``action``: it plays one fixed action."""
    model = DPT(obs_dim, n_actions, context_len=16, d_model=16, n_layers=1, n_heads=2, seed=0)
    with th.no_grad():
        model.head.weight.zero_()
        model.head.bias.copy_(th.nn.functional.one_hot(th.tensor(action), n_actions).float() * 40.0)
    return model


def test_constant_dpt_measures(tmp_path: Path) -> None:
    spec_file = tmp_path / "specs.yml"
    spec_file.write_text(SPEC_YAML)
    folder = tmp_path / "tiny-dpt"
    (folder / "models").mkdir(parents=True)
    (folder / "manifest.json").write_text(json.dumps({"spec": {"name": "tiny-dpt"}}))
    cmdp = compile_task("WindyPickUpKey-v0", 0, domain="target", confounding="strong")
    obs_dim, n_actions = np.asarray(cmdp.obs_table).shape[1], cmdp.n_actions
    action = 2  # "forward"
    _constant_dpt(obs_dim, n_actions, action).save(folder / "models" / "dpt__seed3.zip")
    (folder / "models" / "ppo__seed0.zip").write_bytes(b"not a DPT")  # ignored: not a DPT name

    assert dpt_accuracy.main([str(folder), "--spec-file", str(spec_file)]) == 0
    table = pd.read_csv(folder / dpt_accuracy.OUT)
    assert list(table["method"]) == ["dpt"] and list(table["seed"]) == [3]
    row = table.iloc[0]
    # a fixed action answers the same with and without the context, and no better than the best fixed action
    for suffix in ("", "_mixed"):
        assert row[f"acc_ctx{suffix}"] == pytest.approx(row[f"acc_noctx{suffix}"])
        assert row[f"acc_ctx{suffix}"] <= row[f"constant{suffix}"] + 1e-12
        assert 0.0 < row[f"chance{suffix}"] <= row[f"constant{suffix}"] <= 1.0
    # its empty-context policy is the one-action table, evaluated exactly
    table_policy = np.zeros((cmdp.n_states, n_actions))
    table_policy[:, action] = 1.0
    assert row["empty_return"] == pytest.approx(cmdp.evaluate(table_policy, gamma=1.0), abs=1e-6)
    assert row["random_return"] < row["optimal_return"] and row["empty_return"] <= row["optimal_return"] + 1e-9


def test_bad_folders(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "models").mkdir()
    assert dpt_accuracy.main([str(tmp_path)]) == 2
    assert "no DPT initialisation" in capsys.readouterr().err
    (tmp_path / "models" / "causal_dpt__seed0.zip").write_bytes(b"")
    assert dpt_accuracy.main([str(tmp_path)]) == 2
    assert "no manifest.json" in capsys.readouterr().err
    assert not (tmp_path / dpt_accuracy.OUT).exists()
