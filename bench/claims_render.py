"""The claims tables as markdown, for ``bench/claims.py``: ``results/claims.md``'s sections and the page itself.

Each function renders a frame that ``bench/claims.py`` computed (:func:`claims_markdown` the whole page); nothing
here computes a statistic or a verdict.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import pandas as pd

from cfb_sb3.experiments.methods import METHODS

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


def optima_markdown(grids: Mapping[str, Any]) -> str:
    """The tasks' optima per grid with runs: discounted (``init_diagnostics.csv``'s) and undiscounted (the thresholds')."""
    lines = ["| grid | task | optimum (γ = 0.99) | undiscounted (γ = 1): the thresholds' 100% |", "|---|---|---|---|"]
    for name, g in sorted(grids.items()):
        for _, r in g.optima.iterrows():
            lines.append(f"| `{name}` | {int(r.task)} | {r.optimum:.4f} | {r.optimum_undiscounted:.4f} |")
    return "\n".join(lines) + "\n"


def claims_markdown(
    table: pd.DataFrame,
    auc: pd.DataFrame,
    kinds: pd.DataFrame,
    ratios: pd.DataFrame,
    grids: Mapping[str, Any],
    n_paper: int,
) -> str:
    """``results/claims.md``: the header (what the page holds, the intervals' width ratios, the grids still
    interim or unmeasured), then every section.

    :param table: ``claims.csv``'s rows (area and kinds).
    :param auc: the area rows (``evaluate``), the paper's claims first.
    :param kinds: the kinds of row (``evaluate_kinds``).
    :param ratios: each interval's two-level over one-level width (``width_ratios``).
    :param grids: the grids whose tasks' optima were computed (each with an ``optima`` frame).
    :param n_paper: how many of ``auc``'s rows are the paper's claims (the one-level table shows those).
    """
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
        + to_markdown(auc.iloc[:n_paper])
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
        "`init_diagnostics.csv`) and with γ = 1 (the curves are undiscounted episode returns).\n\n" + optima_markdown(grids)
    )
    return header + body
