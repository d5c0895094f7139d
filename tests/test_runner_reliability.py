"""A runner a user can trust (issue 9): honest resume, Ctrl-C, dead workers, checked arguments, file modes."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from cfb_sb3.experiments.io import atomic_write_bytes, atomic_write_csv, current_umask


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
    import pandas as pd

    atomic_write_csv(tmp_path / "new.csv", pd.DataFrame({"a": [1]}))
    assert stat.S_IMODE((tmp_path / "new.csv").stat().st_mode) == 0o640
    # an existing file keeps its mode, as a plain open(path, "w") would
    os.chmod(tmp_path / "new.bin", 0o664)
    atomic_write_bytes(tmp_path / "new.bin", b"y")
    assert stat.S_IMODE((tmp_path / "new.bin").stat().st_mode) == 0o664
    assert (tmp_path / "new.bin").read_bytes() == b"y"
