"""Dataset files a user can trust: cut files rejected, the umask respected, ``cfb demos`` refusing bad output paths."""

from __future__ import annotations

import os
import re
import stat
import warnings
from functools import cache
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import cfb_sb3.cli
from cfb_sb3.data.dataset import ObservationalDataset
from cfb_sb3.data.demonstrations import sample_demonstrations

ENV_ID = "WindyPickUpKey-v0"


@cache
def _cmdp():
    return gym.make(ENV_ID, task=0).unwrapped.to_cmdp()


def _small() -> ObservationalDataset:
    return sample_demonstrations(_cmdp(), 40, seed=3)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


# ----------------------------------------------------------------------------- cut files
def _cut_inside_last_episode(path: Path, ds: ObservationalDataset, k: int) -> int:
    """Drop the last ``k`` lines (``k`` smaller than the last episode); returns the last episode's id."""
    last_len = int(ds.episode_lengths()[-1])
    assert 0 < k < last_len, f"the test needs a last episode longer than {k} rows, got {last_len}"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:-k]))
    return int(ds["episode"][-1])


@pytest.mark.parametrize("with_header", [True, False])
def test_load_rejects_a_file_cut_at_a_line_boundary(tmp_path: Path, with_header: bool) -> None:
    ds = _small()
    path = tmp_path / "demos.csv"
    if with_header:
        ds.save(path)
    else:
        ds.to_dataframe().to_csv(path, index=False)
    episode = _cut_inside_last_episode(path, ds, 2)
    message = re.escape(str(path)) + rf": .*episode {episode} .*ends with neither terminated nor truncated"
    with pytest.raises(ValueError, match=message):
        ObservationalDataset.load(path)


def test_load_rejects_a_file_cut_between_episodes(tmp_path: Path) -> None:
    """A cut that falls exactly on an episode boundary leaves well-formed episodes: the header's row count tells."""
    ds = _small()
    path = ds.save(tmp_path / "demos.csv")
    last_len = int(ds.episode_lengths()[-1])
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:-last_len]))
    with pytest.raises(ValueError, match=re.escape(str(path)) + rf": the header records {len(ds)} rows, the file holds "):
        ObservationalDataset.load(path)


def test_dataframe_episode_without_an_end_is_rejected() -> None:
    ds = _small()
    df = ds.to_dataframe()
    first_end = int(ds.episode_starts[1]) - 1
    df.loc[first_end, ["terminated", "truncated"]] = False
    with pytest.raises(ValueError, match=rf"episode 0 \(rows 0-{first_end}\) ends with neither terminated nor truncated"):
        ObservationalDataset.from_dataframe(df, metadata=ds.metadata)


def test_header_row_count_round_trips(tmp_path: Path) -> None:
    ds = _small()
    path = ds.save(tmp_path / "demos.csv")
    assert f'"rows": {len(ds)}' in path.read_text().splitlines()[0]
    loaded = ObservationalDataset.load(path)
    assert loaded == ds and "rows" not in loaded.metadata.extra


# ----------------------------------------------------------------------------- file modes
@pytest.mark.parametrize(("umask", "expected"), [(0o022, 0o644), (0o027, 0o640), (0o077, 0o600)])
def test_saved_files_respect_the_umask(tmp_path: Path, umask: int, expected: int) -> None:
    old = os.umask(umask)
    try:
        path = _small().save(tmp_path / "demos.csv")
        assert _mode(path) == expected
        path.chmod(0o604)
        _small().save(path)  # replacing a file keeps its mode, as open(path, "w") would
    finally:
        os.umask(old)
    assert _mode(path) == 0o604


# ----------------------------------------------------------------------------- cfb demos
def _demos(out: Path | str, *extra: str) -> int:
    return cfb_sb3.cli.main(["demos", "--env", ENV_ID, "--episodes", "20", "--out", str(out), *extra])


def test_cli_out_is_a_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "existing"
    target.mkdir()
    assert _demos(target) == 2
    err = capsys.readouterr().err
    assert f"--out {target} is a directory" in err and "Traceback" not in err
    assert list(target.iterdir()) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["existing"]


@pytest.mark.parametrize("episodes", ["0", "-3"])
def test_cli_rejects_no_episodes(tmp_path: Path, capsys: pytest.CaptureFixture[str], episodes: str) -> None:
    out = tmp_path / "demos.csv"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy RuntimeWarning on the way
        code = cfb_sb3.cli.main(["demos", "--episodes", episodes, "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 2
    assert f"--episodes must be a positive integer, got {episodes}" in captured.err
    assert "nan" not in captured.out + captured.err and not out.exists()


def test_cli_refuses_to_overwrite_without_force(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demos.csv"
    out.write_text("precious\n")
    assert _demos(out) == 2
    err = capsys.readouterr().err
    assert f"--out {out} already exists" in err and "--force" in err
    assert out.read_text() == "precious\n"
    assert _demos(out, "--force") == 0
    assert ObservationalDataset.load(out).n_episodes == 20


def test_cli_writes_with_the_umask(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        assert _demos(tmp_path / "demos.csv") == 0
    finally:
        os.umask(old)
    assert _mode(tmp_path / "demos.csv") == 0o644


def test_cli_summary_has_no_nan(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _demos(tmp_path / "demos.csv") == 0
    out = capsys.readouterr().out
    assert "20 episodes" in out and "nan%" not in out
    share = float(re.search(r"windy passage (\d+\.\d)%", out).group(1))
    assert 0.0 <= share <= 100.0 and np.isfinite(share)
