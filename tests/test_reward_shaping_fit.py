"""``reward_model="potential"`` on the shaping people write: landing-step and γ-discounted shaping, step costs.

Generated worlds (random graphs with two terminal states: a goal and a lava cell) pay
``g(s, s') = c + γ Φ(s') − Φ(s)`` on non-terminal landings and, on a terminal landing, a landing value that
is flat or carries the shaping of its step; the fit must reproduce every observed reward, predict every
pair it reaches exactly, choose the right form per terminal state, and give a mean model that plans to
the optimum.  The Windy families (flat landings) must fit as before; rewards of neither form must not.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from cfb_sb3 import (
    PosteriorSampler,
    compile_task,
    evaluate_policy,
    exact_statistics,
    manski_bounds,
    plan_optimal_policy,
)
from cfb_sb3.core.cmdp import TabularCMDP
from cfb_sb3.data import sample_demonstrations
from cfb_sb3.identification.bounds import statistics_from_data
from cfb_sb3.identification.reward_fit import (
    PotentialFit,
    discount_from_metadata,
    fit_potential,
    fit_potential_pairs,
)
from cfb_sb3.identification.sparse import SparseBounds, sparse_statistics
from cfb_sb3.windy.tasks import successor_support

FAMILIES = ("WindyPickUpKey-v0", "WindyGoToDoor-v0", "WindyGoToGoal-v0")
TOL = 1e-9

#: design -> (shaping discount γ, is each terminal's landing shaped: (goal, lava), potential Φ ≢ 0)
DESIGNS = {
    "landing-step": (1.0, (True, True), True),
    "landing-step-mixed": (1.0, (True, False), True),
    "discounted-0.9": (0.9, (True, False), True),
    "discounted-0.99": (0.99, (False, True), True),
    "discounted-landing-0.9": (0.9, (True, True), True),
    "step-cost": (1.0, (False, False), False),
}
SEEDS = range(6)


def true_landing_reward(cmdp: TabularCMDP) -> np.ndarray:
    """(S, S) ``g(s, s')`` of the structural model (NaN where no transition leads)."""
    n = cmdp.n_states
    g = np.full((n, n), np.nan)
    s = np.broadcast_to(np.arange(n)[:, None, None], cmdp.next_state.shape)
    g[s.ravel(), cmdp.next_state.ravel()] = cmdp.reward_fn.ravel()
    return g


@cache
def shaped_world(design: str, seed: int, n_u: int) -> TabularCMDP:
    """A random graph world of ``design`` whose demonstrator never takes some actions (their landings unseen).

    Resampled until each terminal state is entered from two observed sources (so the data decide its form),
    some true pair is never observed (so the fit has something to predict) and the observed moves between
    live states connect them all (one piece: every landing is identified).
    """
    gamma, shaped_terminal, with_phi = DESIGNS[design]
    rng = np.random.default_rng(1000 * seed + n_u)
    for _ in range(1000):
        n_s, n_x = int(rng.integers(8, 13)), 3
        terminal = np.zeros(n_s, dtype=bool)
        terminal[-2:] = True
        nxt = rng.integers(0, n_s, size=(n_s, n_x, n_u))
        nxt[terminal] = np.arange(n_s)[terminal, None, None]
        taken = np.ones((n_s, n_x), dtype=bool)
        skip = np.flatnonzero(rng.random(n_s) < 0.6)
        taken[skip, rng.integers(0, n_x, len(skip))] = False
        pol = rng.dirichlet(np.ones(n_x), size=(n_s, n_u)) * taken[:, None, :]
        pol /= pol.sum(-1, keepdims=True)
        live = ~terminal
        observed = np.zeros((n_s, n_s), dtype=bool)
        for s, x, u in np.argwhere(taken[:, :, None] & live[:, None, None] & np.ones(n_u, dtype=bool)):
            observed[s, nxt[s, x, u]] = True
        possible = np.zeros((n_s, n_s), dtype=bool)
        for s, x, u in np.argwhere(live[:, None, None] & np.ones((n_x, n_u), dtype=bool)):
            possible[s, nxt[s, x, u]] = True
        inner = observed & live[:, None] & live[None, :]
        _, pieces = connected_components(sp.csr_matrix(inner), directed=False)
        if (observed[:, terminal].sum(0) >= 2).all() and (possible & ~observed).any() and len(set(pieces[live])) == 1:
            break
    else:  # pragma: no cover - the generator always finds one
        raise RuntimeError(f"no world for {design} seed {seed}")
    phi = rng.uniform(-0.5, 0.5, n_s) if with_phi else np.zeros(n_s)
    c = -0.05
    land = np.zeros(n_s)
    land[-2:] = (1.0, -1.0)  # goal, lava
    shaped = np.zeros(n_s, dtype=bool)
    shaped[-2:] = shaped_terminal
    s_idx = np.broadcast_to(np.arange(n_s)[:, None, None], nxt.shape)
    shaping = c + gamma * phi[nxt] - phi[s_idx]
    rew = np.where(terminal[nxt], land[nxt] + np.where(shaped[nxt], shaping, 0.0), shaping)
    rew[terminal] = 0.0
    initial = live / live.sum()
    wind = rng.dirichlet(np.ones(n_u), size=n_s)
    return TabularCMDP(wind, nxt, rew, terminal, initial, behaviour=pol, horizon=25, gamma=gamma if gamma < 1 else 0.95)


def local_support(cmdp: TabularCMDP) -> np.ndarray:
    """(S, X, S) the successors each move can reach (the domain's geometry)."""
    n_s, n_x, _ = cmdp.next_state.shape
    sup = np.zeros((n_s, n_x, n_s), dtype=bool)
    s, x, _ = np.indices(cmdp.next_state.shape)
    sup[s.ravel(), x.ravel(), cmdp.next_state.ravel()] = True
    return sup


def check_fit(fit: PotentialFit, seen: np.ndarray, cmdp: TabularCMDP) -> tuple[float, float, int]:
    """Residual ≤ TOL and every reached true pair exact; returns ``(residual, max error, unseen pairs reached)``."""
    assert fit.residual <= TOL
    predicted, reached = fit.predict()
    g_true = true_landing_reward(cmdp)
    check = reached & ~np.isnan(g_true) & ~cmdp.terminal[:, None]
    error = float(np.abs(predicted[check] - g_true[check]).max())
    assert error <= TOL
    return fit.residual, error, int((check & ~seen).sum())


def bounds_of(cmdp: TabularCMDP, gamma: float, sparse: bool = False):
    stats = exact_statistics(cmdp)
    data = sparse_statistics(stats) if sparse else stats
    return manski_bounds(data, support=local_support(cmdp), reward_model="potential", reward_discount=gamma)


@pytest.mark.parametrize("n_u", [1, 2])
@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("design", sorted(DESIGNS))
def test_generated_shaping_fits_exactly_and_chooses_each_terminal_form(design: str, seed: int, n_u: int) -> None:
    gamma, shaped_terminal, _ = DESIGNS[design]
    cmdp = shaped_world(design, seed, n_u)
    b = bounds_of(cmdp, gamma)
    fit = b.potential_fit
    assert fit is not None and fit.discount == gamma
    _, _, predicted_unseen = check_fit(fit, b.landing_seen, cmdp)
    assert predicted_unseen > 0  # the fit identifies pairs the data never showed
    # the form of each terminal landing, as the data decide it (Φ ≡ 0: the flat form is the same)
    if design != "step-cost":
        np.testing.assert_array_equal(fit.landing_shaped[-2:], shaped_terminal)
    g_true = true_landing_reward(cmdp)
    known = b.landing_known & ~np.isnan(g_true) & ~cmdp.terminal[:, None]
    np.testing.assert_allclose(b.landing_value[known], g_true[known], atol=TOL, rtol=0)
    T, R = cmdp.interventional()
    assert b.contains(T, R, atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("design", sorted(DESIGNS))
def test_mean_model_of_the_bounds_plans_to_the_optimum(design: str, seed: int) -> None:
    """Deterministic worlds (no confounding, the local support one successor per move): the mean model is the
    truth wherever the landing reward is identified, and the fit identifies every untaken move's landing."""
    cmdp = shaped_world(design, seed, 1)
    b = bounds_of(cmdp, DESIGNS[design][0])
    mean = PosteriorSampler(b).mean_model()
    T, R = cmdp.interventional()
    np.testing.assert_allclose(mean.transition, T, atol=1e-12)
    np.testing.assert_allclose(mean.reward, R, atol=TOL, rtol=0)  # untaken moves: the fitted landing reward
    h, gam = cmdp.horizon, cmdp.gamma
    optimum = evaluate_policy(plan_optimal_policy(T, R, h, gam), T, R, cmdp.initial, h, gam)
    planned = evaluate_policy(plan_optimal_policy(mean.transition, mean.reward, h, gam), T, R, cmdp.initial, h, gam)
    assert planned >= optimum - 1e-9
    # the same world under the uniform [a, b] of unseen pairs does not identify the untaken moves' rewards
    naive = PosteriorSampler(manski_bounds(exact_statistics(cmdp), support=local_support(cmdp))).mean_model()
    assert np.abs(naive.reward - R).max() > 1e-3


@pytest.mark.parametrize("design", ["landing-step", "discounted-0.9", "discounted-landing-0.9"])
def test_sparse_path_fits_as_the_dense_one(design: str) -> None:
    cmdp = shaped_world(design, 0, 2)
    gamma = DESIGNS[design][0]
    dense, sparse = bounds_of(cmdp, gamma), bounds_of(cmdp, gamma, sparse=True)
    assert isinstance(sparse, SparseBounds)
    back = sparse.to_dense()
    np.testing.assert_array_equal(back.landing_known, dense.landing_known)
    np.testing.assert_allclose(back.landing_value, dense.landing_value, atol=1e-9)
    stats = exact_statistics(cmdp)
    src, dst = np.nonzero(stats.landing_seen)
    pairs = fit_potential_pairs(cmdp.n_states, src, dst, stats.landing_reward[src, dst], stats.terminal, discount=gamma)
    full = fit_potential(stats.landing_reward, stats.landing_seen, stats.terminal, discount=gamma)
    ps, pd = np.nonzero(np.ones((cmdp.n_states, cmdp.n_states), dtype=bool))
    g_pairs, r_pairs = pairs.predict_pairs(ps, pd)
    g_full, r_full = full.predict()
    np.testing.assert_array_equal(r_pairs, r_full.ravel())
    np.testing.assert_allclose(np.where(r_pairs, g_pairs, 0.0), g_full.ravel(), atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_rewards_of_neither_form_get_the_named_error(seed: int) -> None:
    cmdp = shaped_world("landing-step", seed, 2)
    stats = exact_statistics(cmdp)
    rng = np.random.default_rng(seed)
    g = np.where(stats.landing_seen, rng.uniform(-1, 1, stats.landing_seen.shape), 0.0)
    for discount in (None, 0.9, (1.0, 0.99)):
        with pytest.raises(ValueError, match=r"not a potential difference.*'transition'.*'manski'"):
            fit_potential(g, stats.landing_seen, stats.terminal, discount=discount)
    # discounted shaping is not undiscounted shaping: the wrong γ is rejected too
    other = exact_statistics(shaped_world("discounted-0.9", seed, 2))
    with pytest.raises(ValueError, match="not a potential difference"):
        fit_potential(other.landing_reward, other.landing_seen, other.terminal)
    with pytest.raises(ValueError, match="not a potential difference"):
        fit_potential(other.landing_reward, other.landing_seen, other.terminal, discount=0.5)


def test_the_discount_comes_from_the_data_metadata() -> None:
    cmdp = shaped_world("discounted-0.9", 1, 1)
    args = (cmdp.n_states, cmdp.n_actions, cmdp.reward_range)
    data = sample_demonstrations(cmdp, 400, 3, extra={"gamma": 0.9})
    assert discount_from_metadata(data) == (1.0, 0.9)
    b = manski_bounds(data, *args, support=local_support(cmdp), reward_model="potential", terminal=cmdp.terminal)
    assert b.potential_fit is not None and b.potential_fit.discount == 0.9
    check_fit(b.potential_fit, b.landing_seen, cmdp)
    plain = sample_demonstrations(cmdp, 400, 3)
    assert discount_from_metadata(plain) is None
    with pytest.raises(ValueError, match=r"not a potential difference .*gamma in \{1\}"):
        manski_bounds(plain, *args, support=local_support(cmdp), reward_model="potential", terminal=cmdp.terminal)
    # an argument overrides the metadata
    b = manski_bounds(plain, *args, support=local_support(cmdp), reward_model="potential", terminal=cmdp.terminal,
                      reward_discount=0.9)  # fmt: skip
    assert b.potential_fit is not None and b.potential_fit.discount == 0.9


@pytest.mark.parametrize("bad", [0.0, -0.5, 1.5, float("nan"), "x", ()])
def test_bad_discounts_are_named(bad) -> None:
    stats = exact_statistics(shaped_world("landing-step", 0, 1))
    with pytest.raises(ValueError, match="discount must"):
        fit_potential(stats.landing_reward, stats.landing_seen, stats.terminal, discount=bad)


def test_an_ambiguous_terminal_follows_the_decided_ones() -> None:
    """A corridor 0-1-2-3 (goal 4 entered from 3 only, lava 5 from 1 and 2): the lava's shaping is visible, the
    goal's is not (one source); it follows the lava and is predicted shaped from the unseen source 2."""
    phi = np.array([0.0, 0.1, 0.3, 0.6, 0.0, 0.0])
    c = -0.05
    n = 6
    terminal = np.array([False, False, False, False, True, True])
    seen = np.zeros((n, n), dtype=bool)
    g = np.zeros((n, n))
    for s, t in [(0, 1), (1, 2), (2, 3), (1, 0), (2, 1), (3, 2), (0, 0)]:
        seen[s, t], g[s, t] = True, c + phi[t] - phi[s]
    for s, t, value in [(3, 4, 1.0), (1, 5, -1.0), (2, 5, -1.0)]:
        seen[s, t], g[s, t] = True, value + c - phi[s]
    fit = fit_potential(g, seen, terminal)
    assert fit.landing_shaped[4] and fit.landing_shaped[5]
    pred, reached = fit.predict()
    assert reached[2, 4] and pred[2, 4] == pytest.approx(1.0 + c - phi[2], abs=TOL)
    # a lava paid flat beside it (two sources, one reward): the goal stays flat, the default
    g[1, 5] = g[2, 5] = -1.0
    fit = fit_potential(g, seen, terminal)
    assert not fit.landing_shaped[4] and not fit.landing_shaped[5]
    pred, reached = fit.predict()
    assert reached[2, 4] and pred[2, 4] == pytest.approx(g[3, 4], abs=TOL)


def test_a_discounted_tree_predicts_only_pairs_one_level_apart() -> None:
    """γ < 1 on pairs without a cycle: ``Φ ∝ γ^(−d)`` stays free, so only ``d(t) = d(s) + 1`` pairs are identified;
    a self-loop pins ``Φ`` and then every pair is."""
    gamma, c = 0.9, -0.05
    phi = np.array([0.2, -0.1, 0.4, 0.3, 0.0])
    n = 5
    terminal = np.zeros(n, dtype=bool)
    truth = c + gamma * phi[None, :] - phi[:, None]
    seen = np.zeros((n, n), dtype=bool)
    seen[0, 1] = seen[2, 1] = seen[2, 3] = True  # levels d(0) = d(2) = 0, d(1) = d(3) = 1
    g = np.where(seen, truth, 0.0)
    fit = fit_potential(g, seen, terminal, discount=gamma)
    pred, reached = fit.predict()
    assert reached[0, 3] and pred[0, 3] == pytest.approx(truth[0, 3], abs=TOL)  # one level apart, never observed
    assert not reached[0, 2] and not reached[1, 0] and not reached[0, 0]
    assert fit.step_cost == 0.0 and not fit.step_cost_identified  # c is a shift of Φ
    seen[3, 3] = True  # a self-loop: (γ − 1) Φ(3) is observed, Φ is pinned
    fit = fit_potential(np.where(seen, truth, 0.0), seen, terminal, discount=gamma)
    pred, reached = fit.predict()
    live = np.array([True, True, True, True, False])
    pinned = live[:, None] & live[None, :]
    assert reached[pinned].all()
    np.testing.assert_allclose(pred[pinned], truth[pinned], atol=TOL)


def test_progress_into_another_component_may_carry_the_shaping_too() -> None:
    """Components {0, 1, 4} and {2, 3} (one-way moves between them, progress): entering 2 or 3 pays a bonus plus
    the step's shaping; the split fit makes both landings shaped and predicts the unseen progress move 0 -> 2."""
    phi = np.array([0.0, 0.1, 0.3, 0.5, 0.2])
    c, bonus = -0.05, {2: 0.4, 3: 0.7}
    n = 5
    terminal = np.zeros(n, dtype=bool)
    seen = np.zeros((n, n), dtype=bool)
    g = np.zeros((n, n))
    for s, t in [(0, 1), (1, 0), (0, 4), (4, 0), (0, 0), (2, 3), (3, 2)]:
        seen[s, t], g[s, t] = True, c + phi[t] - phi[s]
    for s, t in [(1, 2), (4, 2), (1, 3)]:
        seen[s, t], g[s, t] = True, bonus[t] + c + phi[t] - phi[s]
    support = seen.copy()
    support[0, 2] = True
    fit = fit_potential(g, seen, terminal, support=support)
    assert fit.split and fit.landing_shaped[2] and fit.landing_shaped[3]
    pred, reached = fit.predict()
    assert reached[0, 2] and pred[0, 2] == pytest.approx(bonus[2] + c + phi[2] - phi[0], abs=TOL)
    g[4, 2] += 0.03  # arrivals in 2 of neither form
    with pytest.raises(ValueError, match=r"not a potential difference.*\(s=\d, s'=\d\)"):
        fit_potential(g, seen, terminal, support=support)


@cache
def windy_exact(env_id: str, task: int):
    cmdp = compile_task(env_id, task, domain="source", with_demonstrator=True)
    support = successor_support(env_id, task, domain="source")
    return cmdp, manski_bounds(exact_statistics(cmdp), support=support, reward_model="potential")


@pytest.mark.parametrize("task", range(4))
@pytest.mark.parametrize("env_id", FAMILIES)
def test_windy_flat_landings_fit_exactly_as_before(env_id: str, task: int) -> None:
    cmdp, b = windy_exact(env_id, task)
    fit = b.potential_fit
    assert fit is not None and fit.discount == 1.0
    check_fit(fit, b.landing_seen, cmdp)
    assert not fit.landing_shaped.any()  # flat landings stay flat
    assert fit.split == (env_id != "WindyPickUpKey-v0")
    # the exact statistics observe every pair; 1,000 demonstrations leave hundreds unseen, the fit predicts them
    data = sample_demonstrations(cmdp, 1000, task, task=task, env_id=env_id)
    stats = statistics_from_data(data, cmdp.n_states, cmdp.n_actions, cmdp.reward_range, terminal=cmdp.terminal)
    support = successor_support(env_id, task, domain="source").any(1)
    assert stats.counts is not None
    fit = fit_potential(
        stats.landing_reward, stats.landing_seen, stats.terminal, support=np.asarray(support), weight=stats.counts.sum(1)
    )
    _, _, predicted_unseen = check_fit(fit, stats.landing_seen, cmdp)
    assert predicted_unseen > 200
    assert not fit.landing_shaped.any()
