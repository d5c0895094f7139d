"""bench/algorithm2_init_study.py's statistics: a group's interval does not move when other groups' rows are added."""

from __future__ import annotations

import numpy as np
import pandas as pd
from conftest import load_bench


def _load():
    return load_bench("algorithm2_init_study")


def _rows(family: str, variant: str, values: list[float]) -> pd.DataFrame:
    rows = [
        dict(family=family, variant=variant, draw="task", seed=s, task=t, init_value=v + 0.01 * t)
        for s, v in enumerate(values)
        for t in range(5)
    ]
    return pd.DataFrame(rows)


def test_intervals_stay_put_when_other_groups_are_added() -> None:
    study = _load()
    first = pd.concat(
        [_rows("a", "causal", [0.5, 0.9, 0.7, 1.2, 0.4, 0.66]), _rows("a", "oracle", [0.8, 0.6, 0.9, 0.75, 0.7, 0.62])]
    )
    # a family sorting before "a": its draws would come first from a shared generator
    more = pd.concat([first, _rows("0", "causal", [1.0, 0.2]), _rows("0", "oracle", [0.4, 0.3])])
    s1 = study.summarise(first).set_index(["family", "variant"])
    s2 = study.summarise(more).set_index(["family", "variant"])
    cols = ["init_value", "init_value_lo", "init_value_hi", "ratio_to_oracle", "ratio_lo", "ratio_hi"]
    pd.testing.assert_frame_equal(s1[cols], s2.loc[s1.index, cols])
    # the interval is a real one: the mean inside, a positive width
    row = s1.loc[("a", "causal")]
    assert row.init_value_lo < row.init_value < row.init_value_hi
    c1 = study.compare_engines(first, first)
    c2 = study.compare_engines(more, more)
    assert np.allclose(c1[["difference_lo", "difference_hi"]], c2[c2.family == "a"][["difference_lo", "difference_hi"]])


def test_welchs_interval_is_wider_than_the_bootstrap_for_three_clustered_seeds() -> None:
    study = _load()
    ours = _rows("a", "causal", [0.858, 1.276, 0.800])
    reference = _rows("a", "causal", [0.638, 0.665, 0.662])
    row = study.compare_engines(ours, reference).iloc[0]
    # Welch by hand: means and unbiased variances of the per-seed means (+0.02 each from the task offsets)
    a, b = np.array([0.858, 1.276, 0.800]), np.array([0.638, 0.665, 0.662])
    se = np.sqrt(a.var(ddof=1) / 3 + b.var(ddof=1) / 3)
    assert np.isclose(row.difference, a.mean() - b.mean())
    assert row.welch_lo < row.difference - se < row.difference + se < row.welch_hi
    assert row.welch_hi - row.welch_lo > row.difference_hi - row.difference_lo  # the bootstrap is too narrow here
    assert 0.05 < row.welch_p < 0.5 and row.welch_lo < 0 < row.welch_hi
    one = study.compare_engines(_rows("a", "causal", [0.9]), reference).iloc[0]
    assert np.isnan(one.welch_lo) and np.isnan(one.welch_p)
