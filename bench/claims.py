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
  falls further *behind* under weak confounding would read as "narrowing" (the strong intervals are in
  ``claims.csv``'s ``strong_*`` columns);
* an oracle's ceiling over the causal learner (not a claim of the paper): **gap** / **no gap shown** /
  **causal above**;
* the shaping ablation and the mean-model ablation (descriptive, no claim of the paper): **causal ahead** /
  **no difference shown** / **causal behind** (the "causal" side is ``a``).

A row whose grid holds fewer than 10 paired runs or fewer than 300 adaptation iterations is marked
*interim*; a grid with no runs of a method, "not yet measured".  The thresholds are stated here, not tuned.

**Every kind of claim**.  Beside the area under the curve, every claim of Figs. 1b, 6a, 6b, 7 and 8 (``beats``,
``comparable``, ``narrows``) has one row per kind (``measure`` in ``claims.csv``), from per-run values
(``cfb_sb3.experiments.statistics``), paired per (task, seed):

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
The ceiling, ablation and shaping rows stay area-only (no claim of the paper), except the bounds rows below.

**Across two grids** (``Claim.b_grid``): a claim may pair ``a``'s runs of one grid with ``b``'s of another that has
the same target tasks and seeds, per (task, seed), e.g. ``pick-up-key-mechanism-fig`` (the causal learners with
the known-mechanism bounds) against ``pick-up-key-manski-fig`` (the same protocol with Manski's bounds, PPO and
the oracles).  Those rows are descriptive (``describe``: mechanism ahead / no difference shown / behind; the
oracles' ``gap``), with the area, early-speed and final-level kinds; interim while either grid is.

**Intervals**: beside each one-level interval (runs resampled, ``*_lo``/``*_hi``, ``verdict``), a two-level
interval (``*_lo_2l``/``*_hi_2l``, ``verdict_2l``): resample the meta-training seeds with replacement, then the
target tasks within each drawn seed, so the seed-to-seed spread of the meta-initialisations is in it.  The
two-level verdict is the headline of the new kinds; the area rows keep their one-level verdicts and gain
two-level ones.

The ``-paper`` grids (appendix D's 4,000 iterations, 5 tasks × 3 seeds) carry the same claims; a row is also
*interim* while its grid holds fewer paired runs than its manifest plans (target tasks × seeds, 15).

The claims themselves (which grid, which methods, which kind) are listed in ``bench/claims_catalogue.py``; the
markdown of ``claims.md`` is written by ``bench/claims_render.py``.  When the rules were fixed: ``docs/history.md``.

    python bench/claims.py --results results
"""

from __future__ import annotations

import argparse
import json
import sys
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
# the claims (data) and their markdown (rendering) live beside this script
from claims_catalogue import Claim, bounds_claims, kind_claims, paper_claims, protocol_claims
from claims_render import claims_markdown, matrix_markdown
from claims_render import to_markdown as to_markdown  # re-exported: the tests render the table through this module

from cfb_sb3.experiments.io import atomic_write_csv
from cfb_sb3.experiments.statistics import (
    adaptation_measures,
    bootstrap_interval,
    run_scores,
    sd_ratio,
    sd_ratio_interval,
    two_level_interval,
)

MIN_RUNS = 10
MIN_ITERATIONS = 300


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


def _interim(n: int, results: Path, c: Claim) -> bool:
    """:func:`is_interim` for a claim's grid, or for either grid of a claim across two."""
    return any(is_interim(n, results / g) for g in (c.grid, c.b_grid) if g is not None)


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


def paired(scores: pd.DataFrame, a: str, b: str, b_scores: pd.DataFrame | None = None) -> pd.DataFrame:
    """``a``'s and ``b``'s runs merged on (task, seed), with the differences of both scores (``b``'s runs from
    ``b_scores`` when given: a claim across two grids)."""
    other = scores if b_scores is None else b_scores
    m = scores[scores.method == a].merge(other[other.method == b], on=["task", "seed"], suffixes=("_a", "_b"))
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
        d = paired(scores(c.grid), c.a, c.b, None if c.b_grid is None else scores(c.b_grid))
        if c.kind == "narrows" and c.strong_grid is not None:
            strong = paired(scores(c.strong_grid), c.a, c.b)
            d = d.merge(strong, on=["task", "seed"], suffixes=("", "_strong"))
            for s in ("mean_return", "early_return"):
                d[s] = d[s] - d[f"{s}_strong"]
        rec: dict[str, object] = {
            "figure": c.figure,
            "claim": c.statement,
            "grid": c.grids,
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
        interim = _interim(len(d), results, c)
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
#: the rows each kind of claim gets beside its area row (``fails``: only its own)
KIND_MEASURES = {
    "beats": ("speed_50", "speed_90", "final_return", "final_success", "sd_whole", "sd_early"),
    "comparable": ("speed_50", "speed_90", "final_return", "final_success", "sd_whole", "sd_early"),
    "narrows": ("speed_50", "speed_90", "final_return", "final_success"),
    "fails": ("fails_to_learn",),
    "describe": ("speed_50", "speed_90", "final_return", "final_success"),
}


def _differences(runs: pd.DataFrame, a: str, b: str, measure: str, b_runs: pd.DataFrame | None = None) -> pd.DataFrame:
    """Per (task, seed) pair: ``a``'s and ``b``'s value of ``measure``'s column and the oriented difference ``d``
    (``b``'s runs from ``b_runs`` when given: a claim across two grids)."""
    other = runs if b_runs is None else b_runs
    col = RUN_COLUMNS[measure]
    extra = [f"reached_{measure[-2:]}"] if measure.startswith("speed") else []
    keep = ["task", "seed", col, *extra]
    m = runs.loc[runs.method == a, keep].merge(other.loc[other.method == b, keep], on=["task", "seed"], suffixes=("_a", "_b"))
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
            d = _differences(runs(c.grid), c.a, c.b, measure, None if c.b_grid is None else runs(c.b_grid))
            strong = None
            if c.kind == "narrows" and c.strong_grid is not None:
                strong = _differences(runs(c.strong_grid), c.a, c.b, measure)[["task", "seed", "d"]]
                d = d.merge(strong, on=["task", "seed"], suffixes=("", "_strong"))
                d["d"] = d["d"] - d["d_strong"]
            rec: dict[str, object] = {
                "figure": c.figure,
                "claim": c.statement,
                "grid": c.grids,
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
            interim = _interim(len(d), results, c)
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", default="results", help="the folder holding the grids")
    parser.add_argument("--out", default=None, help="where claims.csv / claims.md go (default: --results)")
    args = parser.parse_args(argv)
    results = Path(args.results)
    out = Path(args.out) if args.out else results
    grids: dict[str, Grid] = {}
    old = paper_claims()
    auc = evaluate(old + protocol_claims() + bounds_claims(), results, grids=grids)
    kinds = evaluate_kinds(kind_claims(), results, grids=grids)
    table = pd.concat([auc.assign(measure="auc"), kinds], ignore_index=True)
    table = table[[c for c in AREA_COLUMNS if c in table] + [c for c in table if c not in AREA_COLUMNS]]
    atomic_write_csv(out / "claims.csv", table)
    ratios = width_ratios(auc, kinds)
    page = claims_markdown(table, auc, kinds, ratios, {k: g for k, g in grids.items() if len(g.optima)}, len(old))
    tmp = out / ".claims.md.tmp"
    tmp.write_text(page)
    tmp.replace(out / "claims.md")
    print(matrix_markdown(auc, kinds), file=sys.stdout)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
