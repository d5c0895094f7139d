"""The learning-curve plot a reader can read (issue 30, item 7): titles that fit, a band for every method with
two runs or more (PPO from scratch included), bands that are the 95% bootstrap interval of the mean and stay
within the runs' range, a colour-blind-safe palette with distinct (colour, line style) pairs, the optimum."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.colors import to_hex

from cfb_sb3.experiments.plotting import OKABE_ITO, learning_curve_figure, mean_and_band, method_styles, smooth
from cfb_sb3.experiments.statistics import bootstrap_interval

ALL_METHODS = [
    "ppo",
    "pretrained_ppo",
    "causal_pretrained_ppo",
    "oracle_pretrained_ppo",
    "causal_mean_pretrained_ppo",
    "maml",
    "causal_maml",
    "oracle_maml",
    "rl2",
    "causal_rl2",
    "dpt",
    "causal_dpt",
    "oracle_dpt",
]
LONG_TITLE = "WindyPickUpKey-v0 (strong confounding): adaptation on target tasks (512 frames per iteration)"


def _curves(methods: list[str], n_runs: int = 3, n_iter: int = 40, spread: float = 2.0) -> pd.DataFrame:
    """``n_runs`` (task, seed) runs per method whose levels differ by ``spread`` (wide bands under a t-interval)."""
    rng = np.random.default_rng(1)
    rows = [
        {
            "method": m,
            "task": r,
            "seed": 0,
            "iteration": i + 1,
            "ep_rew_mean": 0.01 * i + k * 0.05 + spread * (r - (n_runs - 1) / 2) + rng.normal(0, 0.1),
        }
        for k, m in enumerate(methods)
        for r in range(n_runs)
        for i in range(n_iter)
    ]
    return pd.DataFrame(rows)


def _method_lines(ax) -> dict[str, tuple[str, object]]:
    """``label stem -> (colour, line style)`` of the method lines of ``ax`` (the optimum line left out)."""
    out = {}
    for line in ax.get_lines():
        label = line.get_label()
        if label.startswith("_") or "optimum" in label:
            continue
        out[label.split(" (n=")[0]] = (to_hex(line.get_color()), line.get_linestyle())
    return out


def _inside(inner, outer, slack: float = 0.5) -> bool:
    return (
        inner.x0 >= outer.x0 - slack
        and inner.x1 <= outer.x1 + slack
        and inner.y0 >= outer.y0 - slack
        and inner.y1 <= outer.y1 + slack
    )


@pytest.mark.parametrize("methods", [["ppo", "causal_rl2"], ["ppo", "maml", "causal_maml", "rl2", "causal_rl2"]])
def test_the_titles_fit_inside_the_figure_and_their_panels(methods) -> None:
    fig = learning_curve_figure(_curves(methods), title=LONG_TITLE, order=methods)
    try:
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        suptitle = fig.get_suptitle()
        assert suptitle.replace("\n", " ") == LONG_TITLE  # wrapped, not shortened
        title = next(t for t in fig.texts if t.get_text() == suptitle)
        assert _inside(title.get_window_extent(renderer), fig.bbox)
        if len(methods) == 2:
            assert "\n" in suptitle  # a one-panel figure is too narrow for it on one line
        for ax in (a for a in fig.axes if a.get_visible()):
            assert _inside(ax.title.get_window_extent(renderer), fig.bbox)
            assert ax.title.get_window_extent(renderer).width <= ax.get_window_extent(renderer).width + 0.5
    finally:
        plt.close(fig)


def test_every_method_with_two_runs_has_a_band_the_reference_included() -> None:
    methods = ["ppo", "rl2", "causal_rl2"]
    curves = pd.concat([_curves(methods), _curves(["dpt"], n_runs=1)])  # dpt: one run, no interval to draw
    fig = learning_curve_figure(curves, order=[*methods, "dpt"], groups=[["rl2", "causal_rl2", "dpt"]])
    try:
        (ax,) = [a for a in fig.axes if a.get_visible()]
        bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
        lines = _method_lines(ax)
        assert set(lines) == {"ppo", "rl2", "causal_rl2", "dpt"}
        band_colours = sorted(to_hex(b.get_facecolor()[0]) for b in bands)
        assert band_colours == sorted(lines[m][0] for m in methods)  # one band per method with n >= 2, PPO's too
        assert all(b.get_alpha() <= 0.15 for b in bands)
    finally:
        plt.close(fig)


def test_the_band_is_the_bootstrap_interval_of_the_mean_within_the_runs_range() -> None:
    runs = _curves(["ppo"], n_runs=3, spread=2.0)
    mean, low, high, n = mean_and_band(runs, "ep_rew_mean", window=5)
    assert n == 3
    smoothed = runs.pivot_table(index="iteration", columns=["task", "seed"], values="ep_rew_mean")
    smoothed = smoothed.apply(lambda col: pd.Series(smooth(col.to_numpy(), 5), index=col.index))
    lo_run, hi_run = smoothed.min(axis=1), smoothed.max(axis=1)
    assert (low >= lo_run - 1e-12).all() and (high <= hi_run + 1e-12).all()  # within the runs' range
    assert (low <= mean).all() and (mean <= high).all()
    # the t-interval of 3 runs 2 apart spans mean +- 4.3 * 2 / sqrt(3) ~ +-5, far past the runs; this one does not
    assert float((high - low).max()) <= float((hi_run - lo_run).max()) + 1e-12
    # the same interval the summary reports (percentile bootstrap of the mean over runs), up to resampling noise
    row = smoothed.loc[20].to_numpy()
    want = bootstrap_interval(row, np.random.default_rng(0))
    assert low.loc[20] == pytest.approx(want[0], abs=0.1) and high.loc[20] == pytest.approx(want[1], abs=0.1)


def test_an_iteration_only_one_run_reaches_has_no_band() -> None:
    runs = _curves(["ppo"], n_runs=2, n_iter=10)
    runs = runs[~((runs["task"] == 1) & (runs["iteration"] > 6))]  # run 2 ends at iteration 6
    mean, low, high, _ = mean_and_band(runs, "ep_rew_mean", window=1)
    assert low.loc[:6].notna().all() and low.loc[7:].isna().all() and high.loc[7:].isna().all()
    assert mean.loc[7:].notna().all()


def test_every_method_has_its_own_colour_blind_safe_colour_and_line_style_pair() -> None:
    fig = learning_curve_figure(_curves(ALL_METHODS, n_iter=10), order=ALL_METHODS)
    try:
        pairs: dict[str, tuple[str, object]] = {}
        for ax in (a for a in fig.axes if a.get_visible()):
            lines = _method_lines(ax)
            colours, styles = [c for c, _ in lines.values()], [s for _, s in lines.values()]
            assert len(set(colours)) == len(colours) and len(set(map(str, styles))) == len(styles)  # within a panel
            for m, pair in lines.items():
                assert pairs.setdefault(m, pair) == pair  # the same look in every panel
        assert set(pairs) == set(ALL_METHODS)
        assert len({(c, str(s)) for c, s in pairs.values()}) == len(ALL_METHODS)  # no pair twice in the figure
        assert {c for c, _ in pairs.values()} <= {c.lower() for c in OKABE_ITO}
        # Causal-RL² and PPO from scratch (the grey pair) differ in colour and in line style
        assert pairs["causal_rl2"][0] != pairs["ppo"][0] and pairs["causal_rl2"][1] != pairs["ppo"][1]
    finally:
        plt.close(fig)


def test_method_styles_is_stable_for_the_methods_the_runner_shows() -> None:
    styles = method_styles(["ppo", "rl2", "causal_rl2"], "ppo", [["rl2", "causal_rl2"]])
    assert styles == {"ppo": ("#000000", ":"), "rl2": ("#E69F00", "--"), "causal_rl2": ("#56B4E9", "-")}


@pytest.mark.parametrize(("optimum", "want"), [(1.5, 1.5), ({0: 1.0, 1: 2.0, 2: 3.0}, 2.0), (None, None)])
def test_the_optimum_is_a_reference_line_when_known(optimum, want) -> None:
    fig = learning_curve_figure(_curves(["ppo", "maml", "causal_maml"]), order=["ppo", "maml", "causal_maml"], optimum=optimum)
    try:
        (ax,) = [a for a in fig.axes if a.get_visible()]
        lines = [line for line in ax.get_lines() if "optimum" in line.get_label()]
        if want is None:
            assert not lines
            return
        (line,) = lines
        assert set(line.get_ydata()) == {want}
        assert any("optimum" in t.get_text() for t in ax.get_legend().get_texts())
    finally:
        plt.close(fig)
