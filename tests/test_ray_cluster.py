"""The Ray cluster of docs/ray.md, as it ships (issue 30, item 6).

The documented commands run as written (``HEAD_IP`` = 127.0.0.1, a free port, ``--num-cpus=1``): a token, a
head, a second node on the same machine, then a tiny grid on that cluster with ``--backend ray --address``,
whose run CSVs must be the process backend's bytes.  Every Ray process and ``cfb`` runs with a ``HOME`` and a
``RAY_TMPDIR`` of its own, so the token and the sessions are this module's alone; the cluster is stopped by the
process ids of its processes (``ray stop`` would stop every Ray on the machine, other users' included).

Around it: a client without the token (or with another one) is told that authentication is the cause; the
raylet's retry message names the run, not ``_call``, and carries no colour codes into a pipe; ``failures.json``
holds each line once; ``--dry-run --address`` sizes the wall-clock time by the cluster's CPUs.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from cfb_sb3.cli import main
from cfb_sb3.experiments.ray_pool import RayPool, _named_call, connect_error

DOCS = Path(__file__).resolve().parents[1] / "docs" / "ray.md"
SPEC_YAML = """\
grid:
  env_id: WindyPickUpKey-v0
  methods: [ppo]
  target_tasks: [0, 1]
  seeds: [0]
  meta_iterations: 1
  adaptation_iterations: 2
  n_steps: 256
  n_demo_episodes: 100
  n_workers: 2
"""
RUNS = ["ppo__task0__seed0.csv", "ppo__task1__seed0.csv"]
ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _documented_commands() -> list[str]:
    """The shell lines of the cluster block of docs/ray.md (comments left out)."""
    text = DOCS.read_text()
    block = next(b for b in re.findall(r"```bash\n(.*?)```", text, flags=re.S) if "ray start --head" in b)
    return [line.split("  #")[0].strip() for line in block.splitlines() if line.strip() and not line.startswith("#")]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _stop_processes_naming(marker: str) -> list[int]:
    """SIGTERM (then SIGKILL) the processes whose command line holds ``marker``, and their descendants."""
    table: dict[int, tuple[bytes, int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
            ppid = int(Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        table[int(entry)] = (cmdline, ppid)
    mine = {pid for pid, (cmd, _) in table.items() if marker.encode() in cmd and pid != os.getpid()}
    while more := {pid for pid, (_, ppid) in table.items() if ppid in mine} - mine:
        mine |= more
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in mine:
            try:
                os.kill(pid, sig)
            except OSError:
                pass
        time.sleep(3 if sig == signal.SIGTERM else 0)
    return sorted(mine)


class Cluster:
    """The documented two-node cluster: its address and the environment of its machine (HOME, RAY_TMPDIR)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.home = root / "home"
        self.home.mkdir()
        self.port = _free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
        # a HOME, and a short temp dir (Ray's socket paths must stay under ~107 bytes), of this cluster's own
        self.env.update(HOME=str(self.home), RAY_TMPDIR=str(root / "t"), RAY_worker_niceness="0", OMP_NUM_THREADS="1")
        self.env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{self.env.get('PATH', '')}"

    def sh(self, command: str, env: dict[str, str] | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
        """A documented command line, with this machine's placeholders filled in."""
        line = command.replace("HEAD_IP:6379", self.address).replace("--port=6379", f"--port={self.port}")
        line = line.replace("--num-cpus=8", "--num-cpus=1")
        return subprocess.run(
            shlex.split(line), capture_output=True, text=True, env=env or self.env, timeout=timeout, cwd=self.root
        )

    def cfb(self, argv: list[str], env: dict[str, str] | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "cfb_sb3.cli", *argv],
            capture_output=True,
            text=True,
            env=env or self.env,
            timeout=timeout,
            cwd=self.root,
        )


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("spec") / "experiments.yml"
    path.write_text(SPEC_YAML)
    return path


@pytest.fixture(scope="module")
def cluster() -> Iterator[Cluster]:
    """The documented commands up to the grid: the token, the head, a second node; stopped afterwards."""
    pytest.importorskip("ray")
    if shutil.which("ray", path=str(Path(sys.executable).parent)) is None:
        pytest.skip("no `ray` command beside this Python")
    root = Path(tempfile.mkdtemp(prefix="cfbray", dir="/tmp"))
    c = Cluster(root)
    commands = _documented_commands()
    try:
        assert commands[0] == "ray get-auth-token --generate > /dev/null"
        token = c.sh("ray get-auth-token --generate")  # the documented line, its stdout (the token) captured
        assert token.returncode == 0, token.stderr
        assert (c.home / ".ray" / "auth_token").stat().st_size > 0
        head = c.sh(commands[1])
        assert head.returncode == 0, head.stdout + head.stderr
        assert commands[2].startswith("mkdir -p ~/.ray && scp ")  # one machine: the token file is where node 2 looks
        node = c.sh(commands[3])
        assert node.returncode == 0, node.stdout + node.stderr
        yield c
    finally:
        _stop_processes_naming(str(root / "t"))
        shutil.rmtree(root, ignore_errors=True)


def _runs(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((out / "runs").glob("*__seed[0-9].csv"))}


class _KillOnce(threading.Thread):
    """SIGKILLs the first Ray worker whose process title is ``ray::<key>`` (Ray then retries the task)."""

    def __init__(self, key: str) -> None:
        super().__init__(daemon=True)
        self.key, self.killed, self.stop = key, [], threading.Event()

    def run(self) -> None:
        while not self.stop.is_set() and not self.killed:
            for entry in (p for p in os.listdir("/proc") if p.isdigit()):
                try:
                    title = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
                except OSError:
                    continue
                if title == f"ray::{self.key}":
                    os.kill(int(entry), signal.SIGKILL)
                    self.killed.append(int(entry))
                    break
            time.sleep(0.02)


# ----------------------------------------------------------------------------- the documented cluster
def test_the_docs_hold_the_commands_this_module_runs() -> None:
    commands = _documented_commands()
    assert commands[:4] == [
        "ray get-auth-token --generate > /dev/null",
        "ray start --head --port=6379 --num-cpus=8",
        "mkdir -p ~/.ray && scp HEAD_IP:.ray/auth_token ~/.ray/auth_token",
        "ray start --address=HEAD_IP:6379 --num-cpus=8",
    ]
    assert "cfb experiment pick-up-key-paper --backend ray --address HEAD_IP:6379" in commands
    assert commands[-1] == "ray stop"
    assert "2.61.0" in DOCS.read_text()


@pytest.mark.expensive
@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="finds Ray's workers in /proc")
def test_a_grid_on_the_documented_cluster_writes_the_process_backends_bytes(cluster, spec_file, tmp_path) -> None:
    process = tmp_path / "process"
    base = ["experiment", "grid", "--conf-file", str(spec_file)]
    assert main([*base, "--workers", "1", "--out", str(process)]) == 0

    out = tmp_path / "ray"
    killer = _KillOnce("ppo__task1__seed0")  # Ray retries it: its message must name the run
    killer.start()
    try:
        done = cluster.cfb([*base, "--out", str(out), "--backend", "ray", "--address", cluster.address])
    finally:
        killer.stop.set()
        killer.join()
    printed = done.stdout + done.stderr
    assert done.returncode == 0, printed
    assert f"as Ray tasks on the Ray cluster at {cluster.address} (2 CPUs)" in printed  # both nodes
    assert _runs(out) == _runs(process) and sorted(_runs(out)) == RUNS
    assert killer.killed, "the worker of ppo__task1__seed0 was never seen"
    assert "Task ppo__task1__seed0 failed. There are 2 retries remaining" in printed
    assert "_call" not in printed
    assert not ANSI.search(printed), ANSI.findall(printed)  # a pipe: no raw colour codes
    assert not (out / "failures.json").exists()


@pytest.mark.expensive
def test_dry_run_with_an_address_is_sized_by_the_clusters_cpus(cluster, spec_file, tmp_path) -> None:
    argv = ["experiment", "grid", "--conf-file", str(spec_file), "--out", str(tmp_path / "never"), "--dry-run"]
    argv += ["--no-speed-probe", "--workers", "1"]
    local = cluster.cfb([*argv, "--backend", "ray"])
    assert local.returncode == 0, local.stdout + local.stderr
    assert "wall-clock on 1 worker(s)" in local.stdout  # a local Ray: --workers CPUs
    remote = cluster.cfb([*argv, "--backend", "ray", "--address", cluster.address])
    assert remote.returncode == 0, remote.stdout + remote.stderr
    assert f"backend: ray (the cluster at {cluster.address}: 2 CPUs" in remote.stdout
    assert "wall-clock on 2 worker(s)" in remote.stdout and "wall-clock on 1 worker(s)" not in remote.stdout
    assert not (tmp_path / "never").exists()


@pytest.mark.expensive
@pytest.mark.parametrize("token", ["none", "another"])
def test_a_client_without_the_clusters_token_is_told_it_is_authentication(cluster, spec_file, tmp_path, token) -> None:
    env = dict(cluster.env, HOME=str(tmp_path))  # no ~/.ray/auth_token here
    if token == "another":
        (tmp_path / "other_token").write_text("0" * 64 + "\n")
        env["RAY_AUTH_TOKEN_PATH"] = str(tmp_path / "other_token")
    out = tmp_path / "never"
    argv = ["experiment", "grid", "--conf-file", str(spec_file), "--out", str(out), "--backend", "ray"]
    done = cluster.cfb([*argv, "--address", cluster.address], env=env, timeout=300)
    assert done.returncode == 2, done.stdout + done.stderr
    (error,) = [line for line in done.stderr.splitlines() if line.startswith("cfb experiment: error:")]
    assert f"could not connect to the Ray cluster at --address '{cluster.address}'" in error
    assert "token authentication failed" in error and "RAY_AUTH_TOKEN_PATH" in error and "ray get-auth-token" in error
    assert "AuthenticationError" in error and "is `ray start --head` running there?" not in error
    assert not out.exists()


@pytest.mark.expensive
def test_failures_json_holds_a_dead_tasks_message_once(cluster, tmp_path) -> None:
    """Every attempt of the task dies (it aborts its worker): the failure's details say it once, then Ray's rest."""
    script = (
        "import json, os, sys\n"
        "from cfb_sb3.experiments.ray_pool import RayPool\n"
        "with RayPool(1, address=sys.argv[1], max_retries=1) as pool:\n"
        "    (_, failure), = pool.imap_unordered(os.abort, [()], names=['dies__task0__seed0'])\n"
        "print(json.dumps({'kind': failure.kind, 'summary': failure.summary, 'details': failure.details}))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script, cluster.address], capture_output=True, text=True, env=cluster.env, timeout=300
    )
    assert done.returncode == 0, done.stdout + done.stderr
    failure = json.loads(done.stdout.strip().splitlines()[-1])
    assert failure["kind"] == "died" and "died in each of 2 attempts (max_retries=1)" in failure["summary"]
    lines = [line for line in failure["details"].splitlines() if line.strip()]
    assert lines[0] == failure["summary"] and len(set(lines)) == len(lines)
    said = re.search(r"\w+Error: (.+)$", failure["summary"])  # Ray's first line, quoted at the end of the summary
    assert said is not None and failure["details"].count(said[1]) == 1  # said once, not again below the summary
    assert "dies__task0__seed0" in done.stdout + done.stderr  # Ray's retry message names the task
    assert not ANSI.search(done.stdout + done.stderr)


# ----------------------------------------------------------------------------- without a cluster
class AuthenticationError(ConnectionError):
    """Stands in for ``ray.exceptions.AuthenticationError`` (a ``ConnectionError``), with Ray 2.61's wording."""


@pytest.mark.parametrize(
    ("exc", "named"),
    [
        (AuthenticationError("RPC error: InvalidAuthToken: Authentication token is missing or incorrect. To connect"), True),
        (AuthenticationError("Token authentication is enabled on this client, but it has no token"), True),
        (ConnectionError("Failed to connect to GCS at 10.0.0.5:6379"), False),
    ],
)
def test_the_connect_error_names_authentication_when_that_is_the_cause(exc, named) -> None:
    text = connect_error("10.0.0.5:6379", exc)
    assert text.startswith("could not connect to the Ray cluster at --address '10.0.0.5:6379'")
    assert "\n" not in text and f"{type(exc).__name__}: " in text
    assert ("token authentication failed" in text) is named and ("RAY_AUTH_TOKEN_PATH" in text) is named
    assert ("is `ray start --head` running there?" in text) is not named
    assert "To connect to a cluster with token authentication" not in text  # Ray's own hint, replaced by ours


def test_a_task_function_carries_the_run_name() -> None:
    call = _named_call("causal_maml__task3__seed1")
    assert call.__name__ == call.__qualname__ == "causal_maml__task3__seed1"
    assert call(None, divmod, (7, 2)) == (3, 1)


@pytest.mark.parametrize(("preset", "tty", "want"), [(None, False, "0"), (None, True, None), ("1", False, "1")])
def test_raylet_prefixes_are_plain_into_a_pipe_unless_the_user_chose(monkeypatch, preset, tty, want) -> None:
    monkeypatch.delenv("NO_COLOR", raising=False)
    if preset is None:
        monkeypatch.delenv("RAY_COLOR_PREFIX", raising=False)
    else:
        monkeypatch.setenv("RAY_COLOR_PREFIX", preset)
    monkeypatch.setattr(sys, "stdout", type("Out", (), {"isatty": lambda self: tty, "write": lambda self, s: len(s)})())
    pool = RayPool(1)
    pool._plain_prefixes()
    assert os.environ.get("RAY_COLOR_PREFIX") == want
    pool._restore_prefixes()
    assert os.environ.get("RAY_COLOR_PREFIX") == preset
