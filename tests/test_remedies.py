"""The remedies on a positive-reward task: slippery FrozenLake 4x4 (rewards in [0, 1]) and a slip-sensing expert.

The expert feels the slip in 70% of its episodes (the "bold" type of :func:`cfb_sb3.default_demonstrator`: it knows
the outcome gymnasium will draw and picks the action that the slip turns into the move it wants), plays the
slip-blind optimum in the other 30%, and acts at random 2% of the time; 2,000 episodes, 3 data seeds.  Every plan
(exact planning on a learner world's mean model, γ = 0.99, 100 steps) is evaluated exactly in gymnasium's own
dynamics (undiscounted: the probability of reaching the goal in 100 steps; optimum 0.740).

Measured (seeds 0 / 1 / 2, true value of the plan): naive 0.047 / 0.020 / 0.043; default bounds 0.708 / 0.500 /
0.730; ``reward_model="manski"`` and ``support="all"`` with the default ``unseen_reward="uniform"`` 0.000 on every
seed (they believe 5.0–7.3 and 1.3–1.6: every unexplained step earns 0.5); the same with ``unseen_reward="lower"``
0.708 / 0.500 / 0.730 and 0.711 / 0.701 / 0.693.
"""

from __future__ import annotations

import warnings
from functools import cache
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from cfb_sb3 import (
    NaiveModel,
    ObservationalDataset,
    PosteriorSampler,
    TabularCMDP,
    cmdp_from_toy_text,
    default_demonstrator,
    evaluate_policy,
    manski_bounds,
    plan_optimal_policy,
    sample_demonstrations,
)
from cfb_sb3.posterior.sampler import UnexplainedRewardWarning

HORIZON, GAMMA = 100, 0.99
SEEDS = (0, 1, 2)
#: learner world -> (manski_bounds keywords, unseen_reward); "pessimistic" marks the settings the docs call so
FALLBACKS: dict[str, tuple[dict[str, Any], str]] = {
    "manski": ({"reward_model": "manski"}, "uniform"),
    "all": ({"support": "all"}, "uniform"),
}
PESSIMISTIC: dict[str, tuple[dict[str, Any], str]] = {
    "manski-lower": ({"reward_model": "manski"}, "lower"),
    "all-lower": ({"support": "all"}, "lower"),
    "all-manski-lower": ({"support": "all", "reward_model": "manski"}, "lower"),
}


@cache
def world() -> TabularCMDP:
    blind = cmdp_from_toy_text(gym.make("FrozenLake-v1"))
    return cmdp_from_toy_text(gym.make("FrozenLake-v1"), behaviour=default_demonstrator(blind).mixture())


@cache
def data(seed: int) -> ObservationalDataset:
    return sample_demonstrations(world(), 2000, seed=seed)


def plan(model: Any) -> np.ndarray:
    return plan_optimal_policy(model.transition, model.reward, HORIZON, GAMMA)


def true_value(policy: np.ndarray) -> float:
    return world().evaluate(policy, gamma=1.0)


def believed_value(policy: np.ndarray, model: Any) -> float:
    return evaluate_policy(policy, model.transition, model.reward, model.initial, HORIZON, 1.0)


def sampler(seed: int, kwargs: dict[str, Any], unseen: str) -> tuple[PosteriorSampler, list[warnings.WarningMessage]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        s = PosteriorSampler(manski_bounds(data(seed), **kwargs), seed=seed, unseen_reward=unseen)
    return s, [w for w in caught if issubclass(w.category, UnexplainedRewardWarning)]


def test_world_is_gymnasiums_frozen_lake() -> None:
    w = world()
    assert (w.n_states, w.n_actions, w.n_confounders) == (16, 4, 3)
    assert w.reward_range == (0.0, 1.0)
    assert w.evaluate(w.optimal_policy(), gamma=1.0) == pytest.approx(0.7401649, abs=1e-6)


@pytest.mark.parametrize("seed", SEEDS)
def test_naive_model_is_fooled(seed: int) -> None:
    naive = NaiveModel.from_dataset(data(seed))
    policy = plan(naive)
    assert believed_value(policy, naive) > 0.9
    assert true_value(policy) < 0.1


@pytest.mark.parametrize("seed", SEEDS)
def test_default_bounds_beat_the_naive_model(seed: int) -> None:
    naive = true_value(plan(NaiveModel.from_dataset(data(seed))))
    default, _ = sampler(seed, {}, "uniform")
    assert true_value(plan(default.mean_model())) >= 0.5 > naive + 0.3


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name", FALLBACKS)
def test_uniform_fallbacks_are_not_pessimistic_and_say_so(seed: int, name: str) -> None:
    """What the docs now say of reward_model="manski" and support="all" with the default unseen_reward: on positive
    rewards their worlds pay for loops, the plan believes far more than the optimum and truly earns nothing, and the
    sampler warns, naming the reward range and the remedy."""
    kwargs, unseen = FALLBACKS[name]
    s, caught = sampler(seed, kwargs, unseen)
    mean = s.mean_model()
    policy = plan(mean)
    assert believed_value(policy, mean) > 1.0
    assert true_value(policy) < 0.01
    assert len(caught) == 1
    message = str(caught[0].message)
    assert "reward_range (0.0, 1.0)" in message and "0.5 per step" in message and "unseen_reward='lower'" in message


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name", PESSIMISTIC)
def test_pessimistic_fallbacks_do_not_lose_to_the_naive_model(seed: int, name: str) -> None:
    """unseen_reward="lower": what the logs cannot explain earns a = 0; no warning; the plan truly earns at least the
    naive plan (here far more) and believes no more than it earns."""
    kwargs, unseen = PESSIMISTIC[name]
    naive = true_value(plan(NaiveModel.from_dataset(data(seed))))
    s, caught = sampler(seed, kwargs, unseen)
    mean = s.mean_model()
    policy = plan(mean)
    true = true_value(policy)
    assert caught == []
    assert true >= naive
    assert true >= 0.45
    assert believed_value(policy, mean) <= true + 1e-9  # pessimistic in fact: it promises less than it delivers


@pytest.mark.parametrize("sparse", [False, True])
def test_manski_lower_is_the_lower_bound_in_every_draw(sparse: bool) -> None:
    bounds = manski_bounds(data(0), reward_model="manski", sparse=sparse)
    s = PosteriorSampler(bounds, seed=0, unseen_reward="lower")
    lower = bounds.reward_lower
    for model in (s.mean_model(), s.sample(), s.sample()):
        dense = model.to_dense() if hasattr(model, "to_dense") else model
        live = ~dense.terminal
        np.testing.assert_allclose(dense.reward[live], np.asarray(lower)[live], atol=1e-12)


def test_manski_lower_lazy_rows_match_eager_draws() -> None:
    bounds = manski_bounds(data(0), reward_model="manski")
    s = PosteriorSampler(bounds, seed=0, unseen_reward="lower")
    rows = s.lazy_rows()
    states = np.arange(bounds.n_states)
    *_, expected = rows.draw_rows(states, np.random.default_rng(1))
    live = ~bounds.statistics.terminal
    np.testing.assert_allclose(expected[live], bounds.reward_lower[live], atol=1e-12)


def test_lower_manski_with_finite_sample_needs_dense_eager_draws() -> None:
    bounds = manski_bounds(data(0), reward_model="manski")
    s = PosteriorSampler(bounds, seed=0, unseen_reward="lower", finite_sample=True)
    r = s.sample().reward
    assert np.all(r <= bounds.reward_upper + 1e-12)
    with pytest.raises(ValueError, match="unseen_reward='lower' with reward_model='manski' and finite_sample=True"):
        s.lazy_rows()


@pytest.mark.parametrize("reward_range", [(-100.0, -1.0), (-1.0, 1.0)])
def test_no_warning_when_the_middle_of_the_range_does_not_pay(reward_range: tuple[float, float]) -> None:
    """CliffWalking's (-100, -1) and the Windy worlds' (-1, 1): an unexplained step earns <= 0 on average."""
    frame = data(0).to_dataframe()
    lo, hi = reward_range
    frame["reward"] = lo + (hi - lo) * frame["reward"]
    d = ObservationalDataset.from_dataframe(frame, n_states=16, n_actions=4, reward_range=reward_range)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnexplainedRewardWarning)
        PosteriorSampler(manski_bounds(d, reward_model="manski"))
        PosteriorSampler(manski_bounds(d, support="all"))
