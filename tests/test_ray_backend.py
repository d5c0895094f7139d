"""``cfb experiment --backend ray`` and ``--dry-run`` (issue 8).

The Ray runs are tiny (one meta-iteration, two adaptation iterations of 256 frames, 100 demonstrations
per source task) on a local cluster of two CPUs started once for the module; their run CSVs are
compared byte for byte with the process backend's.  A Ray worker is killed from outside, as the
out-of-memory killer would, by its process title ``ray::<job key>``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from cfb_sb3.cli import main
from cfb_sb3.experiments.costs import COST_PROXIES, CostTable, estimate, format_dry_run, job_seconds, meta_iterations
from cfb_sb3.experiments.methods import METHODS
from cfb_sb3.experiments.ray_pool import check_backend
from cfb_sb3.experiments.jobs import Job, PlannedJob
from cfb_sb3.experiments.runner import ExperimentRunner
from cfb_sb3.experiments.spec import load_spec

SPEC_YAML = """\
pick-up-key:
  env_id: WindyPickUpKey-v0
  methods: [ppo, causal_maml]
  target_tasks: [0]
  seeds: [0]
  meta_iterations: 1
  adaptation_iterations: 2
  n_steps: 256
  n_demo_episodes: 100
  n_workers: 2
  method_kwargs:
    causal_maml: {n_envs: 1}
grid:
  env_id: WindyPickUpKey-v0
  methods: [ppo]
  target_tasks: [0, 1, 2]
  seeds: [0]
  meta_iterations: 1
  adaptation_iterations: 2
  n_steps: 256
  n_demo_episodes: 100
  n_workers: 2
"""
GRID_RUNS = [f"ppo__task{t}__seed0.csv" for t in (0, 1, 2)]
#: what a results folder may hold; anything else (Ray's logs, say) is out of place
RESULT_ENTRIES = {"models", "runs", "summary.csv", "learning_curves.png", "manifest.json", "init_diagnostics.csv"}


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("spec") / "experiments.yml"
    path.write_text(SPEC_YAML)
    return path


@pytest.fixture(scope="module", autouse=True)
def ray_workers_not_niced():
    """Ray runs its workers at niceness 15: beside other CPU work (a grid on the same machine) these tiny jobs
    starved past the 600 s timeout.  Niceness 0 for every Ray this module starts, in-process or in ``cfb``."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RAY_worker_niceness", "0")
        yield


@pytest.fixture(scope="module")
def ray_cluster(ray_workers_not_niced):
    """A local Ray of two CPUs, this test process its first driver; yields its address (HOST:PORT)."""
    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        ray.shutdown()
    # address="local": a fresh instance, never a cluster `ray start` left on the machine
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, object_store_memory=128 * 1024**2)
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()


def _cli(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's own errors
        return int(exc.code or 0)


def _cfb(argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """``cfb ...`` in a fresh process, as a user runs it."""
    return subprocess.run([sys.executable, "-m", "cfb_sb3.cli", *argv], capture_output=True, text=True, cwd=cwd, timeout=600)


def _runs(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((out / "runs").glob("*__seed[0-9].csv"))}


# ----------------------------------------------------------------------------- (a) the same bytes
def test_the_ray_backend_writes_the_process_backends_bytes(spec_file, tmp_path) -> None:
    grid = ["--methods", "ppo", "causal_maml", "--tasks", "0", "--seeds", "0"]
    grid += ["--meta-iterations", "1", "--adaptation-iterations", "2", "--conf-file", str(spec_file)]
    process = tmp_path / "process"
    assert _cli(["experiment", "pick-up-key", *grid, "--workers", "1", "--out", str(process)]) == 0
    # a fresh process that starts (and stops) its own local Ray of --workers CPUs
    out = tmp_path / "ray"
    done = _cfb(["experiment", "pick-up-key", "--backend", "ray", *grid, "--workers", "2", "--out", str(out)], tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "as Ray tasks on a local Ray (2 CPUs)" in done.stdout
    runs = _runs(out)
    assert sorted(runs) == ["causal_maml__task0__seed0.csv", "ppo__task0__seed0.csv"]
    assert runs == _runs(process)
    assert {p.name for p in out.iterdir()} <= RESULT_ENTRIES  # Ray's logs went elsewhere
    assert not list(out.rglob("*ray*")) and not list(out.rglob("*.log"))
    session = json.loads((out / "manifest.json").read_text())["sessions"][-1]
    assert session["backend"] == "ray" and session["ray_address"] == "local" and session["ray_version"]
    assert sorted(session["ran"]) == ["models/causal_maml__seed0.zip", *(f"runs/{n}" for n in sorted(runs))]


# ----------------------------------------------------------------------------- (b) dead workers
class _Killer(threading.Thread):
    """SIGKILLs the Ray worker whose process title is ``ray::<key>``, at most ``times[key]`` times per key."""

    def __init__(self, times: dict[str, int]) -> None:
        super().__init__(daemon=True)
        self.times = dict(times)
        self.killed: dict[str, list[int]] = {key: [] for key in times}
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            for pid in (int(p) for p in os.listdir("/proc") if p.isdigit()):
                try:
                    title = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
                except OSError:
                    continue
                key = title.removeprefix("ray::")
                if title.startswith("ray::") and key in self.times and len(self.killed[key]) < self.times[key]:
                    if pid not in self.killed[key]:
                        self.killed[key].append(pid)
                        os.kill(pid, signal.SIGKILL)
            time.sleep(0.02)


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="finds Ray's workers in /proc")
def test_a_killed_ray_worker_is_retried_and_one_that_keeps_dying_costs_only_its_run(
    ray_cluster, spec_file, tmp_path, capsys
) -> None:
    spec = load_spec("grid", spec_file)
    reference = tmp_path / "reference"
    ExperimentRunner(spec.replace(n_workers=1), reference, progress=False).run()

    out = tmp_path / "grid"
    # task 1's worker dies once (Ray's retry finishes it); task 2's dies at every attempt
    killer = _Killer({"ppo__task1__seed0": 1, "ppo__task2__seed0": 10})
    killer.start()
    try:
        runner = ExperimentRunner(spec, out, backend="ray", max_retries=1)
        runner.run()
    finally:
        killer.stop.set()
        killer.join()
    printed = capsys.readouterr().out
    assert len(killer.killed["ppo__task1__seed0"]) == 1
    assert len(killer.killed["ppo__task2__seed0"]) == 2  # the first attempt and its one retry
    failures = json.loads((out / "failures.json").read_text())
    assert list(failures) == ["ppo__task2__seed0"]
    assert "died in each of 2 attempts (max_retries=1)" in failures["ppo__task2__seed0"]
    assert printed.count("FAILED") == 1
    survivors = _runs(out)
    assert sorted(survivors) == GRID_RUNS[:2]
    assert all(survivors[name] == (reference / "runs" / name).read_bytes() for name in survivors)
    assert json.loads((out / "manifest.json").read_text())["sessions"][-1]["failed"] == ["ppo__task2__seed0"]

    # a rerun, from a fresh process connected to the running cluster by HOST:PORT, keeps both and runs the third
    argv = ["experiment", "grid", "--conf-file", str(spec_file), "--out", str(out), "--backend", "ray"]
    done = _cfb([*argv, "--address", ray_cluster], tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "2 finished runs kept, 1 run" in done.stdout and f"the Ray cluster at {ray_cluster}" in done.stdout
    assert _runs(out) == _runs(reference)
    assert not (out / "failures.json").exists()


def test_a_raising_job_is_not_retried_and_is_recorded(ray_cluster, tmp_path) -> None:
    from cfb_sb3.experiments.ray_pool import RayPool
    from cfb_sb3.experiments.workers import JobFailure

    with RayPool(2) as pool:
        assert "connected to" in pool.where and pool.n_workers == 2  # the process's own connection, kept
        results = dict(pool.imap_unordered(math.sqrt, [(4.0,), (-1.0,), (9.0,)], names=["a", "b", "c"]))
    assert results[0] == 2.0 and results[2] == 3.0
    assert isinstance(results[1], JobFailure) and results[1].kind == "raised"
    assert results[1].summary == "ValueError: math domain error" and "math domain error" in results[1].details


# ----------------------------------------------------------------------------- arguments
@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--backend", "spark"], "argument --backend: invalid choice: 'spark'"),
        (["--address", "auto"], "--address 'auto' is given but the backend is 'process'; it needs --backend ray"),
        (["--backend", "ray", "--address", "localhost:abc"], "--address 'localhost:abc' is not 'auto' or HOST:PORT"),
        (["--backend", "ray", "--address", "10.0.0.5:70000"], "--address '10.0.0.5:70000' is not 'auto' or HOST:PORT"),
        (["--backend", "ray", "--address", ":6379"], "--address ':6379' is not"),
        (["--backend", "ray", "--address", "ray://head:10001"], "--address 'ray://head:10001' is not"),
    ],
)
def test_bad_backend_arguments_are_named_before_any_work(spec_file, tmp_path, capsys, extra, message) -> None:
    out = tmp_path / "never"
    assert _cli(["experiment", "grid", "--conf-file", str(spec_file), "--out", str(out), *extra]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_a_missing_ray_says_how_to_install_it(spec_file, tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    out = tmp_path / "never"
    assert _cli(["experiment", "grid", "--conf-file", str(spec_file), "--out", str(out), "--backend", "ray"]) == 2
    assert 'pip install -e ".[ray]"' in capsys.readouterr().err
    assert not out.exists()


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def test_a_cluster_nobody_runs_is_named_in_seconds_before_any_work(spec_file, tmp_path, monkeypatch) -> None:
    from cfb_sb3.experiments.ray_pool import _unreachable

    port = _free_port()
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{port}")  # what --address auto finds first
    why = _unreachable("auto") or ""
    assert "it found " in why and f":{port} (RAY_ADDRESS" in why and "ConnectionRefusedError" in why  # Ray may rename the host
    monkeypatch.delenv("RAY_ADDRESS")
    out = tmp_path / "never"
    argv = ["experiment", "grid", "--conf-file", str(spec_file), "--out", str(out), "--backend", "ray"]
    start = time.monotonic()
    done = _cfb([*argv, "--address", f"127.0.0.1:{port}"], tmp_path)  # a fresh process: not connected to Ray yet
    assert done.returncode == 2, done.stdout + done.stderr
    assert f"could not connect to the Ray cluster at --address '127.0.0.1:{port}'" in done.stderr
    assert "ConnectionRefusedError" in done.stderr and time.monotonic() - start < 60
    assert not out.exists()


@pytest.mark.parametrize("address", [None, "auto", "127.0.0.1:6379", "head-node.cluster:10001", "[::1]:6379"])
def test_good_addresses_pass(address) -> None:
    check_backend("ray", address)


# ----------------------------------------------------------------------------- --dry-run
def _snapshot(folder: Path) -> dict[str, tuple[bytes, int]]:
    return {str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns) for p in folder.rglob("*") if p.is_file()}


def test_dry_run_lists_the_runs_and_writes_nothing(spec_file, tmp_path, capsys) -> None:
    argv = ["experiment", "grid", "--conf-file", str(spec_file)]
    fresh = tmp_path / "fresh"
    assert _cli([*argv, "--out", str(fresh), "--dry-run"]) == 0
    printed = capsys.readouterr().out
    assert not fresh.exists()
    assert "runs (3: 0 done, 3 to run):" in printed
    assert all(f"to run   runs/{name}" in printed for name in GRID_RUNS)
    assert "nothing is trained and nothing is written" in printed and "core-h" in printed

    # after a run: one run deleted, one damaged; the dry run names them and touches nothing
    out = tmp_path / "grid"
    ExperimentRunner(load_spec("grid", spec_file).replace(n_workers=1), out, progress=False).run()
    (out / "runs" / GRID_RUNS[0]).unlink()
    (out / "runs" / GRID_RUNS[1]).write_bytes(b"")
    before = _snapshot(out)
    assert _cli([*argv, "--out", str(out), "--dry-run"]) == 0
    printed = capsys.readouterr().out
    assert _snapshot(out) == before
    assert "runs (3: 1 done, 2 to run):" in printed
    assert f"to run   runs/{GRID_RUNS[0]}" in printed and f"done     runs/{GRID_RUNS[2]}" in printed
    assert f"damaged  runs/{GRID_RUNS[1]}" in printed and "(empty file (0 bytes): moved aside and rerun)" in printed
    rows = {line.split()[0]: line.split() for line in printed.splitlines() if line.split()[:1] in (["ppo"], ["total"])}
    assert rows["ppo"][3] == "2/3" and rows["total"][3] == "2/3"


def test_the_cost_table_ships_with_the_package_and_covers_every_method() -> None:
    table = CostTable.load()
    assert table.source.endswith("costs.yml") and table.conditions["load_average_before"]
    measured = {row.method for row in table.rows}
    # every method is measured, or costed from the method whose work it repeats
    assert measured | set(COST_PROXIES) == set(METHODS) and set(COST_PROXIES.values()) <= measured
    for row in table.rows:
        assert row.adapt_iteration_s > 0
        assert (row.meta_iteration_s is None) == (not METHODS[row.method].needs_meta_training)


@pytest.mark.parametrize("method", ["ppo", "causal_maml", "rl2"])
def test_the_estimate_is_linear_in_iterations_and_shares_meta_training(spec_file, method) -> None:
    table = CostTable.load()
    measured = next(row for row in table.rows if row.method == method)  # at a setting the specs use
    settings = {method: dict(measured.meta_kwargs), f"{method}_adaptation": dict(measured.adapt_kwargs)}
    spec = load_spec("grid", spec_file).replace(methods=(method,), method_kwargs=settings)
    row, exact = table.lookup(spec, method)
    assert row == measured and exact

    def adapt(n: int) -> float:
        return job_seconds(spec.replace(adaptation_iterations=n), "adapt", method, table)

    assert adapt(200) - adapt(100) == pytest.approx(adapt(300) - adapt(200))
    assert adapt(200) - adapt(100) == pytest.approx(100 * row.adapt_iteration_s * spec.n_steps / table.n_steps)
    assert adapt(100) == pytest.approx(row.adapt_setup_s + 100 * row.adapt_iteration_s * spec.n_steps / table.n_steps)
    if row.meta_iteration_s is not None:
        over = spec.replace(method_kwargs={**settings, method: {**settings[method], "n_iterations": 50}})
        assert meta_iterations(over, method) == 50
        assert job_seconds(over, "meta", method, table) == pytest.approx(row.meta_setup_s + 50 * row.meta_iteration_s)

    def hours(n_tasks: int) -> tuple[float, float]:
        s = spec.replace(target_tasks=tuple(range(n_tasks)), seeds=(0, 1))
        runner_jobs = [Job("meta", method, seed) for seed in s.seeds if METHODS[method].needs_meta_training]
        runner_jobs += [Job("adapt", method, seed, t) for seed in s.seeds for t in s.target_tasks]
        frame = estimate(s, [PlannedJob(j, "to run") for j in runner_jobs], table)
        total = frame.iloc[-1]
        return float(total["meta_core_h"]), float(total["adaptation_core_h"])

    (meta1, adapt1), (meta3, adapt3) = hours(1), hours(3)
    assert meta3 == pytest.approx(meta1)  # one meta-initialisation per method and seed, whatever the tasks
    assert adapt3 == pytest.approx(3 * adapt1)


def test_a_setting_the_table_lacks_is_estimated_from_another_and_said_so(spec_file) -> None:
    table = CostTable.load()
    spec = load_spec("grid", spec_file).replace(methods=("rl2",), method_kwargs={"rl2": {"n_epochs": 7}})
    row, exact = table.lookup(spec, "rl2")
    assert row is not None and not exact
    frame = estimate(spec, [], table)
    assert frame.loc[frame["method"] == "rl2", "costs"].item() == "other setting"
    # a method the table lacks is estimated from the measured method whose work it repeats (the committed table has
    # rows of the ablation, at another setting: a table without them)
    lacking = CostTable(tuple(r for r in table.rows if r.method != "causal_mean_pretrained_ppo"), table.conditions)
    ablation = load_spec("grid", spec_file).replace(methods=("causal_mean_pretrained_ppo",))
    row, exact = lacking.lookup(ablation, "causal_mean_pretrained_ppo")
    assert row is not None and row.method == "causal_pretrained_ppo" and not exact
    row, exact = table.lookup(ablation, "causal_mean_pretrained_ppo")  # its own method's row at another setting
    assert row is not None and row.method == "causal_mean_pretrained_ppo" and not exact


def test_measure_costs_update_replaces_only_the_measured_rows(spec_file, tmp_path) -> None:
    """``bench/measure_costs.py --update``: other rows and the conditions stay; the dry run names the re-measured rows."""
    import importlib.util

    import yaml

    path = Path(__file__).resolve().parents[1] / "bench" / "measure_costs.py"
    spec = importlib.util.spec_from_file_location("measure_costs", path)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    old = {
        "conditions": {"measured": "then", "load_average_before": [1.0]},
        "costs": [
            {"method": "ppo", "meta_kwargs": {}, "adapt_kwargs": {}, "adapt_iteration_s": 0.3},
            {"method": "dpt", "meta_kwargs": {}, "adapt_kwargs": {}, "meta_iteration_s": 0.1, "adapt_iteration_s": 0.5},
        ],
    }
    rows = [
        {"method": "oracle_dpt", "meta_kwargs": {"batch_size": 32}, "adapt_kwargs": {}, "adapt_iteration_s": 0.7},
        {"method": "dpt", "meta_kwargs": {}, "adapt_kwargs": {}, "meta_iteration_s": 0.2, "adapt_iteration_s": 0.6},
    ]
    merged = bench.merge(old, {"measured": "now", "load_average_before": [7.5]}, rows)
    assert merged["conditions"]["measured"] == "then" and merged["conditions"]["updates"][0]["measured"] == "now"
    assert [(r["method"], r["adapt_iteration_s"], r.get("measured_in")) for r in merged["costs"]] == [
        ("ppo", 0.3, None),
        ("dpt", 0.6, 0),
        ("oracle_dpt", 0.7, 0),
    ]
    again = bench.merge(merged, {"measured": "later", "load_average_before": [2.0]}, rows[:1])
    assert [r.get("measured_in") for r in again["costs"]] == [None, 0, 1]
    table_file = tmp_path / "costs.yml"
    table_file.write_text(yaml.safe_dump(again))
    table = CostTable.load(table_file)
    grid = load_spec("grid", spec_file).replace(
        methods=("ppo", "oracle_dpt"), method_kwargs={"oracle_dpt": {"batch_size": 32}}
    )
    text = format_dry_run(grid, tmp_path / "out", [], table)
    assert "(the rows of oracle_dpt: measured later with load average 2.0)" in text
    assert "rows of ppo" not in text
