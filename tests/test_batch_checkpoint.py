"""Checkpoints of a batch (:mod:`cfb_sb3.batched.checkpoint`): a batch stopped part-way resumes to the same bytes.

A batch is stopped by raising from the checkpoint's ``on_iteration`` hook (one test kills its process with
SIGKILL instead); the rerun resumes from the last checkpoint and must give the curves, and the run CSVs, that an
uninterrupted batch gives, to the byte (``wall_time`` aside: it lives in the ``.timing.csv`` sidecar).
"""

from __future__ import annotations

import io
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch as th

from cfb_sb3.batched import adapt_batch, adapt_rl2_batch
from cfb_sb3.batched.checkpoint import BatchCheckpoint, EngineState, checkpointing, read_header, stable_identity
from cfb_sb3.experiments import execute
from cfb_sb3.experiments import methods as methods_module
from cfb_sb3.experiments.costs import CostTable, format_dry_run
from cfb_sb3.experiments.jobs import Batch, Job
from cfb_sb3.experiments.runner import ExperimentRunner
from cfb_sb3.experiments.spec import ExperimentSpec
from conftest import register_method

ENV_ID = "WindyPickUpKey-v0"
N_ITERATIONS = 6


class Stopped(Exception):
    """Stands for a kill between two iterations."""


def _stop_at(iteration: int) -> Callable[[int], None]:
    def hook(it: int) -> None:
        if it == iteration:
            raise Stopped(f"stopped after iteration {it}")

    return hook


def _ppo(seeds=(3, 4, 5), **kwargs) -> list[pd.DataFrame]:
    # minibatches of 16: the permutations (the minibatch generators) change the update
    tasks = [0, 1, 2][: len(seeds)]
    return adapt_batch(
        [None] * len(seeds), ENV_ID, tasks, list(seeds), N_ITERATIONS, n_steps=64, ppo_kwargs=dict(batch_size=16), **kwargs
    )


def _rl2(seeds=(3, 4), **kwargs) -> list[pd.DataFrame]:
    tasks = [0, 1, 2][: len(seeds)]
    return adapt_rl2_batch(
        [None] * len(seeds), ENV_ID, tasks, list(seeds), N_ITERATIONS, n_steps=64, ppo_kwargs=dict(n_epochs=2), **kwargs
    )


def _dpt_models() -> list:
    """Two small random DPTs (context 8, so that the contexts' rings wrap within the batch), the first shared."""
    from cfb_sb3.dpt import DPT
    from cfb_sb3.windy.tasks import compile_task

    cmdp = compile_task(ENV_ID, 0, domain="target")
    obs_dim = np.asarray(cmdp.obs_table).shape[1]
    small = dict(context_len=8, d_model=16, n_layers=2, n_heads=2)
    return [DPT(obs_dim, cmdp.n_actions, seed=s, **small) for s in (0, 1)]


_DPTS: list = []


def _dpt(seeds=(3, 4, 5), **kwargs) -> list[pd.DataFrame]:
    from cfb_sb3.dpt.batched_deployment import dpt_adapt_batch

    if not _DPTS:
        _DPTS.extend(_dpt_models())
    models = [_DPTS[0], _DPTS[1], _DPTS[0]][: len(seeds)]  # runs 0 and 2 share one forward pass per step
    tasks = [0, 1, 2][: len(seeds)]
    return dpt_adapt_batch(models, ENV_ID, tasks, list(seeds), N_ITERATIONS, n_steps=64, **kwargs)


ENGINES = {"ppo": _ppo, "recurrent_ppo": _rl2, "dpt": _dpt}


def test_a_dpt_checkpoint_is_of_its_models_configuration_too(tmp_path):
    """Two DPTs of one seed and width but another head count have the same weights: the checkpoint of one is not
    the other's (their curves differ)."""
    from cfb_sb3.dpt import DPT
    from cfb_sb3.dpt.batched_deployment import dpt_adapt_batch
    from cfb_sb3.windy.tasks import compile_task

    cmdp = compile_task(ENV_ID, 0, domain="target")
    obs_dim = np.asarray(cmdp.obs_table).shape[1]
    two, four = (DPT(obs_dim, cmdp.n_actions, context_len=8, d_model=16, n_heads=h, seed=0) for h in (2, 4))
    assert all(th.equal(a, b) for a, b in zip(two.state_dict().values(), four.state_dict().values(), strict=True))
    path, lines = tmp_path / "b.ckpt", []
    with pytest.raises(Stopped):
        dpt_adapt_batch(
            [two], ENV_ID, [0], [3], N_ITERATIONS, n_steps=64, checkpoint=_checkpoint(path, lines, on_iteration=_stop_at(3))
        )
    dpt_adapt_batch([four], ENV_ID, [0], [3], N_ITERATIONS, n_steps=64, checkpoint=_checkpoint(path, lines))
    assert len(lines) == 1 and "identity differs in engine.models" in lines[0] and "resumed" not in lines[0]


def _bytes(curve: pd.DataFrame) -> bytes:
    """A curve at full precision (no float format): equal bytes mean equal values."""
    return curve.drop(columns="wall_time").to_csv(index=False).encode()


def _checkpoint(path: Path, lines: list[str], **kwargs) -> BatchCheckpoint:
    options = dict(identity={"grid": "test"}, every_iterations=2, every_seconds=None, name="b", log=lines.append)
    return BatchCheckpoint(path, **{**options, **kwargs})


def _payload(path: Path) -> dict[str, np.ndarray]:
    data = path.read_bytes()
    start = data.index(b"\n", data.index(b"\n") + 1) + 1
    with np.load(io.BytesIO(data[start:]), allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


def _assert_same_state(ours: dict[str, np.ndarray], reference: dict[str, np.ndarray]) -> None:
    """Every saved array bit for bit (weights, Adam, worlds, curves; generators in ``meta``), ``wall_time`` aside."""
    assert sorted(ours) == sorted(reference)
    for key in sorted(set(ours) - {"r/wall_time"}):
        a, b = ours[key], reference[key]
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), key


@pytest.fixture(scope="module")
def uninterrupted() -> dict[str, list[pd.DataFrame]]:
    """Each engine's curves from a batch without a checkpoint."""
    return {name: run() for name, run in ENGINES.items()}


@pytest.fixture(scope="module")
def state_at_4(uninterrupted, tmp_path_factory) -> dict[str, dict[str, np.ndarray]]:
    """Each engine's state at iteration 4 saved by a batch that ran through (and gave the curves of one without)."""
    out = {}
    for name, run in ENGINES.items():
        path = tmp_path_factory.mktemp(name) / "through.ckpt"
        curves = run(checkpoint=_checkpoint(path, []))
        assert [_bytes(c) for c in curves] == [_bytes(c) for c in uninterrupted[name]]  # saving changes nothing
        out[name] = _payload(path)
    return out


@pytest.mark.parametrize("engine", list(ENGINES))
@pytest.mark.parametrize(("stop", "saved"), [(3, 2), (5, 4)])
def test_a_stopped_batch_resumes_from_its_checkpoint_to_the_same_bytes(
    engine, stop, saved, uninterrupted, state_at_4, tmp_path
):
    run, path, lines = ENGINES[engine], tmp_path / "b.ckpt", []
    with pytest.raises(Stopped):
        run(checkpoint=_checkpoint(path, lines, on_iteration=_stop_at(stop)))
    header = read_header(path)
    assert header is not None and header["iteration"] == saved and header["n_iterations"] == N_ITERATIONS
    state = _payload(path)
    steps = state["a/world.inner_t"] if engine == "recurrent_ppo" else state["a/world.steps"]
    assert steps.any()  # saved mid-episode: the resumed episodes go on where they were
    assert state["r/iteration"].tolist() == [list(range(1, saved + 1))] * len(uninterrupted[engine])
    resumed_by = _checkpoint(path, lines)
    with checkpointing(resumed_by):  # the engine takes the enclosing block's checkpoint when given none
        resumed = run()
    assert lines == [f"resumed b at iteration {saved} of {N_ITERATIONS}"]
    for ours, reference in zip(resumed, uninterrupted[engine], strict=True):
        assert _bytes(ours) == _bytes(reference)
        assert ours["wall_time"].is_monotonic_increasing and ours.dtypes.equals(reference.dtypes)
    # the resumed session saved at iteration 4 if it ran it (never at the last iteration): the whole state then is
    # that of the batch that ran through, bit for bit (also what the curves are too coarse to show)
    assert len(resumed_by.save_seconds) == (1 if saved < 4 else 0)
    if saved < 4:
        _assert_same_state(_payload(path), state_at_4[engine])


def test_a_batch_killed_with_sigkill_resumes_to_the_same_bytes(uninterrupted, tmp_path):
    path = tmp_path / "killed.ckpt"
    script = textwrap.dedent(
        f"""
        import os, signal
        from cfb_sb3.batched import adapt_batch
        from cfb_sb3.batched.checkpoint import BatchCheckpoint

        def kill(it):
            if it == 3:
                os.kill(os.getpid(), signal.SIGKILL)

        checkpoint = BatchCheckpoint({str(path)!r}, {{"grid": "test"}}, every_iterations=2, on_iteration=kill)
        runs = ([None] * 3, {ENV_ID!r}, [0, 1, 2], [3, 4, 5], {N_ITERATIONS})
        adapt_batch(*runs, n_steps=64, ppo_kwargs=dict(batch_size=16), checkpoint=checkpoint)
        """
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == -9, done.stderr[-2000:]
    assert (read_header(path) or {}).get("iteration") == 2
    assert not list(tmp_path.glob(".*.tmp"))  # the kill came after the save, which left no temporary file
    lines: list[str] = []
    resumed = _ppo(checkpoint=_checkpoint(path, lines))
    assert lines == [f"resumed b at iteration 2 of {N_ITERATIONS}"]
    assert [_bytes(c) for c in resumed] == [_bytes(c) for c in uninterrupted["ppo"]]


def _damage(kind: str, path: Path) -> None:
    data = bytearray(path.read_bytes())
    if kind == "flipped byte":
        data[-100] ^= 0xFF
    elif kind == "truncated":
        data = data[: len(data) // 2]
    else:
        data = bytearray(b"not a checkpoint\n")
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (dict(identity={"grid": "other"}), "it is of another batch (its identity differs in grid)"),
        (dict(seeds=(3, 4, 6)), "it is of another batch (its identity differs in engine.labels, engine.seeds)"),
        ("flipped byte", "its content does not match the digest in its header"),
        ("truncated", "its content does not match the digest in its header"),
        ("garbage", "not a batch checkpoint"),
    ],
)
def test_a_checkpoint_that_does_not_match_is_ignored_with_a_message(change, reason, uninterrupted, tmp_path):
    path, lines = tmp_path / "b.ckpt", []
    with pytest.raises(Stopped):
        _ppo(checkpoint=_checkpoint(path, lines, on_iteration=_stop_at(3)))
    seeds = (3, 4, 5)
    if isinstance(change, str):
        _damage(change, path)
        checkpoint = _checkpoint(path, lines)
    else:
        seeds = change.get("seeds", seeds)
        checkpoint = _checkpoint(path, lines, identity=change.get("identity", {"grid": "test"}))
    curves = _ppo(seeds=seeds, checkpoint=checkpoint)
    assert len(lines) == 1 and lines[0].startswith(f"ignored checkpoint {path}: {reason}")
    assert lines[0].endswith("; b starts at iteration 1")
    if seeds == (3, 4, 5):  # started afresh: the bytes of a batch that never had a checkpoint
        assert [_bytes(c) for c in curves] == [_bytes(c) for c in uninterrupted["ppo"]]
    assert (read_header(path) or {}).get("iteration") == 4  # overwritten by this batch's own saves


def _linear(start: float) -> Callable[[float], float]:
    """A schedule made anew at every call: a new object (another address) with the same code and closure."""
    return lambda progress_remaining: start * progress_remaining


def test_a_schedule_is_identified_by_what_it_computes():
    from stable_baselines3.common.utils import LinearSchedule

    assert stable_identity(_linear(3e-4)) == stable_identity(_linear(3e-4)) != stable_identity(_linear(1e-4))
    assert stable_identity(_linear(3e-4)) != stable_identity(lambda progress_remaining: 3e-4 * progress_remaining)
    assert stable_identity(LinearSchedule(3e-4, 0.0, 1.0)) == "LinearSchedule(start=0.0003, end=0.0, end_fraction=1.0)"
    assert "0x" not in str(stable_identity({"lr": _linear(3e-4), "clip": (0.2, None)}))


def test_a_batch_with_a_schedule_resumes_when_the_schedule_is_made_again(tmp_path):
    # a rerun (another process) makes its schedule anew: the checkpoint must still be this batch's
    def run(lr: Callable[[float], float], checkpoint: BatchCheckpoint | None = None) -> list[pd.DataFrame]:
        kwargs = dict(batch_size=16, learning_rate=lr, clip_range=_linear(0.2))
        return adapt_batch(
            [None] * 2, ENV_ID, [0, 1], [3, 4], N_ITERATIONS, n_steps=64, ppo_kwargs=kwargs, checkpoint=checkpoint
        )

    reference = [_bytes(c) for c in run(_linear(1e-3))]
    path, lines = tmp_path / "s.ckpt", []
    with pytest.raises(Stopped):
        run(_linear(1e-3), _checkpoint(path, lines, on_iteration=_stop_at(3)))
    assert [_bytes(c) for c in run(_linear(1e-3), _checkpoint(path, lines))] == reference
    assert lines == [f"resumed b at iteration 2 of {N_ITERATIONS}"]
    lines.clear()
    run(_linear(5e-4), _checkpoint(path, lines))  # another schedule: not this batch's checkpoint
    assert len(lines) == 1 and lines[0].startswith(f"ignored checkpoint {path}:") and "config.learning_rate" in lines[0]


def test_saves_by_time_and_settings_are_checked(tmp_path):
    checkpoint = BatchCheckpoint(tmp_path / "t.ckpt", every_iterations=None, every_seconds=1e-9, log=lambda _: None)
    _ppo(seeds=(3,), checkpoint=checkpoint)
    assert len(checkpoint.save_seconds) == N_ITERATIONS - 1  # every iteration but the last
    assert 0 < checkpoint.size == checkpoint.path.stat().st_size
    with pytest.raises(ValueError, match="serves one batch"):
        _ppo(seeds=(3,), checkpoint=checkpoint)
    for bad in (dict(every_iterations=0), dict(every_iterations=2.5), dict(every_seconds=-1.0)):
        with pytest.raises(ValueError, match="must be a positive"):
            BatchCheckpoint(tmp_path / "x.ckpt", **bad)  # type: ignore[arg-type]


def test_checkpoint_interval_reads_the_environment():
    assert execute.checkpoint_interval({}) == (250, 600.0)
    every, seconds = execute.CHECKPOINT_ENV
    assert execute.checkpoint_interval({every: "10", seconds: "0"}) == (10, None)
    assert execute.checkpoint_interval({every: "0", seconds: "30.5"}) == (None, 30.5)
    with pytest.raises(ValueError, match=r"CFB_CHECKPOINT_EVERY must be an integer >= 0 .* got 'ten'"):
        execute.checkpoint_interval({every: "ten"})
    with pytest.raises(ValueError, match=r"CFB_CHECKPOINT_SECONDS must be a number >= 0 .* got '-5'"):
        execute.checkpoint_interval({seconds: "-5"})


def test_a_batch_checkpoint_path_fits_a_file_name():
    small = Batch((Job("adapt", "ppo", 0, 0), Job("adapt", "ppo", 1, 2)))
    assert small.checkpoint_relpath == "checkpoints/ppo__batch__t0s0+t2s1.ckpt"
    big = Batch(tuple(Job("adapt", "causal_maml", s, t) for s in range(10) for t in range(5)))
    name = Path(big.checkpoint_relpath).name
    assert name.startswith("causal_maml__batch__") and len(name) < 60
    other = Batch(big.jobs[:-1])
    assert other.checkpoint_relpath != big.checkpoint_relpath


# ---------------------------------------------------------------------- the runner
def _spec(method: str) -> ExperimentSpec:
    kwargs: dict = {f"{method}_adaptation": {"ppo_kwargs": {"n_epochs": 2}}} if method != "ppo" else {}
    if method == "dpt":  # a tiny DPT, pretrained in two steps: its deployment is what is checkpointed
        kwargs = {"dpt": {"n_iterations": 2, "batch_size": 4, "context_len": 8, "d_model": 16, "models_per_batch": 2}}
    return ExperimentSpec(
        name="checkpoint-test",
        env_id=ENV_ID,
        methods=(method,),
        target_tasks=(0, 1),
        seeds=(0,),
        meta_iterations=1,
        adaptation_iterations=N_ITERATIONS,
        n_steps=64,
        n_workers=1,
        engine="batched",
        method_kwargs=kwargs,
    )


def _run_csvs(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((folder / "runs").glob("*.csv")) if not p.name.endswith(".timing.csv")}


def _stop_the_runners_batches(monkeypatch, at: int = 3) -> Callable[[], None]:
    """Make the runner's batches save every 2 iterations and stop after iteration ``at``; return what undoes it."""
    monkeypatch.setenv("CFB_CHECKPOINT_EVERY", "2")
    real = execute._batch_checkpoint

    def stopping(*args):
        checkpoint = real(*args)
        checkpoint.on_iteration = _stop_at(at)
        return checkpoint

    monkeypatch.setattr(execute, "_batch_checkpoint", stopping)
    return lambda: monkeypatch.setattr(execute, "_batch_checkpoint", real)


def _leave_checkpoint(path: Path, identity: dict, iteration: int = 2) -> None:
    """A checkpoint file as a batch leaves it, with ``identity`` and ``iteration`` in its header (and no state)."""
    empty = EngineState(0, 0.0, {}, {}, [[]], [{}])
    checkpoint = BatchCheckpoint(path, identity, log=lambda _: None)
    checkpoint.start({}, empty, N_ITERATIONS)
    checkpoint.save(EngineState(iteration, 0.0, {}, {}, [[]], [{}]))


@pytest.mark.parametrize("method", ["ppo", "rl2_scratch", "dpt"])
def test_a_grid_stopped_mid_batch_resumes_to_the_same_run_csvs(method, tmp_path, monkeypatch, capsys):
    if method == "rl2_scratch":  # RL²'s adaptation (batched RecurrentPPO) from sb3-contrib's random initialisation
        rl2 = methods_module.Method(
            method, "RL² from scratch", None, methods_module.adapt_rl2, methods_module.adapt_rl2_batch, cost=6.0
        )
        register_method(monkeypatch, rl2)
    spec = _spec(method)
    whole = tmp_path / "whole"
    ExperimentRunner(spec, whole, progress=False).run()
    expected = _run_csvs(whole)
    assert len(expected) == 2 and not (whole / "checkpoints").exists()

    out = tmp_path / "stopped"
    undo = _stop_the_runners_batches(monkeypatch)
    stopped = ExperimentRunner(spec, out, progress=False)
    stopped.run()
    key = f"{method}__batch__t0s0+t1s0"
    assert sorted(stopped.failures) == [f"{method}__task0__seed0", f"{method}__task1__seed0"]
    assert _run_csvs(out) == {}
    path = out / "checkpoints" / f"{key}.ckpt"
    header = read_header(path)
    assert header is not None and header["iteration"] == 2
    assert header["identity"]["runs"] == [f"{method}__task0__seed0", f"{method}__task1__seed0"]
    assert header["identity"]["code"] == execute.code_fingerprint()

    undo()
    capsys.readouterr()
    ExperimentRunner(spec, out, progress=False).run()
    assert f"[cfb experiment checkpoint-test] resumed {key} at iteration 2 of {N_ITERATIONS}" in capsys.readouterr().out
    assert _run_csvs(out) == expected
    assert not (out / "checkpoints").exists()  # deleted once the batch's runs are written


def test_a_checkpointed_batch_keeps_its_runs_when_this_session_would_split_them_otherwise(tmp_path, monkeypatch, capfd):
    """A session with another split (here two workers, so two batches of one run) still forms the batch that the
    checkpoint holds, finds the checkpoint and resumes it to the same bytes."""
    spec, out = _spec("ppo"), tmp_path / "grid"
    whole = tmp_path / "whole"
    ExperimentRunner(spec, whole, progress=False).run()
    undo = _stop_the_runners_batches(monkeypatch)
    ExperimentRunner(spec, out, progress=False).run()  # one worker: one batch of both runs, stopped at iteration 3
    undo()
    two = spec.replace(n_workers=2)
    fresh = ExperimentRunner(two, tmp_path / "elsewhere", progress=False)
    assert sorted(u.key for u in fresh._units(fresh.all_adapt_jobs())) == ["ppo__batch__t0s0", "ppo__batch__t1s0"]
    runner = ExperimentRunner(two, out, progress=False)
    assert [u.key for u in runner._units(runner.all_adapt_jobs())] == ["ppo__batch__t0s0+t1s0"]
    capfd.readouterr()
    runner.run()  # the batch runs in a worker process: its lines reach the file descriptor
    assert "resumed ppo__batch__t0s0+t1s0 at iteration 2" in capfd.readouterr().out
    assert _run_csvs(out) == _run_csvs(whole)


def test_a_checkpoint_of_other_code_is_ignored_by_the_runner(tmp_path, monkeypatch, capsys):
    spec, out = _spec("ppo"), tmp_path / "grid"
    undo = _stop_the_runners_batches(monkeypatch)
    ExperimentRunner(spec, out, progress=False).run()
    undo()
    monkeypatch.setattr(execute, "code_fingerprint", lambda: "0" * 64)  # the code changed between the sessions
    capsys.readouterr()
    ExperimentRunner(spec, out, progress=False).run()
    printed = capsys.readouterr().out
    assert "its identity differs in code)" in printed and "resumed" not in printed
    assert len(_run_csvs(out)) == 2 and not (out / "checkpoints").exists()


def test_a_checkpoint_of_another_split_is_removed_once_its_runs_are_written(tmp_path, capsys):
    spec, out = _spec("ppo"), tmp_path / "grid"
    stale = out / "checkpoints" / "ppo__batch__t0s0.ckpt"  # as a session with other --workers would leave it
    checkpoint = BatchCheckpoint(stale, {"runs": ["ppo__task0__seed0"]}, every_iterations=1, on_iteration=_stop_at(1))
    with pytest.raises(Stopped):
        _ppo(seeds=(3,), checkpoint=checkpoint)
    assert stale.is_file()
    ExperimentRunner(spec, out, progress=False).run()
    assert f"removed checkpoint {stale}: every run it holds is written" in capsys.readouterr().out
    assert not (out / "checkpoints").exists()


def test_the_inventory_deletes_the_checkpoints_of_finished_batches_and_keeps_the_others(tmp_path, capsys):
    spec, out = _spec("ppo"), tmp_path / "grid"
    ExperimentRunner(spec, out, progress=False).run()
    folder = out / "checkpoints"
    served = folder / "ppo__batch__t0s0+t1s0.ckpt"  # the process died between writing the run CSVs and deleting it
    _leave_checkpoint(served, {"runs": ["ppo__task0__seed0", "ppo__task1__seed0"]})
    unfinished = folder / "ppo__batch__t0s0+t2s0.ckpt"  # one of its runs is not written
    _leave_checkpoint(unfinished, {"runs": ["ppo__task0__seed0", "ppo__task2__seed0"]})
    unreadable = folder / "ppo__batch__t1s0.ckpt"  # what it holds cannot be told
    unreadable.write_bytes(b"not a checkpoint\n")
    assert [p.status for p in ExperimentRunner(spec, out, progress=False).plan()] == ["done", "done"]
    assert served.is_file()  # a dry run deletes nothing
    capsys.readouterr()
    again = ExperimentRunner(spec, out)
    again.run()
    printed = capsys.readouterr().out
    assert f"[cfb experiment checkpoint-test] removed checkpoint {served}: every run it holds is written" in printed
    assert printed.count("removed checkpoint") == 1 and again.ran == []
    assert not served.exists() and unfinished.is_file() and unreadable.is_file()


def test_the_dry_run_lists_what_a_rerun_resumes(tmp_path, monkeypatch, capsys):
    spec, out = _spec("ppo"), tmp_path / "grid"
    undo = _stop_the_runners_batches(monkeypatch)
    ExperimentRunner(spec, out, progress=False).run()
    undo()
    path, table = out / "checkpoints" / "ppo__batch__t0s0+t1s0.ckpt", CostTable.load()

    def listed() -> list[str]:
        text = format_dry_run(spec, out, ExperimentRunner(spec, out, progress=False).plan(), table)
        return [line for line in text.splitlines() if "runs/ppo__task" in line]

    lines = listed()
    assert len(lines) == 2 and all(line.lstrip().startswith("to run") for line in lines)
    assert all(line.endswith(f"(batch checkpoint: resumes from iteration 2 of {N_ITERATIONS})") for line in lines)
    real_code = execute.code_fingerprint
    monkeypatch.setattr(execute, "code_fingerprint", lambda: "0" * 64)
    other = "(batch checkpoint: checkpoint of another batch (its identity differs in code): starts afresh)"
    assert all(line.endswith(other) for line in listed())
    monkeypatch.setattr(execute, "code_fingerprint", real_code)
    data = path.read_bytes()
    path.write_bytes(b"not a checkpoint\n")
    assert all(line.endswith("(batch checkpoint: unreadable checkpoint: starts afresh)") for line in listed())
    path.write_bytes(data)
    assert path.read_bytes() == data  # the dry runs wrote nothing
    capsys.readouterr()
    ExperimentRunner(spec, out, progress=False).run()  # does what the dry run said
    assert f"resumed ppo__batch__t0s0+t1s0 at iteration 2 of {N_ITERATIONS}" in capsys.readouterr().out
    assert len(_run_csvs(out)) == 2 and not (out / "checkpoints").exists()


def test_a_method_takes_a_checkpoint_only_where_its_batched_adaptation_keeps_one(tmp_path):
    methods = methods_module.METHODS
    assert all(m.checkpoints for m in methods.values())  # every batched adaptation keeps one (DPT's since 2026-12-22)

    def no_checkpoint(spec, runs, method):  # a batched adaptation that takes none
        return methods_module.adapt_ppo_batch(spec, runs, method)

    plain = methods_module.Method("plain", "plain", None, methods_module.adapt_ppo, no_checkpoint)
    assert not plain.checkpoints
    checkpoint = BatchCheckpoint(tmp_path / "b.ckpt")
    with pytest.raises(ValueError, match=r"method 'plain' got a batch checkpoint .*its batched adaptation takes none"):
        plain.adapt_many(_spec("ppo"), [(None, 0, 0)], checkpoint=checkpoint)
    sb3 = _spec("ppo").replace(engine="sb3")
    with pytest.raises(ValueError, match=r"method 'ppo' got a batch checkpoint .*it does not batch on 'sb3'"):
        methods["ppo"].adapt_many(sb3, [(None, 0, 0)], checkpoint=checkpoint)
    assert not checkpoint.path.exists()
