"""A process pool in which a dead worker costs only the job it was running.

``concurrent.futures.ProcessPoolExecutor`` marks every pending future failed when one worker dies
(``BrokenProcessPool``): one run killed by the out-of-memory killer, or by ``kill -9``, fails the
whole stage.  Here each worker is a ``multiprocessing.Process`` with a pipe of its own, the parent
knows which job each worker runs, and a dead worker is reported as a :class:`JobFailure` of that job
alone; a fresh worker takes the jobs that remain.

Workers ignore SIGINT (a Ctrl-C at the terminal reaches the whole process group): the parent
decides, and leaving the pool's ``with`` block by an exception (``KeyboardInterrupt`` included)
terminates them.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from types import FrameType, TracebackType
from typing import Any

__all__ = ["JobFailure", "WorkerPool", "describe_exit"]

#: hand-outs in a row that fail (the worker's pipe already closed) before the job is given up
MAX_START_FAILURES = 3


@dataclass(frozen=True)
class JobFailure:
    """A job that did not return: it raised (``kind="raised"``) or its worker died (``kind="died"``).

    :param kind: ``"raised"`` or ``"died"``.
    :param summary: one line for the log.
    :param details: what to keep in ``failures.json`` (the traceback of a raised exception).
    """

    kind: str
    summary: str
    details: str


def describe_exit(exitcode: int | None) -> str:
    """``"killed by SIGKILL (kill -9, or the out-of-memory killer)"``, ``"exited with code 3"``, ..."""
    if exitcode is None:
        return "is still running"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        hint = " (kill -9, or the out-of-memory killer)" if -exitcode == signal.SIGKILL else ""
        return f"was killed by {name}{hint}"
    return f"exited with code {exitcode}"


def _exit_on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise SystemExit(128 + signum)  # a normal exit: finalizers release the job's semaphores and temp files


def _worker_main(conn: Connection, initializer: Callable[[], None] | None) -> None:
    """Run ``(token, fn, args)`` messages until ``None`` or a closed pipe; reply ``(token, ok, value)``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    if initializer is not None:
        initializer()
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        token, fn, args = message
        try:
            reply: tuple[int, bool, Any] = (token, True, fn(*args))
        except Exception as exc:
            reply = (token, False, (f"{type(exc).__name__}: {exc}", "".join(traceback.format_exception(exc, limit=-8))))
        try:
            conn.send(reply)
        except (BrokenPipeError, EOFError, OSError):
            return
        except Exception as exc:  # an unpicklable result
            conn.send((token, False, (f"result not transferable: {type(exc).__name__}: {exc}", traceback.format_exc())))


class _Worker:
    def __init__(self, ctx: Any, initializer: Callable[[], None] | None) -> None:
        self.conn, child = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_worker_main, args=(child, initializer), daemon=True)
        # the child inherits SIG_IGN for SIGINT from the start (a Ctrl-C during its imports prints no traceback)
        in_main = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if in_main else None
        try:
            self.process.start()
        finally:
            if in_main:
                signal.signal(signal.SIGINT, previous)
        child.close()
        self.token: int | None = None  # the job it runs
        self.started = 0.0

    @property
    def pid(self) -> int:
        return int(self.process.pid or 0)


class WorkerPool:
    """``n_workers`` processes that run jobs; use it as a context manager.

    :param n_workers: the most processes alive at once.
    :param initializer: called once in each worker before its first job.
    :param context: the ``multiprocessing`` start method.
    """

    def __init__(self, n_workers: int, initializer: Callable[[], None] | None = None, *, context: str = "spawn") -> None:
        if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
            raise ValueError(f"n_workers must be a positive integer, got {n_workers!r}")
        self.n_workers = n_workers
        self.initializer = initializer
        self._ctx = mp.get_context(context)
        self._idle: list[_Worker] = []
        self._busy: list[_Worker] = []

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close(terminate=exc_type is not None)

    def close(self, terminate: bool = False) -> None:
        """Stop every worker: ask idle ones to exit, or (``terminate``) SIGTERM all, then SIGKILL stragglers."""
        workers = self._idle + self._busy
        self._idle, self._busy = [], []
        for w in workers:
            if terminate or w.token is not None:
                w.process.terminate()
            else:
                try:
                    w.conn.send(None)
                except OSError:
                    pass
        deadline = time.monotonic() + 5.0
        for w in workers:
            w.process.join(timeout=max(0.0, deadline - time.monotonic()))
            if w.process.is_alive():
                w.process.kill()
                w.process.join()
            w.conn.close()

    def imap_unordered(
        self,
        fn: Callable[..., Any],
        arglists: Sequence[tuple[Any, ...]],
        *,
        on_start: Callable[[int, int], None] | None = None,
        on_tick: Callable[[list[tuple[int, float]]], None] | None = None,
        tick: float = 60.0,
    ) -> Iterator[tuple[int, Any]]:
        """Run ``fn(*arglists[i])`` in the workers; yield ``(i, result)`` as jobs end, in any order.

        ``result`` is ``fn``'s return value, or a :class:`JobFailure` if it raised or its worker died.

        :param fn: a module-level function (it is pickled by reference).
        :param arglists: one argument tuple per job.
        :param on_start: ``(i, worker pid)`` when job ``i`` is handed to a worker.
        :param on_tick: every ``tick`` seconds, with ``(i, seconds running)`` of the running jobs.
        """
        pending = deque(range(len(arglists)))
        next_tick = time.monotonic() + tick
        start_failures = 0
        while pending or self._busy:
            while pending and len(self._busy) < self.n_workers:
                i = pending.popleft()
                worker = self._hand_out(fn, i, arglists[i])
                if worker is None:
                    start_failures += 1
                    if start_failures >= MAX_START_FAILURES:
                        start_failures = 0
                        message = f"{MAX_START_FAILURES} new worker processes in a row died before taking the job"
                        yield i, JobFailure("died", message, message)
                    else:
                        pending.appendleft(i)
                    continue
                start_failures = 0
                if on_start is not None:
                    on_start(i, worker.pid)
            timeout = max(0.0, next_tick - time.monotonic()) if on_tick is not None else None
            ready = set(wait([w.conn for w in self._busy] + [w.process.sentinel for w in self._busy], timeout=timeout))
            for w in list(self._busy):
                if w.conn in ready or w.process.sentinel in ready:
                    outcome = self._collect(w)
                    if outcome is not None:
                        yield outcome
            if on_tick is not None and time.monotonic() >= next_tick:
                now = time.monotonic()
                on_tick([(int(w.token), now - w.started) for w in self._busy if w.token is not None])
                next_tick = now + tick

    def _hand_out(self, fn: Callable[..., Any], i: int, args: tuple[Any, ...]) -> _Worker | None:
        """Give job ``i`` to a live idle worker (or a new one); ``None`` if a new worker was dead at once."""
        for dead in [w for w in self._idle if not w.process.is_alive()]:  # died while idle: no job lost
            self._idle.remove(dead)
            dead.process.join()
            dead.conn.close()
        worker = self._idle.pop() if self._idle else _Worker(self._ctx, self.initializer)
        try:
            worker.conn.send((i, fn, args))
        except (BrokenPipeError, OSError):
            worker.process.join(timeout=1.0)
            worker.conn.close()
            return None
        worker.token, worker.started = i, time.monotonic()
        self._busy.append(worker)
        return worker

    def _collect(self, w: _Worker) -> tuple[int, Any] | None:
        """The outcome of ``w``'s job if it ended (returned, raised, or died with the worker)."""
        token = w.token
        assert token is not None
        if w.conn.poll():
            try:
                got, ok, value = w.conn.recv()
            except (EOFError, OSError):  # the pipe closed: the worker is exiting
                w.process.join(timeout=5.0)
            else:
                self._busy.remove(w)
                w.token = None
                self._idle.append(w)
                if ok:
                    return got, value
                summary, details = value
                return got, JobFailure("raised", summary, details)
        if w.process.is_alive():
            return None
        w.process.join()
        self._busy.remove(w)
        w.conn.close()
        how = describe_exit(w.process.exitcode)
        seconds = time.monotonic() - w.started
        message = f"its worker process (pid {w.pid}) {how} after {seconds:.1f} s"
        return token, JobFailure("died", message, message)
