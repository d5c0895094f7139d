"""The sparse path of the known-mechanism identification (``mechanism_bounds(..., sparse=True)``): the same identified
set, draws and models as the dense path, with rows over the mechanism's image and nothing of size S * X * S (the named
error of contradicting data: tests/test_mechanism_bounds.py, both paths)."""

from __future__ import annotations

import numpy as np
import pytest

from cfb_sb3 import compile_task, evaluate_policy, exact_statistics, plan_optimal_policy, sample_demonstrations
from cfb_sb3.core.sparse_model import SparseTabularModel
from cfb_sb3.identification.sparse import sparse_statistics
from cfb_sb3.posterior.mechanism import MechanismBounds, mechanism_bounds
from cfb_sb3.tabular_envs.posterior_vec_env import PosteriorVecEnv

from tests.test_mechanism_bounds import small_cmdp


def both(source, cmdp, **kw) -> tuple[MechanismBounds, MechanismBounds]:
    """The dense and the sparse identification of the same data."""
    dense = mechanism_bounds(source, cmdp, sparse=False, **kw)
    sparse = mechanism_bounds(source, cmdp, sparse=True, **kw)
    assert not dense.sparse and sparse.sparse
    return dense, sparse


def entries(bounds: MechanismBounds, dense: np.ndarray) -> np.ndarray:
    """The (S, X, S) array's values on the sparse bounds' rows."""
    n_s = bounds.n_states
    rows = np.repeat(np.arange(len(bounds.indptr) - 1), np.diff(bounds.indptr))
    return dense.reshape(-1, n_s)[rows, bounds.indices]


@pytest.mark.parametrize("injective", [True, False])
def test_sparse_and_dense_identify_the_same_set(injective: bool) -> None:
    cmdp = small_cmdp(3, injective=injective)
    data = sample_demonstrations(cmdp, 60, seed=1)
    kw = dict(n_states=cmdp.n_states, n_actions=cmdp.n_actions, reward_range=(-1.0, 1.0), seed=0)
    for finite_sample in (False, True):
        dense, sparse = both(data, cmdp, finite_sample=finite_sample, **kw)
        np.testing.assert_allclose(sparse.noise_lower, dense.noise_lower, atol=1e-12)
        np.testing.assert_allclose(sparse.noise_upper, dense.noise_upper, atol=1e-12)
        # the sparse rows are the image, and the dense bounds vanish off it
        np.testing.assert_allclose(sparse.transition_lower, entries(sparse, dense.transition_lower), atol=1e-12)
        np.testing.assert_allclose(sparse.transition_upper, entries(sparse, dense.transition_upper), atol=1e-12)
        assert dense.transition_upper.sum() == pytest.approx(sparse.transition_upper.sum(), abs=1e-9)
        # the same noise laws from the same generator; the models' transitions agree entry by entry
        q_d, q_s = dense.sample_noise(np.random.default_rng(4)), sparse.sample_noise(np.random.default_rng(4))
        np.testing.assert_allclose(q_s, q_d, atol=1e-12)
        np.testing.assert_allclose(sparse.noise_residual(q_s), dense.noise_residual(q_d), atol=1e-12)
        np.testing.assert_allclose(sparse.noise_residual(q_s, "lp"), dense.noise_residual(q_d, "lp"), atol=1e-9)
        m_d, m_s = dense.mean_model(), sparse.mean_model()
        assert isinstance(m_s, SparseTabularModel)
        full = m_s.to_dense()
        np.testing.assert_allclose(full.transition, m_d.transition, atol=1e-12)
        np.testing.assert_allclose(full.reward, m_d.reward, atol=1e-9)
        draw = sparse.sample(np.random.default_rng(7))
        assert isinstance(draw, SparseTabularModel)
        if not finite_sample:  # (with finite_sample the masses are redrawn first: outside the mean masses' set)
            assert sparse.contains(draw) and dense.contains(draw.to_dense().transition)
        np.testing.assert_allclose(np.bincount(np.repeat(np.arange(len(draw.indptr) - 1), np.diff(draw.indptr)),
                                               weights=draw.probs), 1.0)  # fmt: skip


def test_sparse_exact_statistics_contain_the_truth_and_plan_to_the_optimum() -> None:
    cmdp = compile_task("WindyPickUpKey-v0", 3, domain="source", with_demonstrator=True)
    bounds = mechanism_bounds(sparse_statistics(exact_statistics(cmdp)), cmdp, reward_model="potential", seed=0)
    assert bounds.sparse
    wind = cmdp.wind_probs
    assert bounds.contains_noise(wind)
    T, R = cmdp.interventional()
    truth = bounds.model(wind)  # (M3) from the true noise law: the true interventional model on every row
    assert isinstance(truth, SparseTabularModel)
    np.testing.assert_allclose(truth.to_dense().transition, T, rtol=0, atol=1e-12)
    assert bounds.contains(truth) and bounds.contains(T)
    # planning on the sparse mean model reaches the wind-blind optimum (task 3: its plan uses a move nobody made)
    H, g = int(cmdp.horizon), float(cmdp.gamma)
    mean = bounds.mean_model()
    assert isinstance(mean, SparseTabularModel)
    optimum = evaluate_policy(plan_optimal_policy(T, R, H, g), T, R, cmdp.initial, H, g)
    planned = evaluate_policy(mean.plan(H, g), T, R, cmdp.initial, H, g)
    assert optimum - planned <= 0.02


def test_sparse_draws_drive_the_posterior_vec_env() -> None:
    cmdp = compile_task("WindyGoToDoor-v0", 0, domain="source", with_demonstrator=True)
    data = sample_demonstrations(cmdp, 100, seed=2)
    bounds = mechanism_bounds(data, cmdp, cmdp.n_states, cmdp.n_actions, cmdp.reward_range, reward_model="potential",
                              finite_sample=True, seed=0, sparse=True)  # fmt: skip
    env = PosteriorVecEnv(bounds, 2, obs_tables=np.eye(cmdp.n_states, dtype=np.float32), max_steps=30, seed=0)
    env.reset()
    for _ in range(40):
        _, reward, _, _ = env.step(np.array([0, 2]))
        assert np.all(np.isfinite(reward))
    assert all(isinstance(m, SparseTabularModel) for m in env.models)


def test_sparse_path_scales_to_ten_thousand_states() -> None:
    """A generated ring world of 10,000 states (a dense (S, X, S) array would hold 5e8 entries): the identification
    and its draws stay (S, X, U)-sized."""
    from cfb_sb3.benchmarks.large import MOVES, WINDS, _world, generate_demonstrations

    n_s = 10_000
    data = generate_demonstrations(n_s, 100_000, seed=0)
    s, x, u = np.indices((n_s, len(MOVES), len(WINDS)))
    table = np.where(MOVES[x] == 0, s, (s + MOVES[x] + WINDS[u]) % n_s)  # waiting is calm; a move adds the wind
    bounds = mechanism_bounds(data, table, n_s, len(MOVES), (-1.0, 1.0), finite_sample=True, seed=0)  # by size
    assert bounds.sparse
    draw = bounds.sample(np.random.default_rng(0))
    assert isinstance(draw, SparseTabularModel) and len(draw.probs) <= table.size
    rows = np.repeat(np.arange(len(draw.indptr) - 1), np.diff(draw.indptr))
    np.testing.assert_allclose(np.bincount(rows, weights=draw.probs), 1.0)
    # the wind is read off the moves (a wait shows nothing): where a state has many moves its mean noise law is near
    # the truth
    wind = _world(n_s, 0)[2]
    moves = data[MOVES[data["action"].to_numpy()] != 0]
    n_moves = np.bincount(moves["state"].to_numpy(), minlength=n_s)
    busy = bounds.decided & (n_moves >= 40)
    assert busy.sum() > 100
    assert np.abs(bounds.mean_noise()[busy] - wind[busy]).sum(1).mean() < 0.4


def test_sparse_inputs_are_checked_by_name() -> None:
    from cfb_sb3 import manski_bounds

    cmdp = small_cmdp(2, injective=False)
    data = sample_demonstrations(cmdp, 3, seed=0)
    size = dict(n_states=cmdp.n_states, n_actions=cmdp.n_actions, reward_range=(-1.0, 1.0))
    bounds = mechanism_bounds(data, cmdp, sparse=True, **size)
    # statistics passed in take the form that sparse= asks for; a bad value is named
    dense_stats = exact_statistics(cmdp)
    assert mechanism_bounds(dense_stats, cmdp, sparse=True).sparse
    assert not mechanism_bounds(sparse_statistics(dense_stats), cmdp, sparse=False).sparse
    with pytest.raises(ValueError, match="sparse must be True, False or None"):
        mechanism_bounds(dense_stats, cmdp, sparse="yes")
    # reward bounds whose support misses part of the image are refused up front, naming an entry
    observed = manski_bounds(bounds.statistics, support="observed", sparse=True)
    with pytest.raises(ValueError, match=r"support lacks \(s=\d+, x=\d+, s'=\d+\)"):
        MechanismBounds(bounds.mechanism, bounds.statistics, observed)
    # a reward model of the other kind, a model of another size, a NaN: named errors or not contained
    with pytest.raises(ValueError, match="reward must be a SparseTabularModel for sparse bounds"):
        bounds.model(bounds.mean_noise(), mechanism_bounds(data, cmdp, sparse=False, **size).mean_model())
    mean = bounds.mean_model()
    assert bounds.contains(mean)
    other = SparseTabularModel(mean.indptr[:-3], mean.indices[: mean.indptr[-4]], mean.probs[: mean.indptr[-4]],
                               mean.reward[:-1], mean.terminal[:-1], mean.initial[:-1])  # fmt: skip
    with pytest.raises(ValueError, match=r"model has \(S, X\)"):
        bounds.contains(other)
    probs = mean.probs.copy()
    probs[0] = np.nan
    nan_model = SparseTabularModel(mean.indptr, mean.indices, probs, mean.reward, mean.terminal, mean.initial)
    assert not bounds.contains(nan_model)
