"""Row helpers for the CSR arrays of the sparse path (rows ``s * X + x``, entries sorted within a row), shared by
:mod:`cfb_sb3.identification.sparse`, :mod:`cfb_sb3.core.sparse_model` and :mod:`cfb_sb3.posterior.row_draws`."""

from __future__ import annotations

import numpy as np

__all__ = ["csr_pointers", "lookup", "padded_rows", "reduce_rows", "rows_of"]


def csr_pointers(row: np.ndarray, n_rows: int) -> np.ndarray:
    """(n_rows + 1,) row pointers of entries whose rows ``row`` are sorted."""
    indptr = np.zeros(n_rows + 1, dtype=np.int64)
    np.cumsum(np.bincount(row, minlength=n_rows), out=indptr[1:])
    return indptr


def rows_of(indptr: np.ndarray) -> np.ndarray:
    """(nnz,) the row of every entry."""
    return np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))


def padded_rows(indptr: np.ndarray, n_rows: int) -> tuple[np.ndarray, np.ndarray, int]:
    """``(row, pos, K)`` of CSR entries: the row of each entry, its position inside the row, the widest row (at least 1)."""
    lengths = np.diff(indptr)
    row = np.repeat(np.arange(n_rows), lengths)
    pos = np.arange(int(indptr[-1])) - np.repeat(indptr[:-1], lengths)
    return row, pos, max(int(lengths.max(initial=0)), 1)


def reduce_rows(ufunc: np.ufunc, values: np.ndarray, indptr: np.ndarray, empty: float) -> np.ndarray:
    """``ufunc.reduce`` of every row's entries (e.g. ``np.minimum``), ``empty`` for rows without entries
    (``ufunc.reduceat`` alone would return a neighbour's entry there, or fail on trailing empty rows)."""
    lengths = np.diff(indptr)
    out = np.full(len(lengths), empty, dtype=np.result_type(values, np.float64))
    full = lengths > 0
    if full.any():
        out[full] = ufunc.reduceat(values, indptr[:-1][full])
    return out


def lookup(keys: np.ndarray, table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(found, index)`` of ``keys`` in the sorted ``table`` (``index`` is clipped into range where not found)."""
    idx = np.searchsorted(table, keys)
    idx_c = np.minimum(idx, max(len(table) - 1, 0))
    found = (idx < len(table)) & (table[idx_c] == keys) if len(table) else np.zeros(len(keys), dtype=bool)
    return found, idx_c
