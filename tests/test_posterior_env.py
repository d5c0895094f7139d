"""Posterior environments: Gymnasium API, seeding, per-episode draws, exact returns."""

from __future__ import annotations

import pickle
from functools import cache

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cfb_sb3  # noqa: F401
from cfb_sb3.core.cmdp import TabularCMDP, TabularModel
from cfb_sb3.identification.bounds import bounds_from_statistics, exact_statistics
from cfb_sb3.posterior.sampler import NaiveModel, PosteriorSampler
from cfb_sb3.tabular_envs.posterior_env import MultiTaskPosteriorCMDPEnv, PosteriorCMDPEnv


@cache
def pick_up_key(task: int = 0):
    env = gym.make("WindyPickUpKey-v0", task=task).unwrapped
    cmdp = env.to_cmdp()
    stats = exact_statistics(cmdp)
    sampler = PosteriorSampler(bounds_from_statistics(stats, support=env.successor_support()), seed=0)
    return cmdp, stats, sampler


def sources():
    cmdp, stats, sampler = pick_up_key()
    return {
        "posterior": sampler,
        "naive": NaiveModel.from_statistics(stats),
        "truth": TabularModel.from_cmdp(cmdp),
        "manski-rewards": PosteriorSampler(bounds_from_statistics(stats, reward_model="manski"), seed=0),
    }


@pytest.mark.parametrize("name", ["posterior", "naive", "truth", "manski-rewards"])
@pytest.mark.parametrize("resample", ["reset", "never", 3])
def test_check_env_and_pickling(name: str, resample) -> None:
    cmdp, _, _ = pick_up_key()
    env = PosteriorCMDPEnv(sources()[name], cmdp.obs_table, resample=resample, success=cmdp.success)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=5)
    np.testing.assert_array_equal(obs, cmdp.obs_table[info["state"]])
    assert env.observation_space.contains(obs) and obs.dtype == np.float32
    clone = pickle.loads(pickle.dumps(env))
    a = [env.step(1)[:3] for _ in range(5)]
    b = [clone.step(1)[:3] for _ in range(5)]
    for (o1, r1, d1), (o2, r2, d2) in zip(a, b, strict=True):
        np.testing.assert_array_equal(o1, o2)
        assert (r1, d1) == (r2, d2)


def rollout(env: gym.Env, seed: int, n: int = 60) -> list:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(0)
    out = [obs]
    for _ in range(n):
        obs, r, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
        out.append((obs.tobytes(), r, term, trunc))
        if term or trunc:
            out.append(env.reset()[0].tobytes())
    return out


def test_seeding_is_deterministic_and_seed_sensitive() -> None:
    cmdp, _, sampler = pick_up_key()
    e1, e2 = PosteriorCMDPEnv(sampler, cmdp.obs_table), PosteriorCMDPEnv(sampler, cmdp.obs_table)
    assert str(rollout(e1, 3)) == str(rollout(e2, 3))
    e1.reset(seed=3)
    m3 = e1.model.transition.copy()
    e1.reset(seed=4)
    assert not np.array_equal(m3, e1.model.transition)  # the draw comes from np_random


def test_resample_modes() -> None:
    cmdp, _, sampler = pick_up_key()
    counts = {}
    for mode in ("reset", "never", 3):
        env = PosteriorCMDPEnv(sampler, cmdp.obs_table, resample=mode, seed=0)
        models = []
        for _ in range(7):
            env.reset()
            models.append(env.model)
        counts[mode] = env.n_models_drawn
        distinct = len({id(m) for m in models})
        assert distinct == env.n_models_drawn
    assert counts == {"reset": 7, "never": 1, 3: 3}


def test_default_one_hot_observations_and_rewards_from_transition_reward() -> None:
    # a 3-state chain: 0 -a-> 1 -a-> 2 (terminal); transition rewards distinguish the landing state
    T = np.zeros((3, 2, 3))
    T[0, 0, 1] = T[1, 0, 2] = 1.0
    T[0, 1, 0] = T[1, 1, 1] = 1.0
    T[2, :, 2] = 1.0
    TR = np.zeros((3, 2, 3))
    TR[0, 0, 1], TR[1, 0, 2], TR[1, 1, 1] = 0.25, 1.0, -0.5
    R = np.einsum("sxt,sxt->sx", T, TR)
    model = TabularModel(T, R, np.array([False, False, True]), np.array([1.0, 0.0, 0.0]), TR)
    env = PosteriorCMDPEnv(model, max_steps=4, success=np.array([False, False, True]))
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [1, 0, 0])
    obs, r, term, trunc, info = env.step(0)
    assert (r, term, trunc, info["is_success"]) == (0.25, False, False, False)
    obs, r, term, trunc, _ = env.step(1)
    assert r == -0.5 and not term
    obs, r, term, trunc, info = env.step(0)
    np.testing.assert_array_equal(obs, [0, 0, 1])
    assert (r, term, trunc, info["is_success"]) == (1.0, True, False, True)
    env.reset()
    for i in range(4):
        _, _, term, trunc, _ = env.step(1)
        assert not term and trunc == (i == 3)  # the time limit truncates


def small_cmdp(seed: int) -> TabularCMDP:
    rng = np.random.default_rng(seed)
    n_s, n_x, n_u = 5, 3, 2
    nxt = rng.integers(0, n_s, size=(n_s, n_x, n_u))
    terminal = np.zeros(n_s, dtype=bool)
    terminal[-1] = True
    init = np.zeros(n_s)
    init[0] = 1.0
    g = rng.uniform(-1, 1, size=(n_s, n_s))
    rew = g[np.arange(n_s)[:, None, None], nxt]
    wind = rng.dirichlet(np.ones(n_u), size=n_s)
    return TabularCMDP(wind, nxt, rew, terminal, init, horizon=10, gamma=1.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_monte_carlo_return_matches_exact_evaluation(seed: int) -> None:
    cmdp = small_cmdp(seed)
    pi = np.full((cmdp.n_states, cmdp.n_actions), 1.0 / cmdp.n_actions)
    exact = cmdp.evaluate(pi, gamma=1.0)
    env = PosteriorCMDPEnv(TabularModel.from_cmdp(cmdp), max_steps=cmdp.horizon, seed=seed)
    rng = np.random.default_rng(seed)
    returns = []
    for _ in range(3000):
        env.reset()
        total, done = 0.0, False
        while not done:
            _, r, term, trunc, _ = env.step(int(rng.integers(cmdp.n_actions)))
            total += r
            done = term or trunc
        returns.append(total)
    mc, se = float(np.mean(returns)), float(np.std(returns) / np.sqrt(len(returns)))
    print(f"seed {seed}: exact {exact:.3f}, Monte Carlo {mc:.3f} ± {se:.3f}")
    assert abs(mc - exact) < 4 * se + 1e-9


def test_multitask_env_draws_tasks_by_weight() -> None:
    (c0, _, s0), (c1, _, s1) = pick_up_key(0), pick_up_key(1)
    env = MultiTaskPosteriorCMDPEnv(
        [s0, s1], [c0.obs_table, c1.obs_table], task_weights=[0.8, 0.2], successes=[c0.success, c1.success]
    )
    check_env(env, skip_render_check=True)
    env.reset(seed=0)
    tasks = []
    for _ in range(500):
        _, info = env.reset()
        tasks.append(info["task"])
        _, _, _, _, info = env.step(0)
        assert info["task"] == tasks[-1]
    share = float(np.mean(np.array(tasks) == 0))
    print(f"share of task 0: {share:.3f} (weight 0.8)")
    assert abs(share - 0.8) < 0.06
    with pytest.raises(ValueError, match="task_weights"):
        MultiTaskPosteriorCMDPEnv([s0, s1], [c0.obs_table, c1.obs_table], task_weights=[1.0])
    with pytest.raises(ValueError, match="share obs_dim"):
        MultiTaskPosteriorCMDPEnv([s0, s1], [c0.obs_table, c1.obs_table[:, :-1]])


def test_bad_arguments() -> None:
    cmdp, _, sampler = pick_up_key()
    with pytest.raises(ValueError, match="resample"):
        PosteriorCMDPEnv(sampler, resample="sometimes")
    with pytest.raises(ValueError, match="resample"):
        PosteriorCMDPEnv(sampler, resample=0)
    with pytest.raises(ValueError, match="obs_table must have shape"):
        PosteriorCMDPEnv(sampler, cmdp.obs_table[:-1])
    with pytest.raises(ValueError, match="max_steps"):
        PosteriorCMDPEnv(sampler, max_steps=0)
    with pytest.raises(ValueError, match=r"sampler with \.sample"):
        PosteriorCMDPEnv(object())
    env = PosteriorCMDPEnv(sampler)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="not in"):
        env.step(7)
