"""Learning-curve plots in the paper's style: mean over runs with a shaded band."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from .io import atomic_write_bytes

__all__ = ["plot_learning_curves", "smooth"]


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average that ignores NaNs (iterations in which no episode ended)."""
    s = pd.Series(values)
    return s.rolling(window, min_periods=1).mean().to_numpy()


def plot_learning_curves(
    curves: pd.DataFrame,
    path: str | os.PathLike,
    *,
    title: str = "",
    labels: dict[str, str] | None = None,
    order: list[str] | None = None,
    window: int = 5,
    metric: str = "ep_rew_mean",
) -> None:
    """Draw ``metric`` against ``iteration`` per method: mean over (task, seed) runs ± one standard error.

    :param curves: concatenated learning curves with columns ``method, task, seed, iteration`` and ``metric``.
    :param path: PNG path (written atomically).
    :param window: trailing smoothing window in iterations, applied per run before averaging.
    """
    if curves.empty:
        raise ValueError("no learning curves to plot")
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    methods = order or sorted(curves["method"].unique())
    for method in methods:
        runs = curves[curves["method"] == method]
        if runs.empty:
            continue
        table = runs.pivot_table(index="iteration", columns=["task", "seed"], values=metric, aggfunc="mean", dropna=False)
        table = table.apply(lambda col: pd.Series(smooth(col.to_numpy(), window), index=col.index))
        mean = table.mean(axis=1)
        n = table.notna().sum(axis=1).clip(lower=1)
        sem = table.std(axis=1, ddof=1).fillna(0.0) / np.sqrt(n)
        label = (labels or {}).get(method, method)
        (line,) = ax.plot(mean.index, mean.to_numpy(), label=f"{label} (n={table.shape[1]})", lw=1.6)
        ax.fill_between(mean.index, (mean - sem).to_numpy(), (mean + sem).to_numpy(), color=line.get_color(), alpha=0.2)
    ax.set_xlabel("adaptation iteration (512 frames)")
    ax.set_ylabel("average episode return" if metric == "ep_rew_mean" else metric)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
