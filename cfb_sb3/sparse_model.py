"""Sparse rows of tabular models: the padded ``(successors, CDF, rewards)`` layout the vectorised envs step in.

:func:`sparse_rows` turns a dense model into padded rows (one per ``(state, action)``, ``K`` wide: the largest
support); it lives below the environments, the samplers that draw rows lazily (:mod:`cfb_sb3.row_draws`) and
the benchmark, which all read that layout.
"""

from __future__ import annotations

import numpy as np

__all__ = ["sparse_rows"]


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
