"""What an experiment will cost: core-hours from measured per-iteration costs (``cfb experiment NAME --dry-run``).

The table ``costs.yml`` (installed with the package, written by ``bench/measure_costs.py``) holds, per
method and per setting of it (``method_kwargs[<method>]`` without ``n_iterations``, and
``method_kwargs[<method>_adaptation]``), the CPU seconds a job spends on its setup and on each
iteration (one torch thread, as in the runner's workers), with the conditions of the measurement.  A job
is estimated as the runner runs it::

    meta-initialisation (one per method and seed, shared by its runs) = meta setup + meta-iterations x meta iteration
    run (one per method, task and seed)                               = adaptation setup
                                                                        + adaptation iterations x adaptation iteration
                                                                          x n_steps / the table's n_steps

where a method's meta-iterations are ``method_kwargs[<method>]["n_iterations"]`` if the spec sets it, else
``meta_iterations``.  A method whose setting the table lacks takes the row of another setting of the
same method, and the estimate says so.  Core-hours are the sum over jobs (one job keeps one core busy);
with ``n`` workers the wall-clock time is at least the total divided by ``n``, and longer on cores shared
with other work (the table records how much longer under the load it was measured at).

Machines differ (by up to a factor 4: docs/costs.md): where the table records the seconds of
the speed probe (:mod:`cfb_sb3.experiments.speed`, ``conditions.speed_probe``) and the probe has been run
here, every figure is multiplied by the speed factor = the probe's seconds here / the table's
(:meth:`CostTable.scaled`).
"""

from __future__ import annotations

import dataclasses
import io
import itertools
import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from cfb_sb3.experiments.jobs import PlannedJob
from cfb_sb3.experiments.methods import METHODS
from cfb_sb3.experiments.spec import ExperimentSpec

__all__ = ["CostTable", "MethodCost", "batch_size", "estimate", "format_dry_run", "job_seconds", "meta_iterations"]

#: the table shipped with the package
COSTS_FILE = "costs.yml"
#: the fields of a row that hold seconds (scaled together to another machine)
SECONDS_FIELDS = (
    "meta_setup_s",
    "meta_iteration_s",
    "meta_wall_iteration_s",
    "adapt_setup_s",
    "adapt_iteration_s",
    "adapt_wall_iteration_s",
)


@dataclass(frozen=True)
class MethodCost:
    """One row of the cost table: CPU seconds of one job (one torch thread).

    :param method: a method of :data:`~cfb_sb3.experiments.methods.METHODS`.
    :param meta_kwargs: the setting of its meta-training (``method_kwargs[<method>]`` without ``n_iterations``).
    :param adapt_kwargs: the setting of its adaptation (``method_kwargs[<method>_adaptation]``).
    :param meta_setup_s: per meta-training job, before its first iteration (``None``: no meta-training).
    :param meta_iteration_s: per meta-training iteration.
    :param adapt_setup_s: per adaptation run, before its first iteration.
    :param adapt_iteration_s: per adaptation iteration of the table's ``n_steps`` frames.
    :param meta_wall_iteration_s: wall-clock seconds of a meta-training iteration under the measurement's load.
    :param adapt_wall_iteration_s: wall-clock seconds of an adaptation iteration under the measurement's load.
    :param measured_in: index into ``conditions["updates"]`` of the later measurement that wrote this row
        (``bench/measure_costs.py --update``); ``None``: the table's own ``conditions``.
    """

    method: str
    meta_kwargs: dict[str, Any] = field(default_factory=dict)
    adapt_kwargs: dict[str, Any] = field(default_factory=dict)
    meta_setup_s: float | None = None
    meta_iteration_s: float | None = None
    adapt_setup_s: float = 0.0
    adapt_iteration_s: float = 0.0
    meta_wall_iteration_s: float | None = None
    adapt_wall_iteration_s: float | None = None
    measured_in: int | None = None


def _settings(spec: ExperimentSpec, method: str) -> tuple[dict[str, Any], dict[str, Any]]:
    meta = {k: v for k, v in spec.method_kwargs.get(method, {}).items() if k != "n_iterations"}
    return (meta if METHODS[method].needs_meta_training else {}), dict(spec.method_kwargs.get(f"{method}_adaptation", {}))


def meta_iterations(spec: ExperimentSpec, method: str) -> int:
    """The meta-iterations ``method`` trains for under ``spec`` (its ``n_iterations`` override, else the spec's)."""
    return int(spec.method_kwargs.get(method, {}).get("n_iterations", spec.meta_iterations))


@dataclass(frozen=True)
class CostTable:
    """The measured costs and the conditions of their measurement.

    :param rows: one per method and setting.
    :param conditions: when, where and under what load it was measured (``n_steps``: frames per adaptation iteration).
    :param source: where the table was read from.
    """

    rows: tuple[MethodCost, ...]
    conditions: dict[str, Any]
    source: str = "built in"

    @classmethod
    def load(cls, path: str | Path | None = None) -> CostTable:
        """Read ``path``, or the table installed with the package (``cfb_sb3/experiments/costs.yml``)."""
        if path is None:
            ref = resources.files(__package__ or "cfb_sb3.experiments").joinpath(COSTS_FILE)
            text, source = ref.read_text(), f"{(__package__ or 'cfb_sb3.experiments').replace('.', '/')}/{COSTS_FILE}"
        else:
            text, source = Path(path).read_text(), str(path)
        table = yaml.safe_load(io.StringIO(text)) or {}
        conditions = dict(table.get("conditions") or {})
        if table.get("batched"):
            conditions["batched"] = dict(table["batched"])
        fields = set(MethodCost.__dataclass_fields__)
        rows = []
        for entry in table.get("costs") or []:
            row = {k: v for k, v in entry.items() if k in fields}
            row["meta_kwargs"], row["adapt_kwargs"] = row.get("meta_kwargs") or {}, row.get("adapt_kwargs") or {}
            rows.append(MethodCost(**row))
        return cls(tuple(rows), conditions, source)

    @property
    def speed_probe_s(self) -> float | None:
        """CPU seconds of the speed probe where the table was measured (``None``: not recorded)."""
        value = (self.conditions.get("speed_probe") or {}).get("cpu_s")
        return float(value) if value else None

    def scaled(self, factor: float) -> CostTable:
        """The table with every seconds figure multiplied by ``factor`` (a machine ``factor`` times slower).

        :raises ValueError: if ``factor`` is not a positive finite number.
        """
        if not (math.isfinite(factor) and factor > 0):
            raise ValueError(f"a speed factor must be a positive number, got {factor!r}")

        def times(row: MethodCost) -> MethodCost:
            changes: dict[str, Any] = {}
            for name in SECONDS_FIELDS:
                value = getattr(row, name)
                changes[name] = None if value is None else value * factor
            return dataclasses.replace(row, **changes)

        rows = tuple(times(row) for row in self.rows)
        return CostTable(rows, self.conditions, self.source)  # the batched speedups are ratios: unscaled

    def batched_speedup(self, batch_size: int, recurrent: bool = False, dpt: bool = False) -> float | None:
        """Per-learner speedup of the batched engine over SB3 at ``batch_size`` learners (``None``: not measured).

        Interpolated linearly in ``log K`` between the measured sizes, held flat beyond them.

        :param recurrent: RL²'s RecurrentPPO (Table 3) instead of PPO.
        :param dpt: DPT's in-context deployment (:func:`~cfb_sb3.dpt.batched_deployment.dpt_adapt_batch`) instead.
        """
        key = (
            "dpt_speedup_by_batch_size" if dpt else "recurrent_speedup_by_batch_size" if recurrent else "speedup_by_batch_size"
        )
        table = (self.conditions.get("batched") or {}).get(key) or {}
        points = sorted((int(k), float(v)) for k, v in table.items())
        if not points:
            return None
        k = max(1, int(batch_size))
        if k <= points[0][0]:
            return points[0][1]
        for (k0, v0), (k1, v1) in itertools.pairwise(points):
            if k <= k1:
                w = (math.log(k) - math.log(k0)) / (math.log(k1) - math.log(k0))
                return v0 + w * (v1 - v0)
        return points[-1][1]

    @property
    def n_steps(self) -> int:
        return int(self.conditions.get("n_steps", 512))

    @property
    def wall_ratio(self) -> float | None:
        """Median over rows of wall-clock / CPU time per iteration during the measurement (``None``: not recorded)."""
        ratios = [
            wall / cpu
            for row in self.rows
            for cpu, wall in (
                (row.meta_iteration_s, row.meta_wall_iteration_s),
                (row.adapt_iteration_s, row.adapt_wall_iteration_s),
            )
            if cpu and wall
        ]
        return statistics.median(ratios) if ratios else None

    def lookup(self, spec: ExperimentSpec, method: str) -> tuple[MethodCost | None, bool]:
        """``(row, exact)``: the row of ``method`` at ``spec``'s setting (``exact``), else another of its rows."""
        meta, adapt = _settings(spec, method)
        candidates = [row for row in self.rows if row.method == method]
        if not candidates and method in COST_PROXIES:  # not measured: a method that does the same work
            row, _ = self.lookup(spec, COST_PROXIES[method])
            return row, False
        for row in candidates:
            if row.meta_kwargs == meta and row.adapt_kwargs == adapt:
                return row, True
        # the closest other setting: the same meta-training setting, else the same adaptation setting, else any
        for same in (lambda r: r.meta_kwargs == meta, lambda r: r.adapt_kwargs == adapt, lambda r: True):
            near = [row for row in candidates if same(row)]
            if near:
                return near[0], False
        return None, False


#: methods without a measured row, and the measured method whose per-iteration work they repeat
COST_PROXIES = {"causal_mean_pretrained_ppo": "causal_pretrained_ppo"}


def batch_size(spec: ExperimentSpec, method: str) -> int:
    """How many runs of ``method`` the runner's ``engine: batched`` trains together (the grid's runs over the
    batches that keep every worker busy; see :meth:`~cfb_sb3.experiments.runner.ExperimentRunner._units`)."""
    runs = len(spec.target_tasks) * len(spec.seeds)
    batched = [m for m in spec.methods if METHODS[m].batches_on(spec)]
    chunks = min(runs, max(1, -(-spec.n_workers // max(1, len(batched)))))
    return max(1, -(-runs // chunks))


def job_seconds(spec: ExperimentSpec, kind: str, method: str, table: CostTable) -> float:
    """Estimated seconds on one core of one ``kind`` (``"meta"`` | ``"adapt"``) job of ``method`` (NaN: not measured).

    With ``engine: batched`` a run of a method that batches costs its SB3 row over the engine's measured
    per-learner speedup at the grid's batch size (:meth:`CostTable.batched_speedup`; NaN if not measured).
    """
    row, _ = table.lookup(spec, method)
    if row is None:
        return math.nan
    if kind == "meta":
        if row.meta_iteration_s is None:
            return math.nan
        return float(row.meta_setup_s or 0.0) + meta_iterations(spec, method) * float(row.meta_iteration_s)
    per_iteration = float(row.adapt_iteration_s) * spec.n_steps / table.n_steps
    seconds = float(row.adapt_setup_s) + spec.adaptation_iterations * per_iteration
    if METHODS[method].batches_on(spec):
        speedup = table.batched_speedup(batch_size(spec, method), recurrent=method.endswith("rl2"), dpt=method.endswith("dpt"))
        return math.nan if speedup is None else seconds / speedup
    return seconds


def estimate(spec: ExperimentSpec, planned: Sequence[PlannedJob], table: CostTable) -> pd.DataFrame:
    """One row per method (then ``total``): its jobs done and to do, and the core-hours of those to do."""
    rows = []
    for method in spec.methods:
        jobs = [p for p in planned if p.job.method == method]
        meta = [p for p in jobs if p.job.kind == "meta"]
        runs = [p for p in jobs if p.job.kind == "adapt"]
        meta_todo = sum(p.status != "done" for p in meta)
        runs_todo = sum(p.status != "done" for p in runs)
        meta_h = meta_todo * job_seconds(spec, "meta", method, table) / 3600 if meta_todo else 0.0
        runs_h = runs_todo * job_seconds(spec, "adapt", method, table) / 3600 if runs_todo else 0.0
        row, exact = table.lookup(spec, method)
        rows.append(
            {
                "method": method,
                "meta_iterations": meta_iterations(spec, method) if METHODS[method].needs_meta_training else "-",
                "meta_inits_to_train": f"{meta_todo}/{len(meta)}" if meta else "-",
                "runs_to_run": f"{runs_todo}/{len(runs)}",
                "meta_core_h": meta_h,
                "adaptation_core_h": runs_h,
                "core_h": meta_h + runs_h,
                "costs": "measured" if exact else "other setting" if row is not None else "not measured",
            }
        )
    frame = pd.DataFrame(rows)
    total = {
        "method": "total",
        "meta_iterations": "-",
        "meta_inits_to_train": f"{sum(p.status != 'done' for p in planned if p.job.kind == 'meta')}/"
        f"{sum(p.job.kind == 'meta' for p in planned)}",
        "runs_to_run": f"{sum(p.status != 'done' for p in planned if p.job.kind == 'adapt')}/"
        f"{sum(p.job.kind == 'adapt' for p in planned)}",
        "meta_core_h": frame["meta_core_h"].sum(min_count=1) if len(frame) else 0.0,
        "adaptation_core_h": frame["adaptation_core_h"].sum(min_count=1) if len(frame) else 0.0,
        "core_h": frame["core_h"].sum(min_count=1) if len(frame) else 0.0,
        "costs": "-",
    }
    if frame["core_h"].isna().any():
        total.update(meta_core_h=math.nan, adaptation_core_h=math.nan, core_h=math.nan)
    return pd.concat([frame, pd.DataFrame([total])], ignore_index=True)


def _longest_chain(spec: ExperimentSpec, planned: Sequence[PlannedJob], table: CostTable) -> float:
    """Seconds of the longest job to do, a run counted with the meta-training it waits for."""
    todo = {p.job.key for p in planned if p.status != "done"}
    longest = 0.0
    for p in planned:
        if p.job.key not in todo:
            continue
        seconds = job_seconds(spec, p.job.kind, p.job.method, table)
        meta_key = f"{p.job.method}__seed{p.job.seed}"
        if p.job.kind == "adapt" and meta_key in todo:
            seconds += job_seconds(spec, "meta", p.job.method, table)
        longest = max(longest, seconds)
    return longest


def _hours(value: float) -> str:
    if math.isnan(value):
        return "n/a"
    if value == 0:
        return "0"
    return "<0.01" if value < 0.01 else f"{value:.2f}" if value < 100 else f"{value:,.0f}"


def _core_time(seconds: float) -> str:
    """``"40 core-s"``, ``"12.5 core-min"``, ``"3.1 core-h"``."""
    return "n/a" if math.isnan(seconds) else _duration(seconds).replace(" ", " core-")


def _duration(seconds: float) -> str:
    """``"40 s"``, ``"12.5 min"``, ``"3.1 h"``."""
    if seconds < 60:
        return f"{seconds:.2g} s" if seconds < 10 else f"{seconds:.0f} s"
    return f"{seconds / 60:.1f} min" if seconds < 3600 else f"{seconds / 3600:,.1f} h"


def format_dry_run(
    spec: ExperimentSpec,
    out_dir: Path,
    planned: Sequence[PlannedJob],
    table: CostTable,
    n_workers: int | None = None,
    where: Mapping[str, str] | None = None,
    probe_here_s: float | None = None,
) -> str:
    """The text of ``cfb experiment NAME --dry-run``: every job with its status and estimate, then the per-method table.

    A run to do whose batch has a checkpoint shows what the batch does with it (the ``reason`` of
    :meth:`~cfb_sb3.experiments.runner.ExperimentRunner.plan`: ``"resumes from iteration N of M"``, or why it
    starts afresh); its estimate is that of the whole run.

    :param n_workers: parallel workers (for the wall-clock bound; default ``spec.n_workers``).
    :param where: extra lines to print first (e.g. the backend).
    :param probe_here_s: the speed probe's seconds on this machine: the estimates are scaled by it over the
        table's (if the table records its own); ``None``: the table's figures as they are.
    """
    n_workers = n_workers or spec.n_workers
    speed_note = "(no speed probe run here: the table's figures as measured)"
    if probe_here_s is not None:
        if table.speed_probe_s is None:
            speed_note = "(the table records no speed probe: its figures as measured)"
        else:
            factor = probe_here_s / table.speed_probe_s
            table = table.scaled(factor)
            speed_note = (
                f"scaled by {factor:.2f}: the speed probe took {probe_here_s:.3f} CPU s here, "
                f"{table.speed_probe_s:.3f} where the table was measured"
            )
    lines = [f"cfb experiment {spec.name} --dry-run: nothing is trained and nothing is written"]
    lines.append(f"results folder: {out_dir}{'' if out_dir.exists() else ' (does not exist yet)'}")
    for key, value in (where or {}).items():
        lines.append(f"{key}: {value}")
    for kind, title in (("meta", "meta-initialisations"), ("adapt", "runs")):
        jobs = [p for p in planned if p.job.kind == kind]
        if not jobs:
            continue
        done = sum(p.status == "done" for p in jobs)
        lines.append(f"{title} ({len(jobs)}: {done} done, {len(jobs) - done} to {'train' if kind == 'meta' else 'run'}):")
        width = max(len(p.job.relpath) for p in jobs)
        for p in jobs:
            if kind == "meta":
                iterations = meta_iterations(spec, p.job.method)
            else:
                iterations = spec.adaptation_iterations
            cost = "" if p.status == "done" else f"  {_core_time(job_seconds(spec, kind, p.job.method, table))}"
            if p.status in ("damaged", "stale"):
                why = f"  ({p.reason}: moved aside and rerun)"
            else:  # a run of a batch with a checkpoint: "resumes from iteration N of M", or why it starts afresh
                why = f"  (batch checkpoint: {p.reason})" if p.reason else ""
            count = f"{iterations:>5} iteration{'' if iterations == 1 else 's'}"
            lines.append(f"  {p.status:<8} {p.job.relpath:<{width}}  {count:<16}{cost}{why}".rstrip())
    frame = estimate(spec, planned, table)
    shown = frame.assign(**{c: frame[c].map(_hours) for c in ("meta_core_h", "adaptation_core_h", "core_h")})
    lines.append("")
    c = table.conditions
    ratio = table.wall_ratio
    shared = f", where a job's wall-clock time was {ratio:.1f}x its CPU time" if ratio else ""
    lines.append(
        f"estimated cost of what is to do, in core-hours of CPU time (one job keeps one core busy); costs from\n"
        f"{table.source}, measured {c.get('measured', '?')} on {c.get('env_id', '?')} with load average "
        f"{(c.get('load_average_before') or ['?'])[0]} on {c.get('cpus', '?')} CPUs{shared}:"
    )
    lines.append(f"  {speed_note}")
    for i, update in enumerate(c.get("updates") or []):
        redone = [m for m in spec.methods if (row := table.lookup(spec, m)[0]) is not None and row.measured_in == i]
        if redone:
            lines.append(
                f"  (the rows of {', '.join(redone)}: measured {update.get('measured', '?')} with load average "
                f"{(update.get('load_average_before') or ['?'])[0]})"
            )
    lines.append(shown.to_string(index=False))
    total = float(frame["core_h"].iloc[-1])
    if not math.isnan(total) and total > 0:
        longest = _longest_chain(spec, planned, table)
        lines.append(
            f"wall-clock on {n_workers} worker(s): at least {_duration(max(total * 3600 / n_workers, longest))} "
            f"(the total / {n_workers}, or the longest meta-training + run chain, {_duration(longest)}), "
            "on cores nothing else uses"
        )
    if (frame["costs"] == "other setting").any():
        lines.append("costs 'other setting': the table holds no row for this setting of the method; another one's is used")
    if (frame["costs"] == "not measured").any():
        lines.append("costs 'not measured': the table holds no row for the method; run bench/measure_costs.py")
    return "\n".join(lines)
