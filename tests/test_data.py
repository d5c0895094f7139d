"""Observational datasets: storage round trips, validation, atomic writes, sampler statistics, CLI."""

from __future__ import annotations

import copy
import re
from functools import cache
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

import cfb_sb3
import cfb_sb3.cli
import cfb_sb3.data.dataset as dataset_module
from cfb_sb3.data import COLUMNS, DatasetMetadata, ObservationalDataset, collect_with_env, sample_demonstrations

ENV_IDS = ("WindyPickUpKey-v0", "WindyGoToDoor-v0", "WindyGoToGoal-v0")
assert cfb_sb3.__version__


@cache
def _cmdp(env_id: str, task: int = 0):
    return gym.make(env_id, task=task).unwrapped.to_cmdp()


@cache
def _default_data(env_id: str, task: int = 0) -> ObservationalDataset:
    """The CLI's defaults: 2,000 episodes, seed 0, with the hidden confounders for the checks."""
    return sample_demonstrations(_cmdp(env_id, task), 2000, seed=0, task=task, include_confounder=True, env_id=env_id)


def _small(include_confounder: bool = True) -> ObservationalDataset:
    return sample_demonstrations(_cmdp("WindyPickUpKey-v0"), 60, seed=1, include_confounder=include_confounder)


def _safe_route(cmdp) -> np.ndarray:
    """States in the calm corridor above the lava block (rows 1–2, lava columns 4–6)."""
    lab = np.asarray(cmdp.state_labels)
    return np.isin(lab[:, 1], [1, 2]) & np.isin(lab[:, 0], [4, 5, 6])


def _ratio_se(numerator: np.ndarray, denominator: np.ndarray) -> tuple[float, float]:
    """Ratio estimate ``sum a_i / sum m_i`` over episodes and its cluster-robust standard error."""
    total = denominator.sum()
    p = numerator.sum() / total
    return float(p), float(np.sqrt(((numerator - p * denominator) ** 2).sum()) / total)


def _per_episode(ds: ObservationalDataset, mask: np.ndarray) -> np.ndarray:
    ordinal = np.cumsum(ds["t"] == 0) - 1
    return np.bincount(ordinal, weights=mask.astype(float), minlength=ds.n_episodes)


# ----------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("include_confounder", [True, False])
def test_csv_round_trip(tmp_path: Path, include_confounder: bool) -> None:
    ds = _small(include_confounder)
    path = ds.save(tmp_path / "demos.csv")
    assert path.read_text().startswith("# cfb-sb3-dataset {")
    loaded = ObservationalDataset.load(path)
    assert loaded == ds
    assert loaded.metadata.n_states == _cmdp("WindyPickUpKey-v0").n_states
    assert loaded.has_confounder is include_confounder
    pd.testing.assert_frame_equal(loaded.to_dataframe(), ds.to_dataframe())
    # rewards survive bit-exactly (shaping rewards such as 0.05 are not exact in binary)
    assert np.array_equal(loaded["reward"], ds["reward"])


@pytest.mark.parametrize("include_confounder", [True, False])
def test_minari_round_trip(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, include_confounder: bool) -> None:
    pytest.importorskip("minari")
    pytest.importorskip("h5py", reason="minari's default (HDF5) storage needs h5py: install minari[hdf5]")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    ds = _small(include_confounder)
    dataset_id = f"cfb/windy-pickupkey-{int(include_confounder)}-v0"
    mds = ds.to_minari(dataset_id, author="tests")
    assert mds.total_episodes == ds.n_episodes and mds.total_steps == len(ds)
    assert ObservationalDataset.from_minari(dataset_id) == ds
    assert ObservationalDataset.from_minari(mds) == ds


def test_plain_csv_needs_or_infers_sizes(tmp_path: Path) -> None:
    ds = _small(False)
    path = tmp_path / "plain.csv"
    ds.to_dataframe().to_csv(path, index=False)
    inferred = ObservationalDataset.load(path)
    assert inferred.n_states == int(max(ds["state"].max(), ds["next_state"].max())) + 1
    given = ObservationalDataset.load(path, n_states=ds.n_states, n_actions=5, reward_range=ds.reward_range)
    assert given.n_states == ds.n_states and given.to_dataframe().equals(ds.to_dataframe())
    with pytest.raises(ValueError, match=r"column 'state', row \d+: value \d+ outside \[0, 3\)"):
        ObservationalDataset.load(path, n_states=3)
    with pytest.raises(ValueError, match=r"missing columns \['state', 'next_state'\]"):
        ObservationalDataset.from_dataframe(ds.to_dataframe().drop(columns=["state", "next_state"]))


# ----------------------------------------------------------------------------- validation
def _mutations(n_states: int):
    """(name, mutate(df) -> df, regex of the expected message)."""

    def setv(col, row, value):
        def f(df):
            df = df.copy()
            if df[col].dtype == bool or (isinstance(value, float | str) and col != "reward"):
                df[col] = df[col].astype(object)
            df.loc[row, col] = value
            return df

        return f

    def split_episode(df):
        e0, e1 = df[df.episode == 0], df[df.episode == 1]
        return pd.concat([e0.iloc[:2], e1, e0.iloc[2:]], ignore_index=True)

    def break_chain(df):
        df = df.copy()
        df.loc[0, "next_state"] = (df.loc[1, "state"] + 1) % n_states
        return df

    return [
        ("missing", lambda df: df.drop(columns=["action"]), r"missing columns \['action'\]"),
        ("extra", lambda df: df.assign(foo=1), r"unexpected columns \['foo'\]"),
        ("nan", setv("reward", 5, np.nan), r"column 'reward' has a missing value \(NaN\) at row 5"),
        ("state_high", setv("state", 3, n_states), rf"column 'state', row 3: value {n_states} outside \[0, {n_states}\)"),
        ("next_negative", setv("next_state", 2, -1), r"column 'next_state', row 2: value -1 outside"),
        ("action_high", setv("action", 7, 5), r"column 'action', row 7: value 5 outside \[0, 5\)"),
        ("reward_range", setv("reward", 4, 2.5), r"column 'reward', row 4: value 2.5 outside reward_range \[-1.0, 1.0\]"),
        ("fractional", setv("action", 1, 1.5), r"column 'action' must hold integers; row 1 has 1.5"),
        ("text", setv("state", 0, "abc"), r"column 'state' must hold integers; row 0 has 'abc'"),
        ("bool", setv("terminated", 6, 2), r"column 'terminated' must hold booleans .*row 6 has '?2"),
        ("t_gap", setv("t", 3, 7), r"column 't', row 3: value 7 but episode 0 is at step 3"),
        ("contiguous", split_episode, r"column 'episode': episode 0 is not contiguous"),
        ("chain", break_chain, r"column 'next_state', row 0: value \d+ but the next row of episode 0 starts in state"),
        ("early_done", setv("terminated", 0, True), r"column 'terminated', row 0: True before the last step of episode 0"),
        ("task_change", setv("task", 1, 1), r"column 'task', row 1: value 1 changes inside episode 0"),
    ]


_CASES = _mutations(_cmdp("WindyPickUpKey-v0").n_states)


@pytest.mark.parametrize("route", ["dataframe", "csv"])
@pytest.mark.parametrize(("name", "mutate", "message"), _CASES, ids=[c[0] for c in _CASES])
def test_validation_names_the_problem(tmp_path: Path, route: str, name: str, mutate, message: str) -> None:
    ds = _small(False)
    df = ds.to_dataframe()
    assert (df.episode == 0).sum() >= 8, "the mutations assume a first episode of at least 8 steps"
    bad = mutate(df)
    if route == "dataframe":
        with pytest.raises(ValueError, match=message):
            ObservationalDataset.from_dataframe(bad, metadata=ds.metadata)
    else:
        path = tmp_path / "bad.csv"
        good = ds.save(path).read_text().splitlines(keepends=True)[0]
        path.write_text(good + bad.to_csv(index=False))
        with pytest.raises(ValueError, match=re.escape(str(path)) + ": " + message):
            ObservationalDataset.load(path)


@pytest.mark.parametrize(
    ("header", "message"),
    [
        ("# something else\n", r"not a '# cfb-sb3-dataset' header"),
        ("# cfb-sb3-dataset {not json\n", r"metadata header is not valid JSON"),
        ('# cfb-sb3-dataset {"n_states": 0, "n_actions": 5, "reward_range": [-1, 1]}\n', r"n_states must be a positive"),
        ('# cfb-sb3-dataset {"n_states": 9, "n_actions": 5, "reward_range": [1, -1]}\n', r"reward_range must be finite"),
    ],
)
def test_bad_header(tmp_path: Path, header: str, message: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(header + _small(False).to_dataframe().to_csv(index=False))
    with pytest.raises(ValueError, match=message):
        ObservationalDataset.load(path)


# ----------------------------------------------------------------------------- atomic writes
@pytest.mark.parametrize("existing", [True, False])
def test_atomic_write_survives_a_crash(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, existing: bool) -> None:
    path = tmp_path / "demos.csv"
    old = _small(False)
    if existing:
        old.save(path)
    before = path.read_bytes() if existing else None

    def crashing_writer(handle, frame):
        handle.write(frame.iloc[: len(frame) // 2].to_csv(index=False))
        raise RuntimeError("disk full (simulated)")

    monkeypatch.setattr(dataset_module, "_write_rows", crashing_writer)
    new = sample_demonstrations(_cmdp("WindyPickUpKey-v0"), 80, seed=2)
    with pytest.raises(RuntimeError, match="simulated"):
        new.save(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == (["demos.csv"] if existing else [])
    if existing:
        assert path.read_bytes() == before
        assert ObservationalDataset.load(path) == old


# ----------------------------------------------------------------------------- sampler
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sampler_matches_exact_observational_conditionals(env_id: str) -> None:
    cmdp, ds = _cmdp(env_id), _default_data(env_id)
    p_x, p_next, _ = cmdp.observational()
    T, _ = cmdp.interventional()
    s, x, s2 = ds["state"], ds["action"], ds["next_state"]
    # p(x | s) at the start state, Monte-Carlo error from the per-episode counts
    s0 = int(np.flatnonzero(cmdp.initial)[0])
    at = s == s0
    m = _per_episode(ds, at)
    for a in range(cmdp.n_actions):
        p, se = _ratio_se(_per_episode(ds, at & (x == a)), m)
        assert abs(p - p_x[s0, a]) <= 4.5 * se + 1e-3, (env_id, a, p, p_x[s0, a], se)
    # P(s' | s, x) at the most visited (state, action) inside a windy passage
    counts = ds.action_counts() * cmdp.passage[:, None]
    sp, xp = np.unravel_index(counts.argmax(), counts.shape)
    at = (s == sp) & (x == xp)
    m = _per_episode(ds, at)
    assert m.sum() > 200
    confounded = False
    for target in np.flatnonzero((p_next[sp, xp] > 0) | (T[sp, xp] > 0)):
        p, se = _ratio_se(_per_episode(ds, at & (s2 == target)), m)
        assert abs(p - p_next[sp, xp, target]) <= 4.5 * se + 1e-3, (env_id, target, p, p_next[sp, xp, target], se)
        confounded |= abs(p - T[sp, xp, target]) > 4.5 * se + 1e-3
    # the same tolerance is tight enough to tell the observational from the interventional model
    assert confounded, "observational and interventional next-state distributions should differ in a passage"


_NO_DETOUR = pytest.mark.xfail(
    strict=True, reason="the target key (7, 2) sits on the calm corridor: no demonstrator needs a passage"
)
_PHENOMENON_CASES = [
    pytest.param(env_id, task, marks=[_NO_DETOUR] if (env_id, task) == ("WindyGoToGoal-v0", 1) else [])
    for env_id in ENV_IDS
    for task in range(4)
]


@pytest.mark.parametrize(("env_id", "task"), _PHENOMENON_CASES)
def test_default_data_show_the_phenomenon(env_id: str, task: int) -> None:
    cmdp, ds = _cmdp(env_id, task), _default_data(env_id, task)
    through = ds.visited_episodes(cmdp.passage)
    safe = ds.visited_episodes(_safe_route(cmdp))
    bold = ds["demonstrator"][ds.episode_starts] == 0
    print(
        f"{env_id} task {task}: passage {through.mean():.3f}, safe route {safe.mean():.3f}, "
        f"bold through passage {through[bold].mean():.3f}, cautious through passage {through[~bold].mean():.3f}"
    )
    assert through.mean() > 0.5
    assert safe.mean() > 0.05
    assert through[bold].mean() > 0.5  # the bold expert takes the windy short cut
    assert through[~bold].mean() < 0.5  # the cautious one mostly does not


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_seeds_reproduce_bit_identical_data(env_id: str) -> None:
    cmdp = _cmdp(env_id)
    a = sample_demonstrations(cmdp, 300, seed=7, include_confounder=True)
    b = sample_demonstrations(cmdp, 300, seed=7, include_confounder=True)
    c = sample_demonstrations(cmdp, 300, seed=8, include_confounder=True)
    assert a == b
    assert pd.util.hash_pandas_object(a.to_dataframe()).equals(pd.util.hash_pandas_object(b.to_dataframe()))
    assert a != c


def test_time_limit_truncates() -> None:
    cmdp = copy.copy(_cmdp("WindyPickUpKey-v0"))
    cmdp.horizon = 6
    ds = sample_demonstrations(cmdp, 500, seed=0)
    lengths = ds.episode_lengths()
    assert lengths.max() == 6 and ds.n_episodes == 500
    last = np.append(ds.episode_starts[1:], len(ds)) - 1
    assert np.array_equal(ds["truncated"][last], (lengths == 6) & ~ds["terminated"][last])
    assert not ds["truncated"][np.setdiff1d(np.arange(len(ds)), last)].any()
    assert ds.metadata.horizon == 6


def test_counts_are_consistent() -> None:
    ds = _default_data("WindyPickUpKey-v0")
    n_sxs, n_sx = ds.transition_counts(), ds.action_counts()
    assert n_sxs.sum() == len(ds) and np.array_equal(n_sxs.sum(-1), n_sx)
    assert np.isclose(ds.reward_sums().sum(), ds["reward"].sum())
    both = ObservationalDataset.concat([ds.select(task=0, episodes=range(10)), _default_data("WindyPickUpKey-v0", 1)])
    assert both.n_episodes == 10 + 2000 and set(both.tasks()) == {0, 1}


def test_env_reference_path_matches_the_vectorised_sampler() -> None:
    env_id, n = "WindyPickUpKey-v0", 2000
    cmdp = _cmdp(env_id)
    env = gym.make(env_id, task=0)
    slow = collect_with_env(env, n, seed=0, include_confounder=True)
    fast = sample_demonstrations(cmdp, n, seed=1, include_confounder=True)
    assert slow.n_states == fast.n_states and slow.metadata.env_id == env_id
    s0 = int(np.flatnonzero(cmdp.initial)[0])
    for a in range(cmdp.n_actions):
        est = []
        for ds in (slow, fast):
            at = ds["state"] == s0
            est.append(_ratio_se(_per_episode(ds, at & (ds["action"] == a)), _per_episode(ds, at)))
        (p1, se1), (p2, se2) = est
        assert abs(p1 - p2) <= 4.5 * np.hypot(se1, se2) + 1e-3, (a, p1, p2)
    share = [ds.visited_episodes(cmdp.passage).mean() for ds in (slow, fast)]
    pooled = np.mean(share)
    se = np.sqrt(pooled * (1 - pooled) * 2 / n)
    print(f"passage share: env.see() {share[0]:.3f}, vectorised {share[1]:.3f}")
    assert abs(share[0] - share[1]) <= 4.5 * se


# ----------------------------------------------------------------------------- CLI
def test_cli_writes_a_loadable_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sub" / "demos.csv"
    argv = ["demos", "--env", "WindyPickUpKey-v0", "--task", "1", "--episodes", "300", "--out", str(out), "--seed", "3"]
    assert cfb_sb3.cli.main([*argv, "--include-confounder"]) == 0
    assert "300 episodes" in capsys.readouterr().out
    ds = ObservationalDataset.load(out)
    assert ds.n_episodes == 300 and ds.has_confounder
    assert ds.metadata.env_id == "WindyPickUpKey-v0" and ds.metadata.seed == 3 and ds.metadata.extra["domain"] == "source"
    expected = sample_demonstrations(_cmdp("WindyPickUpKey-v0", 1), 300, seed=3, task=1, include_confounder=True)
    pd.testing.assert_frame_equal(ds.to_dataframe(), expected.to_dataframe())
    assert set(ds.columns) == {*COLUMNS, "wind", "demonstrator"}


@pytest.mark.parametrize(
    ("extra", "message"),
    [(["--cautious-fraction", "1.5"], "cautious_fraction must lie in \\[0, 1\\], got 1.5"), (["--task", "9"], "task index 9")],
)
def test_cli_reports_bad_values(tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str) -> None:
    out = tmp_path / "demos.csv"
    assert cfb_sb3.cli.main(["demos", "--episodes", "10", "--out", str(out), *extra]) == 2
    assert re.search(message, capsys.readouterr().err)
    assert not out.exists()


def test_metadata_rejects_bad_sizes() -> None:
    with pytest.raises(ValueError, match="n_actions must be a positive integer, got -2"):
        DatasetMetadata(n_states=3, n_actions=-2, reward_range=(0, 1))
    with pytest.raises(ValueError, match="n_episodes must be a non-negative integer, got -1"):
        sample_demonstrations(_cmdp("WindyPickUpKey-v0"), -1)


def test_landing_reward_conflicts() -> None:
    """Windy rewards are a function of the transition (no conflicts); one altered reward is the only conflict."""
    ds = _default_data("WindyPickUpKey-v0")
    empty = ds.landing_reward_conflicts()
    assert len(empty) == 0 and list(empty.columns) == ["state", "next_state", "rows", "reward_min", "reward_max", "actions"]
    df = ds.to_dataframe()
    s, s2, old = int(df.loc[3, "state"]), int(df.loc[3, "next_state"]), float(df.loc[3, "reward"])
    df.loc[3, "reward"] = old - 0.25
    conflicts = ObservationalDataset.from_dataframe(df, metadata=ds.metadata).landing_reward_conflicts()
    pair = (df["state"] == s) & (df["next_state"] == s2)
    assert conflicts.to_dict("records") == [
        dict(
            state=s,
            next_state=s2,
            rows=int(pair.sum()),
            reward_min=old - 0.25,
            reward_max=old,
            actions=tuple(sorted(set(df.loc[pair, "action"].tolist()))),
        )
    ]
