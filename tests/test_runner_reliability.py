"""A runner a user can trust (issue 9): honest resume, Ctrl-C, dead workers, checked arguments, file modes."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cfb_sb3.experiments.io import atomic_write_bytes, atomic_write_csv, current_umask
from cfb_sb3.experiments.plotting import learning_curve_figure, method_groups


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def test_atomic_writes_follow_the_umask(tmp_path: Path, umask_022) -> None:
    assert current_umask() == 0o022
    atomic_write_bytes(tmp_path / "new.bin", b"x")
    assert stat.S_IMODE((tmp_path / "new.bin").stat().st_mode) == 0o644
    os.umask(0o027)
    atomic_write_csv(tmp_path / "new.csv", pd.DataFrame({"a": [1]}))
    assert stat.S_IMODE((tmp_path / "new.csv").stat().st_mode) == 0o640
    # an existing file keeps its mode, as a plain open(path, "w") would
    os.chmod(tmp_path / "new.bin", 0o664)
    atomic_write_bytes(tmp_path / "new.bin", b"y")
    assert stat.S_IMODE((tmp_path / "new.bin").stat().st_mode) == 0o664
    assert (tmp_path / "new.bin").read_bytes() == b"y"


# ----------------------------------------------------------------------------- the plot
def _fake_curves(methods: list[str], n_iter: int = 30) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    rows = [
        {"method": m, "task": t, "seed": 0, "iteration": i + 1, "ep_rew_mean": rng.normal(0.02 * i + k * 0.1, 0.3)}
        for k, m in enumerate(methods)
        for t in range(3)
        for i in range(n_iter)
    ]
    return pd.DataFrame(rows)


def test_the_plot_has_one_panel_per_family_light_bands_and_legends_outside_the_data() -> None:
    from matplotlib.collections import PolyCollection

    methods = ["ppo", "pretrained_ppo", "causal_pretrained_ppo", "maml", "causal_maml", "rl2", "causal_rl2"]
    families = [["pretrained_ppo", "causal_pretrained_ppo"], ["maml", "causal_maml"], ["rl2", "causal_rl2"]]
    assert method_groups(methods) == families
    fig = learning_curve_figure(_fake_curves(methods), order=methods)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == 3
    for ax in axes:
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert labels[0].startswith("ppo") and len(labels) == 3  # the reference in every panel, then the family
        assert not ax.get_legend().get_window_extent(renderer).overlaps(ax.get_window_extent(renderer))
        bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
        assert len(bands) == 2 and all(b.get_alpha() <= 0.15 for b in bands)
    import matplotlib.pyplot as plt

    plt.close(fig)
