"""Where results came from: ``manifest.json``, one record per session and, per file, the session that wrote it.

Layout of a results folder's ``manifest.json``::

    {
      "spec": {...},                  # the experiment (n_workers may differ between sessions)
      "sessions": [                   # one per invocation that ran (or failed) at least one job
        {"command": ..., "started": ..., "ended": ..., "commit": ..., "dirty": ..., "changes": [...],
         "python": ..., "versions": {...}, "ran": [...], "failed": [...], "interrupted": false}
      ],
      "files": {                      # every finished file: who wrote it, and its SHA-256 (resume checks it)
        "runs/ppo__task0__seed0.csv": {"session": 0, "sha256": ..., "written": ..., "seconds": 41.2,
                                       "code": ...}  # the code fingerprint that made it (code_fingerprint)
      }
    }

``dirty`` is whether ``git status --porcelain`` listed changes (other than the results folder's own
files) when the session started; ``changes`` lists them.  A session that ran nothing leaves the file
untouched.  A manifest of the earlier layout (``command``, ``commit``, ``python``, ``versions`` and
``spec`` of the latest invocation) becomes session 0 with ``"legacy": true``; the files found complete
beside it are attributed to it, as "written by some earlier session, at the latest at that commit".
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from cfb_sb3.experiments.io import atomic_write_text

__all__ = ["PACKAGES", "Manifest", "code_fingerprint", "git_state", "session_info"]

#: the packages whose versions a session records
PACKAGES = ("cfb-sb3", "stable-baselines3", "sb3-contrib", "gymnasium", "minigrid", "torch", "numpy", "pandas")
#: at most this many ``git status`` lines are kept per session
MAX_CHANGES = 50


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        done = subprocess.run(["git", *args], capture_output=True, text=True, check=False, cwd=cwd, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout if done.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """SHA-256 of the source that computes results: every ``.py`` file of ``cfb_sb3`` and ``windy_minigrid``
    (paths relative to each package, sorted).  The spec a run used is in the manifest beside it.

    A run recorded with another fingerprint was made by other code: it may or may not give the same bytes
    (``tests/test_golden.py`` checks that), and ``cfb experiment --rerun-stale`` reruns it.
    """
    import cfb_sb3
    import windy_minigrid

    digest = hashlib.sha256()
    for package in (cfb_sb3, windy_minigrid):
        root = Path(str(package.__file__)).resolve().parent
        files = sorted(p for p in root.rglob("*") if p.suffix == ".py" and "__pycache__" not in p.parts)
        for path in files:
            digest.update(f"{package.__name__}/{path.relative_to(root).as_posix()}\0".encode())
            digest.update(path.read_bytes())
            digest.update(b"\0")
    return digest.hexdigest()


def git_state(exclude: str | os.PathLike | None = None, where: str | os.PathLike | None = None) -> dict[str, Any]:
    """``{"commit", "dirty", "changes"}`` of the git checkout holding the code (``None`` outside one).

    :param exclude: a folder whose own changes do not count (the results folder being written).
    :param where: a path inside the checkout (default: this package).
    """
    cwd = Path(where) if where is not None else Path(__file__).resolve().parent
    commit = _git(["rev-parse", "HEAD"], cwd)
    top = _git(["rev-parse", "--show-toplevel"], cwd)
    status = _git(["status", "--porcelain"], cwd)
    if commit is None or top is None or status is None:
        return {"commit": None, "dirty": None, "changes": []}
    skip = None
    if exclude is not None:
        try:
            skip = Path(exclude).resolve().relative_to(Path(top.strip()).resolve()).as_posix().rstrip("/") + "/"
        except ValueError:  # the results folder lies outside the checkout
            skip = None
    changes = [line for line in status.splitlines() if line.strip()]
    if skip is not None:
        changes = [line for line in changes if not (line[3:].strip('"') + "/").startswith(skip)]
    return {"commit": commit.strip(), "dirty": bool(changes), "changes": changes[:MAX_CHANGES]}


def session_info(exclude: str | os.PathLike | None = None) -> dict[str, Any]:
    """The command line, start time, git state, Python and package versions of this process."""
    from importlib.metadata import PackageNotFoundError, version

    versions: dict[str, str | None] = {}
    for pkg in PACKAGES:
        try:
            versions[pkg] = version(pkg)
        except PackageNotFoundError:
            versions[pkg] = None
    return {
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "started": _now(),
        **git_state(exclude),
        "code": code_fingerprint(),
        "python": platform.python_version(),
        "versions": versions,
    }


class Manifest:
    """The ``manifest.json`` of one results folder (see the module docstring for its layout).

    :param path: the file; read if it exists (``ValueError`` if it is unreadable).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.spec: dict[str, Any] | None = None
        self.sessions: list[dict[str, Any]] = []
        self.files: dict[str, dict[str, Any]] = {}
        self._current: dict[str, Any] | None = None
        self._pending: dict[str, Any] | None = None
        self._spec_now: dict[str, Any] | None = None
        if self.path.exists():
            try:
                table = json.loads(self.path.read_text())
                if not isinstance(table, dict):
                    raise ValueError(f"expected a JSON object, got {type(table).__name__}")
            except (OSError, ValueError) as exc:
                raise ValueError(f"{self.path} is unreadable ({exc}); move it away or choose another --out") from exc
            self.spec = table.get("spec")
            if "sessions" in table:
                self.sessions = list(table["sessions"])
                self.files = dict(table.get("files") or {})
            else:  # the earlier layout: the provenance of the latest invocation only
                legacy = {k: table[k] for k in ("command", "commit", "python", "versions") if k in table}
                self.sessions = [{**legacy, "legacy": True}]

    @property
    def legacy_session(self) -> int | None:
        """Index of the converted earlier-layout session, if any."""
        return next((i for i, s in enumerate(self.sessions) if s.get("legacy")), None)

    def open_session(self, info: dict[str, Any], spec: dict[str, Any]) -> None:
        """Start this session's record; it is added to the file with the first :meth:`record` or :meth:`failed`."""
        self._pending = {**info, "ran": [], "failed": [], "interrupted": False}
        self._spec_now = spec

    def _session(self) -> dict[str, Any]:
        if self._current is None:
            if self._pending is None:
                raise RuntimeError("open_session() first")
            self._current = self._pending
            self.sessions.append(self._current)
            self.spec = self._spec_now
        return self._current

    @property
    def changed(self) -> bool:
        """Whether this session recorded anything."""
        return self._current is not None

    def record(self, relpath: str, sha256: str, seconds: float | None = None) -> None:
        """``relpath`` was written by this session."""
        session = self._session()
        session["ran"].append(relpath)
        entry: dict[str, Any] = {"session": len(self.sessions) - 1, "sha256": sha256, "written": _now()}
        if session.get("code"):
            entry["code"] = session["code"]
        if seconds is not None:
            entry["seconds"] = round(float(seconds), 1)
        self.files[relpath] = entry

    def adopt(self, relpath: str, sha256: str) -> None:
        """A finished file no session recorded (an earlier layout, or a crash before the record): keep its digest."""
        if relpath not in self.files:
            self.files[relpath] = {"session": self.legacy_session, "sha256": sha256}

    def forget(self, relpath: str) -> None:
        """``relpath`` was moved aside as damaged."""
        self.files.pop(relpath, None)

    def failed(self, key: str) -> None:
        self._session()["failed"].append(key)

    def code(self, relpath: str) -> str | None:
        """The code fingerprint that made ``relpath`` (``None``: not recorded, e.g. made before fingerprints)."""
        entry = self.files.get(relpath)
        if entry is None:
            return None
        if entry.get("code"):
            return str(entry["code"])
        session = entry.get("session")
        if isinstance(session, int) and 0 <= session < len(self.sessions):
            code = self.sessions[session].get("code")
            return str(code) if code else None
        return None

    def sha256(self, relpath: str) -> str | None:
        entry = self.files.get(relpath)
        return None if entry is None else entry.get("sha256")

    def save(self, *, interrupted: bool = False, final: bool = False) -> None:
        """Write the file if this session recorded anything (atomically)."""
        if self._current is None:
            return
        if final:
            self._current["ended"] = _now()
            self._current["interrupted"] = bool(interrupted)
        table = {"spec": self.spec, "sessions": self.sessions, "files": dict(sorted(self.files.items()))}
        atomic_write_text(self.path, json.dumps(table, indent=2, default=str) + "\n")
