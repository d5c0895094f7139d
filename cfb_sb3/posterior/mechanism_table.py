"""The declared structural function of known-mechanism identification: ``f(s, x, u) → s'`` as a checked table.

:func:`mechanism_table` turns a table, a callable or a :class:`~cfb_sb3.core.cmdp.TabularCMDP` into an (S, X, U)
integer table; :func:`check_consistent` rejects data that no ``u`` explains.  The identification itself is
:mod:`cfb_sb3.posterior.mechanism`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeAlias

import numpy as np
import numpy.typing as npt

from cfb_sb3.core.cmdp import TabularCMDP
from cfb_sb3.core.csr import lookup, rows_of
from cfb_sb3.identification.bounds import ObservationalStatistics
from cfb_sb3.identification.sparse import SparseStatistics

__all__ = ["Groups", "Mechanism", "check_consistent", "groups_of", "mechanism_table", "observed_cells", "split_key"]

#: a structural function ``f(s, x, u) → s'``: an (S, X, U) table of successor indices, a callable, or a
#: :class:`~cfb_sb3.core.cmdp.TabularCMDP` (its ``next_state``)
Mechanism: TypeAlias = npt.ArrayLike | Callable[[int, int, int], int] | TabularCMDP


def _positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def mechanism_table(mechanism: Mechanism, n_states: int, n_actions: int, n_noise: int | None = None) -> np.ndarray:
    """The declared structural function ``f(s, x, u) → s'`` as an (S, X, U) integer table, checked.

    :param mechanism: an (S, X, U) table of successor indices, a callable ``f(s, x, u) -> s'`` (called once per
        ``(s, x, u)``; needs ``n_noise``), or a :class:`~cfb_sb3.core.cmdp.TabularCMDP` (only its ``next_state`` is read).
    :param n_states: number of states ``S``.
    :param n_actions: number of actions ``X``.
    :param n_noise: number of noise values ``|U|`` (required for a callable; checked against a table).
    :return: (S, X, U) ``int64`` array with entries in ``[0, S)``.
    """
    n_states = _positive_int("n_states", n_states)
    n_actions = _positive_int("n_actions", n_actions)
    if n_noise is not None:
        n_noise = _positive_int("n_noise", n_noise)
    if isinstance(mechanism, TabularCMDP):
        mechanism = mechanism.next_state
    if callable(mechanism) and not isinstance(mechanism, np.ndarray):
        if n_noise is None:
            raise ValueError("a callable mechanism f(s, x, u) needs n_noise=, the number of noise values |U|")
        return _tabulate(mechanism, n_states, n_actions, n_noise)
    table = np.asarray(mechanism)
    if table.ndim != 3 or table.shape[:2] != (n_states, n_actions):
        raise ValueError(f"mechanism table must have shape (S, X, U) with (S, X)={(n_states, n_actions)}, got {table.shape}")
    if n_noise is not None and table.shape[2] != n_noise:
        raise ValueError(f"mechanism table has U={table.shape[2]} noise values, but n_noise={n_noise}")
    if table.shape[2] < 1:
        raise ValueError(f"mechanism table needs at least one noise value, got shape {table.shape}")
    if table.dtype == bool or not np.issubdtype(table.dtype, np.number):
        raise ValueError(f"mechanism table must hold integer state indices, got dtype {table.dtype}")
    if not np.issubdtype(table.dtype, np.integer):
        bad = ~np.isfinite(table) | (table != np.round(table))
        if bad.any():
            s, x, u = (int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"mechanism[s={s}, x={x}, u={u}] = {table[s, x, u].item()!r} is not an integer state index")
    out = table.astype(np.int64)
    bad = (out < 0) | (out >= n_states)
    if bad.any():
        s, x, u = (int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"mechanism[s={s}, x={x}, u={u}] = {int(out[s, x, u])} is not a state index in [0, {n_states})")
    return out


def _tabulate(f: Callable[[int, int, int], Any], n_states: int, n_actions: int, n_noise: int) -> np.ndarray:
    out = np.empty((n_states, n_actions, n_noise), dtype=np.int64)
    for s in range(n_states):
        for x in range(n_actions):
            for u in range(n_noise):
                v = f(s, x, u)
                if isinstance(v, bool) or not isinstance(v, int | np.integer) or not 0 <= v < n_states:
                    raise ValueError(f"mechanism f(s={s}, x={x}, u={u}) = {v!r} is not a state index in [0, {n_states})")
                out[s, x, u] = int(v)
    return out


def _group_sizes(table: np.ndarray) -> np.ndarray:
    """(S, X, S) ``|G(s, x, t)| = #{u : f(s, x, u) = t}``."""
    n_s, n_x, _ = table.shape
    s_idx, x_idx, _ = np.indices(table.shape)
    key = ((s_idx * n_x + x_idx) * n_s + table).ravel()
    return np.bincount(key, minlength=n_s * n_x * n_s).reshape(n_s, n_x, n_s)


@dataclass(frozen=True)
class Groups:
    """The preimages ``G(s, x, t) = {u : f(s, x, u) = t}`` of a table, one per ``(s, x, t)`` of its image — the
    (S, X, U)-sized bookkeeping that lets the identification run without (S, X, S) arrays (the sparse path).

    :param key: (G,) sorted ``(s · X + x) · S + t`` of every group (CSR order: by row ``s · X + x``, then ``t``).
    :param index: (S, X, U) the group of ``(s, x, u)``.
    :param size: (G,) ``|G(s, x, t)|``.
    :param n_states: ``S``.
    :param n_actions: ``X``.
    """

    key: np.ndarray
    index: np.ndarray
    size: np.ndarray
    n_states: int
    n_actions: int

    @property
    def row(self) -> np.ndarray:
        """(G,) the row ``s · X + x`` of every group."""
        return self.key // self.n_states

    @property
    def successor(self) -> np.ndarray:
        """(G,) the successor ``t`` of every group."""
        return self.key % self.n_states

    @property
    def state(self) -> np.ndarray:
        """(G,) the state ``s`` of every group."""
        return self.key // (self.n_actions * self.n_states)


def split_key(key: int, n_states: int, n_actions: int) -> tuple[int, int, int]:
    """``(s, x, t)`` of a cell key ``(s · X + x) · S + t``."""
    key = int(key)
    return key // (n_actions * n_states), (key // n_states) % n_actions, key % n_states


def groups_of(table: np.ndarray) -> Groups:
    """The preimage groups of an (S, X, U) mechanism table (:class:`Groups`)."""
    n_s, n_x, _ = table.shape
    s_idx, x_idx, _ = np.indices(table.shape)
    key = (s_idx * n_x + x_idx).astype(np.int64) * n_s + table
    uniq, inverse, size = np.unique(key.ravel(), return_inverse=True, return_counts=True)
    return Groups(uniq, inverse.reshape(table.shape), size, n_s, n_x)


def observed_cells(stats: ObservationalStatistics | SparseStatistics) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The observed cells of the states with decisions (non-terminal, ``p(x | s) > 0`` somewhere), dense or sparse
    statistics alike: their sorted keys ``(s · X + x) · S + s'``, ``p(s', x | s)`` and counts (``None`` for exact
    statistics)."""
    n_s, n_x = stats.n_states, stats.n_actions
    decided = ~stats.terminal & (stats.p_x.sum(1) > 0)
    if isinstance(stats, SparseStatistics):
        keys = rows_of(stats.indptr) * n_s + stats.indices
        keep = decided[keys // (n_x * n_s)] & (stats.p_next > 0)
        counts = None if stats.counts is None else stats.counts[keep]
        return keys[keep], stats.joint[keep], counts
    keys = np.flatnonzero(decided[:, None, None] & (stats.p_next > 0))
    counts = None if stats.counts is None else stats.counts.reshape(-1)[keys]
    return keys, stats.joint.reshape(-1)[keys], counts


def check_consistent(
    table: np.ndarray, stats: ObservationalStatistics | SparseStatistics, groups: Groups | None = None
) -> None:
    """Raise a ``ValueError`` naming the first observed ``(s, x, s')`` that no ``u`` explains (``G(x, s') = ∅``).

    :param table: (S, X, U) mechanism (:func:`mechanism_table`).
    :param stats: the observational statistics, dense or sparse (decisions in terminal states are not data).
    :param groups: ``groups_of(table)`` when already built (only the groups of non-terminal states are read).
    """
    groups = groups_of(table) if groups is None else groups
    keys, _, counts = observed_cells(stats)
    found, _ = lookup(keys, groups.key)
    if found.all():
        return
    first = int(np.flatnonzero(~found)[0])
    n_s, n_x = stats.n_states, stats.n_actions
    s, x, t = split_key(keys[first], n_s, n_x)
    seen = f" ({int(counts[first])} times)" if counts is not None else ""
    reach = sorted(set(table[s, x].tolist()))
    raise ValueError(
        f"the data contradict the declared mechanism: the transition (s={s}, x={x}, s'={t}) was observed{seen}, "
        f"but no u gives f(s={s}, x={x}, u) = {t} (f reaches {reach}); {int((~found).sum())} such (s, x, s') in all"
    )
