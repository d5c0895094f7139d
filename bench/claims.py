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

**Every kind of claim** (issue 29; rules fixed 2026-12-21, before any ``-paper`` grid had a run).  Beside the area
under the curve, every claim of Figs. 1b, 6a, 6b, 7 and 8 (``beats``, ``comparable``, ``narrows``) has one row
per kind (``measure`` in ``claims.csv``), from per-run values (``cfb_sb3.experiments.statistics``), paired per
(task, seed):

* **early speed** (``speed_50``, ``speed_90``): iterations until the run's trailing 10-iteration moving mean
  first reaches 50% / 90% of its target task's wind-blind optimum, censored at the run's end (a run that
  never reaches it counts as its last iteration, so the per-method mean is the *restricted* mean; the
  fraction of runs reaching it is reported beside).  The value is ``b``'s time − ``a``'s (the iterations
  ``a`` saves: positive favours ``a``).  The optimum is the *undiscounted* episode return (what the curves
  measure) of the task's wind-blind optimal policy, planned with the agents' discount (the task's
  ``gamma`` = 0.99, Tables 1-3: the policy the agents' objective makes optimal, whose discounted value is
  ``init_diagnostics.csv``'s ``optimum``, checked to 1e-6) and evaluated exactly with γ = 1 in the grid's
  env (its manifest's ``confounding`` and ``passage_cost``);
* **final level** (``final_return``, ``final_success``): the mean return and the success rate over the last
  10% of iterations, ``a − b``;
* **variance** (``sd_whole``, ``sd_early``): the across-run standard deviation of ``a``'s per-run mean return
  over ``b``'s (whole run, first 20%), over the paired runs; ``a`` beats ``b`` when its SD is lower.

For ``fails`` claims ("MAML, pretrained PPO and RL² fail to learn"), one row (``measure`` ``fails_to_learn``):
the naive method's final success rate (last 10%) − PPO's, paired: **reproduced** if the interval lies below 0,
**reversed** if above, else **not reproduced**.  The other kinds take the verdicts above on the interval
oriented so that positive favours ``a`` (for the SD ratio: ``1 − ratio``): ``beats`` → reproduced / reversed /
not reproduced, ``comparable`` → consistent / reversed, ``narrows`` (the weak − strong difference of the
paired values, per (task, seed); not for the SD ratio) → reproduced / reversed / not reproduced, or moot.
The ceiling, ablation and shaping rows stay area-only (no claim of the paper).

**Intervals**: beside each one-level interval (runs resampled, ``*_lo``/``*_hi``, ``verdict``), a two-level
interval (``*_lo_2l``/``*_hi_2l``, ``verdict_2l``): resample the meta-training seeds with replacement, then the
target tasks within each drawn seed, so the seed-to-seed spread of the meta-initialisations is in it.  The
two-level verdict is the headline of the new kinds; the area rows keep their one-level verdicts and gain
two-level ones.

The ``-paper`` grids (appendix D's 4,000 iterations, 5 tasks × 3 seeds) carry the same claims; a row is also
*interim* while its grid holds fewer paired runs than its manifest plans (target tasks × seeds, 15).

    python bench/claims.py --results results
"""

from __future__ import annotations

import argparse
import json
import sys
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from cfb_sb3.experiments.io import atomic_write_csv
from cfb_sb3.experiments.methods import METHODS
from cfb_sb3.experiments.statistics import (
    adaptation_measures,
    bootstrap_interval,
    run_scores,
    sd_ratio,
    sd_ratio_interval,
    two_level_interval,
)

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
    oracle over the causal learner), ``"describe"`` (no claim: the direction is reported) or ``"fails"`` (``a``, a
    naive learner, ends below ``b``, PPO from scratch: :func:`evaluate_kinds` only)."""

    figure: str
    statement: str
    grid: str
    a: str
    b: str
    kind: str = "beats"
    strong_grid: str | None = None


def family_claims(fam: str, grid: str, suffix: str = "") -> list[Claim]:
    """Figs. 1b / 6a / 6b and 7 a-i's "beats" claims of one family on ``grid`` (``suffix`` ends each statement)."""
    fig, name = FAMILIES[fam]
    return [
        Claim(fig, f"{name}: Causal-MAML adapts faster than MAML{suffix}", grid, "causal_maml", "maml"),
        Claim(fig, f"{name}: Causal-MAML adapts faster than PPO from scratch{suffix}", grid, "causal_maml", "ppo"),
        Claim(
            "Fig. 7 d-f",
            f"{name}: causal pretrained PPO beats pretrained PPO{suffix}",
            grid,
            "causal_pretrained_ppo",
            "pretrained_ppo",
        ),
        Claim(
            "Fig. 7 d-f", f"{name}: causal pretrained PPO beats PPO from scratch{suffix}", grid, "causal_pretrained_ppo", "ppo"
        ),
        Claim("Fig. 7 g-i", f"{name}: Causal-RL² beats RL²{suffix}", grid, "causal_rl2", "rl2"),
        Claim("Fig. 7 g-i", f"{name}: Causal-RL² beats PPO from scratch{suffix}", grid, "causal_rl2", "ppo"),
    ]


#: the naive learners each family's text says "fail to learn" / "fail to discover the correct path" / "are unable
#: to converge" (§4: Fig. 1b names MAML, pretrained PPO and RL²; Fig. 6a the same; Fig. 6b pretrained PPO and RL²,
#: "MAML is able to identify the correct path")
FAILING = {
    "pick-up-key": ("maml", "pretrained_ppo", "rl2"),
    "go-to-door": ("maml", "pretrained_ppo", "rl2"),
    "go-to-goal": ("pretrained_ppo", "rl2"),
}
#: the -paper grids (appendix D's protocol) and the suffix of their statements
PROTOCOL_GRIDS = {
    "pick-up-key-paper": ("pick-up-key", " [paper protocol]"),
    "go-to-door-paper": ("go-to-door", " [paper protocol]"),
    "go-to-goal-paper": ("go-to-goal", " [paper protocol]"),
    "pick-up-key-paper-passage-cost-5": ("pick-up-key", " [paper protocol, passage cost 5]"),
}


def fails_claims(fam: str, grid: str, suffix: str = "") -> list[Claim]:
    """The family's "fails to learn" claims on ``grid``: each naive learner of :data:`FAILING` against PPO."""
    fig, name = FAMILIES[fam]
    return [
        Claim(fig, f"{name}: {label(m)} fails to learn (final success below PPO's){suffix}", grid, m, "ppo", "fails")
        for m in FAILING[fam]
    ]


def dpt_claims(fam: str, grid: str, suffix: str = "") -> list[Claim]:
    """Fig. 7 j-l's two claims of one family on ``grid``."""
    name = FAMILIES[fam][1]
    return [
        Claim("Fig. 7 j-l", f"{name}: Causal-DPT beats DPT{suffix}", grid, "causal_dpt", "dpt"),
        Claim("Fig. 7 j-l", f"{name}: Causal-DPT beats PPO from scratch{suffix}", grid, "causal_dpt", "ppo"),
    ]


def protocol_claims() -> list[Claim]:
    """The claims on the ``-paper`` grids (4,000 iterations): Figs. 1b / 6 / 7 a-l's "beats" claims."""
    out: list[Claim] = []
    for grid, (fam, suffix) in PROTOCOL_GRIDS.items():
        out += family_claims(fam, grid, suffix) + dpt_claims(fam, grid, suffix)
    return out


def kind_claims() -> list[Claim]:
    """The claims that get every kind of row: the paper's ``beats``/``comparable``/``narrows`` claims, the
    ``-paper`` grids', and the "fails to learn" claims of the ``-fig``, Table 1 and ``-paper`` grids."""
    out = [c for c in paper_claims() + protocol_claims() if c.kind in ("beats", "comparable", "narrows")]
    for fam in FAMILIES:
        out += fails_claims(fam, f"{fam}-fig")
    out += [
        Claim(
            "Fig. 1b (Table 1)",
            "Pick-Up-Key, Table 1's MAML: MAML fails to learn (final success below PPO's)",
            "pick-up-key-fig-table1",
            "maml",
            "ppo",
            "fails",
        ),
    ]
    for grid, (fam, suffix) in PROTOCOL_GRIDS.items():
        out += fails_claims(fam, grid, suffix)
    return out


def paper_claims() -> list[Claim]:
    """The claims, in the paper's order."""
    out: list[Claim] = []
    for fam, (_, name) in FAMILIES.items():
        grid = f"{fam}-fig"
        out += family_claims(fam, grid)
        out += [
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
            *dpt_claims(fam, f"{fam}-dpt-fig"),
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


def load_curves(folder: Path) -> pd.DataFrame:
    """A grid's finished runs' curves, concatenated (an empty frame for a missing grid)."""
    files = sorted(p for p in (folder / "runs").glob("*__task*__seed*.csv") if not p.name.endswith(".timing.csv"))
    return pd.concat([pd.read_csv(p) for p in files], ignore_index=True) if files else pd.DataFrame()


def load_scores(folder: Path) -> pd.DataFrame:
    """Per-run scores of a grid's finished runs (an empty frame for a missing grid)."""
    curves = load_curves(folder)
    if curves.empty:
        return pd.DataFrame(columns=["method", "task", "seed", "mean_return", "early_return"])
    return run_scores(curves)


def manifest_spec(folder: Path) -> dict | None:
    """The grid's spec from its ``manifest.json`` (``None`` without one)."""
    path = folder / "manifest.json"
    return json.loads(path.read_text())["spec"] if path.is_file() else None


def adaptation_iterations(folder: Path) -> int | None:
    """The grid's adaptation iterations from its manifest (``None`` without one)."""
    spec = manifest_spec(folder)
    return None if spec is None else int(spec["adaptation_iterations"])


def planned_runs(folder: Path) -> int | None:
    """Runs per method the grid's manifest plans (target tasks × seeds; ``None`` if it does not say)."""
    spec = manifest_spec(folder) or {}
    return len(spec["target_tasks"]) * len(spec["seeds"]) if "target_tasks" in spec and "seeds" in spec else None


def is_interim(n: int, folder: Path) -> bool:
    """Fewer than :data:`MIN_RUNS` paired runs, than the manifest plans, or fewer than :data:`MIN_ITERATIONS`."""
    its, planned = adaptation_iterations(folder), planned_runs(folder)
    return n < MIN_RUNS or (its is not None and its < MIN_ITERATIONS) or (planned is not None and n < planned)


def task_optima(folder: Path, tasks: list[int]) -> pd.DataFrame:
    """The wind-blind optimum of each target task of a grid: ``optimum`` (discounted) and ``optimum_undiscounted``.

    The optimal policy is planned with the task's discount (γ = 0.99, the agents'), then evaluated exactly with
    that γ and with γ = 1 (the undiscounted episode return the curves record), in the grid's env (its
    manifest's ``env_id``, ``confounding``, ``passage_cost``).  Where ``init_diagnostics.csv`` records the
    discounted optimum, it must agree to 1e-6 (else the env was compiled wrong).
    """
    from windy_minigrid.core import PASSAGE_COST

    from cfb_sb3 import compile_task

    spec = manifest_spec(folder)
    if spec is None or "env_id" not in spec:
        raise ValueError(f"{folder} has runs but no manifest.json naming its env_id: the tasks' optima need the env")
    kwargs: dict[str, Any] = {"confounding": spec.get("confounding", "strong")}
    if spec.get("passage_cost") is not None and float(spec["passage_cost"]) != PASSAGE_COST:
        kwargs["passage_cost"] = float(spec["passage_cost"])  # as ExperimentSpec.env_kwargs: the default stays implicit
    diag_path = folder / "init_diagnostics.csv"
    diag = pd.read_csv(diag_path) if diag_path.is_file() else pd.DataFrame(columns=["task", "optimum"])
    rows = []
    for task in sorted(tasks):
        cmdp = compile_task(spec["env_id"], int(task), domain="target", **kwargs)
        policy = cmdp.optimal_policy()
        disc, undisc = cmdp.evaluate(policy), cmdp.evaluate(policy, gamma=1.0)
        recorded = diag.loc[diag["task"] == task, "optimum"].to_numpy(dtype=float)
        if len(recorded) and not np.allclose(recorded, disc, rtol=0.0, atol=1e-6):
            raise ValueError(
                f"{diag_path}: task {task}'s recorded optimum {recorded.min():.6f}..{recorded.max():.6f} is not the "
                f"compiled task's {disc:.6f} ({spec['env_id']}, {kwargs})"
            )
        rows.append({"task": int(task), "optimum": disc, "optimum_undiscounted": undisc})
    return pd.DataFrame(rows, columns=["task", "optimum", "optimum_undiscounted"])


class Grid:
    """One results folder's runs, loaded once: its curves, per-run scores and measures (``results / name``)."""

    def __init__(self, results: Path, name: str) -> None:
        self.folder = results / name
        self.curves = load_curves(self.folder)
        self._runs: pd.DataFrame | None = None
        self.optima = pd.DataFrame(columns=["task", "optimum", "optimum_undiscounted"])

    def scores(self) -> pd.DataFrame:
        """:func:`run_scores` of the runs (the area rows' per-run values)."""
        if self.curves.empty:
            return pd.DataFrame(columns=["method", "task", "seed", "mean_return", "early_return"])
        return run_scores(self.curves)

    def runs(self) -> pd.DataFrame:
        """One row per run: :func:`run_scores` and :func:`adaptation_measures` at the tasks' undiscounted optima."""
        if self._runs is None:
            if self.curves.empty:
                cols = ["time_to_50", "reached_50", "time_to_90", "reached_90", "final_level_return", "final_level_success"]
                self._runs = pd.DataFrame(columns=["method", "task", "seed", "mean_return", "early_return", *cols])
            else:
                self.optima = task_optima(self.folder, sorted(int(t) for t in self.curves["task"].unique()))
                optima = dict(zip(self.optima["task"], self.optima["optimum_undiscounted"], strict=True))
                self._runs = self.scores().merge(adaptation_measures(self.curves, optima), on=["method", "task", "seed"])
        return self._runs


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
    if kind == "fails":  # a (naive) − b (PPO): the claim is that a ends below b
        return "reproduced" if hi < 0 else ("reversed" if lo > 0 else "not reproduced")
    if kind != "beats":
        raise ValueError(f"unknown claim kind {kind!r}; expected beats, comparable, narrows, gap, describe or fails")
    return "reproduced" if lo > 0 else ("reversed" if hi < 0 else "not reproduced")


MOOT = "moot (no advantage under strong confounding)"


def _verdicts(kind: str, interval: tuple[float, float], strong: tuple[float, float] | None, interim: bool, n: int) -> str:
    """:func:`verdict` of an interval, ``moot`` for a narrowing without a strong advantage, marked interim."""
    v = verdict(kind, *interval)
    if kind == "narrows" and strong is not None and not strong[0] > 0:
        v = MOOT
    return f"{v} (interim, n = {n})" if interim else v


def _two_level_areas(d: pd.DataFrame, c: Claim, seed: int) -> dict[str, float]:
    """The area rows' two-level intervals, from a generator of their own (the one-level draws are unchanged)."""
    rng = np.random.default_rng([seed, zlib.crc32(c.statement.encode()), 2])
    out: dict[str, float] = {}
    sources = ("", "_strong") if c.kind == "narrows" else ("",)
    for src in sources:
        for s, key in (("mean_return", "whole"), ("early_return", "early")):
            lo, hi = two_level_interval(d[f"{s}{src}"].to_numpy(), d["seed"].to_numpy(), rng)
            prefix = "strong_" if src else ""
            out[f"{prefix}{key}_lo_2l"], out[f"{prefix}{key}_hi_2l"] = lo, hi
    return out


def evaluate(claims: list[Claim], results: Path, seed: int = 0, grids: dict[str, Grid] | None = None) -> pd.DataFrame:
    """One row per claim: n, the whole-run and early differences with intervals (one- and two-level), the verdicts."""
    cache: dict[str, Grid] = {} if grids is None else grids

    def scores(grid: str) -> pd.DataFrame:
        if grid not in cache:
            cache[grid] = Grid(results, grid)
        return cache[grid].scores()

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
        rec.update(_two_level_areas(d, c, seed))
        interim = is_interim(len(d), results / c.grid)
        for key in ("whole", "early"):
            name = "verdict_early" if key == "early" else "verdict"
            for tag in ("", "_2l"):
                interval = (float(rec[f"{key}_lo{tag}"]), float(rec[f"{key}_hi{tag}"]))  # type: ignore[arg-type]
                strong = None
                if c.kind == "narrows":
                    strong = (float(rec[f"strong_{key}_lo{tag}"]), float(rec[f"strong_{key}_hi{tag}"]))  # type: ignore[arg-type]
                rec[f"{name}{tag}"] = _verdicts(c.kind, interval, strong, interim, len(d))
        rows.append(rec)
    return pd.DataFrame(rows)


#: ``claims.csv``'s columns before the kinds of claim, in their order (the new columns follow them)
AREA_COLUMNS = [
    *("figure", "claim", "grid", "a", "b", "kind", "n"),
    *("whole", "whole_lo", "whole_hi", "early", "early_lo", "early_hi", "verdict", "verdict_early"),
    *("strong_whole", "strong_whole_lo", "strong_whole_hi", "strong_early", "strong_early_lo", "strong_early_hi"),
]
#: the per-run column each kind of row reads (:func:`evaluate_kinds`)
RUN_COLUMNS = {
    "speed_50": "time_to_50",
    "speed_90": "time_to_90",
    "final_return": "final_level_return",
    "final_success": "final_level_success",
    "fails_to_learn": "final_level_success",
    "sd_whole": "mean_return",
    "sd_early": "early_return",
}
#: what each kind of row reports (its value's orientation: positive favours ``a`` except ``fails_to_learn``)
MEASURES = {
    "speed_50": "iterations to 50% of the optimum: b − a (iterations a saves)",
    "speed_90": "iterations to 90% of the optimum: b − a (iterations a saves)",
    "final_return": "final level: mean return over the last 10%, a − b",
    "final_success": "final level: success rate over the last 10%, a − b",
    "fails_to_learn": "final success rate (last 10%), naive − PPO",
    "sd_whole": "across-run SD of the mean return, a / b (whole run)",
    "sd_early": "across-run SD of the mean return, a / b (first 20%)",
}
#: the rows each kind of claim gets beside its area row (``fails``: only its own)
KIND_MEASURES = {
    "beats": ("speed_50", "speed_90", "final_return", "final_success", "sd_whole", "sd_early"),
    "comparable": ("speed_50", "speed_90", "final_return", "final_success", "sd_whole", "sd_early"),
    "narrows": ("speed_50", "speed_90", "final_return", "final_success"),
    "fails": ("fails_to_learn",),
}


def _differences(runs: pd.DataFrame, a: str, b: str, measure: str) -> pd.DataFrame:
    """Per (task, seed) pair: ``a``'s and ``b``'s value of ``measure``'s column and the oriented difference ``d``."""
    col = RUN_COLUMNS[measure]
    extra = [f"reached_{measure[-2:]}"] if measure.startswith("speed") else []
    keep = ["task", "seed", col, *extra]
    m = runs.loc[runs.method == a, keep].merge(runs.loc[runs.method == b, keep], on=["task", "seed"], suffixes=("_a", "_b"))
    m = m.rename(columns={f"{col}_a": "value_a", f"{col}_b": "value_b"})
    m["d"] = m["value_b"] - m["value_a"] if measure.startswith("speed") else m["value_a"] - m["value_b"]
    return m.sort_values(["seed", "task"]).reset_index(drop=True)


def evaluate_kinds(claims: list[Claim], results: Path, seed: int = 0, grids: dict[str, Grid] | None = None) -> pd.DataFrame:
    """One row per (claim, kind of row of :data:`KIND_MEASURES`): n, ``a``'s and ``b``'s values, the value with
    its one-level (``lo``, ``hi``) and two-level (``lo_2l``, ``hi_2l``) intervals, the verdicts."""
    cache: dict[str, Grid] = {} if grids is None else grids

    def runs(grid: str) -> pd.DataFrame:
        if grid not in cache:
            cache[grid] = Grid(results, grid)
        return cache[grid].runs()

    rows = []
    for c in claims:
        if c.kind not in KIND_MEASURES:
            raise ValueError(f"claim kind {c.kind!r} has no kinds of row; expected one of {sorted(KIND_MEASURES)}")
        for measure in KIND_MEASURES[c.kind]:
            d = _differences(runs(c.grid), c.a, c.b, measure)
            strong = None
            if c.kind == "narrows" and c.strong_grid is not None:
                strong = _differences(runs(c.strong_grid), c.a, c.b, measure)[["task", "seed", "d"]]
                d = d.merge(strong, on=["task", "seed"], suffixes=("", "_strong"))
                d["d"] = d["d"] - d["d_strong"]
            rec: dict[str, object] = {
                "figure": c.figure,
                "claim": c.statement,
                "grid": c.grid,
                "a": c.a,
                "b": c.b,
                "kind": c.kind,
                "n": len(d),
                "measure": measure,
            }
            if d.empty:
                rows.append({**rec, "verdict": "not yet measured", "verdict_2l": "not yet measured"})
                continue
            key = [seed, zlib.crc32(c.statement.encode()), zlib.crc32(measure.encode())]
            rng1, rng2 = np.random.default_rng([*key, 1]), np.random.default_rng([*key, 2])
            seeds = d["seed"].to_numpy()
            if measure.startswith("sd_"):
                a_vals, b_vals = d["value_a"].to_numpy(dtype=float), d["value_b"].to_numpy(dtype=float)
                value = sd_ratio(a_vals, b_vals)
                lo, hi = sd_ratio_interval(a_vals, b_vals, rng1)
                lo2, hi2 = sd_ratio_interval(a_vals, b_vals, rng2, clusters=seeds)
                rec.update(a_value=float(np.std(a_vals, ddof=1)), b_value=float(np.std(b_vals, ddof=1)))
                oriented, oriented2 = (1 - hi, 1 - lo), (1 - hi2, 1 - lo2)  # a lower SD favours a
            else:
                value = float(d["d"].mean())
                lo, hi = bootstrap_interval(d["d"].to_numpy(), rng1)
                lo2, hi2 = two_level_interval(d["d"].to_numpy(), seeds, rng2)
                rec.update(a_value=float(d["value_a"].mean()), b_value=float(d["value_b"].mean()))
                if measure.startswith("speed"):
                    p = measure[-2:]
                    rec.update(a_reached=float(d[f"reached_{p}_a"].mean()), b_reached=float(d[f"reached_{p}_b"].mean()))
                oriented, oriented2 = (lo, hi), (lo2, hi2)
            rec.update(value=value, lo=lo, hi=hi, lo_2l=lo2, hi_2l=hi2)
            strong1 = strong2 = None
            if strong is not None:
                s = d["d_strong"].to_numpy()
                strong1, strong2 = bootstrap_interval(s, rng1), two_level_interval(s, seeds, rng2)
                rec.update(strong_value=float(s.mean()), strong_lo=strong1[0], strong_hi=strong1[1])
                rec.update(strong_lo_2l=strong2[0], strong_hi_2l=strong2[1])
            interim = is_interim(len(d), results / c.grid)
            rec["verdict"] = _verdicts(c.kind, oriented, strong1, interim, len(d))
            rec["verdict_2l"] = _verdicts(c.kind, oriented2, strong2, interim, len(d))
            rows.append(rec)
    return pd.DataFrame(rows)


def width_ratios(auc: pd.DataFrame, kinds: pd.DataFrame) -> pd.DataFrame:
    """Each finite interval's two-level width over its one-level width: ``measure`` and ``ratio`` per interval."""
    pieces = []
    for key in ("whole", "early"):
        if f"{key}_lo_2l" in auc:
            w1, w2 = auc[f"{key}_hi"] - auc[f"{key}_lo"], auc[f"{key}_hi_2l"] - auc[f"{key}_lo_2l"]
            pieces.append(pd.DataFrame({"measure": f"auc_{key}", "ratio": w2 / w1}))
    if "lo_2l" in kinds:
        ratio = (kinds["hi_2l"] - kinds["lo_2l"]) / (kinds["hi"] - kinds["lo"])
        pieces.append(pd.DataFrame({"measure": kinds["measure"], "ratio": ratio}))
    out = pd.concat(pieces, ignore_index=True) if pieces else pd.DataFrame(columns=["measure", "ratio"])
    return out[np.isfinite(out["ratio"].astype(float))].reset_index(drop=True)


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


def _short(v: object) -> str:
    """A verdict for the matrix: without its parenthesis, interim marked †."""
    if not isinstance(v, str):
        return ""
    return v.split(" (")[0] + (" †" if "interim" in v else "")


def _fmt(measure: str, x: float) -> str:
    if pd.isna(x):
        return ""
    if measure.startswith("speed"):
        return f"{x:+.0f}"
    return f"{x:.2f}" if measure.startswith("sd_") else f"{x:+.2f}"


def _ci(measure: str, r: pd.Series, lo: str, hi: str) -> str:
    return "" if pd.isna(r.get(lo)) else f"[{_fmt(measure, r[lo])}, {_fmt(measure, r[hi])}]"


def matrix_markdown(auc: pd.DataFrame, kinds: pd.DataFrame) -> str:
    """One row per claim, one column per kind of row: the two-level verdicts."""
    cols = ["auc_whole", "auc_early", *MEASURES]
    heads = ["area", "area, first 20%", "to 50%", "to 90%", "final return", "final success", "fails to learn", "SD"]
    heads.append("SD, first 20%")
    lines = ["| figure | claim | grid | n | " + " | ".join(heads) + " |", "|---" * (4 + len(heads)) + "|"]
    keys = ["figure", "claim", "grid", "n"]
    claims = pd.concat([auc[keys], kinds[keys]]).drop_duplicates("claim")
    for _, c in claims.iterrows():
        cells: dict[str, str] = {}
        a = auc[auc.claim == c.claim]
        if len(a):
            r = a.iloc[0]
            cells["auc_whole"] = _short(r.get("verdict_2l", r.verdict)) or _short(r.verdict)
            cells["auc_early"] = _short(r.get("verdict_early_2l"))
        for _, r in kinds[kinds.claim == c.claim].iterrows():
            cells[r.measure] = _short(r.verdict_2l)
        n = max(int(c.n), int(kinds.loc[kinds.claim == c.claim, "n"].max()) if (kinds.claim == c.claim).any() else 0)
        lines.append("| " + " | ".join([c.figure, c.claim, f"`{c.grid}`", str(n), *(cells.get(k, "") for k in cols)]) + " |")
    return "\n".join(lines) + "\n"


def auc_two_level_markdown(auc: pd.DataFrame) -> str:
    """The area rows' one- and two-level intervals side by side (measured rows only)."""
    lines = [
        "| figure | claim | grid | a − b | n | whole run [one-level] | [two-level] | first 20% [one-level] | [two-level] "
        "| verdict (whole, two-level) | verdict (first 20%, two-level) |",
        "|---" * 11 + "|",
    ]
    for _, r in auc[auc.n > 0].iterrows():
        diff = f"{label(r.a)} − {label(r.b)}" + (" (weak − strong)" if r.kind == "narrows" else "")
        cells = [r.figure, r.claim, f"`{r.grid}`", diff, str(r.n)]
        for key in ("whole", "early"):
            one, two = _ci("auc", r, f"{key}_lo", f"{key}_hi"), _ci("auc", r, f"{key}_lo_2l", f"{key}_hi_2l")
            cells += [f"{r[key]:+.2f} {one}", two]
        cells += [r.verdict_2l, r.verdict_early_2l]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _side(r: pd.Series, x: str) -> str:
    """``x``'s (``a`` / ``b``) value in a row: a mean or SD, or a restricted mean time with the fraction reaching."""
    v = r[f"{x}_value"]
    if not r.measure.startswith("speed"):
        return f"{v:.2f}"
    return f"{v:.0f} ({r[f'{x}_reached']:.2f})" + (", weak grid" if r.kind == "narrows" else "")


def kinds_markdown(kinds: pd.DataFrame, measures: tuple[str, ...]) -> str:
    """The rows of ``measures`` (measured rows only): a's and b's values, the value, both intervals, both verdicts."""
    speed = any(m.startswith("speed") for m in measures)
    reach = " (fraction reaching)" if speed else ""
    lines = [
        f"| figure | claim | grid | a vs b | measure | n | a{reach} | b{reach} | value [one-level] | [two-level] "
        "| verdict (two-level) | verdict (one-level) |",
        "|---" * 12 + "|",
    ]
    for _, r in kinds[(kinds.n > 0) & kinds.measure.isin(measures)].iterrows():
        m = r.measure
        vs = f"{label(r.a)} vs {label(r.b)}" + (" (weak − strong)" if r.kind == "narrows" else "")
        cells = [r.figure, r.claim, f"`{r.grid}`", vs, MEASURES[m], str(r.n), _side(r, "a"), _side(r, "b")]
        cells += [f"{_fmt(m, r.value)} {_ci(m, r, 'lo', 'hi')}", _ci(m, r, "lo_2l", "hi_2l"), r.verdict_2l, r.verdict]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def optima_markdown(grids: dict[str, Grid]) -> str:
    """The tasks' optima per grid with runs: discounted (``init_diagnostics.csv``'s) and undiscounted (the thresholds')."""
    lines = ["| grid | task | optimum (γ = 0.99) | undiscounted (γ = 1): the thresholds' 100% |", "|---|---|---|---|"]
    for name, g in sorted(grids.items()):
        for _, r in g.optima.iterrows():
            lines.append(f"| `{name}` | {int(r.task)} | {r.optimum:.4f} | {r.optimum_undiscounted:.4f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", default="results", help="the folder holding the grids")
    parser.add_argument("--out", default=None, help="where claims.csv / claims.md go (default: --results)")
    args = parser.parse_args(argv)
    results = Path(args.results)
    out = Path(args.out) if args.out else results
    grids: dict[str, Grid] = {}
    old = paper_claims()
    auc = evaluate(old + protocol_claims(), results, grids=grids)
    kinds = evaluate_kinds(kind_claims(), results, grids=grids)
    table = pd.concat([auc.assign(measure="auc"), kinds], ignore_index=True)
    table = table[[c for c in AREA_COLUMNS if c in table] + [c for c in table if c not in AREA_COLUMNS]]
    atomic_write_csv(out / "claims.csv", table)
    ratios = width_ratios(auc, kinds)
    per = ratios.groupby("measure", sort=False)["ratio"].median()
    interim = sorted({r.grid for r in table.itertuples() if "interim" in str(r.verdict)})
    unmeasured = sorted({r.grid for r in table.itertuples() if r.verdict == "not yet measured"} - set(table.grid[table.n > 0]))
    header = (
        "# The paper's claims against the committed grids\n\n"
        "Written by `python bench/claims.py --results results` from the grids' `runs/*.csv`; the rules are in "
        "`bench/claims.py`'s docstring.  Differences are paired per (target task, seed), mean return over the "
        "run, 95% bootstrap interval over runs.\n\n"
        "Every kind of claim: the area under the curve (whole run, first 20%), early speed (iterations until a run's "
        "10-iteration moving mean first reaches 50% / 90% of its task's undiscounted wind-blind optimum, censored at "
        "the run's end: restricted means), the final level (last 10% of iterations: mean return, success rate), "
        "\"fails to learn\" (a naive learner's final success rate − PPO's) and variance (across-run SD ratio).  "
        "Two-level intervals resample the meta-training seeds, then the target tasks within each seed (both with "
        "replacement), so the seeds' spread is in them.  Read their extra width with care: resampling at both levels "
        "widens an interval a little even where the seeds do not differ (the within-seed spread enters at both "
        "levels), and with the 2 seeds of the 300-iteration grids the seed level has only 3 distinct draws, so these "
        "grids can neither show a seed effect nor rule one out; the `-paper` grids' 3 seeds help a little.\n\n"
        f"**Two-level against one-level intervals**: median width ratio {ratios['ratio'].median():.2f} over "
        f"{len(ratios)} intervals (per kind: "
        + ", ".join(f"{k} {v:.2f}" for k, v in per.items())
        + ").\n\n"
        + (f"Interim (fewer runs than planned): {', '.join(f'`{g}`' for g in interim)}.  " if interim else "")
        + (f"Not yet measured (no runs): {', '.join(f'`{g}`' for g in unmeasured)}.\n\n" if unmeasured else "\n")
    )
    body = (
        "## Verdicts at a glance (two-level intervals; † interim)\n\n"
        + matrix_markdown(auc, kinds)
        + "\n## Area under the curve (one-level intervals, as before)\n\n"
        + to_markdown(auc.iloc[: len(old)])
        + "\n## Area under the curve, two-level intervals\n\n"
        + auc_two_level_markdown(auc)
        + "\n## Early speed (restricted mean iterations; b − a: the iterations a saves)\n\n"
        + kinds_markdown(kinds, ("speed_50", "speed_90"))
        + "\n## Final level (last 10% of iterations)\n\n"
        + kinds_markdown(kinds, ("final_return", "final_success"))
        + "\n## Fails to learn (final success rate, naive − PPO)\n\n"
        + kinds_markdown(kinds, ("fails_to_learn",))
        + "\n## Variance (across-run SD ratio a / b; below 1: a varies less)\n\n"
        + kinds_markdown(kinds, ("sd_whole", "sd_early"))
        + "\n## The thresholds: each target task's wind-blind optimum\n\n"
        "Planned with the agents' discount (γ = 0.99), evaluated exactly with γ = 0.99 (checked against "
        "`init_diagnostics.csv`) and with γ = 1 (the curves are undiscounted episode returns).\n\n"
        + optima_markdown({k: g for k, g in grids.items() if len(g.optima)})
    )
    tmp = out / ".claims.md.tmp"
    tmp.write_text(header + body)
    tmp.replace(out / "claims.md")
    print(matrix_markdown(auc, kinds), file=sys.stdout)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
