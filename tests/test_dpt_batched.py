"""DPT deployed in batches: K runs in lockstep give each run the curve it has alone and under ``dpt_adapt``."""

from __future__ import annotations

import pandas as pd
import pytest
import torch as th

from cfb_sb3.dpt import DPT, dpt_adapt
from cfb_sb3.dpt import batched_deployment
from cfb_sb3.dpt.batched_deployment import batching_keeps_bits, dpt_adapt_batch
from cfb_sb3.experiments.jobs import Batch
from cfb_sb3.experiments.runner import ExperimentRunner
from cfb_sb3.experiments.spec import ExperimentSpec

ENV = "WindyPickUpKey-v0"
#: every column of a curve but the one that measures time
ROW = [
    "method",
    "env_id",
    "task",
    "seed",
    "iteration",
    "timesteps",
    "ep_rew_mean",
    "ep_len_mean",
    "success_rate",
    "n_episodes",
]


@pytest.fixture(autouse=True)
def _one_thread():
    old = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(old)


@pytest.fixture(scope="module")
def models() -> list[DPT]:
    """Two tiny DPTs on Pick-Up-Key (125 observation features, 5 actions).  24 context slots: the ring wraps within
    128 steps, and the products over the full context (25 rows per copy) are batched over runs, the last layer's
    (a row per copy) multiplied run by run."""
    return [DPT(125, 5, context_len=24, d_model=16, n_heads=2, seed=s) for s in (0, 1)]


#: the settings compared: sampled and greedy actions; several copies per run restarting in one step
#: (``max_steps=4``: copies started together are cut together), which TabularVecEnv serves in copy order
SETTINGS = [
    pytest.param(dict(), id="sampled"),
    pytest.param(dict(greedy=True), id="greedy"),
    pytest.param(dict(n_envs=3, env_kwargs={"max_steps": 4}), id="3-copies-restarting-together"),
    pytest.param(dict(n_envs=2), id="2-copies"),
]


@pytest.mark.parametrize("settings", SETTINGS)
def test_a_batch_gives_each_run_its_dpt_adapt_curve(models: list[DPT], settings: dict) -> None:
    """Three runs (two share a model) in one batch, each alone, and dpt_adapt: the same rows but wall_time."""
    a, b = models
    kw = dict(n_iterations=2, n_steps=64, **settings)
    runs = [(a, 0, 3), (b, 1, 4), (a, 2, 5)]
    batch = dpt_adapt_batch(
        [m for m, _, _ in runs], ENV, [t for _, t, _ in runs], [s for _, _, s in runs], methods=["x"] * 3, **kw
    )
    assert len(batch) == 3
    for (model, task, seed), curve in zip(runs, batch, strict=True):
        alone = dpt_adapt_batch([model], ENV, [task], [seed], methods=["x"], **kw)[0]
        reference = dpt_adapt(model, ENV, task, seed=seed, method="x", **kw)
        assert list(curve.columns) == list(reference.columns) and (curve.dtypes == reference.dtypes).all()
        pd.testing.assert_frame_equal(curve[ROW], alone[ROW])
        pd.testing.assert_frame_equal(curve[ROW], reference[ROW])
        assert (curve["task"] == task).all() and (curve["seed"] == seed).all()
    # episodes end and the runs differ from each other: the comparison is not between constant curves
    assert sum(int(c["n_episodes"].sum()) for c in batch) > 0
    assert not batch[0][ROW[4:]].equals(batch[1][ROW[4:]])


def test_the_start_up_check_of_the_blas_and_its_fallback(models: list[DPT], monkeypatch) -> None:
    """The batch checks that batched products keep each run's bits (they do with this machine's MKL); where a BLAS
    does not, it warns and multiplies every run alone, and the curves are still dpt_adapt's."""
    assert batching_keeps_bits(models[0], 3) and batching_keeps_bits(models[0], 2, rows=200)
    kw = dict(n_iterations=1, n_steps=64)
    runs = ([models[0]] * 3, ENV, [0, 1, 2], [3, 4, 5])
    batched = dpt_adapt_batch(*runs, **kw)
    calls = []

    def rounding_differs(model: DPT, n_runs: int, rows: int | None = None) -> bool:
        calls.append(n_runs)
        return False

    monkeypatch.setattr(batched_deployment, "batching_keeps_bits", rounding_differs)
    with pytest.warns(RuntimeWarning, match="multiplies every run alone"):
        alone = dpt_adapt_batch(*runs, **kw)
    assert calls == [3]
    for x, y in zip(batched, alone, strict=True):
        pd.testing.assert_frame_equal(x[ROW], y[ROW])
    reference = dpt_adapt(models[0], ENV, 1, seed=4, **kw)
    pd.testing.assert_frame_equal(alone[1][ROW], reference[ROW])


def test_the_restarts_follow_tabular_vec_env_copy_order(models: list[DPT]) -> None:
    """With max_steps=4 every copy of a run ends at every fourth step: most restarts are second or third in their step."""
    curve = dpt_adapt_batch([models[0]], ENV, [0], [0], n_iterations=1, n_steps=64, n_envs=3, env_kwargs={"max_steps": 4})[0]
    assert curve["n_episodes"].item() >= 3 * 64 // 4
    assert curve["ep_len_mean"].item() <= 4


def test_saved_models_are_read_once_per_path_and_give_the_same_curves(models: list[DPT], tmp_path) -> None:
    paths = []
    for i, model in enumerate(models):
        model.save(tmp_path / f"m{i}.zip")
        paths.append(tmp_path / f"m{i}.zip")
    kw = dict(n_iterations=1, n_steps=64)
    from_files = dpt_adapt_batch([str(paths[0]), paths[1], paths[0]], ENV, [0, 1, 2], [3, 4, 5], **kw)
    in_memory = dpt_adapt_batch([models[0], models[1], models[0]], ENV, [0, 1, 2], [3, 4, 5], **kw)
    for x, y in zip(from_files, in_memory, strict=True):
        pd.testing.assert_frame_equal(x[ROW], y[ROW])
    assert (from_files[0]["method"] == "dpt").all()  # dpt_adapt's default label


def test_the_arguments_are_checked(models: list[DPT]) -> None:
    model = models[0]
    with pytest.raises(ValueError, match="one length"):
        dpt_adapt_batch([model, model], ENV, [0], [0], n_iterations=1, n_steps=4)
    with pytest.raises(ValueError, match="must be a list"):
        dpt_adapt_batch(model, ENV, [0], [0], n_iterations=1, n_steps=4)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="non-negative int"):
        dpt_adapt_batch([model], ENV, [0], [-1], n_iterations=1, n_steps=4)
    with pytest.raises(ValueError, match="one label per run"):
        dpt_adapt_batch([model], ENV, [0], [0], methods=["a", "b"], n_iterations=1, n_steps=4)
    with pytest.raises(ValueError, match="run 1: a model must be a DPT"):
        dpt_adapt_batch([model, 3], ENV, [0, 0], [0, 0], n_iterations=1, n_steps=4)  # type: ignore[list-item]
    with pytest.raises(ValueError, match=r"run 1: .* the DPT expects obs_dim=7"):
        dpt_adapt_batch([model, DPT(7, 5, context_len=4, d_model=16)], ENV, [0, 0], [0, 0], n_iterations=1, n_steps=4)
    with pytest.raises(ValueError, match="unknown domain"):
        dpt_adapt_batch([model], ENV, [0], [0], domain="test", n_iterations=1, n_steps=4)


# ---------------------------------------------------------------------- the runner's batched engine
def _spec(**changes) -> ExperimentSpec:
    base = dict(
        name="dpt-engine-test",
        env_id=ENV,
        methods=("oracle_dpt",),
        target_tasks=(0, 1),
        seeds=(0, 1),
        meta_iterations=2,
        adaptation_iterations=2,
        n_steps=64,
        n_workers=1,
        engine="batched",
        method_kwargs={"oracle_dpt": {"batch_size": 8, "context_len": 4, "d_model": 16}},
    )
    return ExperimentSpec(**{**base, **changes})


def test_batched_dpt_runs_through_the_runner_resume_and_match_the_sb3_engine(tmp_path) -> None:
    """The grid's DPT runs go in one batch (two models: seeds 0 and 1), every run is written, a lost run redone
    alone gives the bytes it had in the batch, and every run has the bytes of the one-run-per-job engine."""
    runner = ExperimentRunner(_spec(), tmp_path / "batched", progress=False)
    units = runner._units(runner.all_adapt_jobs())
    assert [type(u) for u in units] == [Batch] and len(units[0].jobs) == 4  # type: ignore[union-attr]
    runner.run()
    runs = sorted(p for p in (tmp_path / "batched" / "runs").glob("oracle_dpt__task*__seed*.csv") if ".timing" not in p.name)
    assert [p.name for p in runs] == [f"oracle_dpt__task{t}__seed{s}.csv" for t in (0, 1) for s in (0, 1)]
    first = {p.name: p.read_bytes() for p in runs}
    frame = pd.read_csv(runs[0])
    assert frame["iteration"].tolist() == [1, 2] and set(frame["method"]) == {"oracle_dpt"}
    lost = runs[3]
    lost.unlink()
    again = ExperimentRunner(_spec(), tmp_path / "batched", progress=False)
    again.run()
    assert [j.key for j in again.ran] == ["oracle_dpt__task1__seed1"]
    assert lost.read_bytes() == first[lost.name]
    ExperimentRunner(_spec(engine="sb3"), tmp_path / "sb3", progress=False).run()
    for name, data in first.items():
        assert (tmp_path / "sb3" / "runs" / name).read_bytes() == data, name


def test_batched_dpt_refuses_overrides_it_does_not_take(tmp_path) -> None:
    from cfb_sb3.experiments.methods import METHODS

    spec = _spec(method_kwargs={"oracle_dpt_adaptation": {"log_interval": 5}})
    with pytest.raises(ValueError, match=r"sets \['log_interval'\], which the batched DPT deployment does not take"):
        METHODS["oracle_dpt"].adapt_many(spec, [(tmp_path / "m.zip", 0, 0)])
    with pytest.raises(ValueError, match="needs a pretrained model"):
        METHODS["oracle_dpt"].adapt_many(_spec(), [(None, 0, 0)])
