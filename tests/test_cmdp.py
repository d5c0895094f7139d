"""Exact answers from the tabular core on models small enough to solve by hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from cfb_sb3.core.cmdp import TabularCMDP, TabularModel, evaluate_policy, evaluate_policy_torch


def two_state_bandit(p_wind: float = 0.5) -> TabularCMDP:
    """State 0 decides; state 1 is terminal.  Action 1 pays +1 without wind, -1 with it; action 0 pays 0.

    The behaviour takes action 1 exactly when there is no wind: confounded.
    """
    wind = np.array([[p_wind, 1 - p_wind], [0.5, 0.5]])  # u=0 wind, u=1 calm
    nxt = np.ones((2, 2, 2), dtype=int)
    rew = np.zeros((2, 2, 2))
    rew[0, 1] = [-1.0, 1.0]
    behaviour = np.zeros((2, 2, 2))
    behaviour[:, 0, 0] = 1.0  # wind: action 0
    behaviour[:, 1, 1] = 1.0  # calm: action 1
    return TabularCMDP(wind, nxt, rew, np.array([False, True]), np.array([1.0, 0.0]), behaviour, horizon=3, gamma=0.9)


def test_interventional_and_observational_bandit() -> None:
    m = two_state_bandit(0.7)
    T, R = m.interventional()
    assert np.allclose(T[0, :, 1], 1.0) and np.allclose(T[1, :, 1], 1.0)
    assert R[0, 1] == pytest.approx(0.7 * -1 + 0.3 * 1)  # Eq. (1): E_u f_Y
    p_x, p_next, r = m.observational()
    assert p_x[0] == pytest.approx([0.7, 0.3])
    assert r[0, 1] == pytest.approx(1.0)  # the demonstrator only plays 1 when it pays
    assert np.all(p_x[1] == 0) and np.all(p_next[1] == 0)  # terminal: no decisions
    # the wind-blind optimum plays 0 (value 0); planning on the observational reward plays 1
    assert m.optimal_policy()[0].argmax() == 0
    assert m.evaluate(m.optimal_policy()) == pytest.approx(0.0)
    naive_R = np.where(p_x > 0, r, 0.0)
    assert m.optimal_policy(T, naive_R)[0].argmax() == 1
    assert m.evaluate(m.optimal_policy(T, naive_R)) == pytest.approx(-0.4)


def test_confounded_optimum_senses_the_wind() -> None:
    m = two_state_bandit(0.7)
    pol = m.optimal_confounded_policy()
    assert pol[0, 0].argmax() == 0 and pol[0, 1].argmax() == 1


def chain(n: int = 4, p: float = 0.8) -> TabularModel:
    """Move right with probability p (else stay); the last state is terminal; reward 1 on arrival."""
    T = np.zeros((n, 1, n))
    R = np.zeros((n, 1))
    for s in range(n - 1):
        T[s, 0, s + 1], T[s, 0, s] = p, 1 - p
        if s == n - 2:
            R[s, 0] = p
    T[n - 1, 0, n - 1] = 1
    init = np.eye(n)[0]
    return TabularModel(T, R, np.eye(n, dtype=bool)[n - 1], init)


@pytest.mark.parametrize("horizon", [3, 4, 6])
def test_finite_horizon_value_of_a_chain(horizon: int) -> None:
    m = chain(4, 0.8)
    pi = np.ones((4, 1))
    # arrival at step k (1-indexed) needs 3 successes in k trials, last one at k
    from math import comb

    exact = sum(comb(k - 1, 2) * 0.8**3 * 0.2 ** (k - 3) * 0.9 ** (k - 1) for k in range(3, horizon + 1))
    assert evaluate_policy(pi, m.transition, m.reward, m.initial, horizon, 0.9) == pytest.approx(exact)


def test_torch_evaluation_matches_numpy_and_differentiates() -> None:
    rng = np.random.default_rng(0)
    S, X, H = 4, 3, 5
    T = rng.dirichlet(np.ones(S), size=(S, X))
    R = rng.normal(size=(S, X))
    init = rng.dirichlet(np.ones(S))
    logits = th.tensor(rng.normal(size=(S, X)), requires_grad=True)
    pi = th.softmax(logits, -1)
    J = evaluate_policy_torch(pi, th.tensor(T), th.tensor(R), th.tensor(init), H, 0.95)
    assert J.item() == pytest.approx(evaluate_policy(pi.detach().numpy(), T, R, init, H, 0.95))
    (grad,) = th.autograd.grad(J, logits)
    eps = 1e-6
    bump = logits.detach().clone()
    bump[1, 2] += eps
    J2 = evaluate_policy(th.softmax(bump, -1).numpy(), T, R, init, H, 0.95)
    assert (J2 - J.item()) / eps == pytest.approx(grad[1, 2].item(), rel=1e-4)


def test_terminal_states_are_absorbing_with_zero_reward() -> None:
    m = two_state_bandit()
    T, R = m.interventional()
    assert np.allclose(T[1, :, 1], 1.0) and np.all(R[1] == 0)


def test_time_dependent_optimum_is_at_least_the_stationary() -> None:
    rng = np.random.default_rng(1)
    S, X, U = 5, 3, 2
    m = TabularCMDP(
        rng.dirichlet(np.ones(U), size=S),
        rng.integers(0, S, size=(S, X, U)),
        rng.normal(size=(S, X, U)),
        np.zeros(S, bool),
        np.eye(S)[0],
        horizon=6,
        gamma=0.9,
    )
    stat = m.evaluate(m.optimal_policy())
    full = m.evaluate(m.optimal_policy(stationary=False))
    assert full >= stat - 1e-12
    for _ in range(20):  # no random deterministic policy beats the finite-horizon optimum
        assert m.evaluate(rng.integers(0, X, size=S)) <= full + 1e-12


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"wind_probs": np.ones((2, 3))}, "wind_probs"),
        ({"initial": np.array([0.5, 0.4])}, "initial"),
        ({"horizon": 0}, "horizon"),
        ({"gamma": 1.5}, "gamma"),
    ],
)
def test_bad_models_raise(kwargs: dict, message: str) -> None:
    base = dict(
        wind_probs=np.full((2, 2), 0.5),
        next_state=np.zeros((2, 2, 2), dtype=int),
        reward_fn=np.zeros((2, 2, 2)),
        terminal=np.zeros(2, bool),
        initial=np.array([1.0, 0.0]),
    )
    base.update(kwargs)
    with pytest.raises(ValueError, match=message):
        TabularCMDP(**base)
