"""Measure what one iteration of each method costs, for ``cfb experiment NAME --dry-run``'s estimate.

For every method of ``cfb_sb3/experiments/methods.py`` and every setting of it that a spec of
``zoo_configs/experiments.yml`` uses (``method_kwargs[<method>]`` without ``n_iterations``, and
``method_kwargs[<method>_adaptation]``; the bare method where no spec lists it), the runner's own functions
are timed: ``Method.meta_train`` and ``Method.adapt`` (target task 0), each at two iteration counts ``k1 < k2``
with fresh seeds, so that

    iteration seconds = (T(k2) - T(k1)) / (k2 - k1),    setup seconds = T(k1) - k1 * iteration seconds

(setup: the demonstrations, bounds and models a job builds before its first iteration), with ``T`` the
job's CPU time (``time.process_time``): a core-hour is CPU time, and it is far less sensitive than the
wall-clock time to other processes sharing the cores (the wall-clock figures are kept beside it).  ``k2``
grows until ``T(k2) - T(k1)`` reaches ``--budget`` CPU seconds.  One torch thread, as in the runner's workers;
the process's compile caches are warmed first (a worker pays them once, not per job).

    python bench/measure_costs.py                                   # -> cfb_sb3/experiments/costs.yml
    python bench/measure_costs.py --methods ppo maml --budget 2 --out /tmp/costs.yml
    python bench/measure_costs.py --methods dpt causal_dpt oracle_dpt --update   # only these rows of the table

With ``--update`` the table keeps its other rows and its ``conditions``; the rows measured now replace those
of the same method and setting, each with ``measured_in`` = the index of its pass in ``conditions.updates``
(the conditions of that measurement: when, the command, the load).

Every pass also runs the speed probe (:func:`cfb_sb3.experiments.speed.probe_seconds`); its median goes to
``conditions.speed_probe``, and ``--dry-run`` scales the table by how much slower or faster the probe runs on
the machine it is run on.  Under ``--update`` on a table that has a probe, the new rows are put into the
table's units (multiplied by the table's probe seconds / this measurement's), and the factor is recorded.
``--transfer-probe`` gives a table measured without a probe its ``speed_probe``: it measures the
``--methods`` rows and the probe here, and sets the table's probe seconds to the probe here divided by the
median ratio (here / table) of those rows' per-iteration seconds; the rows stay as they are.

    python bench/measure_costs.py --methods ppo maml --transfer-probe --repeats 1 --budget 2

Timings still depend on what else runs on the machine: the load average before, after and at each pass
is stored with the table.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import shlex
import statistics
import sys
import tempfile
import time
from importlib.metadata import version
from pathlib import Path
from typing import Any

import yaml

import cfb_sb3  # noqa: F401  (registers the envs)
from cfb_sb3.experiments.costs import SECONDS_FIELDS
from cfb_sb3.experiments.methods import METHODS
from cfb_sb3.experiments.runner import _worker_init
from cfb_sb3.experiments.spec import DEFAULT_SPEC_FILE, ExperimentSpec
from cfb_sb3.experiments.speed import PROBE_FRAMES, probe_seconds

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "cfb_sb3" / "experiments" / "costs.yml"
HEADER = """\
# Measured cost of one iteration of each method, read by `cfb experiment NAME --dry-run`
# (cfb_sb3/experiments/costs.py).  Written by bench/measure_costs.py; rerun it to refresh.
# One row per method and setting: meta_kwargs = method_kwargs[<method>] without n_iterations,
# adapt_kwargs = method_kwargs[<method>_adaptation], as the specs of zoo_configs/experiments.yml set them.
# CPU seconds of one job (one torch thread): *_setup_s once per job, *_iteration_s per iteration (adaptation:
# per iteration of conditions.n_steps frames; medians of the repeats); *_wall_iteration_s: the wall-clock time
# of an iteration under the load recorded in conditions.
"""


def profiles(spec_file: Path, methods: list[str]) -> list[tuple[str, dict[str, Any], dict[str, Any]]]:
    """``(method, meta_kwargs, adapt_kwargs)`` of every setting the specs use (the bare method if none)."""
    table = yaml.safe_load(spec_file.read_text())
    found: list[tuple[str, dict[str, Any], dict[str, Any]]] = []
    for name, entry in table.items():
        if name == "default":
            continue
        kwargs = entry.get("method_kwargs") or {}
        for method in entry.get("methods", ExperimentSpec.methods):
            meta = {k: v for k, v in (kwargs.get(method) or {}).items() if k != "n_iterations"}
            row = (method, meta if METHODS[method].needs_meta_training else {}, dict(kwargs.get(f"{method}_adaptation") or {}))
            if method in methods and row not in found:
                found.append(row)
    for method in methods:
        if not any(row[0] == method for row in found):
            found.append((method, {}, {}))
    return sorted(found, key=lambda row: methods.index(row[0]))


class _Seeds:
    """Fresh seeds: a job of the runner draws its own demonstrations, so no measurement may reuse another's."""

    def __init__(self, start: int = 10_000) -> None:
        self.next = start

    def __call__(self) -> int:
        self.next += 1
        return self.next


def _spec(
    env_id: str, method: str, meta: dict[str, Any], adapt: dict[str, Any], n_demo: int, **changes: Any
) -> ExperimentSpec:
    kwargs = {method: dict(meta), f"{method}_adaptation": dict(adapt)} if meta or adapt else {}
    return ExperimentSpec(
        name="costs", env_id=env_id, methods=(method,), n_demo_episodes=n_demo, n_workers=1, method_kwargs=kwargs, **changes
    )


def _timed(run: Any) -> tuple[float, float]:
    """``(CPU seconds, wall-clock seconds)`` of ``run()``: the CPU time is what a core-hour counts."""
    cpu, wall = time.process_time(), time.perf_counter()
    run()
    return time.process_time() - cpu, time.perf_counter() - wall


def _fit(measure: Any, budget: float, k_max: int) -> dict[str, Any]:
    """Setup and per-iteration seconds (CPU, and wall-clock) of ``measure(k) -> (cpu, wall)``, by the two-point difference.

    ``points`` is ``[k1, CPU T(k1), wall T(k1), k2, CPU T(k2), wall T(k2)]``.
    """
    k1 = 1
    c1, w1 = measure(k1)
    k2 = min(k_max, k1 + max(1, math.ceil(budget / max(c1, 1e-3))))  # T(1) bounds one iteration from above
    while True:
        c2, w2 = measure(k2)
        if c2 - c1 >= budget or k2 >= k_max:
            break
        k2 = min(k_max, 2 * k2 if c2 - c1 <= 0 else max(2 * k2, int(k1 + (k2 - k1) * budget / (c2 - c1)) + 1))
    per = max(0.0, (c2 - c1) / (k2 - k1))
    return {
        "setup": max(0.0, c1 - k1 * per),
        "per": per,
        "wall_per": max(0.0, (w2 - w1) / (k2 - k1)),
        "points": [k1, round(c1, 2), round(w1, 2), k2, round(c2, 2), round(w2, 2)],
    }


def measure_once(
    env_id: str,
    method: str,
    meta: dict[str, Any],
    adapt: dict[str, Any],
    *,
    n_demo: int,
    n_steps: int,
    budget: float,
    seeds: _Seeds,
) -> dict[str, dict[str, Any]]:
    """One measurement of a method at a setting: ``{"meta": fit, "adapt": fit}`` (see :func:`_fit`)."""
    m = METHODS[method]
    out: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        init: Path | None = None
        if m.needs_meta_training:
            zips: list[Path] = []

            def meta_run(k: int) -> tuple[float, float]:
                path = Path(tmp) / f"meta{len(zips)}.zip"
                spec = _spec(env_id, method, meta, adapt, n_demo, meta_iterations=k)
                seconds = _timed(lambda: m.meta_train(spec, seeds(), path))
                zips.append(path)
                return seconds

            out["meta"] = _fit(meta_run, budget, k_max=1000)
            init = zips[0]

        def adapt_run(k: int) -> tuple[float, float]:
            spec = _spec(env_id, method, meta, adapt, n_demo, adaptation_iterations=k, n_steps=n_steps)
            return _timed(lambda: m.adapt(spec, init, 0, seeds()))

        out["adapt"] = _fit(adapt_run, budget, k_max=1000)
    for stage, fit in out.items():
        print(
            f"  {method} {stage}: setup {fit['setup']:.2f} s, {fit['per']:.3f} CPU s/iteration "
            f"({fit['wall_per']:.3f} wall-clock; k, CPU T(k), wall T(k) = {fit['points']})",
            flush=True,
        )
    return out


def summarise(method: str, meta: dict[str, Any], adapt: dict[str, Any], repeats: list[dict[str, Any]]) -> dict[str, Any]:
    """The table row: medians over the repeats, with every repeat's per-iteration estimate and raw points."""
    row: dict[str, Any] = {"method": method, "meta_kwargs": meta, "adapt_kwargs": adapt}
    for stage in ("meta", "adapt"):
        if stage not in repeats[0]:
            row.update(meta_setup_s=None, meta_iteration_s=None)
            continue
        pers = [r[stage]["per"] for r in repeats]
        row[f"{stage}_setup_s"] = round(statistics.median(r[stage]["setup"] for r in repeats), 3)
        row[f"{stage}_iteration_s"] = round(statistics.median(pers), 4)
        row[f"{stage}_iteration_s_repeats"] = [round(x, 4) for x in pers]
        row[f"{stage}_wall_iteration_s"] = round(statistics.median(r[stage]["wall_per"] for r in repeats), 4)
        row[f"{stage}_points"] = [r[stage]["points"] for r in repeats]
    return row


def row_key(row: dict[str, Any]) -> tuple[str, str, str]:
    """A row's method and setting: rows with the same key are measurements of the same thing."""
    return row["method"], yaml.safe_dump(row["meta_kwargs"] or {}), yaml.safe_dump(row["adapt_kwargs"] or {})


def merge(old: dict[str, Any], conditions: dict[str, Any], rows: list[dict[str, Any]]) -> dict[str, Any]:
    """``old`` table with ``rows`` in place of its rows of the same method and setting (``--update``).

    The old conditions stay; this measurement's go to ``conditions.updates`` and each new row names it
    (``measured_in``).  Rows are ordered as the methods of :data:`METHODS`, each method's old settings first.  The
    table's other sections (``batched``: the engine's measured speedups) are kept as they are.
    """
    base = dict(old.get("conditions") or {})
    updates = [*(base.pop("updates", None) or []), conditions]
    base["updates"] = updates

    new = {row_key(row): {**row, "measured_in": len(updates) - 1} for row in rows}
    kept = [row for row in old.get("costs") or [] if row_key(row) not in new]
    order = list(METHODS)
    merged = sorted(
        [*kept, *new.values()], key=lambda row: order.index(row["method"]) if row["method"] in order else len(order)
    )
    others = {key: value for key, value in old.items() if key not in ("conditions", "costs")}
    return {"conditions": base, **others, "costs": merged}


#: what the probe times, stored beside its seconds
PROBE_WORKLOAD = (
    f"one SB3 PPO iteration ({PROBE_FRAMES} frames, 10 epochs of 64-frame minibatches, MLP policy) on an env that "
    "costs nothing, one torch thread; CPU seconds, the least of 2 repeats (cfb_sb3/experiments/speed.py)"
)


def rescale(row: dict[str, Any], factor: float) -> dict[str, Any]:
    """``row`` with every seconds field multiplied by ``factor`` (per-repeat estimates too)."""
    out = dict(row)
    for name in SECONDS_FIELDS:
        if out.get(name) is not None:
            out[name] = round(float(out[name]) * factor, 4)
    for stage in ("meta", "adapt"):
        if out.get(f"{stage}_iteration_s_repeats"):
            out[f"{stage}_iteration_s_repeats"] = [round(x * factor, 4) for x in out[f"{stage}_iteration_s_repeats"]]
    return out


def transferred_probe(table: dict[str, Any], rows: list[dict[str, Any]], probe_here: float) -> dict[str, Any]:
    """``conditions.speed_probe`` for ``table`` (measured without one) from ``rows`` and the probe measured here.

    Each per-iteration figure of ``rows`` that the table also holds (same method and setting) gives a ratio
    here / table; the table's probe seconds are ``probe_here`` / the median ratio.

    :raises ValueError: if no row of ``rows`` matches a row of ``table``.
    """

    old = {row_key(row): row for row in table.get("costs") or []}
    ratios: dict[str, float] = {}
    for row in rows:
        match = old.get(row_key(row))
        for stage in ("meta", "adapt"):
            here, there = row.get(f"{stage}_iteration_s"), (match or {}).get(f"{stage}_iteration_s")
            if here and there:
                ratios[f"{row['method']} {stage}"] = round(float(here) / float(there), 3)
    if not ratios:
        raise ValueError("--transfer-probe: none of the measured rows matches a row of the table (method and setting)")
    factor = statistics.median(ratios.values())
    return {
        "cpu_s": round(probe_here / factor, 4),
        "workload": PROBE_WORKLOAD,
        "transferred": {"probe_here_s": round(probe_here, 4), "ratios_here_to_table": ratios, "median_ratio": factor},
    }


def warm_up(env_id: str, n_demo: int) -> None:
    """What a worker pays once: imports and the compiled tabular twins of the source and target tasks."""
    from cfb_sb3.posterior.sources import build_sources

    for variant in ("naive", "causal", "oracle"):
        build_sources(env_id, variant=variant, n_episodes=min(n_demo, 50), seed=0)
    METHODS["ppo"].adapt(_spec(env_id, "ppo", {}, {}, n_demo, adaptation_iterations=1), None, 0, 0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=(__doc__ or "").split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="the YAML table to write")
    parser.add_argument("--methods", nargs="+", choices=list(METHODS), default=list(METHODS), metavar="METHOD")
    parser.add_argument("--env", default="WindyPickUpKey-v0", help="the family to time on")
    parser.add_argument("--spec-file", type=Path, default=DEFAULT_SPEC_FILE, help="specs whose method settings are timed")
    parser.add_argument("--n-demo-episodes", type=int, default=ExperimentSpec.n_demo_episodes, help="per source task")
    parser.add_argument("--n-steps", type=int, default=ExperimentSpec.n_steps, help="adaptation frames per iteration")
    parser.add_argument("--budget", type=float, default=4.0, help="CPU seconds that T(k2) - T(k1) must reach")
    parser.add_argument("--repeats", type=int, default=3, help="round-robin passes over all rows; the table keeps medians")
    parser.add_argument("--note", default="", help="what else ran on the machine")
    parser.add_argument(
        "--update", action="store_true", help="replace only the measured rows of the --out table, keep the others"
    )
    parser.add_argument(
        "--transfer-probe",
        action="store_true",
        help="give the --out table (measured without a speed probe) one, from the --methods rows measured here; "
        "the table's rows stay",
    )
    args = parser.parse_args(argv)
    for flag in ("update", "transfer_probe"):
        if getattr(args, flag) and not args.out.is_file():
            option = "--" + flag.replace("_", "-")
            raise ValueError(f"{option} needs an existing table, and --out {str(args.out)!r} is not a file")

    _worker_init()
    started, load_before, t0 = time.strftime("%Y-%m-%dT%H:%M:%S%z"), os.getloadavg(), time.perf_counter()
    print(f"warming up (load average {load_before[0]:.2f})", flush=True)
    warm_up(args.env, args.n_demo_episodes)
    seeds = _Seeds()
    settings = profiles(args.spec_file, args.methods)
    measured: list[list[dict[str, Any]]] = [[] for _ in settings]
    loads, probes = [], []
    for repeat in range(args.repeats):  # round-robin: a change of the machine's load hits every row alike
        loads.append(round(os.getloadavg()[0], 2))
        probes.append(probe_seconds(repeats=2))
        print(f"[{repeat + 1}/{args.repeats}] speed probe: {probes[-1]:.3f} CPU s", flush=True)
        for i, (method, meta, adapt) in enumerate(settings):
            print(f"[{repeat + 1}/{args.repeats}] {method} meta_kwargs={meta} adapt_kwargs={adapt}", flush=True)
            measured[i].append(
                measure_once(
                    args.env,
                    method,
                    meta,
                    adapt,
                    n_demo=args.n_demo_episodes,
                    n_steps=args.n_steps,
                    budget=args.budget,
                    seeds=seeds,
                )
            )
    rows = [summarise(method, meta, adapt, measured[i]) for i, (method, meta, adapt) in enumerate(settings)]
    load_after = os.getloadavg()
    conditions = {
        "measured": started,
        "command": shlex.join(["python", "bench/measure_costs.py", *(argv if argv is not None else sys.argv[1:])]),
        "seconds": round(time.perf_counter() - t0, 1),
        "env_id": args.env,
        "n_steps": args.n_steps,
        "n_demo_episodes": args.n_demo_episodes,
        "budget_s": args.budget,
        "repeats": args.repeats,
        "load_average_at_each_pass": loads,
        "cpus": os.cpu_count(),
        "torch_threads": 1,
        "load_average_before": [round(x, 2) for x in load_before],
        "load_average_after": [round(x, 2) for x in load_after],
        "speed_probe": {
            "cpu_s": round(statistics.median(probes), 4),
            "passes": [round(x, 4) for x in probes],
            "workload": PROBE_WORKLOAD,
        },
        "note": args.note,
        "machine": f"{platform.machine()}, {platform.system()} {platform.release()}",
        "versions": {
            "python": platform.python_version(),
            **{pkg: version(pkg) for pkg in ("torch", "stable-baselines3", "sb3-contrib", "numpy", "cfb-sb3")},
        },
    }
    table = {"conditions": conditions, "costs": rows}
    if args.transfer_probe:
        table = yaml.safe_load(args.out.read_text()) or {}
        probe = transferred_probe(table, rows, conditions["speed_probe"]["cpu_s"])
        probe["transferred"].update(
            {k: conditions[k] for k in ("measured", "command", "note", "env_id", "load_average_before", "load_average_after")}
        )
        table["conditions"] = {**table.get("conditions", {}), "speed_probe": probe}
        print(
            f"the table's probe: {probe['cpu_s']:.4f} CPU s (median ratio here / table {probe['transferred']['median_ratio']})"
        )
    elif args.update:
        old = yaml.safe_load(args.out.read_text()) or {}
        base_probe = ((old.get("conditions") or {}).get("speed_probe") or {}).get("cpu_s")
        if base_probe:  # into the table's units
            factor = float(base_probe) / conditions["speed_probe"]["cpu_s"]
            rows = [rescale(row, factor) for row in rows]
            conditions["rescaled_to_the_table_by"] = round(factor, 4)
        table = merge(old, conditions, rows)
    text = HEADER + yaml.safe_dump(table, sort_keys=False, width=120, default_flow_style=None)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(f".{args.out.name}.tmp")
    tmp.write_text(text)
    tmp.replace(args.out)
    print(f"wrote {args.out} in {conditions['seconds']} s (load average {load_before[0]:.2f} -> {load_after[0]:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
