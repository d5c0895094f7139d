"""Observational datasets of confounded demonstrations (``D_obs`` in the paper, §3): storage and access.

An :class:`ObservationalDataset` is a validated table of transitions, one row per decision, with
the columns of :data:`cfb_sb3.data.schema.COLUMNS` (the schema, its dtypes and the checks are
described in :mod:`cfb_sb3.data.schema`) and its :class:`~cfb_sb3.data.schema.DatasetMetadata`.

Sizes and provenance travel with the data: in the CSV as a first line ``# cfb-sb3-dataset {json}``,
in a Minari dataset under the metadata key ``"cfb_sb3"``.  Loading validates schema, dtypes,
ranges, NaNs and episode structure and raises a :class:`ValueError` that names the file, the
column, the row and the value.  CSV files are written atomically.
"""

from __future__ import annotations

import json
import os
import shutil
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
import pandas as pd

from cfb_sb3.core.atomic import atomic_open
from cfb_sb3.data.schema import BOOL_COLUMNS, COLUMNS, CONFOUNDER_COLUMNS, DatasetMetadata, check_schema, validate_frame

__all__ = ["ObservationalDataset"]

_HEADER_PREFIX = "# cfb-sb3-dataset "
_MINARI_KEY = "cfb_sb3"
_ROWS_KEY = "rows"  # the header's row count (not part of the metadata)


#: leading bytes of the binary formats a dataset file is most often confused with -> what the file probably is
_MAGIC: dict[bytes, str] = {
    b"\x89HDF\r\n\x1a\n": "an HDF5 file (a Minari dataset's main_data.hdf5? use ObservationalDataset.from_minari(id))",
    b"PK\x03\x04": "a zip archive (an SB3 model, a .npz?)",
    b"PAR1": "a Parquet file (read it with pandas.read_parquet and ObservationalDataset.from_dataframe)",
    b"\x1f\x8b": "gzip-compressed (decompress it first)",
    b"\x93NUMPY": "a NumPy .npy array",
    b"\x80": "a Python pickle",
}


def _check_text(path: Path) -> None:
    """A ``ValueError`` naming ``path`` when its start is not UTF-8 text (a binary file is not a CSV dataset)."""
    with open(path, "rb") as handle:
        head = handle.read(65536)
    kind = next((what for magic, what in _MAGIC.items() if head.startswith(magic)), None)
    if kind is None and b"\x00" in head:
        kind = "binary (it holds NUL bytes)"
    if kind is None:
        try:
            head.decode("utf-8")
        except UnicodeDecodeError as exc:
            if exc.start < len(head) - 3:  # not merely a multi-byte character cut by the 64 KiB window
                kind = f"not UTF-8 text (byte {exc.start}: {head[exc.start : exc.start + 1]!r})"
    if kind is not None:
        raise ValueError(
            f"{path}: not a CSV dataset: the file is {kind}; expected a UTF-8 CSV written by ObservationalDataset.save "
            "(or a plain CSV with the columns of cfb_sb3.identification.DATA_COLUMNS)"
        )


def _write_rows(handle: IO[str], frame: pd.DataFrame) -> None:
    """Write the CSV body (split out so tests can make it fail midway)."""
    frame.to_csv(handle, index=False, lineterminator="\n")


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
        self._frame = validate_frame(frame, metadata)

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
        check_schema(df)  # name missing/extra columns before inferring anything from them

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

        The first line is ``# cfb-sb3-dataset {json metadata}`` (plus ``"rows"``, the number of data
        rows, which :meth:`load` checks); then a header row and the data.  The file gets the user's
        umask, as a plain ``open`` would give it.

        :raises IsADirectoryError: if ``path`` is a directory.
        """
        path = Path(path)
        header = {**self.metadata.to_dict(), _ROWS_KEY: len(self)}
        with atomic_open(path) as handle:
            handle.write(_HEADER_PREFIX + json.dumps(header, sort_keys=True) + "\n")
            _write_rows(handle, self._frame)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, **overrides: Any) -> ObservationalDataset:
        """Read and validate a CSV written by :meth:`save` (or a plain CSV with the schema's columns).

        :param path: the file.
        :param overrides: metadata fields that replace (or, for a plain CSV, supply) the header's.

        A file cut short is rejected: at a line boundary inside an episode (its last row has neither
        ``terminated`` nor ``truncated``), or between episodes (fewer rows than the header's ``"rows"``).

        :raises ValueError: naming the file and what is wrong (column, row, value, episode), or that it is no CSV
            dataset at all (a binary file).
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no dataset file at {path}")
        _check_text(path)
        try:
            with open(path, encoding="utf-8") as handle:
                first = handle.readline()
        except UnicodeDecodeError as exc:
            raise ValueError(f"{path}: not a CSV dataset: its first line is not UTF-8 text ({exc.reason})") from None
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
            if not isinstance(meta, dict):
                raise ValueError(f"{path}: the metadata header must be a JSON object, got {type(meta).__name__}")
        try:
            frame = pd.read_csv(path, skiprows=skip, encoding="utf-8")
        except (pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
            raise ValueError(f"{path}: not a readable CSV ({exc})") from None
        except UnicodeDecodeError as exc:
            what = f"byte {exc.start} of a line is not UTF-8 text ({exc.reason})"
            raise ValueError(f"{path}: not a CSV dataset: {what}") from None
        rows = meta.pop(_ROWS_KEY, None)
        meta.update(overrides)
        try:
            dataset = cls.from_dataframe(frame, metadata=meta)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
        if rows is not None and rows != len(frame):
            raise ValueError(
                f"{path}: the header records {rows} rows, the file holds {len(frame)}: the file is cut short "
                f'(or was edited: remove "{_ROWS_KEY}" from its first line to accept it)'
            )
        return dataset

    # ------------------------------------------------------------------ Minari
    def to_minari(self, dataset_id: str, *, overwrite: bool = False, **kwargs: Any):
        """Write a Minari dataset (Farama's offline-RL format) with discrete observation/action spaces.

        Observations are the state indices (``Discrete(n_states)``; ``T + 1`` per episode, Minari's
        convention), actions ``Discrete(n_actions)``.  ``infos`` carry ``task`` and ``episode`` and,
        if present, the confounders (``infos[k][i + 1]`` belongs to step ``i``; ``infos[k][0]`` is
        ``-1``).  The metadata are stored as JSON under the key ``"cfb_sb3"``.

        :param dataset_id: Minari id, e.g. ``"cfb/windy-pickupkey-v0"`` (under ``MINARI_DATASETS_PATH``).
        :param overwrite: replace a local dataset of that id (the old one is kept until the new one is written);
            without it an existing id is a ``ValueError`` naming the id, its folder and this option.
        :param kwargs: passed to :func:`minari.create_dataset_from_buffers` (``author``, ``description``, ...).
        :return: the :class:`minari.MinariDataset`.
        """
        import minari
        from gymnasium import spaces
        from minari.data_collector.episode_buffer import EpisodeBuffer
        from minari.storage.datasets_root_dir import get_dataset_path

        if not isinstance(dataset_id, str) or not dataset_id:
            raise ValueError(f"dataset_id must be a non-empty string such as 'cfb/windy-pickupkey-v0', got {dataset_id!r}")
        target = Path(get_dataset_path(dataset_id))
        if target.exists() and not overwrite:
            raise ValueError(
                f"a Minari dataset {dataset_id!r} already exists at {target}: pass overwrite=True to replace it, "
                f"delete it (minari.delete_dataset({dataset_id!r})), or choose another id or version"
            )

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
        backup = target.with_name(f".{target.name}.replaced-{os.getpid()}") if target.exists() else None
        if backup is not None:
            shutil.rmtree(backup, ignore_errors=True)
            os.replace(target, backup)  # kept until the new dataset is complete
        try:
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
        except BaseException:
            if backup is not None:
                shutil.rmtree(target, ignore_errors=True)
                os.replace(backup, target)
            raise
        if backup is not None:
            shutil.rmtree(backup, ignore_errors=True)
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
            data = {c: np.zeros(0, dtype=bool if c in BOOL_COLUMNS else np.int64) for c in COLUMNS}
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

    # unhashable (mutable, compared by value); mypy types object.__hash__ as a method, so None needs the ignore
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

    def landing_reward_conflicts(self, atol: float = 1e-9) -> pd.DataFrame:
        """The landing pairs ``(s, s')`` whose observed rewards differ by more than ``atol``.

        The default reward model of :func:`~cfb_sb3.identification.bounds.manski_bounds` (``"transition"``)
        assumes ``Y ⊥ X, U | S, S'``: the reward depends only on where a step starts and where it
        lands, so the misaligned mass earns the reward ``g(s, s')`` observed for that pair.  A pair
        listed here rejects the assumption (two steps with the same start and landing earned different
        rewards); an empty frame means the data do not reject it (they cannot prove it).

        :param atol: rewards closer than this count as equal.
        :return: one row per conflicting pair, most observed first: ``state``, ``next_state``, ``rows``
            (observed transitions), ``reward_min``, ``reward_max`` and ``actions`` (the distinct actions seen).
        """
        groups = self._frame.groupby(["state", "next_state"], sort=True)
        table = groups["reward"].agg(rows="size", reward_min="min", reward_max="max")
        table["actions"] = groups["action"].agg(lambda a: tuple(sorted(set(a.tolist()))))
        table = table[table["reward_max"] - table["reward_min"] > atol].reset_index()
        return table.sort_values(["rows", "state", "next_state"], ascending=[False, True, True], ignore_index=True)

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
