"""``engine: batched`` in the runner: a method's adaptation runs trained at once, each run kept on its own."""

from __future__ import annotations

import pandas as pd
import pytest

from cfb_sb3.experiments.jobs import Batch, Job
from cfb_sb3.experiments.runner import ExperimentRunner
from cfb_sb3.experiments.spec import ExperimentSpec


def _spec(**changes) -> ExperimentSpec:
    base = dict(
        name="engine-test",
        env_id="WindyPickUpKey-v0",
        methods=("ppo",),
        target_tasks=(0, 1),
        seeds=(0, 1),
        meta_iterations=1,
        adaptation_iterations=3,
        n_steps=64,
        n_workers=1,
        engine="batched",
    )
    return ExperimentSpec(**{**base, **changes})


def test_engine_is_validated_by_name():
    with pytest.raises(ValueError, match="unknown engine 'fast'"):
        _spec(engine="fast")


def test_a_batch_holds_one_methods_adaptation_jobs():
    with pytest.raises(ValueError, match="one method"):
        Batch((Job("adapt", "ppo", 0, 0), Job("adapt", "maml", 0, 0)))
    with pytest.raises(ValueError, match="one method"):
        Batch((Job("meta", "maml", 0),))
    assert Batch((Job("adapt", "ppo", 0, 0), Job("adapt", "ppo", 1, 2))).key == "ppo__batch__t0s0+t2s1"


def test_units_batch_ppo_methods_and_fill_the_workers(tmp_path):
    runner = ExperimentRunner(_spec(n_workers=2, methods=("ppo",)), tmp_path / "out", progress=False)
    units = runner._units(runner.all_adapt_jobs())
    # one batched method, two workers: its four runs in two batches, so that both workers train
    assert all(isinstance(u, Batch) for u in units) and sorted(len(u.jobs) for u in units) == [2, 2]  # type: ignore[union-attr]
    # DPT's in-context deployment batches too (dpt_adapt_batch), one batch per method
    dpt = ExperimentRunner(_spec(n_workers=2, methods=("ppo", "dpt")), tmp_path / "dpt", progress=False)
    units = dpt._units(dpt.all_adapt_jobs())
    assert not [u for u in units if isinstance(u, Job)]
    assert sorted((u.method, len(u.jobs)) for u in units) == [("dpt", 4), ("ppo", 4)]  # type: ignore[union-attr]
    both = ExperimentRunner(_spec(n_workers=2, methods=("ppo", "maml")), tmp_path / "both", progress=False)
    per_method = both._units(both.all_adapt_jobs())
    assert sorted((u.method, len(u.jobs)) for u in per_method) == [("maml", 4), ("ppo", 4)]  # type: ignore[union-attr]
    sb3 = ExperimentRunner(_spec(engine="sb3"), tmp_path / "sb3", progress=False)
    assert all(isinstance(u, Job) for u in sb3._units(sb3.all_adapt_jobs()))


def test_batched_grid_writes_every_run_and_resumes_to_the_same_bytes(tmp_path):
    out = tmp_path / "grid"
    ExperimentRunner(_spec(), out, progress=False).run()
    runs = sorted((out / "runs").glob("ppo__task*__seed*.csv"))
    runs = [p for p in runs if not p.name.endswith(".timing.csv")]
    assert len(runs) == 4
    first = {p.name: p.read_bytes() for p in runs}
    for p in runs:
        frame = pd.read_csv(p)
        assert len(frame) == 3 and frame["iteration"].tolist() == [1, 2, 3]
    # a run lost and redone alone (a batch of one) gives the bytes it had in the batch of four
    lost = out / "runs" / "ppo__task1__seed0.csv"
    lost.unlink()
    runner = ExperimentRunner(_spec(), out, progress=False)
    runner.run()
    assert [j.key for j in runner.ran] == ["ppo__task1__seed0"]
    assert lost.read_bytes() == first[lost.name]


def test_a_folder_of_one_engine_is_not_resumed_by_the_other(tmp_path):
    out = tmp_path / "grid"
    ExperimentRunner(_spec(target_tasks=(0,), seeds=(0,)), out, progress=False).run()
    with pytest.raises(ValueError, match="engine"):
        ExperimentRunner(_spec(target_tasks=(0,), seeds=(0,), engine="sb3"), out, progress=False).run()


def test_dry_run_prices_batched_runs_by_the_measured_speedup():
    from cfb_sb3.experiments.costs import CostTable, batch_size, job_seconds

    table = CostTable.load()
    sb3 = _spec(engine="sb3", target_tasks=(0, 1, 2, 3, 4), seeds=(0, 1, 2), adaptation_iterations=4000, n_steps=512)
    batched = sb3.replace(engine="batched")
    assert batch_size(batched, "ppo") == 15  # one worker: the method's 15 runs in one batch
    assert batch_size(batched.replace(n_workers=2), "ppo") == 8  # two workers, one batched method: 8 + 7
    ratio = job_seconds(sb3, "adapt", "ppo", table) / job_seconds(batched, "adapt", "ppo", table)
    assert ratio == pytest.approx(table.batched_speedup(15)) and ratio > 20
    assert table.batched_speedup(1) < table.batched_speedup(5) < table.batched_speedup(15)
    # RL²'s RecurrentPPO and DPT's deployment batch at their own measured speedups
    rl2_ratio = job_seconds(sb3, "adapt", "rl2", table) / job_seconds(batched, "adapt", "rl2", table)
    assert rl2_ratio == pytest.approx(table.batched_speedup(15, recurrent=True)) and 8 < rl2_ratio < ratio
    dpt_ratio = job_seconds(sb3, "adapt", "dpt", table) / job_seconds(batched, "adapt", "dpt", table)
    assert dpt_ratio == pytest.approx(table.batched_speedup(15, dpt=True)) and 2 < dpt_ratio < rl2_ratio


def test_batched_rl2_runs_through_the_runner(tmp_path, monkeypatch):
    """RL² adaptation on the batched RecurrentPPO: every run written, the same bytes alone as in the batch."""
    from conftest import register_method

    import cfb_sb3.experiments.methods as methods_module

    # RL²'s adaptation from a random initialisation (no meta-training to wait for)
    register_method(
        monkeypatch,
        methods_module.Method("rl2_scratch", "RL² (scratch)", None, methods_module.adapt_rl2, methods_module.adapt_rl2_batch),
    )
    spec = _spec(methods=("rl2_scratch",), target_tasks=(0, 1), seeds=(0,), adaptation_iterations=2)
    out = tmp_path / "rl2"
    ExperimentRunner(spec, out, progress=False).run()
    runs = sorted(p for p in (out / "runs").glob("rl2_scratch__task*__seed0.csv"))
    assert [p.name for p in runs] == ["rl2_scratch__task0__seed0.csv", "rl2_scratch__task1__seed0.csv"]
    frame = pd.read_csv(runs[1])
    assert frame["iteration"].tolist() == [1, 2] and set(frame["method"]) == {"rl2_scratch"}
    first = runs[1].read_bytes()
    runs[1].unlink()
    ExperimentRunner(spec, out, progress=False).run()
    assert runs[1].read_bytes() == first
