"""Partial identification: the true interventional model lies inside the bounds (Eqs. 5–8, 13–14)."""

from __future__ import annotations

from functools import cache

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import cfb_sb3  # noqa: F401
from cfb_sb3.core.cmdp import TabularCMDP
from cfb_sb3.identification.bounds import (
    CausalBounds,
    bounds_from_statistics,
    exact_statistics,
    manski_bounds,
    statistics_from_data,
    weak_confounding_bounds,
)
from cfb_sb3.posterior.sampler import NaiveModel
from windy_minigrid import ENV_IDS

ATOL = 1e-9


# --------------------------------------------------------------------------- random CMDPs
def random_cmdp(seed: int, confounded: bool = True, transition_reward: bool = False, sparse: bool = False) -> TabularCMDP:
    """A small random CMDP whose demonstrator reads ``u`` (or ignores it, ``confounded=False``)."""
    rng = np.random.default_rng(seed)
    n_s, n_x, n_u = int(rng.integers(2, 7)), int(rng.integers(2, 4)), int(rng.integers(2, 4))
    wind = rng.dirichlet(np.ones(n_u), size=n_s)
    nxt = rng.integers(0, n_s, size=(n_s, n_x, n_u))
    if transition_reward:
        g = rng.uniform(-1, 1, size=(n_s, n_s))
        rew = g[np.arange(n_s)[:, None, None], nxt]
    else:
        rew = rng.uniform(-1, 1, size=(n_s, n_x, n_u))
    terminal = np.zeros(n_s, dtype=bool)
    if n_s > 2 and rng.random() < 0.5:
        terminal[-1] = True
    initial = np.zeros(n_s)
    initial[0] = 1.0
    types = []
    for _ in range(int(rng.integers(1, 3))):
        shape = (n_s, n_u if confounded else 1, n_x)
        pol = rng.dirichlet(np.full(n_x, 0.5), size=shape[:2])
        if sparse:  # some actions never taken under some winds
            pol = np.where(rng.random(shape) < 0.4, 0.0, pol + 1e-3)
            pol[..., 0] += 1e-3
            pol /= pol.sum(-1, keepdims=True)
        types.append((float(rng.uniform(0.2, 1.0)), np.broadcast_to(pol, (n_s, n_u, n_x)).copy()))
    return TabularCMDP(wind, nxt, rew, terminal, initial, behaviour=types, horizon=15, gamma=0.95, reward_range=(-1.0, 1.0))


def contained(bounds: CausalBounds, T: np.ndarray, R: np.ndarray | None = None) -> tuple[float, float]:
    """Largest violations ``(transition, reward)`` of the bounds (≤ 0 when contained)."""
    vt = max((bounds.transition_lower - T).max(), (T - bounds.transition_upper).max())
    vr = -np.inf if R is None else max((bounds.reward_lower - R).max(), (R - bounds.reward_upper).max())
    return float(vt), float(vr)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), reward_model=st.sampled_from(["manski", "transition"]))
def test_truth_inside_assumption_free_bounds(seed: int, reward_model: str) -> None:
    cmdp = random_cmdp(seed, transition_reward=reward_model == "transition")
    T, R = cmdp.interventional()
    b = bounds_from_statistics(exact_statistics(cmdp), support="all", reward_model=reward_model)
    vt, vr = contained(b, T, R)
    assert vt <= ATOL and vr <= ATOL, (vt, vr)
    # Eq. (5)-(6): the interval width is exactly the misaligned mass on the support of non-terminal rows
    live = ~cmdp.terminal
    width = (b.transition_upper - b.transition_lower)[live]
    np.testing.assert_allclose(width.max(-1), np.minimum(b.misaligned[live], 1.0), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), sparse=st.booleans())
def test_observed_support_contains_truth_iff_true_successors_observed(seed: int, sparse: bool) -> None:
    """``support="observed"`` is a domain assumption: it holds exactly when every successor that ``(s, x)``
    can reach was seen from ``s`` under some action; then the truth is inside, otherwise it is not."""
    cmdp = random_cmdp(seed, transition_reward=True, sparse=sparse)
    T, R = cmdp.interventional()
    stats = exact_statistics(cmdp)
    b = bounds_from_statistics(stats, support="observed", reward_model="transition")
    seen_from_s = stats.observed_successors.any(1)  # (S, S)
    live = stats.visited & seen_from_s.any(1)
    assumption = bool(np.all(~(T[live] > 0) | seen_from_s[live][:, None, :]))
    vt, vr = contained(b, T, R)
    print(f"seed={seed} sparse={sparse} assumption={assumption} violation={vt:.3g}")
    assert (vt <= ATOL) == assumption
    if assumption:
        assert vr <= ATOL
    # with an ε-exploring demonstrator (no zeros) the assumption always holds
    if not sparse:
        assert assumption


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_naive_model_is_exact_without_confounding(seed: int) -> None:
    cmdp = random_cmdp(seed, confounded=False)
    T, R = cmdp.interventional()
    stats = exact_statistics(cmdp)
    naive = NaiveModel.from_statistics(stats)
    seen = stats.p_x > 0
    np.testing.assert_allclose(naive.transition[seen], T[seen], atol=ATOL)
    np.testing.assert_allclose(naive.reward[seen], R[seen], atol=ATOL)
    np.testing.assert_allclose(naive.transition.sum(-1), 1.0, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_naive_model_is_biased_under_confounding_but_truth_stays_bounded(seed: int) -> None:
    """Under confounding the plug-in conditional is generally *not* the truth, yet the truth is bounded."""
    cmdp = random_cmdp(seed, confounded=True)
    T, R = cmdp.interventional()
    stats = exact_statistics(cmdp)
    b = bounds_from_statistics(stats, support="all", reward_model="manski")
    vt, vr = contained(b, T, R)
    assert vt <= ATOL and vr <= ATOL
    naive = NaiveModel.from_statistics(stats)
    seen = stats.p_x > 0
    naive_in = np.all((naive.transition >= b.transition_lower - ATOL) & (naive.transition <= b.transition_upper + ATOL), -1)
    assert np.all(naive_in[seen])


# --------------------------------------------------------------------------- windy families
@cache
def windy(env_id: str, task: int = 0, confounding: str = "strong"):
    env = gym.make(env_id, task=task, confounding=confounding).unwrapped
    return env.to_cmdp(), env.successor_support()


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
@pytest.mark.parametrize("task", range(4))
@pytest.mark.parametrize("reward_model", ["transition", "manski"])
def test_windy_truth_inside_exact_bounds(env_id: str, task: int, reward_model: str) -> None:
    cmdp, support = windy(env_id, task)
    T, R = cmdp.interventional()
    b = bounds_from_statistics(exact_statistics(cmdp), support=support, reward_model=reward_model)
    vt, vr = contained(b, T, R)
    assert vt <= ATOL and vr <= ATOL, (vt, vr)
    # the local support is a real restriction: far fewer successors than "all"
    assert b.support.sum() < 0.1 * b.support.size
    # the landing-reward model is tighter than Eqs. (7)-(8)
    if reward_model == "transition":
        bm = bounds_from_statistics(exact_statistics(cmdp), support=support, reward_model="manski")
        assert (b.reward_upper - b.reward_lower).sum() < 0.8 * (bm.reward_upper - bm.reward_lower).sum()


@cache
def windy_dataset(env_id: str, task: int = 0, n_episodes: int = 2000) -> pd.DataFrame:
    from cfb_sb3.data import sample_demonstrations

    cmdp, _ = windy(env_id, task)
    return sample_demonstrations(cmdp, n_episodes, seed=123 + task, task=task).to_dataframe()


@pytest.mark.parametrize("task", range(4))
@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_windy_truth_inside_bounds_from_finite_data(env_id: str, task: int) -> None:
    """From 2,000 demonstrations: every violation is within 2 / sqrt(n(s)) of sampling error."""
    cmdp, support = windy(env_id, task)
    df = windy_dataset(env_id, task)
    T, R = cmdp.interventional()
    b = manski_bounds(df, cmdp.n_states, cmdp.n_actions, cmdp.reward_range, support=support, terminal=cmdp.terminal)
    n_s = np.bincount(df["state"], minlength=cmdp.n_states).astype(float)
    scale = np.sqrt(np.maximum(n_s, 1.0))
    vt = np.maximum(b.transition_lower - T, T - b.transition_upper).max((1, 2)) * scale
    vr = np.maximum(b.reward_lower - R, R - b.reward_upper).max(1) * scale
    print(f"{env_id}: rows={len(df)} max scaled violation T={vt.max():.3f} R={vr.max():.3f} (tolerance 2)")
    assert vt.max() < 2.0 and vr.max() < 2.0
    # the observed terminal states are exactly the reachable terminal states the data entered
    stats = statistics_from_data(df, cmdp.n_states, cmdp.n_actions, cmdp.reward_range)
    entered = np.zeros(cmdp.n_states, dtype=bool)
    entered[df.loc[df["terminated"], "next_state"].to_numpy()] = True
    np.testing.assert_array_equal(stats.terminal, entered)
    assert np.all(cmdp.terminal[entered])


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_weak_confounding_bounds_are_tighter_and_valid_under_weak_confounding(env_id: str) -> None:
    # the smallest round α = β under which the weak worlds (no wind .9 in the passages) satisfy the
    # weak-confounding assumption with the default demonstrator (ε = 0.02); the strong worlds violate it
    alpha = beta = 0.9
    widths = {}
    for confounding in ("strong", "weak"):
        cmdp, support = windy(env_id, 0, confounding)
        T, _ = cmdp.interventional()
        stats = exact_statistics(cmdp)
        bm = bounds_from_statistics(stats, support=support)
        bw = weak_confounding_bounds(stats, cmdp.n_states, cmdp.n_actions, cmdp.reward_range, alpha, beta, support=support)
        assert np.all(bw.transition_lower >= bm.transition_lower - ATOL) and np.all(
            bw.transition_upper <= bm.transition_upper + ATOL
        )
        assert np.all(bw.reward_lower >= bm.reward_lower - ATOL) and np.all(bw.reward_upper <= bm.reward_upper + ATOL)
        wt = (bw.transition_upper - bw.transition_lower).sum() / (bm.transition_upper - bm.transition_lower).sum()
        wr = (bw.reward_upper - bw.reward_lower).sum() / (bm.reward_upper - bm.reward_lower).sum()
        widths[confounding] = (wt, wr)
        assert wt < 0.95 and wr < 0.97
        vt, _ = contained(bw, T)
        print(f"{env_id} {confounding}: weak/Manski width T={wt:.3f} R={wr:.3f}; violation {vt:.3f}")
        # the weak assumption (α = β = .9) holds for the weak worlds and fails for the strong ones
        assert (vt <= ATOL) == (confounding == "weak")


# --------------------------------------------------------------------------- bad input
def tiny_frame(**overrides) -> pd.DataFrame:
    df = pd.DataFrame(
        {
            "task": [0, 0, 0],
            "episode": [0, 0, 0],
            "t": [0, 1, 2],
            "state": [0, 1, 2],
            "action": [1, 0, 1],
            "reward": [0.0, 0.5, 1.0],
            "next_state": [1, 2, 3],
            "terminated": [False, False, True],
            "truncated": [False, False, False],
        }
    )
    for k, v in overrides.items():
        df[k] = v
    return df


def test_tiny_dataset_statistics() -> None:
    b = manski_bounds(tiny_frame(), 4, 2, (-1.0, 1.0))
    assert b.terminal.tolist() == [False, False, False, True]
    assert b.p_x[0].tolist() == [0.0, 1.0] and b.initial.tolist() == [1.0, 0.0, 0.0, 0.0]
    # terminal state 3 absorbing with zero reward; the unseen action 0 in state 0 has vacuous bounds
    assert b.transition_lower[3, :, 3].tolist() == [1.0, 1.0] and b.reward_upper[3].tolist() == [0.0, 0.0]
    assert b.transition_upper[0, 0].max() == 1.0 and b.transition_lower[0, 0].max() == 0.0
    assert b.transition_lower[0, 1, 1] == 1.0  # seen action, no misaligned mass: point-identified
    # state 0's "observed" support is what was seen from it under any action
    assert b.support[0, 0].tolist() == [False, True, False, False]


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"state": [0, 1, 7]}, "'state' has value 7"),
        ({"action": [0, -1, 1]}, "'action' has value -1"),
        ({"next_state": [1, 2, 4]}, "'next_state' has value 4"),
        ({"reward": [0.0, 2.5, 1.0]}, "reward 2.5 lies outside"),
        ({"reward": [0.0, np.nan, 1.0]}, "'reward' contains NaN"),
        ({"state": [0.0, np.nan, 2.0]}, "'state' contains NaN"),
        ({"task": [0, 1, 1]}, "several tasks"),
    ],
)
def test_bad_data_raises(overrides: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        manski_bounds(tiny_frame(**overrides), 4, 2, (-1.0, 1.0))


def test_bad_arguments_raise() -> None:
    with pytest.raises(ValueError, match="empty"):
        manski_bounds(tiny_frame().iloc[:0], 4, 2, (-1.0, 1.0))
    with pytest.raises(ValueError, match="missing the columns"):
        manski_bounds(tiny_frame().drop(columns="reward"), 4, 2, (-1.0, 1.0))
    with pytest.raises(ValueError, match=r"support array must have shape \(S, X, S\)"):
        manski_bounds(tiny_frame(), 4, 2, (-1.0, 1.0), support=np.ones((4, 2, 3), dtype=bool))
    with pytest.raises(ValueError, match="unknown support"):
        manski_bounds(tiny_frame(), 4, 2, (-1.0, 1.0), support="nearby")
    with pytest.raises(ValueError, match="support='local' needs"):
        manski_bounds(tiny_frame(), 4, 2, (-1.0, 1.0), support="local")
    with pytest.raises(ValueError, match="unknown reward_model"):
        manski_bounds(tiny_frame(), 4, 2, (-1.0, 1.0), reward_model="linear")
    with pytest.raises(ValueError, match="reward_range"):
        manski_bounds(tiny_frame(), 4, 2, (1.0, -1.0))
    with pytest.raises(ValueError, match="n_states"):
        manski_bounds(tiny_frame(), 0, 2, (-1.0, 1.0))
    with pytest.raises(ValueError, match="alpha must be"):
        weak_confounding_bounds(tiny_frame(), 4, 2, (-1.0, 1.0), alpha=-0.1, beta=0.1)
    with pytest.raises(ValueError, match="DataFrame"):
        manski_bounds([1, 2, 3], 4, 2, (-1.0, 1.0))


def test_observational_dataset_object_and_its_metadata() -> None:
    from cfb_sb3.data import sample_demonstrations

    cmdp, support = windy("WindyPickUpKey-v0")
    ds = sample_demonstrations(cmdp, 50, seed=1)
    from_object = manski_bounds(ds, support=support)  # sizes and reward range from the metadata
    from_frame = manski_bounds(ds.to_dataframe(), cmdp.n_states, cmdp.n_actions, cmdp.reward_range, support=support)
    np.testing.assert_array_equal(from_object.transition_upper, from_frame.transition_upper)
    np.testing.assert_array_equal(from_object.reward_lower, from_frame.reward_lower)
    with pytest.raises(ValueError, match="n_states is required"):
        manski_bounds(ds.to_dataframe())
    with pytest.raises(ValueError, match="needs both alpha and beta"):
        weak_confounding_bounds(ds)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_weak_bounds_contain_truth_when_the_assumption_holds(seed: int) -> None:
    """Eq. (13): with α, β the truth's actual deviation ``max |q − p(·|x,s)|``, the truth is inside; the bounds
    are never wider than Manski's, and strictly narrower somewhere unless the deviation is maximal."""
    cmdp = random_cmdp(seed)
    T, _ = cmdp.interventional()
    stats = exact_statistics(cmdp)
    seen = (stats.p_x > 0) & (stats.misaligned > 1e-12)
    if not seen.any():
        return
    q = (T - stats.joint) / np.where(seen, stats.misaligned, 1.0)[..., None]  # the misaligned counterfactual
    dev = (q - stats.p_next)[seen]
    alpha, beta = max(float(-dev.min()), 0.0), max(float(dev.max()), 0.0)
    bw = bounds_from_statistics(stats, support="all", reward_model="manski", alpha=alpha, beta=beta)
    bm = bounds_from_statistics(stats, support="all", reward_model="manski")
    vt, _ = contained(bw, T)
    assert vt <= 1e-9
    assert np.all(bw.transition_lower >= bm.transition_lower - ATOL) and np.all(
        bw.transition_upper <= bm.transition_upper + ATOL
    )
    if alpha < 0.5 and beta < 0.5:
        assert (bw.transition_upper - bw.transition_lower).sum() < (bm.transition_upper - bm.transition_lower).sum()


def test_support_local_names_the_geometry() -> None:
    """``support="local"`` with ``local_support=`` is the same as passing the array itself."""
    cmdp, support = windy("WindyPickUpKey-v0")
    df = windy_dataset("WindyPickUpKey-v0")
    by_name = manski_bounds(df, cmdp.n_states, cmdp.n_actions, cmdp.reward_range, support="local", local_support=support)
    by_array = manski_bounds(df, cmdp.n_states, cmdp.n_actions, cmdp.reward_range, support=support)
    np.testing.assert_array_equal(by_name.transition_upper, by_array.transition_upper)
    np.testing.assert_array_equal(by_name.support, by_array.support)
    weak = weak_confounding_bounds(
        df, cmdp.n_states, cmdp.n_actions, cmdp.reward_range, 0.9, 0.9, support="local", local_support=support
    )
    assert weak.support.sum() == by_array.support.sum()
