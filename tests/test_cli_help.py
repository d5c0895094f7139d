"""Quick help and named errors of the ``cfb`` command line (issue 30, item 5).

``cfb --help`` imports none of the heavy modules (torch, SB3, pandas, matplotlib, the runner) and takes well
under a second of CPU; ``cfb experiment --help`` lists the experiments of the spec file without loading the
runner; no flag shows a meaningless "(default: True)"; a spec file or a ``cfb train --conf-file`` that is not
valid YAML (or not text) is one line naming the file and the line, exit code 2, not a PyYAML traceback.
"""

from __future__ import annotations

import resource
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from cfb_sb3.cli import VERBS, main
from cfb_sb3.experiments.command import REWARD_MODEL_CHOICES, experiments_epilog
from cfb_sb3.experiments.spec import DEFAULT_SPEC_FILE

HEAVY = ("torch", "stable_baselines3", "sb3_contrib", "pandas", "matplotlib", "scipy", "cfb_sb3.experiments.runner")
#: a flow sequence left open on line 3; PyYAML notices on line 4
BROKEN_YAML = "grid:\n  env_id: WindyPickUpKey-v0\n  methods: [ppo\n  seeds: [0]\n"


def _cli(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # --help, and argparse's own errors
        return int(exc.code or 0)


def _imported_by(code: str) -> tuple[set[str], float]:
    """The modules a fresh ``python -c code`` imports, and its CPU seconds (user + system)."""
    probe = f"{code}\nimport sys\nprint('\\n'.join(sorted(sys.modules)), file=sys.stderr)"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert done.returncode == 0, done.stderr
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return set(done.stderr.split()), cpu


def _heavy(modules: set[str]) -> list[str]:
    return sorted(m for m in modules if any(m == h or m.startswith(h + ".") for h in HEAVY))


def _help_of(verb: str) -> str:
    code = (
        "import contextlib, io\nfrom cfb_sb3.cli import main\nbuf = io.StringIO()\n"
        "with contextlib.redirect_stdout(buf), contextlib.suppress(SystemExit):\n"
        f"    main([{verb!r}, '--help'] if {verb!r} else ['--help'])\n"
    )
    return code


def test_cfb_help_imports_nothing_heavy_and_takes_under_a_second() -> None:
    modules, cpu = _imported_by(_help_of(""))
    assert _heavy(modules) == []
    assert not any(module in modules for module, _ in VERBS.values())  # not even a verb's module
    assert cpu < 1.0, f"`cfb --help` took {cpu:.2f} CPU s"


def test_cfb_help_lists_every_verb(capsys) -> None:
    assert _cli(["--help"]) == 0
    printed = " ".join(capsys.readouterr().out.split())
    assert all(verb in printed and help_text in printed for verb, (_, help_text) in VERBS.items())


def test_cfb_experiment_help_loads_neither_the_runner_nor_torch() -> None:
    modules, _ = _imported_by(_help_of("experiment"))
    assert "cfb_sb3.experiments.command" in modules
    assert _heavy(modules) == [] and "cfb_sb3.experiments.methods" not in modules


def test_cfb_experiment_help_lists_the_experiments_of_the_spec_file(capsys) -> None:
    assert _cli(["experiment", "--help"]) == 0
    printed = " ".join(capsys.readouterr().out.split())  # argparse wraps at spaces only
    names = [k for k in yaml.safe_load(DEFAULT_SPEC_FILE.read_text()) if k != "default"]
    assert len(names) > 5
    assert f"experiments in {DEFAULT_SPEC_FILE}: {', '.join(names)}" in printed


def test_the_help_lists_no_experiments_of_a_broken_file_but_says_why(tmp_path) -> None:
    path = tmp_path / "experiments.yml"
    path.write_text(BROKEN_YAML)
    text = experiments_epilog(str(path))
    assert text.startswith("experiments: could not list them:") and f"{path}, line 4, column 8" in text


@pytest.mark.parametrize("verb", list(VERBS))
def test_no_flag_shows_a_default_that_says_nothing(capsys, verb) -> None:
    assert _cli([verb, "--help"]) == 0
    printed = " ".join(capsys.readouterr().out.split())
    assert "(default: True)" not in printed and "(default: False)" not in printed
    if verb == "experiment":
        assert "--no-speed-probe with --dry-run: do not time this machine" in printed
        assert "(without the flag the probe runs)" in printed


def test_the_reward_model_choices_are_the_identification_packages() -> None:
    from cfb_sb3.identification.bounds import REWARD_MODELS  # where ExperimentSpec checks reward_model

    assert tuple(REWARD_MODEL_CHOICES) == tuple(REWARD_MODELS)


# ----------------------------------------------------------------------------- broken YAML
@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (BROKEN_YAML, "line 4, column 8: not valid YAML: while parsing a flow sequence opened on line 3; expected ',' or ']'"),
        ("grid:\n  env_id: a\n bad: {\n", "line 3, column 2: not valid YAML: while parsing a block mapping"),
        (b"\xff\xfe\x00binary", "is not a UTF-8 text file (byte 0: invalid start byte)"),
        ("- just\n- a list\n", "must map experiment names to specs, got list"),
    ],
)
def test_a_broken_spec_file_is_one_line_naming_the_file_and_the_line(tmp_path, capsys, content, expected) -> None:
    path = tmp_path / "experiments.yml"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    out = tmp_path / "never"
    assert _cli(["experiment", "grid", "--conf-file", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "yaml." not in err
    assert err.startswith(f"cfb experiment: error: experiment spec file {path}") and expected in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (BROKEN_YAML, "line 4, column 8: not valid YAML: while parsing a flow sequence opened on line 3"),
        ("WindyPickUpKey-v0:\n  inner_lr: 0.1\n\tn_iterations: 2\n", "line 3, column 1: not valid YAML:"),
        (b"\x80\x81binary", "is not a UTF-8 text file (byte 0: invalid start byte)"),
    ],
)
def test_a_broken_train_conf_file_is_one_line_naming_the_file_and_the_line(tmp_path, capsys, content, expected) -> None:
    path = tmp_path / "maml.yml"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    out = tmp_path / "never.zip"
    argv = ["train", "--algo", "maml", "--env", "WindyPickUpKey-v0", "--conf-file", str(path), "--out", str(out)]
    assert _cli(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"cfb train: error: config file {str(path)!r}") and expected in err
    assert not out.exists() and not Path(str(out)).with_suffix("").exists()


def test_bench_offers_the_engine_benchmark():
    """``cfb bench --engine ppo|recurrent`` is the batched engine's speed benchmark (a benchmark, not run here)."""
    from cfb_sb3.cli import build_parser

    parser = build_parser("bench")
    args = parser.parse_args(["bench", "--engine", "recurrent", "--quick"])
    assert args.engine == "recurrent" and args.quick
    with pytest.raises(SystemExit):
        parser.parse_args(["bench", "--engine", "fast"])
