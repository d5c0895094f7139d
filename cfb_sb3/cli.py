"""The ``cfb`` command line: ``cfb demos``, ``cfb bench``, ``cfb train``, ``cfb experiment``.

Each verb lives in the module that owns the capability (it exposes ``cli_help``,
``add_cli_arguments(parser)`` and ``run_cli(args) -> int``); this file only wires argparse, and
imports just the module of the verb that runs.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import textwrap
from collections.abc import Sequence

#: verb -> (module, one-line help)
VERBS: dict[str, tuple[str, str]] = {
    "demos": ("cfb_sb3.data.cli", "sample confounded demonstrations of a Windy MiniGrid task to CSV"),
    "bench": ("cfb_sb3.benchmarks.benchmark", "measure env, VecEnv, posterior and PPO throughput (ratios in one run)"),
    "train": ("cfb_sb3.train", "meta-train one algorithm from an rl-zoo style YAML config"),
    "experiment": ("cfb_sb3.experiments.command", "run an experiment grid: meta-train, adapt, CSV + plot"),
}


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """argparse's ``ArgumentDefaultsHelpFormatter``, except where a default says nothing: ``None`` (the
    help text says what happens then), an empty list, the value of a flag that takes no argument (``False``
    of ``--quiet``, ``True`` of ``--no-speed-probe``'s destination), or a help text that states it."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        empty = action.default is None or (isinstance(action.default, list | tuple) and not action.default)
        if empty or action.nargs == 0 or "default" in text:
            return text
        return super()._get_help_string(action)

    # wrap at spaces only: experiment names (go-to-door-weak) and flags stay whole
    def _split_lines(self, text: str, width: int) -> list[str]:
        return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False)

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return textwrap.fill(
            " ".join(text.split()), width, initial_indent=indent, subsequent_indent=indent, break_on_hyphens=False
        )


def build_parser(verb: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``verb``'s module is imported (all verbs are listed in the help)."""
    parser = argparse.ArgumentParser(prog="cfb", description="Counterfactual-bootstrap meta-RL on Stable-Baselines3")
    sub = parser.add_subparsers(dest="verb", required=True, metavar="{" + ",".join(VERBS) + "}")
    for name, (module_name, help_text) in VERBS.items():
        p = sub.add_parser(name, help=help_text, description=help_text, formatter_class=HelpFormatter)
        if name == verb:
            module = importlib.import_module(module_name)
            module.add_cli_arguments(p)
            p.set_defaults(_run=module.run_cli)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    verb = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(verb if verb in VERBS else None)
    args = parser.parse_args(argv)
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
