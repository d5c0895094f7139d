"""What a valid observational dataset is: the columns, the metadata and the checks (``D_obs``, §3).

A dataset is a table of transitions, one row per decision:

==============  =======  ===================================================================
column          dtype    meaning
==============  =======  ===================================================================
``task``        int64    task index the episode was demonstrated in
``episode``     int64    episode id, unique in the dataset; the rows of an episode are contiguous
``t``           int64    time step within the episode, ``0, 1, ...``
``state``       int64    ``S_t`` in ``[0, n_states)``
``action``      int64    ``X_t`` in ``[0, n_actions)``
``reward``      float64  ``Y_t`` in ``reward_range``
``next_state``  int64    ``S_{t+1}``; equals the next row's ``state`` inside an episode
``terminated``  bool     ``S_{t+1}`` is terminal (only on an episode's last row)
``truncated``   bool     the time limit ended the episode (only on an episode's last row)
==============  =======  ===================================================================

Every episode's last row has ``terminated`` or ``truncated`` set: an episode that ends with neither
is a cut file or a cut log and is rejected (set ``truncated`` on its last row if the log stops there
on purpose).

and, only when asked for (``include_confounder=True``; no learner may use them), the hidden
confounders: ``wind`` (``U_t`` in ``[0, n_confounders)``) and ``demonstrator`` (the per-episode
demonstrator type, an index into ``metadata.demonstrator_types``).

Sizes and provenance travel with the data (:class:`DatasetMetadata`).  :func:`validate_frame`
checks schema, dtypes, ranges, NaNs and episode structure and raises a :class:`ValueError` that
names the column, the row and the value.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np
import pandas as pd

__all__ = ["COLUMNS", "CONFOUNDER_COLUMNS", "DatasetMetadata", "validate_frame"]

#: the required columns, in file order
COLUMNS: tuple[str, ...] = ("task", "episode", "t", "state", "action", "reward", "next_state", "terminated", "truncated")
#: the hidden confounders, present only when asked for
CONFOUNDER_COLUMNS: tuple[str, ...] = ("wind", "demonstrator")
INT_COLUMNS = ("task", "episode", "t", "state", "action", "next_state", "wind", "demonstrator")
BOOL_COLUMNS = ("terminated", "truncated")


# ----------------------------------------------------------------------------- metadata
@dataclass
class DatasetMetadata:
    """What a dataset needs to know about itself to be validated and used.

    :param n_states: number of tabular states; ``state`` and ``next_state`` lie in ``[0, n_states)``.
    :param n_actions: number of actions; ``action`` lies in ``[0, n_actions)``.
    :param reward_range: ``(a, b)`` with every reward in ``[a, b]`` (the Manski bounds of Eqs. 7–8 use it).
    :param env_id: Gymnasium id of the world the data come from, if any.
    :param confounding: ``"strong"`` / ``"weak"`` (Windy MiniGrid) or ``None``.
    :param seed: the sampling seed, if known.
    :param n_confounders: number of confounder values (``wind`` lies in ``[0, n_confounders)``).
    :param horizon: the time limit the episodes were collected under.
    :param demonstrator_types: names of the demonstrator types (``demonstrator`` indexes them).
    :param extra: anything else (domain, cautious fraction, epsilon, ...), JSON-serialisable.
    """

    n_states: int
    n_actions: int
    reward_range: tuple[float, float]
    env_id: str | None = None
    confounding: str | None = None
    seed: int | None = None
    n_confounders: int | None = None
    horizon: int | None = None
    demonstrator_types: tuple[str, ...] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("n_states", "n_actions"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"metadata {name} must be a positive integer, got {value!r}")
            setattr(self, name, int(value))
        for name in ("n_confounders", "horizon", "seed"):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or (value < 1 and name != "seed"):
                raise ValueError(f"metadata {name} must be {'an' if name == 'seed' else 'a positive'} integer, got {value!r}")
            setattr(self, name, int(value))
        try:
            a, b = (float(v) for v in self.reward_range)
        except (TypeError, ValueError):
            raise ValueError(f"metadata reward_range must be a pair (a, b), got {self.reward_range!r}") from None
        if not (np.isfinite(a) and np.isfinite(b) and a <= b):
            raise ValueError(f"metadata reward_range must be finite with a <= b, got {self.reward_range!r}")
        self.reward_range = (a, b)
        if self.demonstrator_types is not None:
            self.demonstrator_types = tuple(str(n) for n in self.demonstrator_types)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["reward_range"] = list(self.reward_range)
        if self.demonstrator_types is not None:
            out["demonstrator_types"] = list(self.demonstrator_types)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DatasetMetadata:
        """Build from a dict; unknown keys go to ``extra``, missing sizes raise ``ValueError``."""
        if not isinstance(data, dict):
            raise ValueError(f"dataset metadata must be a JSON object, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        missing = [k for k in ("n_states", "n_actions", "reward_range") if k not in data]
        if missing:
            raise ValueError(f"dataset metadata lacks {missing}")
        kwargs = {k: v for k, v in data.items() if k in known}
        extra = dict(kwargs.pop("extra", None) or {})
        extra.update({k: v for k, v in data.items() if k not in known})
        return cls(**kwargs, extra=extra)


# ----------------------------------------------------------------------------- validation
def _show(value: object) -> object:
    """A numpy scalar as the plain Python value (so messages read ``7``, not ``np.int64(7)``)."""
    return value.item() if isinstance(value, np.generic) else value


def _first_bad(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _coerce_int(df: pd.DataFrame, col: str) -> np.ndarray:
    series = df[col]
    if pd.api.types.is_bool_dtype(series):
        raise ValueError(f"column {col!r} must hold integers, got booleans (row 0: {series.iloc[0]!r})")
    if not pd.api.types.is_numeric_dtype(series):
        num = pd.to_numeric(series, errors="coerce")
        bad = num.isna().to_numpy() & series.notna().to_numpy()
        if bad.any():
            row = _first_bad(bad)
            raise ValueError(f"column {col!r} must hold integers; row {row} has {_show(series.iloc[row])!r}")
        series = num
    values = series.to_numpy()
    if np.issubdtype(values.dtype, np.integer):
        return values.astype(np.int64)
    values = values.astype(np.float64)
    bad = ~np.isfinite(values) | (values != np.round(values))
    if bad.any():
        row = _first_bad(bad)
        raise ValueError(f"column {col!r} must hold integers; row {row} has {_show(values[row])!r}")
    return values.astype(np.int64)


def _coerce_bool(df: pd.DataFrame, col: str) -> np.ndarray:
    series = df[col]
    if pd.api.types.is_bool_dtype(series):
        return series.to_numpy(dtype=bool)
    if pd.api.types.is_numeric_dtype(series):
        values = series.to_numpy(dtype=np.float64)
        bad = (values != 0) & (values != 1)
        if bad.any():
            row = _first_bad(bad)
            raise ValueError(f"column {col!r} must hold booleans (True/False or 0/1); row {row} has {_show(values[row])!r}")
        return values.astype(bool)
    text = series.astype(str).str.strip().str.lower()
    mapping = {"true": True, "false": False, "1": True, "0": False}
    bad = ~text.isin(list(mapping)).to_numpy()
    if bad.any():
        row = _first_bad(bad)
        raise ValueError(f"column {col!r} must hold booleans (True/False or 0/1); row {row} has {_show(series.iloc[row])!r}")
    return text.map(mapping).to_numpy(dtype=bool)


def _check_range(col: str, values: np.ndarray, low: float, high: float, *, closed: bool = False) -> None:
    bad = (values < low) | ((values > high) if closed else (values >= high))
    if bad.any():
        row = _first_bad(bad)
        interval = f"[{low}, {high}]" if closed else f"[{low}, {high})"
        raise ValueError(f"column {col!r}, row {row}: value {_show(values[row])!r} outside {interval}")


def _coerce_reward(df: pd.DataFrame) -> np.ndarray:
    series = df["reward"]
    if not pd.api.types.is_numeric_dtype(series) or pd.api.types.is_bool_dtype(series):
        num = pd.to_numeric(series, errors="coerce")
        bad = num.isna().to_numpy()
        if bad.any():
            row = _first_bad(bad)
            raise ValueError(f"column 'reward' must hold numbers; row {row} has {_show(series.iloc[row])!r}")
        values = num.to_numpy(dtype=np.float64)
    else:
        values = series.to_numpy(dtype=np.float64)
    inf = ~np.isfinite(values)
    if inf.any():
        row = _first_bad(inf)
        raise ValueError(f"column 'reward', row {row}: value {_show(values[row])!r} is not finite")
    return values


def check_schema(df: pd.DataFrame) -> list[str]:
    """The present columns in canonical order; names missing, extra and duplicate columns."""
    if not isinstance(df, pd.DataFrame):
        raise ValueError(f"expected a pandas DataFrame, got {type(df).__name__}")
    cols = [str(c) for c in df.columns]
    if len(set(cols)) != len(cols):
        dup = sorted({c for c in cols if cols.count(c) > 1})
        raise ValueError(f"duplicate columns {dup}")
    expected = f"expected {list(COLUMNS)} (+ optional {list(CONFOUNDER_COLUMNS)})"
    missing = [c for c in COLUMNS if c not in cols]
    if missing:
        raise ValueError(f"missing columns {missing}; {expected}")
    extra = [c for c in cols if c not in COLUMNS and c not in CONFOUNDER_COLUMNS]
    if extra:
        raise ValueError(f"unexpected columns {extra}; {expected}")
    return [c for c in (*COLUMNS, *CONFOUNDER_COLUMNS) if c in cols]


def validate_frame(df: pd.DataFrame, meta: DatasetMetadata) -> pd.DataFrame:
    """Validated copy of ``df`` with canonical column order and dtypes (see the module docstring)."""
    present = check_schema(df)
    df = df.reset_index(drop=True)
    df.columns = [str(c) for c in df.columns]
    for col in present:
        na = df[col].isna().to_numpy()
        if na.any():
            raise ValueError(f"column {col!r} has a missing value (NaN) at row {_first_bad(na)}")
    out: dict[str, np.ndarray] = {}
    for col in present:
        if col in BOOL_COLUMNS:
            out[col] = _coerce_bool(df, col)
        elif col == "reward":
            out[col] = _coerce_reward(df)
        else:
            out[col] = _coerce_int(df, col)
    _check_range("state", out["state"], 0, meta.n_states)
    _check_range("next_state", out["next_state"], 0, meta.n_states)
    _check_range("action", out["action"], 0, meta.n_actions)
    a, b = meta.reward_range
    tol = 1e-9 * max(1.0, abs(a), abs(b))
    bad = (out["reward"] < a - tol) | (out["reward"] > b + tol)
    if bad.any():
        row = _first_bad(bad)
        raise ValueError(f"column 'reward', row {row}: value {_show(out['reward'][row])!r} outside reward_range [{a}, {b}]")
    for col in ("task", "episode", "t"):
        _check_range(col, out[col], 0, np.inf)
    if "wind" in out and meta.n_confounders is not None:
        _check_range("wind", out["wind"], 0, meta.n_confounders)
    if "demonstrator" in out:
        n_types = len(meta.demonstrator_types) if meta.demonstrator_types is not None else np.inf
        _check_range("demonstrator", out["demonstrator"], 0, n_types)
    _check_episodes(out)
    return pd.DataFrame(out, columns=present)


def _check_episodes(col: dict[str, np.ndarray]) -> None:
    """Episodes contiguous, ``t = 0, 1, ...``, chained states, a done flag at (and only at) an episode's end."""
    ep, t = col["episode"], col["t"]
    n = len(ep)
    if n == 0:
        return
    new = np.ones(n, dtype=bool)
    new[1:] = ep[1:] != ep[:-1]
    starts = np.flatnonzero(new)
    ids = ep[starts]
    if len(np.unique(ids)) != len(ids):
        uniq, counts = np.unique(ids, return_counts=True)
        dup = uniq[counts > 1][0]
        rows = starts[ids == dup]
        raise ValueError(f"column 'episode': episode {dup} is not contiguous (its rows restart at row {rows[1]})")
    start_of_row = starts[np.cumsum(new) - 1]
    expected_t = np.arange(n) - start_of_row
    bad = t != expected_t
    if bad.any():
        row = _first_bad(bad)
        raise ValueError(
            f"column 't', row {row}: value {t[row]} but episode {ep[row]} is at step {expected_t[row]} "
            "(each episode's rows must be contiguous with t = 0, 1, 2, ...)"
        )
    last = np.zeros(n, dtype=bool)
    last[:-1] = new[1:]
    last[-1] = True
    for name in ("task", *[c for c in CONFOUNDER_COLUMNS if c == "demonstrator" and c in col]):
        bad = ~new & (col[name] != np.roll(col[name], 1))
        if bad.any():
            row = _first_bad(bad)
            raise ValueError(f"column {name!r}, row {row}: value {col[name][row]} changes inside episode {ep[row]}")
    bad = ~last & (col["next_state"] != np.roll(col["state"], -1))
    if bad.any():
        row = _first_bad(bad)
        raise ValueError(
            f"column 'next_state', row {row}: value {col['next_state'][row]} but the next row of episode {ep[row]} "
            f"starts in state {col['state'][row + 1]}"
        )
    for name in BOOL_COLUMNS:
        bad = ~last & col[name]
        if bad.any():
            row = _first_bad(bad)
            raise ValueError(f"column {name!r}, row {row}: True before the last step of episode {ep[row]}")
    ends = np.flatnonzero(last)
    open_end = ~(col["terminated"][ends] | col["truncated"][ends])
    if open_end.any():
        k = _first_bad(open_end)
        raise ValueError(
            f"episode {ids[k]} (rows {starts[k]}-{ends[k]}) ends with neither terminated nor truncated: a cut file or log? "
            "(if the log stops there on purpose, set truncated=True on its last row)"
        )
