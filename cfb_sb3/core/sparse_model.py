"""Sparse tabular models: per ``(s, x)`` only the successors with mass, and the padded rows the vectorised envs step in.

:class:`SparseTabularModel` is the sparse twin of :class:`~cfb_sb3.core.cmdp.TabularModel` (CSR rows ``s * X + x``):
what :class:`~cfb_sb3.posterior.sampler.PosteriorSampler` draws from :class:`~cfb_sb3.identification.sparse.SparseBounds`,
with exact planning (:meth:`SparseTabularModel.q_values`, :meth:`SparseTabularModel.plan`) and evaluation
(:meth:`SparseTabularModel.evaluate`) by sparse matrix products.  :func:`sparse_rows` turns a dense model into
padded rows (one per ``(state, action)``, ``K`` wide: the largest support), the layout the environments, the
samplers that draw rows lazily (:mod:`cfb_sb3.posterior.row_draws`) and the benchmark read.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from cfb_sb3.core.cmdp import TabularModel, _as_policy
from cfb_sb3.core.csr import rows_of

__all__ = ["SparseTabularModel", "inverse_cdf_rows", "sparse_rows"]


def sparse_rows(
    transition: np.ndarray,
    reward: np.ndarray,
    terminal: np.ndarray,
    transition_reward: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Padded sparse rows of a tabular model, for inverse-CDF sampling.

    :param transition: (S, X, S) row-stochastic ``T`` (rows of terminal states are ignored).
    :param reward: (S, X) expected reward, emitted when ``transition_reward`` is None.
    :param terminal: (S,) bool; terminal rows become zero-reward self-loops (they are never stepped from).
    :param transition_reward: optional (S, X, S) reward of the transition ``s -x-> s'``.
    :return: ``(succ, cdf, rew)``, each of shape (S * X, K) with ``K`` the largest support size:
        successor indices, the row's CDF (last real entry exactly 1, pads 1) and the reward emitted
        on landing in each successor.
    """
    T = np.asarray(transition, dtype=np.float64)
    terminal = np.asarray(terminal, dtype=bool)
    if T.ndim != 3 or T.shape[0] != T.shape[2] or terminal.shape != (T.shape[0],):
        raise ValueError(f"transition must be (S, X, S) and terminal (S,), got {T.shape} and {terminal.shape}")
    n_s, n_x, _ = T.shape
    # one dense pass (nonzero); everything else works on the few non-zero entries
    flat = np.flatnonzero(T != 0.0)  # (nonzero on a bool array is ~5x faster than on floats)
    vals = T.ravel()[flat]
    row, col = np.divmod(flat, n_s)
    if vals.size and vals.min() < -1e-12:
        i = int(vals.argmin())
        s, x = divmod(int(row[i]), n_x)
        raise ValueError(f"transition[{s}, {x}, {col[i]}] = {vals[i]} is negative; rows must be probability vectors")
    live_rows = np.repeat(~terminal, n_x)
    sums = np.bincount(row, weights=vals, minlength=n_s * n_x)
    bad = (np.abs(sums - 1.0) > 1e-6) & live_rows
    if bad.any():
        s, x = divmod(int(np.flatnonzero(bad)[0]), n_x)
        raise ValueError(f"transition[{s}, {x}] sums to {sums[s * n_x + x]}, expected 1 (a distribution over next states)")
    keep = (vals > 0.0) & live_rows[row]
    flat, vals, row, col = flat[keep], vals[keep], row[keep], col[keep]
    counts = np.bincount(row, minlength=n_s * n_x)
    k = max(int(counts.max(initial=0)), 1)
    pos = np.arange(flat.size) - (np.cumsum(counts) - counts)[row]
    succ = np.zeros((n_s * n_x, k), dtype=np.int64)
    succ[row, pos] = col
    probs = np.zeros((n_s * n_x, k))
    probs[row, pos] = vals
    rew = np.zeros((n_s * n_x, k))
    if transition_reward is not None:
        rew[row, pos] = np.asarray(transition_reward, dtype=np.float64).ravel()[flat]
    else:
        rew[row, pos] = np.asarray(reward, dtype=np.float64).ravel()[row]
    term_rows = (np.flatnonzero(terminal)[:, None] * n_x + np.arange(n_x)).ravel()
    succ[term_rows, 0] = term_rows // n_x
    probs[term_rows, 0] = 1.0
    rew[term_rows] = 0.0
    cdf = np.cumsum(probs, axis=1)
    cdf /= cdf[:, -1:]
    return succ, cdf, rew


@dataclass
class SparseTabularModel:
    """An interventional tabular model with sparse rows: ``T[s, x, ·]`` on the successors
    ``indices[indptr[r]:indptr[r + 1]]`` of row ``r = s * X + x``.

    :param indptr: (S * X + 1,) row pointers.
    :param indices: (nnz,) successors, sorted within a row.
    :param probs: (nnz,) ``T(s, x, s')``; every row sums to 1.
    :param reward: (S, X) expected reward ``R(s, x)``.
    :param terminal: (S,) bool, absorbing zero-reward states.
    :param initial: (S,) initial state distribution.
    :param transition_reward: optional (nnz,) reward of each transition (environments emit it, else ``reward``).
    """

    indptr: np.ndarray
    indices: np.ndarray
    probs: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray
    initial: np.ndarray
    transition_reward: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.indptr = np.asarray(self.indptr, dtype=np.int64)
        self.indices = np.asarray(self.indices, dtype=np.int64)
        self.probs = np.asarray(self.probs, dtype=np.float64)
        self.reward = np.asarray(self.reward, dtype=np.float64)
        self.terminal = np.asarray(self.terminal, dtype=bool)
        self.initial = np.asarray(self.initial, dtype=np.float64)
        n_s = self.terminal.shape[0]
        if self.reward.ndim != 2 or self.reward.shape[0] != n_s or self.initial.shape != (n_s,):
            raise ValueError(
                f"reward must be (S, X) and terminal, initial (S,); got {self.reward.shape}, {self.initial.shape}"
            )
        n_rows = self.reward.size
        if self.indptr.shape != (n_rows + 1,) or self.indices.shape != self.probs.shape or self.indptr[-1] != len(self.probs):
            raise ValueError(f"indptr must have S * X + 1 = {n_rows + 1} entries ending at len(probs) = {len(self.probs)}")
        if self.transition_reward is not None:
            self.transition_reward = np.asarray(self.transition_reward, dtype=np.float64)
            if self.transition_reward.shape != self.probs.shape:
                raise ValueError("transition_reward must have the shape of probs")

    @property
    def n_states(self) -> int:
        return int(self.terminal.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.reward.shape[1])

    @property
    def nnz(self) -> int:
        return len(self.probs)

    def transition_matrix(self) -> sp.csr_matrix:
        """(S * X, S) ``T`` as a ``scipy.sparse`` matrix (row ``s * X + x``)."""
        return sp.csr_matrix((self.probs, self.indices, self.indptr), shape=(self.reward.size, self.n_states))

    @classmethod
    def from_dense(cls, model: TabularModel) -> SparseTabularModel:
        """The sparse form of a dense :class:`~cfb_sb3.core.cmdp.TabularModel` (its non-zero transitions)."""
        n_s, n_x = model.n_states, model.n_actions
        flat, succ = np.nonzero(model.transition.reshape(n_s * n_x, n_s))
        indptr = np.zeros(n_s * n_x + 1, dtype=np.int64)
        np.cumsum(np.bincount(flat, minlength=n_s * n_x), out=indptr[1:])
        tr = None if model.transition_reward is None else model.transition_reward.reshape(n_s * n_x, n_s)[flat, succ]
        probs = model.transition.reshape(n_s * n_x, n_s)[flat, succ]
        return cls(indptr, succ, probs, model.reward.copy(), model.terminal.copy(), model.initial.copy(), tr)

    def to_dense(self) -> TabularModel:
        """The same model as a dense :class:`~cfb_sb3.core.cmdp.TabularModel` (small worlds)."""
        n_s, n_x = self.n_states, self.n_actions
        rows = rows_of(self.indptr)
        T = np.zeros((n_s * n_x, n_s))
        np.add.at(T, (rows, self.indices), self.probs)
        TR: np.ndarray | None = None
        if self.transition_reward is not None:
            flat_tr = np.zeros((n_s * n_x, n_s))
            flat_tr[rows, self.indices] = self.transition_reward
            TR = flat_tr.reshape(n_s, n_x, n_s)
        return TabularModel(T.reshape(n_s, n_x, n_s), self.reward.copy(), self.terminal.copy(), self.initial.copy(), TR)

    def padded_rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(succ, prob, reward)``, each (S * X, K): the rows padded to the widest (pads: probability 0), terminal rows a
        zero-reward self-loop, rewards the transition rewards (or the row's expected reward)."""
        n_s, n_x = self.n_states, self.n_actions
        rows = rows_of(self.indptr)
        live = ~self.terminal[rows // n_x] & (self.probs > 0)
        rows, succ, probs = rows[live], self.indices[live], self.probs[live]
        rew = self.reward.reshape(-1)[rows] if self.transition_reward is None else self.transition_reward[live]
        counts = np.bincount(rows, minlength=n_s * n_x)
        k = max(int(counts.max(initial=0)), 1)
        pos = np.arange(len(rows)) - np.repeat(np.cumsum(counts) - counts, counts)
        out_s = np.zeros((n_s * n_x, k), dtype=np.int64)
        out_p = np.zeros((n_s * n_x, k))
        out_r = np.zeros((n_s * n_x, k))
        out_s[rows, pos], out_p[rows, pos], out_r[rows, pos] = succ, probs, rew
        t_rows = (np.flatnonzero(self.terminal)[:, None] * n_x + np.arange(n_x)).ravel()
        out_s[t_rows, 0] = t_rows // n_x
        out_p[t_rows, 0] = 1.0
        out_r[t_rows] = 0.0
        return out_s, out_p, out_r

    # ------------------------------------------------------------------ planning and evaluation
    def q_values(self, horizon: int, gamma: float) -> np.ndarray:
        """Finite-horizon optimal ``Q_t(s, x)``, shape (H, S, X) (:func:`cfb_sb3.core.cmdp.q_values` by sparse products)."""
        T = self.transition_matrix()
        n_s, n_x = self.n_states, self.n_actions
        out = np.empty((int(horizon), n_s, n_x))
        value = np.zeros(n_s)
        for t in reversed(range(int(horizon))):
            q = self.reward + gamma * (T @ value).reshape(n_s, n_x)
            out[t] = q
            value = q.max(-1)
        return out

    def plan(self, horizon: int, gamma: float, *, stationary: bool = True) -> np.ndarray:
        """Optimal policy by backward induction (:func:`cfb_sb3.core.cmdp.plan_optimal_policy`)."""
        greedy = np.eye(self.n_actions)[self.q_values(horizon, gamma).argmax(-1)]
        return greedy[0] if stationary else greedy

    def evaluate(self, policy: np.ndarray, horizon: int, gamma: float) -> float:
        """Exact expected discounted return of a policy (:func:`cfb_sb3.core.cmdp.evaluate_policy`).

        :param policy: (S, X), (H, S, X) or (S,).
        """
        T = self.transition_matrix()
        n_s, n_x = self.n_states, self.n_actions
        pi = _as_policy(policy, n_s, n_x)
        value = np.zeros(n_s)
        for t in reversed(range(int(horizon))):
            pi_t = pi[t] if pi.ndim == 3 else pi
            q = self.reward + gamma * (T @ value).reshape(n_s, n_x)
            value = np.einsum("sx,sx->s", pi_t, q)
        return float(self.initial @ value)

    def state_transition(self, policy: np.ndarray) -> sp.csr_matrix:
        """(S, S) ``P(s' | s) = Σ_x π(x | s) T(s, x, s')`` of a stationary (S, X) policy, sparse."""
        n_s, n_x = self.n_states, self.n_actions
        rows = rows_of(self.indptr)
        weights = np.asarray(policy, dtype=np.float64).reshape(-1)[rows] * self.probs
        return sp.csr_matrix((weights, (rows // n_x, self.indices)), shape=(n_s, n_s))


def inverse_cdf_rows(model: TabularModel | SparseTabularModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(succ, cdf, rew)``, each (S * X, K), of a dense or sparse model: :func:`sparse_rows` of a dense one, the
    padded rows of a sparse one with their CDF (last real entry 1); the tables an env inverts a uniform through."""
    if isinstance(model, SparseTabularModel):
        succ, prob, rew = model.padded_rows()
        cdf = np.cumsum(prob, axis=1)
        cdf /= cdf[:, -1:]
        return succ, cdf, rew
    return sparse_rows(model.transition, model.reward, model.terminal, model.transition_reward)
