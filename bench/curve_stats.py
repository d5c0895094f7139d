"""Per-method statistics of a results folder's learning curves, with 95% bootstrap intervals over runs.

    python bench/curve_stats.py results/pick-up-key-pretrained-5tasks-2seeds [--pairs causal_pretrained_ppo:pretrained_ppo ...]

The statistics of ``summary.csv`` (:mod:`cfb_sb3.experiments.statistics`), recomputed from ``runs/``
for folders written before the summary carried them, or with pairs of one's own choosing (default: the
summary's causal − naive, causal − PPO and oracle − causal pairs).  Writes ``curve_stats.csv`` beside
``summary.csv`` and prints a Markdown table.

``--against OTHER`` compares two folders run for run instead: OTHER's runs are labelled ``METHOD@OTHER``
(OTHER's folder name) and each method in both folders is paired with its twin, on the same target tasks and
seeds (e.g. Table 1's MAML budget against the -fig one)::

    python bench/curve_stats.py results/pick-up-key-fig-table1 --against results/pick-up-key-fig

Then the table is written to ``curve_stats_vs_OTHER.csv``.

``--with OTHER ...`` loads further folders' runs, labelled ``METHOD@NAME`` (each folder's name), for
``--pairs`` that cross folders (required with it), e.g. causal against naive when each ran in a grid of its
own::

    python bench/curve_stats.py results/go-to-goal-entropy-ablation --with results/go-to-goal-entropy-ablation-naive \
        --pairs causal_pretrained_ppo:pretrained_ppo@go-to-goal-entropy-ablation-naive

Then the table (the first folder's methods, the paired methods of the others, the pairs) is written to
``curve_stats_with_NAME+NAME.csv``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

from cfb_sb3.experiments.statistics import SCORES, method_statistics


def labelled(runs: pd.DataFrame, folder: Path) -> pd.DataFrame:
    """``runs`` with each method renamed ``METHOD@NAME`` (the folder's name), to sit beside another folder's."""
    return runs.assign(method=runs["method"] + f"@{folder.name}")


def load_runs(folder: Path) -> pd.DataFrame:
    paths = [p for p in sorted((folder / "runs").glob("*.csv")) if not p.name.endswith(".timing.csv")]
    if not paths:
        raise SystemExit(f"no run CSVs in {folder / 'runs'}")
    return pd.concat([pd.read_csv(p) for p in paths], ignore_index=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", type=Path)
    p.add_argument("--pairs", nargs="*", default=None, metavar="A:B")
    p.add_argument("--against", type=Path, default=None, metavar="OTHER", help="pair each method with its runs in OTHER")
    p.add_argument(
        "--with",
        dest="with_",
        nargs="+",
        type=Path,
        default=None,
        metavar="OTHER",
        help="load these folders' runs too, labelled METHOD@NAME, for --pairs across folders",
    )
    args = p.parse_args(argv)
    if args.against is not None and args.pairs is not None:
        p.error("--against pairs the methods itself; give --pairs or --against, not both")
    if args.with_ is not None and (args.against is not None or args.pairs is None):
        p.error("--with needs --pairs (naming METHOD@NAME labels) and no --against")
    pairs = None
    if args.pairs is not None:
        bad = [x for x in args.pairs if x.count(":") != 1]
        if bad:
            p.error(f"--pairs takes METHOD_A:METHOD_B, got {bad}")
        pairs = [tuple(x.split(":")) for x in args.pairs]
    curves = load_runs(args.folder)
    out = args.folder / "curve_stats.csv"
    if args.against is not None:
        other = load_runs(args.against)
        shared = [m for m in dict.fromkeys(curves["method"]) if m in set(other["method"])]
        if not shared:
            p.error(f"{str(args.folder)!r} and {str(args.against)!r} share no method")
        other = labelled(other[other["method"].isin(shared)], args.against)
        curves = pd.concat([curves[curves["method"].isin(shared)], other], ignore_index=True)
        pairs = [(m, f"{m}@{args.against.name}") for m in shared]
        out = args.folder / f"curve_stats_vs_{args.against.name}.csv"
    if args.with_ is not None:
        names = [other.name for other in args.with_]
        if len(set(names) | {args.folder.name}) != len(names) + 1:
            p.error(f"--with folders need names distinct from each other and from {args.folder.name!r}, got {names}")
        curves = pd.concat([curves, *(labelled(load_runs(other), other) for other in args.with_)], ignore_index=True)
        assert pairs is not None
        paired = {m for pair in pairs for m in pair}
        unknown = sorted(paired - set(curves["method"]))
        if unknown:
            p.error(f"--pairs names {unknown}, which no folder ran; the labels are {sorted(set(curves['method']))}")
        curves = curves[~curves["method"].str.contains("@") | curves["method"].isin(paired)]
        out = args.folder / f"curve_stats_with_{'+'.join(names)}.csv"
    table = method_statistics(curves, order=list(dict.fromkeys(curves["method"])), pairs=pairs)
    print("| method | n | whole run [95% CI] | early 20% [95% CI] | final 20% [95% CI] |\n|---|---|---|---|---|")
    for _, row in table.iterrows():
        sign = "+" if row["kind"] == "paired difference" else ""
        cells = [f"{row[s]:{sign}.2f} [{row[f'{s}_lo']:{sign}.2f}, {row[f'{s}_hi']:{sign}.2f}]" for s in SCORES]
        name = row["method"].replace(" - ", " − ") + (" (paired)" if sign else "")
        print(f"| {name} | {row['n_runs']} | " + " | ".join(cells) + " |")
    table.to_csv(out, index=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
