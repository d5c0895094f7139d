"""What counts as a finished result, and where a damaged one goes.

A run CSV is finished only when it is complete: the expected columns in order, one row per
adaptation iteration (``iteration`` = 1..N), the run's own method, task and seed in every row, a
final newline (a file cut inside its last line has none) and, when the manifest recorded its SHA-256
as it was written, the same bytes.  A meta-initialisation zip is finished when every member passes
its CRC check, it holds ``policy.pth``, and its tensors load.

A damaged file is never deleted: :func:`move_aside` moves it to ``damaged/<timestamp>/`` under the
results folder, keeping its relative path.
"""

from __future__ import annotations

import hashlib
import io
import os
import time
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import pandas as pd

__all__ = ["MISSING", "check_model_zip", "check_run_csv", "damaged_folder", "move_aside", "sha256_of"]

#: the reason :func:`check_run_csv` and :func:`check_model_zip` give for a file that does not exist
MISSING = "missing"


def sha256_of(path: str | os.PathLike) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def check_run_csv(
    path: str | os.PathLike,
    *,
    columns: Sequence[str],
    n_rows: int,
    identity: Mapping[str, object] | None = None,
    sha256: str | None = None,
) -> str | None:
    """``None`` if ``path`` is a finished run, else why not (:data:`MISSING`, ``"7 of 30 rows"``, ...).

    :param columns: the columns, in order.
    :param n_rows: rows of a complete run (the spec's adaptation iterations).
    :param identity: column values every row must hold, e.g. ``{"method": "maml", "task": 0, "seed": 0}``.
    :param sha256: the digest recorded when the file was written, if any.
    """
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return MISSING
    except OSError as exc:  # a folder, no permission, ...
        return f"unreadable ({type(exc).__name__}: {exc.strerror or exc})"
    if not data:
        return "empty file (0 bytes)"
    if not data.endswith(b"\n"):
        return "cut inside its last line (no final newline)"
    try:
        frame = pd.read_csv(io.BytesIO(data))
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        return f"not a readable CSV ({type(exc).__name__}: {str(exc).strip()})"
    if list(frame.columns) != list(columns):
        return f"columns {list(frame.columns)}, expected {list(columns)}"
    if len(frame) != n_rows:
        return f"{len(frame)} of {n_rows} rows"
    if frame["iteration"].tolist() != list(range(1, n_rows + 1)):
        return f"iterations are not 1..{n_rows}"
    for column, value in (identity or {}).items():
        if not (frame[column].astype(str) == str(value)).all():
            return f"rows of another run ({column} is not {value!r} throughout)"
    if sha256 is not None and hashlib.sha256(data).hexdigest() != sha256:
        return "changed since it was written (SHA-256 differs from the manifest's)"
    return None


def check_model_zip(path: str | os.PathLike, *, sha256: str | None = None) -> str | None:
    """``None`` if ``path`` is a readable SB3 model zip with policy parameters, else why not.

    :param sha256: the digest recorded when the file was written, if any.
    """
    path = Path(path)
    if not path.exists():
        return MISSING
    if path.stat().st_size == 0:
        return "empty file (0 bytes)"
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
            names = archive.namelist()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        return f"not a readable zip ({type(exc).__name__}: {exc})"
    if bad is not None:
        return f"member {bad!r} fails its CRC check"
    if "policy.pth" not in names:
        return f"holds no policy.pth (members: {sorted(names)})"
    from stable_baselines3.common.save_util import load_from_zip_file

    try:
        _, params, _ = load_from_zip_file(path, load_data=False, device="cpu")
    except Exception as exc:  # torch raises several kinds on corrupt tensors
        return f"its tensors do not load ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
    if "policy" not in params:
        return "holds no 'policy' parameters"
    if sha256 is not None and sha256_of(path) != sha256:
        return "changed since it was written (SHA-256 differs from the manifest's)"
    return None


def damaged_folder(root: str | os.PathLike, when: float | None = None) -> Path:
    """``<root>/damaged/<YYYYmmdd-HHMMSS>``: where this session moves damaged files."""
    return Path(root) / "damaged" / time.strftime("%Y%m%d-%H%M%S", time.localtime(when))


def move_aside(path: str | os.PathLike, root: str | os.PathLike, folder: str | os.PathLike) -> Path:
    """Move ``path`` (inside ``root``) to ``folder``, keeping its path relative to ``root``; return the new path."""
    path = Path(path)
    target = Path(folder) / path.relative_to(root)
    target.parent.mkdir(parents=True, exist_ok=True)
    os.replace(path, target)
    return target
