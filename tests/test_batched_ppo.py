"""The batched PPO update against SB3's own ``PPO.train()``: same weights, rollout data and minibatch order."""

from __future__ import annotations

from unittest import mock

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.logger import configure

from cfb_sb3 import TabularVecEnv, compile_task
from cfb_sb3.batched import PPOConfig, Rollout, StackedActorCritic, StackedAdam, gae, ppo_train
from cfb_sb3.batched._compat import TABLE2_POLICY_KWARGS, TABLE2_PPO_KWARGS
from cfb_sb3.batched.policy import sb3_initial_state

ENV_ID = "WindyPickUpKey-v0"
K, N_ENVS, N_STEPS = 3, 2, 64


@pytest.fixture(scope="module")
def cmdp():
    return compile_task(ENV_ID, 0, domain="target")


def _random_rollout(rng: np.random.Generator, n_states: int, n_actions: int) -> Rollout:
    shape = (N_STEPS, K * N_ENVS)
    return Rollout(
        states=rng.integers(0, n_states, shape),
        actions=rng.integers(0, n_actions, shape),
        rewards=rng.normal(size=shape).astype(np.float32),
        episode_starts=(rng.random(shape) < 0.1).astype(np.float32),
        values=rng.normal(size=shape).astype(np.float32),
        # old log-probabilities away from the current ones, so that the ratio clip binds at once
        log_probs=(np.log(0.2) + 0.3 * rng.normal(size=shape)).astype(np.float32),
        last_values=rng.normal(size=K * N_ENVS).astype(np.float32),
        last_dones=rng.random(K * N_ENVS) < 0.3,
        n_learners=K,
    )


def _sb3_models(cmdp, kwargs):
    return [
        PPO(
            "MlpPolicy",
            TabularVecEnv(cmdp, N_ENVS, obs_table=cmdp.obs_table),
            seed=seed,
            policy_kwargs=TABLE2_POLICY_KWARGS,
            device="cpu",
            **kwargs,
        )
        for seed in range(K)
    ]


def _fill_buffer(model: PPO, rollout: Rollout, k: int, obs_table: np.ndarray) -> None:
    cols = slice(k * N_ENVS, (k + 1) * N_ENVS)
    buf = model.rollout_buffer
    buf.reset()
    buf.observations[:] = obs_table[rollout.states[:, cols]]
    buf.actions[:] = rollout.actions[:, cols, None]
    buf.rewards[:] = rollout.rewards[:, cols]
    buf.episode_starts[:] = rollout.episode_starts[:, cols]
    buf.values[:] = rollout.values[:, cols]
    buf.log_probs[:] = rollout.log_probs[:, cols]
    buf.pos, buf.full = N_STEPS, True
    buf.compute_returns_and_advantage(th.as_tensor(rollout.last_values[cols]), rollout.last_dones[cols])


CASES = {
    "1-epoch": dict(n_epochs=1, batch_size=32, max_grad_norm=3.0),
    "10-epochs": dict(n_epochs=10, batch_size=32, max_grad_norm=3.0),
    "ragged-minibatch-vf-clip-schedule": dict(
        n_epochs=4, batch_size=48, max_grad_norm=3.0, clip_range_vf=0.1, learning_rate=lambda p: 1e-3 * p
    ),
    "target-kl": dict(n_epochs=10, batch_size=32, max_grad_norm=3.0, target_kl=0.04),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_train_matches_sb3(cmdp, case: str) -> None:
    """Every parameter of every learner within 1e-6 of SB3's after one ``train()`` call; clipping binds."""
    kwargs = {**TABLE2_PPO_KWARGS, "n_steps": N_STEPS, **CASES[case]}
    obs_table = np.asarray(cmdp.obs_table, dtype=np.float32)
    rng = np.random.default_rng(7)
    rollout = _random_rollout(rng, cmdp.n_states, cmdp.n_actions)
    n_samples = N_ENVS * N_STEPS
    perms = np.stack([np.stack([rng.permutation(n_samples) for _ in range(kwargs["n_epochs"])]) for _ in range(K)])

    models = _sb3_models(cmdp, kwargs)
    net = StackedActorCritic(K, obs_table.shape[1], cmdp.n_actions)
    for k, model in enumerate(models):
        net.load_state_dict(k, model.policy.state_dict())
    progress = 0.75
    for k, model in enumerate(models):
        _fill_buffer(model, rollout, k, obs_table)
        model.set_logger(configure(None, []))
        model._current_progress_remaining = progress
        order = iter(perms[k])
        with mock.patch("numpy.random.permutation", lambda n, order=order: next(order)):
            model.train()

    optimizer = StackedAdam(net.params)
    obs_tables = th.as_tensor(np.stack([obs_table] * K))
    stats = ppo_train(net, optimizer, obs_tables, rollout, PPOConfig.from_kwargs(kwargs), progress, permutations=perms)

    worst = 0.0
    for k, model in enumerate(models):
        ours = net.state_dict(k)
        for name, value in model.policy.state_dict().items():
            worst = max(worst, float((ours[name] - value).abs().max()))
    assert worst <= 1e-6, f"largest parameter difference to SB3: {worst:.3g}"
    # the update moved the weights (so equality is not that of two untouched copies)
    moved = max(
        float((net.state_dict(0)[n] - v).abs().max()) for n, v in sb3_initial_state(obs_table.shape[1], 5, [32] * 3, 0).items()
    )
    assert moved > 1e-4
    # the ratio clip binds, and per-learner gradient clipping matters: at some step one learner is clipped, another not
    assert (stats.clip_fraction > 0.05).all()
    norms = stats.grad_norms
    max_norm = kwargs["max_grad_norm"]
    mixed = [np.nanmax(row) > max_norm > np.nanmin(row) for row in norms if np.isfinite(row).sum() > 1]
    assert any(mixed), f"no step clips one learner and not another: {norms}"
    if case == "target-kl":  # learners stop at different steps, as each SB3 model does
        assert stats.stopped.any() and len(set(stats.n_steps.tolist())) > 1, stats.n_steps
        assert stats.n_steps.max() < kwargs["n_epochs"] * (n_samples // kwargs["batch_size"])
    else:
        assert (stats.n_steps == kwargs["n_epochs"] * -(-n_samples // kwargs["batch_size"])).all()


def test_gae_is_sb3s_bit_for_bit(cmdp) -> None:
    """GAE(λ) advantages and returns equal SB3's ``compute_returns_and_advantage`` exactly."""
    rng = np.random.default_rng(3)
    rollout = _random_rollout(rng, cmdp.n_states, cmdp.n_actions)
    adv, ret = gae(
        rollout.rewards, rollout.values, rollout.episode_starts, rollout.last_values, rollout.last_dones, 0.99, 0.95
    )
    obs_table = np.asarray(cmdp.obs_table, dtype=np.float32)
    model = _sb3_models(cmdp, {**TABLE2_PPO_KWARGS, "n_steps": N_STEPS})[0]
    for k in range(K):
        _fill_buffer(model, rollout, k, obs_table)
        cols = slice(k * N_ENVS, (k + 1) * N_ENVS)
        assert np.array_equal(adv[:, cols], model.rollout_buffer.advantages)
        assert np.array_equal(ret[:, cols], model.rollout_buffer.returns)
    assert adv.dtype == np.float32 and np.abs(adv).max() > 0.1


def test_initial_weights_are_sb3s(cmdp) -> None:
    """``init=None`` starts from exactly the weights ``PPO(..., seed=seed)`` draws; the stack round-trips them."""
    obs_dim = cmdp.obs_table.shape[1]
    for seed in (0, 5):
        model = _sb3_models(cmdp, {**TABLE2_PPO_KWARGS, "n_steps": N_STEPS})[0] if seed == 0 else None
        ours = sb3_initial_state(obs_dim, cmdp.n_actions, [32, 32, 32], seed)
        if model is not None:
            for name, value in model.policy.state_dict().items():
                assert th.equal(ours[name], value), name
        net = StackedActorCritic(2, obs_dim, cmdp.n_actions)
        net.load_state_dict(1, ours)
        back = net.state_dict(1)
        assert all(th.equal(back[n], v) for n, v in ours.items())
        # SB3's orthogonal initialisation: gains sqrt(2) (hidden), 0.01 (action), 1 (value); zero biases
        w = ours["mlp_extractor.policy_net.2.weight"]
        assert th.allclose(w @ w.T, 2 * th.eye(32), atol=1e-5)
        assert th.allclose(ours["action_net.weight"].norm(dim=1), th.full((cmdp.n_actions,), 0.01), atol=1e-6)
        assert abs(float(ours["value_net.weight"].norm()) - 1.0) < 1e-5
        assert all(float(v.abs().max()) == 0.0 for n, v in ours.items() if n.endswith("bias"))


def test_forward_matches_sb3_policy(cmdp) -> None:
    """Logits and values of the stacked nets equal SB3's policy on every observation (float32 rounding)."""
    obs = th.as_tensor(np.asarray(cmdp.obs_table, dtype=np.float32))
    models = _sb3_models(cmdp, {**TABLE2_PPO_KWARGS, "n_steps": N_STEPS})
    net = StackedActorCritic(K, obs.shape[1], cmdp.n_actions)
    for k, m in enumerate(models):
        net.load_state_dict(k, m.policy.state_dict())
    logp, values = net.tables(obs.expand(K, -1, -1))
    for k, m in enumerate(models):
        with th.no_grad():
            dist = m.policy.get_distribution(obs)
            v = m.policy.predict_values(obs).squeeze(-1)
        assert float((logp[k] - dist.distribution.logits).abs().max()) < 1e-6
        assert float((values[k] - v).abs().max()) < 1e-6


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(use_sde=True), "use_sde"),
        (dict(batch_size=0), "batch_size must be a positive integer, got 0"),
        (dict(clip_range=-0.2), r"clip_range must be a positive number or a schedule, got -0.2"),
        (dict(gamma=1.5), "gamma must lie in"),
        (dict(max_grad_norm=0), "max_grad_norm must be a positive number, got 0"),
        (dict(target_kl=-1.0), "target_kl must be a positive number, got -1.0"),
    ],
)
def test_config_rejects_bad_values(kwargs, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        PPOConfig.from_kwargs(kwargs)
