"""``reward_model="potential"``: identified landing rewards of unseen transitions (cfb_sb3.identification.reward_fit)."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import cfb_sb3  # noqa: F401
from cfb_sb3.core.cmdp import TabularCMDP
from cfb_sb3.data import sample_demonstrations
from cfb_sb3.identification.bounds import bounds_from_statistics, exact_statistics, manski_bounds, statistics_from_data
from cfb_sb3.posterior.sampler import PosteriorSampler
from cfb_sb3.posterior.sources import build_sources
from cfb_sb3.windy.tasks import compile_task, successor_support
from cfb_sb3.identification.reward_fit import fit_potential

FAMILIES = ("WindyPickUpKey-v0", "WindyGoToDoor-v0", "WindyGoToGoal-v0")
SOURCE_TASKS = [(env_id, task) for env_id in FAMILIES for task in range(4)]


def true_landing_reward(cmdp: TabularCMDP) -> np.ndarray:
    """(S, S) ``g(s, s')`` of the structural model (NaN where no transition leads)."""
    n = cmdp.n_states
    g = np.full((n, n), np.nan)
    s = np.broadcast_to(np.arange(n)[:, None, None], cmdp.next_state.shape)
    g[s.ravel(), cmdp.next_state.ravel()] = cmdp.reward_fn.ravel()
    return g


@cache
def windy_case(env_id: str, task: int):
    cmdp = compile_task(env_id, task, domain="source", with_demonstrator=True)
    support = successor_support(env_id, task, domain="source")
    data = sample_demonstrations(cmdp, 2000, 7, task=task, env_id=env_id)
    bounds = manski_bounds(
        data,
        cmdp.n_states,
        cmdp.n_actions,
        cmdp.reward_range,
        support=support,
        reward_model="potential",
        terminal=cmdp.terminal,
    )
    return cmdp, bounds


@pytest.mark.parametrize(("env_id", "task"), SOURCE_TASKS)
def test_fitted_rewards_are_the_true_ones_and_the_truth_is_inside(env_id: str, task: int) -> None:
    cmdp, b = windy_case(env_id, task)
    g_true = true_landing_reward(cmdp)
    fit = b.potential_fit
    assert fit is not None and fit.residual < 1e-6
    predicted, reached = fit.predict()
    check = reached & ~b.landing_seen & ~np.isnan(g_true) & ~cmdp.terminal[:, None]
    assert check.sum() > 100  # the fit identifies many unseen pairs
    np.testing.assert_allclose(predicted[check], g_true[check], atol=1e-6)
    known = b.landing_known & ~np.isnan(g_true) & ~cmdp.terminal[:, None]
    np.testing.assert_allclose(b.landing_value[known], g_true[known], atol=1e-6)
    T, R = cmdp.interventional()
    # finite data: violations within sampling error (as tests/test_identification.py), exact statistics: none
    n_s = np.maximum(b.statistics.counts.sum((1, 2)), 1.0)
    vt = np.maximum(b.transition_lower - T, T - b.transition_upper).max((1, 2)) * np.sqrt(n_s)
    vr = np.maximum(b.reward_lower - R, R - b.reward_upper).max(1) * np.sqrt(n_s)
    assert vt.max() < 2.0 and vr.max() < 2.0
    support = successor_support(env_id, task, domain="source")
    exact = bounds_from_statistics(exact_statistics(cmdp), support=support, reward_model="potential")
    assert exact.potential_fit is not None and exact.potential_fit.residual < 1e-6
    assert exact.contains(T, R, atol=1e-6)
    known = exact.landing_known & ~np.isnan(g_true) & ~cmdp.terminal[:, None]
    np.testing.assert_allclose(exact.landing_value[known], g_true[known], atol=1e-6)
    assert fit.split == (env_id != "WindyPickUpKey-v0")  # sub-goal landings need the component split


def test_not_potential_shaped_rewards_get_a_named_error() -> None:
    cmdp, b = windy_case("WindyPickUpKey-v0", 0)
    stats = b.statistics
    g = stats.landing_reward.copy()
    s, s2 = np.argwhere(stats.landing_seen & ~stats.terminal[None, :] & ~np.eye(cmdp.n_states, dtype=bool))[10]
    g[s, s2] += 0.3  # one observed reward that no potential explains
    with pytest.raises(ValueError, match=r"not a potential difference.*'transition'.*'manski'"):
        fit_potential(g, stats.landing_seen, stats.terminal)
    # a tolerance above the disturbance accepts it
    assert fit_potential(g, stats.landing_seen, stats.terminal, tolerance=1.0).residual <= 1.0


def test_step_cost_is_fitted_and_predicts_unseen_reverse_moves() -> None:
    """A corridor 0-1-2-3-4 with −1 per step (and bumping the end wall), goal 4 terminal at +10."""
    n = 5
    seen = np.zeros((n, n), dtype=bool)
    g = np.zeros((n, n))
    for s in range(3):
        seen[s, s + 1], g[s, s + 1] = True, -1.0  # forward moves observed
    seen[0, 0], g[0, 0] = True, -1.0  # a bump: the self-loop identifies c
    seen[3, 4], g[3, 4] = True, 10.0
    terminal = np.array([False, False, False, False, True])
    fit = fit_potential(g, seen, terminal)
    assert fit.step_cost_identified and fit.step_cost == pytest.approx(-1.0)
    pred, reached = fit.predict()
    assert reached[2, 1] and pred[2, 1] == pytest.approx(-1.0)  # c + Φ(1) − Φ(2) with Φ constant
    assert reached[1, 4] and pred[1, 4] == pytest.approx(10.0)  # the terminal landing reward
    # without the self-loop the graph is graded: c is not identified and is reported so
    seen[0, 0] = False
    fit = fit_potential(g, seen, terminal)
    assert not fit.step_cost_identified and fit.step_cost == 0.0


def potential_cmdp(seed: int) -> TabularCMDP:
    """A random confounded CMDP whose rewards are ``c + Φ(s') − Φ(s)`` (plus terminal landing rewards)."""
    rng = np.random.default_rng(seed)
    n_s, n_x, n_u = int(rng.integers(3, 8)), int(rng.integers(2, 4)), int(rng.integers(2, 4))
    nxt = rng.integers(0, n_s, size=(n_s, n_x, n_u))
    phi = rng.uniform(-0.3, 0.3, n_s)
    c = float(rng.uniform(-0.2, 0.0))
    terminal = np.zeros(n_s, dtype=bool)
    terminal[-1] = True
    land = rng.uniform(-1, 1, n_s)
    s_idx = np.broadcast_to(np.arange(n_s)[:, None, None], nxt.shape)
    rew = np.where(terminal[nxt], land[nxt], c + phi[nxt] - phi[s_idx])
    initial = np.zeros(n_s)
    initial[0] = 1.0
    pol = rng.dirichlet(np.full(n_x, 0.7), size=(n_s, n_u))
    return TabularCMDP(rng.dirichlet(np.ones(n_u), size=n_s), nxt, rew, terminal, initial, behaviour=pol, horizon=12,
                       gamma=0.95, reward_range=(-1.0, 1.0))  # fmt: skip


@given(seed=st.integers(0, 2**31 - 1))
@settings(max_examples=40, deadline=None)
def test_truth_inside_potential_bounds_of_random_shaped_cmdps(seed: int) -> None:
    cmdp = potential_cmdp(seed)
    b = bounds_from_statistics(exact_statistics(cmdp), support="all", reward_model="potential")
    T, R = cmdp.interventional()
    assert b.contains(T, R, atol=1e-7)
    g_true = true_landing_reward(cmdp)
    known = b.landing_known & ~np.isnan(g_true) & ~cmdp.terminal[:, None]
    np.testing.assert_allclose(b.landing_value[known], g_true[known], atol=1e-7)


def test_draws_have_no_paying_cycles() -> None:
    """Pairs through states of unknown potential: a move and its reverse sum to 2c in every draw."""
    _, b = windy_case("WindyPickUpKey-v0", 0)
    sampler = PosteriorSampler(b, seed=0)
    comp = sampler._completion
    assert comp is not None and len(comp.pair_src) > 0
    pairs = set(zip(comp.pair_src.tolist(), comp.pair_dst.tolist(), strict=True))
    both = [(s, t) for s, t in pairs if (t, s) in pairs and s < t]
    assert len(both) > 10
    c = b.potential_fit.step_cost
    for _ in range(5):
        draw = sampler.sample()
        g = draw.transition_reward[:, 0, :]
        loops = np.array([g[s, t] + g[t, s] for s, t in both])
        inside = np.array([abs(g[s, t]) < 1 - 1e-9 and abs(g[t, s]) < 1 - 1e-9 for s, t in both])
        np.testing.assert_allclose(loops[inside], 2 * c, atol=1e-9)


# tasks where a never-tried move into a blocked cell has a vacuous row (see test docstring)
VACUOUS = {("WindyPickUpKey-v0", 3): 0.285, ("WindyGoToDoor-v0", 1): 0.747}


@pytest.mark.parametrize(
    ("env_id", "task"),
    [
        pytest.param(*case, marks=pytest.mark.xfail(strict=True, reason=f"never-tried blocked move (gap {VACUOUS[case]})"))
        if case in VACUOUS
        else case
        for case in SOURCE_TASKS
    ],
)
def test_default_causal_mean_model_plans_to_the_wind_blind_optimum(env_id: str, task: int) -> None:
    """Planning on the default ``build_sources(..., variant="causal")`` mean model (2,000 demonstrations).

    Within 0.025 of the optimum on 10 of 12 source tasks.  On Pick-Up-Key task 3 and Go-To-Door task 1
    the demonstrator never pressed a move into a blocked object cell; the bounds of such an ``(s, x)``
    are vacuous (``p(x | s) = 0``), the mean of ``Dirichlet(1)`` puts ``1/k`` on each of the ``k``
    mechanism successors (a wind could carry the agent diagonally past the object), and the planner walks
    into the object forever: gaps 0.285 and 0.747.  Averaging over draws (Eq. 4) does not remove it either
    (Pick-Up-Key task 3: E_M J_M 1.498 for that policy against 1.488 for the true optimum).
    """
    sources, _ = build_sources(env_id, variant="causal", tasks=[task])
    cmdp = compile_task(env_id, task, domain="source")
    mean = sources[0].mean_model()
    optimum = cmdp.evaluate(cmdp.optimal_policy())
    planned = cmdp.evaluate(cmdp.optimal_policy(mean.transition, mean.reward))
    print(f"{env_id} task {task}: optimum {optimum:.3f}, planned on the causal mean model {planned:.3f}")
    assert planned >= optimum - 0.025


def test_potential_reward_model_bad_input() -> None:
    _, b = windy_case("WindyPickUpKey-v0", 0)
    with pytest.raises(ValueError, match="tolerance must be"):
        fit_potential(b.landing_reward, b.landing_seen, b.terminal, tolerance=-1.0)
    with pytest.raises(ValueError, match="unknown reward_model"):
        bounds_from_statistics(b.statistics, reward_model="potentials")
    with pytest.raises(ValueError, match=r"seen must be"):
        fit_potential(b.landing_reward, b.landing_seen[:3], b.terminal)
    with pytest.raises(ValueError, match="unknown reward_model"):
        build_sources("WindyPickUpKey-v0", reward_model="shaped", tasks=[0])


def test_statistics_from_data_weights_the_fit() -> None:
    """Finite data: the fit is weighted by the landing counts and still exact on deterministic rewards."""
    cmdp, b = windy_case("WindyGoToDoor-v0", 0)
    stats = statistics_from_data(
        sample_demonstrations(cmdp, 300, 3, task=0, env_id="WindyGoToDoor-v0"),
        cmdp.n_states,
        cmdp.n_actions,
        cmdp.reward_range,
        terminal=cmdp.terminal,
    )
    fit = fit_potential(stats.landing_reward, stats.landing_seen, stats.terminal, support=b.support.any(1),
                        weight=stats.counts.sum(1))  # fmt: skip
    assert fit.residual < 1e-6
