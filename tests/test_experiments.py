"""The experiment runner: files, determinism, crash-safety and resumption."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from cfb_sb3.experiments import methods as methods_module
from conftest import register_method
from cfb_sb3.experiments.io import atomic_write_text
from cfb_sb3.experiments.runner import CURVE_COLUMNS, ExperimentRunner
from cfb_sb3.experiments.spec import ExperimentSpec, load_spec

TINY = dict(
    env_id="WindyPickUpKey-v0",
    target_tasks=(0,),
    seeds=(0,),
    meta_iterations=1,
    adaptation_iterations=2,
    n_demo_episodes=100,
    n_workers=1,
)


def tiny(name: str = "tiny", **kw) -> ExperimentSpec:
    return ExperimentSpec(name=name, **{**TINY, **kw})


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> tuple[ExperimentSpec, Path]:
    fast_rl2 = {"n_epochs": 1, "batch_size": 128}
    spec = tiny(
        methods=tuple(methods_module.METHODS),
        method_kwargs={
            name: kw
            for rl2 in ("rl2", "causal_rl2")
            for name, kw in ((rl2, fast_rl2), (f"{rl2}_adaptation", {"ppo_kwargs": fast_rl2}))
        },
    )
    out = tmp_path_factory.mktemp("exp") / "a"
    ExperimentRunner(spec, out, progress=False).run()
    return spec, out


def test_runner_writes_runs_summary_plot_and_manifest(finished) -> None:
    spec, out = finished
    for m in spec.methods:
        curve = pd.read_csv(out / "runs" / f"{m}__task0__seed0.csv")
        assert list(curve.columns) == CURVE_COLUMNS
        assert len(curve) == spec.adaptation_iterations
        assert (curve["method"] == m).all() and (curve["timesteps"].diff().dropna() == 512).all()
    summary = pd.read_csv(out / "summary.csv")
    assert list(summary.loc[summary["kind"] == "method", "method"]) == list(spec.methods)
    pairs = summary.loc[summary["kind"] == "paired difference", "method"]
    assert "causal_pretrained_ppo - pretrained_ppo" in set(pairs) and "oracle_maml - causal_maml" in set(pairs)
    assert (summary["mean_return_lo"] <= summary["mean_return"] + 1e-12).all()
    assert (out / "learning_curves.png").stat().st_size > 10_000
    manifest = (out / "manifest.json").read_text()
    assert '"commit"' in manifest and '"stable-baselines3"' in manifest
    assert (out / "models" / "causal_maml__seed0.zip").exists()
    assert not (out / "failures.json").exists()


def test_same_seed_same_csv_bit_for_bit(finished, tmp_path) -> None:
    """Three of the grid's methods again, on their own: the same bytes (a run does not depend on the grid's other
    methods; every method's bytes against committed ones: tests/test_golden.py)."""
    spec, out = finished
    spec = spec.replace(methods=("ppo", "causal_pretrained_ppo", "causal_maml"))
    ExperimentRunner(spec, tmp_path / "b", progress=False).run()
    for m in spec.methods:
        name = f"{m}__task0__seed0.csv"
        assert (out / "runs" / name).read_bytes() == (tmp_path / "b" / "runs" / name).read_bytes(), m


def test_rerun_skips_finished_runs(finished) -> None:
    spec, out = finished
    runner = ExperimentRunner(spec, out, progress=False)
    assert runner.meta_jobs() == [] and runner.adapt_jobs() == []


def test_a_crashed_run_is_recorded_and_the_others_finish(tmp_path, monkeypatch) -> None:
    def boom(spec, seed, path):
        raise RuntimeError("meta-training exploded")

    broken = methods_module.Method("broken", "Broken", boom, methods_module.METHODS["ppo"].adapt_fn)
    register_method(monkeypatch, broken)
    spec = tiny(methods=("ppo", "broken"))
    out = tmp_path / "c"
    # a good result from an earlier run must survive
    atomic_write_text(out / "runs" / "keep.txt", "earlier")
    ExperimentRunner(spec, out, progress=False).run()
    assert (out / "runs" / "ppo__task0__seed0.csv").exists()
    assert not (out / "runs" / "broken__task0__seed0.csv").exists()
    assert "meta-training exploded" in (out / "failures.json").read_text()
    assert (out / "runs" / "keep.txt").read_text() == "earlier"


def test_spec_file_and_bad_specs() -> None:
    spec = load_spec("pick-up-key")
    assert spec.env_id == "WindyPickUpKey-v0" and "causal_maml" in spec.methods
    paper = load_spec("pick-up-key-paper")
    assert paper.meta_iterations == 300 and paper.adaptation_iterations == 4000 and len(paper.target_tasks) == 5
    with pytest.raises(ValueError, match="nope"):
        load_spec("nope")
    with pytest.raises(ValueError, match="telepathy"):
        tiny(methods=("telepathy",))
    with pytest.raises(ValueError, match="adaptation_iterations"):
        tiny(adaptation_iterations=0)
    with pytest.raises(ValueError, match="Windy"):
        tiny(env_id="CartPole-v1")
    with pytest.raises(ValueError, match="passage_cost"):
        tiny(passage_cost=0.5)
    assert tiny().env_kwargs() == {"confounding": "strong"}  # the default stays implicit
    assert tiny(passage_cost=2).env_kwargs() == {"confounding": "strong", "passage_cost": 2.0}
    assert load_spec("pick-up-key-passage-cost-1").passage_cost == 1.0
    # Fig. 8's grids: the weak worlds with the weak-confounding bounds, at the figures' scale
    for family in ("pick-up-key", "go-to-door", "go-to-goal"):
        weak = load_spec(f"{family}-weak-fig")
        assert (weak.confounding, weak.bounds, weak.alpha, weak.beta) == ("weak", "weak", 0.98, 0.91)
        assert len(weak.target_tasks) * len(weak.seeds) >= 10 and weak.adaptation_iterations >= 300
        # the paper's Fig. 8 pair, at the MAML budget of the strong-confounding -fig grids it compares with
        assert {"maml", "causal_maml", "pretrained_ppo", "causal_pretrained_ppo"} <= set(weak.methods)
        strong = load_spec(f"{family}-fig")
        for m in ("maml", "causal_maml"):
            assert weak.method_kwargs[m]["n_iterations"] == strong.method_kwargs[m]["n_iterations"] == 3000


def test_cli_reports_bad_experiment(capsys) -> None:
    from cfb_sb3.cli import main

    assert main(["experiment", "no-such-experiment"]) == 2
    assert "no-such-experiment" in capsys.readouterr().err


def test_two_workers_give_the_same_bytes(finished, tmp_path) -> None:
    spec, out = finished
    two = spec.replace(methods=("ppo", "causal_maml"), n_workers=2)
    ExperimentRunner(two, tmp_path / "w2", progress=False).run()
    for m in two.methods:
        name = f"{m}__task0__seed0.csv"
        assert (out / "runs" / name).read_bytes() == (tmp_path / "w2" / "runs" / name).read_bytes(), m


def test_a_crashed_adaptation_run_is_recorded(tmp_path, monkeypatch) -> None:
    def boom(spec, init, task, seed, method):
        raise RuntimeError(f"adaptation exploded on task {task}")

    broken = methods_module.Method("broken", "Broken", None, boom)
    register_method(monkeypatch, broken)
    spec = tiny(methods=("broken", "ppo"))
    out = tmp_path / "d"
    ExperimentRunner(spec, out, progress=False).run()
    assert (out / "runs" / "ppo__task0__seed0.csv").exists()
    assert "adaptation exploded on task 0" in (out / "failures.json").read_text()
    assert list(pd.read_csv(out / "summary.csv")["method"]) == ["ppo"]


def test_an_interrupted_grid_keeps_finished_runs_and_resumes(tmp_path, monkeypatch) -> None:
    calls: list[int] = []
    real = methods_module.METHODS["ppo"].adapt_fn

    def interrupt_second(spec, init, task, seed, method):
        calls.append(task)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(spec, init, task, seed, method)

    register_method(monkeypatch, methods_module.Method("flaky", "Flaky", None, interrupt_second))
    spec = tiny(methods=("flaky",), target_tasks=(0, 1))
    out = tmp_path / "e"
    with pytest.raises(KeyboardInterrupt):
        ExperimentRunner(spec, out, progress=False).run()
    first = out / "runs" / "flaky__task0__seed0.csv"
    assert first.exists() and not (out / "runs" / "flaky__task1__seed0.csv").exists()
    assert list(pd.read_csv(out / "summary.csv")["n_runs"]) == [1]  # the summary of what finished is written
    assert (out / "learning_curves.png").exists()
    before = first.read_bytes()
    runner = ExperimentRunner(spec, out, progress=False)
    assert [j.task for j in runner.adapt_jobs()] == [1]  # the finished run is skipped
    runner.run()
    assert first.read_bytes() == before and (out / "runs" / "flaky__task1__seed0.csv").exists()


def test_a_results_folder_refuses_a_different_spec(finished) -> None:
    spec, out = finished
    with pytest.raises(ValueError, match="adaptation_iterations"):
        ExperimentRunner(spec.replace(adaptation_iterations=3), out, progress=False).run()
    ExperimentRunner(spec.replace(n_workers=2), out, progress=False).run()  # the worker count may change
    # the grid's extent may change too: a subset of methods, more tasks or seeds resume the folder
    part = ExperimentRunner(spec.replace(methods=("ppo",)), out, progress=False)
    part.run()
    assert part.ran == [] and len(part.kept) == 1
    ExperimentRunner(spec, out, progress=False).run()  # the whole grid again: its summary back
    # a method's settings may change before its first run, not after
    with pytest.raises(ValueError, match="method_kwargs"):
        ExperimentRunner(spec.replace(method_kwargs={**spec.method_kwargs, "ppo": {"n_epochs": 3}}), out, progress=False).run()


def test_the_settings_of_a_method_that_has_not_run_may_change(tmp_path) -> None:
    spec = tiny(methods=("ppo",), method_kwargs={"maml": {"n_iterations": 3}})
    out = tmp_path / "g"
    ExperimentRunner(spec, out, progress=False).run()
    later = spec.replace(method_kwargs={"maml": {"n_iterations": 30}}, methods=("ppo", "maml"))
    runner = ExperimentRunner(later, out, progress=False)
    runner._check_folder()  # maml has no model or run here yet: its settings may still change
    with pytest.raises(ValueError, match="method_kwargs"):
        ExperimentRunner(later.replace(method_kwargs={"ppo_adaptation": {"ppo_kwargs": {"n_epochs": 2}}}), out).run()
