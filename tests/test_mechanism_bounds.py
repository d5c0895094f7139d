"""Known-mechanism identification (``bounds="mechanism"``, :mod:`cfb_sb3.mechanism`): the truth inside the identified
set, exact rows for every action, planning on the mean model, the width of a non-injective set, named errors."""

from __future__ import annotations

import functools

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import linprog

from cfb_sb3 import (
    TabularCMDP,
    compile_task,
    evaluate_policy,
    exact_statistics,
    plan_optimal_policy,
    sample_demonstrations,
    statistics_from_data,
)
from cfb_sb3.posterior.mechanism import MechanismBounds, mechanism_bounds, mechanism_table

ENV_IDS = ("WindyPickUpKey-v0", "WindyGoToDoor-v0", "WindyGoToGoal-v0")
SOURCE_TASKS = [(env_id, task) for env_id in ENV_IDS for task in range(4)]


@functools.lru_cache(maxsize=16)
def exact_case(env_id: str, task: int) -> tuple[TabularCMDP, MechanismBounds]:
    cmdp = compile_task(env_id, task, domain="source", with_demonstrator=True)
    return cmdp, mechanism_bounds(exact_statistics(cmdp), cmdp, reward_model="potential", seed=0)


def planning_gap(cmdp: TabularCMDP, model) -> float:
    """Wind-blind optimum minus the true value of the policy planned on ``model``."""
    H, g = int(cmdp.horizon), float(cmdp.gamma)
    T, R = cmdp.interventional()
    optimum = evaluate_policy(plan_optimal_policy(T, R, H, g), T, R, cmdp.initial, H, g)
    planned = evaluate_policy(plan_optimal_policy(model.transition, model.reward, H, g), T, R, cmdp.initial, H, g)
    return optimum - planned


# --------------------------------------------------------------------------- small structural models
def small_cmdp(seed: int, injective: bool, n_s: int = 4, n_x: int = 3, n_u: int = 4) -> TabularCMDP:
    """A random confounded model: the behaviour reads ``u``; ``f`` injective in ``u`` or with collisions."""
    rng = np.random.default_rng(seed)
    s, x, u = np.indices((n_s, n_x, n_u))
    if injective:
        nxt = (s + x + u) % n_s  # n_u <= n_s: a bijection of u for every (s, x)
    else:
        nxt = np.where(u < 2, (s + x) % n_s, (s + x + u) % n_s)  # u = 0 and u = 1 collide under every action
    rew = rng.uniform(-1, 1, size=(n_s, n_x, n_u))
    pol = rng.dirichlet(np.full(n_x, 0.5), size=(n_s, n_u))  # P(x | s, u): confounded
    initial = np.full(n_s, 1.0 / n_s)
    return TabularCMDP(rng.dirichlet(np.ones(n_u), size=n_s), nxt, rew, np.zeros(n_s, dtype=bool), initial,
                       behaviour=pol, horizon=6, gamma=0.9, reward_range=(-1.0, 1.0))  # fmt: skip


def lp_extreme(stats_joint: np.ndarray, f: np.ndarray, weights: np.ndarray, sign: float) -> float:
    """``sign * max`` of ``Σ_{x,u} weights[x, u] J(x, u)`` over ``J ≥ 0`` matching (M1) in one state, by an LP
    written independently of the module (all actions, untried ones with mass 0)."""
    n_x, n_u = f.shape
    rows, rhs = [], []
    for x in range(n_x):
        for t in np.unique(f[x]):
            row = np.zeros((n_x, n_u))
            row[x] = f[x] == t
            rows.append(row.ravel())
            rhs.append(stats_joint[x, t])
    res = linprog(-sign * weights.ravel(), A_eq=np.array(rows), b_eq=np.array(rhs), bounds=(0, None), method="highs")
    assert res.status == 0, res.message
    return float(-res.fun)


def rng_draws(mb: MechanismBounds, seed: int, n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed + 100)
    return [mb.sample_noise(rng) for _ in range(n)]


# --------------------------------------------------------------------------- (a) the truth inside, every row exact
@pytest.mark.parametrize(("env_id", "task"), SOURCE_TASKS)
def test_true_model_lies_in_the_set_identified_from_the_exact_distribution(env_id: str, task: int) -> None:
    cmdp, mb = exact_case(env_id, task)
    wind = cmdp.wind_probs
    # the true noise law satisfies the constraints (M4) of every state, and the per-u bounds (M5)
    residual = mb.noise_residual(wind)
    assert residual.max() <= 1e-7, f"state {int(residual.argmax())} off by {residual.max()}"
    d = mb.decided
    assert np.all(wind[d] >= mb.noise_lower[d] - 1e-12) and np.all(wind[d] <= mb.noise_upper[d] + 1e-12)
    # (M3) from the true P(u | s) is the true interventional model on every row, tried or not
    T_true = cmdp.interventional()[0]
    np.testing.assert_allclose(mb.transition(wind), T_true, rtol=0, atol=1e-12)
    assert mb.contains(T_true)
    # the constraints have teeth: the uniform noise law (no information) violates them somewhere
    uniform = np.full_like(wind, 1.0 / mb.n_noise)
    assert mb.noise_residual(uniform).max() > 0.5
    assert np.any(uniform[d] < mb.noise_lower[d])
    # a drawn noise law lies in the set, and its model inside the elementwise transition bounds
    draw = mb.sample_noise(np.random.default_rng(1))
    assert mb.contains_noise(draw)
    assert mb.contains(mb.transition(draw))
    print(f"{env_id} task {task}: width max {mb.max_width:.3f}, mean {mb.width[d].mean():.3f} over {int(d.sum())} states")


# --------------------------------------------------------------------------- (b) planning on the mean model
@pytest.mark.parametrize(("env_id", "task"), SOURCE_TASKS)
def test_mean_model_plans_to_the_wind_blind_optimum(env_id: str, task: int) -> None:
    """Exact observational distribution and 2,000 demonstrations (the ``build_sources`` default), reward model
    ``"potential"``: within 0.02 on every source task, Pick-Up-Key task 3 and Go-To-Door task 1 included (the
    Manski default misses those by 0.285 and 0.747: a never-tried move into an object has a vacuous row, while
    under the mechanism every row follows from ``P(u | s)``).  Measured: exact ≤ 0.0074, data ≤ 0.0111."""
    cmdp, mb = exact_case(env_id, task)
    exact_gap = planning_gap(cmdp, mb.mean_model())
    data = sample_demonstrations(cmdp, 2000, task, task=task, env_id=env_id)
    mb_data = mechanism_bounds(data, cmdp, cmdp.n_states, cmdp.n_actions, cmdp.reward_range, reward_model="potential",
                               terminal=cmdp.terminal, finite_sample=True, seed=0)  # fmt: skip
    data_gap = planning_gap(cmdp, mb_data.mean_model())
    print(f"{env_id} task {task}: mean-model gap exact {exact_gap:.4f}, 2,000 demonstrations {data_gap:.4f}")
    assert exact_gap <= 0.02
    assert data_gap <= 0.02


def test_mean_model_is_the_mean_of_the_draws() -> None:
    """``mean_model`` is the expectation of ``sample`` (T is linear in q), and every draw is a proper model."""
    cmdp, mb = exact_case("WindyPickUpKey-v0", 0)
    rng = np.random.default_rng(3)
    draws = [mb.sample(rng) for _ in range(300)]
    Ts = np.stack([m.transition for m in draws])
    se = Ts.std(0) / np.sqrt(len(draws))
    assert np.all(np.abs(Ts.mean(0) - mb.mean_model().transition) <= 5 * se + 1e-12)
    first = draws[0]
    np.testing.assert_allclose(first.transition.sum(-1), 1.0, atol=1e-12)
    term = np.flatnonzero(cmdp.terminal)
    assert np.all(first.transition[term, :, term] == 1.0) and np.all(first.reward[term] == 0.0)
    assert first.transition_reward is not None
    np.testing.assert_allclose(first.reward, np.einsum("sxt,sxt->sx", first.transition, first.transition_reward))
    assert not np.allclose(draws[0].transition, draws[1].transition)  # partly identified: draws differ


# --------------------------------------------------------------------------- (c) width of a non-injective set
@pytest.mark.parametrize("seed", range(4))
def test_non_injective_mechanism_has_a_set_of_positive_width_containing_the_truth(seed: int) -> None:
    cmdp = small_cmdp(seed, injective=False)
    stats = exact_statistics(cmdp)
    mb = mechanism_bounds(stats, cmdp.next_state)
    assert mb.max_width > 0.05
    assert not mb.identified.any()
    assert mb.contains_noise(cmdp.wind_probs)
    np.testing.assert_allclose(mb.transition(cmdp.wind_probs), cmdp.interventional()[0], atol=1e-12)
    assert mb.contains(cmdp.interventional()[0])
    # the closed-form widths (M5) are the LP's max and min over the polytope, for q(u) and for every T entry
    n_s, n_x, n_u = cmdp.next_state.shape
    joint = stats.joint
    for s in range(n_s):
        f = cmdp.next_state[s]
        for u in range(n_u):
            w = np.zeros((n_x, n_u))
            w[:, u] = 1.0
            assert np.isclose(lp_extreme(joint[s], f, w, +1.0), mb.noise_upper[s, u], atol=1e-9)
            assert np.isclose(-lp_extreme(joint[s], f, w, -1.0), mb.noise_lower[s, u], atol=1e-9)
        for x2 in range(n_x):
            for t in range(n_s):
                w = np.broadcast_to(f[x2] == t, (n_x, n_u)).astype(float)  # T(s, x2, t) = Σ_{u: f(s,x2,u)=t} q(u)
                assert np.isclose(lp_extreme(joint[s], f, w, +1.0), mb.transition_upper[s, x2, t], atol=1e-9)
                assert np.isclose(-lp_extreme(joint[s], f, w, -1.0), mb.transition_lower[s, x2, t], atol=1e-9)
    # membership: the supply-demand condition (M8) and the LP agree, inside and outside
    for q in [*rng_draws(mb, seed, 5), *np.random.default_rng(seed).dirichlet(np.ones(n_u), size=(5, n_s))]:
        hall, lp = mb.noise_residual(q, method="hall"), mb.noise_residual(q, method="lp")
        np.testing.assert_array_equal(hall > 1e-7, lp > 1e-7)
    # the draws stay inside and cover most of each coordinate's range
    rng = np.random.default_rng(seed)
    draws = np.stack([mb.sample_noise(rng) for _ in range(2000)])
    for q in draws[:20]:
        assert mb.contains_noise(q)
    assert np.all(draws >= mb.noise_lower - 1e-12) and np.all(draws <= mb.noise_upper + 1e-12)
    spread = draws.max(0) - draws.min(0)
    wide = mb.width > 0.05
    assert np.all(spread[wide] >= 0.5 * mb.width[wide])
    np.testing.assert_allclose(draws.mean(0), mb.mean_noise(), atol=0.02)


def test_a_noise_law_outside_the_set_is_rejected() -> None:
    """Moving mass between two values of ``u`` that no group shares violates (M1): a residual, not containment."""
    cmdp = small_cmdp(0, injective=False)
    mb = mechanism_bounds(exact_statistics(cmdp), cmdp.next_state)
    q = cmdp.wind_probs.copy()
    s = 0
    lower_u = int(np.argmax(mb.noise_lower[s]))  # a u with identified mass (u >= 2: singleton groups)
    other = 0 if lower_u != 0 else 1
    shift = mb.noise_lower[s, lower_u] * 0.5 + 1e-3
    q[s, lower_u] -= shift
    q[s, other] += shift
    assert mb.noise_residual(q)[s] > 1e-3
    assert not mb.contains_noise(q)


def test_injective_mechanism_identifies_the_noise_law_exactly() -> None:
    """``f(s, x, ·)`` injective on the tried actions: ``P(u | s) = Σ_x p(x | s) P(u | s, x)`` exactly, width 0, every
    draw equal to the truth — even when an untried action is not injective."""
    cmdp = small_cmdp(7, injective=True, n_u=3)
    pol = np.asarray(cmdp.behaviour[0][1]).copy()  # type: ignore[index]
    pol[:, :, 2] = 0.0  # action 2 is never tried ...
    pol /= pol.sum(-1, keepdims=True)
    nxt = cmdp.next_state.copy()
    nxt[:, 2, :] = 0  # ... and its f is constant in u
    cmdp = TabularCMDP(cmdp.wind_probs, nxt, cmdp.reward_fn, cmdp.terminal, cmdp.initial, behaviour=pol, horizon=6,
                       gamma=0.9, reward_range=(-1.0, 1.0))  # fmt: skip
    mb = mechanism_bounds(exact_statistics(cmdp), cmdp)
    assert mb.identified.all() and mb.max_width == 0.0
    np.testing.assert_allclose(mb.mean_noise(), cmdp.wind_probs, atol=1e-12)
    np.testing.assert_allclose(mb.sample_noise(np.random.default_rng(0)), cmdp.wind_probs, atol=1e-12)
    np.testing.assert_allclose(mb.mean_model().transition, cmdp.interventional()[0], atol=1e-12)


# --------------------------------------------------------------------------- finite data
def test_finite_sample_draws_carry_the_sampling_spread() -> None:
    """From data, a point-identified noise law is still uncertain: ``finite_sample=True`` draws spread around the
    posterior mean with the counts' posterior spread and cover the truth; ``finite_sample=False`` draws do not move."""
    cmdp = small_cmdp(2, injective=True)
    data = sample_demonstrations(cmdp, 300, 0)
    args = (data, cmdp.next_state, cmdp.n_states, cmdp.n_actions, cmdp.reward_range)
    fixed = mechanism_bounds(*args)
    rng = np.random.default_rng(0)
    np.testing.assert_allclose(fixed.sample_noise(rng), fixed.sample_noise(rng), rtol=0, atol=1e-15)
    spread = mechanism_bounds(*args, finite_sample=True)
    draws = np.stack([spread.sample_noise(rng) for _ in range(2000)])
    sd = draws.std(0)
    assert np.all(sd > 1e-3)
    np.testing.assert_allclose(draws.mean(0), spread.mean_noise(), atol=4 * sd.max() / np.sqrt(2000) + 1e-3)
    z = np.abs(cmdp.wind_probs - draws.mean(0)) / sd
    assert z.max() < 4.5, z
    # with few data the prior keeps a state's wind from collapsing onto the one value seen
    few = sample_demonstrations(cmdp, 1, 0)
    q0 = mechanism_bounds(few, cmdp.next_state, cmdp.n_states, cmdp.n_actions, cmdp.reward_range, prior=0.0)
    q1 = mechanism_bounds(few, cmdp.next_state, cmdp.n_states, cmdp.n_actions, cmdp.reward_range, prior=1.0)
    d = q0.decided
    assert q0.mean_noise()[d].max() > q1.mean_noise()[d].max()
    assert q1.mean_noise()[d].min() > 0.0


# --------------------------------------------------------------------------- (d) a dataset that contradicts f
@pytest.mark.parametrize("sparse", [False, True])
def test_contradicting_dataset_names_the_transition(sparse: bool) -> None:
    cmdp = small_cmdp(1, injective=False, n_u=2)  # f(s, x, ·) = (s + x) % 4 only: one successor per (s, x)
    data = sample_demonstrations(cmdp, 20, 0).to_dataframe()
    row = data.iloc[5]
    s, x = int(row["state"]), int(row["action"])
    bad = (s + x + 2) % cmdp.n_states
    data.loc[data.index[5], "next_state"] = bad
    with pytest.raises(ValueError, match=rf"contradict.*\(s={s}, x={x}, s'={bad}\) was observed \(1 times\)"):
        mechanism_bounds(data, cmdp.next_state, cmdp.n_states, cmdp.n_actions, cmdp.reward_range, sparse=sparse)


def test_contradicting_windy_data_and_declared_mechanism_are_named() -> None:
    """A Windy dataset with a teleport, and exact statistics against a wrong declared ``f``."""
    cmdp = compile_task("WindyPickUpKey-v0", 0, domain="source", with_demonstrator=True)
    df = sample_demonstrations(cmdp, 5, 0, task=0, env_id="WindyPickUpKey-v0").to_dataframe()
    i = df.index[3]
    s, x = int(df.loc[i, "state"]), int(df.loc[i, "action"])
    far = next(t for t in range(cmdp.n_states) if t not in cmdp.next_state[s, x] and not cmdp.terminal[t])
    df.loc[i, "next_state"] = far
    with pytest.raises(ValueError, match=rf"\(s={s}, x={x}, s'={far}\)"):
        mechanism_bounds(df, cmdp, cmdp.n_states, cmdp.n_actions, cmdp.reward_range, terminal=cmdp.terminal)
    stats = exact_statistics(cmdp)
    s0 = int(np.flatnonzero(stats.p_x[:, 0] > 0)[0])
    wrong = cmdp.next_state.copy()
    seen = np.flatnonzero(stats.p_next[s0, 0] > 0)
    wrong[s0, 0, :] = next(t for t in range(cmdp.n_states) if t not in seen)
    with pytest.raises(ValueError, match=rf"\(s={s0}, x=0, s'={int(seen[0])}\)"):
        mechanism_bounds(stats, wrong)


# --------------------------------------------------------------------------- (e) bad inputs
def test_bad_inputs_are_named() -> None:
    cmdp = small_cmdp(0, injective=False)
    stats = exact_statistics(cmdp)
    f = cmdp.next_state
    n_s, n_x, n_u = f.shape
    with pytest.raises(ValueError, match=r"shape \(S, X, U\) with \(S, X\)=\(4, 3\), got \(4, 3\)"):
        mechanism_bounds(stats, f[..., 0])
    with pytest.raises(ValueError, match=r"got \(5, 3, 4\)"):
        mechanism_bounds(stats, np.zeros((5, n_x, n_u), dtype=int))
    out_of_range = f.copy()
    out_of_range[1, 2, 3] = n_s
    with pytest.raises(ValueError, match=r"mechanism\[s=1, x=2, u=3\] = 4 is not a state index in \[0, 4\)"):
        mechanism_bounds(stats, out_of_range)
    negative = f.copy()
    negative[0, 1, 0] = -1
    with pytest.raises(ValueError, match=r"mechanism\[s=0, x=1, u=0\] = -1"):
        mechanism_bounds(stats, negative)
    fractional = f.astype(float)
    fractional[2, 0, 1] = 1.5
    with pytest.raises(ValueError, match=r"mechanism\[s=2, x=0, u=1\] = 1.5 is not an integer"):
        mechanism_bounds(stats, fractional)
    with pytest.raises(ValueError, match="integer state indices, got dtype bool"):
        mechanism_bounds(stats, f > 0)
    with pytest.raises(ValueError, match="needs n_noise"):
        mechanism_bounds(stats, lambda s, x, u: int(f[s, x, u]))
    with pytest.raises(ValueError, match=r"f\(s=0, x=0, u=4\) = 4 is not a state index"):
        mechanism_bounds(stats, lambda s, x, u: u, n_noise=5)
    for bad_n in (0, True, 2.0):
        with pytest.raises(ValueError, match=rf"n_noise must be a positive integer, got {bad_n!r}"):
            mechanism_bounds(stats, f, n_noise=bad_n)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="U=4 noise values, but n_noise=3"):
        mechanism_bounds(stats, f, n_noise=3)
    with pytest.raises(ValueError, match="n_states=4, but n_states=5"):
        mechanism_bounds(stats, f, n_states=5)
    with pytest.raises(ValueError, match="finite_sample=True needs counts"):
        mechanism_bounds(stats, f, finite_sample=True)
    with pytest.raises(ValueError, match="unseen_reward must be 'lower' or 'uniform', got 'mean'"):
        mechanism_bounds(stats, f, unseen_reward="mean")
    with pytest.raises(ValueError, match=r"prior must be a finite number >= 0, got -1\.0"):
        mechanism_bounds(stats, f, prior=-1.0)
    with pytest.raises(ValueError, match="unknown reward_model"):
        mechanism_bounds(stats, f, reward_model="shaped")
    with pytest.raises(ValueError, match="n_states is required"):
        mechanism_bounds(pd.DataFrame(), lambda s, x, u: 0, n_noise=2)
    mb = mechanism_bounds(stats, f)
    with pytest.raises(ValueError, match=r"noise law must have shape \(S, U\)=\(4, 4\), got \(4, 3\)"):
        mb.transition(cmdp.wind_probs[:, :3])
    off = cmdp.wind_probs.copy()
    off[2, 0] += 0.5
    with pytest.raises(ValueError, match="noise law row 2 sums to"):
        mb.contains_noise(off)
    neg = cmdp.wind_probs.copy()
    neg[3] = [1.5, -0.5, 0.0, 0.0]
    with pytest.raises(ValueError, match="noise law row 3 is not a probability vector"):
        mb.noise_residual(neg)
    with pytest.raises(ValueError, match="method must be 'auto', 'hall' or 'lp', got 'exact'"):
        mb.noise_residual(cmdp.wind_probs, method="exact")
    with pytest.raises(ValueError, match=r"transition must have shape \(S, X, S\)"):
        mb.contains(np.zeros((n_s, n_x)))


def test_callable_and_table_mechanisms_agree() -> None:
    cmdp = small_cmdp(5, injective=False)
    f = cmdp.next_state
    table = mechanism_table(lambda s, x, u: int(f[s, x, u]), *f.shape)
    np.testing.assert_array_equal(table, f)
    data = sample_demonstrations(cmdp, 50, 1)
    stats = statistics_from_data(data, cmdp.n_states, cmdp.n_actions, (-1.0, 1.0))
    a = mechanism_bounds(stats, lambda s, x, u: int(f[s, x, u]), n_noise=f.shape[2])
    b = mechanism_bounds(data, cmdp, cmdp.n_states, cmdp.n_actions, cmdp.reward_range)
    np.testing.assert_allclose(a.mean_model().transition, b.mean_model().transition)
    np.testing.assert_allclose(a.width, b.width)
