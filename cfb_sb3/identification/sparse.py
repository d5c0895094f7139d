"""The identified set in memory proportional to the data: sparse statistics and bounds (paper §3.1, appendix C).

:mod:`cfb_sb3.identification.bounds` stores dense (S, X, S) and (S, S) arrays, which a problem of 10,000 states cannot
afford although its data and its support hold a few successors per state.  Here the same quantities are kept per
``(s, x)`` row, for the support's successors only, in CSR form (rows ``s * X + x``, successors sorted):

* :class:`SparseStatistics`: ``p(x | s)``, ``r(s, x)`` (dense (S, X)); the observed cells ``p(s' | x, s)`` and counts;
  the observed landing pairs ``(s, s')`` with ``g(s, s') = E[Y | s, s']``;
* :class:`SparseBounds`: Eqs. (5)–(8) (or (13)–(14)) on the support's entries, the reward bounds, the weak
  shrinkage, the landing rewards the reward model identifies (``"potential"``:
  :func:`~cfb_sb3.identification.reward_fit.fit_potential_pairs`).

The rules are those of :func:`cfb_sb3.identification.bounds.bounds_from_statistics`, and on a small world
:meth:`SparseBounds.to_dense` gives the same :class:`~cfb_sb3.identification.bounds.CausalBounds`.  A ``(s, x)`` whose
support is empty after adding the observed successors is assumption-free (every state), which would cost ``S``
entries: with ``support="observed"`` these are the non-terminal states the data never left (typically the last
state of a truncated episode).  A state all of whose rows are so (:attr:`SparseBounds.vacuous`) keeps them
implicit: no entries, ``T ∈ [0, 1]`` towards every state and ``R ∈ [a, b]`` (``p(x | s) = 0``), which is what the
dense path's filled rows say; only the other empty rows (a state the support covers for some actions only, and
every empty row under ``reward_model="potential"``, whose fit sees the filling as edges) take their ``S`` entries.
:class:`~cfb_sb3.posterior.sampler.PosteriorSampler` draws from :class:`SparseBounds` row by row
(:mod:`cfb_sb3.posterior.row_draws`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeAlias, cast

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from cfb_sb3.core.csr import csr_pointers, lookup, reduce_rows, rows_of
from cfb_sb3.core.sparse_model import SparseTabularModel
from cfb_sb3.identification.dense import CausalBounds, ObservationalStatistics
from cfb_sb3.identification.observations import (
    LANDING_REWARD_MODELS,
    REWARD_MODELS,
    SUPPORTS,
    BoundsView,
    DataLike,
    StatisticsView,
    Support,
    Terminal,
    _check_size,
    parse_transitions,
)
from cfb_sb3.identification.reward_fit import DEFAULT_TOLERANCE, DiscountLike, PotentialFit, fit_potential_pairs


__all__ = [
    "MAX_ENTRIES",
    "SparseBounds",
    "SparseStatistics",
    "SparseSupport",
    "sparse_bounds_from_statistics",
    "sparse_statistics",
    "sparse_statistics_from_data",
]

#: the most support entries a sparse identified set may hold (about 40 bytes each)
MAX_ENTRIES = 2**28

#: a support as the sparse bounds take it: a name, an (S, X, S) bool array or an (S * X, S) ``scipy.sparse`` matrix
SparseSupport: TypeAlias = Support | sp.spmatrix


# --------------------------------------------------------------------------- statistics
@dataclass
class SparseStatistics(StatisticsView):
    """Observational quantities of one task with the transitions kept sparse.

    :param p_x: (S, X) ``p(x | s)``; zero rows for unvisited and terminal states.
    :param r: (S, X) ``r(s, x) = E[Y | s, x]`` (zero where unseen).
    :param indptr: (S * X + 1,) row pointers of the observed cells.
    :param indices: (n,) their successors ``s'``.
    :param p_next: (n,) ``p(s' | x, s)``.
    :param pair_indptr: (S + 1,) pointers of the observed landing pairs ``(s, s')`` (any action).
    :param pair_indices: (k,) their landing states.
    :param landing_reward: (k,) ``g(s, s') = E[Y | s, s']``.
    :param visited: (S,) bool, the non-terminal states with observed decisions.
    :param terminal: (S,) bool, absorbing zero-reward states.
    :param initial: (S,) initial state distribution.
    :param reward_range: ``(a, b)`` containing every reward.
    :param counts: (n,) ``n(s, x, s')`` (``None`` for exact statistics).
    :param pair_counts: (k,) ``n(s, s')`` (``None`` for exact statistics).
    """

    p_x: np.ndarray
    r: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    p_next: np.ndarray
    pair_indptr: np.ndarray
    pair_indices: np.ndarray
    landing_reward: np.ndarray
    visited: np.ndarray
    terminal: np.ndarray
    initial: np.ndarray
    reward_range: tuple[float, float]
    counts: np.ndarray | None = None
    pair_counts: np.ndarray | None = None

    @property
    def joint(self) -> np.ndarray:
        """(n,) ``p(s', x | s)`` of the observed cells."""
        return self.p_x.reshape(-1)[rows_of(self.indptr)] * self.p_next

    def to_dense(self) -> ObservationalStatistics:
        """The same statistics as dense arrays (small worlds).

        :return: :class:`~cfb_sb3.identification.bounds.ObservationalStatistics`.
        """
        n_s, n_x = self.n_states, self.n_actions
        rows = rows_of(self.indptr)
        p_next = np.zeros((n_s * n_x, n_s))
        p_next[rows, self.indices] = self.p_next
        counts: np.ndarray | None = None
        if self.counts is not None:
            flat_counts = np.zeros((n_s * n_x, n_s))
            flat_counts[rows, self.indices] = self.counts
            counts = flat_counts.reshape(n_s, n_x, n_s)
        src = rows_of(self.pair_indptr)
        g = np.zeros((n_s, n_s))
        g[src, self.pair_indices] = self.landing_reward
        seen = np.zeros((n_s, n_s), dtype=bool)
        seen[src, self.pair_indices] = True
        return ObservationalStatistics(
            self.p_x.copy(),
            p_next.reshape(n_s, n_x, n_s),
            self.r.copy(),
            g,
            seen,
            self.visited.copy(),
            self.terminal.copy(),
            self.initial.copy(),
            self.reward_range,
            counts,
        )


def sparse_statistics(stats: ObservationalStatistics) -> SparseStatistics:
    """The sparse form of dense statistics (e.g. :func:`~cfb_sb3.identification.bounds.exact_statistics` of a small world)."""
    n_s, n_x = stats.n_states, stats.n_actions
    flat, succ = np.nonzero(stats.p_next.reshape(n_s * n_x, n_s) > 0)
    src, dst = np.nonzero(stats.landing_seen)
    counts = pair_counts = None
    if stats.counts is not None:
        counts = stats.counts.reshape(n_s * n_x, n_s)[flat, succ]
        pair_counts = stats.counts.sum(1)[src, dst]
    return SparseStatistics(
        p_x=stats.p_x.copy(),
        r=stats.r.copy(),
        indptr=csr_pointers(flat, n_s * n_x),
        indices=succ.astype(np.int64),
        p_next=stats.p_next.reshape(n_s * n_x, n_s)[flat, succ],
        pair_indptr=csr_pointers(src, n_s),
        pair_indices=dst.astype(np.int64),
        landing_reward=stats.landing_reward[src, dst],
        visited=stats.visited.copy(),
        terminal=stats.terminal.copy(),
        initial=stats.initial.copy(),
        reward_range=stats.reward_range,
        counts=counts,
        pair_counts=pair_counts,
    )


def sparse_statistics_from_data(
    data: DataLike,
    n_states: int,
    n_actions: int,
    reward_range: tuple[float, float],
    terminal: Terminal = None,
    task: int | None = None,
) -> SparseStatistics:
    """:func:`~cfb_sb3.identification.bounds.statistics_from_data` in memory proportional to the data (same arguments)."""
    n_s = _check_size("n_states", n_states)
    n_x = _check_size("n_actions", n_actions)
    parsed = parse_transitions(data, n_s, n_x, reward_range, terminal, task)
    s, x, s2, y = parsed.state, parsed.action, parsed.next_state, parsed.reward
    row = s * n_x + x
    cells, n_cell = np.unique(row * n_s + s2, return_counts=True)
    n_sx = np.bincount(row, minlength=n_s * n_x).astype(np.float64)
    n_s_ = n_sx.reshape(n_s, n_x).sum(1)
    y_sx = np.bincount(row, weights=y, minlength=n_s * n_x)
    pairs, pair_of, n_pair = np.unique(s * n_s + s2, return_inverse=True, return_counts=True)
    y_pair = np.bincount(pair_of.ravel(), weights=y, minlength=len(pairs))
    cell_row = cells // n_s
    p_x = np.divide(n_sx.reshape(n_s, n_x), n_s_[:, None], out=np.zeros((n_s, n_x)), where=n_s_[:, None] > 0)
    r = np.divide(y_sx, n_sx, out=np.zeros(n_s * n_x), where=n_sx > 0).reshape(n_s, n_x)
    return SparseStatistics(
        p_x=p_x,
        r=r,
        indptr=csr_pointers(cell_row, n_s * n_x),
        indices=cells % n_s,
        p_next=n_cell / n_sx[cell_row],
        pair_indptr=csr_pointers(pairs // n_s, n_s),
        pair_indices=pairs % n_s,
        landing_reward=y_pair / n_pair,
        visited=n_s_ > 0,
        terminal=parsed.terminal,
        initial=parsed.initial,
        reward_range=parsed.reward_range,
        counts=n_cell.astype(np.float64),
        pair_counts=n_pair.astype(np.float64),
    )


# --------------------------------------------------------------------------- bounds
@dataclass
class SparseBounds(BoundsView):
    """The identified set of one task with the transition bounds on the support's entries only.

    :param statistics: the sparse observational statistics.
    :param indptr: (S * X + 1,) row pointers of the support (rows ``s * X + x``; terminal rows: a self-loop).
    :param indices: (nnz,) successors on the support, sorted within a row.
    :param transition_lower: (nnz,) lower bound on ``T`` (Eq. 5, or Eq. 13).
    :param transition_upper: (nnz,) upper bound on ``T`` (Eq. 6, or Eq. 13).
    :param reward_lower: (S, X) lower bound on ``R`` (Eq. 7, or Eq. 14).
    :param reward_upper: (S, X) upper bound on ``R`` (Eq. 8, or Eq. 14).
    :param joint: (nnz,) ``p(s', x | s)`` on the support (0 off the observed cells).
    :param p_next: (nnz,) ``p(s' | x, s)`` on the support.
    :param counts: (nnz,) ``n(s, x, s')`` on the support (``None`` for exact statistics).
    :param landing_known: (nnz,) bool: the landing reward ``g(s, s')`` is identified (observed, or fitted).
    :param landing_value: (nnz,) that reward (0 where not identified).
    :param reward_model: ``"potential"``, ``"transition"`` or ``"manski"``.
    :param shrink: (S, X) the weak-confounding ``λ`` (1 for Manski bounds).
    :param alpha: weak-confounding ``α`` (``None`` for Manski bounds).
    :param beta: weak-confounding ``β``.
    :param potential_fit: the landing-reward fit of ``reward_model="potential"``.
    :param vacuous: (S,) bool, the non-terminal states whose rows are all assumption-free, kept implicit: no entries
        in ``indptr``, every state a successor with ``0 ≤ T ≤ 1`` (``None``: none).
    """

    statistics: SparseStatistics
    indptr: np.ndarray
    indices: np.ndarray
    transition_lower: np.ndarray
    transition_upper: np.ndarray
    reward_lower: np.ndarray
    reward_upper: np.ndarray
    joint: np.ndarray
    p_next: np.ndarray
    counts: np.ndarray | None
    landing_known: np.ndarray
    landing_value: np.ndarray
    reward_model: str
    shrink: np.ndarray
    alpha: float | None = None
    beta: float | None = None
    potential_fit: PotentialFit | None = None
    vacuous: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.vacuous is None:
            self.vacuous = np.zeros(self.n_states, dtype=bool)

    @property
    def nnz(self) -> int:
        return int(self.indptr[-1])

    @property
    def vacuous_rows(self) -> np.ndarray:
        """(S * X,) bool, the implicit rows (those of :attr:`vacuous` states)."""
        assert self.vacuous is not None
        return np.repeat(self.vacuous, self.n_actions)

    @property
    def rows(self) -> np.ndarray:
        """(nnz,) the row ``s * X + x`` of every support entry."""
        return rows_of(self.indptr)

    def support_matrix(self) -> sp.csr_matrix:
        """(S * X, S) boolean support as a ``scipy.sparse`` matrix: the explicit entries (a :attr:`vacuous` state's rows,
        every state, are left empty)."""
        n_s, n_x = self.n_states, self.n_actions
        data = np.ones(self.nnz, dtype=bool)
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(n_s * n_x, n_s))

    def contains(self, model: SparseTabularModel, atol: float = 1e-9) -> bool:
        """Whether a model lies inside the bounds: a :class:`~cfb_sb3.core.sparse_model.SparseTabularModel` (or any model
        with ``indptr``, ``indices``, ``probs`` and ``reward``), nothing off the support."""
        n_s = self.n_states
        keys = self.rows * n_s + self.indices
        m_keys = rows_of(np.asarray(model.indptr)) * n_s + np.asarray(model.indices)
        probs = np.asarray(model.probs)
        on, at = lookup(m_keys, keys)
        on_vacuous = self.vacuous_rows[rows_of(np.asarray(model.indptr))]  # anywhere, in [0, 1]
        if np.any(probs[~on & ~on_vacuous] > atol):  # mass off the support
            return False
        value = np.zeros(len(keys))
        np.add.at(value, at[on], probs[on])
        ok = bool(np.all(value >= self.transition_lower - atol) and np.all(value <= self.transition_upper + atol))
        R = np.asarray(model.reward)
        return ok and bool(np.all(R >= self.reward_lower - atol) and np.all(R <= self.reward_upper + atol))

    def to_dense(self) -> CausalBounds:
        """The same bounds as dense arrays (:class:`~cfb_sb3.identification.bounds.CausalBounds`; small worlds, tests)."""
        n_s, n_x = self.n_states, self.n_actions
        rows = self.rows

        def dense(values: np.ndarray, dtype: npt.DTypeLike = np.float64) -> np.ndarray:
            out = np.zeros((n_s * n_x, n_s), dtype=dtype)
            out[rows, self.indices] = values
            return out.reshape(n_s, n_x, n_s)

        support = dense(np.ones(self.nnz, dtype=bool), bool)
        upper = dense(self.transition_upper)
        support[self.vacuous] = True  # the implicit rows: every state, 0 <= T <= 1
        upper[self.vacuous] = 1.0
        return CausalBounds(
            dense(self.transition_lower),
            upper,
            self.reward_lower.copy(),
            self.reward_upper.copy(),
            self.statistics.to_dense(),
            support,
            self.reward_model,
            self.shrink.copy(),
            self.alpha,
            self.beta,
            self.potential_fit,
        )


def _support_entries(
    support: SparseSupport, stats: SparseStatistics, local_support: SparseSupport | None
) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(row, succ, given_as_array)`` of the support as given (before the observed cells are added)."""
    n_s, n_x = stats.n_states, stats.n_actions
    obs_rows = rows_of(stats.indptr)
    if isinstance(support, str):
        if support == "local":
            if local_support is None:
                raise ValueError(
                    "support='local' needs the domain's geometry: pass local_support=, an (S, X, S) bool array or an "
                    "(S * X, S) scipy.sparse matrix of the successors a move can reach, or pass it as support"
                )
            return _support_entries(local_support, stats, None)
        if support == "all":
            if n_s * n_x * n_s > MAX_ENTRIES:
                raise ValueError(f"support='all' needs S * X * S = {n_s * n_x * n_s:,} entries, above {MAX_ENTRIES:,}")
            row = np.repeat(np.arange(n_s * n_x), n_s)
            return row, np.tile(np.arange(n_s), n_s * n_x), False
        if support == "observed":  # the successors seen from s under any action, for every action of s
            src = obs_rows // n_x
            keys = np.unique(src * n_s + stats.indices)
            p_src, p_dst = keys // n_s, keys % n_s
            row = (p_src[:, None] * n_x + np.arange(n_x)).ravel()
            return row, np.repeat(p_dst, n_x), False
        raise ValueError(f"unknown support {support!r}; expected one of {list(SUPPORTS)}, an array or a scipy.sparse matrix")
    if sp.issparse(support):
        mat = sp.coo_matrix(support)
        if mat.shape != (n_s * n_x, n_s):
            raise ValueError(f"a sparse support must have shape (S * X, S)={(n_s * n_x, n_s)}, got {mat.shape}")
        keep = mat.data != 0
        return mat.row[keep].astype(np.int64), mat.col[keep].astype(np.int64), True
    arr = np.asarray(support)
    if arr.shape != (n_s, n_x, n_s):
        raise ValueError(f"support array must have shape (S, X, S)={(n_s, n_x, n_s)}, got {arr.shape}")
    if arr.dtype != bool and not np.all(np.isin(arr, (0, 1))):
        raise ValueError("support array must be boolean (or 0/1)")
    row, succ = np.nonzero(arr.reshape(n_s * n_x, n_s).astype(bool))
    return row.astype(np.int64), succ.astype(np.int64), True


def sparse_bounds_from_statistics(
    stats: SparseStatistics,
    support: SparseSupport = "observed",
    reward_model: str = "transition",
    alpha: float | None = None,
    beta: float | None = None,
    local_support: SparseSupport | None = None,
    reward_tolerance: float = DEFAULT_TOLERANCE,
    reward_discount: DiscountLike = None,
) -> SparseBounds:
    """:func:`~cfb_sb3.identification.bounds.bounds_from_statistics` on sparse statistics (same arguments and rules; a support
    array may also be an (S * X, S) ``scipy.sparse`` matrix, row ``s * X + x``)."""
    if reward_model not in REWARD_MODELS:
        raise ValueError(f"unknown reward_model {reward_model!r}; expected one of {list(REWARD_MODELS)}")
    if (alpha is None) != (beta is None):
        raise ValueError(f"give both alpha and beta or neither, got alpha={alpha!r}, beta={beta!r}")
    weak = alpha is not None and beta is not None
    al = be = 0.0
    if weak:
        al, be = float(cast(float, alpha)), float(cast(float, beta))
        for name, v in (("alpha", al), ("beta", be)):
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
    n_s, n_x = stats.n_states, stats.n_actions
    n_rows = n_s * n_x
    term = stats.terminal
    term_rows = np.repeat(term, n_x)
    obs_rows = rows_of(stats.indptr)
    obs_keys = obs_rows * n_s + stats.indices  # sorted

    # the support: as given, plus the observed cells (the truth stays inside)
    g_row, g_succ, as_array = _support_entries(support, stats, local_support)
    keys = np.union1d(g_row * n_s + g_succ, obs_keys)
    given_keys = np.unique(g_row * n_s + g_succ) if as_array else None
    row = keys // n_s
    empty = ~np.isin(np.arange(n_rows), row) & ~term_rows  # nothing known about where (s, x) leads: every state
    # states whose every row is empty (the data never left them, the support gives nothing): kept implicit
    vacuous = empty.reshape(n_s, n_x).all(1) if reward_model != "potential" else np.zeros(n_s, dtype=bool)
    empty &= ~np.repeat(vacuous, n_x)
    if empty.any():
        n_full = int(empty.sum())
        if len(keys) + n_full * n_s > MAX_ENTRIES:
            why = (
                "reward_model='potential' keeps them explicit (its fit joins them to every state): use 'transition' or "
                "'manski' to keep the rows of states the data never left implicit, "
                if reward_model == "potential"
                else ""
            )
            raise ValueError(
                f"{n_full:,} (s, x) rows have no support (e.g. states the data never left) and would each take all "
                f"{n_s:,} states: {n_full * n_s:,} entries, above {MAX_ENTRIES:,}; {why}pass a support array that covers "
                f"them or mark such states terminal"
            )
        full = np.flatnonzero(empty)
        keys = np.union1d(keys, (full[:, None] * n_s + np.arange(n_s)).ravel())
        row = keys // n_s
    # terminal rows: a self-loop only
    keep = ~term_rows[row]
    t_rows = np.flatnonzero(term_rows)
    keys = np.union1d(keys[keep], t_rows * n_s + t_rows // n_x)
    row, succ = keys // n_s, keys % n_s
    indptr = csr_pointers(row, n_rows)

    found, at = lookup(keys, obs_keys)
    p_next = np.where(found, stats.p_next[at] if len(obs_keys) else 0.0, 0.0)
    counts = None if stats.counts is None else np.where(found, stats.counts[at] if len(obs_keys) else 0.0, 0.0)
    p_x_row = stats.p_x.reshape(-1)
    miss = stats.misaligned.reshape(-1)
    joint = p_x_row[row] * p_next

    # landing rewards on the support's pairs: observed, or from the potential fit
    src = row // n_x
    pair_src = rows_of(stats.pair_indptr)
    pair_keys = pair_src * n_s + stats.pair_indices
    seen, at_p = lookup(src * n_s + succ, pair_keys)
    value = np.where(seen, stats.landing_reward[at_p] if len(pair_keys) else 0.0, 0.0)
    known = seen.copy()
    fit = None
    a, b = stats.reward_range
    if reward_model == "potential":  # components from the support as given (not the assumption-free filling)
        if as_array:
            assert given_keys is not None
            graph_keys = np.union1d(given_keys, obs_keys)
        else:
            graph_keys = keys
        graph_pairs = np.unique((graph_keys // n_s) // n_x * n_s + graph_keys % n_s)
        fit = fit_potential_pairs(
            n_s,
            pair_src,
            stats.pair_indices,
            stats.landing_reward,
            term,
            support=(graph_pairs // n_s, graph_pairs % n_s),
            weight=stats.pair_counts,
            tolerance=reward_tolerance,
            discount=reward_discount,
        )
        predicted, reached = fit.predict_pairs(src, succ)
        known = seen | reached
        value = np.where(seen, value, np.where(reached, np.clip(predicted, a, b), 0.0))

    # Eq. (5) and Eq. (6)
    t_lower = joint.copy()
    t_upper = np.minimum(joint + miss[row], 1.0)

    if reward_model in LANDING_REWARD_MODELS:
        r_obs = np.bincount(row, weights=p_next * value, minlength=n_rows)  # Σ_s' p(s' | x, s) g(s, s')
        # vacuous rows (no entries): every landing unidentified, [a, b]
        g_min = reduce_rows(np.minimum, np.where(known, value, a), indptr, a)
        g_max = reduce_rows(np.maximum, np.where(known, value, b), indptr, b)
    else:
        # Eq. (7) and Eq. (8)
        r_obs = stats.r.reshape(-1).copy()
        g_min = np.full(n_rows, a)
        g_max = np.full(n_rows, b)
    r_lower = p_x_row * r_obs + miss * g_min
    r_upper = p_x_row * r_obs + miss * g_max

    seen_row = p_x_row > 0
    shrink = np.ones(n_rows)
    if weak:
        # Eq. (13), intersected with [0, 1] and with Manski's bounds
        on = seen_row[row]
        t_lower = np.where(on, np.maximum(t_lower, np.clip(p_next - al * miss[row], 0.0, 1.0)), t_lower)
        t_upper = np.where(on, np.minimum(t_upper, np.clip(p_next + be * miss[row], 0.0, 1.0)), t_upper)
        # Eq. (14), intersected with Manski's
        r_lower = np.where(seen_row, np.maximum(r_lower, r_obs - al * miss), r_lower)
        r_upper = np.where(seen_row, np.minimum(r_upper, r_obs + be * miss), r_upper)
        shrink = _row_shrink(indptr, p_next, seen_row, r_obs, g_min, g_max, al, be)

    # observed terminal states: absorbing, zero reward
    t_entries = term_rows[row]
    t_lower[t_entries] = 1.0
    t_upper[t_entries] = 1.0
    r_lower[term_rows] = 0.0
    r_upper[term_rows] = 0.0
    shape = (n_s, n_x)
    return SparseBounds(
        statistics=stats,
        indptr=indptr,
        indices=succ,
        transition_lower=t_lower,
        transition_upper=t_upper,
        reward_lower=r_lower.reshape(shape),
        reward_upper=r_upper.reshape(shape),
        joint=joint,
        p_next=p_next,
        counts=counts,
        landing_known=known,
        landing_value=value,
        reward_model=reward_model,
        shrink=shrink.reshape(shape),
        alpha=alpha,
        beta=beta,
        potential_fit=fit,
        vacuous=vacuous,
    )


def _row_shrink(
    indptr: np.ndarray,
    p_next: np.ndarray,
    seen: np.ndarray,
    r_obs: np.ndarray,
    g_min: np.ndarray,
    g_max: np.ndarray,
    alpha: float,
    beta: float,
) -> np.ndarray:
    """:func:`cfb_sb3.identification.bounds.weak_shrink` per CSR row (rows without entries, vacuous ones, are unseen: 1)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        lam_down = reduce_rows(np.minimum, np.where(p_next > 0, alpha / p_next, np.inf), indptr, np.inf)
        up_room = 1.0 - p_next
        lam_up = reduce_rows(np.minimum, np.where(up_room > 0, beta / up_room, np.inf), indptr, np.inf)
        lam_r_down = np.where(r_obs - g_min > 0, alpha / (r_obs - g_min), np.inf)
        lam_r_up = np.where(g_max - r_obs > 0, beta / (g_max - r_obs), np.inf)
    lam = np.minimum.reduce([np.ones_like(lam_down), lam_down, lam_up, lam_r_down, lam_r_up])
    return np.where(seen, lam, 1.0)
