"""How often a grid's runs sit at the episode limit: the "hover" of Rounds 8-10, counted from the run CSVs.

A run *ends in timeouts* if its final ``ep_len_mean`` is at least ``--fraction`` of the method's episode cap
(500 of the 512-step episodes; RL²'s episodes are capped at ``RL2_MAX_STEPS``): the policy neither reaches the
goal nor dies, it wanders until time runs out.  An *iteration at the limit* is one whose ``ep_len_mean`` is as
high.  Per method, this writes ``timeouts.csv`` in each
results folder (and prints it): the runs, the runs ending in timeouts with their mean ``ep_rew_mean`` over
the last 10% of iterations, and the share of iterations at the limit over the first 20% of iterations and
over the whole run.  No adaptation is run; the numbers are read off ``runs/*.csv``.

It also writes ``timeouts_runs.csv``: one row per run with its own early and whole shares, joined with the
run's row of ``init_diagnostics.csv`` (exact init value, entropy, passage and lava probabilities of the
meta-initialisation it started from), when the folder has one.  ``--associations`` prints, per method and
over the methods together, Spearman's rank correlation of the early share with each diagnostic (pooled over
the folders given): does a start's exact diagnostic predict how long PPO stays at the limit?

    python bench/timeouts.py results/go-to-door-fig results/go-to-goal-fig
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

from cfb_sb3.experiments.io import atomic_write_csv
from cfb_sb3.experiments.methods import METHODS, RL2_MAX_STEPS
from cfb_sb3.experiments.runner import run_files

#: the adaptation episodes' cap: the environments' default, and RL²'s shorter one
EPISODE_CAP = 512
EPISODE_CAPS = {"rl2": RL2_MAX_STEPS, "causal_rl2": RL2_MAX_STEPS}

COLUMNS = [
    "method",
    "n_runs",
    "timeout_runs",
    "timeout_run_returns",
    "early_limit_share",
    "limit_share",
]


#: init_diagnostics.csv's columns that --associations correlates with a run's early share at the limit
DIAGNOSTICS = ("init_value", "init_entropy", "passage_prob", "lava_prob")


def _runs(folder: Path) -> dict[str, list[pd.DataFrame]]:
    """Each known method's run CSVs in ``folder/runs`` (timing sidecars and other files left out)."""
    runs: dict[str, list[pd.DataFrame]] = {}
    for job, path in run_files(folder):
        runs.setdefault(job.method, []).append(pd.read_csv(path))
    return runs


def timeouts(folder: Path, fraction: float = 500 / 512) -> pd.DataFrame:
    """One row per method of ``folder`` (in :data:`METHODS` order); see the module's docstring."""
    rows = []
    runs = _runs(folder)
    for method in [m for m in METHODS if m in runs]:
        curves = runs[method]
        limit = fraction * EPISODE_CAPS.get(method, EPISODE_CAP)
        hovering = [c for c in curves if float(c["ep_len_mean"].iloc[-1]) >= limit]
        tails = [float(c["ep_rew_mean"].iloc[-max(1, len(c) // 10) :].mean()) for c in hovering]
        early = pd.concat([c[c["iteration"] <= c["iteration"].max() * 0.2] for c in curves])
        whole = pd.concat(curves)
        rows.append(
            {
                "method": method,
                "n_runs": len(curves),
                "timeout_runs": len(hovering),
                "timeout_run_returns": " ".join(f"{r:.2f}" for r in sorted(tails)),
                "early_limit_share": round(float((early["ep_len_mean"] >= limit).mean()), 3),
                "limit_share": round(float((whole["ep_len_mean"] >= limit).mean()), 3),
            }
        )
    return pd.DataFrame(rows, columns=COLUMNS)


def run_shares(folder: Path, fraction: float = 500 / 512) -> pd.DataFrame:
    """One row per run of ``folder``: its shares of iterations at the limit (first 20% and whole run), whether it
    ends in timeouts, and its meta-initialisation's exact diagnostics from ``init_diagnostics.csv`` (NaN without)."""
    rows = []
    for job, path in run_files(folder):
        curve = pd.read_csv(path)
        limit = fraction * EPISODE_CAPS.get(job.method, EPISODE_CAP)
        at_limit = curve["ep_len_mean"] >= limit
        early = curve["iteration"] <= curve["iteration"].max() * 0.2
        rows.append(
            {
                "folder": folder.name,
                "method": job.method,
                "task": job.task,
                "seed": job.seed,
                "early_limit_share": round(float(at_limit[early].mean()), 3),
                "limit_share": round(float(at_limit.mean()), 3),
                "ends_in_timeouts": bool(at_limit.iloc[-1]),
            }
        )
    table = pd.DataFrame(
        rows, columns=["folder", "method", "task", "seed", "early_limit_share", "limit_share", "ends_in_timeouts"]
    )
    diagnostics = folder / "init_diagnostics.csv"
    if diagnostics.is_file():
        diag = pd.read_csv(diagnostics)[["method", "seed", "task", *DIAGNOSTICS]]
        return table.merge(diag, on=["method", "seed", "task"], how="left", validate="one_to_one")
    return table.assign(**{column: float("nan") for column in DIAGNOSTICS})


def associations(runs: pd.DataFrame) -> pd.DataFrame:
    """Spearman's rho (and its p-value) of ``early_limit_share`` against each diagnostic, per method and over all."""
    from scipy.stats import spearmanr

    rows = []
    groups = [(m, runs[runs["method"] == m]) for m in [m for m in METHODS if m in set(runs["method"])]]
    for name, group in [*groups, ("all", runs)]:
        row: dict[str, object] = {"method": name, "n_runs": len(group)}
        for column in DIAGNOSTICS:
            pair = group[["early_limit_share", column]].dropna()
            varied = len(pair) > 2 and pair.nunique().min() > 1
            rho, p = spearmanr(pair["early_limit_share"], pair[column]) if varied else (float("nan"), float("nan"))
            row[f"rho_{column}"], row[f"p_{column}"] = round(float(rho), 2), round(float(p), 3)
        rows.append(row)
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path, help="results folders holding runs/*.csv")
    parser.add_argument(
        "--fraction", type=float, default=500 / 512, help="share of the episode cap from which ep_len_mean counts as timeouts"
    )
    parser.add_argument(
        "--associations", action="store_true", help="print rank correlations of the early share with the init diagnostics"
    )
    args = parser.parse_args(argv)
    for folder in args.folders:
        if not (folder / "runs").is_dir():
            parser.error(f"{str(folder)!r} has no runs/ folder")
    per_run = []
    for folder in args.folders:
        table = timeouts(folder, args.fraction)
        atomic_write_csv(folder / "timeouts.csv", table)
        runs = run_shares(folder, args.fraction)
        atomic_write_csv(folder / "timeouts_runs.csv", runs)
        per_run.append(runs)
        print(f"{folder}:\n{table.to_string(index=False)}\n")
    if args.associations:
        pooled = pd.concat(per_run, ignore_index=True)
        print(f"early share at the limit against the init diagnostics (Spearman), {', '.join(map(str, args.folders))}:")
        print(associations(pooled).to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
