"""The speed probe and the machine-scaled ``--dry-run`` estimate (issue 8: estimates within a factor 1.5)."""

from __future__ import annotations

import math
from pathlib import Path
from types import ModuleType

import pytest
import torch as th
import yaml

from cfb_sb3.cli import main
from conftest import load_bench
from cfb_sb3.experiments.costs import CostTable, format_dry_run, job_seconds
from cfb_sb3.experiments.jobs import Job, PlannedJob
from cfb_sb3.experiments.spec import ExperimentSpec
from cfb_sb3.experiments.speed import probe_seconds

#: the committed cost table
COSTS = Path(__file__).resolve().parents[1] / "cfb_sb3" / "experiments" / "costs.yml"
SPEC = ExperimentSpec(
    name="grid", env_id="WindyPickUpKey-v0", methods=("ppo", "maml"), target_tasks=(0, 1, 2, 3, 4), seeds=tuple(range(10))
)
PLANNED = [PlannedJob(Job("meta", "maml", s), "to run") for s in SPEC.seeds] + [
    PlannedJob(Job("adapt", m, s, t), "to run") for m in SPEC.methods for s in SPEC.seeds for t in SPEC.target_tasks
]


def _bench() -> ModuleType:
    return load_bench("measure_costs")


def _total_core_h(text: str) -> float:
    row = next(line.split() for line in text.splitlines() if line.split()[:1] == ["total"])
    return float(row[-2])


def test_the_probe_times_a_ppo_iteration_and_leaves_torch_as_it_was() -> None:
    threads, validate = th.get_num_threads(), th.distributions.Distribution._validate_args
    seconds = probe_seconds(repeats=1)
    assert math.isfinite(seconds) and 0 < seconds < 60
    assert th.get_num_threads() == threads and th.distributions.Distribution._validate_args == validate
    with pytest.raises(ValueError, match="repeats must be at least 1, got 0"):
        probe_seconds(repeats=0)


def test_a_scaled_table_multiplies_every_job_and_rejects_a_bad_factor() -> None:
    table = CostTable.load()
    doubled = table.scaled(2.0)
    for kind, method in (("meta", "maml"), ("adapt", "maml"), ("adapt", "ppo")):
        assert job_seconds(SPEC, kind, method, doubled) == pytest.approx(2 * job_seconds(SPEC, kind, method, table))
    assert doubled.conditions == table.conditions and doubled.wall_ratio == pytest.approx(table.wall_ratio)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="a speed factor must be a positive number"):
            table.scaled(bad)


def test_the_dry_run_scales_by_the_probe_here_over_the_tables(tmp_path) -> None:
    table = CostTable.load()
    assert table.speed_probe_s is not None, "the shipped table carries its speed probe"
    plain = format_dry_run(SPEC, tmp_path, PLANNED, table)
    assert "no speed probe run here" in plain
    slower = format_dry_run(SPEC, tmp_path, PLANNED, table, probe_here_s=3 * table.speed_probe_s)
    assert "scaled by 3.00: the speed probe took" in slower
    assert _total_core_h(slower) == pytest.approx(3 * _total_core_h(plain), rel=0.01)  # the printed hours are rounded
    bare = CostTable(table.rows, {k: v for k, v in table.conditions.items() if k != "speed_probe"}, "bare")
    text = format_dry_run(SPEC, tmp_path, PLANNED, bare, probe_here_s=1.0)
    assert "the table records no speed probe" in text and _total_core_h(text) == _total_core_h(plain)


def test_the_cli_runs_the_probe_unless_told_not_to(tmp_path, capsys) -> None:
    spec_file = tmp_path / "experiments.yml"
    spec_file.write_text(
        yaml.safe_dump({"grid": {"env_id": "WindyPickUpKey-v0", "methods": ["ppo"], "target_tasks": [0], "seeds": [0]}})
    )
    argv = ["experiment", "grid", "--conf-file", str(spec_file), "--out", str(tmp_path / "out"), "--dry-run"]
    assert main(argv) == 0
    assert "scaled by" in capsys.readouterr().out
    assert main([*argv, "--no-speed-probe"]) == 0
    assert "no speed probe run here" in capsys.readouterr().out


def test_transfer_gives_an_old_table_the_probe_its_rows_imply() -> None:
    bench = _bench()
    table = {
        "conditions": {"measured": "then"},
        "costs": [
            {"method": "ppo", "meta_kwargs": {}, "adapt_kwargs": {}, "adapt_iteration_s": 0.3},
            {
                "method": "maml",
                "meta_kwargs": {"n_envs": 1},
                "adapt_kwargs": {},
                "meta_iteration_s": 0.2,
                "adapt_iteration_s": 0.4,
            },
        ],
    }
    here = [  # this machine: ppo 3x, maml meta 4x and adaptation 2x slower; median ratio 3
        {"method": "ppo", "meta_kwargs": {}, "adapt_kwargs": {}, "adapt_iteration_s": 0.9},
        {
            "method": "maml",
            "meta_kwargs": {"n_envs": 1},
            "adapt_kwargs": {},
            "meta_iteration_s": 0.8,
            "adapt_iteration_s": 0.8,
        },
    ]
    probe = bench.transferred_probe(table, here, probe_here=1.5)
    assert probe["transferred"]["median_ratio"] == pytest.approx(3.0)
    assert probe["cpu_s"] == pytest.approx(0.5)
    other_setting = [{**here[1], "meta_kwargs": {"n_envs": 4}}]
    with pytest.raises(ValueError, match="none of the measured rows matches"):
        bench.transferred_probe(table, other_setting, probe_here=1.5)


def test_update_puts_new_rows_into_the_tables_units() -> None:
    bench = _bench()
    row = {"method": "ppo", "meta_kwargs": {}, "adapt_kwargs": {}, "meta_setup_s": None, "meta_iteration_s": None,
           "adapt_setup_s": 0.2, "adapt_iteration_s": 0.9, "adapt_iteration_s_repeats": [0.9, 1.2],
           "adapt_wall_iteration_s": 1.5}  # fmt: skip
    scaled = bench.rescale(row, 1 / 3)
    assert scaled["adapt_iteration_s"] == pytest.approx(0.3) and scaled["adapt_setup_s"] == pytest.approx(0.0667, abs=1e-4)
    assert scaled["adapt_iteration_s_repeats"] == pytest.approx([0.3, 0.4]) and scaled["meta_iteration_s"] is None
    assert scaled["adapt_wall_iteration_s"] == pytest.approx(0.5) and row["adapt_iteration_s"] == 0.9


def test_update_keeps_the_tables_other_sections() -> None:
    """``--update`` replaces rows; the batched engine's measured speedups (and any other section) stay."""
    bench = _bench()
    old = {
        "conditions": {"measured": "then"},
        "batched": {"speedup_by_batch_size": {1: 4.9, 15: 30.6}, "about": "why"},
        "costs": [{"method": "ppo", "meta_kwargs": {}, "adapt_kwargs": {}, "adapt_iteration_s": 1.0}],
    }
    row = {"method": "ppo", "meta_kwargs": {}, "adapt_kwargs": {}, "adapt_iteration_s": 0.5}
    merged = bench.merge(old, {"measured": "now"}, [row])
    assert merged["batched"] == old["batched"] and list(merged) == ["conditions", "batched", "costs"]
    assert [r["adapt_iteration_s"] for r in merged["costs"]] == [0.5]
    assert merged["conditions"]["updates"] == [{"measured": "now"}]
    # the committed table round-trips through the dump the bench writes
    table = yaml.safe_load(COSTS.read_text())
    assert yaml.safe_load(yaml.safe_dump(table, sort_keys=False))["batched"] == table["batched"]
