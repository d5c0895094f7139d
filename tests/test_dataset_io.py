"""Dataset files a user can trust: cut files rejected, the umask respected."""

from __future__ import annotations

import os
import re
import stat
from functools import cache
from pathlib import Path

import gymnasium as gym
import pytest

from cfb_sb3.dataset import ObservationalDataset
from cfb_sb3.demonstrations import sample_demonstrations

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
        overwritten = _small().save(path)  # replacing a file gives the same mode
    finally:
        os.umask(old)
    assert _mode(path) == expected == _mode(overwritten)
