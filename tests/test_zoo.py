"""The adaptation learners' configs run in rl-baselines3-zoo itself (zoo_configs/ppo.yml, ppo_lstm.yml)."""

from __future__ import annotations

import importlib.util
import inspect
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch as th
import yaml

from stable_baselines3 import PPO

from cfb_sb3.common.policies import TABLE2_POLICY_KWARGS, TABLE2_PPO_KWARGS, TABLE3_PPO_KWARGS

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "zoo_configs"
ENV_IDS = ("WindyPickUpKey-v0", "WindyGoToDoor-v0", "WindyGoToGoal-v0")
#: zoo algo -> (config, PPO hyperparameters it must match, frames for the smoke run)
CASES: dict[str, tuple[str, dict[str, Any], int]] = {
    "ppo": ("ppo.yml", TABLE2_PPO_KWARGS, 1024),
    "ppo_lstm": ("ppo_lstm.yml", TABLE3_PPO_KWARGS, 512),
}


def _entries(name: str) -> dict[str, Any]:
    with open(CONFIGS / name) as f:
        return yaml.safe_load(f)


@pytest.mark.parametrize("algo", sorted(CASES))
def test_zoo_yaml_matches_the_tables_used_by_the_code(algo: str) -> None:
    """ppo.yml is Table 2 and ppo_lstm.yml Table 3 as cfb_sb3.common.policies reads them (batch 32, 30 epochs for RL²)."""
    name, table, _ = CASES[algo]
    entries = _entries(name)
    sb3_defaults = {k: p.default for k, p in inspect.signature(PPO).parameters.items()}
    assert set(entries) == set(ENV_IDS)
    for env_id in ENV_IDS:
        entry = entries[env_id]
        assert {k: entry.get(k, sb3_defaults[k]) for k in table} == table, env_id
        assert entry["n_timesteps"] == 4000 * 512
        assert entry["env_kwargs"]["max_steps"] == (128 if algo == "ppo_lstm" else 512)
    if algo == "ppo":
        assert eval(entries[ENV_IDS[0]]["policy_kwargs"], {"nn": th.nn}) == TABLE2_POLICY_KWARGS
    else:
        assert (entries[ENV_IDS[0]]["batch_size"], entries[ENV_IDS[0]]["n_epochs"]) == (32, 30)


@pytest.mark.parametrize("algo", sorted(CASES))
def test_rl_zoo_trains_and_saves_a_model(algo: str, tmp_path: Path) -> None:
    if importlib.util.find_spec("rl_zoo3") is None:
        pytest.skip("rl_zoo3 is not installed")
    name, table, n_timesteps = CASES[algo]
    env_id = ENV_IDS[0]
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", algo, "--env", env_id, "--gym-packages", "cfb_sb3"]
    cmd += ["--conf-file", str(CONFIGS / name), "-n", str(n_timesteps), "-f", str(tmp_path), "--seed", "0"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}  # the zoo leaves torch's thread count; 1 is far faster here
    result = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    zips = sorted(tmp_path.glob(f"{algo}/{env_id}_*/{env_id}.zip"))
    assert len(zips) == 1, sorted(str(p) for p in tmp_path.rglob("*"))
    if algo == "ppo":
        model = PPO.load(zips[0], device="cpu")
    else:
        from sb3_contrib import RecurrentPPO

        model = RecurrentPPO.load(zips[0], device="cpu")
    assert model.num_timesteps == n_timesteps
    assert (model.n_steps, model.batch_size, model.n_epochs) == (512, table["batch_size"], table["n_epochs"])
    if algo == "ppo_lstm":
        assert model.policy.lstm_actor.hidden_size == 64
