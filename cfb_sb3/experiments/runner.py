"""``cfb experiment NAME``: meta-train every method, adapt on target tasks, write CSVs and a plot.

Layout of ``results/<name>/``::

    models/<method>__seed<s>.zip        meta-initialisations (one per method and seed)
    runs/<method>__task<t>__seed<s>.csv learning curves (deterministic: same seed, same bytes)
    runs/<...>.timing.csv               wall-clock times of the same run (not deterministic)
    summary.csv                         one row per method
    learning_curves.png                 mean ± standard error over tasks and seeds, one panel per family
    manifest.json                       the spec; per session its command, commit, dirty flag, versions
                                        and times; per file the session that wrote it and its SHA-256
    failures.json                       jobs of the latest session that failed, with their error
    damaged/<timestamp>/                files a resume found damaged, moved aside (never deleted)

Every file is written atomically.  A rerun resumes: a run counts as finished only when its CSV is
complete (:func:`~cfb_sb3.experiments.integrity.check_run_csv`: columns, one row per adaptation
iteration, its own method/task/seed, the digest the manifest recorded), a meta-initialisation only
when its zip loads; anything else is named, moved aside and rerun, and the runner says what it kept
and what it ran.  A session that runs nothing leaves ``manifest.json`` as it was.

With more than one worker, every job runs in a worker process (:class:`~cfb_sb3.experiments.workers.WorkerPool`):
a crashed job, or a worker killed by ``kill -9`` or the out-of-memory killer, costs only that job (it
is recorded in ``failures.json``); the others finish.  With ``backend="ray"`` every job is a Ray task
(:class:`~cfb_sb3.experiments.ray_pool.RayPool`, on a local Ray or an existing cluster) running the same
:func:`~cfb_sb3.experiments.execute._run_job`, which writes the same files; a task whose worker dies is resubmitted by Ray
(``max_retries``) and recorded in ``failures.json`` only if every attempt dies.  Ctrl-C stops
scheduling, terminates the workers (cancels the Ray tasks), keeps every finished run, writes the summary
and plot of what exists and raises :class:`ExperimentInterrupted` (``cfb experiment``,
:mod:`cfb_sb3.experiments.command`, exits 130 and prints how to resume).  :meth:`ExperimentRunner.plan`
says what a run would do with every job without touching anything (``cfb experiment --dry-run``).

A step to run once the meta-initialisations exist (e.g. writing diagnostics of them) is one entry of
:data:`AFTER_META_TRAINING`.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from cfb_sb3.experiments.batch_checkpoints import checkpoint_notes, checkpointed_batches
from cfb_sb3.experiments.jobs import GRID_EXTENT, Batch, Job, PlannedJob, weighted_time_left
from cfb_sb3.experiments.integrity import MISSING, check_model_zip, check_run_csv, damaged_folder, move_aside, sha256_of
from cfb_sb3.experiments.execute import CURVE_COLUMNS, _discard_served_checkpoints, _run_job, _worker_init, check_spec
from cfb_sb3.experiments.diagnostics import diagnostics_summary, write_init_diagnostics
from cfb_sb3.experiments.io import atomic_write_csv, atomic_write_text, remove_stale_temporaries
from cfb_sb3.experiments.methods import METHODS
from cfb_sb3.experiments.provenance import Manifest, code_fingerprint, session_info
from cfb_sb3.experiments.ray_pool import DEFAULT_MAX_RETRIES, RayPool, check_backend, import_ray
from cfb_sb3.experiments.spec import LEGACY_FIELDS, ExperimentSpec, load_spec
from cfb_sb3.experiments.statistics import method_statistics
from cfb_sb3.experiments.workers import JobFailure, WorkerPool

__all__ = [
    "AFTER_META_TRAINING",
    "CURVE_COLUMNS",
    "ExperimentInterrupted",
    "ExperimentRunner",
    "Job",
    "PlannedJob",
    "check_spec",
    "run_experiment",
    "summarise",
]

#: steps run in the parent after the meta-training stage (unless interrupted), each ``step(spec, out_dir)``;
#: a step that raises is recorded in ``failures.json`` and adaptation goes on
AFTER_META_TRAINING: tuple[Callable[[ExperimentSpec, Path], None], ...] = (write_init_diagnostics,)


class ExperimentInterrupted(KeyboardInterrupt):
    """Raised by :meth:`ExperimentRunner.run` after a Ctrl-C, once finished runs, summary and plot are saved."""

    def __init__(self, out_dir: Path, kept: int, ran: int) -> None:
        super().__init__(f"interrupted: {kept + ran} finished runs are kept in {out_dir}")
        self.out_dir, self.kept, self.ran = out_dir, kept, ran


def expected_costs(spec: ExperimentSpec, jobs: Sequence[Job | Batch]) -> list[float]:
    """Each job's expected seconds from the measured cost table (:func:`cfb_sb3.experiments.costs.job_seconds`),
    for the ETA only; a job the table has no row for counts as the mean of the others (all 1.0 if none has)."""
    from cfb_sb3.experiments.costs import CostTable, job_seconds

    try:
        table = CostTable.load()
        costs = [job_seconds(spec, j.kind, j.method, table) * (len(j.jobs) if isinstance(j, Batch) else 1) for j in jobs]
    except Exception:  # an unreadable table must not stop a grid: fall back to equal costs
        costs = [float("nan")] * len(jobs)
    known = [c for c in costs if c == c and c > 0]
    fill = sum(known) / len(known) if known else 1.0
    return [c if c == c and c > 0 else fill for c in costs]


def _interrupt_on_sigterm(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """Within the block, SIGTERM (``kill``, a batch scheduler's stop) stops the grid as Ctrl-C does: nothing new
    starts, the workers are stopped, finished runs are kept.  A job started in the background of a script
    ignores SIGINT (the shell's doing), so SIGTERM is how such a job is stopped cleanly.  Only the main thread
    can set handlers; elsewhere this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _interrupt_on_sigterm)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _duration(seconds: float) -> str:
    seconds = round(seconds)
    return f"{seconds // 60}m{seconds % 60:02d}s" if seconds >= 60 else f"{seconds}s"


class ExperimentRunner:
    """Runs an :class:`ExperimentSpec` into ``out_dir`` (default ``results/<name>``).

    The spec is checked (:func:`check_spec`) when the runner is made, before any file is touched.

    :param spec: the experiment.
    :param out_dir: results folder.
    :param progress: print what is kept, started, done and failed.
    :param heartbeat: seconds between "still running" lines while workers run (with more than one worker).
    :param backend: ``"process"`` (worker processes on this machine; in-process with one worker) or
        ``"ray"`` (Ray tasks; ``pip install -e ".[ray]"``).
    :param address: Ray only: ``None`` (a local Ray of ``spec.n_workers`` CPUs, started and stopped by the
        run), ``"auto"`` or ``"HOST:PORT"`` (an existing cluster, see ``ray start --head``).
    :param max_retries: Ray only: resubmissions of a task whose worker died before the job counts as failed.
    :param rerun_stale: rerun the finished outputs that other code made (their recorded code fingerprint,
        :func:`~cfb_sb3.experiments.provenance.code_fingerprint`, differs from this code's, or none is recorded);
        by default they are kept and counted.
    """

    def __init__(
        self,
        spec: ExperimentSpec,
        out_dir: str | os.PathLike | None = None,
        progress: bool = True,
        heartbeat: float = 60.0,
        *,
        backend: str = "process",
        address: str | None = None,
        max_retries: int = DEFAULT_MAX_RETRIES,
        rerun_stale: bool = False,
    ) -> None:
        check_backend(backend, address)
        if not isinstance(rerun_stale, bool):
            raise ValueError(f"rerun_stale must be True or False, got {rerun_stale!r}")
        self.rerun_stale = rerun_stale
        if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
            raise ValueError(f"max_retries must be an integer >= 0, got {max_retries!r}")
        if backend == "ray":
            import_ray()  # a missing Ray is named now, before any work
        check_spec(spec)
        self.spec = spec
        self.backend, self.address, self.max_retries = backend, address, max_retries
        self.out_dir = Path(out_dir) if out_dir is not None else Path("results") / spec.name
        self.progress = progress
        self.heartbeat = float(heartbeat)
        #: job key -> error of the jobs that failed in this session
        self.failures: dict[str, str] = {}
        #: relative path -> why, for the files this session found damaged and moved aside
        self.damaged: dict[str, str] = {}
        self.kept: list[Job] = []
        self.ran: list[Job] = []
        #: the kept outputs that other code made (see ``rerun_stale``)
        self.stale: list[Job] = []
        self._manifest: Manifest | None = None
        self._pool: WorkerPool | RayPool | None = None

    # ---------------------------------------------------------------- the grid
    def all_meta_jobs(self) -> list[Job]:
        return [Job("meta", m, s) for s in self.spec.seeds for m in self.spec.methods if METHODS[m].needs_meta_training]

    def all_adapt_jobs(self) -> list[Job]:
        return [Job("adapt", m, s, t) for s in self.spec.seeds for t in self.spec.target_tasks for m in self.spec.methods]

    @property
    def manifest(self) -> Manifest:
        if self._manifest is None:
            self._manifest = Manifest(self.out_dir / "manifest.json")
        return self._manifest

    def problem(self, job: Job) -> str | None:
        """``None`` if ``job``'s output is finished, else why not (:data:`~cfb_sb3.experiments.integrity.MISSING`, ...)."""
        path = self.out_dir / job.relpath
        sha = self.manifest.sha256(job.relpath)
        if job.kind == "meta":
            return check_model_zip(path, sha256=sha)
        identity = {"method": job.method, "env_id": self.spec.env_id, "task": job.task, "seed": job.seed}
        n_rows = self.spec.adaptation_iterations
        return check_run_csv(path, columns=CURVE_COLUMNS, n_rows=n_rows, identity=identity, sha256=sha)

    def meta_jobs(self) -> list[Job]:
        """Meta-training jobs whose zip is not finished."""
        return [j for j in self.all_meta_jobs() if self.problem(j) is not None]

    def adapt_jobs(self) -> list[Job]:
        """Adaptation jobs whose run CSV is not finished."""
        return [j for j in self.all_adapt_jobs() if self.problem(j) is not None]

    def _log(self, message: str) -> None:
        if self.progress:
            print(f"[cfb experiment {self.spec.name}] {message}", flush=True)

    # ---------------------------------------------------------------- resume
    def _check_folder(self) -> None:
        """The results folder is a folder and, if it holds a manifest, one of this very spec."""
        if self.out_dir.exists() and not self.out_dir.is_dir():
            raise ValueError(f"results folder {str(self.out_dir)!r} exists and is not a folder")
        previous = self.manifest.spec
        if not previous:
            return
        current = json.loads(json.dumps(self.spec.as_dict(), default=str))
        # strict: a field its manifest lacks (added to the spec since) may have changed what runs do,
        # unless it holds the value that reproduces the runs made before it existed
        previous = {**{k: v for k, v in LEGACY_FIELDS.items() if k not in previous}, **previous}
        # the grid's extent may change between sessions (each run depends only on its method, task and seed)
        changed = sorted(k for k in set(previous) | set(current) if k not in GRID_EXTENT and previous.get(k) != current.get(k))
        if changed == ["method_kwargs"] and not self._methods_with_outputs(
            previous.get("method_kwargs"), current["method_kwargs"]
        ):
            changed = []  # only the settings of methods that have not run yet changed
        if changed:
            absent = sorted(set(changed) - set(previous))
            why = f"; {absent} did not exist when it was made" if absent else ""
            raise ValueError(
                f"{self.out_dir} holds results of a different spec (differs in {changed}{why}); "
                "its finished runs would be mixed with new ones: choose another --out or remove the folder"
            )

    def _methods_with_outputs(self, before: Any, after: dict[str, Any]) -> list[str]:
        """The methods whose ``method_kwargs`` entries differ (``m`` or ``m_adaptation``) and that already
        have a model or run file in the folder: changing those would mix settings."""
        before = before if isinstance(before, dict) else {}
        keys = {k for k in set(before) | set(after) if before.get(k) != after.get(k)}
        methods = sorted({k.removesuffix("_adaptation") for k in keys})
        return [m for m in methods if any(next((self.out_dir / d).glob(f"{m}__*"), None) for d in ("models", "runs"))]

    def plan(self) -> list[PlannedJob]:
        """What :meth:`run` would do with every job, found without writing anything (``cfb experiment --dry-run``).

        A run to do of a batch that has a checkpoint carries, as its ``reason``, what the batch will do with it
        (:meth:`_checkpoint_notes`).

        :raises ValueError: as :meth:`run` would, if the results folder holds another spec's results.
        """
        self._manifest = None  # read afresh
        self._check_folder()
        planned = []
        code = code_fingerprint() if self.rerun_stale else None
        for job in self.all_meta_jobs() + self.all_adapt_jobs():
            reason = self.problem(job)
            if reason is None and code is not None and self.manifest.code(job.relpath) != code:
                made = self.manifest.code(job.relpath)
                planned.append(PlannedJob(job, "stale", f"made by other code ({made[:12] if made else 'not recorded'})"))
                continue
            status = "done" if reason is None else "to run" if reason == MISSING else "damaged"
            planned.append(PlannedJob(job, status, None if status != "damaged" else reason))
        notes = self._checkpoint_notes([p.job for p in planned if p.job.kind == "adapt" and p.status != "done"])
        return [PlannedJob(p.job, p.status, notes[p.job]) if p.status == "to run" and p.job in notes else p for p in planned]

    def _checkpoint_notes(self, todo: list[Job]) -> dict[Job, str]:
        """What a rerun does with the checkpoint of each batch of ``todo`` (:func:`checkpoint_notes`)."""
        return checkpoint_notes(self.spec, self.out_dir, self._units(todo))

    def _inventory(self) -> tuple[list[Job], list[Job]]:
        """Keep finished outputs, move damaged ones aside, delete the checkpoints of batches whose runs are all
        finished (:meth:`_discard_finished_checkpoints`); return the (meta, adaptation) jobs to run."""
        todo: list[Job] = []
        folder = damaged_folder(self.out_dir)
        code = code_fingerprint()
        for job in self.all_meta_jobs() + self.all_adapt_jobs():
            reason = self.problem(job)
            path = self.out_dir / job.relpath
            if reason is None and self.manifest.code(job.relpath) != code:
                self.stale.append(job)
                if self.rerun_stale:
                    made = self.manifest.code(job.relpath)
                    reason = f"made by other code ({made[:12] if made else 'not recorded'}; this is {code[:12]})"
            if reason is None:
                self.kept.append(job)
                self.manifest.adopt(job.relpath, sha256_of(path))
                continue
            if reason == MISSING:
                self.manifest.forget(job.relpath)  # a record of an earlier file of that name would not match
            else:
                moved = move_aside(path, self.out_dir, folder)
                timing = path.with_name(f"{job.key}.timing.csv")
                if job.kind == "adapt" and timing.exists():
                    move_aside(timing, self.out_dir, folder)
                self.manifest.forget(job.relpath)
                self.damaged[job.relpath] = reason
                what = "stale" if job in self.stale else "damaged"
                self._log(f"{what}: {job.relpath} ({reason}); moved to {moved}; it will be rerun")
            todo.append(job)
        meta = [j for j in todo if j.kind == "meta"]
        adapt = [j for j in todo if j.kind == "adapt"]
        self._discard_finished_checkpoints(set(adapt))
        if self.stale and not self.rerun_stale:
            self._log(
                f"{_count(len(self.stale), 'kept output')} made by other code than this (code fingerprint differs or "
                "was not recorded): kept; --rerun-stale reruns them"
            )
        runs = sum(j.kind == "adapt" for j in self.kept)
        models = len(self.kept) - runs
        self._log(
            f"{self.out_dir}: {_count(runs, 'finished run')} and {_count(models, 'meta-initialisation')} kept; "
            f"to do: {_count(len(adapt), 'run')}, {_count(len(meta), 'meta-initialisation')}"
        )
        return meta, adapt

    def _discard_finished_checkpoints(self, todo: set[Job]) -> None:
        """Delete, with a logged line, each checkpoint whose batch's runs are all finished: left by a process that
        died between writing the run CSVs and deleting it (or by a batch of another split of the runs).  A
        checkpoint holding a run to do (``todo``) or not finished, or whose header cannot be read, is kept."""

        def finished(key: str) -> bool:
            job = _adapt_job_of(key)
            return job is not None and job not in todo and self.problem(job) is None

        _discard_served_checkpoints(self.out_dir, finished, self._log)

    # ---------------------------------------------------------------- execution
    def _units(self, jobs: list[Job]) -> list[Job | Batch]:
        """The jobs as the workers take them: with ``engine: batched`` a method's adaptation runs go in batches
        (one per method, split so that every worker has one when there are fewer methods than workers; a batch
        that a checkpoint holds is formed again as it was, :func:`checkpointed_batches`)."""
        units: list[Job | Batch] = []
        batched: dict[str, list[Job]] = {}
        for job in jobs:
            if job.kind == "adapt" and METHODS[job.method].batches_on(self.spec):
                batched.setdefault(job.method, []).append(job)
            else:
                units.append(job)
        for method, method_jobs in batched.items():
            # a batch a checkpoint holds keeps its runs (so its checkpoint is found); the rest are split afresh
            kept, method_jobs = checkpointed_batches(self.spec, self.out_dir, method, method_jobs)
            units.extend(kept)
            if not method_jobs:
                continue
            n_chunks = min(len(method_jobs), max(1, -(-self.spec.n_workers // len(batched))))
            units.extend(Batch(tuple(method_jobs[k::n_chunks])) for k in range(n_chunks))
        return units

    def _execute(self, jobs: list[Job], stage: str, stack: contextlib.ExitStack) -> None:
        if not jobs:
            return
        units = sorted(self._units(jobs), key=lambda j: -METHODS[j.method].cost)  # longest first: better packing
        self._execute_units(units, stage, stack)

    def _execute_units(self, jobs: list[Job | Batch], stage: str, stack: contextlib.ExitStack) -> None:
        n, t0 = len(jobs), time.time()
        if self.backend == "process" and self.spec.n_workers == 1:
            self._log(f"{stage}: {n} job(s) on 1 worker (in this process)")
            _worker_init()
            for i, job in enumerate(jobs, 1):
                try:
                    info = _run_job(self.spec, job, str(self.out_dir))
                except Exception as exc:  # a crashed run must not take the grid down
                    failure = JobFailure("raised", f"{type(exc).__name__}: {exc}", _traceback(exc))
                    self._failed(job, failure, f"[{i}/{n}]")
                else:
                    self._done(job, info, f"[{i}/{n}]", t0)
            return
        if self._pool is None:
            self._pool = self._new_pool()
            stack.enter_context(self._pool)  # both pools' __enter__ return the pool itself
        pool = self._pool
        if isinstance(pool, RayPool):
            self._log(f"{stage}: {n} job(s) as Ray tasks on {pool.where}, at most {min(n, pool.n_workers)} at once")
        else:
            self._log(f"{stage}: {n} job(s) on {min(n, pool.n_workers)} worker(s)")
        seconds: list[float] = []
        finished: list[int] = []
        costs = expected_costs(self.spec, jobs)  # the ETA weighs jobs by cost: a stage may mix 5- and 30-min jobs

        def started(i: int, where: int | str) -> None:
            self._log(f"  {jobs[i].key} started ({where if isinstance(where, str) else f'worker pid {where}'})")

        def still_running(running: list[tuple[int, float]]) -> None:
            busy = {i for i, _ in running} | set(finished)
            left = weighted_time_left(
                [(s, costs[i]) for i, s in zip(finished, seconds, strict=True)],
                [costs[i] for i in range(n) if i not in busy],
                [(s, costs[i]) for i, s in running],
                pool.n_workers,
            )
            eta = f"; about {_duration(left)} left" if left is not None else ""
            names = ", ".join(f"{jobs[i].key} ({_duration(s)})" for i, s in running)
            self._log(f"  {stage}: {len(seconds)}/{n} done, running {names}{eta}")

        # the results folder as an absolute path: a Ray worker's working directory is not this one
        arglists = [(self.spec, job, str(self.out_dir.resolve())) for job in jobs]
        if isinstance(pool, RayPool):
            outcomes = pool.imap_unordered(
                _run_job,
                arglists,
                names=[job.key for job in jobs],
                on_start=started,
                on_tick=still_running,
                tick=self.heartbeat,
            )
        else:
            outcomes = pool.imap_unordered(_run_job, arglists, on_start=started, on_tick=still_running, tick=self.heartbeat)
        for count, (i, result) in enumerate(outcomes, 1):
            seconds.append(time.time() - t0 if isinstance(result, JobFailure) else float(result["seconds"]))
            finished.append(i)
            if isinstance(result, JobFailure):
                self._failed(jobs[i], result, f"[{count}/{n}]")
            else:
                self._done(jobs[i], result, f"[{count}/{n}]", t0)

    def _new_pool(self) -> WorkerPool | RayPool:
        if self.backend == "ray":
            return RayPool(self.spec.n_workers, _worker_init, address=self.address, max_retries=self.max_retries)
        return WorkerPool(self.spec.n_workers, _worker_init)

    def _after_meta_training(self) -> None:
        for step in AFTER_META_TRAINING:
            name = getattr(step, "__name__", repr(step))
            try:
                step(self.spec, self.out_dir)
            except Exception as exc:
                self.failures[f"after meta-training: {name}"] = _traceback(exc)[-4000:]
                self._log(f"  after meta-training: {name} FAILED: {type(exc).__name__}: {exc}")

    def _done(self, job: Job | Batch, info: dict[str, Any], tag: str, t0: float) -> None:
        if isinstance(job, Batch):  # each run of the batch is checked and recorded on its own
            share = {**info, "seconds": float(info["seconds"]) / len(job.jobs)}
            for j in job.jobs:
                self._done(j, share, tag, t0)
            return
        reason = self.problem(job)
        if reason is not None:  # a method that writes an incomplete curve must not pass for finished
            self._failed(job, JobFailure("raised", f"its output {job.relpath} is not finished: {reason}", reason), tag)
            return
        self.ran.append(job)
        self.manifest.record(job.relpath, sha256_of(self.out_dir / job.relpath), info["seconds"])
        self.manifest.save()
        self._log(f"  {tag} {job.key} done in {info['seconds']:.1f}s (elapsed {time.time() - t0:.0f}s)")

    def _failed(self, job: Job | Batch, failure: JobFailure, tag: str) -> None:
        if isinstance(job, Batch):
            for j in job.jobs:
                self._failed(j, failure, tag)
            return
        self.failures[job.key] = failure.details[-4000:]
        self.manifest.failed(job.key)
        self.manifest.save()
        self._log(f"  {tag} {job.key} FAILED: {failure.summary}")

    # ---------------------------------------------------------------- run
    def run(self) -> pd.DataFrame:
        """Meta-train, adapt, summarise and plot; returns the summary table.

        :raises ExperimentInterrupted: after a Ctrl-C (a ``KeyboardInterrupt``) or a SIGTERM, once what finished
            is saved.
        """
        with _sigterm_as_interrupt():
            return self._run()

    def _run(self) -> pd.DataFrame:
        self.failures, self.damaged, self.kept, self.ran = {}, {}, [], []
        self._manifest = None  # read afresh: another session may have written it
        self._check_folder()
        if self.backend == "ray" and any(p.status != "done" for p in self.plan()):
            # connect before anything is written: a cluster that cannot be reached fails here, the folder untouched
            pool = self._new_pool()
            self._pool = pool.__enter__()
        interrupted = False
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            stale = remove_stale_temporaries(self.out_dir)
            if stale:
                self._log(f"removed {_count(len(stale), 'temporary file')} a killed writer left: {[str(p) for p in stale]}")
            spec = json.loads(json.dumps(self.spec.as_dict(), default=str))
            backend: dict[str, Any] = {"backend": self.backend}
            if self.backend == "ray":
                ray_version = getattr(import_ray(), "__version__", None)
                backend.update(ray_address=self.address or "local", ray_max_retries=self.max_retries, ray_version=ray_version)
            self.manifest.open_session({**session_info(exclude=self.out_dir), **backend}, spec)
            meta, adapt = self._inventory()
            with contextlib.ExitStack() as stack:
                if self._pool is not None:  # the connection made above: leaving the stack by Ctrl-C cancels its tasks
                    stack.enter_context(self._pool)
                self._execute(meta, "meta-training", stack)
                self._after_meta_training()
                no_init = set(self.failures)  # meta-training failed: their adaptation runs cannot start
                adapt = [
                    j
                    for j in adapt
                    if not (METHODS[j.method].needs_meta_training and Job("meta", j.method, j.seed).key in no_init)
                ]
                self._execute(adapt, "adaptation", stack)
        except KeyboardInterrupt:
            interrupted = True
            self._log("interrupted: nothing new starts, the workers are stopped; finished runs are kept")
        finally:
            if self._pool is not None:  # an error before the stages began: close the early connection
                self._pool.__exit__(None, None, None)
            self._pool = None
        if self.failures:
            atomic_write_text(self.out_dir / "failures.json", json.dumps(self.failures, indent=2) + "\n")
        elif (self.out_dir / "failures.json").exists():
            (self.out_dir / "failures.json").unlink()
        self.manifest.save(interrupted=interrupted, final=True)
        summary = self.finalise()
        self._log(self.tally())
        if interrupted:
            kept = sum(j.kind == "adapt" for j in self.kept)
            raise ExperimentInterrupted(self.out_dir, kept, sum(j.kind == "adapt" for j in self.ran))
        return summary

    def tally(self) -> str:
        """``"27 finished runs kept, 3 run; 6 meta-initialisations kept, 0 trained"`` (and the failures)."""
        runs_kept = sum(j.kind == "adapt" for j in self.kept)
        runs_ran = sum(j.kind == "adapt" for j in self.ran)
        text = f"{_count(runs_kept, 'finished run')} kept, {runs_ran} run"
        if self.all_meta_jobs():
            text += f"; {_count(len(self.kept) - runs_kept, 'meta-initialisation')} kept, {len(self.ran) - runs_ran} trained"
        if self.failures:
            text += f"; {len(self.failures)} failed (see {self.out_dir / 'failures.json'}; a rerun retries them)"
        return text

    def folder_adapt_jobs(self) -> list[Job]:
        """Every adaptation job of the results folder: this invocation's grid, then the runs an invocation
        with other ``--methods``/``--tasks``/``--seeds`` left in ``runs/`` (named ``METHOD__taskT__seedS.csv``
        for a known method). A resumed folder has one spec up to :data:`GRID_EXTENT`, so they all compare."""
        jobs = self.all_adapt_jobs()
        known = set(jobs)
        return jobs + [job for job, _ in run_files(self.out_dir) if job not in known]

    def summary_order(self, methods: Sequence[str]) -> list[str]:
        """``methods`` in the spec's order, then the others in :data:`METHODS`' order."""
        present = set(methods)
        first = [m for m in self.spec.methods if m in present]
        return first + [m for m in METHODS if m in present and m not in first]

    def load_curves(self) -> pd.DataFrame:
        """The finished runs' curves of the whole folder (:meth:`folder_adapt_jobs`), concatenated; unfinished
        or damaged run CSVs are left out."""
        frames = [pd.read_csv(self.out_dir / j.relpath) for j in self.folder_adapt_jobs() if self.problem(j) is None]
        if not frames:
            return pd.DataFrame(columns=CURVE_COLUMNS)
        return pd.concat(frames, ignore_index=True)

    def undiscounted_optima(self, tasks: Sequence[int]) -> dict[int, float]:
        """Each target task's wind-blind optimum as the curves measure returns: the optimal policy (planned with
        the task's γ, as the agents discount) evaluated exactly with γ = 1, the undiscounted episode return of
        the ``ep_rew_mean`` column.  (``init_diagnostics.csv``'s ``optimum`` is the discounted value.)"""
        from cfb_sb3.windy.tasks import compile_task

        optima = {}
        for task in tasks:
            cmdp = compile_task(self.spec.env_id, int(task), domain="target", **self.spec.env_kwargs())
            optima[int(task)] = float(cmdp.evaluate(cmdp.optimal_policy(), gamma=1.0))
        return optima

    def finalise(self) -> pd.DataFrame:
        """Write ``summary.csv`` and (if any run finished) ``learning_curves.png`` over every finished run in the
        folder, not only this invocation's ``--methods``; return the summary."""
        curves = self.load_curves()
        order = self.summary_order(curves["method"].unique().tolist())
        summary = summarise(curves, order=order)
        diagnostics = diagnostics_summary(self.out_dir)
        if not summary.empty and not diagnostics.empty:  # the exact starting points beside the curves
            summary = summary.merge(diagnostics, on="method", how="left")
        atomic_write_csv(self.out_dir / "summary.csv", summary)
        plot = self.out_dir / "learning_curves.png"
        if not curves.empty:
            from cfb_sb3.experiments.plotting import (
                plot_learning_curves,
            )  # matplotlib: only where a plot is drawn, not in workers

            plot_learning_curves(
                curves,
                plot,
                title=f"{self.spec.env_id} ({self.spec.confounding} confounding): adaptation on target tasks",
                labels={m: METHODS[m].label for m in order},
                order=order,
                x_label=f"adaptation iteration ({self.spec.n_steps} frames)",
                optimum=self.undiscounted_optima(sorted(int(t) for t in curves["task"].unique())),
            )
            self._log(f"wrote {self.out_dir / 'summary.csv'} and {plot}")
        else:
            if plot.exists():  # it showed runs that are no longer there
                plot.unlink()
            self._log(f"wrote {self.out_dir / 'summary.csv'} (no finished runs, so no plot)")
        if self.progress and not summary.empty:
            print(summary.to_string(index=False), flush=True)
        return summary


def _adapt_job_of(stem: str) -> Job | None:
    """The adaptation job a run CSV's name ``METHOD__taskT__seedS`` stands for, or ``None``."""
    parts = stem.split("__")
    if len(parts) != 3 or parts[0] not in METHODS or not parts[1].startswith("task") or not parts[2].startswith("seed"):
        return None
    try:
        return Job("adapt", parts[0], int(parts[2][4:]), int(parts[1][4:]))
    except ValueError:
        return None


def run_files(out_dir: str | os.PathLike) -> list[tuple[Job, Path]]:
    """The run CSVs in ``out_dir/runs`` named ``METHOD__taskT__seedS.csv`` for a known method, with their jobs
    (sorted by name; timing sidecars and other files left out; not checked for being finished)."""
    runs = Path(out_dir) / "runs"
    found = [(_adapt_job_of(path.stem), path) for path in sorted(runs.glob("*.csv"))] if runs.is_dir() else []
    return [(job, path) for job, path in found if job is not None]


def _traceback(exc: BaseException) -> str:
    import traceback

    return "".join(traceback.format_exception(exc, limit=-8))


def summarise(curves: pd.DataFrame, order: list[str] | None = None) -> pd.DataFrame:
    """One row per method (mean return over all iterations, i.e. the area under the curve, over the first
    and last 20% of iterations, each with a 95% bootstrap interval over runs; final success rate; the
    number of runs), then one row per causal − naive (and oracle − causal, causal − PPO) pair: the paired
    difference with its interval (:func:`cfb_sb3.experiments.statistics.method_statistics`)."""
    return method_statistics(curves, order=order)


def run_experiment(name: str, *, conf_file: str | None = None, out_dir: str | None = None, **overrides: Any) -> pd.DataFrame:
    """Load experiment ``name``, apply ``overrides`` (spec fields) and run it."""
    spec = load_spec(name, conf_file).replace(**overrides)
    return ExperimentRunner(spec, out_dir).run()
