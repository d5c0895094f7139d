"""TabularVecEnv / PosteriorVecEnv: statistics match the model, SB3 semantics, seeding, PPO, posterior copies."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecMonitor

import cfb_sb3  # noqa: F401  (registers the envs)
from cfb_sb3.core.cmdp import TabularCMDP, TabularModel
from cfb_sb3.tabular_envs.posterior_vec_env import PosteriorVecEnv
from cfb_sb3.tabular_envs.tabular_vec_env import TabularVecEnv


@pytest.fixture(scope="module")
def windy() -> TabularCMDP:
    return gym.make("WindyPickUpKey-v0").unwrapped.to_cmdp(with_demonstrator=False)


def random_model(n_states: int, n_actions: int, seed: int, *, transition_reward: bool = False) -> TabularModel:
    rng = np.random.default_rng(seed)
    T = rng.dirichlet(np.full(n_states, 0.5), size=(n_states, n_actions))
    R = rng.normal(size=(n_states, n_actions))
    TR = rng.normal(size=(n_states, n_actions, n_states)) if transition_reward else None
    if TR is not None:
        R = (T * TR).sum(-1)
    terminal = np.zeros(n_states, dtype=bool)
    return TabularModel(T, R, terminal, np.full(n_states, 1.0 / n_states), transition_reward=TR)


def landing_counts(env: TabularVecEnv, state: int, action: int, n_rounds: int) -> np.ndarray:
    """Step every copy from ``state`` with ``action`` ``n_rounds`` times; counts of the landing states.

    Needs one-hot observations: a copy that ended its episode was reset, its landing state is read
    from ``terminal_observation``.
    """
    counts = np.zeros(env.n_states)
    env.reset()
    for _ in range(n_rounds):
        env.set_attr("state", state)
        env.set_attr("elapsed_steps", 0)
        obs, _, dones, infos = env.step(np.full(env.num_envs, action))
        for i in np.flatnonzero(dones):
            obs[i] = infos[i]["terminal_observation"]
        np.add.at(counts, obs.argmax(1), 1)
    return counts


def chi_square_pvalue(counts: np.ndarray, probs: np.ndarray, *, allow_zero: bool = False) -> float:
    """Pearson chi-square goodness-of-fit p-value (Wilson-Hilferty normal approximation of the chi2 tail)."""
    keep = probs > (1e-12 if allow_zero else 0.0)
    if not allow_zero:
        assert counts[~keep].sum() == 0, "sampled a successor of probability zero"
    expected = probs[keep] / probs[keep].sum() * counts[keep].sum()
    stat = float(((counts[keep] - expected) ** 2 / expected).sum())
    dof = int(keep.sum()) - 1
    if dof == 0:
        return 1.0
    z = ((stat / dof) ** (1 / 3) - (1 - 2 / (9 * dof))) / math.sqrt(2 / (9 * dof))
    return 0.5 * math.erfc(z / math.sqrt(2))


# --------------------------------------------------------------------------- statistics
@pytest.mark.parametrize("pair", [(0, 3), (20, 0), (40, 2)])
def test_windy_next_state_frequencies_match_T(windy: TabularCMDP, pair: tuple[int, int]) -> None:
    T, _ = windy.interventional()
    # one-hot observations make the landing state recoverable from terminal_observation
    env = TabularVecEnv(windy, 256, seed=1, obs_table=np.eye(windy.n_states, dtype=np.float32))
    s = [i for i in np.flatnonzero(~windy.terminal) if T[i].max() < 1][pair[0] // 20]
    counts = landing_counts(env, int(s), pair[1], 40)
    assert chi_square_pvalue(counts, T[s, pair[1]]) > 1e-4


@pytest.mark.parametrize("seed", [0, 1])
def test_random_model_frequencies_and_rewards(seed: int) -> None:
    model = random_model(6, 3, seed, transition_reward=True)
    env = TabularVecEnv(model, 512, seed=seed, max_steps=1000)
    env.reset()
    n_rounds = 40
    for s, a in [(0, 0), (3, 2)]:
        counts = np.zeros(6)
        rewards = []
        for _ in range(n_rounds):
            env.set_attr("state", s)
            _, rew, _, _ = env.step(np.full(512, a))
            np.add.at(counts, np.array(env.get_attr("state")), 1)
            rewards.append(rew)
        assert chi_square_pvalue(counts, model.transition[s, a]) > 1e-4
        rewards = np.concatenate(rewards)
        # 5-sigma tolerance from the sample size
        sd = np.sqrt((model.transition[s, a] * (model.transition_reward[s, a] - model.reward[s, a]) ** 2).sum())
        assert abs(rewards.mean() - model.reward[s, a]) < 5 * sd / np.sqrt(rewards.size)


def test_expected_reward_without_transition_reward() -> None:
    model = random_model(5, 2, 3)
    env = TabularVecEnv(model, 64, seed=0, max_steps=10)
    env.reset()
    env.set_attr("state", 2)
    _, rew, _, _ = env.step(np.ones(64, dtype=int))
    np.testing.assert_allclose(rew, model.reward[2, 1], rtol=1e-6)


def test_windy_rewards_match_R(windy: TabularCMDP) -> None:
    _, R = windy.interventional()
    env = TabularVecEnv(windy, 1024, seed=2)
    env.reset()
    s = int(np.flatnonzero(windy.passage & ~windy.terminal)[0])
    rewards = []
    for _ in range(20):
        env.set_attr("state", s)
        env.set_attr("elapsed_steps", 0)
        rewards.append(env.step(np.full(1024, 3))[1])
    rewards = np.concatenate(rewards)
    sd = np.sqrt((windy.wind_probs[s] * (windy.reward_fn[s, 3] - R[s, 3]) ** 2).sum())
    assert abs(rewards.mean() - R[s, 3]) < 5 * max(sd, 1e-3) / np.sqrt(rewards.size)


@pytest.mark.parametrize("env_id", ["WindyPickUpKey-v0", "WindyGoToDoor-v0"])
def test_matches_minigrid_in_distribution(env_id: str) -> None:
    """Uniformly random actions: episode returns and lengths agree with the MiniGrid env (5 standard errors)."""
    gym_env = gym.make(env_id, max_steps=40)
    cmdp = gym_env.unwrapped.to_cmdp(with_demonstrator=False)
    n_episodes = 400
    rng = np.random.default_rng(0)
    mg = []
    for ep in range(n_episodes):
        obs, _ = gym_env.reset(seed=ep)
        np.testing.assert_array_equal(obs, cmdp.obs_table[cmdp.initial.argmax()])
        ret, length, done = 0.0, 0, False
        while not done:
            _, r, terminated, truncated, _ = gym_env.step(int(rng.integers(5)))
            ret, length, done = ret + r, length + 1, terminated or truncated
        mg.append((ret, length))
    env = TabularVecEnv(cmdp, 50, seed=0)
    env.reset()
    tab: list[tuple[float, int]] = []
    while len(tab) < n_episodes:
        infos = env.step(rng.integers(0, 5, 50))[3]
        tab += [(i["episode"]["r"], i["episode"]["l"]) for i in infos if "episode" in i]
    a, b = np.array(mg), np.array(tab[:n_episodes])
    se = np.sqrt(a.var(0) / n_episodes + b.var(0) / n_episodes) + 1e-9
    assert np.all(np.abs(a.mean(0) - b.mean(0)) < 5 * se), (a.mean(0), b.mean(0))


# ----------------------------------------------------------------------------- semantics
def chain(n: int = 4, *, terminal_end: bool = True) -> TabularModel:
    """Deterministic chain 0 -> 1 -> ... -> n-1; action 1 moves right, action 0 stays. Reward 1 per step."""
    T = np.zeros((n, 2, n))
    for s in range(n):
        T[s, 0, s] = 1.0
        T[s, 1, min(s + 1, n - 1)] = 1.0
    terminal = np.zeros(n, dtype=bool)
    terminal[-1] = terminal_end
    initial = np.eye(n)[0]
    return TabularModel(T, np.ones((n, 2)), terminal, initial)


@pytest.mark.parametrize("max_steps", [2, 3, 5])
def test_termination_truncation_and_autoreset(max_steps: int) -> None:
    env = TabularVecEnv(chain(4), 2, seed=0, max_steps=max_steps, success=np.eye(4, dtype=bool)[3])
    obs = env.reset()
    np.testing.assert_array_equal(obs, np.eye(4, dtype=np.float32)[[0, 0]])
    # copy 0 moves right (terminates after 3 steps), copy 1 stays (truncated at max_steps)
    end = {0: 3 if max_steps >= 3 else max_steps, 1: max_steps}
    for t in range(1, 7):
        obs, rew, dones, infos = env.step(np.array([1, 0]))
        np.testing.assert_array_equal(rew, [1.0, 1.0])
        for i in (0, 1):
            period = end[i]
            if t % period == 0:
                assert dones[i]
                truncated = not (i == 0 and max_steps >= 3)
                assert infos[i]["TimeLimit.truncated"] is truncated
                assert infos[i]["is_success"] is (not truncated)
                assert infos[i]["episode"]["l"] == period and infos[i]["episode"]["r"] == period
                last = 3 if not truncated else (period if i == 0 else 0)
                np.testing.assert_array_equal(infos[i]["terminal_observation"], np.eye(4)[last])
                np.testing.assert_array_equal(obs[i], np.eye(4)[0])  # auto-reset
            else:
                assert not dones[i] and infos[i] == {}
        np.testing.assert_array_equal(obs, np.eye(4, dtype=np.float32)[env.states])  # states after the auto-reset


def test_vecmonitor_wrapping_agrees() -> None:
    env = VecMonitor(TabularVecEnv(chain(3), 3, seed=0, max_steps=4))
    env.reset()
    episodes = []
    for _ in range(8):
        infos = env.step(np.array([1, 0, 1]))[3]
        episodes += [(i, info["episode"]["r"], info["episode"]["l"]) for i, info in enumerate(infos) if "episode" in info]
    assert (0, 2.0, 2) in episodes and (1, 4.0, 4) in episodes


@pytest.mark.parametrize("env_kind", ["cmdp", "model"])
def test_same_seed_same_trajectories(windy: TabularCMDP, env_kind: str) -> None:
    world = windy if env_kind == "cmdp" else random_model(7, 5, 0)

    def rollout(seed_how: str) -> np.ndarray:
        env = TabularVecEnv(world, 8, seed=123 if seed_how == "ctor" else None, max_steps=50)
        if seed_how == "seed":
            env.seed(123)
        out = [env.reset()]
        acts = np.random.default_rng(0).integers(0, 5, (120, 8))
        for a in acts:
            obs, rew, _, _ = env.step(a)
            out += [obs, rew[:, None].repeat(obs.shape[1], 1)]
        return np.concatenate(out)

    a, b = rollout("seed"), rollout("seed")
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(rollout("ctor"), a)
    assert not np.array_equal(rollout("none"), a)


def test_vecenv_plumbing_and_bad_input(windy: TabularCMDP) -> None:
    env = TabularVecEnv(windy, 4, seed=0)
    assert env.get_attr("render_mode") == [None] * 4
    assert env.observation_space.dtype == np.float32 and env.observation_space.shape == (windy.obs_table.shape[1],)
    assert env.action_space.n == 5
    assert env.env_method("close") == [None] * 4
    assert env.env_is_wrapped(VecMonitor) == [False] * 4
    env.set_attr("max_steps", 7)
    assert env.get_attr("max_steps", indices=[1]) == [7]
    with pytest.raises(ValueError, match="actions"):
        env.reset()
        env.step(np.array([0, 1, 5, 0]))
    with pytest.raises(ValueError, match="max_steps"):
        TabularVecEnv(chain(), 1)
    bad = chain()
    bad.transition[1, 0, 2] = 0.5
    with pytest.raises(ValueError, match=r"transition\[1, 0\]"):
        TabularVecEnv(bad, 1, max_steps=3)


def test_ppo_learns_and_fills_ep_info_buffer(windy: TabularCMDP) -> None:
    env = TabularVecEnv(windy, 8, seed=0, max_steps=64)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=128, n_epochs=2, seed=0, device="cpu")
    model.learn(1024)
    assert model.num_timesteps == 1024
    assert len(model.ep_info_buffer) > 0
    assert all(ep["l"] <= 64 for ep in model.ep_info_buffer)
    # every episode end carries is_success (the compiled task knows its success states)
    assert len(model.ep_success_buffer) == len(model.ep_info_buffer)


# ------------------------------------------------------------------------------ posterior
class FakeSampler:
    """Random row-stochastic models; each draw is distinct (peaked rows, so copies differ clearly)."""

    def __init__(self, n_states: int, n_actions: int = 3, seed: int = 0, tag: float = 0.0) -> None:
        self.n_states, self.n_actions, self.tag = n_states, n_actions, tag
        self.rng = np.random.default_rng(seed)
        self.n_calls = 0

    def sample(self) -> TabularModel:
        self.n_calls += 1
        T = self.rng.dirichlet(np.full(self.n_states, 0.2), size=(self.n_states, self.n_actions))
        R = np.full((self.n_states, self.n_actions), self.tag)
        return TabularModel(T, R, np.zeros(self.n_states, dtype=bool), np.eye(self.n_states)[0])


def test_posterior_copies_have_their_own_models() -> None:
    env = PosteriorVecEnv(FakeSampler(5), 4, obs_tables=np.eye(5, dtype=np.float32), max_steps=10_000, seed=0)
    env.reset()
    models = env.models
    assert len({id(m) for m in models}) == 4
    counts = np.zeros((4, 5))
    for _ in range(3000):
        env.set_attr("state", 0)
        env.step(np.zeros(4, dtype=int))
        np.add.at(counts, (np.arange(4), np.array(env.get_attr("state"))), 1)
    for i in range(4):
        assert chi_square_pvalue(counts[i], models[i].transition[0, 0]) > 1e-4
    # copies differ: copy 1's counts are not explained by copy 0's model
    assert chi_square_pvalue(counts[1], models[0].transition[0, 0], allow_zero=True) < 1e-6


@pytest.mark.parametrize(("resample", "draws_after_5"), [("reset", 6), ("never", 1), (2, 3)])
def test_posterior_resample_modes(resample: str | int, draws_after_5: int) -> None:
    sampler = FakeSampler(3)
    env = PosteriorVecEnv(sampler, 2, obs_tables=np.eye(3, dtype=np.float32), max_steps=1, resample=resample, seed=0)
    env.reset()  # first reset: one draw per copy
    first = env.models
    for _ in range(5):  # max_steps=1: every step ends an episode and resets
        env.step(np.zeros(2, dtype=int))
    assert env.get_attr("n_draws") == [draws_after_5] * 2
    if resample == "never":
        assert all(a is b for a, b in zip(env.models, first, strict=True))


def test_posterior_multitask_weights_and_obs() -> None:
    sizes = (3, 6)
    samplers = [FakeSampler(n, seed=i, tag=float(i)) for i, n in enumerate(sizes)]
    tables = [np.full((n, 2), i, dtype=np.float32) for i, n in enumerate(sizes)]
    env = PosteriorVecEnv(samplers, 64, obs_tables=tables, max_steps=1, seed=0, task_weights=[0.2, 0.8])
    obs = env.reset()
    tasks = []
    for _ in range(50):
        obs_next, rew, _, infos = env.step(np.zeros(64, dtype=int))
        # the reward and the observation reveal the task of the episode just played
        np.testing.assert_array_equal(rew, obs[:, 0])
        np.testing.assert_array_equal(np.array([i["terminal_observation"][0] for i in infos]), obs[:, 0])
        tasks.append(env.tasks)
        obs = obs_next
    tasks = np.concatenate(tasks)
    assert abs(tasks.mean() - 0.8) < 5 * np.sqrt(0.16 / tasks.size)
    assert max(env.get_attr("state")) < 6
    assert all(m.n_states == sizes[t] for m, t in zip(env.models, env.tasks, strict=True))


def test_posterior_bad_input() -> None:
    with pytest.raises(ValueError, match="resample"):
        PosteriorVecEnv(FakeSampler(3), 2, obs_tables=np.eye(3), max_steps=5, resample="sometimes")
    with pytest.raises(ValueError, match="task_weights"):
        PosteriorVecEnv([FakeSampler(3), FakeSampler(3)], 2, obs_tables=[np.eye(3)] * 2, max_steps=5, task_weights=[1.0])
    with pytest.raises(ValueError, match="states"):
        PosteriorVecEnv(FakeSampler(4), 2, obs_tables=np.eye(3), max_steps=5)


class RngSampler(FakeSampler):
    """Takes the env's generator; alternates deterministic (support 1) and dense (support S) rows."""

    def sample(self, rng: np.random.Generator | None = None) -> TabularModel:
        rng = self.rng if rng is None else rng
        self.n_calls += 1
        if self.n_calls % 2:
            T = np.eye(self.n_states)[rng.integers(0, self.n_states, (self.n_states, self.n_actions))]
        else:
            T = rng.dirichlet(np.ones(self.n_states), size=(self.n_states, self.n_actions))
        R = rng.normal(size=(self.n_states, self.n_actions))
        return TabularModel(T, R, np.zeros(self.n_states, dtype=bool), np.eye(self.n_states)[0])


def test_posterior_seeded_runs_identical_and_support_growth() -> None:
    def run(seed: int) -> tuple[np.ndarray, PosteriorVecEnv]:
        env = PosteriorVecEnv(RngSampler(4), 3, obs_tables=np.eye(4, dtype=np.float32), max_steps=3, seed=seed)
        out = [env.reset()]
        for a in np.random.default_rng(0).integers(0, 3, (30, 3)):
            obs, rew, _, _ = env.step(a)
            out += [obs, rew[:, None].repeat(4, 1)]
        return np.concatenate(out), env

    a, env = run(5)
    np.testing.assert_array_equal(a, run(5)[0])
    assert not np.array_equal(a, run(6)[0])
    assert env._cdf.shape[1] == 4  # grew from the deterministic first draws to dense rows
    # after the growth, each copy still samples its own current model exactly
    env.reset()
    models = env.models
    counts = np.zeros((3, 4))
    for _ in range(2000):
        env.set_attr("state", 1)
        env.set_attr("elapsed_steps", 0)
        env.step(np.full(3, 2))
        np.add.at(counts, (np.arange(3), np.array(env.get_attr("state"))), 1)
    for i in range(3):
        assert env.models[i] is models[i]
        assert chi_square_pvalue(counts[i], models[i].transition[1, 2]) > 1e-4
