"""The batched engine's worlds, rollouts, exports and ``adapt_batch``: SB3's semantics, determinism, errors."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnvWrapper

from cfb_sb3 import TabularVecEnv, adapt, compile_task, policy_table
from cfb_sb3.batched import (
    BatchedTabularWorld,
    RolloutCollector,
    StackedActorCritic,
    StackedAdam,
    adapt_batch,
    bootstrap_truncated,
    export_ppo,
)
from cfb_sb3.batched._compat import TABLE2_POLICY_KWARGS, TABLE2_PPO_KWARGS
from cfb_sb3.batched.policy import sb3_initial_state

ENV_ID = "WindyPickUpKey-v0"
FAST = dict(n_steps=64)


@pytest.fixture(scope="module")
def cmdp():
    return compile_task(ENV_ID, 0, domain="target")


def _net(cmdp, k: int, seed: int = 0) -> StackedActorCritic:
    obs_dim = cmdp.obs_table.shape[1]
    net = StackedActorCritic(k, obs_dim, cmdp.n_actions)
    for i in range(k):
        net.load_state_dict(i, sb3_initial_state(obs_dim, cmdp.n_actions, [32, 32, 32], seed + i))
    return net


# ---------------------------------------------------------------------- worlds and rollouts
class _Recorder(VecEnvWrapper):
    """Keep every step's raw rewards, dones and infos (before SB3 bootstraps the rewards)."""

    def __init__(self, venv):
        super().__init__(venv)
        self.steps: list[tuple[np.ndarray, np.ndarray, list]] = []

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        self.steps.append((rewards.copy(), dones.copy(), infos))
        return obs, rewards, dones, infos


def test_truncation_bootstrap_matches_sb3(cmdp) -> None:
    """``r += γ V(s_final)`` on time-limit cuts, as ``collect_rollouts`` does, to float32 rounding."""
    obs_table = np.asarray(cmdp.obs_table, dtype=np.float32)
    env = _Recorder(TabularVecEnv(cmdp, 3, seed=1, obs_table=obs_table, max_steps=7))
    model = PPO("MlpPolicy", env, n_steps=64, seed=1, policy_kwargs=TABLE2_POLICY_KWARGS, device="cpu")
    _, callback = model._setup_learn(64 * 3, None)
    model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=64)
    net = StackedActorCritic(1, obs_table.shape[1], cmdp.n_actions)
    net.load_state_dict(0, model.policy.state_dict())
    _, values = net.tables(th.as_tensor(obs_table)[None])
    v = values[0].numpy()
    row_of = {row.tobytes(): s for s, row in enumerate(obs_table)}
    n_truncated, worst = 0, 0.0
    for t, (raw, dones, infos) in enumerate(env.steps):
        truncated = np.array([bool(d and i.get("TimeLimit.truncated", False)) for d, i in zip(dones, infos, strict=True)])
        final = np.array([row_of[i["terminal_observation"].tobytes()] if "terminal_observation" in i else 0 for i in infos])
        ours = bootstrap_truncated(raw, truncated, v[final], model.gamma)
        worst = max(worst, float(np.abs(ours - model.rollout_buffer.rewards[t]).max()))
        assert np.array_equal(ours[~truncated], model.rollout_buffer.rewards[t][~truncated])
        n_truncated += int(truncated.sum())
    assert n_truncated >= 10, n_truncated
    assert worst <= 1e-6, worst


def test_world_steps_the_structural_model(cmdp) -> None:
    """From one (s, x), successors have the interventional distribution ``T[s, x]``; rewards are ``f_Y``."""
    T, _ = cmdp.interventional()
    s, x = next((s, x) for s in range(cmdp.n_states) for x in range(cmdp.n_actions) if (T[s, x] > 0.03).sum() >= 2)
    n = 20000
    world = BatchedTabularWorld([cmdp], n)
    rng = np.random.default_rng(0)
    world.reset(rng.random(n))
    world.state[:] = s
    res = world.step(np.full(n, x), rng.random(n), rng.random(n))
    freq = np.bincount(res.final_state, minlength=cmdp.n_states) / n
    p = T[s, x]
    assert np.all(np.abs(freq - p) <= 5 * np.sqrt(p * (1 - p) / n) + 1e-9), (freq[p > 0], p[p > 0])
    support = {(int(cmdp.next_state[s, x, u]), float(cmdp.reward_fn[s, x, u])) for u in np.flatnonzero(cmdp.wind_probs[s] > 0)}
    assert {(int(a), float(b)) for a, b in zip(res.final_state, res.reward, strict=True)} <= support


def test_rollout_episode_bookkeeping(cmdp) -> None:
    """Episode starts follow dones, truncated episodes last exactly ``max_steps``, transitions are in the support."""
    tasks = [compile_task(ENV_ID, t, domain="target") for t in (0, 1)]
    world = BatchedTabularWorld(tasks, 2, max_steps=[9, 9])
    net = _net(cmdp, 2)
    logp, values = net.tables(th.as_tensor(world.obs_tables()))
    collector = RolloutCollector(world, [np.random.default_rng(i) for i in range(2)], 0.99)
    rollout, log = collector.collect(logp.numpy(), values.numpy(), 200)
    starts = rollout.episode_starts.astype(bool)
    assert starts[0].all()
    n_starts = int(starts[1:].sum()) + int(rollout.last_dones.sum())
    lengths = np.concatenate(log.lengths)
    assert n_starts == lengths.size > 20
    assert lengths.max() == 9 and lengths.min() >= 1
    for t in range(rollout.states.shape[0] - 1):
        for c in np.flatnonzero(~starts[t + 1]):
            task = tasks[c // 2]
            s, a, s2 = rollout.states[t, c], rollout.actions[t, c], rollout.states[t + 1, c]
            assert s2 in task.next_state[s, a][task.wind_probs[s] > 0]
    # the log-probabilities stored are those of the acting policy's table
    flat_lp = logp.numpy().reshape(2, -1)
    learner = np.arange(4) // 2
    expect = flat_lp[learner[None, :], rollout.states * cmdp.n_actions + rollout.actions]
    assert np.array_equal(rollout.log_probs, expect.astype(np.float32))


# ---------------------------------------------------------------------- export
def test_export_loads_in_sb3_with_the_same_probabilities(cmdp, tmp_path) -> None:
    net = _net(cmdp, 3)
    with th.no_grad():
        net.params.add_(0.3 * th.randn(net.params.shape, generator=th.Generator().manual_seed(0)))
    # keep the critic's padding rows at zero, as training does
    for k in range(3):
        net.load_state_dict(k, net.state_dict(k))
    opt = StackedAdam(net.params)
    opt.steps[:] = 7
    path = export_ppo(net, 1, tmp_path / "learner1", cmdp, optimizer=opt)
    assert path.name == "learner1.zip" and path.is_file()
    model = PPO.load(path, device="cpu")
    obs = np.asarray(cmdp.obs_table, dtype=np.float32)
    ours = np.exp(net.tables(th.as_tensor(obs)[None].expand(3, -1, -1))[0][1].double().numpy())
    theirs = policy_table(model, obs)
    assert np.abs(ours - theirs).max() <= 1e-6
    assert np.abs(ours - np.exp(net.tables(th.as_tensor(obs)[None].expand(3, -1, -1))[0][0].double().numpy())).max() > 1e-3
    actions, _ = model.predict(obs, deterministic=True)
    assert np.array_equal(actions, ours.argmax(1))
    state = model.policy.optimizer.state_dict()["state"]
    assert all(float(s["step"]) == 7.0 for s in state.values()) and len(state) == 16


# ---------------------------------------------------------------------- adapt_batch
def _no_wall(frame: pd.DataFrame) -> pd.DataFrame:
    return frame.drop(columns="wall_time")


def test_adapt_batch_curves_have_adapts_columns_and_dtypes() -> None:
    reference = adapt(None, ENV_ID, 0, seed=0, n_iterations=2, **FAST)
    (ours,) = adapt_batch([None], ENV_ID, [0], [0], 2, **FAST)
    assert list(ours.columns) == list(reference.columns)
    assert ours.dtypes.equals(reference.dtypes)
    assert ours["timesteps"].tolist() == reference["timesteps"].tolist() == [64, 128]
    assert ours[["method", "env_id", "task", "seed"]].equals(reference[["method", "env_id", "task", "seed"]])


def test_adapt_batch_is_deterministic_and_independent_of_its_batch(tmp_path) -> None:
    tasks, seeds = [0, 1, 2], [3, 4, 5]
    first = adapt_batch([None] * 3, ENV_ID, tasks, seeds, 3, **FAST)
    again = adapt_batch([None] * 3, ENV_ID, tasks, seeds, 3, **FAST)
    alone = adapt_batch([None], ENV_ID, [1], [4], 3, **FAST)
    for a, b in zip(first, again, strict=True):
        assert _no_wall(a).to_csv().encode() == _no_wall(b).to_csv().encode()
    assert _no_wall(alone[0]).equals(_no_wall(first[1]))
    other_seed = adapt_batch([None], ENV_ID, [1], [40], 3, **FAST)[0]
    assert not _no_wall(other_seed).drop(columns="seed").equals(_no_wall(first[1]).drop(columns="seed"))
    assert first[1]["n_episodes"].sum() > 0 and (first[1]["ep_len_mean"].dropna() <= 512).all()


def test_adapt_batch_saves_loadable_models(tmp_path) -> None:
    paths = [tmp_path / "a.zip", tmp_path / "b.zip"]
    curves = adapt_batch([None, None], ENV_ID, [0, 0], [0, 1], 2, save_paths=paths, **FAST)
    assert len(curves) == 2
    for path in paths:
        model = PPO.load(path, device="cpu")
        steps = {float(s["step"]) for s in model.policy.optimizer.state_dict()["state"].values()}
        assert steps == {2.0 * TABLE2_PPO_KWARGS["n_epochs"]}  # one minibatch of 64 per epoch, two iterations
    # a saved model is a meta-initialisation the batch reads back
    again = adapt_batch([str(paths[0])], ENV_ID, [0], [0], 1, **FAST)
    assert again[0]["method"].iloc[0] == "a"


@pytest.mark.parametrize(
    ("args", "kwargs", "match"),
    [
        (([None, None], ENV_ID, [0], [0, 1], 1), {}, "lengths 2, 1, 2"),
        (("model.zip", ENV_ID, [0], [0], 1), {}, "inits must be a list"),
        (([None], ENV_ID, [0], [-1], 1), {}, "every seed must be a non-negative int, got -1"),
        (([None], ENV_ID, [0], [0], 0), {}, "n_iterations must be a positive integer, got 0"),
        (([None], ENV_ID, [0], [0], 1), dict(ppo_kwargs=dict(n_steps=8)), "not ppo_kwargs .got 8"),
        (([None], ENV_ID, [0], [0], 1), dict(ppo_kwargs=dict(use_sde=True)), "use_sde"),
        (([None], ENV_ID, [0], [0], 1), dict(policy_kwargs=dict(activation_fn=th.nn.ReLU)), "ReLU"),
        (([None], ENV_ID, [0], [0], 1), dict(policy_kwargs=dict(net_arch=dict(pi=[32], vf=[64]))), r"'pi': \[32\]"),
        (([None], ENV_ID, [0], [0], 1), dict(domain="nowhere"), "unknown domain 'nowhere'"),
        (([None], ENV_ID, [0], [0], 1), dict(methods=["a", "b"]), "one label per run .1., got 2"),
        (([{"action_net.weight": th.zeros(5, 32)}], ENV_ID, [0], [0], 1), {}, "run 0 .task 0, seed 0.: meta-init"),
        ((["/nonexistent/init.zip"], ENV_ID, [0], [0], 1), {}, "does not exist"),
    ],
)
def test_adapt_batch_rejects_bad_arguments(args, kwargs, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        adapt_batch(*args, **kwargs)
