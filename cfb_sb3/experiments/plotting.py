"""Learning-curve plots in the paper's style: mean over runs with a light shaded band.

With many methods one axes gets busy, so the methods are drawn in panels, one per family (a naive
method beside its causal variant, e.g. ``maml`` and ``causal_maml``), each with the reference
method (PPO from scratch) for comparison; one legend sits below the panels, outside the data.

- The band of every method with two runs or more (the reference's included) is the 95% percentile-bootstrap
  interval of the mean over runs, per iteration (as the summary's intervals,
  :func:`cfb_sb3.experiments.statistics.bootstrap_interval`): it lies within the runs' range by construction,
  and it is clipped to it as well.
- Every method has a colour of the Okabe-Ito palette (safe for the common colour-vision deficiencies) and a
  line style, and no two methods share both; within a panel no two share either.
- The task's optimum, when the caller knows it, is a thin grey reference line.
- Titles are wrapped to the width they have, so none is cut at the figure's edges.
"""

from __future__ import annotations

import io
import math
import os
import textwrap
from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.text import Text

from cfb_sb3.experiments.io import atomic_write_bytes

__all__ = [
    "OKABE_ITO",
    "learning_curve_figure",
    "mean_and_band",
    "method_groups",
    "method_styles",
    "plot_learning_curves",
    "smooth",
]

#: opacity of the 95% confidence bands
BAND_ALPHA = 0.12
#: bootstrap resamples of the runs behind each band (a fixed generator: the PNG's bytes are reproducible)
BAND_RESAMPLES = 2000
#: Okabe & Ito's colour-blind-safe palette (https://jfly.uni-koeln.de/color/), black (the reference) first and
#: yellow, the faintest on white, last
OKABE_ITO = ("#000000", "#E69F00", "#56B4E9", "#009E73", "#0072B2", "#D55E00", "#CC79A7", "#F0E442")
#: the reference method's line style
REFERENCE_STYLE = ":"
#: line styles to fall back on when a panel would hold one style twice
SPARE_STYLES = ("-", "--", "-.", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 1)))
#: most panels per row
MAX_COLUMNS = 3
#: name prefixes of a method's variants (``causal_maml``, ``oracle_maml``: the family ``maml``) and their line styles
VARIANT_STYLES = {"causal_": "-", "oracle_": "-."}
#: line style of a family's plain (naive) member
NAIVE_STYLE = "--"


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average that ignores NaNs (iterations in which no episode ended)."""
    s = pd.Series(values)
    return s.rolling(window, min_periods=1).mean().to_numpy()


def _variant(method: str) -> str:
    return next((p for p in VARIANT_STYLES if method.startswith(p)), "")


def method_groups(methods: Sequence[str], reference: str | None = "ppo") -> list[list[str]]:
    """Panels: methods grouped by family (the name without a :data:`VARIANT_STYLES` prefix), ``reference`` left out.

    >>> method_groups(["ppo", "maml", "causal_maml", "oracle_maml", "rl2"])
    [['maml', 'causal_maml', 'oracle_maml'], ['rl2']]
    """
    families: dict[str, list[str]] = {}
    for m in methods:
        if m != reference:
            families.setdefault(m.removeprefix(_variant(m)), []).append(m)
    return list(families.values())


def mean_and_band(
    runs: pd.DataFrame, metric: str, window: int, n_boot: int = BAND_RESAMPLES, seed: int = 0
) -> tuple[pd.Series, pd.Series, pd.Series, int]:
    """Per iteration: the mean over runs of the smoothed curves and its 95% percentile-bootstrap interval.

    The interval resamples the runs (one ``(task, seed)`` column each) ``n_boot`` times; an iteration that fewer
    than two runs reach has no interval (NaN).  It is clipped to the runs' range at that iteration.

    :return: ``(mean, low, high, n_runs)``.
    """
    table = runs.pivot_table(index="iteration", columns=["task", "seed"], values=metric, aggfunc="mean", dropna=False)
    table = table.apply(lambda col: pd.Series(smooth(col.to_numpy(), window), index=col.index))
    values = table.to_numpy(dtype=float)
    seen = ~np.isnan(values)
    n_runs = values.shape[1]
    mean = table.mean(axis=1)
    low = pd.Series(np.nan, index=table.index)
    high = pd.Series(np.nan, index=table.index)
    if n_runs >= 2:
        rng = np.random.default_rng(seed)
        counts = rng.multinomial(n_runs, np.full(n_runs, 1.0 / n_runs), size=n_boot).T.astype(float)  # runs × resamples
        with np.errstate(invalid="ignore", divide="ignore"):
            means = (np.where(seen, values, 0.0) @ counts) / (seen.astype(float) @ counts)  # iterations × resamples
        enough = seen.sum(axis=1) >= 2
        if enough.any():
            lo, hi = np.nanquantile(means[enough], [0.025, 0.975], axis=1)
            smallest, largest = np.nanmin(values[enough], axis=1), np.nanmax(values[enough], axis=1)
            low[enough] = np.clip(lo, smallest, largest)
            high[enough] = np.clip(hi, smallest, largest)
    return mean, low, high, int(n_runs)


def method_styles(
    methods: Sequence[str], reference: str | None, panels: Sequence[Sequence[str]]
) -> dict[str, tuple[str, Any]]:
    """``method -> (colour, line style)``: the reference black and dotted; the others in :data:`OKABE_ITO` order,
    styled by variant (naive ``--``, causal ``-``, oracle ``-.``), no pair twice in the figure and, within a
    panel (the reference and one family), no colour and no style twice."""
    styles: dict[str, tuple[str, Any]] = {}
    if reference is not None:
        styles[reference] = (OKABE_ITO[0], REFERENCE_STYLE)
    palette = [c for c in OKABE_ITO if c != OKABE_ITO[0] or reference is None]
    for m in methods:
        if m in styles:
            continue
        panel = next((list(g) for g in panels if m in g), [])
        mates = [styles[o] for o in ([reference] if reference is not None else []) + panel if o in styles]
        style: Any = VARIANT_STYLES.get(_variant(m), NAIVE_STYLE)
        if style in (s for _, s in mates):
            style = next(s for s in SPARE_STYLES if s not in [s for _, s in mates])
        used = set(styles.values())
        taken = {c for c, _ in mates} | {c for c, _ in used}  # a fresh colour while the palette lasts
        colour = next((c for c in palette if c not in taken), None)
        if colour is None:  # more methods than colours: a colour not in this panel, in a pair not used yet
            colour = next(c for c in palette if c not in {c for c, _ in mates} and (c, style) not in used)
        styles[m] = (colour, style)
    return styles


def _fit_title(artist: Text, max_width: float, renderer: Any) -> None:
    """Wrap ``artist``'s text at spaces until it is at most ``max_width`` pixels wide."""
    text = " ".join(artist.get_text().split())
    width = len(text)
    while width > 10 and artist.get_window_extent(renderer).width > max_width:
        width = int(width * 0.85)
        artist.set_text(textwrap.fill(text, width, break_on_hyphens=False))


def learning_curve_figure(
    curves: pd.DataFrame,
    *,
    title: str = "",
    labels: dict[str, str] | None = None,
    order: list[str] | None = None,
    groups: Sequence[Sequence[str]] | None = None,
    reference: str | None = "ppo",
    window: int = 5,
    metric: str = "ep_rew_mean",
    x_label: str = "adaptation iteration",
    optimum: float | Mapping[int, float] | None = None,
) -> Figure:
    """The figure of :func:`plot_learning_curves` (see there), not saved."""
    if curves.empty:
        raise ValueError("no learning curves to plot")
    present = set(curves["method"].unique())
    methods = [m for m in (order or sorted(present)) if m in present]
    ref = reference if reference in present else None
    panels = [[m for m in g if m in present] for g in (groups if groups is not None else method_groups(methods, ref))]
    panels = [g for g in panels if g] or [[]]
    labels = labels or {}
    styles = method_styles(methods, ref, panels)
    stats = {m: mean_and_band(curves[curves["method"] == m], metric, window) for m in methods}
    if isinstance(optimum, Mapping):  # per task: the optimum of the curves' average over their tasks
        tasks = sorted(set(curves["task"].unique()))
        optimum = float(np.mean([optimum[t] for t in tasks])) if all(t in optimum for t in tasks) else None

    n_cols = min(MAX_COLUMNS, len(panels))
    n_rows = math.ceil(len(panels) / n_cols)
    fig, axes = plt.subplots(
        n_rows,
        n_cols,
        figsize=(4.4 * n_cols, 3.6 * n_rows + 0.4),
        dpi=120,
        sharex=True,
        sharey=True,
        squeeze=False,
        layout="constrained",
    )
    for k, ax in enumerate(axes.flat):
        if k >= len(panels):
            ax.set_visible(False)
            continue
        shown = ([ref] if ref is not None else []) + panels[k]
        for m in shown:
            mean, low, high, n = stats[m]
            colour, style = styles[m]
            ax.plot(mean.index, mean.to_numpy(), color=colour, ls=style, lw=1.5, label=f"{labels.get(m, m)} (n={n})")
            if n >= 2:
                ax.fill_between(mean.index, low.to_numpy(), high.to_numpy(), color=colour, alpha=BAND_ALPHA, lw=0)
        if optimum is not None and math.isfinite(optimum):
            ax.axhline(optimum, color="0.55", lw=0.9, ls="-", zorder=0.5, label=f"task optimum ({optimum:.3g})")
        if panels[k]:
            ax.set_title(" vs ".join(labels.get(m, m) for m in panels[k]), fontsize=9)
        ax.grid(alpha=0.3)
        if k % n_cols == 0:
            ax.set_ylabel("average episode return" if metric == "ep_rew_mean" else metric)
        ax.set_xlabel(x_label, fontsize=9)
        ax.xaxis.set_tick_params(labelbottom=True)
        # below the panel, outside the data
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=1, fontsize=8, frameon=False)
    _fit_titles(fig, fig.suptitle(title, fontsize=10) if title else None)
    return fig


def _fit_titles(fig: Figure, suptitle: Text | None) -> None:
    """Wrap the figure's title to 95% of its width and each panel's title to its panel's width."""
    fig.draw_without_rendering()  # the constrained layout places the axes
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]  # Agg's canvas has one
    if suptitle is not None:
        _fit_title(suptitle, 0.95 * fig.bbox.width, renderer)
    for ax in fig.axes:
        if ax.get_visible() and ax.get_title():
            _fit_title(ax.title, ax.get_window_extent(renderer).width, renderer)
    fig.draw_without_rendering()


def plot_learning_curves(
    curves: pd.DataFrame,
    path: str | os.PathLike,
    *,
    title: str = "",
    labels: dict[str, str] | None = None,
    order: list[str] | None = None,
    groups: Sequence[Sequence[str]] | None = None,
    reference: str | None = "ppo",
    window: int = 5,
    metric: str = "ep_rew_mean",
    x_label: str = "adaptation iteration",
    optimum: float | Mapping[int, float] | None = None,
) -> None:
    """Draw ``metric`` against ``iteration`` per method: mean over (task, seed) runs with a 95% bootstrap band.

    :param curves: concatenated learning curves with columns ``method, task, seed, iteration`` and ``metric``.
    :param path: PNG path (written atomically).
    :param title: figure title.
    :param labels: legend label per method.
    :param order: method order (colours and legend).
    :param groups: methods per panel (default :func:`method_groups`: one panel per family).
    :param reference: the method drawn in every panel (black, dotted); ``None`` for none.
    :param window: trailing smoothing window in iterations, applied per run before averaging.
    :param metric: the column to draw.
    :param x_label: the x-axis label.
    :param optimum: the task's optimal return, drawn as a reference line; a ``{task: optimum}`` mapping draws the
        mean over the curves' tasks (the optimum of their average); ``None``: no line.
    """
    fig = learning_curve_figure(
        curves,
        title=title,
        labels=labels,
        order=order,
        groups=groups,
        reference=reference,
        window=window,
        metric=metric,
        x_label=x_label,
        optimum=optimum,
    )
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
