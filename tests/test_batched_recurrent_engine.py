"""The batched RL² engine's trial world, export and adaptation: against ``RL2TrialEnv`` and sb3-contrib."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch as th
from sb3_contrib import RecurrentPPO

from cfb_sb3 import compile_task
from cfb_sb3.batched import (
    BatchedTrialWorld,
    StackedAdam,
    StackedRecurrentActorCritic,
    adapt_rl2_batch,
    export_recurrent_ppo,
    recurrent_initial_state,
)
from cfb_sb3.batched._compat import CURVE_COLUMNS
from cfb_sb3.batched._compat_rl2 import TABLE3_POLICY_KWARGS, make_rl2_adaptation_env

ENV_ID = "WindyPickUpKey-v0"


@pytest.fixture(scope="module")
def cmdps():
    return [compile_task(ENV_ID, t, domain="target", max_steps=128) for t in range(3)]


class _Feed:
    """A stand-in for ``RL2TrialEnv.np_random`` that hands out given uniforms (one task: ``choice`` is 0)."""

    def __init__(self) -> None:
        self.queue: list[float] = []

    def random(self) -> float:
        return self.queue.pop(0)

    def choice(self, n: int, p=None) -> int:
        return 0


def test_trial_world_equals_rl2_trial_env(cmdps) -> None:
    """Observations, rewards, trial ends and inner-episode records equal ``RL2TrialEnv``'s for the same actions and
    uniforms, across inner-episode restarts and auto-reset trials, for three tasks at once."""
    n_envs, steps, max_steps, episodes = 2, 400, 9, 3
    tasks = [cmdps[0], cmdps[1], cmdps[2]]
    world = BatchedTrialWorld(tasks, n_envs, episodes_per_trial=episodes, max_steps=max_steps)
    envs, feeds = [], []
    for k in range(3):
        for _ in range(n_envs):
            env = make_rl2_adaptation_env(tasks[k], episodes_per_trial=episodes, max_steps=max_steps)
            feed = _Feed()
            env._np_random = feed  # type: ignore[assignment]
            envs.append(env)
            feeds.append(feed)
    rng = np.random.default_rng(5)
    u0 = rng.random(world.n_copies)
    obs = world.reset(u0)
    for i, (env, feed) in enumerate(zip(envs, feeds, strict=True)):
        feed.queue = [float(u0[i])]
        ref, _ = env.reset()
        assert np.array_equal(obs[i], ref)
    counts = dict(inner=0, restarts=0, terminated=0, truncated=0)
    for _ in range(steps):
        actions = rng.integers(0, world.n_actions, world.n_copies)
        u_step, u_reset = rng.random(world.n_copies), rng.random(world.n_copies)
        res = world.step(actions, u_step, u_reset)
        records = {}
        for i, (env, feed) in enumerate(zip(envs, feeds, strict=True)):
            feed.queue = [float(u_step[i]), float(u_reset[i])]
            ref, reward, terminated, truncated, info = env.step(int(actions[i]))
            assert np.array_equal(res.terminal_obs[i], ref)
            assert res.reward[i] == reward and res.terminated[i] == terminated and res.truncated[i] == truncated
            if terminated or truncated:
                ref, _ = env.reset()  # DummyVecEnv's auto-reset
            assert np.array_equal(res.obs[i], ref)
            if "inner_episode" in info:
                records[i] = info["inner_episode"]
            counts["terminated"] += terminated
            counts["truncated"] += truncated
        assert sorted(records) == res.inner_ended.tolist()
        for j, i in enumerate(res.inner_ended.tolist()):
            r = records[i]
            assert (r["r"], r["l"], r["index"], r["success"]) == (
                res.inner_return[j],
                res.inner_length[j],
                res.inner_index[j],
                res.inner_success[j],
            )
            counts["restarts"] += int(r["index"] < episodes - 1)
        counts["inner"] += len(records)
    # every branch was exercised: inner restarts, trials ending both ways
    assert min(counts.values()) > 0, counts


def test_export_loads_in_sb3_contrib_with_the_same_probabilities(cmdps, tmp_path) -> None:
    """The exported zip loads with ``RecurrentPPO.load`` and gives the stack's action probabilities and values over
    a sequence with episode starts; Adam's moments and step count travel with it."""
    env = make_rl2_adaptation_env(cmdps[1])
    space = env.observation_space
    net = StackedRecurrentActorCritic(2, space.shape[0], cmdps[1].n_actions)
    for k in range(2):
        net.load_state_dict(k, recurrent_initial_state(space, cmdps[1].n_actions, TABLE3_POLICY_KWARGS, 10 + k))
    optimizer = StackedAdam(net.params)
    gen = th.Generator().manual_seed(0)
    for _ in range(3):  # move the weights away from the initialisation
        optimizer.step(th.randn(net.params.shape, generator=gen), 1e-2)
    path = export_recurrent_ppo(net, 1, tmp_path / "rl2_run", cmdps[1], optimizer=optimizer)
    model = RecurrentPPO.load(path, device="cpu")
    rng = np.random.default_rng(1)
    obs = rng.random((30, space.shape[0])).astype(np.float32)
    starts = (rng.random(30) < 0.2).astype(np.float32)
    states = net.zero_states(1)
    pi = (th.zeros(1, 1, 64), th.zeros(1, 1, 64))
    vf = (th.zeros(1, 1, 64), th.zeros(1, 1, 64))
    worst = 0.0
    for t in range(30):
        both = np.stack([obs[t], obs[t]])[:, None]
        logp, values, states = net.step(both, states, np.full((2, 1), starts[t], dtype=np.float32))
        o, es = th.as_tensor(obs[t][None]), th.as_tensor(starts[t : t + 1])
        with th.no_grad():
            dist, pi = model.policy.get_distribution(o, pi, es)
            v = model.policy.predict_values(o, vf, es)
            _, vf = model.policy._process_sequence(o, vf, es, model.policy.lstm_critic)
        worst = max(worst, float(np.abs(np.exp(logp[1, 0]) - dist.distribution.probs[0].numpy()).max()))
        worst = max(worst, float(abs(values[1, 0] - v[0, 0].item())))
    assert worst < 1e-6, worst
    assert float(np.abs(np.exp(logp[0, 0]) - np.exp(logp[1, 0])).max()) > 1e-3  # learner 1, not learner 0
    adam = model.policy.optimizer.state_dict()["state"]
    assert float(adam[0]["step"]) == 3.0
    names = [n for n, _ in model.policy.named_parameters()]
    first = net.state_dict(1, optimizer.exp_avg)[names[0]]
    assert th.equal(adam[0]["exp_avg"], first)


def _curves(seeds: list[int], tasks: list[int], **kwargs) -> list[pd.DataFrame]:
    return adapt_rl2_batch([None] * len(seeds), ENV_ID, tasks, seeds, 2, n_steps=96, ppo_kwargs=dict(n_epochs=2), **kwargs)


def test_same_seed_same_curves_and_batch_independence() -> None:
    """The same runs give the same curves (but ``wall_time``), a run's curve does not depend on its batch, and
    the curves have ``adapt()``'s columns and dtypes."""
    drop = ["wall_time"]
    first = _curves([3, 4], [0, 1])
    again = _curves([3, 4], [0, 1])
    alone = _curves([4], [1])
    for a, b in zip(first, again, strict=True):
        pd.testing.assert_frame_equal(a.drop(columns=drop), b.drop(columns=drop))
    pd.testing.assert_frame_equal(first[1].drop(columns=drop), alone[0].drop(columns=drop))
    assert not first[0]["ep_rew_mean"].equals(first[1]["ep_rew_mean"])
    curve = first[0]
    assert tuple(curve.columns) == CURVE_COLUMNS
    assert curve["iteration"].tolist() == [1, 2] and curve["timesteps"].tolist() == [96, 192]
    assert str(curve["n_episodes"].dtype) == "int64" and str(curve["ep_rew_mean"].dtype) == "float64"
    assert (curve["method"] == "ppo").all() and (curve["task"] == 0).all() and (curve["seed"] == 3).all()
    assert curve["ep_len_mean"].between(1, 128).all()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(n_iterations=0), "n_iterations must be a positive integer, got 0"),
        (dict(episodes_per_trial=0), "episodes_per_trial must be a positive integer, got 0"),
        (dict(domain="test"), "unknown domain 'test'"),
        (dict(ppo_kwargs=dict(n_steps=64)), "set n_steps through adapt_rl2_batch"),
        (dict(ppo_kwargs=dict(use_sde=True)), r"does not implement the PPO arguments \['use_sde'\]"),
        (dict(policy_kwargs={**TABLE3_POLICY_KWARGS, "shared_lstm": True, "enable_critic_lstm": False}), "shared_lstm=False"),
        (dict(policy_kwargs={**TABLE3_POLICY_KWARGS, "n_lstm_layers": 2}), "n_lstm_layers=1, got 2"),
        (dict(env_kwargs=dict(max_steps=64)), "pass 'max_steps' as adapt_rl2_batch"),
        (dict(seeds=[0, -1]), "every seed must be a non-negative int, got -1"),
        (dict(methods=["a"]), r"methods must hold one label per run \(2\), got 1"),
    ],
)
def test_adapt_rl2_batch_rejects_bad_arguments(kwargs, match: str) -> None:
    args = dict(inits=[None, None], env_id=ENV_ID, tasks=[0, 1], seeds=[0, 1], n_iterations=1)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        adapt_rl2_batch(**args)


def test_trial_world_rejects_bad_arguments(cmdps) -> None:
    with pytest.raises(ValueError, match="n_envs must be a positive integer, got 0"):
        BatchedTrialWorld(cmdps, 0)
    with pytest.raises(ValueError, match="max_steps must be a positive integer, got -3"):
        BatchedTrialWorld(cmdps, 1, max_steps=-3)
    with pytest.raises(ValueError, match=r"obs_tables must hold one entry per learner \(3\), got 1"):
        BatchedTrialWorld(cmdps, 1, obs_tables=[cmdps[0].obs_table])
    with pytest.raises(ValueError, match="needs at least one task"):
        BatchedTrialWorld([], 1)


def test_adapts_from_a_saved_rl2_zip_and_saves_zips(cmdps, tmp_path) -> None:
    """A RecurrentPPO zip is a meta-initialisation: its weights are the run's start (one tiny update away from
    them after one iteration), the saved result loads in sb3-contrib; a feed-forward PPO init is refused."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from cfb_sb3 import TabularVecEnv

    venv = DummyVecEnv([lambda: make_rl2_adaptation_env(cmdps[0])])
    meta = RecurrentPPO("MlpLstmPolicy", venv, n_steps=32, seed=7, policy_kwargs=TABLE3_POLICY_KWARGS, device="cpu")
    with th.no_grad():
        for p in meta.policy.parameters():
            p.add_(0.05)  # not sb3-contrib's initialisation for any seed
    meta.save(tmp_path / "meta_rl2.zip")
    out = tmp_path / "adapted.zip"
    curves = adapt_rl2_batch(
        [str(tmp_path / "meta_rl2.zip")], ENV_ID, [0], [1], 1, n_steps=32, ppo_kwargs=dict(n_epochs=1), save_paths=[out]
    )
    assert curves[0]["method"].tolist() == ["meta_rl2"]
    adapted = RecurrentPPO.load(out, device="cpu").policy.state_dict()
    start = meta.policy.state_dict()
    gaps = [float((adapted[n] - v).abs().max()) for n, v in start.items()]
    assert 0 < max(gaps) < 5e-3  # one update of lr 3e-4 from the meta-initialisation
    ppo = PPO("MlpPolicy", TabularVecEnv(cmdps[0], 1, obs_table=cmdps[0].obs_table), n_steps=32, device="cpu")
    with pytest.raises(ValueError, match="RL² adaptation needs a recurrent policy"):
        adapt_rl2_batch([ppo], ENV_ID, [0], [0], 1)
