"""The paper's claims against the committed figure grids: numbers with 95% CIs and a mechanical verdict.

Reads the finished runs (``runs/{method}__task{t}__seed{s}.csv``) of the figure grids under ``results/`` and
writes ``claims.csv`` and ``claims.md``: for every claim of the paper (Fig. 1b, 6a, 6b, 7 j-l, 8) and the
shaping ablation, the paired difference ``a - b`` over the (task, seed) runs both methods have, of the mean
return over the whole run (the area under the learning curve) and over its first 20% of iterations
(``cfb_sb3.experiments.statistics``: 95% percentile bootstrap over runs, 10,000 resamples, fixed generator).

Verdicts, one from the whole-run interval (the headline) and one from the first 20%'s (the speed of the
start), by the same rules:

* a claim "a beats b": **reproduced** if the interval's lower bound is above 0, **reversed** if its upper
  bound is below 0, else **not reproduced** (no difference shown);
* "a is comparable to b" (Fig. 8): **consistent** unless the interval lies below 0 (**reversed**);
* "the gap narrows as confounding weakens" (Fig. 8): the weak grid's paired difference minus the strong
  grid's, paired again per (task, seed): **reproduced** if that interval lies below 0, **reversed** if above;
  **moot** where the strong grid shows no causal advantage to narrow (its own interval, over the same
  runs, not above 0).  The claim presupposes that advantage; without this rule a causal learner that
  falls further *behind* under weak confounding read as "narrowing" (corrected 2026-12-17, before the
  first weak grid was complete; the strong intervals are in ``claims.csv``'s ``strong_*`` columns);
* an oracle's ceiling over the causal learner (not a claim of the paper): **gap** / **no gap shown** /
  **causal above**;
* the shaping ablation and the mean-model ablation (descriptive, no claim of the paper): **causal ahead** /
  **no difference shown** / **causal behind** (the "causal" side is ``a``).

A row whose grid holds fewer than 10 paired runs or fewer than 300 adaptation iterations is marked
*interim*; a grid with no runs of a method, "not yet measured".  The thresholds are stated here, not tuned.

    python bench/claims.py --results results
"""

from __future__ import annotations

import argparse
import json
import sys
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from cfb_sb3.experiments.io import atomic_write_csv
from cfb_sb3.experiments.methods import METHODS
from cfb_sb3.experiments.statistics import bootstrap_interval, run_scores

FAMILIES = {
    "pick-up-key": ("Fig. 1b", "Pick-Up-Key"),
    "go-to-door": ("Fig. 6a", "Go-To-Door"),
    "go-to-goal": ("Fig. 6b", "Go-To-Goal"),
}
MIN_RUNS = 10
MIN_ITERATIONS = 300


@dataclass(frozen=True)
class Claim:
    """``a`` against ``b`` in ``grid``; ``kind`` is ``"beats"``, ``"comparable"``, ``"narrows"`` (then
    ``strong_grid`` is the strong-confounding grid the weak one's gap is compared with), ``"gap"`` (an
    oracle over the causal learner) or ``"describe"`` (no claim: the direction is reported)."""

    figure: str
    statement: str
    grid: str
    a: str
    b: str
    kind: str = "beats"
    strong_grid: str | None = None


def paper_claims() -> list[Claim]:
    """The claims, in the paper's order."""
    out: list[Claim] = []
    for fam, (fig, name) in FAMILIES.items():
        grid = f"{fam}-fig"
        out += [
            Claim(fig, f"{name}: Causal-MAML adapts faster than MAML", grid, "causal_maml", "maml"),
            Claim(fig, f"{name}: Causal-MAML adapts faster than PPO from scratch", grid, "causal_maml", "ppo"),
            Claim(
                "Fig. 7 d-f",
                f"{name}: causal pretrained PPO beats pretrained PPO",
                grid,
                "causal_pretrained_ppo",
                "pretrained_ppo",
            ),
            Claim("Fig. 7 d-f", f"{name}: causal pretrained PPO beats PPO from scratch", grid, "causal_pretrained_ppo", "ppo"),
            Claim("Fig. 7 g-i", f"{name}: Causal-RL² beats RL²", grid, "causal_rl2", "rl2"),
            Claim("Fig. 7 g-i", f"{name}: Causal-RL² beats PPO from scratch", grid, "causal_rl2", "ppo"),
            Claim(
                "ceiling",
                f"{name}: oracle pretrained PPO above causal (the bootstrap's gap)",
                grid,
                "oracle_pretrained_ppo",
                "causal_pretrained_ppo",
                "gap",
            ),
            Claim(
                "ceiling",
                f"{name}: oracle MAML above Causal-MAML (the bootstrap's gap)",
                grid,
                "oracle_maml",
                "causal_maml",
                "gap",
            ),
            Claim(
                "ablation",
                f"{name}: pretrained PPO in the posterior mean model against Algorithm 2's draws",
                grid,
                "causal_mean_pretrained_ppo",
                "causal_pretrained_ppo",
                "describe",
            ),
            Claim(
                "ablation",
                f"{name}: pretrained PPO in the posterior mean model against PPO from scratch",
                grid,
                "causal_mean_pretrained_ppo",
                "ppo",
                "describe",
            ),
        ]
    table1 = "pick-up-key-fig-table1"  # Fig. 1b's MAML rows at Table 1's 300 meta-iterations (the -fig: 3,000)
    out += [
        Claim(
            "Fig. 1b (Table 1)",
            "Pick-Up-Key, Table 1's MAML: Causal-MAML adapts faster than MAML",
            table1,
            "causal_maml",
            "maml",
        ),
        Claim(
            "Fig. 1b (Table 1)",
            "Pick-Up-Key, Table 1's MAML: Causal-MAML adapts faster than PPO",
            table1,
            "causal_maml",
            "ppo",
        ),
        Claim(
            "ceiling",
            "Pick-Up-Key, Table 1's MAML: oracle MAML above Causal-MAML",
            table1,
            "oracle_maml",
            "causal_maml",
            "gap",
        ),
    ]
    for fam, (_, name) in FAMILIES.items():
        out += [
            Claim("Fig. 7 j-l", f"{name}: Causal-DPT beats DPT", f"{fam}-dpt-fig", "causal_dpt", "dpt"),
            Claim("Fig. 7 j-l", f"{name}: Causal-DPT beats PPO from scratch", f"{fam}-dpt-fig", "causal_dpt", "ppo"),
            Claim("ceiling", f"{name}: oracle DPT above Causal-DPT", f"{fam}-dpt-fig", "oracle_dpt", "causal_dpt", "gap"),
        ]
    for fam, (_, name) in FAMILIES.items():
        weak = f"{fam}-weak-fig"
        out += [
            Claim(
                "Fig. 8",
                f"{name}, weak confounding: Causal-MAML comparable to MAML",
                weak,
                "causal_maml",
                "maml",
                "comparable",
            ),
            Claim(
                "Fig. 8",
                f"{name}: the Causal-MAML − MAML gap narrows as confounding weakens",
                weak,
                "causal_maml",
                "maml",
                "narrows",
                f"{fam}-fig",
            ),
            Claim(
                "Fig. 8 (pretrained)",
                f"{name}, weak confounding: causal pretrained PPO comparable to pretrained PPO",
                weak,
                "causal_pretrained_ppo",
                "pretrained_ppo",
                "comparable",
            ),
            Claim(
                "Fig. 8 (pretrained)",
                f"{name}: the causal − naive pretrained PPO gap narrows as confounding weakens",
                weak,
                "causal_pretrained_ppo",
                "pretrained_ppo",
                "narrows",
                f"{fam}-fig",
            ),
        ]
    for cost, grid in ((1, "pick-up-key-passage-cost-1"), (2, "pick-up-key-passage-cost-2"), (5, "pick-up-key-fig")):
        out += [
            Claim(
                "shaping ablation",
                f"Pick-Up-Key, passage cost {cost}: causal pretrained PPO beats pretrained PPO",
                grid,
                "causal_pretrained_ppo",
                "pretrained_ppo",
                "describe",
            ),
            Claim(
                "shaping ablation",
                f"Pick-Up-Key, passage cost {cost}: causal pretrained PPO beats PPO from scratch",
                grid,
                "causal_pretrained_ppo",
                "ppo",
                "describe",
            ),
        ]
    return out


def load_scores(folder: Path) -> pd.DataFrame:
    """Per-run scores of a grid's finished runs (an empty frame for a missing grid)."""
    files = sorted(p for p in (folder / "runs").glob("*__task*__seed*.csv") if not p.name.endswith(".timing.csv"))
    if not files:
        return pd.DataFrame(columns=["method", "task", "seed", "mean_return", "early_return"])
    return run_scores(pd.concat([pd.read_csv(p) for p in files], ignore_index=True))


def adaptation_iterations(folder: Path) -> int | None:
    """The grid's adaptation iterations from its manifest (``None`` without one)."""
    path = folder / "manifest.json"
    return int(json.loads(path.read_text())["spec"]["adaptation_iterations"]) if path.is_file() else None


def paired(scores: pd.DataFrame, a: str, b: str) -> pd.DataFrame:
    """``a``'s and ``b``'s runs merged on (task, seed), with the differences of both scores."""
    m = scores[scores.method == a].merge(scores[scores.method == b], on=["task", "seed"], suffixes=("_a", "_b"))
    for s in ("mean_return", "early_return"):
        m[s] = m[f"{s}_a"] - m[f"{s}_b"]
    return m[["task", "seed", "mean_return", "early_return"]]


def verdict(kind: str, lo: float, hi: float) -> str:
    """The mechanical verdict of an interval (see the module docstring)."""
    if kind == "comparable":
        return "reversed" if hi < 0 else "consistent"
    if kind == "narrows":
        return "reproduced" if hi < 0 else ("reversed" if lo > 0 else "not reproduced")
    if kind == "gap":
        return "gap" if lo > 0 else ("causal above" if hi < 0 else "no gap shown")
    if kind == "describe":
        return "causal ahead" if lo > 0 else ("causal behind" if hi < 0 else "no difference shown")
    if kind != "beats":
        raise ValueError(f"unknown claim kind {kind!r}; expected beats, comparable, narrows, gap or describe")
    return "reproduced" if lo > 0 else ("reversed" if hi < 0 else "not reproduced")


def evaluate(claims: list[Claim], results: Path, seed: int = 0) -> pd.DataFrame:
    """One row per claim: n, the whole-run and early differences with intervals, the verdict."""
    cache: dict[str, pd.DataFrame] = {}

    def scores(grid: str) -> pd.DataFrame:
        if grid not in cache:
            cache[grid] = load_scores(results / grid)
        return cache[grid]

    rows = []
    for c in claims:
        d = paired(scores(c.grid), c.a, c.b)
        if c.kind == "narrows" and c.strong_grid is not None:
            strong = paired(scores(c.strong_grid), c.a, c.b)
            d = d.merge(strong, on=["task", "seed"], suffixes=("", "_strong"))
            for s in ("mean_return", "early_return"):
                d[s] = d[s] - d[f"{s}_strong"]
        rec: dict[str, object] = {
            "figure": c.figure,
            "claim": c.statement,
            "grid": c.grid,
            "a": c.a,
            "b": c.b,
            "kind": c.kind,
            "n": len(d),
        }
        if d.empty:
            rec["verdict"] = "not yet measured"
            rows.append(rec)
            continue
        rng = np.random.default_rng([seed, zlib.crc32(c.statement.encode())])  # a row's interval ignores the others
        for s, key in (("mean_return", "whole"), ("early_return", "early")):
            lo, hi = bootstrap_interval(d[s].to_numpy(), rng)
            rec.update({key: float(d[s].mean()), f"{key}_lo": lo, f"{key}_hi": hi})
        # the strong grid's own advantage over the same runs (drawn after: the intervals above keep their draws)
        if c.kind == "narrows":
            for s, key in (("mean_return", "whole"), ("early_return", "early")):
                lo, hi = bootstrap_interval(d[f"{s}_strong"].to_numpy(), rng)
                rec.update({f"strong_{key}": float(d[f"{s}_strong"].mean()), f"strong_{key}_lo": lo, f"strong_{key}_hi": hi})
        its = adaptation_iterations(results / c.grid)
        interim = len(d) < MIN_RUNS or (its is not None and its < MIN_ITERATIONS)
        for key in ("whole", "early"):
            v = verdict(c.kind, float(rec[f"{key}_lo"]), float(rec[f"{key}_hi"]))  # type: ignore[arg-type]
            if c.kind == "narrows" and not float(rec[f"strong_{key}_lo"]) > 0:  # type: ignore[arg-type]
                v = "moot (no advantage under strong confounding)"
            rec[f"verdict_{key}" if key == "early" else "verdict"] = f"{v} (interim, n = {len(d)})" if interim else v
        rows.append(rec)
    return pd.DataFrame(rows)


def label(method: str) -> str:
    """The method's legend label from the registry (the name itself for an unknown one)."""
    return METHODS[method].label if method in METHODS else method


def to_markdown(table: pd.DataFrame) -> str:
    """The claims table as markdown (differences a − b with [95% CI])."""

    def ci(r: pd.Series, key: str) -> str:
        return "" if pd.isna(r.get(key)) else f"{r[key]:+.2f} [{r[f'{key}_lo']:+.2f}, {r[f'{key}_hi']:+.2f}]"

    lines = [
        "| figure | claim | grid | a − b | n | whole run | first 20% | verdict (whole run) | verdict (first 20%) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for _, r in table.iterrows():
        diff = f"{label(r.a)} − {label(r.b)}" + (" (weak − strong)" if r.kind == "narrows" else "")
        early = r.get("verdict_early") if isinstance(r.get("verdict_early"), str) else ""
        cells = [r.figure, r.claim, f"`{r.grid}`", diff, str(r.n), ci(r, "whole"), ci(r, "early"), r.verdict, early]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", default="results", help="the folder holding the grids")
    parser.add_argument("--out", default=None, help="where claims.csv / claims.md go (default: --results)")
    args = parser.parse_args(argv)
    results = Path(args.results)
    out = Path(args.out) if args.out else results
    table = evaluate(paper_claims(), results)
    atomic_write_csv(out / "claims.csv", table)
    header = (
        "# The paper's claims against the committed grids\n\n"
        "Written by `python bench/claims.py --results results` from the grids' `runs/*.csv`; the rules are in "
        "`bench/claims.py`'s docstring.  Differences are paired per (target task, seed), mean return over the "
        "run, 95% bootstrap interval over runs.\n\n"
    )
    tmp = out / ".claims.md.tmp"
    tmp.write_text(header + to_markdown(table))
    tmp.replace(out / "claims.md")
    print(to_markdown(table), file=sys.stdout)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
