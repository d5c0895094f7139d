"""Crash-safe file writes for results: a half-written file never replaces a good one.

The files get the permissions a plain ``open(path, "w")`` would give them (the policy of
:mod:`cfb_sb3.core.atomic`): an existing file keeps its mode, a new one gets ``0o666`` minus the user's
umask (``mkstemp`` alone would leave ``0o600``, unreadable to others on a shared machine).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pandas as pd

from cfb_sb3.core.atomic import current_umask, file_mode_for

__all__ = [
    "STALE_TEMP_SECONDS",
    "atomic_write_bytes",
    "atomic_write_csv",
    "atomic_write_text",
    "current_umask",
    "remove_stale_temporaries",
]

#: a temporary file of :func:`atomic_write_bytes` lives for milliseconds; one this old is a killed writer's
STALE_TEMP_SECONDS = 600.0


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``.

    A file that already holds exactly ``data`` is left untouched (a resumed grid that computes nothing new
    leaves a clean checkout clean).
    """
    path = Path(path)
    try:
        if path.is_file() and path.stat().st_size == len(data) and path.read_bytes() == data:
            return
    except OSError:
        pass
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, file_mode_for(path))
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_csv(path: str | os.PathLike, frame: pd.DataFrame) -> None:
    """``frame.to_csv`` without the index, atomically, with a fixed float format (bit-reproducible)."""
    atomic_write_text(path, frame.to_csv(index=False, float_format="%.10g", lineterminator="\n"))


def remove_stale_temporaries(folder: str | os.PathLike, max_age: float = STALE_TEMP_SECONDS) -> list[Path]:
    """Delete the ``.NAME.*.tmp`` files :func:`atomic_write_bytes` (and the ``.NAME.partial.zip`` files a
    meta-training's save) left under ``folder`` when its process was killed between writing and renaming
    (``SIGKILL``, a power cut); returns what it deleted.

    Only files older than ``max_age`` seconds go: a live writer's temporary file (in this or another
    process) is seconds old at most. The finished files they would have replaced are never touched.
    """
    import time

    root = Path(folder)
    if not root.is_dir():
        return []
    now, removed = time.time(), []
    for tmp in [*root.rglob(".*.tmp"), *root.rglob(".*.partial.zip")]:
        try:
            if tmp.is_file() and now - tmp.stat().st_mtime > max_age:
                tmp.unlink()
                removed.append(tmp)
        except FileNotFoundError:  # another process removed or renamed it meanwhile
            continue
    return removed
