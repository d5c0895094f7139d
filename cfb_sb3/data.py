"""Observational datasets of confounded demonstrations (``D_obs`` in the paper, §3).

An :class:`ObservationalDataset` is a table of transitions, one row per decision:

=============  =======  ===================================================================
column         dtype    meaning
=============  =======  ===================================================================
``task``       int64    task index the episode was demonstrated in
``episode``    int64    episode id, unique in the dataset; the rows of an episode are contiguous
``t``          int64    time step within the episode, ``0, 1, ...``
``state``      int64    ``S_t`` in ``[0, n_states)``
``action``     int64    ``X_t`` in ``[0, n_actions)``
``reward``     float64  ``Y_t`` in ``reward_range``
``next_state`` int64    ``S_{t+1}``; equals the next row's ``state`` inside an episode
``terminated`` bool     ``S_{t+1}`` is terminal (only on an episode's last row)
``truncated``  bool     the time limit ended the episode (only on an episode's last row)
=============  =======  ===================================================================

and, only when asked for (``include_confounder=True``; no learner may use them), the hidden
confounders: ``wind`` (``U_t`` in ``[0, n_confounders)``) and ``demonstrator`` (the per-episode
demonstrator type, an index into ``metadata.demonstrator_types``).

Sizes and provenance travel with the data (:class:`DatasetMetadata`): in the CSV as a first line
``# cfb-sb3-dataset {json}``, in a Minari dataset under the metadata key ``"cfb_sb3"``.  Loading
validates schema, dtypes, ranges, NaNs and episode structure and raises a :class:`ValueError` that
names the column, the row and the value.

:func:`sample_demonstrations` draws demonstrations from the exact tabular twin
(:class:`cfb_sb3.cmdp.TabularCMDP`), all episodes stepping together in numpy;
:func:`collect_with_env` is the slow reference path through the MiniGrid env's observational mode
(``env.unwrapped.see()``).  ``cfb demos`` (:func:`run_cli`) writes a CSV from the command line.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import time
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import IO, Any

import numpy as np
import pandas as pd

from .cmdp import TabularCMDP
from .demonstrator import DEFAULT_CAUTIOUS_FRACTION, DEFAULT_EPSILON, Demonstrator, default_demonstrator

__all__ = [
    "COLUMNS",
    "CONFOUNDER_COLUMNS",
    "DatasetMetadata",
    "ObservationalDataset",
    "collect_with_env",
    "sample_demonstrations",
]

#: the required columns, in file order
COLUMNS: tuple[str, ...] = ("task", "episode", "t", "state", "action", "reward", "next_state", "terminated", "truncated")
#: the hidden confounders, present only when asked for
CONFOUNDER_COLUMNS: tuple[str, ...] = ("wind", "demonstrator")
_INT_COLUMNS = ("task", "episode", "t", "state", "action", "next_state", "wind", "demonstrator")
_BOOL_COLUMNS = ("terminated", "truncated")
_HEADER_PREFIX = "# cfb-sb3-dataset "
_MINARI_KEY = "cfb_sb3"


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
def _show(value: Any) -> Any:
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


def _check_schema(df: pd.DataFrame) -> list[str]:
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


def _validate(df: pd.DataFrame, meta: DatasetMetadata) -> pd.DataFrame:
    """Validated copy of ``df`` with canonical column order and dtypes (see the module docstring)."""
    present = _check_schema(df)
    df = df.reset_index(drop=True)
    df.columns = [str(c) for c in df.columns]
    for col in present:
        na = df[col].isna().to_numpy()
        if na.any():
            raise ValueError(f"column {col!r} has a missing value (NaN) at row {_first_bad(na)}")
    out: dict[str, np.ndarray] = {}
    for col in present:
        if col in _BOOL_COLUMNS:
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
    """Episodes contiguous, ``t = 0, 1, ...``, chained states, done flags only at an episode's end."""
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
    for name in _BOOL_COLUMNS:
        bad = ~last & col[name]
        if bad.any():
            row = _first_bad(bad)
            raise ValueError(f"column {name!r}, row {row}: True before the last step of episode {ep[row]}")


# ----------------------------------------------------------------------------- atomic writes
def _write_rows(handle: IO[str], frame: pd.DataFrame) -> None:
    """Write the CSV body (split out so tests can make it fail midway)."""
    frame.to_csv(handle, index=False, lineterminator="\n")


@contextlib.contextmanager
def _atomic_open(path: Path) -> Iterator[IO[str]]:
    """Open a temporary file beside ``path``; on success ``os.replace`` it onto ``path``, else delete it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", newline="") as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


# ----------------------------------------------------------------------------- the dataset
class ObservationalDataset:
    """A validated table of confounded demonstrations (see the module docstring for the schema).

    :param frame: the rows; validated and normalised (column order, dtypes).
    :param metadata: sizes and provenance.
    """

    def __init__(self, frame: pd.DataFrame, metadata: DatasetMetadata) -> None:
        if not isinstance(metadata, DatasetMetadata):
            raise ValueError(f"metadata must be a DatasetMetadata, got {type(metadata).__name__}")
        self.metadata = metadata
        self._frame = _validate(frame, metadata)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_dataframe(
        cls,
        df: pd.DataFrame,
        n_states: int | None = None,
        n_actions: int | None = None,
        reward_range: tuple[float, float] | None = None,
        *,
        metadata: DatasetMetadata | dict[str, Any] | None = None,
        include_confounder: bool = True,
        **meta_kwargs: Any,
    ) -> ObservationalDataset:
        """Build a dataset from a DataFrame with the schema's columns.

        Sizes come from ``metadata`` (a :class:`DatasetMetadata` or dict), overridden by the explicit
        arguments; a size given nowhere is inferred from the data (``max + 1``; the observed reward
        interval), which makes the corresponding range check vacuous.

        :param df: the rows.
        :param n_states: number of states.
        :param n_actions: number of actions.
        :param reward_range: ``(a, b)``.
        :param metadata: further metadata.
        :param include_confounder: keep the ``wind``/``demonstrator`` columns if present (else drop them).
        :param meta_kwargs: further :class:`DatasetMetadata` fields (``env_id``, ``seed``, ...).
        """
        if not isinstance(df, pd.DataFrame):
            raise ValueError(f"expected a pandas DataFrame, got {type(df).__name__}")
        base = metadata.to_dict() if isinstance(metadata, DatasetMetadata) else dict(metadata or {})
        base.update(meta_kwargs)
        for key, value in (("n_states", n_states), ("n_actions", n_actions), ("reward_range", reward_range)):
            if value is not None:
                base[key] = value
        if not include_confounder:
            df = df.drop(columns=[c for c in CONFOUNDER_COLUMNS if c in df.columns])
        _check_schema(df)  # name missing/extra columns before inferring anything from them

        def observed_max(*cols: str) -> int:
            values = np.concatenate([pd.to_numeric(df[c], errors="coerce").to_numpy(dtype=np.float64) for c in cols])
            values = values[np.isfinite(values)]
            return int(values.max()) if len(values) else 0

        if "n_states" not in base:
            base["n_states"] = max(observed_max("state", "next_state") + 1, 1)
        if "n_actions" not in base:
            base["n_actions"] = max(observed_max("action") + 1, 1)
        if "reward_range" not in base:
            rew = pd.to_numeric(df["reward"], errors="coerce").to_numpy(dtype=np.float64)
            rew = rew[np.isfinite(rew)]
            base["reward_range"] = (float(rew.min()), float(rew.max())) if len(rew) else (0.0, 0.0)
        return cls(df, DatasetMetadata.from_dict(base))

    def to_dataframe(self, include_confounder: bool = True) -> pd.DataFrame:
        """A copy of the rows (without ``wind``/``demonstrator`` if ``include_confounder`` is False)."""
        frame = self._frame.copy()
        if not include_confounder:
            frame = frame.drop(columns=[c for c in CONFOUNDER_COLUMNS if c in frame.columns])
        return frame

    # ------------------------------------------------------------------ CSV
    def save(self, path: str | os.PathLike) -> Path:
        """Write the CSV atomically (temporary file in the same folder, then ``os.replace``).

        The first line is ``# cfb-sb3-dataset {json metadata}``; then a header row and the data.
        """
        path = Path(path)
        with _atomic_open(path) as handle:
            handle.write(_HEADER_PREFIX + json.dumps(self.metadata.to_dict(), sort_keys=True) + "\n")
            _write_rows(handle, self._frame)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, **overrides: Any) -> ObservationalDataset:
        """Read and validate a CSV written by :meth:`save` (or a plain CSV with the schema's columns).

        :param path: the file.
        :param overrides: metadata fields that replace (or, for a plain CSV, supply) the header's.
        :raises ValueError: naming the file and what is wrong (column, row, value).
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no dataset file at {path}")
        with open(path, encoding="utf-8") as handle:
            first = handle.readline()
        meta: dict[str, Any] = {}
        skip = 0
        if first.startswith("#"):
            skip = 1
            if not first.startswith(_HEADER_PREFIX):
                raise ValueError(f"{path}: first line starts with '#' but is not a '{_HEADER_PREFIX.strip()}' header")
            try:
                meta = json.loads(first[len(_HEADER_PREFIX) :])
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path}: the metadata header is not valid JSON ({exc})") from None
        try:
            frame = pd.read_csv(path, skiprows=skip)
        except (pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
            raise ValueError(f"{path}: not a readable CSV ({exc})") from None
        meta.update(overrides)
        try:
            return cls.from_dataframe(frame, metadata=meta)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    # ------------------------------------------------------------------ Minari
    def to_minari(self, dataset_id: str, **kwargs: Any):
        """Write a Minari dataset (Farama's offline-RL format) with discrete observation/action spaces.

        Observations are the state indices (``Discrete(n_states)``; ``T + 1`` per episode, Minari's
        convention), actions ``Discrete(n_actions)``.  ``infos`` carry ``task`` and ``episode`` and,
        if present, the confounders (``infos[k][i + 1]`` belongs to step ``i``; ``infos[k][0]`` is
        ``-1``).  The metadata are stored as JSON under the key ``"cfb_sb3"``.

        :param dataset_id: Minari id, e.g. ``"cfb/windy-pickupkey-v0"`` (under ``MINARI_DATASETS_PATH``).
        :param kwargs: passed to :func:`minari.create_dataset_from_buffers` (``author``, ``description``, ...).
        :return: the :class:`minari.MinariDataset`.
        """
        import minari
        from gymnasium import spaces
        from minari.data_collector.episode_buffer import EpisodeBuffer

        buffers = []
        conf = [c for c in CONFOUNDER_COLUMNS if c in self._frame.columns]
        for i, ep in enumerate(self.episodes()):
            n = len(ep)
            obs = np.append(ep["state"].to_numpy(), ep["next_state"].to_numpy()[-1]).astype(np.int64)
            infos = {
                "task": np.full(n + 1, ep["task"].iloc[0], dtype=np.int64),
                "episode": np.full(n + 1, ep["episode"].iloc[0], dtype=np.int64),
            }
            for c in conf:
                infos[c] = np.append(-1, ep[c].to_numpy()).astype(np.int64)
            buffers.append(
                EpisodeBuffer(
                    id=i,
                    observations=obs,
                    actions=ep["action"].to_numpy(dtype=np.int64),
                    rewards=ep["reward"].to_numpy(dtype=np.float64),
                    terminations=ep["terminated"].to_numpy(dtype=bool),
                    truncations=ep["truncated"].to_numpy(dtype=bool),
                    infos=infos,
                )
            )
        kwargs.setdefault("algorithm_name", "cfb_sb3.data")
        with warnings.catch_warnings():
            # Minari nags about every unset provenance field (env spec, permalink, e-mail, ...); the
            # metadata that matter here are under "cfb_sb3".
            warnings.filterwarnings("ignore", message=r".*is (set to )?None.*", category=UserWarning)
            dataset = minari.create_dataset_from_buffers(
                dataset_id,
                buffers,
                observation_space=spaces.Discrete(self.metadata.n_states),
                action_space=spaces.Discrete(self.metadata.n_actions),
                **kwargs,
            )
        dataset.storage.update_metadata({_MINARI_KEY: json.dumps(self.metadata.to_dict(), sort_keys=True)})
        return dataset

    @classmethod
    def from_minari(cls, dataset, **overrides: Any) -> ObservationalDataset:
        """Read a Minari dataset (an id or a :class:`minari.MinariDataset`) with ``Discrete`` spaces.

        Metadata come from the ``"cfb_sb3"`` key if present, else from the spaces (``n``) and the
        observed rewards; ``task`` defaults to 0 where the infos do not carry it.

        :param dataset: Minari dataset id or object.
        :param overrides: metadata fields to replace.
        """
        import minari
        from gymnasium import spaces

        if isinstance(dataset, str):
            dataset = minari.load_dataset(dataset)
        obs_space, act_space = dataset.observation_space, dataset.action_space
        if not isinstance(obs_space, spaces.Discrete) or not isinstance(act_space, spaces.Discrete):
            raise ValueError(
                f"a tabular dataset needs Discrete observation and action spaces, got {obs_space} and {act_space}"
            )
        raw = dataset.storage.metadata.get(_MINARI_KEY)
        meta: dict[str, Any] = json.loads(raw) if isinstance(raw, str) else dict(raw or {})
        meta.setdefault("n_states", int(obs_space.n))
        meta.setdefault("n_actions", int(act_space.n))
        parts: dict[str, list[np.ndarray]] = {c: [] for c in (*COLUMNS, *CONFOUNDER_COLUMNS)}
        for k, ep in enumerate(dataset.iterate_episodes()):
            n = len(ep)
            obs = np.asarray(ep.observations, dtype=np.int64).reshape(-1)
            if obs.shape[0] != n + 1:
                raise ValueError(f"minari episode {ep.id}: {obs.shape[0]} observations for {n} steps (expected {n + 1})")
            infos = ep.infos or {}
            parts["task"].append(np.asarray(infos["task"][1:], dtype=np.int64) if "task" in infos else np.zeros(n, np.int64))
            parts["episode"].append(
                np.asarray(infos["episode"][1:], dtype=np.int64) if "episode" in infos else np.full(n, k, np.int64)
            )
            parts["t"].append(np.arange(n, dtype=np.int64))
            parts["state"].append(obs[:-1])
            parts["next_state"].append(obs[1:])
            parts["action"].append(np.asarray(ep.actions, dtype=np.int64).reshape(-1))
            parts["reward"].append(np.asarray(ep.rewards, dtype=np.float64))
            parts["terminated"].append(np.asarray(ep.terminations, dtype=bool))
            parts["truncated"].append(np.asarray(ep.truncations, dtype=bool))
            for c in CONFOUNDER_COLUMNS:
                if c in infos:
                    parts[c].append(np.asarray(infos[c][1:], dtype=np.int64))
        data = {c: np.concatenate(v) for c, v in parts.items() if v and len(v) == len(parts["state"])}
        if not data:
            data = {c: np.zeros(0, dtype=bool if c in _BOOL_COLUMNS else np.int64) for c in COLUMNS}
        frame = pd.DataFrame(data)
        if "reward_range" not in meta and "reward_range" not in overrides:
            rew = frame["reward"].to_numpy()
            meta["reward_range"] = (float(rew.min()), float(rew.max())) if len(rew) else (0.0, 0.0)
        meta.update(overrides)
        return cls.from_dataframe(frame, metadata=meta)

    # ------------------------------------------------------------------ accessors
    def __len__(self) -> int:
        return len(self._frame)

    def __repr__(self) -> str:
        m = self.metadata
        return (
            f"ObservationalDataset(env_id={m.env_id!r}, rows={len(self)}, episodes={self.n_episodes}, "
            f"n_states={m.n_states}, n_actions={m.n_actions}, confounder={self.has_confounder})"
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ObservationalDataset):
            return NotImplemented
        return self.metadata == other.metadata and self._frame.equals(other._frame)

    __hash__ = None  # type: ignore[assignment]

    @property
    def n_states(self) -> int:
        return self.metadata.n_states

    @property
    def n_actions(self) -> int:
        return self.metadata.n_actions

    @property
    def reward_range(self) -> tuple[float, float]:
        return self.metadata.reward_range

    @property
    def has_confounder(self) -> bool:
        """Whether the hidden ``wind`` column is present (diagnostics only)."""
        return "wind" in self._frame.columns

    @property
    def columns(self) -> list[str]:
        return list(self._frame.columns)

    def column(self, name: str) -> np.ndarray:
        """One column as a read-only numpy array."""
        if name not in self._frame.columns:
            raise ValueError(f"unknown column {name!r}; this dataset has {self.columns}")
        values = self._frame[name].to_numpy()
        values.flags.writeable = False
        return values

    def __getitem__(self, name: str) -> np.ndarray:
        return self.column(name)

    @property
    def episode_starts(self) -> np.ndarray:
        """Row index where each episode begins."""
        return np.flatnonzero(self._frame["t"].to_numpy() == 0)

    @property
    def n_episodes(self) -> int:
        return int(self.episode_starts.shape[0])

    def episode_lengths(self) -> np.ndarray:
        starts = self.episode_starts
        return np.diff(np.append(starts, len(self)))

    def episodes(self) -> Iterator[pd.DataFrame]:
        """The episodes in order, one DataFrame (a slice of the rows) each."""
        starts = self.episode_starts
        ends = np.append(starts[1:], len(self))
        for a, b in zip(starts, ends, strict=True):
            yield self._frame.iloc[a:b]

    def tasks(self) -> np.ndarray:
        """The distinct task indices present."""
        return np.unique(self._frame["task"].to_numpy())

    def select(self, task: int | None = None, episodes: Sequence[int] | np.ndarray | None = None) -> ObservationalDataset:
        """The sub-dataset of one task and/or a set of episode ids."""
        mask = np.ones(len(self), dtype=bool)
        if task is not None:
            mask &= self._frame["task"].to_numpy() == int(task)
        if episodes is not None:
            mask &= np.isin(self._frame["episode"].to_numpy(), np.asarray(episodes))
        return ObservationalDataset(self._frame[mask], self.metadata)

    def action_counts(self) -> np.ndarray:
        """``n(s, x)``, shape (S, X)."""
        s, x = self._frame["state"].to_numpy(), self._frame["action"].to_numpy()
        return np.bincount(s * self.n_actions + x, minlength=self.n_states * self.n_actions).reshape(self.n_states, -1)

    def transition_counts(self) -> np.ndarray:
        """``n(s, x, s')``, shape (S, X, S)."""
        s, x = self._frame["state"].to_numpy(), self._frame["action"].to_numpy()
        s2 = self._frame["next_state"].to_numpy()
        n_s, n_x = self.n_states, self.n_actions
        flat = (s * n_x + x) * n_s + s2
        return np.bincount(flat, minlength=n_s * n_x * n_s).reshape(n_s, n_x, n_s)

    def reward_sums(self) -> np.ndarray:
        """``sum of Y over rows with (s, x)``, shape (S, X); divide by :meth:`action_counts` for ``r(s, x)``."""
        s, x = self._frame["state"].to_numpy(), self._frame["action"].to_numpy()
        w = self._frame["reward"].to_numpy()
        return np.bincount(s * self.n_actions + x, weights=w, minlength=self.n_states * self.n_actions).reshape(
            self.n_states, -1
        )

    def visited_episodes(self, states: np.ndarray) -> np.ndarray:
        """(n_episodes,) bool: whether each episode visits (as ``state`` or ``next_state``) a state in ``states``.

        :param states: an (S,) bool mask or an array of state indices.
        """
        states = np.asarray(states)
        mask = states.astype(bool) if states.dtype == bool else np.isin(np.arange(self.n_states), states)
        if mask.shape != (self.n_states,):
            raise ValueError(f"a state mask must have shape ({self.n_states},), got {mask.shape}")
        hit = mask[self._frame["state"].to_numpy()] | mask[self._frame["next_state"].to_numpy()]
        starts = self.episode_starts
        if len(starts) == 0:
            return np.zeros(0, dtype=bool)
        return np.maximum.reduceat(hit.astype(np.int8), starts).astype(bool)

    @classmethod
    def concat(cls, datasets: Sequence[ObservationalDataset]) -> ObservationalDataset:
        """Stack datasets (e.g. one per task); episode ids are renumbered to stay unique.

        Sizes become the maxima and the reward range the union; ``n_actions`` must agree.
        """
        if not datasets:
            raise ValueError("concat needs at least one dataset")
        n_actions = {d.n_actions for d in datasets}
        if len(n_actions) != 1:
            raise ValueError(f"cannot concatenate datasets with different n_actions {sorted(n_actions)}")
        frames, offset = [], 0
        for d in datasets:
            frame = d._frame.copy()
            order = np.cumsum(frame["t"].to_numpy() == 0) - 1  # episode ordinal by position
            frame["episode"] = order + offset
            offset += int(order.max() + 1) if len(order) else 0
            frames.append(frame)
        first = datasets[0].metadata
        meta = DatasetMetadata(
            n_states=max(d.n_states for d in datasets),
            n_actions=first.n_actions,
            reward_range=(min(d.reward_range[0] for d in datasets), max(d.reward_range[1] for d in datasets)),
            env_id=first.env_id if all(d.metadata.env_id == first.env_id for d in datasets) else None,
            confounding=first.confounding if all(d.metadata.confounding == first.confounding for d in datasets) else None,
            n_confounders=first.n_confounders,
            horizon=first.horizon,
            demonstrator_types=first.demonstrator_types,
        )
        return cls(pd.concat(frames, ignore_index=True), meta)


# ----------------------------------------------------------------------------- sampling
def _resolve_behaviour(
    cmdp: TabularCMDP, demonstrator: Demonstrator | np.ndarray | Sequence[tuple[float, np.ndarray]] | None
) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """(K,) weights, (K, S, U, X) policies and names of the demonstrator types to sample from."""
    if isinstance(demonstrator, Demonstrator):
        policies, weights, names = demonstrator.policies, demonstrator.weights, tuple(demonstrator.names)
        shape = (cmdp.n_states, cmdp.n_confounders, cmdp.n_actions)
        if policies.shape[1:] != shape:
            raise ValueError(f"demonstrator policies must be (K, S, U, X) with (S, U, X)={shape}, got {policies.shape}")
        return weights, policies, names
    if demonstrator is None:
        if cmdp.behaviour is None:
            demo = default_demonstrator(cmdp)
            return demo.weights, demo.policies, tuple(demo.names)
        comps = cmdp.behaviour
    else:
        comps = cmdp._check_behaviour(demonstrator)
    weights = np.array([w for w, _ in comps], dtype=np.float64)
    policies = np.stack([p for _, p in comps])
    return weights, policies, tuple(f"type{k}" for k in range(len(comps)))


def _inverse_cdf(cdf: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Row-wise inverse-CDF draw: ``cdf`` (n, K) cumulative probabilities, ``r`` (n,) uniforms."""
    return np.minimum((r[:, None] * cdf[:, -1:] >= cdf).sum(1), cdf.shape[1] - 1)


def sample_demonstrations(
    cmdp: TabularCMDP,
    n_episodes: int,
    seed: int | None = None,
    *,
    task: int = 0,
    include_confounder: bool = False,
    demonstrator: Demonstrator | np.ndarray | Sequence[tuple[float, np.ndarray]] | None = None,
    progress: bool = False,
    env_id: str | None = None,
    confounding: str | None = None,
    extra: dict[str, Any] | None = None,
) -> ObservationalDataset:
    """Draw confounded demonstrations from the exact tabular model, all episodes stepping together.

    Per episode a demonstrator type ``k`` is drawn from the mixture weights and the initial state
    from ``cmdp.initial``; per step ``u ~ P(u | s)``, ``x ~ f_X^k(s, u)``, ``s' = f_S(s, x, u)``,
    ``y = f_Y(s, x, u)``.  An episode ends when ``s'`` is terminal (``terminated``) or at the time
    limit ``cmdp.horizon`` (``truncated``).  Episodes that start in a terminal state have no rows.

    :param cmdp: the structural model.
    :param n_episodes: number of episodes, >= 0.
    :param seed: seed of ``numpy.random.default_rng``; the same seed gives bit-identical data.
    :param task: value of the ``task`` column.
    :param include_confounder: add the hidden ``wind`` and ``demonstrator`` columns.
    :param demonstrator: a :class:`Demonstrator`, an (S, U, X) policy or ``[(weight, policy), ...]``;
        default ``cmdp.behaviour``, else :func:`default_demonstrator`.
    :param progress: show a tqdm bar of finished episodes.
    :param env_id: recorded in the metadata.
    :param confounding: recorded in the metadata.
    :param extra: further JSON-serialisable metadata.
    """
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, int | np.integer) or n_episodes < 0:
        raise ValueError(f"n_episodes must be a non-negative integer, got {n_episodes!r}")
    if isinstance(task, bool) or not isinstance(task, int | np.integer) or task < 0:
        raise ValueError(f"task must be a non-negative integer, got {task!r}")
    from tqdm.auto import tqdm

    weights, policies, names = _resolve_behaviour(cmdp, demonstrator)
    rng = np.random.default_rng(seed)
    n = int(n_episodes)
    horizon = int(cmdp.horizon)
    wind_cdf = np.cumsum(cmdp.wind_probs, axis=-1)
    pol_cdf = np.cumsum(policies, axis=-1)  # (K, S, U, X)
    types = rng.choice(len(weights), size=n, p=weights / weights.sum())
    state = rng.choice(cmdp.n_states, size=n, p=cmdp.initial / cmdp.initial.sum())
    alive = np.flatnonzero(~cmdp.terminal[state])
    records: list[tuple[np.ndarray, ...]] = []
    bar = tqdm(total=n, disable=not progress, unit="ep", desc="demonstrations")
    bar.update(n - len(alive))
    for t in range(horizon):
        if len(alive) == 0:
            break
        s = state[alive]
        u = _inverse_cdf(wind_cdf[s], rng.random(len(alive)))
        x = _inverse_cdf(pol_cdf[types[alive], s, u], rng.random(len(alive)))
        s2 = cmdp.next_state[s, x, u]
        y = cmdp.reward_fn[s, x, u]
        term = cmdp.terminal[s2]
        trunc = ~term if t == horizon - 1 else np.zeros(len(alive), dtype=bool)
        records.append((alive, np.full(len(alive), t), s, x, y, s2, term, trunc, u))
        state[alive] = s2
        done = term | trunc
        bar.update(int(done.sum()))
        alive = alive[~done]
    bar.close()
    if records:
        ep, tt, s, x, y, s2, term, trunc, u = (np.concatenate(c) for c in zip(*records, strict=True))
    else:
        ep, tt, s, x, s2, u = (np.zeros(0, dtype=np.int64) for _ in range(6))
        y = np.zeros(0)
        term = trunc = np.zeros(0, dtype=bool)
    order = np.lexsort((tt, ep))
    data = {
        "task": np.full(len(ep), int(task), dtype=np.int64),
        "episode": ep[order].astype(np.int64),
        "t": tt[order].astype(np.int64),
        "state": s[order].astype(np.int64),
        "action": x[order].astype(np.int64),
        "reward": y[order].astype(np.float64),
        "next_state": s2[order].astype(np.int64),
        "terminated": term[order],
        "truncated": trunc[order],
    }
    if include_confounder:
        data["wind"] = u[order].astype(np.int64)
        data["demonstrator"] = types[ep[order]].astype(np.int64)
    meta = DatasetMetadata(
        n_states=cmdp.n_states,
        n_actions=cmdp.n_actions,
        reward_range=tuple(cmdp.reward_range),  # type: ignore[arg-type]
        env_id=env_id,
        confounding=confounding,
        seed=None if seed is None else int(seed),
        n_confounders=cmdp.n_confounders,
        horizon=horizon,
        demonstrator_types=names,
        extra={"task": int(task), "sampler": "tabular", **(extra or {})},
    )
    return ObservationalDataset(pd.DataFrame(data), meta)


def collect_with_env(
    env,
    n_episodes: int,
    seed: int | None = None,
    *,
    task: int | None = None,
    include_confounder: bool = False,
    progress: bool = False,
) -> ObservationalDataset:
    """Collect demonstrations through a Windy MiniGrid env's observational mode (slow reference path).

    Each episode is ``env.reset()`` (seeded with ``seed`` the first time) followed by
    ``env.unwrapped.see()`` until termination or truncation; the demonstrator is the env's default
    one.  States are the env's tabular indices (``info["state_index"]``).

    :param env: a Windy MiniGrid env (possibly wrapped).
    :param n_episodes: number of episodes, >= 0.
    :param seed: seed of the first reset.
    :param task: value of the ``task`` column (default: the env's index of its current task, or 0).
    :param include_confounder: add the ``wind`` and ``demonstrator`` columns.
    :param progress: show a tqdm bar.
    """
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, int | np.integer) or n_episodes < 0:
        raise ValueError(f"n_episodes must be a non-negative integer, got {n_episodes!r}")
    from tqdm.auto import tqdm

    base = env.unwrapped
    if not hasattr(base, "see") or not hasattr(base, "to_cmdp"):
        raise ValueError(f"collect_with_env needs a Windy MiniGrid env with see() and to_cmdp(), got {type(base).__name__}")
    if task is None:
        task = base.tasks.index(base.task) if base.task in base.tasks else 0
    cmdp = base.to_cmdp(with_demonstrator=False)
    cols: dict[str, list] = {c: [] for c in (*COLUMNS, *CONFOUNDER_COLUMNS)}
    old_flag = base.wind_in_info
    base.wind_in_info = True
    try:
        for k in tqdm(range(int(n_episodes)), disable=not progress, unit="ep", desc="demonstrations (env)"):
            _, info = env.reset(seed=seed if k == 0 else None)
            state, t = int(info["state_index"]), 0
            while True:
                _, action, reward, terminated, truncated, info = base.see()
                nxt = int(info["state_index"])
                for c, v in zip(
                    (*COLUMNS, *CONFOUNDER_COLUMNS),
                    (task, k, t, state, action, reward, nxt, terminated, truncated, info["wind"], base._demo_type),
                    strict=True,
                ):
                    cols[c].append(v)
                state, t = nxt, t + 1
                if terminated or truncated:
                    break
    finally:
        base.wind_in_info = old_flag
    frame = pd.DataFrame({c: np.asarray(v) for c, v in cols.items()})
    frame = frame.astype({c: np.int64 for c in _INT_COLUMNS}).astype({"reward": np.float64})
    if not include_confounder:
        frame = frame.drop(columns=list(CONFOUNDER_COLUMNS))
    demo = base.demonstrator
    meta = DatasetMetadata(
        n_states=cmdp.n_states,
        n_actions=cmdp.n_actions,
        reward_range=tuple(cmdp.reward_range),  # type: ignore[arg-type]
        env_id=env.spec.id if getattr(env, "spec", None) is not None else None,
        confounding=getattr(base, "confounding", None),
        seed=None if seed is None else int(seed),
        n_confounders=cmdp.n_confounders,
        horizon=int(cmdp.horizon),
        demonstrator_types=tuple(demo.names) if demo is not None else None,
        extra={"task": int(task), "domain": getattr(base, "domain", None), "sampler": "env.see"},
    )
    return ObservationalDataset(frame, meta)


# ----------------------------------------------------------------------------- CLI: cfb demos
cli_help = "sample confounded demonstrations of a Windy MiniGrid task to a CSV"


def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cfb demos``."""
    parser.add_argument("--env", default="WindyPickUpKey-v0", help="Gymnasium id of a Windy MiniGrid family")
    parser.add_argument("--task", type=int, default=0, help="task index in the domain's task list")
    parser.add_argument("--episodes", type=int, default=2000, help="number of demonstrations")
    parser.add_argument("--out", required=True, help="output CSV path (written atomically)")
    parser.add_argument("--seed", type=int, default=0, help="sampling seed")
    parser.add_argument("--confounding", choices=("strong", "weak"), default="strong", help="passage wind level")
    parser.add_argument("--domain", choices=("source", "target"), default="source", help="task domain")
    parser.add_argument(
        "--include-confounder", action="store_true", help="also write the hidden wind and demonstrator type (diagnostics)"
    )
    parser.add_argument(
        "--cautious-fraction", type=float, default=DEFAULT_CAUTIOUS_FRACTION, help="share of cautious (wind-blind) episodes"
    )
    parser.add_argument("--epsilon", type=float, default=DEFAULT_EPSILON, help="probability of a random action")


def run_cli(args: argparse.Namespace) -> int:
    """Run ``cfb demos``: compile the task, sample, write the CSV, print a summary."""
    import gymnasium as gym

    try:
        if args.episodes < 0:
            raise ValueError(f"--episodes must be non-negative, got {args.episodes}")
        try:
            env = gym.make(args.env, task=args.task, domain=args.domain, confounding=args.confounding)
        except TypeError as exc:
            raise ValueError(f"--env {args.env!r} is not a Windy MiniGrid family ({exc})") from None
        base: Any = env.unwrapped
        if not hasattr(base, "to_cmdp"):
            raise ValueError(f"--env {args.env!r} is not a Windy MiniGrid family (it has no tabular twin)")
        cmdp = base.to_cmdp(cautious_fraction=args.cautious_fraction, epsilon=args.epsilon)
        demo = default_demonstrator(cmdp, cautious_fraction=args.cautious_fraction, epsilon=args.epsilon)
        start = time.perf_counter()
        data = sample_demonstrations(
            cmdp,
            args.episodes,
            seed=args.seed,
            task=args.task,
            include_confounder=args.include_confounder,
            demonstrator=demo,
            progress=True,
            env_id=args.env,
            confounding=args.confounding,
            extra={
                "domain": args.domain,
                "cautious_fraction": float(args.cautious_fraction),
                "epsilon": float(args.epsilon),
            },
        )
        elapsed = time.perf_counter() - start
        path = data.save(args.out)
    except (ValueError, gym.error.Error) as exc:
        print(f"cfb demos: error: {exc}", file=sys.stderr)
        return 2
    passage = getattr(cmdp, "passage", None)
    share = f", through a windy passage {data.visited_episodes(passage).mean():.1%}" if passage is not None else ""
    print(f"wrote {len(data)} transitions in {data.n_episodes} episodes to {path} (sampled in {elapsed:.2f}s{share})")
    return 0
