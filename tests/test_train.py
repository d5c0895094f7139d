"""``cfb train`` and the rl-zoo style configs of the meta-learners (zoo_configs/{maml,pretrained_ppo,rl2}.yml)."""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest
import torch as th
import yaml
from sb3_contrib import RecurrentPPO
from stable_baselines3 import PPO

import cfb_sb3  # noqa: F401  (registers the envs)
from cfb_sb3 import cli
from cfb_sb3.common.adaptation import adapt, load_init
from cfb_sb3.maml import MAML
from cfb_sb3.posterior.sampler import NaiveModel
from cfb_sb3.common.policies import TABLE1_POLICY_KWARGS, TABLE2_POLICY_KWARGS, TABLE2_PPO_KWARGS, TABLE3_POLICY_KWARGS
from cfb_sb3.posterior.sources import build_sources
from cfb_sb3.pretrained_ppo.pretrain import pretrain_ppo
from cfb_sb3.rl2 import RL2, make_rl2_adaptation_env, rl2_hyperparameters
from cfb_sb3.train import parse_hyperparams, train_from_config

CONFIGS = Path(__file__).resolve().parents[1] / "zoo_configs"
ALGOS = ("maml", "pretrained_ppo", "rl2")
ENV_IDS = ("WindyPickUpKey-v0", "WindyGoToDoor-v0", "WindyGoToGoal-v0")
ENV_ID = "WindyPickUpKey-v0"
#: keys that are ours or the zoo's, not constructor arguments
EXTRA = {"variant", "sources", "policy", "policy_kwargs", "n_iterations"}
#: tiny runs: few demonstrations, one epoch
TINY = {
    "maml": ["sources.n_episodes:20"],
    "pretrained_ppo": ["sources.n_episodes:20", "ppo_kwargs.n_epochs:1"],
    "rl2": ["sources.n_episodes:20", "n_epochs:1"],
}


def _names(fn: Any) -> set[str]:
    return set(inspect.signature(fn).parameters)


def _entries(algo: str) -> dict[str, Any]:
    with open(CONFIGS / f"{algo}.yml") as f:
        return yaml.safe_load(f)


def _eval_policy_kwargs(text: str) -> dict[str, Any]:
    return eval(text, {"nn": th.nn})  # as rl_zoo3's exp_manager does


# ----------------------------------------------------------------------------- the YAML files
@pytest.mark.parametrize("algo", ALGOS)
def test_yaml_entries_cover_the_envs_and_merge_the_default(algo: str) -> None:
    entries = _entries(algo)
    assert set(entries) == {"default", *ENV_IDS}
    for env_id in ENV_IDS:
        assert entries[env_id] == entries["default"], env_id


@pytest.mark.parametrize("algo", ALGOS)
def test_every_yaml_key_is_a_constructor_argument(algo: str) -> None:
    """Introspects the signatures themselves (not cfb_sb3.train's lists): a misspelt key fails here."""
    if algo == "maml":
        top = _names(MAML) | {"n_iterations"}  # MAML.learn(n_iterations)
    elif algo == "pretrained_ppo":
        top = _names(pretrain_ppo) | {"policy"}
    else:
        top = _names(RL2) | _names(RecurrentPPO) | _names(RL2.learn)
    top -= {"self", "ppo_kwargs"} if algo == "rl2" else {"self"}
    for env_id, entry in _entries(algo).items():
        unknown = set(entry) - top - EXTRA
        assert not unknown, f"{algo}.yml [{env_id}]: {sorted(unknown)} are not arguments"
        assert set(entry["sources"]) <= _names(build_sources) - {"env_id", "variant", "seed"}
        if algo == "pretrained_ppo":
            assert set(entry["ppo_kwargs"]) <= _names(PPO) - {"policy", "env", "n_steps", "seed", "policy_kwargs"}
        assert entry["variant"] in ("causal", "naive")


def test_maml_yaml_is_table_1() -> None:
    entry = _entries("maml")[ENV_ID]
    expected = dict(
        n_iterations=300,
        outer_lr=3e-4,
        inner_lr=1e-4,
        frames_per_batch=512,
        max_steps=512,
        gamma=0.99,
        gae_lambda=0.95,
        ent_coef=1e-4,
        vf_coef=1.0,
    )
    assert {k: entry[k] for k in expected} == expected
    assert entry["frames_per_batch"] // entry["n_envs"] == 128  # Table 1's batch size: the rollout row length
    assert _eval_policy_kwargs(entry["policy_kwargs"]) == TABLE1_POLICY_KWARGS


def test_pretrained_ppo_yaml_is_table_2() -> None:
    entry = _entries("pretrained_ppo")[ENV_ID]
    assert entry["n_iterations"] == 300 and entry["max_steps"] == 512
    assert entry["n_steps"] * entry["n_envs"] == TABLE2_PPO_KWARGS["n_steps"] == 512
    assert entry["ppo_kwargs"] == {k: v for k, v in TABLE2_PPO_KWARGS.items() if k != "n_steps"}
    assert _eval_policy_kwargs(entry["policy_kwargs"]) == TABLE2_POLICY_KWARGS


def test_rl2_yaml_is_table_3() -> None:
    entry = _entries("rl2")[ENV_ID]
    table3 = rl2_hyperparameters()
    policy_kwargs = table3.pop("policy_kwargs")
    assert {k: entry[k] for k in table3} == table3
    assert entry["batch_size"] == 32 and entry["n_epochs"] == 30
    assert entry["n_iterations"] == 300 and entry["max_steps"] == 128 == entry["sources"]["max_steps"]
    assert entry["frames_per_iteration"] == 512
    evaluated = _eval_policy_kwargs(entry["policy_kwargs"])
    assert evaluated == policy_kwargs
    assert all(TABLE3_POLICY_KWARGS[k] == v for k, v in evaluated.items())


# ----------------------------------------------------------------------------- overrides
def test_parse_hyperparams_mirrors_the_zoo() -> None:
    parsed = parse_hyperparams(["inner_lr:3e-4", "sources.n_episodes:20", "variant:naive", "policy_kwargs:dict(a=[1])"])
    assert parsed == {"inner_lr": 3e-4, "sources.n_episodes": 20, "variant": "naive", "policy_kwargs": {"a": [1]}}


def test_train_from_config_applies_overrides_and_saves_what_it_returns(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    learner = train_from_config(
        "maml",
        ENV_ID,
        CONFIGS / "maml.yml",
        variant="naive",
        n_iterations=2,
        seed=3,
        hyperparams={"inner_lr": 3e-4, "sources.n_episodes": 20, "sources": {"tasks": [0, 1]}},
        progress=False,
    )
    out = tmp_path / "runs" / f"maml_naive_{ENV_ID}_seed3.zip"
    assert out.is_file()
    assert isinstance(learner, MAML) and learner.inner_lr == 3e-4 and learner.n_envs == 4  # override; YAML
    assert learner.seed == 3 and len(learner.tasks) == 2  # sources.tasks merged into the block
    assert all(isinstance(t.model, NaiveModel) for t in learner.tasks)  # MAML wraps models in FixedModelSource
    assert learner.num_timesteps == 2 * 4 * (512 + 512)  # iterations x meta-batch x (D_in + D_out)
    state, kwargs, _ = load_init(str(out))
    saved = learner.policy.state_dict()
    assert set(state) == set(saved) and all(th.equal(state[k], saved[k]) for k in saved)
    assert kwargs["net_arch"] == TABLE1_POLICY_KWARGS["net_arch"]


# ----------------------------------------------------------------------------- the CLI
def _adapt_zip(algo: str, path: Path) -> Any:
    if algo == "rl2":
        cmdp = gym.make(ENV_ID, task=0, domain="target", max_steps=128).unwrapped.to_cmdp(with_demonstrator=False)
        env = make_rl2_adaptation_env(cmdp, max_steps=128)
        return adapt(str(path), ENV_ID, 0, algo="recurrent_ppo", env=env, n_iterations=1, ppo_kwargs={"n_epochs": 1})
    return adapt(str(path), ENV_ID, 0, n_iterations=1, ppo_kwargs={"n_epochs": 1})


@pytest.mark.parametrize("algo", ALGOS)
def test_cli_train_writes_a_zip_that_adapt_accepts(algo: str, tmp_path: Path, capsys) -> None:
    out = tmp_path / f"{algo}.zip"
    argv = ["train", "--algo", algo, "--env", ENV_ID, "--conf-file", str(CONFIGS / f"{algo}.yml")]
    argv += ["--n-iterations", "1", "--seed", "1", "--out", str(out), "--hyperparams", *TINY[algo]]
    assert cli.main(argv) == 0
    captured = capsys.readouterr()
    assert str(out) in captured.out
    assert "iteration 1/1" in captured.err
    _, kwargs, policy_class = load_init(str(out))
    assert policy_class == ("RecurrentActorCriticPolicy" if algo == "rl2" else "ActorCriticPolicy")
    assert kwargs["net_arch"] == (TABLE3_POLICY_KWARGS if algo == "rl2" else TABLE1_POLICY_KWARGS)["net_arch"]
    curve = _adapt_zip(algo, out)
    assert len(curve) == 1 and int(curve["timesteps"].iloc[0]) == 512


# ----------------------------------------------------------------------------- bad input
def _bad_yaml(tmp_path: Path, key: str, value: Any) -> Path:
    entries = _entries("maml")
    entries[ENV_ID] = {**entries[ENV_ID], key: value}
    path = tmp_path / "bad.yml"
    path.write_text(yaml.safe_dump(entries))
    return path


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(algo="dqn"), r"unknown algo 'dqn'.*maml"),
        (dict(env_id="CartPole-v1"), r"env 'CartPole-v1' has no entry.*WindyGoToDoor-v0"),
        (dict(variant="confounded"), r"unknown variant 'confounded'.*causal"),
        (dict(hyperparams={"lerning_rate": 1e-3}), r"unknown maml key\(s\) \['lerning_rate'\].*accepted keys.*outer_lr"),
        (dict(hyperparams={"sources.n_episode": 5}), r"unknown sources key\(s\) \['n_episode'\].*n_episodes"),
        (dict(hyperparams={"seed": 5}), r"\['seed'\].*--seed"),
        (dict(n_iterations=0), r"n_iterations must be a positive integer, got 0"),
    ],
)
def test_bad_inputs_raise_naming_the_value(kwargs: dict[str, Any], match: str) -> None:
    args: dict[str, Any] = dict(algo="maml", env_id=ENV_ID)
    args.update(kwargs)
    algo, env_id = args.pop("algo"), args.pop("env_id")
    with pytest.raises(ValueError, match=match):
        train_from_config(algo, env_id, CONFIGS / "maml.yml", progress=False, **args)


def test_unknown_yaml_key_is_named_with_the_file(tmp_path: Path) -> None:
    path = _bad_yaml(tmp_path, "inner_learning_rate", 1e-4)
    with pytest.raises(ValueError, match=r"bad\.yml \[WindyPickUpKey-v0\]: unknown maml key\(s\) \['inner_learning_rate'\]"):
        train_from_config("maml", ENV_ID, path, progress=False)


def test_wrong_policy_for_the_algo_is_rejected() -> None:
    with pytest.raises(ValueError, match=r"rl2 builds a 'MlpLstmPolicy' policy, got policy='MlpPolicy'"):
        train_from_config("rl2", ENV_ID, CONFIGS / "rl2.yml", hyperparams={"policy": "MlpPolicy"}, progress=False)


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--algo", "a2c", "--env", ENV_ID], "'a2c'"),
        (["--algo", "rl2", "--env", "WindyLava-v0"], "'WindyLava-v0'"),
        (["--algo", "pretrained_ppo", "--env", ENV_ID, "--hyperparams", "ppo_kwargs.n_epoch:1"], "['n_epoch']"),
        (["--algo", "maml", "--env", ENV_ID, "--hyperparams", "sources"], "'sources'"),
    ],
)
def test_cli_bad_input_returns_2_with_a_message(extra: list[str], needle: str, capsys) -> None:
    assert cli.main(["train", *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cfb train: error:") and needle in err
