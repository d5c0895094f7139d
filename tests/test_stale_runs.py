"""Results that record the code that made them: stale runs are named on resume and rerun on request, and a resume
that computes nothing new rewrites nothing."""

from __future__ import annotations

import json

import pytest

import cfb_sb3.experiments.runner as runner_module
from cfb_sb3.experiments.io import atomic_write_bytes
from cfb_sb3.experiments.provenance import code_fingerprint
from cfb_sb3.experiments.runner import ExperimentRunner
from cfb_sb3.experiments.spec import ExperimentSpec

SPEC = ExperimentSpec(
    name="stale",
    env_id="WindyPickUpKey-v0",
    methods=("ppo",),
    target_tasks=(0,),
    seeds=(0,),
    adaptation_iterations=2,
    n_steps=64,
    n_workers=1,
)


def _files(out):
    return {
        p.relative_to(out).as_posix(): (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(out.rglob("*")) if p.is_file()
    }


def test_runs_record_the_code_fingerprint(tmp_path):
    out = tmp_path / "grid"
    ExperimentRunner(SPEC, out, progress=False).run()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["files"]["runs/ppo__task0__seed0.csv"]["code"] == code_fingerprint()
    assert manifest["sessions"][-1]["code"] == code_fingerprint() and len(code_fingerprint()) == 64


def test_a_resume_that_runs_nothing_rewrites_nothing(tmp_path):
    out = tmp_path / "grid"
    ExperimentRunner(SPEC, out, progress=False).run()
    before = _files(out)
    runner = ExperimentRunner(SPEC, out, progress=False)
    runner.run()
    assert runner.ran == [] and _files(out) == before  # bytes and modification times


def test_stale_runs_are_named_kept_and_rerun_on_request(tmp_path, monkeypatch, capsys):
    out = tmp_path / "grid"
    ExperimentRunner(SPEC, out, progress=False).run()
    run = out / "runs" / "ppo__task0__seed0.csv"
    made = run.read_bytes()
    monkeypatch.setattr(runner_module, "code_fingerprint", lambda: "f" * 64)  # "other code" now runs the grid
    kept = ExperimentRunner(SPEC, out)
    kept.run()
    assert kept.ran == [] and [j.key for j in kept.stale] == ["ppo__task0__seed0"]
    assert "1 kept output made by other code" in capsys.readouterr().out and run.read_bytes() == made
    assert [p.status for p in ExperimentRunner(SPEC, out).plan()] == ["done"]
    planned = ExperimentRunner(SPEC, out, rerun_stale=True).plan()  # --dry-run --rerun-stale prices the reruns
    assert [(p.status, p.reason) for p in planned] == [("stale", f"made by other code ({code_fingerprint()[:12]})")]
    again = ExperimentRunner(SPEC, out, rerun_stale=True)
    again.run()
    assert [j.key for j in again.ran] == ["ppo__task0__seed0"]
    assert "stale: runs/ppo__task0__seed0.csv (made by other code" in capsys.readouterr().out
    assert run.read_bytes() == made  # the same code path: the same bytes
    with pytest.raises(ValueError, match="rerun_stale must be True or False"):
        ExperimentRunner(SPEC, out, rerun_stale="yes")  # type: ignore[arg-type]


def test_identical_bytes_are_not_rewritten(tmp_path):
    path = tmp_path / "x.csv"
    atomic_write_bytes(path, b"a,b\n1,2\n")
    stamp = path.stat().st_mtime_ns
    atomic_write_bytes(path, b"a,b\n1,2\n")
    assert path.stat().st_mtime_ns == stamp
    atomic_write_bytes(path, b"a,b\n1,3\n")
    assert path.read_bytes() == b"a,b\n1,3\n"
