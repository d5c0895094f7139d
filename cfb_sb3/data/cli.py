"""``cfb demos``: sample confounded demonstrations of a Windy MiniGrid task to a CSV."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from cfb_sb3.data.demonstrations import sample_demonstrations
from cfb_sb3.data.demonstrator import DEFAULT_CAUTIOUS_FRACTION, DEFAULT_EPSILON, default_demonstrator

__all__ = ["add_cli_arguments", "cli_help", "run_cli"]

cli_help = "sample confounded demonstrations of a Windy MiniGrid task to a CSV"


def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cfb demos``."""
    parser.add_argument("--env", default="WindyPickUpKey-v0", help="Gymnasium id of a Windy MiniGrid family")
    parser.add_argument("--task", type=int, default=0, help="task index in the domain's task list")
    parser.add_argument("--episodes", type=int, default=2000, help="number of demonstrations")
    parser.add_argument("--out", required=True, help="output CSV path (written atomically; an existing file needs --force)")
    parser.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    parser.add_argument("--seed", type=int, default=0, help="sampling seed")
    parser.add_argument("--confounding", choices=("strong", "weak"), default="strong", help="passage wind level")
    parser.add_argument("--domain", choices=("source", "target"), default="source", help="task domain")
    parser.add_argument(
        "--include-confounder", action="store_true", help="also write the hidden wind and demonstrator type (diagnostics)"
    )
    parser.add_argument(
        "--cautious-fraction", type=float, default=DEFAULT_CAUTIOUS_FRACTION, help="share of cautious (wind-blind) episodes"
    )
    parser.add_argument("--epsilon", type=float, default=DEFAULT_EPSILON, help="probability of a random action")


def _check_arguments(args: argparse.Namespace) -> None:
    """The checks that need no work done: a named error before anything is compiled or sampled."""
    if args.episodes < 1:
        raise ValueError(f"--episodes must be a positive integer, got {args.episodes}")
    out = Path(args.out)
    if out.is_dir():
        raise ValueError(f"--out {out} is a directory; give a file path, e.g. {out / 'demos.csv'}")
    if out.exists() and not args.force:
        raise ValueError(f"--out {out} already exists; pass --force to overwrite it")
    parent = next((p for p in out.parents if p.exists()), Path("."))
    if not parent.is_dir():
        raise ValueError(f"--out {out}: {parent} is not a directory")


def run_cli(args: argparse.Namespace) -> int:
    """Run ``cfb demos``: check the arguments, compile the task, sample, write the CSV, print a summary."""
    import gymnasium as gym

    try:
        _check_arguments(args)
        try:
            env = gym.make(args.env, task=args.task, domain=args.domain, confounding=args.confounding)
        except TypeError as exc:
            raise ValueError(f"--env {args.env!r} is not a Windy MiniGrid family ({exc})") from None
        base: Any = env.unwrapped
        if not hasattr(base, "to_cmdp"):
            raise ValueError(f"--env {args.env!r} is not a Windy MiniGrid family (it has no tabular twin)")
        cmdp = base.to_cmdp(cautious_fraction=args.cautious_fraction, epsilon=args.epsilon)
        demo = default_demonstrator(cmdp, cautious_fraction=args.cautious_fraction, epsilon=args.epsilon)
        start = time.perf_counter()
        data = sample_demonstrations(
            cmdp,
            args.episodes,
            seed=args.seed,
            task=args.task,
            include_confounder=args.include_confounder,
            demonstrator=demo,
            progress=True,
            env_id=args.env,
            confounding=args.confounding,
            extra={
                "domain": args.domain,
                "cautious_fraction": float(args.cautious_fraction),
                "epsilon": float(args.epsilon),
            },
        )
        elapsed = time.perf_counter() - start
        try:
            path = data.save(args.out)
        except OSError as exc:
            raise ValueError(f"cannot write --out {args.out}: {exc.strerror or exc}") from None
    except (ValueError, gym.error.Error) as exc:
        print(f"cfb demos: error: {exc}", file=sys.stderr)
        return 2
    passage = getattr(cmdp, "passage", None)
    share = ""
    if passage is not None and data.n_episodes > 0:
        share = f", through a windy passage {data.visited_episodes(passage).mean():.1%}"
    print(f"wrote {len(data)} transitions in {data.n_episodes} episodes to {path} (sampled in {elapsed:.2f}s{share})")
    return 0
