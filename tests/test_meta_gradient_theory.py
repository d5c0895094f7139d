"""The paper's theory (§3.3: Lemmas 1-3, Theorem 1) checked numerically on the tabular core.

The worlds, the exact meta-objective and the enumeration live in ``bench/meta_gradient_theory.py`` (the fuller
study); these are the cheap checks.  α = 1.5 satisfies Theorem 1's ``α ≤ 1/η_H`` with η_H measured
(sup ‖∇²J‖ ≈ 0.65 on these worlds), not with Lemma 1's worst-case η_H = 2100.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
import torch as th
from scipy import stats

ALPHA = 1.5


def _load() -> ModuleType:
    path = Path(__file__).resolve().parents[1] / "bench" / "meta_gradient_theory.py"
    spec = importlib.util.spec_from_file_location("meta_gradient_theory", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


mgt = _load()


@pytest.fixture(autouse=True)
def _one_thread():
    n = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(n)


@pytest.fixture(scope="module")
def tasks():
    return mgt.tiny_tasks(4)


def _chi2(rank: int, level: float = 0.999) -> float:
    return float(stats.chi2.ppf(level, rank))


def test_exact_objective_is_the_policy_and_its_derivatives(tasks):
    """The exact F is over MAML's own policy (same log-probabilities), and autograd agrees with finite differences."""
    maml = mgt.make_maml(tasks, ALPHA, 1, seed=3)
    theta = mgt.policy_theta(maml)
    with th.no_grad():
        logp = maml.policy.get_distribution(th.eye(mgt.N_STATES)).distribution.logits.double()
    np.testing.assert_allclose(th.log_softmax(mgt.logits_of(theta), -1).numpy(), logp.numpy(), atol=1e-6)

    objective = mgt.ExactMetaObjective(tasks, ALPHA)
    point = th.as_tensor(np.random.default_rng(0).normal(0, 1, mgt.N_PARAMS))
    eps = 1e-5
    basis = th.eye(mgt.N_PARAMS, dtype=th.float64)
    fd_grad = th.stack([(objective.F(point + eps * e) - objective.F(point - eps * e)) / (2 * eps) for e in basis])
    np.testing.assert_allclose(objective.grad_F(point).numpy(), fd_grad.numpy(), atol=1e-8)
    fd_hess = th.stack([(objective.grad_F(point + eps * e) - objective.grad_F(point - eps * e)) / (2 * eps) for e in basis])
    np.testing.assert_allclose(objective.hess_F(point).numpy(), fd_hess.numpy(), atol=1e-7)


def test_meta_batch_gradient_is_the_mean_of_its_tasks(tasks):
    """``meta_gradient`` over B models = the mean of B single-task calls on the same random stream.

    This is what lets the bench form meta-batches of every size B from one pool of single-task draws.
    """
    batch = mgt.make_maml(tasks, ALPHA, 4, seed=11)
    single = mgt.make_maml(tasks, ALPHA, 4, seed=11)
    together = batch.meta_gradient(tasks[:3], [0, 1, 2])
    apart = th.stack([single.meta_gradient([tasks[k]], [k]) for k in range(3)]).mean(0)
    assert float(together.abs().max()) > 1e-3
    np.testing.assert_allclose(together.numpy(), apart.numpy(), atol=1e-6)


@pytest.mark.parametrize("k", range(4))
def test_eqs_9_and_11_are_unbiased_by_enumeration(tasks, k):
    """Summed over every trajectory, Eq. (9) is exactly ∇J and Eq. (11) (causal form) exactly ∇²J."""
    objective = mgt.ExactMetaObjective(tasks, ALPHA)
    theta = th.as_tensor(np.random.default_rng(k).normal(0, 1, mgt.N_PARAMS))
    e = mgt.enumerated_expectation(objective, theta, k)
    assert int(e["n_trajectories"]) == mgt.N_STATES**mgt.HORIZON * mgt.N_ACTIONS**mgt.HORIZON
    assert float(e["total_probability"]) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(e["inner"].numpy(), objective.grad_J(theta, k).numpy(), atol=1e-12)
    np.testing.assert_allclose(e["hessian"].numpy(), objective.hess_J(theta, k).numpy(), atol=1e-12)


def test_one_trajectory_estimator_matches_its_enumerated_mean_and_is_biased(tasks):
    """D = 1: MAML's draws average to the enumerated E[(I + αĤ) ∇J(θ + αĝ)] (Hotelling T² at the 0.999 level),
    which is not ∇F: the estimator of Eq. (10) is biased at finite D (the inner step is nonlinear in D_in)."""
    n_draws = 800
    maml = mgt.make_maml(tasks, ALPHA, 1, seed=5)
    theta = mgt.policy_theta(maml)
    objective = mgt.ExactMetaObjective(tasks, ALPHA)
    expected = mgt.enumerated_expectation(objective, theta, 0)["meta"].numpy()
    exact = objective.grad_F_tasks(theta)[0].numpy()
    draws = mgt.draw_estimates(maml, tasks, np.zeros(n_draws, dtype=int))
    t2_expected, rank = mgt.hotelling(draws, expected)
    t2_exact, _ = mgt.hotelling(draws, exact)
    relative_bias = np.linalg.norm(expected - exact) / np.linalg.norm(exact)
    print(f"T² vs enumerated mean {t2_expected:.2f}, vs exact ∇F {t2_exact:.1f} (rank {rank}); bias {relative_bias:.2f}·‖∇F‖")
    assert rank == (mgt.N_ACTIONS - 1) * mgt.N_STATES  # softmax shift and the redundant bias leave (X−1)·S directions
    assert t2_expected <= _chi2(rank)
    assert t2_exact >= _chi2(rank)
    assert relative_bias >= 0.2


def test_unbiased_at_many_trajectories_and_first_order_is_not(tasks):
    """D = 128: the mean of the second-order draws is within sampling error of the exact ∇F; first-order is not."""
    n_draws = 300
    theta = mgt.policy_theta(mgt.make_maml(tasks, ALPHA, 1, seed=0))
    exact = mgt.ExactMetaObjective(tasks, ALPHA).grad_F_tasks(theta)[1].numpy()
    second = mgt.draw_estimates(mgt.make_maml(tasks, ALPHA, 128, seed=0), tasks, np.ones(n_draws, dtype=int))
    first_maml = mgt.make_maml(tasks, ALPHA, 128, seed=1)
    first_maml.first_order = True
    first = mgt.draw_estimates(first_maml, tasks, np.ones(n_draws, dtype=int))
    t2_second, rank = mgt.hotelling(second, exact)
    t2_first, _ = mgt.hotelling(first, exact)
    print(f"T² (rank {rank}): second order {t2_second:.2f}, first order {t2_first:.1f}; threshold {_chi2(rank):.2f}")
    assert t2_second <= _chi2(rank)
    assert t2_first >= 3 * _chi2(rank)


def test_mse_scales_as_one_over_tasks_times_trajectories(tasks):
    """Lemma 3: E‖∇̃F − ∇F_B‖² ∝ 1/(B·D) against the exact meta-gradient of the batch's own tasks (D ≥ 8).

    In B the rate is exact (independent tasks); in D it is asymptotic: at α = 1.5 the variance still carries a
    1/D² part (inner × outer noise), so the D-slope is a little steeper than −1 (bench, all cells: −1.10 [−1.13, −1.07]).
    """
    cells, fits = mgt.variance_study(tasks, ALPHA, [8, 64], [1, 4, 16], n_draws=768, seed=2, n_boot=200, min_d_fit=8)
    print(cells[["B", "D", "mse", "bd_times_mse"]].to_string(), {k: round(v, 3) for k, v in fits.items() if "all" in k})
    for name, (low, high) in (("slope_B", (-1.15, -0.85)), ("slope_D", (-1.3, -0.85)), ("slope_BD", (-1.2, -0.85))):
        assert low <= fits[f"all:{name}"] <= high, (name, fits[f"all:{name}"])
        assert fits[f"all:{name}_lo"] <= fits[f"all:{name}"] <= fits[f"all:{name}_hi"]


@pytest.mark.expensive
def test_inverse_bd_rate_is_exact_at_the_papers_alpha_and_not_symmetric_beyond(tasks):
    """At Lemma 1's α = 1/η_H (a negligible inner step) B·D·MSE is one constant; at α = 1.5 the bias and the 1/D²
    variance at D = 1 make 32 tasks × 1 trajectory worse than 1 task × 32 trajectories (same B·D; bench: 1.52×)."""
    alpha_paper = mgt.paper_constants(0.0, 1).alpha_max
    cells, fits = mgt.variance_study(tasks, alpha_paper, [1, 8, 64], [1, 4, 16], n_draws=1024, seed=4, n_boot=100)
    for name in ("slope_B", "slope_D", "slope_BD"):
        assert abs(fits[f"all:{name}"] + 1.0) <= 0.1, (name, fits[f"all:{name}"])
    cells, _ = mgt.variance_study(tasks, ALPHA, [1, 32], [1, 32], n_draws=2048, seed=4, n_boot=10)
    mse = cells.set_index(["B", "D"])["mse"]
    assert mse[(32, 1)] >= 1.2 * mse[(1, 32)]


def test_lemma_constants_bound_the_softmax_and_alpha_is_admissible(tasks):
    """Lemma 1's G, L, K bound the tabular softmax; α·sup‖∇²J‖ ≤ 1 (Theorem 1's α ≤ 1/η_H, η_H measured)."""
    const = mgt.paper_constants(0.0, 1)
    assert const.eta_H == pytest.approx(((mgt.HORIZON + 1) * 4.0 + 1.0) / (1 - mgt.GAMMA) ** 2)  # 2100
    logp = lambda t: th.log_softmax(mgt.logits_of(t), -1)  # noqa: E731
    rng = np.random.default_rng(0)
    grads, hessians, ratios = [], [], []
    for _ in range(40):
        a, b = (th.as_tensor(rng.normal(0, 3, mgt.N_PARAMS)) for _ in range(2))
        ja, ha, hb = th.func.jacrev(logp)(a), th.func.hessian(logp)(a), th.func.hessian(logp)(b)
        grads.append(float(ja.norm(dim=-1).max()))
        hessians.append(float(th.linalg.matrix_norm(ha, ord=2).max()))
        ratios.append(float(th.linalg.matrix_norm(ha - hb, ord=2).max() / (a - b).norm()))
    assert max(grads) <= const.G and max(hessians) <= const.L and max(ratios) <= const.K
    assert max(grads) >= 0.9 * const.G and max(hessians) >= 0.9 * const.L  # and are nearly attained
    probe = mgt.ExactMetaObjective(tasks, 0.0)
    thetas = mgt.random_thetas(8)
    eta_hat = max(mgt.sup_spectral_norm(lambda t, k=k: probe.hess_J(t, k), thetas) for k in range(len(tasks)))
    assert ALPHA * eta_hat <= 1.0
    assert const.eta_H >= 1000 * eta_hat  # the worst-case constant is three orders of magnitude loose here


def test_exact_ascent_at_the_theorems_step_size(tasks):
    """Theorem 1 without noise at β = 1/L̂ (L̂ = the largest ‖∇²F‖₂ found): F rises by at least β/2·‖∇F‖² per step,
    Σ_{k<T} ‖∇F(θ_k)‖² ≤ 2(F* − F(θ_0))/β for every T (the O(1/T) rate), and the running mean falls like 1/T."""
    objective = mgt.ExactMetaObjective(tasks, ALPHA)
    theta0 = mgt.policy_theta(mgt.make_maml(tasks, ALPHA, 1, seed=0))
    l_random = mgt.sup_spectral_norm(objective.hess_F, mgt.random_thetas(8, seed=1))
    path, theta = [theta0], theta0.clone()
    for _ in range(100):
        theta = theta + objective.grad_F(theta) / l_random
        path.append(theta)
    l_hat = max(l_random, mgt.sup_spectral_norm(objective.hess_F, th.stack(path[::10])))
    beta = 1.0 / l_hat
    ceiling = mgt.meta_objective_ceiling(tasks)
    run = mgt.exact_ascent(objective, theta0, beta, 300, ceiling)
    slope = mgt.late_slope(run)
    print(
        f"L̂ = {l_hat:.3f}, β = {beta:.3f}; F {run['F'].iloc[0]:.4f} -> {run['F'].iloc[-1]:.4f} (F* {ceiling:.4f}); "
        f"slope {slope:.3f}"
    )
    assert (run["step_gain"] >= run["ascent_lemma_gain"] * (1 - 1e-9)).all()
    assert (run["avg_grad_norm_sq"] <= run["bound"]).all()
    assert (run["avg_grad_norm_sq"] <= run["a_priori_bound"]).all()
    assert (run["F"] <= ceiling).all()
    assert -1.0 <= slope <= -0.75
