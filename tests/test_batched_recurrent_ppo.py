"""The batched RecurrentPPO update against sb3-contrib's own ``RecurrentPPO.train()``: same weights, data and order."""

from __future__ import annotations

import itertools
from unittest import mock

import numpy as np
import pytest
import torch as th
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

from cfb_sb3 import compile_task
from cfb_sb3.batched import PPOConfig, RecurrentRollout, StackedAdam, StackedRecurrentActorCritic, recurrent_ppo_train
from cfb_sb3.batched.fused_optim import FusedStackedAdam
from cfb_sb3.batched._compat_rl2 import TABLE3_POLICY_KWARGS, TABLE3_PPO_KWARGS, make_rl2_adaptation_env
from cfb_sb3.batched.recurrent_policy import recurrent_initial_state

ENV_ID = "WindyPickUpKey-v0"
K, H = 3, 64


@pytest.fixture(scope="module")
def cmdp():
    return compile_task(ENV_ID, 0, domain="target", max_steps=128)


def _random_rollout(rng: np.random.Generator, cmdp, n_envs: int, n_steps: int) -> RecurrentRollout:
    n = K * n_envs
    shape = (n_steps, n)
    table = np.asarray(cmdp.obs_table, dtype=np.float32)
    n_x = cmdp.n_actions
    states = rng.integers(0, cmdp.n_states, shape)
    prev = rng.integers(0, n_x, shape)
    obs = np.zeros((*shape, table.shape[1] + n_x + 2), dtype=np.float32)
    obs[..., : table.shape[1]] = table[states]
    obs[..., table.shape[1] :][..., :n_x] = np.eye(n_x, dtype=np.float32)[prev]
    obs[..., -2] = rng.normal(size=shape) * (rng.random(shape) < 0.2)
    obs[..., -1] = rng.random(shape) < 0.05
    lstm = [(rng.uniform(-0.6, 0.6, (*shape, H)) * (1.5 if i % 2 else 1.0)).astype(np.float32) for i in range(4)]
    return RecurrentRollout(
        obs=obs,
        actions=rng.integers(0, n_x, shape),
        rewards=rng.normal(size=shape).astype(np.float32),
        episode_starts=(rng.random(shape) < 0.06).astype(np.float32),
        values=rng.normal(size=shape).astype(np.float32),
        log_probs=(np.log(0.2) + 0.3 * rng.normal(size=shape)).astype(np.float32),
        hidden_pi=lstm[0],
        cell_pi=lstm[1],
        hidden_vf=lstm[2],
        cell_vf=lstm[3],
        last_values=rng.normal(size=n).astype(np.float32),
        last_dones=rng.random(n) < 0.3,
        n_learners=K,
    )


def _models(cmdp, n_envs: int, kwargs) -> list[RecurrentPPO]:
    return [
        RecurrentPPO(
            "MlpLstmPolicy",
            DummyVecEnv([lambda: make_rl2_adaptation_env(cmdp)] * n_envs),
            seed=seed,
            policy_kwargs=TABLE3_POLICY_KWARGS,
            device="cpu",
            **kwargs,
        )
        for seed in range(K)
    ]


def _fill_buffer(model: RecurrentPPO, rollout: RecurrentRollout, k: int) -> None:
    n_envs, n_steps = rollout.n_envs, rollout.actions.shape[0]
    cols = slice(k * n_envs, (k + 1) * n_envs)
    buf = model.rollout_buffer
    buf.reset()
    buf.observations[:] = rollout.obs[:, cols]
    buf.actions[:] = rollout.actions[:, cols, None]
    buf.rewards[:] = rollout.rewards[:, cols]
    buf.episode_starts[:] = rollout.episode_starts[:, cols]
    buf.values[:] = rollout.values[:, cols]
    buf.log_probs[:] = rollout.log_probs[:, cols]
    buf.hidden_states_pi[:] = rollout.hidden_pi[:, None, cols]
    buf.cell_states_pi[:] = rollout.cell_pi[:, None, cols]
    buf.hidden_states_vf[:] = rollout.hidden_vf[:, None, cols]
    buf.cell_states_vf[:] = rollout.cell_vf[:, None, cols]
    buf.pos, buf.full = n_steps, True
    buf.compute_returns_and_advantage(th.as_tensor(rollout.last_values[cols]), rollout.last_dones[cols])


CASES = {
    "1-epoch": dict(n_envs=1, n_steps=128, n_epochs=1, batch_size=32, max_grad_norm=4.0),
    # the device-agnostic torch recurrence (the numpy one is the CPU default)
    "1-epoch-torch-recurrence": dict(n_envs=1, n_steps=128, n_epochs=3, batch_size=32, max_grad_norm=4.0, torch=True),
    # Table 3's 30 epochs x batch 32, with the fused Adam that adapt_rl2_batch uses
    "table3-30-epochs": dict(n_envs=1, n_steps=128, n_epochs=30, batch_size=32, max_grad_norm=4.0, fused=True),
    "2-envs-ragged-vf-clip-schedule": dict(
        n_envs=2, n_steps=48, n_epochs=4, batch_size=40, max_grad_norm=4.0, clip_range_vf=0.1, learning_rate=lambda p: 1e-3 * p
    ),
    "target-kl": dict(n_envs=1, n_steps=128, n_epochs=10, batch_size=32, max_grad_norm=4.0, target_kl=0.035),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_train_matches_sb3_contrib(cmdp, case: str) -> None:
    """Every parameter of every learner within 1e-6 of sb3-contrib's after one ``train()``; clipping binds."""
    settings = dict(CASES[case])
    n_envs = settings.pop("n_envs")
    torch_recurrence = settings.pop("torch", False)
    adam = FusedStackedAdam if settings.pop("fused", False) else StackedAdam
    kwargs = {**TABLE3_PPO_KWARGS, **settings}
    rng = np.random.default_rng(11)
    rollout = _random_rollout(rng, cmdp, n_envs, kwargs["n_steps"])
    n_samples = n_envs * kwargs["n_steps"]
    splits = rng.integers(0, n_samples, (K, kwargs["n_epochs"]))
    splits[:, 0] = [0, n_samples - 5, 17][:K]  # a minibatch across the wrap-around and an env change

    models = _models(cmdp, n_envs, kwargs)
    net = StackedRecurrentActorCritic(K, rollout.obs.shape[2], cmdp.n_actions)
    for k, model in enumerate(models):
        net.load_state_dict(k, model.policy.state_dict())
    net.torch_recurrence = torch_recurrence
    initial = net.state_dict(0)
    progress = 0.75
    for k, model in enumerate(models):
        _fill_buffer(model, rollout, k)
        model.set_logger(configure(None, []))
        model._current_progress_remaining = progress
        order = iter(splits[k].tolist())
        with mock.patch("numpy.random.randint", lambda n, order=order: next(order)):
            model.train()

    optimizer = adam(net.params)
    stats = recurrent_ppo_train(net, optimizer, rollout, PPOConfig.from_kwargs(kwargs), progress, split_indices=splits)

    worst, worst_name = 0.0, ""
    for k, model in enumerate(models):
        ours = net.state_dict(k)
        for name, value in model.policy.state_dict().items():
            diff = float((ours[name] - value).abs().max())
            if diff > worst:
                worst, worst_name = diff, f"learner {k} {name}"
    print(f"{case}: largest parameter difference to sb3-contrib {worst:.3g} ({worst_name})")
    assert worst <= 1e-6, f"largest parameter difference to sb3-contrib: {worst:.3g} ({worst_name})"
    moved = max(float((net.state_dict(0)[n] - v).abs().max()) for n, v in initial.items() if n.startswith("lstm_"))
    assert moved > 1e-4
    assert (stats.clip_fraction[stats.n_steps > 0] > 0.05).all()
    max_norm = kwargs["max_grad_norm"]
    mixed = [np.nanmax(row) > max_norm > np.nanmin(row) for row in stats.grad_norms if np.isfinite(row).sum() > 1]
    assert any(mixed), f"no step clips one learner and not another: {stats.grad_norms}"
    per_epoch = -(-n_samples // kwargs["batch_size"])
    if case == "target-kl":
        assert stats.stopped.any() and len(set(stats.n_steps.tolist())) > 1, stats.n_steps
    else:
        assert (stats.n_steps == kwargs["n_epochs"] * per_epoch).all()


def test_sequence_forward_matches_sb3_contrib(cmdp) -> None:
    """Logits, values and LSTM states over sequences (with episode starts) equal sb3-contrib's policy's."""
    rng = np.random.default_rng(2)
    rollout = _random_rollout(rng, cmdp, 1, 40)
    models = _models(cmdp, 1, {**TABLE3_PPO_KWARGS, "n_steps": 40})
    net = StackedRecurrentActorCritic(K, rollout.obs.shape[2], cmdp.n_actions)
    for k, m in enumerate(models):
        net.load_state_dict(k, m.policy.state_dict())
    starts = rollout.episode_starts.copy()
    starts[0] = 1.0
    # step by step (rollout collection) against sb3-contrib's forward
    states = net.zero_states(1)
    zero = th.zeros(1, 1, H)
    ref = [RNNStates((zero, zero), (zero, zero)) for _ in range(K)]
    worst = 0.0
    for t in range(40):
        obs_np, es_np = rollout.obs[t].reshape(K, 1, -1), starts[t].reshape(K, 1)
        logp, values, states = net.step(obs_np, states, es_np)
        obs, es = th.as_tensor(obs_np), th.as_tensor(es_np)
        for k, m in enumerate(models):
            with th.no_grad():
                dist, _ = m.policy.get_distribution(obs[k], ref[k].pi, es[k])
                v = m.policy.predict_values(obs[k], ref[k].vf, es[k])
                _, _, _, ref[k] = m.policy.forward(obs[k], ref[k], es[k])
            worst = max(
                worst,
                float(np.abs(logp[k, 0] - dist.distribution.logits[0].numpy()).max()),
                float(np.abs(values[k, 0] - v[0, 0].numpy())),
                float(np.abs(states[0][k, 0] - ref[k].pi[0][0, 0].numpy()).max()),
                float(np.abs(states[1][K + k, 0] - ref[k].vf[1][0, 0].numpy()).max()),
            )
    assert worst < 1e-6, worst
    # whole sequences from stored states (training) against evaluate_actions on the same padded sequences
    rollout.episode_starts[:] = starts
    init = [th.as_tensor(a) for a in (rollout.hidden_pi, rollout.cell_pi, rollout.hidden_vf, rollout.cell_vf)]
    t_len = 40
    seq_start = (starts.T != 0).copy()  # (K, T)
    seq_start[:, 0] = True
    keep = th.as_tensor(1.0 - starts.T)[..., None]
    init_h = th.cat([init[0].transpose(0, 1), init[2].transpose(0, 1)]) * th.cat([keep, keep])
    init_c = th.cat([init[1].transpose(0, 1), init[3].transpose(0, 1)]) * th.cat([keep, keep])
    obs_seq = th.as_tensor(rollout.obs).transpose(0, 1)
    start_t = th.as_tensor(np.concatenate([seq_start, seq_start]))
    logits, values = net.sequence(obs_seq, init_h, init_c, start_t, start_t.any(0).tolist())
    for k, m in enumerate(models):
        bounds = [*np.flatnonzero(seq_start[k]).tolist(), t_len]
        for a, b in itertools.pairwise(bounds):
            lstm = RNNStates(
                (init[0][a : a + 1, k : k + 1].contiguous(), init[1][a : a + 1, k : k + 1].contiguous()),
                (init[2][a : a + 1, k : k + 1].contiguous(), init[3][a : a + 1, k : k + 1].contiguous()),
            )
            acts = th.as_tensor(rollout.actions[a:b, k])
            with th.no_grad():
                v, lp, _ = m.policy.evaluate_actions(obs_seq[k, a:b], acts, lstm, th.as_tensor(starts[a:b, k]))
            ours = th.log_softmax(logits[k, a:b], -1).gather(1, acts[:, None])[:, 0]
            assert float((ours - lp).abs().max()) < 1e-6
            assert float((values[k, a:b] - v[:, 0]).abs().max()) < 1e-6
    assert len(bounds) > 2  # some sequence starts inside the window


def test_initial_weights_are_sb3_contribs(cmdp) -> None:
    """``init=None`` starts from exactly the weights ``RecurrentPPO(..., seed=seed)`` draws; the stack round-trips."""
    models = _models(cmdp, 1, {**TABLE3_PPO_KWARGS, "n_steps": 32})
    space = models[0].observation_space
    for seed, model in enumerate(models):
        ours = recurrent_initial_state(space, cmdp.n_actions, TABLE3_POLICY_KWARGS, seed)
        assert all(th.equal(ours[n], v) for n, v in model.policy.state_dict().items())
        net = StackedRecurrentActorCritic(2, space.shape[0], cmdp.n_actions)
        net.load_state_dict(1, ours)
        assert all(th.equal(net.state_dict(1)[n], v) for n, v in ours.items())
    assert not th.equal(
        models[0].policy.state_dict()["lstm_actor.weight_hh_l0"], models[1].policy.state_dict()["lstm_actor.weight_hh_l0"]
    )


def test_rejects_bad_arguments(cmdp) -> None:
    net = StackedRecurrentActorCritic(2, 10, 5)
    with pytest.raises(ValueError, match="lstm_hidden_size must be a positive integer, got 0"):
        StackedRecurrentActorCritic(2, 10, 5, lstm_hidden_size=0)
    with pytest.raises(ValueError, match=r"learner index must be an int in \[0, 2\), got 2"):
        net.state_dict(2)
    with pytest.raises(ValueError, match="missing"):
        net.load_state_dict(0, {"action_net.weight": th.zeros(5, 32)})
    rng = np.random.default_rng(0)
    rollout = _random_rollout(rng, cmdp, 1, 32)
    rollout.n_learners = K
    big = StackedRecurrentActorCritic(K, rollout.obs.shape[2], 5)
    config = PPOConfig.from_kwargs({**TABLE3_PPO_KWARGS, "n_steps": 32, "n_epochs": 2})
    with pytest.raises(ValueError, match=r"split_indices must have shape \(3, 2\)"):
        recurrent_ppo_train(big, StackedAdam(big.params), rollout, config, 1.0, split_indices=np.zeros((3, 3), int))
    with pytest.raises(ValueError, match="needs generators"):
        recurrent_ppo_train(big, StackedAdam(big.params), rollout, config, 1.0)
