"""The paper's convergence theory (§3.3: Theorem 1, Lemmas 1-3), checked numerically on the tabular core.

    OMP_NUM_THREADS=1 python bench/meta_gradient_theory.py --out results/theory

Tiny worlds (``K`` random 3-state, 2-action tabular tasks, horizon 4, γ = 0.9) and a tabular softmax
policy (SB3 ``MlpPolicy`` with ``net_arch=[]`` on one-hot states: logits ``W e_s + b``) make every quantity
of the theory exact: ``J_k(θ)`` by :func:`cfb_sb3.evaluate_policy_torch`, the meta-objective of Eq. (2)/(4)
``F(θ) = 1/K Σ_k J_k(θ + α ∇J_k(θ))``, its gradient and Hessian by autograd, and, for one trajectory per
batch (D = 1), the exact expectation of MAML's estimator (Eqs. 9-11) by enumerating every trajectory.

Two studies:

1. **Variance (Lemma 3).**  For each inner step α (Lemma 1's ``1/η_H``; ``1/η̂_H`` with ``η̂_H`` the largest
   ‖∇²J_k‖₂ found over random θ, the theorem's bound on α with the measured constant; and twice that) and
   number ``D`` of trajectories per batch (each of
   ``D_exp,in`` and ``D_exp,out``), ``N`` single-task draws of ``MAML.meta_gradient`` (estimator
   ``"reinforce"``, the exact Eqs. 9-11) with the task drawn uniformly from the ``K`` tasks.  Disjoint
   groups of ``B`` draws are meta-batches of ``B`` tasks (``meta_gradient`` over B models is the mean of
   its per-task gradients, each from its own independent rollouts; ``tests/test_meta_gradient_theory.py``
   checks the identity).  Per (α, B, D): the squared error against the exact meta-gradient of the
   batch's own tasks (Lemma 3's "any choice of task subset B") and against the population ``∇F`` (tasks
   drawn from ``p``), and per D the bias.  Log-log slopes with 95% bootstrap CIs (blocks of draws resampled
   per D, so that the cells of one D keep the draws they share).
2. **Gradient norms (Theorem 1).**  Exact meta-gradient ascent at the theorem's step ``β = 1/L_H`` with
   ``L_H`` the smoothness of ``F`` estimated numerically (the largest ‖∇²F‖₂ found over random θ and the
   path), and at β from Lemma 2's constants; then stochastic ascent with MAML's estimator at several
   (B, D), whose late average ‖∇F‖² Theorem 1 bounds by ``2 L_G² L_H β/(BD)``.

Writes ``meta_gradient_variance.csv`` (one row per (α, B, D)), ``gradient_norm.csv`` (one row per run and
iteration) and ``meta_gradient_theory.png``; prints the fitted slopes.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch as th
from torch.func import grad, hessian, vmap

from cfb_sb3 import MAML, TabularModel, evaluate_policy, evaluate_policy_torch, plan_optimal_policy

N_STATES, N_ACTIONS, HORIZON, GAMMA = 3, 2, 4, 0.9
REWARD_BOUND = 1.0  # rewards are drawn in [-1, 1]: R = max(|a|, |b|) of Lemma 1


def tiny_tasks(n_tasks: int = 4, seed: int = 0) -> list[TabularModel]:
    """``n_tasks`` random tabular worlds: Dirichlet(0.5) transitions, rewards U[-1, 1], no terminal state."""
    out = []
    for k in range(n_tasks):
        rng = np.random.default_rng(1000 * seed + k)
        transition = rng.dirichlet(np.full(N_STATES, 0.5), size=(N_STATES, N_ACTIONS))
        reward = rng.uniform(-REWARD_BOUND, REWARD_BOUND, (N_STATES, N_ACTIONS))
        out.append(TabularModel(transition, reward, np.zeros(N_STATES, dtype=bool), rng.dirichlet(np.ones(N_STATES))))
    return out


def make_maml(tasks: Sequence[TabularModel], alpha: float, n_trajectories: int, seed: int = 0) -> MAML:
    """MAML with the exact estimator (Eqs. 9-11): ``n_trajectories`` complete episodes in each batch."""
    return MAML(
        "MlpPolicy",
        list(tasks),
        [np.eye(N_STATES, dtype=np.float32)] * len(tasks),
        max_steps=HORIZON,
        frames_per_batch=n_trajectories * HORIZON,
        meta_batch_size=1,
        estimator="reinforce",
        inner_lr=alpha,
        gamma=GAMMA,
        ent_coef=0.0,
        policy_kwargs={"net_arch": []},  # logits = W e_s + b: a tabular softmax
        seed=seed,
    )


N_PARAMS = N_ACTIONS * N_STATES + N_ACTIONS  # action_net.weight (X, S) row-major, then action_net.bias (X,)


def meta_objective_ceiling(tasks: Sequence[TabularModel]) -> float:
    """``1/K Σ_k max_π J_k(π)`` (time-dependent optimum): no θ has ``F(θ)`` above it, whatever α."""
    values = []
    for m in tasks:
        policy = plan_optimal_policy(m.transition, m.reward, HORIZON, GAMMA, stationary=False)
        values.append(evaluate_policy(policy, m.transition, m.reward, m.initial, HORIZON, GAMMA))
    return float(np.mean(values))


def _action_net(maml: MAML) -> th.nn.Linear:
    net = maml.policy.action_net
    if not isinstance(net, th.nn.Linear) or net.weight.shape != (N_ACTIONS, N_STATES):
        raise TypeError(f"expected the tabular softmax (net_arch=[]): a Linear({N_STATES}, {N_ACTIONS}), got {net}")
    return net


def policy_theta(maml: MAML) -> th.Tensor:
    """θ of MAML's policy in the layout of ``meta_gradient``'s first ``N_PARAMS`` entries, float64."""
    net = _action_net(maml)
    return th.cat([net.weight.detach().reshape(-1), net.bias.detach()]).double()


def set_policy_theta(maml: MAML, theta: th.Tensor) -> None:
    net = _action_net(maml)
    with th.no_grad():
        net.weight.copy_(theta[: N_ACTIONS * N_STATES].reshape(N_ACTIONS, N_STATES))
        net.bias.copy_(theta[N_ACTIONS * N_STATES :])


def logits_of(theta: th.Tensor) -> th.Tensor:
    """(S, X) logits ``W e_s + b`` of the tabular softmax."""
    return theta[: N_ACTIONS * N_STATES].reshape(N_ACTIONS, N_STATES).T + theta[N_ACTIONS * N_STATES :]


def draw_estimates(maml: MAML, tasks: Sequence[TabularModel], task_ids: np.ndarray) -> np.ndarray:
    """One single-task stochastic meta-gradient (Eq. 10) per entry of ``task_ids``, shape (N, N_PARAMS)."""
    out = np.empty((len(task_ids), N_PARAMS))
    for n, k in enumerate(task_ids):
        g = maml.meta_gradient([tasks[int(k)]], [int(k)]).double()
        if float(g[N_PARAMS:].abs().max()) != 0.0:
            raise RuntimeError("the value head got a meta-gradient: ent_coef must be 0")
        out[n] = g[:N_PARAMS].numpy()
    return out


def _task_return(theta: th.Tensor, transition: th.Tensor, reward: th.Tensor, initial: th.Tensor) -> th.Tensor:
    """Exact ``J(θ)`` of the tabular softmax in one world (:func:`cfb_sb3.evaluate_policy_torch`)."""
    return evaluate_policy_torch(th.softmax(logits_of(theta), -1), transition, reward, initial, HORIZON, GAMMA)


class ExactMetaObjective:
    """Exact ``J_k``, ``F`` of Eq. (2) averaged over tasks (Eq. 4 with p uniform on ``tasks``), and derivatives.

    :param tasks: the task worlds.
    :param alpha: inner step size α.
    """

    def __init__(self, tasks: Sequence[TabularModel], alpha: float) -> None:
        self.alpha = float(alpha)
        self.n_tasks = len(tasks)
        self._t = th.stack([th.as_tensor(m.transition) for m in tasks])
        self._r = th.stack([th.as_tensor(m.reward) for m in tasks])
        self._i = th.stack([th.as_tensor(m.initial) for m in tasks])
        self._worlds = (self._t, self._r, self._i)
        over_tasks = (None, 0, 0, 0)
        self._f_tasks = vmap(self._meta_return, in_dims=over_tasks)
        self._grad_f_tasks = vmap(grad(self._meta_return), in_dims=over_tasks)

    def _meta_return(self, theta: th.Tensor, transition: th.Tensor, reward: th.Tensor, initial: th.Tensor) -> th.Tensor:
        """``J(θ + α ∇J(θ))`` in one world (Eq. 2 for one task)."""
        step = grad(_task_return)(theta, transition, reward, initial)
        return _task_return(theta + self.alpha * step, transition, reward, initial)

    def J(self, theta: th.Tensor, k: int) -> th.Tensor:
        return _task_return(theta, self._t[k], self._r[k], self._i[k])

    def grad_J(self, theta: th.Tensor, k: int) -> th.Tensor:
        return grad(_task_return)(theta, self._t[k], self._r[k], self._i[k])

    def hess_J(self, theta: th.Tensor, k: int) -> th.Tensor:
        return hessian(_task_return)(theta, self._t[k], self._r[k], self._i[k])

    def F(self, theta: th.Tensor) -> th.Tensor:
        return self._f_tasks(theta, *self._worlds).mean()

    def grad_F_tasks(self, theta: th.Tensor) -> th.Tensor:
        """(K, P): ``∇_θ J_k(θ + α ∇J_k(θ))`` for every task (the exact meta-gradient of each task)."""
        return self._grad_f_tasks(theta, *self._worlds)

    def grad_F(self, theta: th.Tensor) -> th.Tensor:
        return self.grad_F_tasks(theta).mean(0)

    def hess_F(self, theta: th.Tensor) -> th.Tensor:
        return hessian(self.F)(theta)


def enumerated_expectation(objective: ExactMetaObjective, theta: th.Tensor, k: int) -> dict[str, th.Tensor]:
    """Exact expectations, over every trajectory, of the D = 1 estimators of Eqs. (9)-(11) for task ``k``.

    An implementation independent of :mod:`cfb_sb3.maml`: per trajectory τ, ``ĝ(τ) = Σ_t γ^t r_t ∇Λ_t`` (Eq. 9,
    causal form) and ``Ĥ(τ) = Σ_t γ^t r_t (∇²Λ_t + ∇Λ_t ∇Λ_tᵀ)`` (Eq. 11, causal form) with
    ``Λ_t = Σ_{t'≤t} log π(x_t' | s_t')``.  Since ``D_exp,out``'s gradient is unbiased given ``θ_i``, MAML's
    second-order estimator has expectation ``Σ_τ p(τ) (I + α Ĥ(τ)) ∇J(θ + α ĝ(τ))``.

    :return: ``meta`` (that expectation), ``inner`` (``E ĝ``), ``hessian`` (``E Ĥ``), ``n_trajectories``.
    """
    alpha = objective.alpha
    logp_fn = lambda th_: th.log_softmax(logits_of(th_), -1)  # noqa: E731
    logp = logp_fn(theta)
    jac = th.func.jacrev(logp_fn)(theta)  # (S, X, P)
    hes = th.func.hessian(logp_fn)(theta)  # (S, X, P, P)
    policy = logp.exp()
    transition, reward, initial = objective._t[k], objective._r[k], objective._i[k]
    # the state after the last decision does not matter: trajectories are (s_0, x_0, s_1, ..., s_{H-1}, x_{H-1})
    pieces = [range(N_STATES), range(N_ACTIONS)] * HORIZON
    paths = th.as_tensor(list(itertools.product(*pieces)))
    states, actions = paths[:, 0::2], paths[:, 1::2]
    prob = initial[states[:, 0]] * policy[states, actions].prod(1)
    prob = prob * transition[states[:, :-1], actions[:, :-1], states[:, 1:]].prod(1)
    weight = GAMMA ** th.arange(HORIZON, dtype=th.float64) * reward[states, actions]  # γ^t r_t
    d_lambda = jac[states, actions].cumsum(1)  # ∇Λ_t, (N, H, P)
    h_lambda = hes[states, actions].cumsum(1)  # ∇²Λ_t
    g_hat = (weight[..., None] * d_lambda).sum(1)
    h_hat = (weight[..., None, None] * (h_lambda + d_lambda[..., :, None] * d_lambda[..., None, :])).sum(1)
    outer = vmap(lambda t: objective.grad_J(t, k))(theta + alpha * g_hat)  # ∇J(θ + α ĝ(τ)), exact
    meta = outer + alpha * th.einsum("npq,nq->np", h_hat, outer)
    return {
        "meta": (prob[:, None] * meta).sum(0),
        "inner": (prob[:, None] * g_hat).sum(0),
        "hessian": (prob[:, None, None] * h_hat).sum(0),
        "total_probability": prob.sum(),
        "n_trajectories": th.tensor(len(paths)),
    }


def hotelling(samples: np.ndarray, target: np.ndarray, rel_tol: float = 1e-9) -> tuple[float, int]:
    """``(T², rank)``: ``n (x̄ − μ)ᵀ Σ̂⁺ (x̄ − μ)`` on the span of the samples (the softmax makes Σ singular)."""
    n = samples.shape[0]
    diff = samples.mean(0) - target
    cov = np.cov(samples, rowvar=False)
    vals, vecs = np.linalg.eigh(cov)
    keep = vals > rel_tol * vals.max()
    proj = vecs[:, keep].T @ diff
    return float(n * (proj**2 / vals[keep]).sum()), int(keep.sum())


# ---------------------------------------------------------------------------------------------- constants
@dataclass
class PaperConstants:
    """Lemma 1-2's constants for the tabular softmax with features ``φ_s = [e_s; 1]`` and two actions.

    ``G = sup‖∇log π‖ = ‖φ‖·√2 = 2``; ``L = sup‖∇²log π‖ = ‖φ‖²·max 2p(1−p) = 1``; ``K`` (Lipschitz constant of
    ``∇²log π``) ``= ‖φ‖²·2·max|d p(1−p)/dz|·‖∇z‖ = 4/(3√3)`` with ``z`` the logit difference (``‖∇z‖ = 2``).
    """

    G: float
    L: float
    K: float
    R: float
    eta_G: float  # Lemma 1(i)
    eta_H: float  # Lemma 1(ii)
    eta_rho: float  # Lemma 1(iii)
    alpha_max: float  # Theorem 1: α ∈ (0, 1/η_H]
    L_H_exact: float  # Lemma 2(ii) without its D-term: smoothness of the exact F
    L_H: float  # Lemma 2(ii) with its D-term (Eq. 15's un-normalised Σ over D_in)
    L_G: float  # Lemma 2(i)


def paper_constants(alpha: float, n_trajectories: int, horizon: int = HORIZON, gamma: float = GAMMA) -> PaperConstants:
    G, L, K, R = 2.0, 1.0, 4.0 / (3.0 * math.sqrt(3.0)), REWARD_BOUND
    c = (1.0 - gamma) ** 2
    eta_g = R * G / c
    eta_h = ((horizon + 1) * R * G**2 + R * L) / c
    eta_rho = (2 * (horizon + 1) * R * G * L + R * K) / c
    l_h_exact = 4 * eta_h + alpha * eta_g * eta_rho
    d_term = n_trajectories * (horizon + 1) * R * (L / (1 - gamma) + 2 * G**2 / c)
    l_g = 2 * R * G / c + n_trajectories * (horizon + 1) * R * G / (1 - gamma)
    return PaperConstants(G, L, K, R, eta_g, eta_h, eta_rho, 1.0 / eta_h, l_h_exact, l_h_exact + d_term, l_g)


def sup_spectral_norm(fn: Any, thetas: th.Tensor) -> float:
    """The largest ‖fn(θ)‖₂ over the rows of ``thetas`` (a numerical lower bound on a supremum)."""
    return max(float(th.linalg.matrix_norm(fn(t), ord=2)) for t in thetas)


def random_thetas(n: int, scales: Sequence[float] = (0.3, 1.0, 3.0), seed: int = 0) -> th.Tensor:
    rng = np.random.default_rng(seed)
    return th.as_tensor(np.concatenate([rng.normal(0.0, s, (n, N_PARAMS)) for s in scales]))


# ---------------------------------------------------------------------------------------------- study 1
def group_errors(
    draws: np.ndarray, task_ids: np.ndarray, exact_task: np.ndarray, exact_pop: np.ndarray, batch: int
) -> tuple[np.ndarray, np.ndarray]:
    """Squared errors of disjoint meta-batches of ``batch`` draws: against the batch's own tasks and the population."""
    n = (len(draws) // batch) * batch
    est = draws[:n].reshape(-1, batch, draws.shape[1]).mean(1)
    target = exact_task[task_ids[:n]].reshape(-1, batch, draws.shape[1]).mean(1)
    return ((est - target) ** 2).sum(1), ((est - exact_pop) ** 2).sum(1)


def fit_slopes(log_b: np.ndarray, log_d: np.ndarray, log_mse: np.ndarray) -> tuple[float, float, float]:
    """``(s_B, s_D, s_BD)``: ``log MSE = c + s_B log B + s_D log D`` and ``log MSE = c + s_BD log(BD)``."""
    design = np.column_stack([np.ones_like(log_b), log_b, log_d])
    coef = np.linalg.lstsq(design, log_mse, rcond=None)[0]
    joint = np.polyfit(log_b + log_d, log_mse, 1)[0]
    return float(coef[1]), float(coef[2]), float(joint)


def variance_study(
    tasks: Sequence[TabularModel],
    alpha: float,
    trajectories: Sequence[int],
    batches: Sequence[int],
    n_draws: int,
    seed: int = 0,
    n_boot: int = 400,
    min_d_fit: int = 8,
) -> tuple[pd.DataFrame, dict[str, float]]:
    """Per (B, D) cell: MSE against the batch's exact meta-gradient and the population's; per D: bias.

    ``bias_sq`` is the per-task ‖E ĝ_k − ∇F_k‖² averaged over tasks (what one task's meta-batch carries);
    ``bias_sq_task_mean`` is ‖E_k (E ĝ_k − ∇F_k)‖² (what a large meta-batch of random tasks keeps), both debiased.

    :return: the cell table and the slope fits (all cells, and cells with ``D ≥ min_d_fit``), with 95%
        bootstrap CIs from resampling each D's pool of draws.
    """
    if any(max(batches) % b for b in batches):
        raise ValueError(f"every meta-batch size must divide the largest, got {list(batches)}")
    probe = make_maml(tasks, alpha, 1, seed=seed)
    theta = policy_theta(probe)
    objective = ExactMetaObjective(tasks, alpha)
    exact_task = objective.grad_F_tasks(theta).numpy()
    exact_pop = exact_task.mean(0)
    rng = np.random.default_rng(seed)
    pools: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    rows: list[dict[str, Any]] = []
    for d in trajectories:
        maml = make_maml(tasks, alpha, d, seed=seed * 7919 + d)
        ids = rng.integers(0, len(tasks), n_draws)
        draws = draw_estimates(maml, tasks, ids)
        pools[d] = (draws, ids)
        bias_sq, bias_var = _bias(draws, ids, exact_task)
        centred = draws - exact_task[ids]  # the mean bias over the task distribution: the floor of a large meta-batch
        pop_bias_sq = float(centred.mean(0) @ centred.mean(0) - np.trace(np.cov(centred, rowvar=False)) / len(centred))
        for b in batches:
            err_task, err_pop = group_errors(draws, ids, exact_task, exact_pop, b)
            rows.append(
                {
                    "alpha": alpha,
                    "B": b,
                    "D": d,
                    "BD": b * d,
                    "n_batches": len(err_task),
                    "mse": err_task.mean(),
                    "mse_se": err_task.std(ddof=1) / math.sqrt(len(err_task)),
                    "mse_population": err_pop.mean(),
                    "mse_population_se": err_pop.std(ddof=1) / math.sqrt(len(err_pop)),
                    "bd_times_mse": b * d * err_task.mean(),
                    "bias_sq": bias_sq,
                    "bias_sq_se": math.sqrt(bias_var),
                    "bias_sq_task_mean": pop_bias_sq,
                    "grad_norm_sq_exact": float((exact_pop**2).sum()),
                }
            )
    cells = pd.DataFrame(rows)
    fits: dict[str, float] = {}
    for label, mask in (("all", np.ones(len(cells), bool)), (f"D>={min_d_fit}", (cells["D"] >= min_d_fit).to_numpy())):
        sub = cells[mask]
        if sub["B"].nunique() < 2 or sub["D"].nunique() < 2:
            continue  # too few cells to fit both slopes
        point = fit_slopes(np.log(sub["B"]), np.log(sub["D"]), np.log(sub["mse"]))
        boot = []
        for r in range(n_boot):
            mse = []
            for b, d in zip(sub["B"], sub["D"], strict=True):
                draws, ids = pools[int(d)]
                pick = _block_bootstrap(len(draws), max(batches), (seed, int(d), r))
                mse.append(group_errors(draws[pick], ids[pick], exact_task, exact_pop, int(b))[0].mean())
            boot.append(fit_slopes(np.log(sub["B"]), np.log(sub["D"]), np.log(mse)))
        lo, hi = np.percentile(np.array(boot), [2.5, 97.5], axis=0)
        for name, p, low, high in zip(("slope_B", "slope_D", "slope_BD"), point, lo, hi, strict=True):
            fits[f"{label}:{name}"] = p
            fits[f"{label}:{name}_lo"] = float(low)
            fits[f"{label}:{name}_hi"] = float(high)
    return cells, fits


def _block_bootstrap(n: int, block: int, key: tuple[int, int, int]) -> np.ndarray:
    """Indices of a bootstrap resample of ``n // block`` blocks of ``block`` consecutive draws.

    Every meta-batch size divides ``block``, so each resampled block holds whole, distinct meta-batches of
    every size, and the cells of one D keep the correlation they have through sharing their draws.
    """
    n_blocks = n // block
    starts = np.random.default_rng(list(key)).integers(0, n_blocks, n_blocks) * block
    return (starts[:, None] + np.arange(block)[None, :]).reshape(-1)


def _bias(draws: np.ndarray, ids: np.ndarray, exact_task: np.ndarray) -> tuple[float, float]:
    """Debiased ‖E ĝ_k − ∇F_k‖² averaged over tasks (``‖x̄ − μ‖² − tr Σ̂/n``), and its delta-method variance."""
    est, var = [], []
    for k in range(exact_task.shape[0]):
        x = draws[ids == k]
        diff = x.mean(0) - exact_task[k]
        cov = np.cov(x, rowvar=False) / len(x)
        est.append(float(diff @ diff - np.trace(cov)))
        var.append(float(4 * diff @ cov @ diff + 2 * np.trace(cov @ cov)))
    return float(np.mean(est)), float(np.sum(var) / len(est) ** 2)


# ---------------------------------------------------------------------------------------------- study 2
def exact_ascent(
    objective: ExactMetaObjective, theta0: th.Tensor, beta: float, n_iterations: int, ceiling: float = math.nan
) -> pd.DataFrame:
    """Exact meta-gradient ascent ``θ ← θ + β ∇F(θ)``; per iteration F, ‖∇F‖², running mean and Theorem 1's bounds.

    Theorem 1 without noise: the ascent lemma ``F(θ_{k+1}) ≥ F(θ_k) + β(1 − βL/2) ‖∇F(θ_k)‖²`` at ``β ≤ 1/L``
    gives ``1/T Σ_{k<T} ‖∇F(θ_k)‖² ≤ 2 (F(θ_T) − F(θ_0)) / (β T)`` (``bound``) ``≤ 2 (F* − F(θ_0)) / (β T)``
    (``a_priori_bound``, with ``F* = ceiling`` any upper bound on F; the paper uses ``(b − a)/(1 − γ)``).
    """
    theta = theta0.clone()
    f_values, norms = [], []
    for _ in range(n_iterations + 1):
        g = objective.grad_F(theta)
        f_values.append(float(objective.F(theta)))
        norms.append(float(g @ g))
        theta = theta + beta * g
    f = np.array(f_values)
    sq = np.array(norms[:-1])
    t = np.arange(1, n_iterations + 1)
    return pd.DataFrame(
        {
            "iteration": t,
            "F": f[1:],
            "grad_norm_sq": sq,
            "avg_grad_norm_sq": np.cumsum(sq) / t,
            "min_grad_norm_sq": np.minimum.accumulate(sq),
            "bound": 2 * (f[1:] - f[0]) / (beta * t),
            "a_priori_bound": 2 * (ceiling - f[0]) / (beta * t),
            "step_gain": np.diff(f),
            "ascent_lemma_gain": beta / 2 * sq,
        }
    )


def stochastic_ascent(
    tasks: Sequence[TabularModel], alpha: float, beta: float, batch: int, n_trajectories: int, n_iterations: int, seed: int
) -> pd.DataFrame:
    """Algorithm 1's outer loop with plain SGD at β on ``MAML.meta_gradient`` (B tasks, D trajectories); exact ‖∇F‖².

    Tasks are drawn uniformly with replacement from ``tasks`` (Nature's p of Eq. 4), a fresh batch per iteration.
    """
    maml = make_maml(tasks, alpha, n_trajectories, seed=seed)
    objective = ExactMetaObjective(tasks, alpha)
    rng = np.random.default_rng(seed)
    theta = policy_theta(maml)
    rows = []
    for k in range(n_iterations):
        g_exact = objective.grad_F(theta)
        ids = rng.integers(0, len(tasks), batch)
        set_policy_theta(maml, theta)
        g_hat = maml.meta_gradient([tasks[int(i)] for i in ids], [int(i) for i in ids]).double()[:N_PARAMS]
        theta = theta + beta * g_hat
        # as in exact_ascent: row T holds ‖∇F(θ_{T-1})‖² (the T-th term of Σ_{k<T}) and F(θ_T)
        rows.append({"iteration": k + 1, "grad_norm_sq": float(g_exact @ g_exact), "F": float(objective.F(theta))})
    return pd.DataFrame(rows)


def late_slope(frame: pd.DataFrame, column: str = "avg_grad_norm_sq", start_fraction: float = 0.5) -> float:
    """Log-log slope of ``column`` against the iteration over the last half of the run."""
    sub = frame[frame["iteration"] >= start_fraction * frame["iteration"].max()]
    return float(np.polyfit(np.log(sub["iteration"]), np.log(sub[column]), 1)[0])


# ---------------------------------------------------------------------------------------------- the run
def _plot(cells: pd.DataFrame, norms: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5))
    colours = dict(zip(sorted(cells["alpha"].unique()), ("tab:blue", "tab:green", "tab:purple"), strict=False))
    ax = axes[0, 0]
    for alpha, sub in cells.groupby("alpha"):
        ax.loglog(sub["BD"], sub["mse"], "o", ms=3, color=colours[alpha], label=f"α = {alpha:.3g}")
        c = float(np.exp(np.mean(np.log(sub["bd_times_mse"]))))
        bd = np.array([1.0, float(sub["BD"].max())])
        ax.loglog(bd, c / bd, "--", lw=1, color=colours[alpha])
    ax.set(xlabel="B·D", ylabel="E‖∇̃F − ∇F_B‖²", title="Lemma 3: MSE vs B·D (dashed: c/(BD))")
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    for alpha, sub in cells.groupby("alpha"):
        for b, style in ((1, "o-"), (int(sub["B"].max()), "^:")):
            line = sub[sub["B"] == b]
            ax.semilogx(line["D"], line["bd_times_mse"], style, color=colours[alpha], label=f"α={alpha:.3g}, B={b}")
    ax.set(xlabel="D", ylabel="B·D·MSE", title="Lemma 3's constant: flat = exactly 1/(BD)")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, ncol=2)
    ax = axes[1, 0]
    for run, sub in norms[norms["kind"] == "exact"].groupby("run"):
        ax.loglog(sub["iteration"], sub["avg_grad_norm_sq"], label=f"{run}: 1/T Σ‖∇F‖²")
        ax.loglog(sub["iteration"], sub["bound"], "--", lw=1, label=f"{run}: 2(F_T − F_0)/(βT)")
    ax.set(xlabel="iteration T", title="Theorem 1, exact meta-gradients")
    ax.legend(fontsize=6)
    ax = axes[1, 1]
    exact = norms[(norms["kind"] == "exact") & (norms["run"] == "beta=1/L_hat")]
    horizon = int(norms.loc[norms["kind"] == "stochastic", "iteration"].max())
    exact = exact[exact["iteration"] <= horizon]
    ax.plot(exact["iteration"], exact["F"], "k-", lw=2, label="exact ∇F")
    for run, sub in norms[norms["kind"] == "stochastic"].groupby("run"):
        mean = sub.groupby("iteration")["F"].mean()
        ax.plot(mean.index, mean.rolling(10, min_periods=1).mean(), lw=1, label=run)
    ax.axhline(float(exact["F"].iloc[0] - exact["step_gain"].iloc[0]), color="grey", lw=0.5, label="F(θ_0)")
    ax.set(xlabel="iteration", ylabel="F(θ_k) (mean over seeds)", title="Stochastic ascent at β = 1/L̂ (‖∇F‖² in the CSV)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="results/theory")
    parser.add_argument("--tasks", type=int, default=4)
    parser.add_argument("--draws", type=int, default=2048, help="single-task draws per (α, D)")
    parser.add_argument("--trajectories", type=int, nargs="+", default=[1, 2, 4, 8, 16, 32, 64, 256])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 2, 4, 8, 16, 32])
    parser.add_argument("--ascent-iterations", type=int, default=2000)
    parser.add_argument("--sgd-iterations", type=int, default=400)
    parser.add_argument("--sgd-seeds", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.time()
    tasks = tiny_tasks(args.tasks, args.seed)
    theta0 = policy_theta(make_maml(tasks, 1.0, 1, seed=args.seed))

    # Lemma 1's η_H, numerically: sup_θ ‖∇²J_k(θ)‖₂ over random θ
    probe = ExactMetaObjective(tasks, 0.0)
    eta_h_hat = max(sup_spectral_norm(lambda t, k=k: probe.hess_J(t, k), random_thetas(100)) for k in range(len(tasks)))
    alpha_hat = 1.0 / eta_h_hat
    const = paper_constants(0.0, 1)
    alphas = [const.alpha_max, alpha_hat, 2 * alpha_hat]
    print(f"η_H: Lemma 1 {const.eta_H:.4g}, measured sup {eta_h_hat:.4g}; α ∈ {[f'{a:.4g}' for a in alphas]}")

    cells, all_fits = [], {}
    for alpha in alphas:
        table, fits = variance_study(tasks, alpha, args.trajectories, args.batches, args.draws, seed=args.seed)
        cells.append(table)
        all_fits[alpha] = fits
        print(f"α = {alpha:.4g}  ({time.time() - start:.0f} s)")
        for key in sorted({k.split(":")[0] for k in fits}):
            print(
                "  "
                + key
                + "  "
                + "  ".join(
                    f"{n} {fits[f'{key}:{n}']:+.3f} [{fits[f'{key}:{n}_lo']:+.3f}, {fits[f'{key}:{n}_hi']:+.3f}]"
                    for n in ("slope_B", "slope_D", "slope_BD")
                )
            )
    variance = pd.concat(cells, ignore_index=True)
    for alpha, sub in variance.groupby("alpha"):
        mse = sub.set_index(["B", "D"])
        b_max, d_max = int(sub["B"].max()), int(sub["D"].max())
        if (1, b_max) in mse.index:
            print(
                f"α = {alpha:.4g}: MSE(B={b_max}, D=1) / MSE(B=1, D={b_max}) = "
                f"{mse.loc[(b_max, 1), 'mse'] / mse.loc[(1, b_max), 'mse']:.2f}; "
                f"B=1, D={d_max}: MSE against the task's ∇F {mse.loc[(1, d_max), 'mse']:.4f}, "
                f"against the population ∇F {mse.loc[(1, d_max), 'mse_population']:.4f}"
            )
    for alpha, fits in all_fits.items():
        for key, value in fits.items():
            variance.loc[variance["alpha"] == alpha, f"fit[{key}]"] = value
    variance.to_csv(out / "meta_gradient_variance.csv", index=False)

    # Theorem 1 at α = 1/η̂_H: L_H of the exact F, numerically, then exact and stochastic ascent
    objective = ExactMetaObjective(tasks, alpha_hat)
    l_hat_random = sup_spectral_norm(objective.hess_F, random_thetas(30, seed=1))
    pilot = exact_ascent(objective, theta0, 1.0 / l_hat_random, 200)
    path = [theta0]
    theta = theta0.clone()
    for _ in range(200):
        theta = theta + (1.0 / l_hat_random) * objective.grad_F(theta)
        path.append(theta)
    l_hat = max(l_hat_random, sup_spectral_norm(objective.hess_F, th.stack(path[::10])))
    beta = 1.0 / l_hat
    paper = paper_constants(alpha_hat, 1)
    ceiling = meta_objective_ceiling(tasks)
    print(
        f"L_H: measured {l_hat:.4g} (random θ {l_hat_random:.4g}); Lemma 2 exact-F part {paper.L_H_exact:.4g}, "
        f"with D=1 term {paper.L_H:.4g}; β = 1/L̂ = {beta:.4g}; pilot late slope {late_slope(pilot):+.3f}"
    )
    runs = []
    for name, b in (("beta=1/L_hat", beta), ("beta=1/L_H(Lemma 2)", 1.0 / paper.L_H)):
        frame = exact_ascent(objective, theta0, b, args.ascent_iterations, ceiling)
        frame.insert(0, "run", name)
        frame.insert(1, "kind", "exact")
        frame.insert(2, "beta", b)
        runs.append(frame)
        print(
            f"  exact {name}: β={b:.4g}  F {frame['F'].iloc[0]:.4f} -> {frame['F'].iloc[-1]:.4f}  "
            f"late slope {late_slope(frame):+.3f}  "
            f"max(avg/bound) {float((frame['avg_grad_norm_sq'] / frame['bound']).max()):.3f}  "
            f"ascent-lemma violations {int((frame['step_gain'] < frame['ascent_lemma_gain'] * (1 - 1e-9)).sum())}  "
            f"Σ‖∇F‖² {frame['grad_norm_sq'].sum():.4g} ≤ 2(F* − F_0)/β = {frame['a_priori_bound'].iloc[0]:.4g}"
        )
    floor_iters = args.sgd_iterations // 2
    f_start = float(objective.F(theta0))
    for b_tasks, d in ((1, 16), (4, 4), (16, 1), (1, 256), (16, 16)):
        per_seed = [
            stochastic_ascent(tasks, alpha_hat, beta, b_tasks, d, args.sgd_iterations, seed=1000 + s)
            for s in range(args.sgd_seeds)
        ]
        for s, frame in enumerate(per_seed):
            frame.insert(0, "run", f"B={b_tasks}, D={d}")
            frame.insert(1, "kind", "stochastic")
            frame.insert(2, "beta", beta)
            frame["B"], frame["D"], frame["seed"] = b_tasks, d, s
            runs.append(frame)
        floor = np.mean([f["grad_norm_sq"].iloc[floor_iters:].mean() for f in per_seed])
        late_f = np.mean([f["F"].iloc[floor_iters:].mean() for f in per_seed])
        running = np.mean([f["grad_norm_sq"].mean() for f in per_seed])
        # Theorem 1's inequality at β = 1/L with the measured noise: 1/T Σ E‖∇F‖² ≤ 2(F* − F_0)/(βT) + E‖∇̃F − ∇F‖²
        cell = variance[(variance["alpha"] == alpha_hat) & (variance["B"] == b_tasks) & (variance["D"] == d)]
        noise = f"{float(cell['mse_population'].iloc[0]):.3g}" if len(cell) else "n/a (cell not in the variance study)"
        print(
            f"  stochastic B={b_tasks:2d} D={d:3d}: 1/T Σ‖∇F‖² {running:.3g} (2(F* − F_0)/(βT) "
            f"{2 * (ceiling - f_start) / (beta * args.sgd_iterations):.3g} + population MSE {noise}); "
            f"late mean ‖∇F‖² {floor:.3g}, late mean F {late_f:.4f}  ({time.time() - start:.0f} s)"
        )
    norms = pd.concat(runs, ignore_index=True)
    norms["alpha"] = alpha_hat
    norms["L_hat"] = l_hat
    norms.to_csv(out / "gradient_norm.csv", index=False)
    _plot(variance, norms, out / "meta_gradient_theory.png")
    print(
        f"wrote {out}/meta_gradient_variance.csv, gradient_norm.csv, meta_gradient_theory.png in {time.time() - start:.0f} s"
    )


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
