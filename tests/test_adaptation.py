"""Adaptation runs: the learning-curve contract, reproducibility, backends and meta-initialisations."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

from cfb_sb3.common.adaptation import CURVE_COLUMNS, adapt, adapt_many, make_adaptation_env
from cfb_sb3.common.policies import TABLE2_POLICY_KWARGS, TWO_HEADED_POLICY_KWARGS, get_policy_kwargs

ENV_ID = "WindyPickUpKey-v0"


class CaptureStart(BaseCallback):
    """Keep a copy of the policy parameters at the start of training (i.e. the loaded initialisation)."""

    def _on_training_start(self) -> None:
        self.state = {k: v.detach().clone() for k, v in self.model.policy.state_dict().items()}

    def _on_step(self) -> bool:
        return True


def _same_state(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(th.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def init_model() -> PPO:
    """An SB3 PPO on the target task's env with Table 2's architecture (random but non-default weights)."""
    env = make_adaptation_env(ENV_ID, 0)
    model = PPO("MlpPolicy", env, seed=123, policy_kwargs=get_policy_kwargs("table2"), device="cpu")
    with th.no_grad():
        for p in model.policy.parameters():
            p.add_(0.01)
    return model


@pytest.mark.parametrize("backend", ["tabular", "minigrid"])
def test_curve_columns_dtypes_and_values(backend: str) -> None:
    curve = adapt(None, ENV_ID, 1, n_iterations=2, backend=backend, method="ppo", seed=3)
    assert tuple(curve.columns) == CURVE_COLUMNS
    assert len(curve) == 2
    for col in ("iteration", "timesteps", "n_episodes", "task", "seed"):
        assert curve[col].dtype == np.int64, col
    for col in ("ep_rew_mean", "ep_len_mean", "success_rate", "wall_time"):
        assert curve[col].dtype == np.float64, col
    for col in ("method", "env_id"):
        assert pd.api.types.is_string_dtype(curve[col]), col
    assert curve["iteration"].tolist() == [1, 2]
    assert curve["timesteps"].tolist() == [512, 1024]
    assert (curve[["method", "env_id", "task", "seed"]].drop_duplicates().values.tolist()) == [["ppo", ENV_ID, 1, 3]]
    # NaN exactly when no episode ended; otherwise means of real episodes
    ended = curve["n_episodes"] > 0
    assert curve.loc[ended, ["ep_rew_mean", "ep_len_mean"]].notna().all().all()
    assert curve.loc[~ended, "ep_rew_mean"].isna().all()
    assert (curve.loc[ended, "ep_len_mean"].between(1, 512)).all()
    assert (curve.loc[ended, "success_rate"].between(0, 1)).all()
    # a random policy in a lava corridor: episodes are short and the return lies in the reward range
    assert curve["n_episodes"].sum() >= 2
    assert (curve.loc[ended, "ep_rew_mean"].between(-1.0, 2.5)).all()
    assert curve["wall_time"].is_monotonic_increasing


@pytest.mark.parametrize("backend", ["tabular", "minigrid"])
def test_same_seed_same_curve_bit_for_bit(backend: str) -> None:
    a = adapt(None, ENV_ID, 0, n_iterations=2, seed=7, backend=backend)
    b = adapt(None, ENV_ID, 0, n_iterations=2, seed=7, backend=backend)
    c = adapt(None, ENV_ID, 0, n_iterations=2, seed=8, backend=backend)
    pd.testing.assert_frame_equal(a.drop(columns="wall_time"), b.drop(columns="wall_time"), check_exact=True)
    assert not a["ep_rew_mean"].equals(c["ep_rew_mean"]) or not a["n_episodes"].equals(c["n_episodes"])


@pytest.mark.parametrize("algo, n_steps", [("ppo", 512), ("recurrent_ppo", 128)])
def test_distribution_checks_do_not_change_a_run(algo: str, n_steps: int) -> None:
    """The runner's workers turn torch.distributions' argument checks off (``_worker_init``): same curve."""
    from cfb_sb3.experiments.runner import _worker_init

    def run() -> pd.DataFrame:
        kwargs = dict(n_epochs=2) if algo == "recurrent_ppo" else {}
        curve = adapt(None, ENV_ID, 1, n_iterations=2, seed=5, algo=algo, n_steps=n_steps, ppo_kwargs=kwargs)
        return curve.drop(columns="wall_time")

    before, threads = th.distributions.Distribution._validate_args, th.get_num_threads()
    try:
        th.distributions.Distribution.set_default_validate_args(True)
        checked = run()
        _worker_init()
        assert th.distributions.Distribution._validate_args is False
        pd.testing.assert_frame_equal(run(), checked, check_exact=True)
    finally:
        th.distributions.Distribution.set_default_validate_args(before)
        th.set_num_threads(threads)


def test_random_init_is_seeded_and_meta_init_is_loaded(init_model: PPO, tmp_path) -> None:
    want = {k: v.detach().clone() for k, v in init_model.policy.state_dict().items()}
    path = tmp_path / "meta.zip"
    init_model.save(path)
    for init in (init_model, init_model.policy, want, str(path), path.with_suffix("")):
        probe = CaptureStart()
        adapt(init, ENV_ID, 0, n_iterations=1, callback=probe)
        assert _same_state(probe.state, want), type(init)
    probe = CaptureStart()
    adapt(None, ENV_ID, 0, n_iterations=1, callback=probe)
    assert not _same_state(probe.state, want)


def test_architecture_mismatches_raise(init_model: PPO) -> None:
    with pytest.raises(ValueError, match="shape"):  # [64, 64] heads vs Table 2's [32, 32, 32]
        adapt(init_model, ENV_ID, 0, n_iterations=1, policy_kwargs=dict(net_arch=dict(pi=[64, 64, 64], vf=[64, 64, 64])))
    with pytest.raises(ValueError, match="missing parameters"):
        adapt(init_model.policy.state_dict(), ENV_ID, 0, n_iterations=1, policy_kwargs=TWO_HEADED_POLICY_KWARGS)
    with pytest.raises(ValueError, match="activation_fn"):
        adapt(init_model, ENV_ID, 0, n_iterations=1, policy_kwargs={**TABLE2_POLICY_KWARGS, "activation_fn": th.nn.ReLU})
    with pytest.raises(ValueError, match="shape"):  # another family: a different observation size
        adapt(init_model, "WindyGoToDoor-v0", 0, n_iterations=1)
    with pytest.raises(ValueError, match="needs algo='ppo'"):
        adapt(init_model, ENV_ID, 0, n_iterations=1, algo="recurrent_ppo")


def test_recurrent_ppo_and_its_init() -> None:
    fast = dict(n_epochs=1)
    curve, model = adapt(
        None, ENV_ID, 0, n_iterations=1, algo="recurrent_ppo", n_steps=128, ppo_kwargs=fast, return_model=True
    )
    assert curve["timesteps"].tolist() == [128]
    assert type(model.policy).__name__ == "RecurrentActorCriticPolicy"
    assert model.policy.lstm_actor.hidden_size == 64
    probe = CaptureStart()
    adapt(model.policy, ENV_ID, 0, n_iterations=1, algo="recurrent_ppo", n_steps=128, ppo_kwargs=fast, callback=probe)
    assert _same_state(probe.state, model.policy.state_dict())
    with pytest.raises(ValueError, match="needs algo='recurrent_ppo'"):
        adapt(model.policy, ENV_ID, 0, n_iterations=1)


def test_two_headed_architecture() -> None:
    _, model = adapt(None, ENV_ID, 0, n_iterations=1, policy_kwargs=TWO_HEADED_POLICY_KWARGS, return_model=True)
    shapes = {k: tuple(v.shape) for k, v in model.policy.state_dict().items()}
    obs_dim = model.observation_space.shape[0]
    assert shapes["features_extractor.net.1.weight"] == (64, obs_dim)  # the shared layer
    assert shapes["mlp_extractor.policy_net.0.weight"] == (64, 64)
    assert shapes["mlp_extractor.value_net.0.weight"] == (64, 64)
    assert shapes["action_net.weight"] == (5, 64)


def test_adapt_many_concatenates() -> None:
    curves = adapt_many(None, ENV_ID, tasks=[0, 1], seeds=[0], n_iterations=1)
    assert curves[["task", "seed"]].values.tolist() == [[0, 0], [1, 0]]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(backend="gpu"), "'gpu'"),
        (dict(algo="sac"), "'sac'"),
        (dict(domain="train"), "'train'"),
        (dict(n_iterations=0), "n_iterations"),
        (dict(ppo_kwargs=dict(n_steps=64)), "n_steps"),
        (dict(ppo_kwargs=dict(seed=1)), "'seed'"),
    ],
)
def test_bad_arguments_raise(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        adapt(None, ENV_ID, 0, **kwargs)


def test_bad_init_raises(tmp_path) -> None:
    with pytest.raises(ValueError, match="does not exist"):
        adapt(str(tmp_path / "nope.zip"), ENV_ID, 0, n_iterations=1)
    with pytest.raises(ValueError, match="init must be"):
        adapt(3.5, ENV_ID, 0, n_iterations=1)


def test_ready_env_for_rl2_adaptation() -> None:
    from cfb_sb3.windy.tasks import compile_task
    from cfb_sb3.rl2 import make_rl2_adaptation_env

    cmdp = compile_task(ENV_ID, 0, domain="target")
    trial = make_rl2_adaptation_env(cmdp, max_steps=64)
    curve = adapt(
        None,
        ENV_ID,
        0,
        algo="recurrent_ppo",
        env=trial,
        n_steps=128,
        n_iterations=2,
        method="rl2",
        ppo_kwargs=dict(n_epochs=1),
    )
    assert curve["timesteps"].tolist() == [128, 256]
    assert (curve["method"] == "rl2").all()
    with pytest.raises(ValueError, match=r"VecEnv or a gym\.Env"):
        adapt(None, ENV_ID, 0, env="WindyPickUpKey-v0", n_iterations=1)
