"""``cfb experiment NAME``: meta-train every method, adapt on target tasks, write CSVs and a plot.

Layout of ``results/<name>/``::

    models/<method>__seed<s>.zip        meta-initialisations (one per method and seed)
    runs/<method>__task<t>__seed<s>.csv learning curves (deterministic: same seed, same bytes)
    runs/<...>.timing.csv               wall-clock times of the same run (not deterministic)
    summary.csv                         one row per method
    learning_curves.png                 mean ± standard error over tasks and seeds
    manifest.json                       command, commit, package versions, the spec
    failures.json                       jobs that crashed, with their error (if any)

Every file is written atomically, finished runs are skipped on a rerun, and a crashed job is
recorded without stopping the others.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import subprocess
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from .io import atomic_write_csv, atomic_write_text
from .methods import METHODS
from .plotting import plot_learning_curves
from .spec import DEFAULT_SPEC_FILE, ExperimentSpec, load_spec

__all__ = ["ExperimentRunner", "add_cli_arguments", "run_cli", "run_experiment", "summarise"]

cli_help = "run an experiment (meta-train, adapt, CSV + plot), e.g. `cfb experiment pick-up-key`"

#: columns of a run CSV (wall_time goes to the .timing.csv sidecar so that runs are bit-reproducible)
CURVE_COLUMNS = ["method", "env_id", "task", "seed", "iteration", "timesteps", "ep_rew_mean", "ep_len_mean", "success_rate"]


@dataclass(frozen=True)
class Job:
    kind: str  # "meta" | "adapt"
    method: str
    seed: int
    task: int | None = None

    @property
    def key(self) -> str:
        return f"{self.method}__seed{self.seed}" if self.task is None else f"{self.method}__task{self.task}__seed{self.seed}"


def _worker_init() -> None:
    import torch as th

    th.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _run_job(spec: ExperimentSpec, job: Job, out_dir: str) -> dict[str, Any]:
    """Run one job in a worker process and write its outputs atomically."""
    start = time.time()
    method = METHODS[job.method]
    root = Path(out_dir)
    if job.kind == "meta":
        path = root / "models" / f"{job.key}.zip"
        path.parent.mkdir(parents=True, exist_ok=True)
        method.meta_train(spec, job.seed, path)
        return {"job": job.key, "seconds": time.time() - start}
    init = root / "models" / f"{job.method}__seed{job.seed}.zip" if method.needs_meta_training else None
    assert job.task is not None
    curve = method.adapt(spec, init, job.task, job.seed)
    curve = curve.assign(method=job.method, env_id=spec.env_id, task=job.task, seed=job.seed)
    timing = curve[["iteration", "wall_time"]] if "wall_time" in curve else pd.DataFrame()
    atomic_write_csv(root / "runs" / f"{job.key}.timing.csv", timing)
    atomic_write_csv(root / "runs" / f"{job.key}.csv", curve[CURVE_COLUMNS])
    return {"job": job.key, "seconds": time.time() - start}


class ExperimentRunner:
    """Runs an :class:`ExperimentSpec` into ``out_dir`` (default ``results/<name>``).

    :param spec: the experiment.
    :param out_dir: results folder.
    :param progress: print one line per finished job.
    """

    def __init__(self, spec: ExperimentSpec, out_dir: str | os.PathLike | None = None, progress: bool = True) -> None:
        self.spec = spec
        self.out_dir = Path(out_dir) if out_dir is not None else Path("results") / spec.name
        self.progress = progress
        self.failures: dict[str, str] = {}

    # ---------------------------------------------------------------- jobs
    def meta_jobs(self) -> list[Job]:
        return [
            Job("meta", m, s)
            for s in self.spec.seeds
            for m in self.spec.methods
            if METHODS[m].needs_meta_training and not (self.out_dir / "models" / f"{m}__seed{s}.zip").exists()
        ]

    def adapt_jobs(self) -> list[Job]:
        return [
            Job("adapt", m, s, t)
            for s in self.spec.seeds
            for t in self.spec.target_tasks
            for m in self.spec.methods
            if not (self.out_dir / "runs" / f"{m}__task{t}__seed{s}.csv").exists()
        ]

    def _log(self, message: str) -> None:
        if self.progress:
            print(f"[cfb experiment {self.spec.name}] {message}", flush=True)

    def _execute(self, jobs: list[Job], stage: str) -> None:
        if not jobs:
            return
        jobs = sorted(jobs, key=lambda j: -METHODS[j.method].cost)  # longest first: better packing
        self._log(f"{stage}: {len(jobs)} job(s) on {self.spec.n_workers} worker(s)")
        t0 = time.time()
        if self.spec.n_workers == 1:
            _worker_init()
            for i, job in enumerate(jobs, 1):
                self._finish(job, i, len(jobs), t0, lambda job=job: _run_job(self.spec, job, str(self.out_dir)))
            return
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(self.spec.n_workers, mp_context=ctx, initializer=_worker_init) as pool:
            futures = {pool.submit(_run_job, self.spec, job, str(self.out_dir)): job for job in jobs}
            for i, fut in enumerate(as_completed(futures), 1):
                self._finish(futures[fut], i, len(jobs), t0, fut.result)

    def _finish(self, job: Job, i: int, n: int, t0: float, result) -> None:
        try:
            info = result()
            self._log(f"  [{i}/{n}] {job.key} done in {info['seconds']:.1f}s (elapsed {time.time() - t0:.0f}s)")
        except BrokenProcessPool as exc:  # a worker died (killed, out of memory, failed import)
            self.failures[job.key] = f"worker process died: {exc}"
            self._log(f"  [{i}/{n}] {job.key} FAILED: a worker process died ({exc})")
        except Exception as exc:  # a crashed run must not take the grid down
            self.failures[job.key] = "".join(traceback.format_exception(exc, limit=-8))[-4000:]
            self._log(f"  [{i}/{n}] {job.key} FAILED: {type(exc).__name__}: {exc}")

    # ---------------------------------------------------------------- run
    def run(self) -> pd.DataFrame:
        """Meta-train, adapt, summarise and plot; returns the summary table."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._write_manifest()
        self._execute(self.meta_jobs(), "meta-training")
        adapt = [
            j
            for j in self.adapt_jobs()
            if not (METHODS[j.method].needs_meta_training and f"{j.method}__seed{j.seed}" in self.failures)
        ]
        self._execute(adapt, "adaptation")
        if self.failures:
            atomic_write_text(self.out_dir / "failures.json", json.dumps(self.failures, indent=2))
        elif (self.out_dir / "failures.json").exists():
            (self.out_dir / "failures.json").unlink()
        return self.finalise()

    def load_curves(self) -> pd.DataFrame:
        frames = []
        for m in self.spec.methods:
            for s in self.spec.seeds:
                for t in self.spec.target_tasks:
                    path = self.out_dir / "runs" / f"{m}__task{t}__seed{s}.csv"
                    if path.exists():
                        frames.append(pd.read_csv(path))
        if not frames:
            return pd.DataFrame(columns=CURVE_COLUMNS)
        return pd.concat(frames, ignore_index=True)

    def finalise(self) -> pd.DataFrame:
        curves = self.load_curves()
        summary = summarise(curves, order=list(self.spec.methods))
        atomic_write_csv(self.out_dir / "summary.csv", summary)
        if not curves.empty:
            labels = {m: METHODS[m].label for m in self.spec.methods}
            plot_learning_curves(
                curves,
                self.out_dir / "learning_curves.png",
                title=f"{self.spec.env_id} ({self.spec.confounding} confounding): adaptation on target tasks",
                labels=labels,
                order=list(self.spec.methods),
            )
        self._log(f"wrote {self.out_dir / 'summary.csv'} and {self.out_dir / 'learning_curves.png'}")
        if self.progress and not summary.empty:
            print(summary.to_string(index=False), flush=True)
        return summary

    def _write_manifest(self) -> None:
        path = self.out_dir / "manifest.json"
        if path.exists():  # resuming: the folder must hold runs of this very spec
            try:
                previous = json.loads(path.read_text()).get("spec") or {}
            except (OSError, ValueError) as exc:
                raise ValueError(f"{path} is unreadable ({exc}); move it away or choose another --out") from exc
            current = json.loads(json.dumps(self.spec.as_dict(), default=str))
            changed = sorted(k for k in set(previous) | set(current) if k != "n_workers" and previous.get(k) != current.get(k))
            if changed:
                raise ValueError(
                    f"{self.out_dir} holds results of a different spec (differs in {changed}); "
                    "its finished runs would be mixed with new ones: choose another --out or remove the folder"
                )
        atomic_write_text(path, json.dumps(provenance(self.spec), indent=2, default=str))


def provenance(spec: ExperimentSpec | None = None) -> dict[str, Any]:
    """Command line, git commit and package versions, for the results' manifest."""
    from importlib.metadata import PackageNotFoundError, version

    versions = {}
    for pkg in ("cfb-sb3", "stable-baselines3", "sb3-contrib", "gymnasium", "minigrid", "torch", "numpy", "pandas"):
        try:
            versions[pkg] = version(pkg)
        except PackageNotFoundError:
            versions[pkg] = None
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=False, cwd=Path(__file__).parent
        ).stdout.strip()
    except OSError:
        commit = ""
    return {
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "commit": commit or None,
        "python": platform.python_version(),
        "versions": versions,
        "spec": spec.as_dict() if spec else None,
    }


def summarise(curves: pd.DataFrame, order: list[str] | None = None) -> pd.DataFrame:
    """One row per method: mean return over all iterations (area under the curve), over the first and
    last 20% of iterations, final success rate, and the number of runs."""
    cols = ["method", "n_runs", "mean_return", "early_return", "final_return", "final_success_rate"]
    if curves.empty:
        return pd.DataFrame(columns=cols)
    rows = []

    def mean(values: pd.Series) -> float:
        values = values.dropna()
        return float(values.mean()) if len(values) else float("nan")

    for method in order or sorted(curves["method"].unique()):
        c = curves[curves["method"] == method]
        if c.empty:
            continue
        n_iter = int(c["iteration"].max()) + 1
        cut = max(1, n_iter // 5)
        early = c[c["iteration"] < cut]
        late = c[c["iteration"] >= n_iter - cut]
        rows.append(
            {
                "method": method,
                "n_runs": int(c.groupby(["task", "seed"]).ngroups),
                "mean_return": mean(c["ep_rew_mean"]),
                "early_return": mean(early["ep_rew_mean"]),
                "final_return": mean(late["ep_rew_mean"]),
                "final_success_rate": mean(late["success_rate"]),
            }
        )
    return pd.DataFrame(rows, columns=cols)


def run_experiment(name: str, *, conf_file: str | None = None, out_dir: str | None = None, **overrides: Any) -> pd.DataFrame:
    """Load experiment ``name``, apply ``overrides`` (spec fields) and run it."""
    spec = load_spec(name, conf_file).replace(**overrides)
    return ExperimentRunner(spec, out_dir).run()


def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", help=f"experiment name from the spec file (default file: {DEFAULT_SPEC_FILE})")
    parser.add_argument("--conf-file", default=None, help="YAML spec file (default: zoo_configs/experiments.yml)")
    parser.add_argument("--out", default=None, help="results folder (default: results/<name>)")
    parser.add_argument("--methods", nargs="+", default=None, help="subset of methods to run")
    parser.add_argument("--tasks", nargs="+", type=int, default=None, help="target task indices")
    parser.add_argument("--seeds", nargs="+", type=int, default=None)
    parser.add_argument("--meta-iterations", type=int, default=None)
    parser.add_argument("--adaptation-iterations", type=int, default=None)
    parser.add_argument("--n-demo-episodes", type=int, default=None)
    parser.add_argument("--confounding", choices=["strong", "weak"], default=None)
    parser.add_argument("--workers", type=int, default=None, help="parallel processes")


def run_cli(args: argparse.Namespace) -> int:
    try:
        summary = run_experiment(
            args.name,
            conf_file=args.conf_file,
            out_dir=args.out,
            methods=tuple(args.methods) if args.methods else None,
            target_tasks=tuple(args.tasks) if args.tasks else None,
            seeds=tuple(args.seeds) if args.seeds else None,
            meta_iterations=args.meta_iterations,
            adaptation_iterations=args.adaptation_iterations,
            n_demo_episodes=args.n_demo_episodes,
            confounding=args.confounding,
            n_workers=args.workers,
        )
    except ValueError as exc:
        print(f"cfb experiment: error: {exc}", file=sys.stderr)
        return 2
    return 0 if not summary.empty else 1
