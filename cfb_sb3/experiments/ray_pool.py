"""The Ray backend of ``cfb experiment --backend ray``: every job of the grid is one Ray task.

:class:`RayPool` has the interface of :class:`~cfb_sb3.experiments.workers.WorkerPool` (``imap_unordered``
yields ``(i, result)`` as jobs end, a :class:`~cfb_sb3.experiments.workers.JobFailure` for a job that
raised or whose worker died), so the runner drives both alike and a task runs the very function a worker
process would (:func:`cfb_sb3.experiments.execute._run_job`): it writes its outputs atomically into the
results folder itself.  On a cluster of several machines that folder must therefore be on a file system
every node sees, at the same path, and every node must have the same cfb-sb3 installed.

- ``address=None``: a local Ray is started (``num_cpus`` = the number of workers) and shut down at the end;
  ``"auto"`` or ``"HOST:PORT"``: an existing cluster (``ray start --head``) is used and left running.  A
  process already connected to Ray (its caller ran ``ray.init``) keeps that connection.
- A task whose worker dies (``kill -9``, the out-of-memory killer, a lost node) is resubmitted by Ray itself
  (``max_retries``); if every attempt dies, the job is a failure of kind ``"died"``.  A task that raises
  is not retried (the runs are deterministic: it would raise again); it is a failure of kind ``"raised"``.
- At most as many tasks as the cluster has CPUs are in flight (one CPU each), so "started" means running
  and the slow jobs, submitted first, start first.  Leaving the ``with`` block by an exception (Ctrl-C
  included) cancels the tasks in flight.
- Ray's own logs stay where Ray keeps them (``/tmp/ray/session_*/logs`` on each node), never in the
  results folder; its workers' output is not copied to this terminal.  The raylet's messages (a dead worker,
  a retry) are: they name the run (each task's function carries the run's name) and, into a file or a pipe,
  carry no colour codes (``RAY_COLOR_PREFIX=0`` unless set).
- A cluster that refuses this machine's token (Ray's token authentication, on by default since Ray 2.61)
  is a ``ValueError`` that says so and how to fix it; the cluster commands are in ``docs/ray.md``.

Ray is an optional dependency (``pip install -e ".[ray]"``), imported only when a :class:`RayPool` is entered
or :func:`import_ray` is called.
"""

from __future__ import annotations

import logging
import os
import re
import socket
import sys
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from types import ModuleType, TracebackType
from typing import Any

from cfb_sb3.experiments.workers import JobFailure

__all__ = ["BACKENDS", "DEFAULT_MAX_RETRIES", "RayPool", "check_backend", "cluster_cpus", "connect_error", "import_ray"]

#: the values of ``cfb experiment --backend``
BACKENDS = ("process", "ray")
#: Ray's resubmissions of a task whose worker died, before the job counts as failed
DEFAULT_MAX_RETRIES = 2
#: the object store of a local Ray: results are small dicts, the runs write their own files
LOCAL_OBJECT_STORE_BYTES = 128 * 1024**2
_HOST_PORT = re.compile(r"^(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9](?:[A-Za-z0-9._-]*[A-Za-z0-9])?):(?P<port>[0-9]+)$")


def import_ray() -> ModuleType:
    """The ``ray`` module, or a ``ValueError`` that says how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise ValueError(
            f'--backend ray needs the ray package, which is not importable ({exc}); install it with pip install -e ".[ray]"'
        ) from None
    return ray


def check_backend(backend: str, address: str | None) -> None:
    """Raise ``ValueError`` naming a bad ``backend``, or an ``address`` that is malformed or given without Ray.

    :param backend: ``"process"`` or ``"ray"``.
    :param address: ``None`` (a local Ray), ``"auto"`` or ``"HOST:PORT"`` (an existing cluster); Ray only.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {list(BACKENDS)}")
    if address is None:
        return
    if backend != "ray":
        raise ValueError(f"--address {address!r} is given but the backend is {backend!r}; it needs --backend ray")
    if address == "auto":
        return
    match = _HOST_PORT.match(address)
    if match is None or not 1 <= int(match["port"]) <= 65535:
        raise ValueError(
            f"--address {address!r} is not 'auto' or HOST:PORT with a port in 1..65535 (e.g. 10.0.0.5:6379, "
            "the address `ray start --head` prints)"
        )


def _unreachable(address: str, timeout: float = 5.0) -> str | None:
    """Why a Ray cluster at ``address`` (``"auto"`` or ``"HOST:PORT"``) cannot be reached, or ``None`` if its port answers.

    ``ray.init`` itself retries a dead address for minutes; this fails in seconds.
    """
    import_ray()
    target = address
    if address == "auto":
        try:  # what ray.init(address="auto") would connect to: RAY_ADDRESS, or the cluster `ray start` left
            from ray._private.services import canonicalize_bootstrap_address

            target = canonicalize_bootstrap_address("auto") or ""
        except ConnectionError as exc:
            return str(exc)
        except Exception:  # a private API of Ray: where it moved, leave the check to ray.init
            return None
        if not target:
            return None
    host, _, port = target.rpartition(":")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except (OSError, ValueError) as exc:
        where = f"it found {target} (RAY_ADDRESS, or the latest `ray start` here), but " if address == "auto" else ""
        return f"{where}nothing answers at {target}: {type(exc).__name__}: {exc}"
    return None


def _call(initializer: Callable[[], None] | None, fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    """The body of every task: the pool's initializer, then the job."""
    if initializer is not None:
        initializer()
    return fn(*args)


def _named_call(name: str) -> Callable[..., Any]:
    """:func:`_call` under the function name ``name``: Ray's own messages ("Task <name> failed. There are 2 retries
    remaining ...") name a task by its function, whatever ``.options(name=...)`` says."""

    def call(initializer: Callable[[], None] | None, fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
        return _call(initializer, fn, args)

    call.__name__ = call.__qualname__ = name
    return call


def _is_authentication_error(exc: BaseException) -> bool:
    """Whether ``ray.init`` failed on token authentication (Ray >= 2.52; on by default for every cluster since 2.61)."""
    text = f"{type(exc).__name__} {exc}".lower()
    return "authenticationerror" in text or "authentication token" in text or "unauthenticated" in text


def connect_error(address: str | None, exc: BaseException) -> str:
    """The one-paragraph ``ValueError`` text of a failed ``ray.init``: what went wrong and how to fix it.

    :param address: ``None`` (a local Ray was being started), ``"auto"`` or ``"HOST:PORT"``.
    :param exc: what ``ray.init`` raised.
    """
    said = str(exc).split(". To connect to a cluster with token authentication")[0].strip()  # Ray's own hint follows
    said = f"{type(exc).__name__}: {said}"
    where = "start a local Ray" if address is None else f"connect to the Ray cluster at --address {address!r}"
    if _is_authentication_error(exc):
        return (
            f"could not {where}: Ray's token authentication failed (on by default since Ray 2.61): this machine has no "
            "token, or another one than the cluster's. Copy the cluster's token (`ray get-auth-token` on the head node "
            "prints it) to ~/.ray/auth_token here or to a file that RAY_AUTH_TOKEN_PATH names; a cluster started with "
            f"RAY_AUTH_MODE=disabled needs RAY_AUTH_MODE=disabled here too (see docs/ray.md). Ray said: {said}"
        )
    hint = "" if address is None else " (is `ray start --head` running there?)"
    return f"could not {where}{hint}: {said}"


def cluster_cpus(address: str) -> int:
    """The CPUs of the Ray cluster at ``address`` (``"auto"`` or ``"HOST:PORT"``): connects, counts, disconnects.

    ``ValueError`` (as :class:`RayPool` raises it) when the cluster cannot be reached.
    """
    with RayPool(1, address=address) as pool:
        return pool.n_workers


class RayPool:
    """Runs jobs as Ray tasks; use it as a context manager (see the module docstring).

    :param n_workers: the CPUs of the local Ray started when ``address`` is ``None``.
    :param initializer: called in the task before each job (it must be cheap and idempotent).
    :param address: ``None``, ``"auto"`` or ``"HOST:PORT"``.
    :param max_retries: Ray's resubmissions of a task whose worker died.
    """

    def __init__(
        self,
        n_workers: int,
        initializer: Callable[[], None] | None = None,
        *,
        address: str | None = None,
        max_retries: int = DEFAULT_MAX_RETRIES,
    ) -> None:
        if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
            raise ValueError(f"n_workers must be a positive integer, got {n_workers!r}")
        if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
            raise ValueError(f"max_retries must be an integer >= 0, got {max_retries!r}")
        check_backend("ray", address)
        self.address = address
        self.initializer = initializer
        self.max_retries = max_retries
        #: tasks in flight at once: ``n_workers`` on a local Ray, the cluster's CPUs on an existing one
        self.n_workers = n_workers
        self._ray: Any = None
        self._connected_here = False  # this pool called ray.init (and calls ray.shutdown)
        self._started_local = False  # ... and that started a local Ray
        self._remote: Any = None
        self._named: dict[str, Any] = {}  # name -> remote function of that name
        self._set_color_prefix = False  # this pool set RAY_COLOR_PREFIX=0 (and unsets it on close)
        self._gcs_address = "?"
        self._in_flight: dict[Any, int] = {}

    @property
    def where(self) -> str:
        """``"a local Ray (2 CPUs)"``, ``"the Ray cluster at 10.0.0.5:6379 (64 CPUs)"``, ..."""
        if self._started_local:
            return f"a local Ray ({self.n_workers} CPUs)"
        if self._connected_here and self.address == "auto":
            return f"the Ray cluster found by --address auto, at {self._gcs_address} ({self.n_workers} CPUs)"
        if self._connected_here:
            return f"the Ray cluster at {self.address} ({self.n_workers} CPUs)"
        return f"the Ray cluster this process is connected to ({self.n_workers} CPUs)"

    def __enter__(self) -> RayPool:
        if self._ray is not None:  # entered already: the same connection
            return self
        ray = import_ray()
        if not ray.is_initialized():
            why = None if self.address is None else _unreachable(self.address)
            if why is not None:
                raise ValueError(f"could not connect to the Ray cluster at --address {self.address!r}: {why}")
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
            if self.address is None:  # "local": a fresh instance even if RAY_ADDRESS names a cluster
                kwargs.update(address="local", num_cpus=self.n_workers, object_store_memory=LOCAL_OBJECT_STORE_BYTES)
            else:
                kwargs.update(address=self.address)
            self._plain_prefixes()
            try:
                ray.init(**kwargs)
            except (ConnectionError, RuntimeError, TimeoutError) as exc:  # AuthenticationError is a ConnectionError
                self._restore_prefixes()
                raise ValueError(connect_error(self.address, exc)) from exc
            self._connected_here, self._started_local = True, self.address is None
        else:
            self._plain_prefixes()
        self._ray = ray
        self._gcs_address = getattr(ray.get_runtime_context(), "gcs_address", "?")
        if not self._started_local:
            self.n_workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._remote = ray.remote(_call)
        self._named = {}
        return self

    def _plain_prefixes(self) -> None:
        """Ray prints its raylet's messages (a dead worker, a retry) as ``(raylet) ...`` wrapped in colour codes, even
        into a file or a pipe; ``RAY_COLOR_PREFIX=0`` there (or with ``NO_COLOR``), unless the user set it."""
        if "RAY_COLOR_PREFIX" in os.environ:
            return
        isatty = getattr(sys.stdout, "isatty", None)
        if os.environ.get("NO_COLOR") or not (callable(isatty) and isatty()):
            os.environ["RAY_COLOR_PREFIX"] = "0"
            self._set_color_prefix = True

    def _restore_prefixes(self) -> None:
        if self._set_color_prefix:
            os.environ.pop("RAY_COLOR_PREFIX", None)
            self._set_color_prefix = False

    def _task(self, name: str | None) -> Any:
        """The remote function of a task named ``name`` (one per name, so Ray's messages name the run)."""
        if name is None:
            return self._remote
        if name not in self._named:
            self._named[name] = self._ray.remote(_named_call(name))
        return self._named[name]

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close(cancel=exc_type is not None)

    def close(self, cancel: bool = False) -> None:
        """Cancel what is in flight (``cancel``); disconnect if this pool connected (a local Ray it started stops)."""
        ray, self._ray = self._ray, None
        if ray is None:
            return
        if cancel:
            for ref in self._in_flight:
                try:
                    ray.cancel(ref, force=True)
                except Exception:  # already finished, or the cluster is gone
                    pass
        self._in_flight = {}
        self._named = {}
        if self._connected_here:
            ray.shutdown()
            self._connected_here = self._started_local = False
        self._restore_prefixes()

    def imap_unordered(
        self,
        fn: Callable[..., Any],
        arglists: Sequence[tuple[Any, ...]],
        *,
        names: Sequence[str] | None = None,
        on_start: Callable[[int, str], None] | None = None,
        on_tick: Callable[[list[tuple[int, float]]], None] | None = None,
        tick: float = 60.0,
    ) -> Iterator[tuple[int, Any]]:
        """Run ``fn(*arglists[i])`` as Ray tasks; yield ``(i, result)`` as tasks end, in any order.

        ``result`` is ``fn``'s return value, or a :class:`JobFailure` if it raised or every attempt's worker died.

        :param fn: a module-level function (pickled by reference: the workers import it).
        :param arglists: one argument tuple per job.
        :param names: task names (Ray shows them, e.g. as the worker's process title ``ray::<name>``).
        :param on_start: ``(i, "Ray task <id>")`` when job ``i`` is submitted.
        :param on_tick: every ``tick`` seconds, with ``(i, seconds since submission)`` of the tasks in flight.
        """
        if self._ray is None or self._remote is None:
            raise RuntimeError("enter the pool (with RayPool(...) as pool) before submitting jobs")
        ray = self._ray
        pending = deque(range(len(arglists)))
        submitted: dict[int, float] = {}
        next_tick = time.monotonic() + tick
        while pending or self._in_flight:
            while pending and len(self._in_flight) < self.n_workers:
                i = pending.popleft()
                options: dict[str, Any] = {"num_cpus": 1, "max_retries": self.max_retries, "retry_exceptions": False}
                name = names[i] if names is not None else None
                if name is not None:
                    options["name"] = name  # the worker's process title: ray::<name>
                ref = self._task(name).options(**options).remote(self.initializer, fn, arglists[i])
                self._in_flight[ref] = i
                submitted[i] = time.monotonic()
                if on_start is not None:
                    on_start(i, f"Ray task {ref.task_id().hex()[:12]}")
            timeout = max(0.0, next_tick - time.monotonic()) if on_tick is not None else None
            ready, _ = ray.wait(list(self._in_flight), num_returns=1, timeout=timeout)
            for ref in ready:
                i = self._in_flight.pop(ref)
                yield i, self._outcome(ref, time.monotonic() - submitted.pop(i))
            if on_tick is not None and time.monotonic() >= next_tick:
                now = time.monotonic()
                on_tick([(i, now - submitted[i]) for i in self._in_flight.values()])
                next_tick = now + tick

    def _outcome(self, ref: Any, seconds: float) -> Any:
        """The task's return value, or the :class:`JobFailure` its error makes."""
        exceptions = self._ray.exceptions
        try:
            return self._ray.get(ref)
        except exceptions.RayTaskError as exc:  # the job raised: its traceback, as the process backend keeps it
            cause = exc.cause if isinstance(exc.cause, BaseException) else exc
            return JobFailure("raised", f"{type(cause).__name__}: {cause}", str(exc))
        except exceptions.RayError as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            deaths = tuple(
                getattr(exceptions, name)
                for name in ("WorkerCrashedError", "OutOfMemoryError", "NodeDiedError", "LocalRayletDiedError")
                if hasattr(exceptions, name)
            )
            if isinstance(exc, deaths):  # Ray resubmitted it max_retries times, and every worker died
                attempts = self.max_retries + 1
                message = (
                    f"its Ray worker died in each of {attempts} attempt{'s' if attempts > 1 else ''} "
                    f"(max_retries={self.max_retries}), {seconds:.1f} s after it was submitted: {type(exc).__name__}: {first}"
                )
            else:  # cancelled, a lost object, a runtime environment that did not set up, ...
                message = f"Ray did not run it to the end ({seconds:.1f} s after submission): {type(exc).__name__}: {first}"
            rest = str(exc).strip().splitlines()[1:]  # the first line is in the message already
            return JobFailure("died", message, "\n".join([message, *rest]))
