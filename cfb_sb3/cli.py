"""The ``cfb`` command line: ``cfb demos``, ``cfb bench``, ``cfb train``, ``cfb experiment``.

Each verb lives in the module that owns the capability; this file only wires argparse.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

#: verb -> (module, function building the sub-parser, function running it)
VERBS: dict[str, str] = {
    "demos": "cfb_sb3.data",
    "bench": "cfb_sb3.benchmark",
    "train": "cfb_sb3.train",
    "experiment": "cfb_sb3.experiments.runner",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cfb", description="Counterfactual-bootstrap meta-RL on Stable-Baselines3")
    sub = parser.add_subparsers(dest="verb", required=True)
    for verb, module_name in VERBS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:  # a capability not built yet
            if exc.name != module_name:
                raise
            continue
        p = sub.add_parser(verb, help=(module.cli_help if hasattr(module, "cli_help") else None))
        module.add_cli_arguments(p)
        p.set_defaults(_run=module.run_cli)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
