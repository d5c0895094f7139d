"""DPT's pretraining data: in-context datasets rolled out in drawn worlds, labelled by exact planning.

Pretraining batch (:class:`ContextSampler`)
-------------------------------------------
``models_per_batch`` (task, model) draws per iteration, each planned once and reused for
``batch_size / models_per_batch`` contexts.  A context is a rollout of ``context_len`` steps of a
behaviour policy in the drawn model (all contexts stepped together in numpy; episodes restart at
terminal states and after ``max_steps``): ``behaviour="random"`` (uniform actions) or ``"mixed"``
(each context draws ``eps ~ U(0, 1)`` and plays optimally with probability ``1 - eps``).  Each
context keeps its first ``n ~ U{0..context_len}`` transitions (so DPT learns every context size, the
empty one included); its query is, with probability 1/2, the state right after them (what deployment
asks) and otherwise a state visited in them.  Labels are uniform over the optimal actions (ties are
kept, not broken towards action 0); the loss is cross-entropy.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import numpy as np
import scipy.sparse as sp
import torch as th

from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.core.sources import ModelSource, SourcesLike
from cfb_sb3.tabular_envs.tabular_vec_env import sparse_rows

from cfb_sb3.dpt.network import positive_int

__all__ = ["DENSE_PLANNING_LIMIT", "ContextSampler", "optimal_action_sets"]

_BEHAVIOURS = ("random", "mixed")


# ---------------------------------------------------------------------- labels
#: transition entries (S * X * S) up to which :func:`optimal_action_sets` backs up with the dense
#: product; above it with a CSR matrix (measured crossover: Pick-Up-Key's 38,720 dense is faster,
#: Go-To-Door's 131,220 sparse is, 24 vs 18 ms per draw).
DENSE_PLANNING_LIMIT = 65_536


def optimal_action_sets(
    transition: np.ndarray, reward: np.ndarray, horizon: int, gamma: float, *, tol: float = 1e-9
) -> np.ndarray:
    """Label distributions: uniform over the optimal first-step actions of each state, shape (S, X).

    Backward induction over ``horizon`` steps as :func:`cfb_sb3.core.cmdp.plan_optimal_policy` (which
    returns the first of them), stopped early once the value function has converged (sup-norm change
    below ``tol``; further steps could only move the Q-values by less than that).  Actions whose
    Q-value is within ``10 * tol`` of the best are all optimal.  Above :data:`DENSE_PLANNING_LIMIT`
    entries the backups multiply by the transition model as a sparse (CSR) matrix: a gridworld move
    has a handful of successors, so a sweep costs O(nonzeros) instead of O(S² X).  Causal-DPT plans
    every posterior draw; on Go-To-Goal (264 states, 1.1% nonzeros) a draw's planning drops from
    113 to 26–30 ms, while on Pick-Up-Key (88 states) the dense product is the faster one (11 vs 14 ms).
    Both paths give the same labels.

    :param transition: (S, X, S) transition model.
    :param reward: (S, X) expected rewards.
    :param horizon: planning horizon (the episode limit).
    :param gamma: discount factor.
    :param tol: convergence and tie tolerance.
    """
    T = np.asarray(transition, dtype=np.float64)
    R = np.asarray(reward, dtype=np.float64)
    n_s, n_x = R.shape
    T2: np.ndarray | sp.csr_matrix = T.reshape(n_s * n_x, n_s)
    if T2.size > DENSE_PLANNING_LIMIT:
        T2 = sp.csr_matrix(T2)
    value = np.zeros(n_s)
    q = R.copy()
    for _ in range(int(horizon)):
        q = R + gamma * (T2 @ value).reshape(n_s, n_x)
        new = q.max(1)
        done = np.max(np.abs(new - value), initial=0.0) < tol
        value = new
        if done:
            break
    best = q >= q.max(1, keepdims=True) - 10 * tol
    return best / best.sum(1, keepdims=True)


# ---------------------------------------------------------------------- pretraining data
class ContextSampler:
    """Batches of (context, query, label) drawn from model sources (see the module docstring).

    :param sources: one per task: an object with ``sample(rng) -> TabularModel`` (posterior sampler,
        naive model) or a plain :class:`~cfb_sb3.core.cmdp.TabularModel`.
    :param obs_tables: one (S_task, obs_dim) observation table per source.
    :param context_len: transitions per context.
    :param max_steps: episode limit of the rollouts (and planning horizon).
    :param gamma: discount factor of the labels.
    :param behaviour: ``"random"`` or ``"mixed"``.
    :param task_weights: task probabilities (default uniform).
    :param planning_horizon: backward-induction horizon (default ``max_steps``).
    :param cache_size: labels kept for models that are returned again (a naive model is one object).
    """

    def __init__(
        self,
        sources: SourcesLike,
        obs_tables: Sequence[np.ndarray],
        *,
        context_len: int,
        max_steps: int = 512,
        gamma: float = 0.99,
        behaviour: str = "random",
        task_weights: Sequence[float] | None = None,
        planning_horizon: int | None = None,
        cache_size: int = 64,
    ) -> None:
        self.sources: list[ModelSource | TabularModel] = (
            list(sources) if isinstance(sources, list | tuple) else [cast(ModelSource | TabularModel, sources)]  # one source
        )
        self.obs_tables = [np.asarray(t, dtype=np.float32) for t in obs_tables]
        if len(self.obs_tables) != len(self.sources):
            raise ValueError(f"got {len(self.sources)} sources but {len(self.obs_tables)} observation tables")
        if behaviour not in _BEHAVIOURS:
            raise ValueError(f"unknown behaviour {behaviour!r}; expected one of {list(_BEHAVIOURS)}")
        dims = {t.shape[1] for t in self.obs_tables}
        if len(dims) != 1:
            raise ValueError(f"all observation tables must have the same obs_dim, got {sorted(dims)}")
        self.obs_dim = dims.pop()
        self.context_len = positive_int("context_len", context_len)
        self.max_steps = positive_int("max_steps", max_steps)
        self.planning_horizon = (
            self.max_steps if planning_horizon is None else positive_int("planning_horizon", planning_horizon)
        )
        self.gamma = float(gamma)
        self.behaviour = behaviour
        n = len(self.sources)
        if task_weights is None:
            self.task_p = np.full(n, 1.0 / n)
        else:
            w = np.asarray(task_weights, dtype=np.float64)
            if w.shape != (n,) or np.any(w < 0) or w.sum() <= 0:
                raise ValueError(f"task_weights must be {n} non-negative numbers with positive sum, got {task_weights!r}")
            self.task_p = w / w.sum()
        self.s_max = max(t.shape[0] for t in self.obs_tables)
        self._obs = np.zeros((n * self.s_max, self.obs_dim), dtype=np.float32)
        for i, t in enumerate(self.obs_tables):
            self._obs[i * self.s_max : i * self.s_max + t.shape[0]] = t
        self.n_actions: int | None = None
        self.cache_size = int(cache_size)
        self._cache: dict[int, tuple[TabularModel, tuple[np.ndarray, ...]]] = {}

    def _draw(self, task: int, rng: np.random.Generator) -> TabularModel:
        src = self.sources[task]
        # not a bare model (checked just before): a source with .sample()
        model = src if isinstance(src, TabularModel) and not hasattr(src, "sample") else cast(ModelSource, src).sample(rng)
        if not isinstance(model, TabularModel):
            raise ValueError(f"source {task} returned {type(model).__name__}, expected a TabularModel")
        if model.n_states != self.obs_tables[task].shape[0]:
            raise ValueError(
                f"source {task} has {model.n_states} states but its obs table {self.obs_tables[task].shape[0]} rows"
            )
        if self.n_actions is None:
            self.n_actions = model.n_actions
        elif model.n_actions != self.n_actions:
            raise ValueError(f"source {task} has {model.n_actions} actions, expected {self.n_actions}")
        return model

    def _compiled(self, model: TabularModel) -> tuple[np.ndarray, ...]:
        """(labels, succ, cdf, rew, initial CDF, terminal) of a drawn model, planned once per draw."""
        key = id(model)
        hit = self._cache.get(key)
        if hit is not None and hit[0] is model:
            return hit[1]
        labels = optimal_action_sets(model.transition, model.reward, self.planning_horizon, self.gamma)
        succ, cdf, rew = sparse_rows(model.transition, model.reward, model.terminal, model.transition_reward)
        init = np.cumsum(model.initial) / model.initial.sum()
        init[-1] = 1.0
        out = (labels, succ, cdf, rew, init, model.terminal.copy())
        if len(self._cache) >= self.cache_size:
            self._cache.pop(next(iter(self._cache)))
        self._cache[key] = (model, out)
        return out

    def sample(
        self,
        batch_size: int,
        rng: np.random.Generator,
        *,
        models_per_batch: int = 8,
        n_context: int | None = None,
        device: str | th.device = "cpu",
    ) -> dict[str, th.Tensor]:
        """One batch (tensors as :meth:`DPT.train_step` takes them, plus ``task`` and ``n_context``).

        :param batch_size: contexts in the batch.
        :param rng: numpy generator (all randomness).
        :param models_per_batch: distinct (task, model) draws; context ``b`` uses draw ``b % models_per_batch``.
        :param n_context: keep exactly this many transitions per context (default ``U{0..context_len}``).
        :param device: torch device of the tensors.
        """
        batch_size = positive_int("batch_size", batch_size)
        m = min(positive_int("models_per_batch", models_per_batch), batch_size)
        L, S = self.context_len, self.s_max
        tasks = rng.choice(len(self.sources), size=m, p=self.task_p)
        draws = [self._compiled(self._draw(int(t), rng)) for t in tasks]
        X = int(cast(int, self.n_actions))  # set by the draws just above
        k = max(d[1].shape[1] for d in draws)
        succ = np.zeros((m * S * X, k), dtype=np.int64)
        cdf = np.ones((m * S * X, k))
        rew = np.zeros((m * S * X, k))
        labels = np.full((m * S, X), 1.0 / X)
        init = np.ones((m, S))
        terminal = np.ones(m * S, dtype=bool)
        for j, (lab, sc, cd, rw, ini, term) in enumerate(draws):
            n_s = lab.shape[0]
            rows = slice(j * S * X, j * S * X + n_s * X)
            succ[rows, : sc.shape[1]], cdf[rows, : cd.shape[1]], rew[rows, : rw.shape[1]] = sc, cd, rw
            labels[j * S : j * S + n_s] = lab
            init[j, :n_s] = ini
            terminal[j * S : j * S + n_s] = term
        slot = np.arange(batch_size) % m
        obs_off = tasks[slot] * S
        state = (init[slot] > rng.random(batch_size)[:, None]).argmax(1)
        steps = np.zeros(batch_size, dtype=np.int64)
        eps = rng.random(batch_size) if self.behaviour == "mixed" else np.ones(batch_size)
        s_hist = np.zeros((batch_size, L + 1), dtype=np.int64)
        a_hist = np.zeros((batch_size, L), dtype=np.int64)
        r_hist = np.zeros((batch_size, L))
        n_hist = np.zeros((batch_size, L), dtype=np.int64)
        for t in range(L + 1):
            s_hist[:, t] = state
            if t == L:
                break
            act = rng.integers(X, size=batch_size)
            if self.behaviour == "mixed":
                lab = labels[slot * S + state]
                greedy = (lab.cumsum(1) > rng.random(batch_size)[:, None]).argmax(1)
                act = np.where(rng.random(batch_size) < eps, act, greedy)
            row = (slot * S + state) * X + act
            j = (cdf[row] > rng.random(batch_size)[:, None]).argmax(1)
            nxt = succ[row, j]
            a_hist[:, t], r_hist[:, t], n_hist[:, t] = act, rew[row, j], nxt
            steps += 1
            done = terminal[slot * S + nxt] | (steps >= self.max_steps)
            state = nxt
            if done.any():
                ids = np.flatnonzero(done)
                state[ids] = (init[slot[ids]] > rng.random(ids.size)[:, None]).argmax(1)
                steps[ids] = 0
        if n_context is None:
            n_ctx = rng.integers(L + 1, size=batch_size)
        else:
            if not 0 <= int(n_context) <= L:
                raise ValueError(f"n_context must lie in [0, {L}], got {n_context!r}")
            n_ctx = np.full(batch_size, int(n_context))
        visited = (rng.random(batch_size) * n_ctx).astype(np.int64)
        pick = np.where((rng.random(batch_size) < 0.5) | (n_ctx == 0), n_ctx, visited)
        query = s_hist[np.arange(batch_size), pick]
        mask = np.arange(L)[None, :] < n_ctx[:, None]

        def tensor(a: np.ndarray, dtype: th.dtype = th.float32) -> th.Tensor:
            return th.as_tensor(a, dtype=dtype, device=device)

        return dict(
            query_obs=tensor(self._obs[obs_off + query]),
            obs=tensor(self._obs[obs_off[:, None] + s_hist[:, :L]]),
            actions=tensor(a_hist, th.long),
            rewards=tensor(r_hist),
            next_obs=tensor(self._obs[obs_off[:, None] + n_hist]),
            mask=tensor(mask, th.bool),
            labels=tensor(labels[slot * S + query]),
            task=tensor(tasks[slot], th.long),
            n_context=tensor(n_ctx, th.long),
        )
