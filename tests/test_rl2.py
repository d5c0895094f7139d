"""RL² (Algorithm 3): the trial env's semantics, the RecurrentPPO wrapper and in-context adaptation."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.monitor import Monitor

import cfb_sb3  # noqa: F401  (registers the envs)
from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.rl2 import (
    RL2,
    RL2TrialEnv,
    evaluate_trials,
    make_rl2_adaptation_env,
)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    old = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(old)


# ----------------------------------------------------------------------------- stand-in sources
def bandit_model(arm: int, n_arms: int = 2) -> TabularModel:
    """One step from state 0 to the terminal state 1; only ``arm`` pays 1."""
    T = np.zeros((2, n_arms, 2))
    T[:, :, 1] = 1.0
    R = np.zeros((2, n_arms))
    R[0, arm] = 1.0
    return TabularModel(T, R, np.array([False, True]), np.array([1.0, 0.0]))


class BanditSource:
    def __init__(self, arm: int) -> None:
        self.arm = arm

    def sample(self, rng: np.random.Generator | None = None) -> TabularModel:
        return bandit_model(self.arm)


BANDIT_OBS = np.array([[1.0], [0.0]])


def chain_model(value: float, p_end: float = 0.3, n_actions: int = 3) -> TabularModel:
    """States 0, 1 alive (stochastic hops), 2 terminal; reward ``value + 0.1 * a + s`` on every step."""
    T = np.zeros((3, n_actions, 3))
    T[0, :, :] = [0.0, 1.0 - p_end, p_end]
    T[1, :, :] = [1.0 - p_end, 0.0, p_end]
    T[2, :, 2] = 1.0
    R = value + 0.1 * np.arange(n_actions)[None, :] + np.arange(3)[:, None]
    return TabularModel(T, R, np.array([False, False, True]), np.array([0.5, 0.5, 0.0]))


CHAIN_OBS = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, -0.5], [0.0, 0.0, 0.0]])


class CountingSource:
    """Each draw is a distinguishable model: its reward offset is the draw number times 10."""

    def __init__(self, p_end: float = 0.3) -> None:
        self.draws: list[TabularModel] = []
        self.p_end = p_end

    def sample(self) -> TabularModel:
        model = chain_model(10.0 * len(self.draws), self.p_end)
        self.draws.append(model)
        return model


class RandomSource:
    """Draws a perturbed chain from the ``rng`` it is given (the env's ``np_random``)."""

    def sample(self, rng: np.random.Generator | None = None) -> TabularModel:
        rng = np.random.default_rng() if rng is None else rng
        return chain_model(float(rng.normal()), float(rng.uniform(0.1, 0.5)))


def windy_cmdp():
    return gym.make("WindyPickUpKey-v0", task=0, domain="source", max_steps=128).unwrapped.to_cmdp()


def run_trial(env: gym.Env, rng: np.random.Generator, seed: int | None = None):
    obs, _ = env.reset(seed=seed)
    steps = []
    done = False
    while not done:
        a = int(rng.integers(env.action_space.n))
        nxt, r, term, trunc, info = env.step(a)
        steps.append((obs, a, r, nxt, term, trunc, info))
        obs, done = nxt, term or trunc
    return steps


# ----------------------------------------------------------------------------- the trial env
@pytest.mark.parametrize("which", ["bandit", "chain", "windy"])
def test_check_env(which):
    if which == "bandit":
        env = RL2TrialEnv([BanditSource(0), BanditSource(1)], BANDIT_OBS, episodes_per_trial=3)
    elif which == "chain":
        env = RL2TrialEnv(RandomSource(), CHAIN_OBS, episodes_per_trial=3, max_steps=5)
    else:
        env = make_rl2_adaptation_env(windy_cmdp(), episodes_per_trial=2)
    check_env(env)
    assert env.observation_space.shape == (env.obs_dim + env.n_actions + 2,)


def test_model_fixed_within_trial_redrawn_across_trials():
    src = CountingSource()
    env = RL2TrialEnv(src, CHAIN_OBS, episodes_per_trial=4, max_steps=6, n_actions=3)
    rng = np.random.default_rng(0)
    offsets = []
    for trial in range(5):
        steps = run_trial(env, rng, seed=trial if trial == 0 else None)
        assert env.model is src.draws[-1] and len(src.draws) == trial + 1
        # reward = offset + 0.1 a + s, with s in {0, 1}: the offset is the model's identity
        offset = {round(r - 0.1 * a - int(o[1] > 0.5), 6) for o, a, r, *_ in steps}
        assert offset == {10.0 * trial}, offset
        offsets.append(offset.pop())
    assert len(set(offsets)) == 5


def test_rng_accepting_sources_make_trials_reproducible():
    def rollout(seed):
        env = RL2TrialEnv(RandomSource(), CHAIN_OBS, episodes_per_trial=3, max_steps=7, n_actions=3)
        rng = np.random.default_rng(1)
        steps = [s for k in range(3) for s in run_trial(env, rng, seed=seed if k == 0 else None)]
        return np.array([np.r_[o, r] for o, _, r, *_ in steps])

    a, b, c = rollout(3), rollout(3), rollout(4)
    assert a.shape == b.shape and np.array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


@pytest.mark.parametrize("episodes_per_trial", [1, 3, 6])
def test_inner_boundaries_are_not_done_and_trial_length_is_their_sum(episodes_per_trial):
    env = Monitor(RL2TrialEnv(CountingSource(p_end=0.2), CHAIN_OBS, episodes_per_trial=episodes_per_trial, max_steps=4))
    rng = np.random.default_rng(episodes_per_trial)
    seen_truncated_end = seen_terminated_end = False
    for trial in range(40):
        steps = run_trial(env, rng, seed=0 if trial == 0 else None)
        records = [info["inner_episode"] for *_, info in steps if "inner_episode" in info]
        assert [rec["index"] for rec in records] == list(range(episodes_per_trial))
        assert all(not (term or trunc) for *_, term, trunc, _ in steps[:-1])
        assert len(steps) == sum(rec["l"] for rec in records)
        assert all(rec["l"] <= 4 for rec in records)
        *_, term, trunc, info = steps[-1]
        assert term == records[-1]["terminated"] and trunc == (not records[-1]["terminated"])
        seen_terminated_end |= term
        seen_truncated_end |= trunc
        # Monitor sees the whole trial
        assert info["episode"]["l"] == len(steps)
        assert info["episode"]["r"] == pytest.approx(sum(rec["r"] for rec in records), abs=1e-5)
    assert seen_terminated_end and seen_truncated_end


def test_observation_carries_previous_action_reward_and_done():
    env = RL2TrialEnv(CountingSource(), CHAIN_OBS, episodes_per_trial=5, max_steps=3)
    d, x = CHAIN_OBS.shape[1], 3
    rng = np.random.default_rng(7)
    for trial in range(10):
        steps = run_trial(env, rng, seed=1 if trial == 0 else None)
        first = steps[0][0]
        assert np.array_equal(first[d:], np.zeros(x + 2, dtype=np.float32))
        assert any(np.array_equal(first[:d], row) for row in CHAIN_OBS[:2].astype(np.float32))
        for _, a, r, nxt, _term, _trunc, info in steps:
            assert nxt.dtype == np.float32
            assert np.array_equal(nxt[d : d + x], np.eye(x, dtype=np.float32)[a])
            assert nxt[-2] == np.float32(r)
            assert nxt[-1] == float("inner_episode" in info)
        # after an inner boundary the state part is a fresh initial state (0 or 1), never the terminal
        for _, _, _, nxt, term, trunc, info in steps:
            if "inner_episode" in info and not (term or trunc):
                assert not np.array_equal(nxt[:d], CHAIN_OBS[2].astype(np.float32))


def test_rewards_are_transition_rewards_of_the_true_model():
    cmdp = windy_cmdp()
    env = make_rl2_adaptation_env(cmdp, episodes_per_trial=2)
    truth = TabularModel.from_cmdp(cmdp)
    rng = np.random.default_rng(0)
    models = set()
    for trial in range(3):
        steps = run_trial(env, rng, seed=0 if trial == 0 else None)
        models.add(id(env.model))
        assert np.array_equal(env.model.transition, truth.transition)
        emitted = {round(step[2], 9) for step in steps}
        assert emitted <= {round(v, 9) for v in np.unique(truth.transition_reward)}
    assert len(models) == 1  # a fixed source: the same model every trial, its rows reused


def test_pickle_roundtrip_continues_identically():
    env = RL2TrialEnv(RandomSource(), CHAIN_OBS, episodes_per_trial=3, max_steps=5, n_actions=3)
    env.reset(seed=5)
    clone = pickle.loads(pickle.dumps(env))
    for a in [0, 1, 2, 1, 0, 2, 2]:
        out_a, out_b = env.step(a), clone.step(a)
        assert np.array_equal(out_a[0], out_b[0]) and out_a[1:4] == out_b[1:4]
        if out_a[2] or out_a[3]:
            break


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"episodes_per_trial": 0}, "episodes_per_trial must be a positive integer, got 0"),
        ({"max_steps": 2.5}, "max_steps must be a positive integer, got 2.5"),
        ({"task_weights": [1.0]}, "task_weights must be 2"),
        ({"obs_tables": [BANDIT_OBS, np.zeros((3, 1))]}, "drew a model with 2 states, but obs_tables\\[1\\] has 3"),
        ({"sources": [BanditSource(0), object()]}, "sources\\[1\\] = .* has no sample"),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    args = {"sources": [BanditSource(0), BanditSource(1)], "obs_tables": BANDIT_OBS, **kwargs}
    sources, tables = args.pop("sources"), args.pop("obs_tables")
    with pytest.raises(ValueError, match=match):
        env = RL2TrialEnv(sources, tables, **args)
        env.reset(seed=0, options={"task": 1})


def test_forced_task_out_of_range_raises():
    env = RL2TrialEnv([BanditSource(0), BanditSource(1)], BANDIT_OBS)
    with pytest.raises(ValueError, match="options\\['task'\\] must be a task index in \\[0, 2\\), got 2"):
        env.reset(options={"task": 2})


# ----------------------------------------------------------------------------- RecurrentPPO wrapper
def test_table3_defaults():
    rl2 = RL2([BanditSource(0), BanditSource(1)], BANDIT_OBS, seed=0)
    m = rl2.model
    assert (m.learning_rate, m.n_epochs, m.batch_size, m.gamma, m.gae_lambda) == (3e-4, 30, 32, 0.99, 0.95)
    assert (m.ent_coef, m.vf_coef, m.clip_range(1.0), m.n_steps * m.n_envs) == (1e-4, 1.0, 0.2, 512)
    assert m.policy.lstm_actor.hidden_size == 64
    assert isinstance(m.policy.mlp_extractor.policy_net[0], th.nn.Linear)
    assert [layer.out_features for layer in m.policy.mlp_extractor.policy_net if isinstance(layer, th.nn.Linear)] == [32, 32]
    assert [layer.out_features for layer in m.policy.mlp_extractor.value_net if isinstance(layer, th.nn.Linear)] == [32, 32]
    assert any(isinstance(layer, th.nn.Tanh) for layer in m.policy.mlp_extractor.policy_net)
    assert m.get_env().get_attr("max_steps") == [128] * 4
    with pytest.raises(ValueError, match="positive multiple of n_envs=3, got 512"):
        RL2([BanditSource(0)], BANDIT_OBS, n_envs=3)


def _action_probs(policy, obs_seq: np.ndarray, starts: np.ndarray) -> np.ndarray:
    n_layers, hidden = policy.lstm_actor.num_layers, policy.lstm_actor.hidden_size
    zeros = (th.zeros(n_layers, 1, hidden), th.zeros(n_layers, 1, hidden))
    state = zeros
    out = []
    with th.no_grad():
        for obs, start in zip(obs_seq, starts, strict=True):
            dist, state = policy.get_distribution(th.as_tensor(obs[None]), state, th.tensor([float(start)]))
            out.append(dist.distribution.probs.numpy()[0])
    return np.array(out)


def test_learn_iterations_and_save_load_reproduce_the_policy(tmp_path):
    # draw="episode": one update per iteration (the world-per-task schedule is tested below)
    rl2 = RL2([BanditSource(0), BanditSource(1)], BANDIT_OBS, draw="episode", episodes_per_trial=4, seed=0, n_epochs=2)
    before = [p.detach().clone() for p in rl2.model.policy.parameters()]
    rl2.learn(2)
    assert rl2.model.num_timesteps == 1024
    assert max(float((p.detach() - q).abs().max()) for p, q in zip(rl2.model.policy.parameters(), before, strict=True)) > 1e-4
    hist = rl2.history
    assert [h["timesteps"] for h in hist] == [512.0, 1024.0]
    # every step ends a one-step inner episode: 512 of them per iteration, each of length 1
    assert all(h["inner_episodes"] == 512.0 and h["inner_ep_len_mean"] == 1.0 for h in hist)
    assert all(set(range(4)) <= {int(k.rsplit("_", 1)[1]) for k in h if k.startswith("inner_ep_rew_mean_")} for h in hist)
    rl2.learn(1)  # successive calls continue
    assert rl2.model.num_timesteps == 1536 and len(rl2.history) == 3

    env = RL2TrialEnv([BanditSource(0), BanditSource(1)], BANDIT_OBS, episodes_per_trial=4)
    steps = run_trial(env, np.random.default_rng(0), seed=0) + run_trial(env, np.random.default_rng(1))
    obs_seq = np.array([s[0] for s in steps], dtype=np.float32)
    starts = np.zeros(len(steps), dtype=bool)
    starts[[0, 4]] = True
    path = tmp_path / "rl2.zip"
    rl2.save(str(path))
    loaded = RL2.load(str(path))
    p0, p1 = _action_probs(rl2.model.policy, obs_seq, starts), _action_probs(loaded.model.policy, obs_seq, starts)
    assert np.allclose(p0, p1, atol=1e-6)
    assert not np.allclose(p0, 0.5, atol=1e-3)  # the policy is not the untrained uniform one
    # adaptation: load with a single fixed-task env and keep training with 512-frame iterations
    adapt = RL2.load(str(path), env=make_rl2_adaptation_env(bandit_model(1), BANDIT_OBS, episodes_per_trial=4))
    adapt.learn(1)
    assert adapt.model.n_steps == 512 and adapt.history[0]["inner_episodes"] == 512.0


@pytest.mark.expensive  # a learning-quality check (~35 s on a free core): pytest -m expensive
def test_rl2_adapts_in_context_on_a_two_armed_bandit_family():
    """After short meta-training, later inner episodes of a trial beat the first (win-stay, lose-shift).

    Tasks: the paying arm is 0 or 1 (equally likely), invisible in the state; only the previous
    action and reward in the observation, carried by the LSTM, can tell them apart.  No policy can
    beat 0.5 in the first inner episode.  Measured with lr 1e-3, 10 iterations: seed 0 first 0.53,
    later 0.996; seeds 1-3 later 0.84-0.90 (thresholds leave room for that spread).  Measured with
    ``draw="episode"`` (each update mixes both arms' trials); with ``draw="task"`` (one arm per update) the same 10
    iterations gave first 0.46, later 0.53: a single-task batch rewards playing that arm, not telling arms apart.
    """
    sources = [BanditSource(0), BanditSource(1)]
    rl2 = RL2(sources, BANDIT_OBS, draw="episode", episodes_per_trial=4, seed=0, n_epochs=10, learning_rate=1e-3)
    rl2.learn(10)
    env = RL2TrialEnv(sources, BANDIT_OBS, episodes_per_trial=4)
    returns = evaluate_trials(rl2.model, env, 300, seed=1)
    first, later = returns[:, 0].mean(), returns[:, 1:].mean()
    print(f"RL2 bandit: first inner episode {first:.3f}, later {later:.3f}, by index {returns.mean(0).round(3)}")
    assert abs(first - 0.5) < 0.1
    assert later > 0.75 and later > first + 0.2


# ----------------------------------------------------------------------------- Algorithm 3 as written
class CountingBandit:
    """A source that counts its draws; every reward of draw ``k`` of task ``t`` is ``1000 * t + k``."""

    n_actions = 2

    def __init__(self, task: int) -> None:
        self.task, self.calls = task, 0

    def sample(self, rng: np.random.Generator | None = None) -> TabularModel:
        assert rng is not None
        self.calls += 1
        model = bandit_model(0)
        model.reward[:] = 1000.0 * self.task + self.calls
        return model


class RolloutRecorder(BaseCallback):
    """Per rollout: the set of rewards seen, and whether every copy started it with a fresh hidden state."""

    def __init__(self) -> None:
        super().__init__()
        self.rewards: list[set[float]] = []
        self.fresh_start: list[bool] = []

    def _on_rollout_start(self) -> None:
        self.rewards.append(set())

    def _on_step(self) -> bool:
        self.rewards[-1].update(np.asarray(self.locals["rewards"]).tolist())
        return True

    def _on_rollout_end(self) -> None:
        self.fresh_start.append(bool(self.model.rollout_buffer.episode_starts[0].all()))


@pytest.mark.parametrize("n_tasks", [2, 3])
def test_rl2_draw_task_is_one_fresh_world_per_task_and_update(n_tasks):
    sources = [CountingBandit(t) for t in range(n_tasks)]
    recorder = RolloutRecorder()
    rl2 = RL2(sources, BANDIT_OBS, n_envs=2, frames_per_iteration=64, seed=0, n_epochs=1, batch_size=32)
    assert rl2.draw == "task"
    assert rl2.learn(3, callback=recorder) is rl2
    assert len(recorder.rewards) == 3 * n_tasks  # |B| = every source task: 3 · |B| updates
    assert rl2.model.num_timesteps == 3 * n_tasks * 64
    assert [s.calls for s in sources] == [3] * n_tasks  # one draw per task and update, none at reset
    assert all(len(r) == 1 for r in recorder.rewards)  # each rollout (both trial envs) in exactly one world
    worlds = [r.pop() for r in recorder.rewards]
    assert len(set(worlds)) == len(worlds)
    for it in range(3):
        assert sorted(int(w // 1000) for w in worlds[it * n_tasks : (it + 1) * n_tasks]) == list(range(n_tasks))
    assert all(recorder.fresh_start)  # "Initialize RNN hidden state h": every update starts new trials
    # after learn() the trial envs draw their own worlds again
    assert rl2.env.get_attr("_world") == [None, None]


def test_rl2_draw_episode_gives_exactly_what_the_old_default_gave():
    """At commit 0039b6d (a world per trial), this run gave these action probabilities."""
    from cfb_sb3.posterior.sources import build_sources

    srcs, tables = build_sources("WindyPickUpKey-v0", variant="causal", n_episodes=100, seed=0, tasks=[0, 1], max_steps=32)
    kwargs = dict(seed=3, n_envs=2, max_steps=32, frames_per_iteration=128, n_epochs=2, batch_size=64)
    old = RL2(srcs, tables, draw="episode", **kwargs).learn(2)
    obs = np.zeros((1, old.model.observation_space.shape[0]), np.float32)
    obs[0, : tables[0].shape[1]] = tables[0][0]
    zeros = (th.zeros(1, 1, 64), th.zeros(1, 1, 64))
    with th.no_grad():
        probs = old.model.policy.get_distribution(th.as_tensor(obs), zeros, th.ones(1))[0].distribution.probs.numpy()
    expected = [0.19970877468585968, 0.19993062317371368, 0.2005164921283722, 0.2000293880701065, 0.19981476664543152]
    np.testing.assert_array_equal(probs, np.array([expected], dtype=np.float32))
    assert old.model.num_timesteps == 256
    new = RL2(srcs, tables, **kwargs).learn(2)
    assert new.model.num_timesteps == 512  # |B| = 2 updates per iteration


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(draw="trial"), "'trial'"),
        (dict(draw="episode", meta_batch_size=1), "meta_batch_size=1"),
        (dict(task_weights=[0.3, 0.7]), r"task_weights=\[0.3, 0.7\]"),
    ],
)
def test_rl2_bad_draw_arguments_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RL2([BanditSource(0), BanditSource(1)], BANDIT_OBS, **kwargs)


def test_trial_env_plays_the_world_it_is_given():
    env = RL2TrialEnv([CountingBandit(0), CountingBandit(1)], BANDIT_OBS, episodes_per_trial=2)
    world = bandit_model(1)
    env.set_world(1, world)
    for seed in (0, 1):
        env.reset(seed=seed)
        assert env.task == 1 and env.model is world
    with pytest.raises(ValueError, match="task 1"):
        env.reset(options={"task": 0})
    with pytest.raises(ValueError, match="got 2"):
        env.set_world(2, world)
    env.clear_world()
    env.reset(seed=0)
    assert env.model is not world
