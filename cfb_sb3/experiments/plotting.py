"""Learning-curve plots in the paper's style: mean over runs with a light shaded band.

With many methods one axes gets busy, so the methods are drawn in panels, one per family (a naive
method beside its causal variant, e.g. ``maml`` and ``causal_maml``), each with the reference
method (PPO from scratch) for comparison; one legend sits below the panels, outside the data.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from cfb_sb3.experiments.io import atomic_write_bytes

__all__ = ["learning_curve_figure", "method_groups", "plot_learning_curves", "smooth"]

#: opacity of the 95% confidence bands
BAND_ALPHA = 0.12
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


def _mean_and_half_width(runs: pd.DataFrame, metric: str, window: int) -> tuple[pd.Series, pd.Series, int]:
    """Per iteration: the mean over runs of the smoothed curves and the half-width of its 95% t-interval."""
    from scipy.stats import t as student_t

    table = runs.pivot_table(index="iteration", columns=["task", "seed"], values=metric, aggfunc="mean", dropna=False)
    table = table.apply(lambda col: pd.Series(smooth(col.to_numpy(), window), index=col.index))
    mean = table.mean(axis=1)
    n = table.notna().sum(axis=1)
    sem = table.std(axis=1, ddof=1).fillna(0.0) / np.sqrt(n.clip(lower=1))
    quantile = pd.Series(student_t.ppf(0.975, (n - 1).clip(lower=1)), index=n.index).where(n > 1, 0.0)
    return mean, sem * quantile, int(table.shape[1])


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
    cmap = plt.get_cmap("tab10")
    palette = [cmap(i) for i in range(cmap.N)]
    colours = {m: palette[i % len(palette)] for i, m in enumerate(m for m in methods if m != ref)}
    stats = {m: _mean_and_half_width(curves[curves["method"] == m], metric, window) for m in methods}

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
            mean, half_width, n = stats[m]
            is_ref = m == ref
            colour = "0.45" if is_ref else colours[m]
            style = ":" if is_ref else VARIANT_STYLES.get(_variant(m), NAIVE_STYLE)
            ax.plot(mean.index, mean.to_numpy(), color=colour, ls=style, lw=1.5, label=f"{labels.get(m, m)} (n={n})")
            if not is_ref:
                low, high = (mean - half_width).to_numpy(), (mean + half_width).to_numpy()
                ax.fill_between(mean.index, low, high, color=colour, alpha=BAND_ALPHA, lw=0)
        if panels[k]:
            ax.set_title(" vs ".join(labels.get(m, m) for m in panels[k]), fontsize=9)
        ax.grid(alpha=0.3)
        if k % n_cols == 0:
            ax.set_ylabel("average episode return" if metric == "ep_rew_mean" else metric)
        ax.set_xlabel(x_label, fontsize=9)
        ax.xaxis.set_tick_params(labelbottom=True)
        # below the panel, outside the data
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=1, fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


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
) -> None:
    """Draw ``metric`` against ``iteration`` per method: mean over (task, seed) runs with a 95% t-interval band.

    :param curves: concatenated learning curves with columns ``method, task, seed, iteration`` and ``metric``.
    :param path: PNG path (written atomically).
    :param title: figure title.
    :param labels: legend label per method.
    :param order: method order (colours and legend).
    :param groups: methods per panel (default :func:`method_groups`: one panel per family).
    :param reference: the method drawn in every panel (grey, dotted); ``None`` for none.
    :param window: trailing smoothing window in iterations, applied per run before averaging.
    :param metric: the column to draw.
    :param x_label: the x-axis label.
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
    )
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
