"""A runner a user can trust (issue 9): honest resume, Ctrl-C, dead workers, checked arguments, file modes.

The subprocess tests run ``cfb experiment`` on a spec file of six two-iteration PPO runs with two
workers, send it a real SIGINT (or kill -9 one worker) while runs are in flight, and compare every
run CSV, after an in-process resume, with those of an uninterrupted run.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cfb_sb3.cli import build_parser, main
from cfb_sb3.experiments import methods as methods_module
from conftest import register_method
from cfb_sb3.experiments.integrity import check_model_zip, check_run_csv, sha256_of
from cfb_sb3.experiments.io import (
    STALE_TEMP_SECONDS,
    atomic_write_bytes,
    atomic_write_csv,
    current_umask,
    remove_stale_temporaries,
)
from cfb_sb3.experiments.plotting import learning_curve_figure, method_groups
from cfb_sb3.experiments.provenance import git_state
from cfb_sb3.experiments.jobs import Job, time_left, weighted_time_left
from cfb_sb3.experiments.runner import CURVE_COLUMNS, ExperimentRunner, expected_costs
from cfb_sb3.experiments.spec import ExperimentSpec, load_spec

REPO = Path(__file__).resolve().parents[1]
GRID_YAML = """\
grid:
  env_id: WindyPickUpKey-v0
  methods: [ppo]
  target_tasks: [0, 1, 2]
  seeds: [0, 1]
  meta_iterations: 1
  adaptation_iterations: 2
  n_steps: 256
  n_demo_episodes: 100
  n_workers: 2
"""
RUNS = [f"ppo__task{t}__seed{s}.csv" for s in (0, 1) for t in (0, 1, 2)]


@pytest.fixture(scope="module")
def grid_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("spec") / "grid.yml"
    path.write_text(GRID_YAML)
    return path


@pytest.fixture(scope="module")
def reference(grid_file, tmp_path_factory) -> Path:
    """The grid run without interruption, in-process."""
    out = tmp_path_factory.mktemp("reference") / "grid"
    ExperimentRunner(load_spec("grid", grid_file).replace(n_workers=1), out, progress=False).run()
    return out


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _assert_same_runs(out: Path, reference: Path) -> None:
    for name in RUNS:
        assert (out / "runs" / name).read_bytes() == (reference / "runs" / name).read_bytes(), name


def _resume(grid_file: Path, out: Path, capsys) -> str:
    ExperimentRunner(load_spec("grid", grid_file).replace(n_workers=1), out).run()
    return capsys.readouterr().out


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def test_atomic_writes_follow_the_umask(tmp_path: Path, umask_022) -> None:
    assert current_umask() == 0o022
    atomic_write_bytes(tmp_path / "new.bin", b"x")
    assert stat.S_IMODE((tmp_path / "new.bin").stat().st_mode) == 0o644
    os.umask(0o027)
    atomic_write_csv(tmp_path / "new.csv", pd.DataFrame({"a": [1]}))
    assert stat.S_IMODE((tmp_path / "new.csv").stat().st_mode) == 0o640
    # an existing file keeps its mode, as a plain open(path, "w") would
    os.chmod(tmp_path / "new.bin", 0o664)
    atomic_write_bytes(tmp_path / "new.bin", b"y")
    assert stat.S_IMODE((tmp_path / "new.bin").stat().st_mode) == 0o664
    assert (tmp_path / "new.bin").read_bytes() == b"y"


# ----------------------------------------------------------------------------- the plot
def _fake_curves(methods: list[str], n_iter: int = 30) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    rows = [
        {"method": m, "task": t, "seed": 0, "iteration": i + 1, "ep_rew_mean": rng.normal(0.02 * i + k * 0.1, 0.3)}
        for k, m in enumerate(methods)
        for t in range(3)
        for i in range(n_iter)
    ]
    return pd.DataFrame(rows)


def test_the_plot_has_one_panel_per_family_light_bands_and_legends_outside_the_data() -> None:
    from matplotlib.collections import PolyCollection

    methods = ["ppo", "pretrained_ppo", "causal_pretrained_ppo", "maml", "causal_maml", "rl2", "causal_rl2"]
    families = [["pretrained_ppo", "causal_pretrained_ppo"], ["maml", "causal_maml"], ["rl2", "causal_rl2"]]
    assert method_groups(methods) == families
    assert method_groups(["ppo", "maml", "causal_maml", "oracle_maml"]) == [["maml", "causal_maml", "oracle_maml"]]
    fig = learning_curve_figure(_fake_curves(methods), order=methods)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == 3
    for ax in axes:
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert labels[0].startswith("ppo") and len(labels) == 3  # the reference in every panel, then the family
        assert not ax.get_legend().get_window_extent(renderer).overlaps(ax.get_window_extent(renderer))
        bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
        assert len(bands) == 3 and all(b.get_alpha() <= 0.15 for b in bands)  # the reference's band too
    import matplotlib.pyplot as plt

    plt.close(fig)


# ----------------------------------------------------------------------------- honest resume
def _cut_rows(path: Path, keep: int) -> None:
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(b"".join(lines[: 1 + keep]))


def test_resume_names_moves_aside_and_reruns_every_kind_of_damaged_run(reference, grid_file, tmp_path, capsys) -> None:
    out = _copy(reference, tmp_path / "grid")
    runs = out / "runs"
    _cut_rows(runs / RUNS[0], 1)  # cut at a line boundary: 1 of 2 rows
    (runs / RUNS[1]).write_bytes(b"")
    pd.read_csv(runs / RUNS[2]).drop(columns="success_rate").to_csv(runs / RUNS[2], index=False)
    (runs / RUNS[3]).write_bytes((runs / RUNS[3]).read_bytes()[:-7])  # cut inside the last line
    edited = (runs / RUNS[4]).read_text().replace(",WindyPickUpKey-v0,1,1,2,", ",WindyPickUpKey-v0,1,1,2,9")
    (runs / RUNS[4]).write_text(edited)  # still well-formed, but not what was written
    damaged = {name: (runs / name).read_bytes() for name in RUNS[:5]}
    reasons = ["1 of 2 rows", "empty file (0 bytes)", "columns", "no final newline", "SHA-256 differs"]

    printed = _resume(grid_file, out, capsys)
    for name, reason in zip(RUNS[:5], reasons, strict=True):
        line = next(line for line in printed.splitlines() if f"damaged: runs/{name}" in line)
        assert reason in line
    assert "1 finished run kept, 5 run" in printed
    moved = sorted((out / "damaged").glob("*/runs/*[0-9].csv"))  # with their .timing.csv
    assert {p.name for p in moved} == set(RUNS[:5])
    assert all(p.read_bytes() == damaged[p.name] for p in moved)  # moved aside as found, not deleted
    _assert_same_runs(out, reference)
    assert int(pd.read_csv(out / "summary.csv")["n_runs"].iloc[0]) == 6


def test_the_manifest_keeps_per_run_provenance_and_a_no_op_rerun_leaves_it(reference, grid_file, tmp_path, capsys) -> None:
    manifest = json.loads((reference / "manifest.json").read_text())
    (session,) = manifest["sessions"]
    assert {"commit", "dirty", "changes", "versions", "python", "started", "ended"} <= set(session)
    assert session["versions"]["stable-baselines3"] and session["interrupted"] is False
    assert sorted(session["ran"]) == sorted(f"runs/{n}" for n in RUNS)
    for name in RUNS:
        entry = manifest["files"][f"runs/{name}"]
        assert entry["session"] == 0 and entry["sha256"] == sha256_of(reference / "runs" / name)

    out = _copy(reference, tmp_path / "grid")
    before = (out / "manifest.json").read_bytes()
    printed = _resume(grid_file, out, capsys)
    assert "6 finished runs kept, 0 run" in printed and "to do: 0 runs" in printed
    assert (out / "manifest.json").read_bytes() == before  # nothing ran: nothing rewritten


def test_a_run_restricted_with_methods_or_tasks_summarises_the_whole_folder(reference, grid_file, tmp_path, capsys) -> None:
    out = _copy(reference, tmp_path / "grid")
    other = pd.read_csv(out / "runs" / RUNS[0]).assign(method="maml")  # a finished run of another invocation's method
    atomic_write_csv(out / "runs" / "maml__task0__seed0.csv", other)
    (out / "runs" / "maml__task0__seed0.timing.csv").write_text("iteration,wall_time\n")
    (out / "runs" / "notes__about.csv").write_text("not a run\n")  # not a run name: ignored
    before = pd.read_csv(reference / "summary.csv")
    spec = load_spec("grid", grid_file).replace(n_workers=1, target_tasks=[0], seeds=[0])
    ExperimentRunner(spec, out, progress=False).run()  # its own grid is one finished run
    summary = pd.read_csv(out / "summary.csv")
    # the spec's methods first, then the folder's others
    assert summary.loc[summary["kind"] == "method", "method"].tolist() == ["ppo", "maml"]
    ppo = summary.set_index("method").loc["ppo"]
    assert int(ppo["n_runs"]) == 6
    assert ppo["mean_return"] == pytest.approx(before.set_index("method").loc["ppo", "mean_return"])
    assert int(summary.set_index("method").loc["maml", "n_runs"]) == 1
    assert (out / "learning_curves.png").exists()  # the plot of runs that are still there is kept


def test_a_resume_sweeps_the_temporary_files_a_killed_writer_left(reference, grid_file, tmp_path, capsys) -> None:
    out = _copy(reference, tmp_path / "grid")
    stale, fresh = out / "runs" / f".{RUNS[0]}.abc123.tmp", out / "models" / ".x.zip.def456.tmp"
    partial = out / "models" / ".maml__seed0.partial.zip"  # a meta-training killed while saving
    fresh.parent.mkdir(exist_ok=True)
    for path in (stale, fresh, partial):
        path.write_bytes(b"half a file")
    old = time.time() - 2 * STALE_TEMP_SECONDS
    for path in (stale, partial):
        os.utime(path, (old, old))
    printed = _resume(grid_file, out, capsys)
    assert not stale.exists() and not partial.exists() and "removed 2 temporary files" in printed
    assert stale.name in printed
    assert fresh.exists()  # young enough to belong to a live writer
    _assert_same_runs(out, reference)
    assert remove_stale_temporaries(tmp_path / "no-such-folder") == []


def test_a_manifest_of_the_earlier_layout_becomes_session_zero(reference, grid_file, tmp_path, capsys) -> None:
    out = _copy(reference, tmp_path / "grid")
    spec = json.loads((out / "manifest.json").read_text())["spec"]
    legacy = {"command": "cfb experiment grid", "commit": "0123abc", "python": "3.11.0", "versions": {}, "spec": spec}
    (out / "manifest.json").write_text(json.dumps(legacy))
    (out / "runs" / RUNS[0]).unlink()
    _resume(grid_file, out, capsys)
    manifest = json.loads((out / "manifest.json").read_text())
    first, second = manifest["sessions"]
    assert first["legacy"] is True and first["commit"] == "0123abc"
    assert second["ran"] == [f"runs/{RUNS[0]}"] and "legacy" not in second
    assert manifest["files"][f"runs/{RUNS[0]}"]["session"] == 1
    assert all(manifest["files"][f"runs/{n}"]["session"] == 0 for n in RUNS[1:])


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_git_state_reports_uncommitted_changes_but_not_the_results_being_written(tmp_path) -> None:
    repo = tmp_path / "repo"
    repo.mkdir()
    env = {
        **os.environ,
        "GIT_AUTHOR_NAME": "t",
        "GIT_AUTHOR_EMAIL": "t@t",
        "GIT_COMMITTER_NAME": "t",
        "GIT_COMMITTER_EMAIL": "t@t",
    }
    for args in (["init", "-q"], ["add", "."], ["commit", "-qm", "x"]):
        if args[0] == "add":
            (repo / "code.py").write_text("x = 1\n")
        subprocess.run(["git", *args], cwd=repo, check=True, env=env)
    (repo / "results").mkdir()
    (repo / "results" / "run.csv").write_text("a\n")
    clean = git_state(exclude=repo / "results", where=repo)
    assert clean["dirty"] is False and len(clean["commit"]) == 40
    (repo / "code.py").write_text("x = 2\n")
    dirty = git_state(exclude=repo / "results", where=repo)
    assert dirty["dirty"] is True and dirty["changes"] == [" M code.py"]
    assert git_state(where=tmp_path)["commit"] is None  # not a checkout


# ----------------------------------------------------------------------------- meta-initialisations
@pytest.fixture(scope="module")
def maml_run(tmp_path_factory) -> tuple[ExperimentSpec, Path]:
    spec = ExperimentSpec(
        name="maml",
        env_id="WindyPickUpKey-v0",
        methods=("maml",),
        target_tasks=(0,),
        seeds=(0,),
        meta_iterations=1,
        adaptation_iterations=2,
        n_demo_episodes=100,
        n_workers=1,
    )
    out = tmp_path_factory.mktemp("maml") / "maml"
    ExperimentRunner(spec, out, progress=False).run()
    return spec, out


def test_a_corrupt_meta_initialisation_is_moved_aside_and_retrained(maml_run, tmp_path, capsys) -> None:
    spec, finished = maml_run
    out = _copy(finished, tmp_path / "maml")
    model = out / "models" / "maml__seed0.zip"
    model.write_bytes(model.read_bytes()[: model.stat().st_size // 2])
    run_before = (out / "runs" / "maml__task0__seed0.csv").read_bytes()
    ExperimentRunner(spec, out).run()
    printed = capsys.readouterr().out
    assert "damaged: models/maml__seed0.zip (" in printed
    assert "1 finished run kept, 0 run; 0 meta-initialisations kept, 1 trained" in printed
    assert check_model_zip(model) is None and len(list((out / "damaged").glob("*/models/maml__seed0.zip"))) == 1
    assert (out / "runs" / "maml__task0__seed0.csv").read_bytes() == run_before


def test_zip_checks_name_what_is_wrong(maml_run, tmp_path) -> None:
    from cfb_sb3.common.adaptation import load_init

    _, out = maml_run
    good = out / "models" / "maml__seed0.zip"
    garbage = tmp_path / "garbage.zip"  # every CRC fine, but policy.pth is no tensor file
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(garbage, "w") as dst:
        for name in src.namelist():
            dst.writestr(name, b"not a tensor" if name == "policy.pth" else src.read(name))
    assert "tensors do not load" in check_model_zip(garbage)
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(good.read_bytes()[:1000])
    assert "not a readable zip" in check_model_zip(truncated)
    assert check_model_zip(tmp_path / "absent.zip") == "missing"
    for bad in (garbage, truncated):
        with pytest.raises(ValueError, match=rf"{bad.name}.*not a readable SB3 model zip"):
            load_init(str(bad))


def test_adapt_labels_a_curve_by_its_initialisation(maml_run) -> None:
    from cfb_sb3.common.adaptation import adapt, default_method_label

    _, out = maml_run
    zip_path = str(out / "models" / "maml__seed0.zip")
    curve = adapt(zip_path, "WindyPickUpKey-v0", 0, n_iterations=1, n_steps=128)
    assert set(curve["method"]) == {"maml__seed0"}  # not "ppo"
    assert set(adapt(zip_path, "WindyPickUpKey-v0", 0, n_iterations=1, n_steps=128, method="causal_maml")["method"]) == {
        "causal_maml"
    }
    assert default_method_label(None) == "ppo" and default_method_label(Path("x/causal_maml.zip")) == "causal_maml"


def test_check_run_csv_wants_the_runs_own_rows(reference) -> None:
    path = reference / "runs" / RUNS[0]
    kw = dict(columns=CURVE_COLUMNS, n_rows=2)
    assert check_run_csv(path, **kw, identity={"method": "ppo", "task": 0, "seed": 0}) is None
    assert "rows of another run" in check_run_csv(path, **kw, identity={"task": 1})
    assert check_run_csv(path, columns=CURVE_COLUMNS, n_rows=3) == "2 of 3 rows"


# ----------------------------------------------------------------------------- Ctrl-C and kill -9
def _start_grid(grid_file: Path, out: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "cfb_sb3.cli", "experiment", "grid", "--conf-file", str(grid_file), "--out", str(out)]
    return subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=out.parent,
        # a background pytest may run with SIGINT ignored, which children inherit
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def _pid_of(line: str) -> int:
    return int(line.rsplit("worker pid ", 1)[1].split(")")[0])


def _gone(pid: int, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            return True
        if state == "Z":
            return True
        time.sleep(0.1)
    return False


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_ctrl_c_stops_the_grid_keeps_finished_runs_and_a_rerun_completes_them(
    reference, grid_file, tmp_path, capsys, signum
) -> None:
    """Ctrl-C, and SIGTERM (how a background job, which ignores SIGINT, or a scheduler stops one), alike."""
    out = tmp_path / "grid"
    proc = _start_grid(grid_file, out)
    lines, pids = [], set()
    assert proc.stdout is not None and proc.stderr is not None
    for line in proc.stdout:
        lines.append(line)
        if "started (worker pid" in line:
            pids.add(_pid_of(line))
        if " done in " in line:  # a run finished: interrupt the others in flight
            proc.send_signal(signum)
            break
    rest, err = proc.communicate(timeout=60)
    printed = "".join(lines) + rest
    assert proc.returncode == 130, printed + err
    assert "Traceback" not in err and "Traceback" not in printed
    last = err.strip().splitlines()[-1]
    assert (
        last.startswith("cfb experiment: interrupted;") and f"resume with: cfb experiment grid --conf-file {grid_file}" in last
    )
    after = printed.split("interrupted: nothing new starts")[1]
    assert "started" not in after  # nothing new started once the interrupt was seen
    finished = sorted(p.name for p in (out / "runs").glob("*__seed[0-9].csv"))
    assert 1 <= len(finished) < len(RUNS)
    for name in finished:
        assert (out / "runs" / name).read_bytes() == (reference / "runs" / name).read_bytes()
    assert int(pd.read_csv(out / "summary.csv")["n_runs"].iloc[0]) == len(finished)
    assert (out / "learning_curves.png").exists()
    assert json.loads((out / "manifest.json").read_text())["sessions"][-1]["interrupted"] is True
    assert all(_gone(pid) for pid in pids)  # the workers were stopped

    resumed = _resume(grid_file, out, capsys)
    assert f"{len(finished)} finished run{'s' if len(finished) > 1 else ''} kept, {len(RUNS) - len(finished)} run" in resumed
    _assert_same_runs(out, reference)


def test_a_killed_worker_costs_only_its_own_run(reference, grid_file, tmp_path, capsys) -> None:
    out = tmp_path / "grid"
    proc = _start_grid(grid_file, out)
    assert proc.stdout is not None
    lines, killed, one_done = [], None, False
    for line in proc.stdout:
        lines.append(line)
        one_done = one_done or " done in " in line
        if killed is None and one_done and "started (worker pid" in line:  # a warm worker, mid-run
            killed = _pid_of(line)
            time.sleep(0.3)
            os.kill(killed, signal.SIGKILL)
    proc.wait(timeout=60)
    printed = "".join(lines)
    assert killed is not None and proc.returncode == 1, printed
    failures = json.loads((out / "failures.json").read_text())
    assert len(failures) == 1, failures
    (victim,) = failures
    # the job the killed worker was running: the one named in its start line, or (if that job finished
    # within the 0.3 s) a later job of the same worker
    started_by_killed = {ln.split()[3] for ln in lines if f"started (worker pid {killed})" in ln}
    assert victim in started_by_killed and "SIGKILL" in failures[victim], (victim, started_by_killed)
    assert printed.count("FAILED") == 1
    survivors = [n for n in RUNS if n != f"{victim}.csv"]
    for name in survivors:  # the healthy worker's runs, and those after the death, all finished
        assert (out / "runs" / name).read_bytes() == (reference / "runs" / name).read_bytes(), name

    assert "5 finished runs kept, 1 run" in _resume(grid_file, out, capsys)
    _assert_same_runs(out, reference)
    assert not (out / "failures.json").exists()


def test_the_pool_survives_a_raising_job_and_a_dying_worker() -> None:
    import math

    from cfb_sb3.experiments.workers import JobFailure, WorkerPool

    ticks: list[list[tuple[int, float]]] = []
    with WorkerPool(2) as pool:
        roots = dict(pool.imap_unordered(math.sqrt, [(4.0,), (-1.0,), (9.0,)], on_tick=ticks.append, tick=0.05))
        ((_, died),) = pool.imap_unordered(os._exit, [(3,)])
        after = dict(pool.imap_unordered(math.sqrt, [(16.0,), (25.0,)]))  # a fresh worker replaces the dead one
    assert roots[0] == 2.0 and roots[2] == 3.0 and after == {0: 4.0, 1: 5.0}
    assert isinstance(roots[1], JobFailure) and roots[1].kind == "raised" and "math domain error" in roots[1].summary
    assert isinstance(died, JobFailure) and died.kind == "died" and "exited with code 3" in died.summary
    assert ticks and all(i in (0, 1, 2) for tick in ticks for i, _ in tick)


# ----------------------------------------------------------------------------- arguments
def _cli(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's own errors
        return int(exc.code or 0)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--seeds", "-1"], "argument --seeds: expected an integer >= 0, got -1"),
        (["--methods", "telepathy"], "invalid choice: 'telepathy'"),
        (["--workers", "0"], "argument --workers: expected an integer >= 1, got 0"),
        (["--tasks", "99"], "target tasks [99] are out of range: WindyPickUpKey-v0 has 5 target tasks (0..4)"),
        (["--tasks", "1", "1"], "target_tasks lists [1] more than once"),
        (["--bounds", "weak"], "bounds='weak' needs alpha"),
        (["--bounds", "weak", "--alpha", "0.5"], "bounds='weak' needs beta"),
        (["--alpha", "0.5"], "alpha=0.5 is given but bounds='manski'"),
        (["--bounds", "weak", "--alpha", "-1", "--beta", "1"], "argument --alpha: expected a finite number >= 0.0"),
        (["--reward-model", "shaped"], "invalid choice: 'shaped'"),
    ],
)
def test_bad_arguments_are_named_before_any_work(grid_file, tmp_path, capsys, extra, message) -> None:
    out = tmp_path / "never"
    assert _cli(["experiment", "grid", "--conf-file", str(grid_file), "--out", str(out), *extra]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_bad_specs_and_folders_are_named(grid_file, tmp_path, capsys) -> None:
    spec = load_spec("grid", grid_file)
    with pytest.raises(ValueError, match=r"seeds \[-1\] are out of range"):
        ExperimentRunner(spec.replace(seeds=(-1,)))
    with pytest.raises(ValueError, match="causal_mamll"):
        ExperimentRunner(spec.replace(method_kwargs={"causal_mamll": {}}))
    (tmp_path / "file").write_text("x")
    assert _cli(["experiment", "grid", "--conf-file", str(grid_file), "--out", str(tmp_path / "file")]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err


def test_a_failed_grid_does_not_claim_a_plot(tmp_path, monkeypatch, capsys) -> None:
    def boom(spec, init, task, seed, method):
        raise RuntimeError("adaptation exploded")

    register_method(monkeypatch, methods_module.Method("broken", "Broken", None, boom))
    spec_file = tmp_path / "broken.yml"
    spec_file.write_text(
        GRID_YAML.replace("grid:", "broken:").replace("[ppo]", "[broken]").replace("n_workers: 2", "n_workers: 1")
    )
    out = tmp_path / "broken"
    out.mkdir()
    (out / "learning_curves.png").write_bytes(b"a stale plot")
    assert _cli(["experiment", "broken", "--conf-file", str(spec_file), "--out", str(out)]) == 1
    printed = capsys.readouterr().out
    assert "learning_curves.png" not in printed and "no finished runs, so no plot" in printed
    assert not (out / "learning_curves.png").exists()
    assert len(json.loads((out / "failures.json").read_text())) == 6


# ----------------------------------------------------------------------------- cfb train, --help, MAML progress
def test_cfb_train_refuses_to_overwrite_without_force(tmp_path, capsys) -> None:
    out = tmp_path / "maml.zip"
    out.write_bytes(b"an earlier model")
    argv = ["train", "--algo", "maml", "--env", "WindyPickUpKey-v0", "--out", str(out), "--n-iterations", "2"]
    argv += ["--hyperparams", "sources.n_episodes:20"]
    assert main(argv) == 2
    assert "exists; pass --force" in capsys.readouterr().err and out.read_bytes() == b"an earlier model"
    assert main([*argv, "--force"]) == 0
    assert check_model_zip(out) is None
    progress = [line for line in capsys.readouterr().err.splitlines() if "iteration 2/2" in line]
    assert len(progress) == 1 and progress[0].endswith("ETA 0.0 s")


@pytest.mark.parametrize("verb", ["demos", "bench", "train", "experiment"])
def test_every_verb_shows_its_defaults_in_help(verb) -> None:
    import argparse

    parser = build_parser(verb)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[verb]
    text = " ".join(sub.format_help().split())
    checked = 0
    for action in sub._actions:
        default = action.default
        if default in (None, False, [], argparse.SUPPRESS) or isinstance(action, argparse._HelpAction):
            continue
        if action.nargs == 0:  # a flag (--no-speed-probe) says what it does, not "(default: True)"
            assert f"(default: {default})" not in (action.help or ""), action.dest
            continue
        assert f"(default: {default})" in text or "(default" in (action.help or ""), action.dest
        checked += 1
    if verb == "experiment":  # every option that sets a spec field defaults to the spec file's value
        import dataclasses

        from cfb_sb3.experiments.spec import ExperimentSpec

        fields = {f.name for f in dataclasses.fields(ExperimentSpec)} | {"tasks", "workers"}
        spec_options = [a for a in sub._actions if a.dest in fields and a.option_strings]
        assert len(spec_options) >= 13
        for action in spec_options:
            assert "(default: the spec's)" in " ".join((action.help or "").split()), action.dest
    else:
        assert checked >= 1


def test_maml_prints_progress_with_an_eta(capsys) -> None:
    from cfb_sb3.core.cmdp import TabularModel
    from cfb_sb3.maml import MAML

    rng = np.random.default_rng(0)
    models = [
        TabularModel(rng.dirichlet(np.ones(4), size=(4, 2)), rng.uniform(-1, 1, (4, 2)), np.zeros(4, bool), np.ones(4) / 4)
        for _ in range(2)
    ]
    obs = np.eye(4, dtype=np.float32)
    maml = MAML("MlpPolicy", models, [obs] * 2, max_steps=8, frames_per_batch=32, meta_batch_size=2, n_envs=2, verbose=1)
    maml.learn(3)
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("MAML meta-iteration")]
    assert [line.split()[2] for line in lines] == ["1/3", "2/3", "3/3"] and all("ETA" in line for line in lines)
    assert lines[-1].endswith("ETA 0.0 s")


@pytest.mark.skipif(shutil.which("git") is None or not (REPO / ".git").exists(), reason="needs the git checkout")
def test_rl_zoo_logs_are_ignored_by_git() -> None:
    assert (
        subprocess.run(["git", "check-ignore", "-q", "logs/ppo/WindyPickUpKey-v0_1/best_model.zip"], cwd=REPO).returncode == 0
    )


def test_job_paths() -> None:
    assert Job("meta", "maml", 3).relpath == "models/maml__seed3.zip"
    assert Job("adapt", "maml", 3, 1).relpath == "runs/maml__task1__seed3.csv"


def test_steps_after_meta_training_run_once_and_a_failing_one_is_recorded(maml_run, tmp_path, monkeypatch) -> None:
    from cfb_sb3.experiments import runner as runner_module

    spec, finished = maml_run
    out = _copy(finished, tmp_path / "maml")
    calls = []

    def write_note(spec, out_dir):
        calls.append((spec.name, Path(out_dir)))
        (Path(out_dir) / "note.txt").write_text(str(len(list((Path(out_dir) / "models").glob("*.zip")))))

    def bad_step(spec, out_dir):
        raise RuntimeError("diagnostics exploded")

    monkeypatch.setattr(runner_module, "AFTER_META_TRAINING", (write_note, bad_step))
    runner = ExperimentRunner(spec, out, progress=False)
    runner.run()
    assert calls == [("maml", out)] and (out / "note.txt").read_text() == "1"
    assert list(runner.failures) == ["after meta-training: bad_step"]
    assert "diagnostics exploded" in (out / "failures.json").read_text()


def test_a_legacy_field_absent_from_an_older_manifest_resumes_at_its_old_value(reference, grid_file, tmp_path) -> None:
    """``passage_cost`` was added after results existed; at 5 (what runs did before it) they resume."""
    out = _copy(reference, tmp_path / "grid")
    manifest = json.loads((out / "manifest.json").read_text())
    del manifest["spec"]["passage_cost"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    runner = ExperimentRunner(load_spec("grid", grid_file), out, progress=False)
    runner.run()
    assert runner.ran == [] and runner.kept  # every finished run is kept, nothing retrained
    with pytest.raises(ValueError, match=r"differs in \['passage_cost'\]"):
        ExperimentRunner(load_spec("grid", grid_file).replace(passage_cost=2.0), out, progress=False).run()


def test_a_spec_field_absent_from_an_older_manifest_refuses_the_resume(reference, grid_file, tmp_path) -> None:
    out = _copy(reference, tmp_path / "grid")
    manifest = json.loads((out / "manifest.json").read_text())
    del manifest["spec"]["n_steps"]  # as if the field had been added to ExperimentSpec since
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"differs in \['n_steps'\]; \['n_steps'\] did not exist when it was made"):
        ExperimentRunner(load_spec("grid", grid_file), out, progress=False).run()


def test_the_grids_eta_counts_what_the_running_jobs_have_done() -> None:
    assert time_left([], 4, [], 2) is None  # nothing done: no mean to go by
    # 2 done at 10 s each; 4 left, two of them running for 4 s and 12 s (past the mean: counted as done)
    assert time_left([8.0, 12.0], 4, [4.0, 12.0], 2) == pytest.approx((4 * 10 - 4 - 10) / 2)
    assert time_left([10.0], 1, [30.0], 2) == 0.0
    # the estimate falls as the running jobs go on (it used to stay at mean x left / workers)
    assert time_left([10.0], 2, [5.0, 5.0], 2) < time_left([10.0], 2, [1.0, 1.0], 2)
    # jobs of unequal cost: a 5-min job done in 300 s says a 6x costlier one running 600 s has 1,200 s to go
    assert weighted_time_left([(300.0, 5.0)], [], [(600.0, 30.0)], 1) == pytest.approx(1200.0)
    assert weighted_time_left([(300.0, 5.0)], [30.0], [], 2) == pytest.approx(1800.0 / 2)


def test_the_eta_weighs_jobs_by_the_cost_table() -> None:
    spec = load_spec("go-to-door-fig")
    costs = expected_costs(spec, [Job("meta", "oracle_maml", 0), Job("meta", "oracle_pretrained_ppo", 0)])
    assert costs[0] > 3 * costs[1] > 0  # MAML's 3,000 meta-iterations cost more than Table 2's pretraining
    assert expected_costs(spec, [Job("meta", "no_such_method", 0)]) == [1.0]  # unknown: equal costs
