"""cmdp_from_toy_text / model_from_toy_text: gymnasium's toy-text env.P as a structural model in one call."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from cfb_sb3 import TabularModel, cmdp_from_toy_text, model_from_toy_text, plan_optimal_policy, sense_confounder

ENVS: dict[str, tuple[str, dict[str, Any], dict[str, Any]]] = {
    # name: (env id, make kwargs, cmdp kwargs)
    "frozen-lake": ("FrozenLake-v1", {}, {}),
    "frozen-lake-8x8-deterministic": ("FrozenLake8x8-v1", {"is_slippery": False}, {}),
    "cliff-walking-slippery": ("CliffWalking-v1", {"is_slippery": True}, {"horizon": 100}),
    "taxi-rainy": ("Taxi-v4", {"is_rainy": True}, {}),  # action-dependent outcome lists: 0.8 / 0.1 / 0.1 and 1
}


def make(name: str) -> gym.Env:
    env_id, kwargs, _ = ENVS[name]
    return gym.make(env_id, **kwargs)


def table_of(env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
    """T and R written out from env.P by hand: the reference."""
    base: Any = env.unwrapped
    P = base.P
    n_s, n_x = len(P), len(P[0])
    T, R = np.zeros((n_s, n_x, n_s)), np.zeros((n_s, n_x))
    for s in range(n_s):
        for a in range(n_x):
            for p, s2, r, _ in P[s][a]:
                T[s, a, s2] += p
                R[s, a] += p * r
    return T, R


@pytest.mark.parametrize("name", ENVS)
def test_the_model_is_env_P_exactly(name: str) -> None:
    env = make(name)
    cmdp = cmdp_from_toy_text(env, **ENVS[name][2])
    model = model_from_toy_text(env, **ENVS[name][2])
    T_ref, R_ref = table_of(env)
    live = ~cmdp.terminal
    T, R = cmdp.interventional()
    np.testing.assert_allclose(T[live], T_ref[live], atol=1e-12)
    np.testing.assert_allclose(R[live], R_ref[live], atol=1e-12)
    assert isinstance(model, TabularModel)
    np.testing.assert_allclose(model.transition, T, atol=0)
    base: Any = env.unwrapped
    np.testing.assert_allclose(model.initial, np.asarray(base.initial_state_distrib))
    assert np.all(T[cmdp.terminal][:, :, cmdp.terminal].sum(-1) == 1.0)  # terminal states absorb
    np.testing.assert_allclose(cmdp.wind_probs.sum(1), 1.0)


@pytest.mark.parametrize(
    ("name", "terminal", "reward_range", "horizon", "n_confounders"),
    [
        ("frozen-lake", [5, 7, 11, 12, 15], (0.0, 1.0), 100, 3),
        ("cliff-walking-slippery", [47], (-100.0, -1.0), 100, 3),
        ("frozen-lake-8x8-deterministic", None, (0.0, 1.0), 200, 1),
    ],
)
def test_terminal_states_range_and_horizon(name, terminal, reward_range, horizon, n_confounders) -> None:
    cmdp = cmdp_from_toy_text(make(name), **ENVS[name][2])
    if terminal is not None:
        assert np.flatnonzero(cmdp.terminal).tolist() == terminal
    assert cmdp.reward_range == reward_range
    assert cmdp.horizon == horizon
    assert cmdp.n_confounders == n_confounders


def test_planning_and_exact_evaluation_give_the_known_optimum() -> None:
    cmdp = cmdp_from_toy_text(make("frozen-lake"))
    model = model_from_toy_text(make("frozen-lake"))
    policy = plan_optimal_policy(model.transition, model.reward, 100, 0.99)
    assert cmdp.evaluate(policy, gamma=1.0) == pytest.approx(0.7401649, abs=1e-6)


@pytest.mark.parametrize("name", ["frozen-lake", "cliff-walking-slippery", "taxi-rainy"])
def test_sensed_confounder_predicts_gymnasiums_step_without_changing_it(name: str) -> None:
    env, twin = make(name), make(name)
    cmdp = cmdp_from_toy_text(env, **ENVS[name][2])
    rng = np.random.default_rng(0)
    state, _ = env.reset(seed=3)
    twin.reset(seed=3)
    steps = 0
    for _ in range(400):
        u = sense_confounder(env)
        action = int(rng.integers(cmdp.n_actions))
        nxt, reward, terminated, truncated, _ = env.step(action)
        twin_nxt, *_ = twin.step(action)  # the same seed and actions, never sensed
        assert nxt == twin_nxt == cmdp.next_state[state, action, u]
        assert reward == cmdp.reward_fn[state, action, u]
        assert bool(terminated) == bool(cmdp.terminal[nxt])
        steps += 1
        if terminated or truncated:
            state, _ = env.reset()
            twin.reset()
        else:
            state = int(nxt)
    assert steps == 400


def test_errors_name_what_is_wrong() -> None:
    with pytest.raises(ValueError, match=r"CliffWalking-v1 has no time limit .*pass horizon="):
        cmdp_from_toy_text(gym.make("CliffWalking-v1"))
    with pytest.raises(ValueError, match="CartPoleEnv has no transition table P: expected a gymnasium toy-text env"):
        cmdp_from_toy_text(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match=r"reward_range \(0.0, 0.5\) must contain every reward of env.P"):
        cmdp_from_toy_text(make("frozen-lake"), reward_range=(0.0, 0.5))
    with pytest.raises(ValueError, match=r"fickle_passenger=True changes the destination outside env\.P"):
        cmdp_from_toy_text(gym.make("Taxi-v4", fickle_passenger=True))
    with pytest.raises(ValueError, match="horizon must be a positive integer, got 0"):
        cmdp_from_toy_text(make("frozen-lake"), horizon=0)


class _Table:
    """A hand-made toy-text table: state 0 steps into state 1 once as terminal, once not."""

    def __init__(self, consistent: bool) -> None:
        self.P = {
            0: {0: [(0.5, 1, 1.0, True), (0.5, 0, 0.0, False)], 1: [(1.0, 1, 1.0, consistent)]},
            1: {0: [(1.0, 1, 0.0, True)], 1: [(1.0, 1, 0.0, True)]},
        }
        self.initial_state_distrib = np.array([1.0, 0.0])


def test_a_state_that_ends_the_episode_only_sometimes_is_an_error() -> None:
    cmdp = cmdp_from_toy_text(_Table(consistent=True), horizon=5)
    assert cmdp.terminal.tolist() == [False, True]
    with pytest.raises(ValueError, match=r"env.P\[0\]\[1\] enters state 1 with terminated=False"):
        cmdp_from_toy_text(_Table(consistent=False), horizon=5)
