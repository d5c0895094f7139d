"""The sparse path (cfb_sb3.identification.sparse, sparse draws, SparseTabularModel): on the Windy tasks it gives the
bounds, mean and naive models, exact values and draw distribution of the dense path, and keeps the truth inside."""

from __future__ import annotations

from functools import cache

import gymnasium as gym
import numpy as np
import pytest
import scipy.sparse as sp

import cfb_sb3  # noqa: F401  (registers the envs)
from cfb_sb3.core.cmdp import TabularModel, plan_optimal_policy
from cfb_sb3.common.evaluation import hitting_probability, policy_entropy, policy_value
from cfb_sb3.identification.bounds import (
    bounds_from_statistics,
    exact_statistics,
    manski_bounds,
    statistics_from_data,
)
from cfb_sb3.posterior.sampler import NaiveModel, PosteriorSampler, SparseNaiveModel
from cfb_sb3.tabular_envs.posterior_env import PosteriorCMDPEnv
from cfb_sb3.identification.sparse import SparseBounds, sparse_statistics, sparse_statistics_from_data
from cfb_sb3.core.sparse_model import SparseTabularModel
from cfb_sb3.tabular_envs.posterior_vec_env import PosteriorVecEnv
from cfb_sb3.tabular_envs.tabular_vec_env import TabularVecEnv
from windy_minigrid import ENV_IDS


@cache
def windy(env_id: str):
    env = gym.make(env_id).unwrapped
    return env.to_cmdp(), env.successor_support()


@cache
def frame(env_id: str, n_episodes: int = 300):
    from cfb_sb3.data import sample_demonstrations

    return sample_demonstrations(windy(env_id)[0], n_episodes, seed=7).to_dataframe()


def both_statistics(env_id: str, source: str):
    cmdp, _ = windy(env_id)
    if source == "exact":
        dense = exact_statistics(cmdp)
        return dense, sparse_statistics(dense)
    args = (frame(env_id), cmdp.n_states, cmdp.n_actions, cmdp.reward_range)
    return statistics_from_data(*args), sparse_statistics_from_data(*args)


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_sparse_statistics_from_data_are_the_dense_ones(env_id: str) -> None:
    dense, sparse = both_statistics(env_id, "data")
    back = sparse.to_dense()
    for field in ("p_x", "p_next", "r", "landing_reward", "landing_seen", "visited", "terminal", "initial", "counts"):
        np.testing.assert_array_equal(getattr(back, field), getattr(dense, field), err_msg=field)
    assert sparse.indices.size == int((dense.p_next > 0).sum())  # memory: the observed cells only


BOUND_CASES = [
    (env_id, source, support, reward_model, kind)
    for env_id in sorted(ENV_IDS)
    for source in ("exact", "data")
    for support in ("local", "observed")
    for reward_model in ("potential", "transition", "manski")
    for kind in ("manski", "weak")
]


@pytest.mark.parametrize(("env_id", "source", "support", "reward_model", "kind"), BOUND_CASES)
def test_sparse_bounds_are_the_dense_bounds(env_id: str, source: str, support: str, reward_model: str, kind: str) -> None:
    cmdp, local = windy(env_id)
    dense_stats, sparse_stats = both_statistics(env_id, source)
    ab = (0.75, 0.75) if kind == "weak" else (None, None)
    sup = local if support == "local" else support
    dense = bounds_from_statistics(dense_stats, support=sup, reward_model=reward_model, alpha=ab[0], beta=ab[1])
    sparse = bounds_from_statistics(sparse_stats, support=sup, reward_model=reward_model, alpha=ab[0], beta=ab[1])
    assert isinstance(sparse, SparseBounds)
    back = sparse.to_dense()
    np.testing.assert_array_equal(back.support, dense.support)
    for field in ("transition_lower", "transition_upper", "reward_lower", "reward_upper", "shrink"):
        np.testing.assert_allclose(getattr(back, field), getattr(dense, field), rtol=0, atol=1e-12, err_msg=field)
    pairs = dense.support.any(1)
    np.testing.assert_array_equal(back.landing_known[pairs], dense.landing_known[pairs])
    np.testing.assert_allclose(back.landing_value[pairs], dense.landing_value[pairs], atol=1e-12)
    # the rows of states the data never left are implicit (every state), except under the potential fit
    assert sparse.vacuous is not None
    assert sparse.nnz + int(sparse.vacuous_rows.sum()) * cmdp.n_states == int(dense.support.sum())
    never_left = ~dense_stats.visited & ~dense_stats.terminal
    implicit = reward_model != "potential" and support == "observed"
    np.testing.assert_array_equal(sparse.vacuous, never_left if implicit else False)
    # the truth (the interventional model of the world) is inside the sparse bounds as it is inside the dense ones
    truth = TabularModel.from_cmdp(cmdp)
    assert dense.contains(truth.transition, truth.reward, atol=1e-9) == sparse.contains(
        SparseTabularModel.from_dense(truth), atol=1e-9
    )


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_truth_inside_sparse_bounds_from_data_up_to_sampling_error(env_id: str) -> None:
    """tests/test_identification.py's finite-data containment on the sparse path: 2,000 demonstrations, every violation
    within 2 / sqrt(n(s)), and the same violations as the dense bounds."""
    cmdp, local = windy(env_id)
    df = frame(env_id, 2000)
    args = (df, cmdp.n_states, cmdp.n_actions, cmdp.reward_range)
    T, R = cmdp.interventional()
    scale = np.sqrt(np.maximum(np.bincount(df["state"], minlength=cmdp.n_states), 1.0))
    violations = []
    for sparse in (False, True):
        b = manski_bounds(*args, support=local, terminal=cmdp.terminal, sparse=sparse)
        d = b.to_dense() if isinstance(b, SparseBounds) else b
        vt = np.maximum(d.transition_lower - T, T - d.transition_upper).max((1, 2)) * scale
        vr = np.maximum(d.reward_lower - R, R - d.reward_upper).max(1) * scale
        violations.append(np.concatenate([vt, vr]))
    np.testing.assert_allclose(violations[1], violations[0], atol=1e-9)
    assert violations[1].max() < 2.0


def test_potential_fit_on_pairs_is_the_dense_fit_and_rejects_alike() -> None:
    dense_stats, sparse_stats = both_statistics("WindyGoToDoor-v0", "data")
    _, local = windy("WindyGoToDoor-v0")
    dense = bounds_from_statistics(dense_stats, support=local, reward_model="potential")
    sparse = bounds_from_statistics(sparse_stats, support=local, reward_model="potential")
    assert dense.potential_fit is not None and sparse.potential_fit is not None
    np.testing.assert_allclose(sparse.potential_fit.potential, dense.potential_fit.potential, atol=1e-9)
    np.testing.assert_array_equal(sparse.potential_fit.component, dense.potential_fit.component)
    c_dense = PosteriorSampler(dense)._completion
    c_sparse = PosteriorSampler(sparse)._completion
    assert c_dense is not None and c_sparse is not None
    np.testing.assert_array_equal(c_sparse.pair_src, c_dense.pair_src)
    np.testing.assert_array_equal(c_sparse.pair_dst, c_dense.pair_dst)
    assert [len(layer[0]) for layer in c_sparse.layers] == [len(layer[0]) for layer in c_dense.layers]
    np.testing.assert_allclose(c_sparse.fill(None), c_dense.fill(None), atol=1e-9, equal_nan=True)
    # with the assumption-free support the rewards of Go-To-Goal reject the potential model, on both paths alike
    dense_stats, sparse_stats = both_statistics("WindyGoToGoal-v0", "exact")
    messages = []
    for stats in (dense_stats, sparse_stats):
        with pytest.raises(ValueError, match="not a potential difference") as err:
            bounds_from_statistics(stats, support="all", reward_model="potential")
        messages.append(str(err.value))
    assert messages[0] == messages[1]


MEAN_CASES = [(r, k, "local") for r in ("potential", "transition", "manski") for k in ("manski", "weak")] + [
    ("transition", "weak", "observed"),  # with states the data never left: implicit rows, uniform over all states
    ("manski", "manski", "observed"),
]


@pytest.mark.parametrize(("reward_model", "kind", "support"), MEAN_CASES)
def test_sparse_mean_model_naive_model_and_exact_values_are_the_dense_ones(reward_model: str, kind: str, support: str) -> None:
    env_id = "WindyGoToGoal-v0"
    cmdp, local = windy(env_id)
    ab = (0.75, 0.75) if kind == "weak" else (None, None)
    args = (frame(env_id), cmdp.n_states, cmdp.n_actions, cmdp.reward_range)
    sup = local if support == "local" else support
    dense = manski_bounds(*args, support=sup, reward_model=reward_model, sparse=False)
    sparse = manski_bounds(*args, support=sup, reward_model=reward_model, sparse=True)
    assert sparse.vacuous.any() == (support == "observed")  # type: ignore[union-attr]
    if kind == "weak":
        dense = bounds_from_statistics(dense.statistics, support=sup, reward_model=reward_model, alpha=ab[0], beta=ab[1])
        sparse = bounds_from_statistics(sparse.statistics, support=sup, reward_model=reward_model, alpha=ab[0], beta=ab[1])
    m_dense = PosteriorSampler(dense, unseen_reward="lower").mean_model()
    m_sparse = PosteriorSampler(sparse, unseen_reward="lower").mean_model()
    assert isinstance(m_sparse, SparseTabularModel)
    back = m_sparse.to_dense()
    np.testing.assert_allclose(back.transition, m_dense.transition, atol=1e-12)
    np.testing.assert_allclose(back.reward, m_dense.reward, atol=1e-12)
    H, gamma = int(cmdp.horizon), 0.99
    pi = plan_optimal_policy(m_dense.transition, m_dense.reward, H, gamma)
    pi_sparse = m_sparse.plan(H, gamma)
    if support == "local":
        np.testing.assert_array_equal(pi_sparse, pi)
    else:  # rows of equal actions (a state never left): ties, broken by rounding; both plans are optimal
        assert abs(policy_value(pi_sparse, m_dense, H, gamma) - policy_value(pi, m_dense, H, gamma)) < 1e-9
    for world in (m_sparse, m_dense):
        assert abs(policy_value(pi, world, H, gamma) - policy_value(pi, m_dense, H, gamma)) < 1e-9
    passage = np.asarray(cmdp.passage, dtype=bool)
    assert abs(hitting_probability(pi, m_sparse, passage, H) - hitting_probability(pi, m_dense, passage, H)) < 1e-12
    soft = np.full((cmdp.n_states, cmdp.n_actions), 0.2)
    assert abs(policy_entropy(soft, m_sparse, H) - policy_entropy(soft, m_dense, H)) < 1e-9
    naive_d = NaiveModel.from_dataset(*args, sparse=False)
    naive_s = NaiveModel.from_dataset(*args, sparse=True)
    assert isinstance(naive_s, SparseNaiveModel)
    np.testing.assert_allclose(naive_s.to_dense().transition, naive_d.transition, atol=1e-15)
    np.testing.assert_array_equal(naive_s.reward, naive_d.reward)
    np.testing.assert_array_equal(naive_s.terminal, naive_d.terminal)


def z_scores(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    diff = a.mean(0) - b.mean(0)
    se = np.sqrt(a.var(0, ddof=1) / len(a) + b.var(0, ddof=1) / len(b))
    fixed = se < 1e-9
    assert np.all(np.abs(diff[fixed]) < 1e-9)
    return diff[~fixed] / se[~fixed]


@pytest.mark.parametrize(
    ("reward_model", "finite_sample", "support"),
    [
        ("potential", False, "local"),
        ("transition", True, "local"),
        ("manski", False, "local"),
        ("transition", False, "observed"),  # the implicit rows of states the data never left, drawn whole
        ("manski", True, "observed"),
    ],
)
def test_sparse_draws_have_the_distribution_of_dense_draws(reward_model: str, finite_sample: bool, support: str) -> None:
    env_id = "WindyPickUpKey-v0"
    cmdp, local = windy(env_id)
    args = (frame(env_id), cmdp.n_states, cmdp.n_actions, cmdp.reward_range)
    sup = local if support == "local" else support
    dense = manski_bounds(*args, support=sup, reward_model=reward_model, sparse=False)
    sparse = manski_bounds(*args, support=sup, reward_model=reward_model, sparse=True)
    n = 300
    d_sampler = PosteriorSampler(dense, seed=0, finite_sample=finite_sample)
    s_sampler = PosteriorSampler(sparse, seed=1, finite_sample=finite_sample)
    d_draws = [d_sampler.sample() for _ in range(n)]
    s_draws = [s_sampler.sample() for _ in range(n)]
    for m in s_draws[:3]:
        assert isinstance(m, SparseTabularModel)
        assert finite_sample or sparse.contains(m)
        np.testing.assert_allclose(np.add.reduceat(m.probs, m.indptr[:-1]), 1.0, atol=1e-12)
    sup = dense.support
    T_d = np.stack([m.transition[sup] for m in d_draws])
    T_s = np.stack([m.to_dense().transition[sup] for m in s_draws])
    R_d = np.stack([m.reward.ravel() for m in d_draws])
    R_s = np.stack([m.reward.ravel() for m in s_draws])
    zs = [z_scores(T_s, T_d), z_scores(T_s**2, T_d**2), z_scores(R_s, R_d), z_scores(R_s**2, R_d**2)]
    if reward_model != "manski":  # landing rewards where the misaligned mass can go (g(s, s') ~ U[a, b] if unseen)
        landing = sup & (dense.misaligned[..., None] > 0)
        G_d = np.stack([m.transition_reward[landing] for m in d_draws])  # type: ignore[index]
        G_s = np.stack([m.to_dense().transition_reward[landing] for m in s_draws])  # type: ignore[index]
        zs += [z_scores(G_s, G_d), z_scores(G_s**2, G_d**2)]
    for z in zs:
        assert np.abs(z).max(initial=0.0) < 5.5 and (z.size == 0 or np.mean(z**2) < 2.0)


def test_sparse_worlds_in_the_envs_and_bad_input() -> None:
    env_id = "WindyPickUpKey-v0"
    cmdp, local = windy(env_id)
    args = (frame(env_id), cmdp.n_states, cmdp.n_actions, cmdp.reward_range)
    sparse = manski_bounds(*args, support=local, reward_model="potential", sparse=True)
    sampler = PosteriorSampler(sparse, seed=0)
    model = sampler.sample()
    # TabularVecEnv steps a sparse world as its rows say
    env = TabularVecEnv(model, 64, seed=0, obs_table=np.eye(cmdp.n_states, dtype=np.float32), max_steps=5)
    env.reset()
    dense = model.to_dense()
    state, action = int(np.argmax(sparse.misaligned.max(1))), 0
    counts = np.zeros(cmdp.n_states)
    for _ in range(100):
        env.set_attr("state", state)
        env.set_attr("elapsed_steps", 0)
        obs, _, dones, infos = env.step(np.full(64, action))
        for i in np.flatnonzero(dones):
            obs[i] = infos[i]["terminal_observation"]
        np.add.at(counts, obs.argmax(1), 1)
    probs = dense.transition[state, action]
    assert counts[probs == 0].sum() == 0
    expected = probs[probs > 0] * counts.sum()
    assert float(((counts[probs > 0] - expected) ** 2 / expected).sum()) < 3 * max(1, int((probs > 0).sum()))
    # the gym env and the lazily drawing vec env take sparse samplers too
    gym_env = PosteriorCMDPEnv(sampler, obs_table=cmdp.obs_table, max_steps=20, seed=0)
    gym_env.reset()
    for _ in range(30):
        *_, terminated, truncated, _ = gym_env.step(gym_env.action_space.sample())
        if terminated or truncated:
            gym_env.reset()
    venv = PosteriorVecEnv(sampler, 4, obs_tables=cmdp.obs_table, max_steps=20, seed=0, lazy=True)
    venv.reset()
    for a in np.random.default_rng(0).integers(0, 5, (50, 4)):
        venv.step(a)
    assert min(venv.get_attr("n_draws")) >= 1
    # sparse supports as scipy.sparse matrices; bad input named
    n_s, n_x = cmdp.n_states, cmdp.n_actions
    mat = sp.csr_matrix(local.reshape(n_s * n_x, n_s))
    b2 = manski_bounds(*args, support=mat, sparse=True)
    assert b2.nnz == sparse.nnz
    with pytest.raises(ValueError, match="shape"):
        manski_bounds(*args, support=sp.csr_matrix((n_s, n_s)), sparse=True)
    with pytest.raises(ValueError, match="sparse must be"):
        manski_bounds(*args, sparse="yes")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="CausalBounds"):
        PosteriorSampler(object())  # type: ignore[arg-type]


def test_sparse_is_chosen_by_size_by_default() -> None:
    rng = np.random.default_rng(0)
    n_s, n_x, rows = 3000, 5, 20_000
    s = rng.integers(0, n_s, rows)
    df = {
        "task": np.zeros(rows, dtype=int),
        "episode": np.arange(rows) // 20,
        "t": np.arange(rows) % 20,
        "state": s,
        "action": rng.integers(0, n_x, rows),
        "reward": rng.uniform(-1, 1, rows),
        "next_state": (s + rng.integers(-3, 4, rows)) % n_s,
        "terminated": np.zeros(rows, dtype=bool),
        "truncated": np.zeros(rows, dtype=bool),
    }
    import pandas as pd

    data = pd.DataFrame(df)
    assert isinstance(manski_bounds(data, n_s, n_x, (-1.0, 1.0)), SparseBounds)  # 3000 * 5 * 3000 > SPARSE_ABOVE
    small = data[data["state"] < 100].assign(next_state=lambda d: d["next_state"] % 100)
    assert not isinstance(manski_bounds(small, 100, n_x, (-1.0, 1.0)), SparseBounds)


def test_states_never_left_keep_memory_proportional_to_the_data() -> None:
    """A generated world of 30,000 states (cfb bench --large): the never-left states' rows over all states would take
    more than MAX_ENTRIES entries; kept implicit, the bounds hold the data's few successors per state, and lazily drawn
    worlds step from those states (landing uniformly over all states on the first step)."""
    from cfb_sb3.benchmarks.large import N_ACTIONS, binary_obs, generate_demonstrations
    from cfb_sb3.identification.sparse import MAX_ENTRIES

    n_s = 30_000
    df = generate_demonstrations(n_s, 150_000, seed=1)
    bounds = manski_bounds(df, n_s, N_ACTIONS, (-1.0, 1.0), support="observed", sparse=True)
    assert isinstance(bounds, SparseBounds) and bounds.vacuous is not None
    n_vac = int(bounds.vacuous.sum())
    assert n_vac * N_ACTIONS * n_s > MAX_ENTRIES  # what the explicit rows would have needed
    assert bounds.nnz < 20 * n_s * N_ACTIONS
    np.testing.assert_array_equal(bounds.reward_lower[bounds.vacuous], -1.0)
    np.testing.assert_array_equal(bounds.reward_upper[bounds.vacuous], 1.0)
    sampler = PosteriorSampler(bounds, seed=0)
    with pytest.raises(ValueError, match="never left"):
        sampler.sample()
    env = PosteriorVecEnv(sampler, 64, obs_tables=binary_obs(n_s), max_steps=50, seed=0, lazy=True)
    env.reset()
    start = np.flatnonzero(bounds.vacuous)[:64]
    env.set_attr("state", 0)
    env._state[: len(start)] = start  # every copy at a never-left state
    env.step(np.zeros(64, dtype=int))
    landed = np.array(env.get_attr("state"))[: len(start)]
    assert len(np.unique(landed)) > 0.9 * len(start)  # spread over the whole state space, not the data's neighbours
    assert np.abs(landed - start).max() > 1_000
    for a in np.random.default_rng(0).integers(0, N_ACTIONS, (200, 64)):
        env.step(a)
