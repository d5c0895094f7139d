"""DPT's oracle accuracy: how well a grid's pretrained DPTs pick the true target tasks' optimal actions.

Issue 8 asks Fig. 7 j–l to report DPT's accuracy in the true worlds beside its learning curves.  This
reads the DPT initialisations a ``*-dpt-fig`` grid saved (``FOLDER/models/{dpt,causal_dpt,oracle_dpt}__seed*.zip``,
no retraining) and measures each on the spec's *true* target tasks, with the same measures as
:mod:`bench.dpt_study` (whose tuning table, ``bench/dpt_tuning.md``, explains them):

* ``acc_ctx_mixed`` (the tuning criterion) / ``acc_ctx``: :func:`cfb_sb3.dpt.dpt_accuracy` at mixed /
  random-behaviour contexts of ``context_len`` transitions from the true target task: the share of query
  states where DPT's argmax is an optimal action there;
* ``acc_noctx*``: the same queries with the context masked out (what the context adds);
* ``chance*`` (a uniform guess) and ``constant*`` (the best single fixed action) at the same queries;
* ``prob_optimal_mixed``: DPT's mean probability on the optimal actions at mixed queries;
* ``empty_return``: the exact undiscounted return of DPT's empty-context policy (a state → action table),
  mean over the target tasks, beside the uniform policy's ``random_return`` and ``optimal_return``.

Writes ``FOLDER/dpt_accuracy.csv`` (one row per model) and prints it with the per-method means.

    python bench/dpt_accuracy.py results/pick-up-key-dpt-fig
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))
import dpt_study

from cfb_sb3.core.cmdp import TabularModel, plan_optimal_policy
from cfb_sb3.dpt import DPT, dpt_accuracy
from cfb_sb3.experiments.io import atomic_write_csv
from cfb_sb3.experiments.spec import ExperimentSpec, load_spec
from cfb_sb3.core.sources import FixedModelSource
from cfb_sb3.windy.tasks import compile_task

MODEL = re.compile(r"^(?P<method>(?:causal_|oracle_)?dpt)__seed(?P<seed>\d+)\.zip$")
OUT = "dpt_accuracy.csv"


def models(folder: Path) -> list[tuple[str, int, Path]]:
    """``(method, seed, path)`` of every DPT initialisation in ``folder/models``, sorted."""
    found = []
    for path in sorted((folder / "models").glob("*.zip")):
        match = MODEL.match(path.name)
        if match:
            found.append((match["method"], int(match["seed"]), path))
    return found


def spec_of(folder: Path, spec_file: Path | None = None) -> ExperimentSpec:
    """The experiment spec a results folder was run with (its manifest names it)."""
    manifest = folder / "manifest.json"
    if not manifest.is_file():
        raise ValueError(f"{folder} has no manifest.json: not a results folder of `cfb experiment`")
    name = json.loads(manifest.read_text())["spec"]["name"]
    return load_spec(name, spec_file)


class Targets:
    """``spec``'s true target tasks, built once for every DPT measured on them: the samplers and observation
    tables of the accuracy measures, and the uniform and optimal policies' exact returns."""

    def __init__(self, spec: ExperimentSpec) -> None:
        self.cmdps = [compile_task(spec.env_id, t, domain="target", **spec.env_kwargs()) for t in spec.target_tasks]
        self.truths = [FixedModelSource(TabularModel.from_cmdp(c)) for c in self.cmdps]
        self.tables = [np.asarray(c.obs_table, dtype=np.float32) for c in self.cmdps]
        random, optimal = [], []
        for cmdp in self.cmdps:
            T, R = cmdp.interventional()
            random.append(cmdp.evaluate(np.full((cmdp.n_states, cmdp.n_actions), 1.0 / cmdp.n_actions), gamma=1.0))
            optimal.append(cmdp.evaluate(plan_optimal_policy(T, R, int(cmdp.horizon), float(cmdp.gamma)), gamma=1.0))
        self.random_return, self.optimal_return = float(np.mean(random)), float(np.mean(optimal))


def measure(model: DPT, targets: Targets, seed: int = 0) -> dict[str, float]:
    """The oracle-accuracy measures of one DPT on the true target tasks (the module docstring's)."""
    truths, tables = targets.truths, targets.tables
    row: dict[str, float] = {}
    for behaviour, suffix in (("mixed", "_mixed"), ("random", "")):
        acc = dpt_accuracy(model, truths, tables, n_context=model.context_len, behaviour=behaviour, seed=1000 + seed)
        row[f"acc_ctx{suffix}"] = acc["accuracy"]
        row[f"acc_noctx{suffix}"] = dpt_study.masked_accuracy(model, truths, tables, behaviour, 1000 + seed)
        row[f"chance{suffix}"] = acc["chance"]
        row[f"constant{suffix}"] = dpt_study.constant_accuracy(truths, tables, model.context_len, behaviour, 1000 + seed)
        if behaviour == "mixed":
            row["prob_optimal_mixed"] = acc["prob_optimal"]
    empty = [c.evaluate(model.empty_context_policy(t), gamma=1.0) for c, t in zip(targets.cmdps, tables, strict=True)]
    row.update(empty_return=float(np.mean(empty)), random_return=targets.random_return, optimal_return=targets.optimal_return)
    return row


def accuracy_table(folder: Path, spec_file: Path | None = None) -> pd.DataFrame:
    """One row per DPT initialisation of ``folder``: ``method, seed`` and :func:`measure`'s columns."""
    found = models(folder)
    if not found:
        raise ValueError(f"{folder / 'models'} holds no DPT initialisation (dpt/causal_dpt/oracle_dpt__seed*.zip)")
    targets = Targets(spec_of(folder, spec_file))
    th.set_num_threads(1)
    rows = []
    for method, seed, path in found:
        print(f"[dpt_accuracy] {path.name}", flush=True)
        rows.append(dict(method=method, seed=seed, **measure(DPT.load(path), targets, seed=seed)))
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("folder", type=Path, help="results folder of a *-dpt-fig grid")
    parser.add_argument("--out", type=Path, default=None, help=f"CSV to write (default: FOLDER/{OUT})")
    parser.add_argument("--spec-file", type=Path, default=None, help="experiment YAML (default: the package's)")
    args = parser.parse_args(argv)
    try:
        table = accuracy_table(args.folder, args.spec_file)
    except ValueError as err:
        print(f"dpt_accuracy: {err}", file=sys.stderr)
        return 2
    out = args.out if args.out is not None else args.folder / OUT
    atomic_write_csv(out, table)
    with pd.option_context("display.width", 200, "display.max_columns", 30, "display.precision", 3):
        print(table.to_string(index=False))
        print(table.drop(columns="seed").groupby("method", sort=False).mean().to_string())
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
