"""Crash-safe file writes: a half-written file never replaces a good one.

The files get the permissions a plain ``open(path, "w")`` would give them, as
:mod:`cfb_sb3.experiments.io` does for results: an existing file keeps its mode, a new one gets
``0o666`` minus the user's umask (``mkstemp`` alone would leave ``0o600``, unreadable to others on
a shared machine).
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

__all__ = ["atomic_open", "current_umask", "file_mode_for"]


def current_umask() -> int:
    """The process's umask, read without changing it (``/proc/self/status``) where the system allows."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)  # elsewhere: set and restore (not thread-safe, but only as a fallback)
    os.umask(mask)
    return mask


def file_mode_for(path: Path) -> int:
    """The mode a file written at ``path`` gets: the existing file's, else ``0o666`` minus the umask."""
    try:
        return stat.S_IMODE(path.stat().st_mode)
    except FileNotFoundError:
        return 0o666 & ~current_umask()


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike) -> Iterator[IO[str]]:
    """Open a temporary text file beside ``path``; on success ``os.replace`` it onto ``path``, else delete it.

    :param path: the file to (re)place; missing parent folders are created.
    :raises IsADirectoryError: if ``path`` is a directory (before anything is written).
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory; expected a file path")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", newline="") as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, file_mode_for(path))
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
