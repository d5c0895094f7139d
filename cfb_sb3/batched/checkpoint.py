"""Checkpoints of a batched adaptation: a batch stopped part-way resumes where its last checkpoint left it.

A batch of K runs × thousands of iterations (:func:`~cfb_sb3.batched.adapt_batch`,
:func:`~cfb_sb3.batched.adapt_rl2_batch`; DPT's deployment, :func:`~cfb_sb3.dpt.batched_deployment.dpt_adapt_batch`,
saves its own state through the same class) returns its curves only when it ends.  Given a
:class:`BatchCheckpoint`, it saves, at the end of an iteration (after the update) every ``every_iterations``
iterations or ``every_seconds`` seconds, whichever comes first, everything the rest of the batch depends on:

* every learner's parameters and Adam state (both moments and the per-learner step counts);
* every random generator's state (each run's environment stream and its minibatch stream);
* the worlds and the rollout collector mid-episode (states, step counters, returns so far, episode starts; for
  RL² also the trials' inner-episode positions, the last observations and the LSTM states);
* the curve rows so far (``wall_time`` goes on from the saved elapsed time).

The learning-rate and clip schedules need nothing more: their progress is a function of the iteration (a schedule
enters the identity by what it computes, :func:`stable_identity`, so a restarted process resumes with the same one).  A rerun
of the batch with the same checkpoint restores all of it and goes on at the next iteration; its curves are the
bytes an uninterrupted batch gives, ``wall_time`` aside (``tests/test_batch_checkpoint.py``, for both engines).

A checkpoint is used only if it belongs to this very batch: its identity (the caller's, e.g. the experiment spec,
the code fingerprint and the runs, plus the engine's own: settings, digests of the initialisations, the batched
package's source, library versions, torch threads) must equal this batch's, its payload must match the digest in
its header and its arrays the batch's shapes and dtypes.  Anything else is ignored with a logged line saying why
(never silently used) and overwritten by the batch's first save.

The file: a format line, a JSON header line (identity, iteration, payload digest), then an ``.npz`` payload read
with ``allow_pickle=False`` (loading a checkpoint cannot run code).  It is written atomically
(:func:`cfb_sb3.core.atomic.atomic_open`: temporary file, fsync, ``os.replace``), so a kill during a save leaves
the previous checkpoint whole.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import marshal
import re
import time
import types
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextvars import ContextVar
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO, cast

import numpy as np
import torch as th

from cfb_sb3.core.atomic import atomic_open

__all__ = [
    "CHECKPOINT_EVERY",
    "CHECKPOINT_SECONDS",
    "BatchCheckpoint",
    "EngineState",
    "active_checkpoint",
    "checkpointing",
    "engine_identity",
    "read_header",
    "restore_generators",
    "restore_world",
    "resume",
    "saved_progress",
    "source_digest",
    "state_digest",
    "world_arrays",
]

#: default iterations between two saves (about 4 minutes of a 15-run PPO batch at the paper's settings)
CHECKPOINT_EVERY = 250
#: default seconds between two saves, whatever the iteration count
CHECKPOINT_SECONDS = 600.0
#: the first line of a checkpoint file
_MAGIC = b"cfb-batch-checkpoint 1\n"


@dataclass
class EngineState:
    """What a batch is at the end of an iteration: what :class:`BatchCheckpoint` saves and gives back.

    :param iteration: iterations done (the batch goes on at ``iteration + 1``).
    :param elapsed: ``wall_time`` at the save (seconds of training so far).
    :param arrays: named numpy arrays (parameters, Adam state, world and collector state).
    :param generators: named lists of ``numpy.random.Generator`` states (``bit_generator.state``).
    :param rows: the curve rows so far, one list per run (the dicts of ``LearningCurveCallback.rows``).
    :param labels: each run's label columns (``method``, ``env_id``, ``task``, ``seed``), the same in every row.
    """

    iteration: int
    elapsed: float
    arrays: dict[str, np.ndarray]
    generators: dict[str, list[Mapping[str, Any]]]
    rows: list[list[dict[str, Any]]]
    labels: list[dict[str, Any]]


def learner_arrays(net: Any, optimizer: Any) -> dict[str, np.ndarray]:
    """The learners' half of a checkpoint's arrays, either engine: the stacked parameters and the Adam state (copies)."""
    return {
        "params": net.params.detach().cpu().numpy().copy(),
        "adam.exp_avg": optimizer.exp_avg.detach().cpu().numpy().copy(),
        "adam.exp_avg_sq": optimizer.exp_avg_sq.detach().cpu().numpy().copy(),
        "adam.steps": optimizer.steps.copy(),
    }


def restore_learners(arrays: Mapping[str, np.ndarray], net: Any, optimizer: Any) -> None:
    """Put :func:`learner_arrays` back, the tensors in place (the networks' leaves are views of them)."""
    with th.no_grad():
        net.params.copy_(th.from_numpy(arrays["params"]))
        optimizer.exp_avg.copy_(th.from_numpy(arrays["adam.exp_avg"]))
        optimizer.exp_avg_sq.copy_(th.from_numpy(arrays["adam.exp_avg_sq"]))
    optimizer.steps[:] = arrays["adam.steps"]


def generator_states(**streams: Sequence[np.random.Generator]) -> dict[str, list[Mapping[str, Any]]]:
    """A checkpoint's generators: each named stream's generators' states, one per run (the PPO engines save
    ``environment`` and ``minibatches``; DPT's deployment ``environment`` and ``actions``)."""
    return {name: [g.bit_generator.state for g in gens] for name, gens in streams.items()}


def restore_generators(saved: EngineState, **streams: Sequence[np.random.Generator]) -> None:
    """Put :func:`generator_states` back into the generators of each named stream."""
    for name, gens in streams.items():
        for g, state in zip(gens, saved.generators[name], strict=True):
            g.bit_generator.state = state


def world_arrays(world: Any) -> dict[str, np.ndarray]:
    """A :class:`~cfb_sb3.batched.world.BatchedTabularWorld` mid-episode: its copies' states, step counters and
    returns so far (copies)."""
    return {"world.state": world.state.copy(), "world.steps": world.steps.copy(), "world.returns": world.returns.copy()}


def restore_world(arrays: Mapping[str, np.ndarray], world: Any) -> None:
    """Put :func:`world_arrays` back."""
    world.state, world.steps, world.returns = arrays["world.state"], arrays["world.steps"], arrays["world.returns"]


def state_digest(state: Mapping[str, Any] | None) -> str | None:
    """SHA-256 of a ``state_dict`` (names, dtypes, shapes and values); ``None`` for ``None`` (a random init)."""
    if state is None:
        return None
    digest = hashlib.sha256()
    for key in sorted(state):
        value = state[key]
        array = value.detach().cpu().contiguous().numpy() if hasattr(value, "detach") else np.ascontiguousarray(value)
        digest.update(f"{key}\0{array.dtype.str}\0{array.shape}\0".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def source_digest(folder: Path | None = None) -> str:
    """SHA-256 of a package folder's ``.py`` files (default: the batched engine's own source, this folder)."""
    digest = hashlib.sha256()
    for path in sorted((folder or Path(__file__).resolve().parent).glob("*.py")):
        digest.update(f"{path.name}\0".encode() + path.read_bytes() + b"\0")
    return digest.hexdigest()


def engine_identity(engine: str, **settings: Any) -> dict[str, Any]:
    """The engine's half of a checkpoint's identity: ``settings`` plus what else decides the bytes.

    :param engine: ``"ppo"`` or ``"recurrent_ppo"``.
    :param settings: everything the runs depend on (env, tasks, seeds, budget, hyperparameters, init digests, ...).
    """
    versions = {"numpy": np.__version__, "torch": th.__version__}
    return _plain(
        {"engine": engine, **settings, "torch_threads": th.get_num_threads(), "versions": versions, "source": source_digest()}
    )


#: the part of a default ``repr`` that differs from one process to the next
_ADDRESS = re.compile(r" at 0x[0-9a-fA-F]+")


def stable_identity(value: Any) -> Any:
    """``value`` described by what it computes, the same in every process: the identity of a setting that may be a
    callable (a learning-rate or clip schedule).

    A dataclass gives its fields; a Python function (a ``lambda``, a closure such as SB3's ``get_linear_fn``) its
    qualified name, a digest of its code and its defaults' and closure cells' identities, so that the same schedule
    resumes a checkpoint after a restart and another one does not; an object whose ``repr`` holds no address (SB3's
    ``LinearSchedule(start=..., ...)``) its ``repr``; another object its type and attributes.  A plain ``repr``
    would hold the object's memory address and never match a saved identity.
    """
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {
            "type": type(value).__qualname__,
            **{f.name: stable_identity(getattr(value, f.name)) for f in dataclasses.fields(value)},
        }
    if isinstance(value, types.FunctionType):
        code = hashlib.sha256(marshal.dumps(value.__code__)).hexdigest()
        cells = [stable_identity(c.cell_contents) for c in value.__closure__ or ()]
        defaults = [stable_identity(d) for d in value.__defaults__ or ()]
        return {"function": f"{value.__module__}.{value.__qualname__}", "code": code, "closure": cells, "defaults": defaults}
    if isinstance(value, dict):
        return {str(k): stable_identity(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [stable_identity(v) for v in value]
    if value is None or isinstance(value, bool | int | float | str):
        return value
    text = repr(value)
    if not _ADDRESS.search(text):
        return text
    attributes = getattr(value, "__dict__", None)
    if isinstance(attributes, dict):
        return {"type": f"{type(value).__module__}.{type(value).__qualname__}", **stable_identity(attributes)}
    return text  # no way to tell what it computes: it matches only itself in this process


def _plain(value: Any) -> Any:
    """``value`` as JSON gives it back (tuples to lists, unknown objects to their ``repr``): comparable with a read one."""
    return json.loads(json.dumps(value, sort_keys=True, default=repr))


def _differences(saved: Any, current: Any, prefix: str = "") -> list[str]:
    """The dotted keys where two identities differ."""
    if not isinstance(saved, dict) or not isinstance(current, dict):
        return [] if saved == current else [prefix or "identity"]
    out = []
    for key in sorted(set(saved) | set(current)):
        name = f"{prefix}.{key}" if prefix else str(key)
        if key not in saved or key not in current:
            out.append(name)
        elif saved[key] != current[key]:
            out += _differences(saved[key], current[key], name)
    return out


def read_header(path: str | Path) -> dict[str, Any] | None:
    """The JSON header of the checkpoint file at ``path`` (identity, iteration, ...), ``None`` if it has none."""
    try:
        with open(path, "rb") as fh:
            if fh.readline() != _MAGIC:
                return None
            header = json.loads(fh.readline())
    except (OSError, ValueError):
        return None
    return header if isinstance(header, dict) else None


def saved_progress(path: str | Path, identity: Mapping[str, Any] | None = None) -> tuple[int, int]:
    """``(iteration, n_iterations)`` of the checkpoint at ``path``, from its header alone (the payload is not read).

    What a rerun of the batch would resume from, as far as the header tells: the payload's digest and the engine's
    half of the identity (the initialisations' digests, ...) are checked only when the batch starts.

    :param identity: the caller's half of the batch's identity (:attr:`BatchCheckpoint.identity`); if given, the
        header's must equal it.
    :raises ValueError: ``"unreadable checkpoint"`` (no header of this format), or ``"checkpoint of another batch
        (its identity differs in ...)"``.
    """
    header = read_header(path)
    iteration, n_iterations = (header or {}).get("iteration"), (header or {}).get("n_iterations")
    saved = (header or {}).get("identity")
    if not isinstance(iteration, int) or not isinstance(n_iterations, int) or not isinstance(saved, dict):
        raise ValueError("unreadable checkpoint")
    if identity is not None:
        differ = _differences({k: v for k, v in saved.items() if k != "engine"}, _plain(dict(identity)))
        if differ:
            raise ValueError(f"checkpoint of another batch (its identity differs in {', '.join(differ)})")
    return iteration, n_iterations


#: the checkpoint the batched engines use when they are given none (see :func:`checkpointing`)
_ACTIVE: ContextVar[BatchCheckpoint | None] = ContextVar("cfb_sb3_batch_checkpoint", default=None)


@contextlib.contextmanager
def checkpointing(checkpoint: BatchCheckpoint | None) -> Iterator[BatchCheckpoint | None]:
    """Within the block, a batched adaptation called without ``checkpoint=`` uses ``checkpoint``.

    For a caller that reaches the engine through code that does not pass ``checkpoint=`` on.
    """
    token = _ACTIVE.set(checkpoint)
    try:
        yield checkpoint
    finally:
        _ACTIVE.reset(token)


def active_checkpoint() -> BatchCheckpoint | None:
    """The checkpoint of the enclosing :func:`checkpointing` block, if any."""
    return _ACTIVE.get()


def _positive_or_none(name: str, value: Any, kind: type) -> None:
    if value is None:
        return
    ok = isinstance(value, int) if kind is int else isinstance(value, int | float)
    if isinstance(value, bool) or not ok or not 0 < value < float("inf"):
        raise ValueError(f"{name} must be a positive {'integer' if kind is int else 'number'} or None, got {value!r}")


@dataclass
class BatchCheckpoint:
    """Where and how often a batch saves its state, and what it must be to be resumed from.

    :param path: the checkpoint file (its folder is made when needed).
    :param identity: the caller's half of the identity (JSON-able), e.g. the experiment spec, the code fingerprint
        and the runs; the engine adds its own (:func:`engine_identity`).
    :param every_iterations: save after every this many iterations (``None``: not by count).
    :param every_seconds: save when this many seconds passed since the start or the last save (``None``: not by time).
    :param name: how log lines name the batch (default: the file's stem).
    :param log: where the "resumed" and "ignored" lines go (default ``print``).
    :param on_iteration: called with the iteration number at the end of every iteration, after any save; an
        exception raised there stops the batch as a crash would (tests use it to stop a batch part-way).
    """

    path: Path
    identity: Mapping[str, Any] = field(default_factory=dict)
    every_iterations: int | None = CHECKPOINT_EVERY
    every_seconds: float | None = CHECKPOINT_SECONDS
    name: str | None = None
    log: Callable[[str], None] | None = None
    on_iteration: Callable[[int], None] | None = None
    #: seconds each save took (capture, serialisation, write and fsync)
    save_seconds: list[float] = field(default_factory=list)
    #: size in bytes of the last file written
    size: int = 0

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        _positive_or_none("every_iterations", self.every_iterations, int)
        _positive_or_none("every_seconds", self.every_seconds, float)
        self._identity: dict[str, Any] | None = None
        self._n_iterations = 0
        self._last_save = time.monotonic()
        #: the curve columns packed so far, ``(K, n)`` each (the rows only grow: a save packs the new ones)
        self._columns: dict[str, np.ndarray] = {}

    @property
    def label(self) -> str:
        return self.name or self.path.stem

    def _say(self, message: str) -> None:
        (self.log or (lambda text: print(text, flush=True)))(message)

    # ------------------------------------------------------------------ the engine's side
    def start(self, engine: Mapping[str, Any], template: EngineState, n_iterations: int) -> EngineState | None:
        """Bind the checkpoint to a batch; return the saved state to resume from, or ``None`` (start afresh).

        :param engine: the engine's identity (:func:`engine_identity`).
        :param template: the batch's state before its first iteration: a saved state must have its arrays' names,
            shapes and dtypes, its generators and its runs' labels.
        :param n_iterations: the batch's iterations.
        """
        if self._identity is not None:
            raise ValueError(f"a BatchCheckpoint serves one batch; {self.path} already serves one")
        self._identity = _plain({**self.identity, "engine": dict(engine)})
        self._n_iterations = int(n_iterations)
        self._last_save = time.monotonic()
        if not self.path.exists():
            return None
        try:
            state, self._columns = self._load(template)
        except Exception as exc:  # whatever is wrong with the file, the batch starts afresh, and says why
            why = str(exc) if isinstance(exc, ValueError) else f"it is unreadable ({type(exc).__name__}: {exc})"
            self._say(f"ignored checkpoint {self.path}: {why}; {self.label} starts at iteration 1")
            return None
        self._say(f"resumed {self.label} at iteration {state.iteration:,} of {self._n_iterations:,}")
        return state

    def due(self, iteration: int) -> bool:
        """Whether to save at the end of ``iteration`` (never at the last one: the curves are returned then)."""
        if self._identity is None or iteration >= self._n_iterations:
            return False
        by_count = self.every_iterations is not None and iteration % self.every_iterations == 0
        by_time = self.every_seconds is not None and time.monotonic() - self._last_save >= self.every_seconds
        return by_count or by_time

    def save(self, state: EngineState) -> None:
        """Write ``state`` atomically (the previous checkpoint stays whole until the new one replaces it)."""
        if self._identity is None:
            raise ValueError("BatchCheckpoint.save before start(): the checkpoint is bound to no batch")
        t0 = time.perf_counter()
        meta = {"generators": state.generators, "labels": state.labels, "row_keys": _row_keys(state)}
        arrays = {f"a/{k}": v for k, v in state.arrays.items()}
        arrays.update(self._pack_rows(state))
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        buffer = io.BytesIO()
        np.savez(buffer, **cast(dict[str, Any], arrays))
        payload = buffer.getvalue()
        header = {
            "identity": self._identity,
            "iteration": int(state.iteration),
            "n_iterations": self._n_iterations,
            "elapsed": float(state.elapsed),
            "payload_sha256": hashlib.sha256(payload).hexdigest(),
            "payload_bytes": len(payload),
        }
        data = _MAGIC + json.dumps(header, sort_keys=True).encode() + b"\n" + payload
        with atomic_open(self.path) as handle:  # a text handle over the temporary file: the bytes go to its buffer
            cast(TextIO, handle).buffer.write(data)
        self.size = len(data)
        self._last_save = time.monotonic()
        self.save_seconds.append(time.perf_counter() - t0)

    def end_iteration(self, iteration: int, capture: Callable[[], EngineState]) -> None:
        """The end of ``iteration``: save ``capture()`` if one is :meth:`due`, then call :attr:`on_iteration`."""
        if self.due(iteration):
            self.save(capture())
        if self.on_iteration is not None:
            self.on_iteration(iteration)

    def _pack_rows(self, state: EngineState) -> dict[str, np.ndarray]:
        """The rows' numeric columns as ``(K, iterations)`` arrays ``r/<key>``, packing only the rows new since the
        last save (the labels are stored once per run, in ``meta``)."""
        lengths = {len(run) for run in state.rows}
        done = next(iter(self._columns.values())).shape[1] if self._columns else 0
        keys = sorted(f"r/{key}" for key, _ in _row_keys(state))
        if len(lengths) != 1 or min(lengths) < done or (self._columns and sorted(self._columns) != keys):
            self._columns, done = {}, 0  # not the packed rows and more: pack them all
        new = _pack_rows(state, done)
        self._columns = {k: np.concatenate([self._columns[k], v], axis=1) if k in self._columns else v for k, v in new.items()}
        return self._columns

    # ------------------------------------------------------------------ the caller's side
    def discard(self) -> None:
        """Delete the checkpoint file (once the batch's outputs are safely written)."""
        self.path.unlink(missing_ok=True)

    # ------------------------------------------------------------------ reading
    def _load(self, template: EngineState) -> tuple[EngineState, dict[str, np.ndarray]]:
        """The saved state, checked against this batch, and its packed curve columns; raises ``ValueError`` saying
        what does not fit."""
        data = self.path.read_bytes()
        if not data.startswith(_MAGIC):
            raise ValueError(f"not a batch checkpoint (its first line is not {_MAGIC.decode().strip()!r})")
        end = data.find(b"\n", len(_MAGIC))
        try:
            header = json.loads(data[len(_MAGIC) : end])
        except ValueError:
            header = None
        if end < 0 or not isinstance(header, dict):
            raise ValueError("its header is unreadable (corrupt or truncated)")
        differ = _differences(header.get("identity"), self._identity)
        if differ:
            shown = ", ".join(differ[:6]) + (", ..." if len(differ) > 6 else "")
            raise ValueError(f"it is of another batch (its identity differs in {shown})")
        payload = data[end + 1 :]
        if len(payload) != header.get("payload_bytes") or hashlib.sha256(payload).hexdigest() != header.get("payload_sha256"):
            raise ValueError("its content does not match the digest in its header (corrupt or truncated)")
        iteration = header.get("iteration")
        if isinstance(iteration, bool) or not isinstance(iteration, int) or not 1 <= iteration < self._n_iterations:
            raise ValueError(f"its iteration {iteration!r} is not in 1..{self._n_iterations - 1}")
        with np.load(io.BytesIO(payload), allow_pickle=False) as npz:
            stored = {k: npz[k] for k in npz.files}
        meta = json.loads(stored.pop("meta").tobytes())
        arrays = {k[2:]: v.copy() for k, v in stored.items() if k.startswith("a/")}
        _check_arrays(arrays, template.arrays)
        generators = meta["generators"]
        _check_generators(generators, template.generators)
        if meta["labels"] != _plain(template.labels):
            raise ValueError(f"its runs are labelled {meta['labels']}, this batch's {_plain(template.labels)}")
        rows = _unpack_rows(stored, meta["row_keys"], template.labels, iteration)
        columns = {k: v for k, v in stored.items() if k.startswith("r/")}  # the next saves append to them
        return EngineState(iteration, float(header["elapsed"]), arrays, generators, rows, template.labels), columns


def resume(
    checkpoint: BatchCheckpoint | None,
    n_iterations: int,
    identity: Callable[[], Mapping[str, Any]],
    template: Callable[[], EngineState],
    restore: Callable[[EngineState], None],
) -> EngineState | None:
    """An engine's start: bind ``checkpoint`` to its batch and, if it holds this batch's state, restore it.

    :param checkpoint: the batch's checkpoint (``None``: nothing to do).
    :param n_iterations: the batch's iterations.
    :param identity: makes the engine's identity (:func:`engine_identity`; called only with a checkpoint).
    :param template: captures the batch before its first iteration (see :meth:`BatchCheckpoint.start`).
    :param restore: puts a saved state into the batch.
    :return: the restored state (go on at ``iteration + 1`` with its ``rows``), or ``None``: start afresh.
    """
    if checkpoint is None:
        return None
    saved = checkpoint.start(identity(), template(), n_iterations)
    if saved is not None:
        restore(saved)
    return saved


def _check_arrays(saved: Mapping[str, np.ndarray], expected: Mapping[str, np.ndarray]) -> None:
    if set(saved) != set(expected):
        raise ValueError(f"it holds the arrays {sorted(saved)}, this batch has {sorted(expected)}")
    for key, value in saved.items():
        want = expected[key]
        if value.shape != want.shape or value.dtype != want.dtype:
            raise ValueError(
                f"its array {key!r} is {value.dtype}{list(value.shape)}, this batch's {want.dtype}{list(want.shape)}"
            )


def _check_generators(saved: Mapping[str, Any], expected: Mapping[str, list[Mapping[str, Any]]]) -> None:
    if set(saved) != set(expected):
        raise ValueError(f"it holds the generators {sorted(saved)}, this batch has {sorted(expected)}")
    for key, states in saved.items():
        kinds = [s.get("bit_generator") for s in states]
        want = [s["bit_generator"] for s in expected[key]]
        if kinds != want:
            raise ValueError(f"its generators {key!r} are {kinds}, this batch's {want}")


def _row_keys(state: EngineState) -> list[list[str]]:
    """``[key, "int" | "float"]`` of the rows' non-label columns, in the rows' order."""
    first = next((r[0] for r in state.rows if r), None)
    if first is None:
        return []
    labels = set(state.labels[0])
    return [
        [k, "int" if isinstance(v, int) and not isinstance(v, bool) else "float"] for k, v in first.items() if k not in labels
    ]


def _pack_rows(state: EngineState, start: int = 0) -> dict[str, np.ndarray]:
    """The numeric columns of the rows from ``start`` on as ``(K, n)`` arrays ``r/<key>``."""
    out = {}
    for key, kind in _row_keys(state):
        dtype = np.int64 if kind == "int" else np.float64
        values = [[row[key] for row in run[start:]] for run in state.rows]
        out[f"r/{key}"] = np.array(values, dtype=dtype).reshape(len(state.rows), -1)
    return out


def _unpack_rows(
    stored: Mapping[str, np.ndarray], row_keys: Sequence[Sequence[str]], labels: Sequence[Mapping[str, Any]], iteration: int
) -> list[list[dict[str, Any]]]:
    """The rows back as dicts of Python ints and floats (what the engine appended), each run's labels last."""
    columns = []
    for key, _ in row_keys:
        values = stored[f"r/{key}"]
        if values.shape != (len(labels), iteration):
            raise ValueError(f"its curve column {key!r} has shape {list(values.shape)}, expected {[len(labels), iteration]}")
        columns.append((key, values.tolist()))  # tolist: Python ints / floats, exactly the stored values
    return [
        [{**{key: values[k][i] for key, values in columns}, **labels[k]} for i in range(iteration)] for k in range(len(labels))
    ]
