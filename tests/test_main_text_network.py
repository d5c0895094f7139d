"""The paper's main-text network as a named policy option: a shared 64-unit layer, then 64 units per head."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO

from cfb_sb3.common.adaptation import make_adaptation_env
from cfb_sb3.common.policies import (
    MAIN_TEXT_POLICY_KWARGS,
    POLICY_KWARGS,
    TABLE2_POLICY_KWARGS,
    SharedMlpExtractor,
    get_policy_kwargs,
)

ENV_ID = "WindyPickUpKey-v0"
N_STEPS = 64


def linear_layers(module: th.nn.Module) -> list[tuple[int, int]]:
    """``(out, in)`` of every ``Linear`` in ``module``, in order."""
    return [(m.out_features, m.in_features) for m in module.modules() if isinstance(m, th.nn.Linear)]


@pytest.fixture(scope="module")
def model() -> PPO:
    env = make_adaptation_env(ENV_ID, 0)
    return PPO(
        "MlpPolicy",
        env,
        seed=0,
        n_steps=N_STEPS,
        batch_size=32,
        n_epochs=1,
        policy_kwargs=get_policy_kwargs("main_text"),
        device="cpu",
    )


def test_the_name_selects_the_main_text_network_and_the_default_stays_table2() -> None:
    assert POLICY_KWARGS["main_text"] is MAIN_TEXT_POLICY_KWARGS
    fresh = get_policy_kwargs("main_text")
    assert fresh == MAIN_TEXT_POLICY_KWARGS and fresh is not MAIN_TEXT_POLICY_KWARGS
    assert fresh["net_arch"] is not MAIN_TEXT_POLICY_KWARGS["net_arch"]  # a deep copy: edits do not leak
    assert get_policy_kwargs() == TABLE2_POLICY_KWARGS  # the default is Tables 1-2's [32, 32, 32] nets
    assert TABLE2_POLICY_KWARGS["net_arch"] == dict(pi=[32, 32, 32], vf=[32, 32, 32])
    with pytest.raises(ValueError, match="unknown policy architecture 'main-text'"):
        get_policy_kwargs("main-text")


def test_it_has_the_shape_the_paper_describes(model: PPO) -> None:
    policy = model.policy
    obs_dim = gym.spaces.utils.flatdim(model.observation_space)
    n_actions = gym.spaces.utils.flatdim(model.action_space)
    # one shared trunk: the same module feeds the actor and the critic
    assert policy.share_features_extractor
    assert policy.pi_features_extractor is policy.vf_features_extractor is policy.features_extractor
    assert isinstance(policy.features_extractor, SharedMlpExtractor)
    assert linear_layers(policy.features_extractor) == [(64, obs_dim)]
    assert isinstance(policy.features_extractor.net[-1], th.nn.Tanh)
    # one 64-unit hidden layer per head, then the action logits and the value
    assert linear_layers(policy.mlp_extractor.policy_net) == [(64, 64)]
    assert linear_layers(policy.mlp_extractor.value_net) == [(64, 64)]
    assert linear_layers(policy.action_net) == [(n_actions, 64)]
    assert linear_layers(policy.value_net) == [(1, 64)]
    n_params = sum(p.numel() for p in policy.parameters())
    assert n_params == (obs_dim + 1) * 64 + 2 * 65 * 64 + 65 * n_actions + 65
    # both heads' losses reach the shared layer (a shared trunk, not two nets)
    obs = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(8)]), dtype=th.float32)
    shared = dict(policy.named_parameters())["features_extractor.net.1.weight"]
    for head in ("policy", "value"):
        policy.zero_grad()
        _, values, log_prob = policy(obs)
        (values.sum() if head == "value" else log_prob.sum()).backward()
        assert shared.grad is not None and shared.grad.abs().sum() > 0, head
    policy.zero_grad()


def test_one_ppo_iteration_trains_it_and_it_saves_and_loads(model: PPO, tmp_path: Path) -> None:
    before = {k: v.detach().clone() for k, v in model.policy.state_dict().items()}
    model.learn(total_timesteps=N_STEPS)
    assert model.num_timesteps == N_STEPS and model._n_updates == 1
    after = model.policy.state_dict()
    for key in ("features_extractor.net.1.weight", "mlp_extractor.policy_net.0.weight", "mlp_extractor.value_net.0.weight"):
        assert not th.equal(before[key], after[key]), key  # the update moved the shared layer and both heads
    model.save(tmp_path / "main_text")
    loaded = PPO.load(tmp_path / "main_text.zip", device="cpu")
    assert isinstance(loaded.policy.features_extractor, SharedMlpExtractor)
    assert loaded.policy.share_features_extractor
    state = loaded.policy.state_dict()
    assert state.keys() == after.keys() and all(th.equal(state[k], after[k]) for k in state)
    obs = np.stack([model.observation_space.sample() for _ in range(16)])
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    with th.no_grad():
        x = th.as_tensor(obs, dtype=th.float32)
        np.testing.assert_allclose(loaded.policy.predict_values(x).numpy(), model.policy.predict_values(x).numpy())
