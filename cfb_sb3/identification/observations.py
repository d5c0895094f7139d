"""Observational data as the identification modules read them: the columns, the argument checks, and the parsing of a
DataFrame of logged transitions into integer arrays (shared by the dense :mod:`cfb_sb3.identification.bounds` and the sparse
:mod:`cfb_sb3.identification.sparse`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol, TypeAlias, cast

import numpy as np
import pandas as pd

__all__ = [
    "DATA_COLUMNS",
    "LANDING_REWARD_MODELS",
    "REWARD_MODELS",
    "SUPPORTS",
    "BoundsView",
    "DataLike",
    "ParsedTransitions",
    "StatisticsView",
    "Support",
    "SupportName",
    "SupportsDataFrame",
    "Terminal",
    "parse_transitions",
]

#: columns an observational dataset must provide
DATA_COLUMNS = ("task", "episode", "t", "state", "action", "reward", "next_state", "terminated", "truncated")
SUPPORTS = ("observed", "all", "local")
REWARD_MODELS = ("potential", "transition", "manski")
#: reward models that read the landing reward g(s, s') of where the misaligned mass lands
LANDING_REWARD_MODELS = ("potential", "transition")


class SupportsDataFrame(Protocol):
    """A dataset that gives its transitions as a DataFrame with the columns :data:`DATA_COLUMNS`
    (:class:`~cfb_sb3.data.dataset.ObservationalDataset`)."""

    def to_dataframe(self) -> pd.DataFrame: ...


#: observational data: a DataFrame with the columns :data:`DATA_COLUMNS`, or a dataset with ``to_dataframe()``
DataLike: TypeAlias = pd.DataFrame | SupportsDataFrame
#: the named supports of the misaligned mass (:data:`SUPPORTS`)
SupportName: TypeAlias = Literal["observed", "all", "local"]
#: where the misaligned mass may land: a name, or an (S, X, S) bool array
Support: TypeAlias = SupportName | np.ndarray
#: extra terminal states: an (S,) bool mask or state indices (``None``: only the observed ones)
Terminal: TypeAlias = np.ndarray | Sequence[int] | None


class StatisticsView:
    """Sizes and ``p(¬x | s)`` of observational statistics from their ``p_x`` and ``terminal`` arrays (shared by the
    dense :class:`~cfb_sb3.identification.bounds.ObservationalStatistics` and the sparse
    :class:`~cfb_sb3.identification.sparse.SparseStatistics`)."""

    p_x: np.ndarray
    r: np.ndarray
    terminal: np.ndarray
    initial: np.ndarray
    reward_range: tuple[float, float]
    counts: np.ndarray | None

    @property
    def n_states(self) -> int:
        return int(self.p_x.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.p_x.shape[1])

    @property
    def misaligned(self) -> np.ndarray:
        """(S, X) ``p(¬x | s) = 1 − p(x | s)`` (zero in terminal states)."""
        return np.where(self.terminal[:, None], 0.0, 1.0 - self.p_x)


class BoundsView:
    """The estimated quantities of an identified set's ``statistics``, by the names the paper uses
    (shared by the dense :class:`~cfb_sb3.identification.bounds.CausalBounds` and the sparse
    :class:`~cfb_sb3.identification.sparse.SparseBounds`)."""

    statistics: StatisticsView
    alpha: float | None

    @property
    def n_states(self) -> int:
        return self.statistics.n_states

    @property
    def n_actions(self) -> int:
        return self.statistics.n_actions

    @property
    def p_x(self) -> np.ndarray:
        return self.statistics.p_x

    @property
    def r(self) -> np.ndarray:
        return self.statistics.r

    @property
    def terminal(self) -> np.ndarray:
        return self.statistics.terminal

    @property
    def initial(self) -> np.ndarray:
        return self.statistics.initial

    @property
    def reward_range(self) -> tuple[float, float]:
        return self.statistics.reward_range

    @property
    def misaligned(self) -> np.ndarray:
        """(S, X) ``p(¬x | s)``."""
        return self.statistics.misaligned

    @property
    def kind(self) -> str:
        return "manski" if self.alpha is None else "weak"


def _check_reward_range(reward_range: Sequence[float]) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in reward_range)
    except (TypeError, ValueError) as err:
        raise ValueError(f"reward_range must be a pair (a, b) of numbers, got {reward_range!r}") from err
    if not (np.isfinite(a) and np.isfinite(b)) or a > b:
        raise ValueError(f"reward_range must be a finite interval (a, b) with a <= b, got {reward_range!r}")
    return a, b


def _check_size(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _as_dataframe(data: DataLike) -> pd.DataFrame:
    if hasattr(data, "to_dataframe") and not isinstance(data, pd.DataFrame):
        data = data.to_dataframe()
    if not isinstance(data, pd.DataFrame):
        raise ValueError(f"data must be a pandas DataFrame or have .to_dataframe(), got {type(data).__name__}")
    missing = [c for c in DATA_COLUMNS if c not in data.columns]
    if missing:
        raise ValueError(f"data is missing the columns {missing}; expected {list(DATA_COLUMNS)}")
    if len(data) == 0:
        raise ValueError("data is empty: no transitions to identify a model from")
    for col in DATA_COLUMNS:
        if data[col].isna().any():
            raise ValueError(f"column {col!r} contains NaN/missing values (first at row {int(data[col].isna().argmax())})")
    return data


def _int_column(df: pd.DataFrame, col: str, upper: int) -> np.ndarray:
    values = df[col].to_numpy()
    if not np.all(np.isfinite(values.astype(np.float64))) or np.any(
        values.astype(np.float64) != np.round(values.astype(np.float64))
    ):
        raise ValueError(f"column {col!r} must hold integers, got e.g. {values[0]!r}")
    values = values.astype(np.int64)
    bad = (values < 0) | (values >= upper)
    if bad.any():
        raise ValueError(f"column {col!r} has value {int(values[bad][0])} outside [0, {upper})")
    return values


def _terminal_mask(terminal: Terminal, n_states: int) -> np.ndarray:
    mask = np.zeros(n_states, dtype=bool)
    if terminal is None:
        return mask
    arr = np.asarray(terminal)
    if arr.dtype == bool:
        if arr.shape != (n_states,):
            raise ValueError(f"a boolean terminal mask must have shape ({n_states},), got {arr.shape}")
        return arr.copy()
    idx = arr.astype(np.int64).ravel()
    if np.any(idx < 0) or np.any(idx >= n_states):
        raise ValueError(f"terminal state indices must lie in [0, {n_states}), got {idx.tolist()}")
    mask[idx] = True
    return mask


def _from_metadata(
    data: object, n_states: int | None, n_actions: int | None, reward_range: tuple[float, float] | None
) -> tuple[int, int, tuple[float, float]]:
    """Fill ``None`` sizes from a dataset that carries them (``ObservationalDataset`` metadata)."""
    if n_states is None:
        n_states = getattr(data, "n_states", None)
    if n_actions is None:
        n_actions = getattr(data, "n_actions", None)
    if reward_range is None:
        reward_range = getattr(data, "reward_range", None)
    for name, value in (("n_states", n_states), ("n_actions", n_actions), ("reward_range", reward_range)):
        if value is None:
            raise ValueError(f"{name} is required: pass it, or data that carry it (an ObservationalDataset)")
    # none of the three is None: checked just above
    return cast(int, n_states), cast(int, n_actions), cast(tuple[float, float], reward_range)


@dataclass(frozen=True)
class ParsedTransitions:
    """The decisions of one task's data outside terminal states, as integer arrays.

    :param state: (k,) ``s``.
    :param action: (k,) ``x``.
    :param next_state: (k,) ``s'``.
    :param reward: (k,) ``y``.
    :param terminal: (S,) bool, the observed (and given) terminal states.
    :param initial: (S,) empirical initial distribution.
    :param reward_range: ``(a, b)``.
    """

    state: np.ndarray
    action: np.ndarray
    next_state: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray
    initial: np.ndarray
    reward_range: tuple[float, float]


def parse_transitions(
    data: DataLike,
    n_states: int,
    n_actions: int,
    reward_range: tuple[float, float],
    terminal: Terminal = None,
    task: int | None = None,
) -> ParsedTransitions:
    """Validated transitions of ``data`` (see :func:`cfb_sb3.identification.bounds.statistics_from_data` for the arguments)."""
    a, b = _check_reward_range(reward_range)
    df = _as_dataframe(data)
    tasks = pd.unique(df["task"])
    if task is not None:
        df = df[df["task"] == task]
        if len(df) == 0:
            raise ValueError(f"data hold no rows of task {task!r}; tasks present: {sorted(tasks.tolist())}")
    elif len(tasks) > 1:
        raise ValueError(f"data hold several tasks {sorted(tasks.tolist())}; pass task= to pick one")
    s = _int_column(df, "state", n_states)
    x = _int_column(df, "action", n_actions)
    s2 = _int_column(df, "next_state", n_states)
    y = df["reward"].to_numpy(dtype=np.float64)
    if not np.all(np.isfinite(y)):
        raise ValueError("column 'reward' contains non-finite values")
    out = (y < a - 1e-9) | (y > b + 1e-9)
    if out.any():
        raise ValueError(f"reward {float(y[out][0])!r} lies outside reward_range [{a}, {b}]")
    terminated = df["terminated"].to_numpy().astype(bool)

    term = _terminal_mask(terminal, n_states)
    term[s2[terminated]] = True
    keep = ~term[s]  # decisions in terminal states carry no information: they are absorbing

    t0 = df["t"].to_numpy()
    first = t0 == 0
    if not first.any():  # no t == 0 rows: the first row of every episode
        first = ~df.duplicated(["task", "episode"], keep="first").to_numpy()
    starts = s[first]
    initial = np.bincount(starts, minlength=n_states).astype(np.float64)
    initial /= initial.sum()
    return ParsedTransitions(s[keep], x[keep], s2[keep], y[keep], term, initial, (a, b))
