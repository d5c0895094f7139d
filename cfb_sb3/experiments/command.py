"""``cfb experiment NAME``: the command line of :class:`~cfb_sb3.experiments.runner.ExperimentRunner`.

Every argument is checked before any work starts (argparse for the types, :func:`check_spec` for what
depends on the spec file, such as the target domain's task count, :func:`check_backend` for
``--backend`` / ``--address``).  Exit codes: 0 when every job finished, 1 when some failed (see
``failures.json``), 2 for bad input, 130 after Ctrl-C (with one line naming the command that resumes).
``--dry-run`` lists the jobs and their estimated core-hours (:mod:`cfb_sb3.experiments.costs`) and
neither trains nor writes anything.
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

from cfb_sb3.experiments.method_names import METHOD_NAMES
from cfb_sb3.experiments.ray_pool import BACKENDS, check_backend
from cfb_sb3.experiments.spec import DEFAULT_SPEC_FILE, load_spec, spec_names

if TYPE_CHECKING:  # the runner (torch, SB3) and the identification package load only when a command runs, not for --help
    from cfb_sb3.experiments.runner import ExperimentRunner

#: ``--reward-model``'s choices: :data:`cfb_sb3.identification.REWARD_MODELS` (tests/test_cli_help.py checks they agree)
REWARD_MODEL_CHOICES = ("potential", "transition", "manski")

__all__ = ["add_cli_arguments", "resume_command", "run_cli"]

cli_help = "run an experiment (meta-train, adapt, CSV + plot), e.g. `cfb experiment pick-up-key`"


def _int_at_least(low: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {value}")
        return value

    return parse


def _float_at_least(low: float) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number >= {low}, got {text!r}") from None
        if not math.isfinite(value) or value < low:
            raise argparse.ArgumentTypeError(f"expected a finite number >= {low}, got {text!r}")
        return value

    return parse


def experiments_epilog(path: str | None = None) -> str:
    """The help's list of the experiments of the spec file ``path`` (default :data:`DEFAULT_SPEC_FILE`)."""
    where = path or DEFAULT_SPEC_FILE
    try:
        names = spec_names(path)
    except ValueError as exc:
        return f"experiments: could not list them: {exc}"
    return f"experiments in {where}: {', '.join(names) or '(none)'}"


def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    spec = "(default: the spec's)"
    parser.epilog = experiments_epilog()
    parser.add_argument("name", help="experiment name from the spec file (the default file's are listed below)")
    parser.add_argument("--conf-file", default=None, help=f"YAML spec file (default: {DEFAULT_SPEC_FILE})")
    parser.add_argument("--out", default=None, help="results folder (default: results/<name>)")
    parser.add_argument(
        "--methods",
        nargs="+",
        choices=sorted(METHOD_NAMES),
        metavar="METHOD",
        help=f"some of {', '.join(METHOD_NAMES)} {spec}",
    )
    parser.add_argument("--tasks", nargs="+", type=_int_at_least(0), metavar="TASK", help=f"target task indices {spec}")
    parser.add_argument("--seeds", nargs="+", type=_int_at_least(0), metavar="SEED", help=f"seeds {spec}")
    parser.add_argument("--meta-iterations", type=_int_at_least(1), help=f"meta-training iterations {spec}")
    parser.add_argument("--adaptation-iterations", type=_int_at_least(1), help=f"adaptation iterations {spec}")
    parser.add_argument("--n-demo-episodes", type=_int_at_least(1), help=f"demonstrations per source task {spec}")
    parser.add_argument("--confounding", choices=["strong", "weak"], help=f"strong or weak {spec}")
    parser.add_argument("--workers", type=_int_at_least(1), help=f"parallel worker processes {spec}")
    parser.add_argument(
        "--bounds",
        choices=["manski", "weak", "mechanism"],
        help=f"causal variants' identified set: Eqs. 5-8, Eqs. 13-14, or the known mechanism s' = f(s, x, u) {spec}",
    )
    parser.add_argument("--alpha", type=_float_at_least(0.0), help=f"weak-confounding alpha (with --bounds weak) {spec}")
    parser.add_argument("--beta", type=_float_at_least(0.0), help=f"weak-confounding beta (with --bounds weak) {spec}")
    parser.add_argument(
        "--reward-model",
        choices=list(REWARD_MODEL_CHOICES),
        help=f"causal variants' rewards of unseen transitions (potential | transition | manski: Eqs. 7-8) {spec}",
    )
    parser.add_argument(
        "--passage-cost",
        type=_float_at_least(1.0),
        help=f"cells a windy passage cell counts as in the shaping potential (the shaping ablation) {spec}",
    )
    parser.add_argument(
        "--rerun-stale",
        action="store_true",
        help="rerun the finished runs and models that other code made (their recorded code fingerprint differs)",
    )
    parser.add_argument(
        "--engine",
        choices=["sb3", "batched"],
        help=f"what trains the PPO adaptation runs: SB3 (one run per job, the reference) or the batched engine {spec}",
    )
    parser.add_argument(
        "--backend",
        choices=list(BACKENDS),
        default="process",
        help='where jobs run: worker processes on this machine, or Ray tasks (needs pip install -e ".[ray]")',
    )
    parser.add_argument(
        "--address",
        default=None,
        help="with --backend ray: 'auto' or HOST:PORT of a running Ray cluster (ray start --head); "
        "without it, a local Ray of --workers CPUs is started for the run and stopped after it",
    )
    parser.add_argument(
        "--dry-run",
        action="store_true",
        help="list the jobs that would run (and those already done) with their estimated core-hours; "
        "train nothing, write nothing",
    )
    parser.add_argument(
        "--no-speed-probe",
        dest="speed_probe",
        action="store_false",
        help="with --dry-run: do not time this machine (a few seconds) to scale the measured costs to it "
        "(without the flag the probe runs)",
    )


def resume_command(args: argparse.Namespace) -> str:
    """The ``cfb experiment`` command line that resumes ``args``'s run."""
    parts = ["cfb", "experiment", args.name]
    for option in (
        "conf_file",
        "out",
        "methods",
        "tasks",
        "seeds",
        "meta_iterations",
        "adaptation_iterations",
        "n_demo_episodes",
        "confounding",
        "workers",
        "bounds",
        "alpha",
        "beta",
        "reward_model",
        "passage_cost",
        "engine",
        "address",
    ):
        value = getattr(args, option, None)
        if value is not None:
            parts += [f"--{option.replace('_', '-')}", *map(str, value if isinstance(value, list | tuple) else [value])]
    if getattr(args, "backend", "process") != "process":
        parts += ["--backend", args.backend]
    return shlex.join(parts)


def run_cli(args: argparse.Namespace) -> int:
    """Run ``cfb experiment``: 0 if every job finished, 1 if some failed, 2 for bad input, 130 after Ctrl-C."""
    from cfb_sb3.experiments.runner import ExperimentRunner

    runner: ExperimentRunner | None = None
    backend, address = getattr(args, "backend", "process"), getattr(args, "address", None)
    try:
        check_backend(backend, address)  # before the spec file is read: it names the flag the user typed
        spec = load_spec(args.name, args.conf_file).replace(
            methods=tuple(args.methods) if args.methods else None,
            target_tasks=tuple(args.tasks) if args.tasks else None,
            seeds=tuple(args.seeds) if args.seeds else None,
            meta_iterations=args.meta_iterations,
            adaptation_iterations=args.adaptation_iterations,
            n_demo_episodes=args.n_demo_episodes,
            confounding=args.confounding,
            n_workers=args.workers,
            bounds=getattr(args, "bounds", None),
            alpha=getattr(args, "alpha", None),
            beta=getattr(args, "beta", None),
            reward_model=getattr(args, "reward_model", None),
            passage_cost=getattr(args, "passage_cost", None),
            engine=getattr(args, "engine", None),
        )
        runner = ExperimentRunner(
            spec, args.out, backend=backend, address=address, rerun_stale=bool(getattr(args, "rerun_stale", False))
        )
        if getattr(args, "dry_run", False):
            print(_dry_run(runner, probe=getattr(args, "speed_probe", True)), flush=True)
            return 0
        summary = runner.run()
    except ValueError as exc:
        print(f"cfb experiment: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        where = f"finished runs are kept in {runner.out_dir}; " if runner is not None else ""
        print(f"cfb experiment: interrupted; {where}resume with: {resume_command(args)}", file=sys.stderr, flush=True)
        return 130
    return 0 if not runner.failures and not summary.empty else 1


def _dry_run(runner: ExperimentRunner, probe: bool = True) -> str:
    from cfb_sb3.experiments.costs import CostTable, format_dry_run

    where = {"backend": runner.backend if runner.backend == "process" else f"ray ({runner.address or 'a local Ray'})"}
    n_workers = None  # --workers; on an existing Ray cluster, its CPUs (at most that many tasks run at once)
    if runner.backend == "ray" and runner.address is not None:
        from cfb_sb3.experiments.ray_pool import cluster_cpus

        n_workers = cluster_cpus(runner.address)
        where["backend"] = f"ray (the cluster at {runner.address}: {n_workers} CPUs, so at most {n_workers} jobs at once)"
    planned, table = runner.plan(), CostTable.load()
    probe_here = None
    if probe and table.speed_probe_s is not None:
        from cfb_sb3.experiments.speed import probe_seconds

        print("timing this machine (the speed probe, a few seconds; --no-speed-probe skips it)", file=sys.stderr, flush=True)
        probe_here = probe_seconds()
    return format_dry_run(
        runner.spec, runner.out_dir, planned, table, n_workers=n_workers, where=where, probe_here_s=probe_here
    )
