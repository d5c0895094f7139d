"""The runnable examples under ``examples/``, at their fast sizes: they run, and show what their guides say."""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pandas as pd
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"examples_{name}", EXAMPLES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def cliff() -> tuple[ModuleType, dict[str, Any], float]:
    module = _load("own_data_cliffwalking")
    start = time.process_time()  # CPU time: a busy machine must not fail the test, a slower example must
    results = module.main(fast=True)
    return module, results, time.process_time() - start


def _agree(a: float, b: float, se: float) -> bool:
    return abs(a - b) <= 4.5 * se + 1e-6


def test_cliffwalking_runs_in_under_a_minute(cliff) -> None:
    _, results, seconds = cliff
    assert seconds < 60, f"the fast example took {seconds:.0f} CPU s"
    assert results["n_episodes"] == 400 and set(results["ppo"]) == {"naive", "causal"}


def test_cliffwalking_ground_truth_is_gymnasiums(cliff) -> None:
    """The exact values are those of gymnasium's env: the logs' mean return and a plan's rollouts agree with them."""
    module, results, _ = cliff
    world = module.true_world()
    demo = module.make_demonstrator(world)
    expert = float(np.dot(demo.weights, list(results["expert"].values())))
    data = results["data"]
    assert _agree(data["mean_return"], expert, data["mean_return_se"])
    mean, se = results["monte_carlo"]["real_env"]
    assert _agree(mean, results["planning"][results["monte_carlo"]["world"]][2], se)
    # the expert's randomness is independent of the slip: the logs fall as often as the exact model says
    assert _agree(data["falls"], data["falls_expected"], data["falls_se"])
    # the slip-sensing expert beats every slip-blind policy by far; its logs rarely fall
    assert results["expert"]["bold"] > results["optimum"] + 30
    assert data["falls"] < 0.1 * data["episodes"]


def test_cliffwalking_expert_randomness_is_independent_of_the_slip(cliff) -> None:
    """A uniformly random expert's actions carry no trace of the slip it sensed (the two streams are independent)."""
    module, _, _ = cliff
    world = module.true_world()
    frame, slips = module.collect_logs_and_slips(world, module.make_demonstrator(world, epsilon=1.0), 60, seed=0)
    assert len(frame) > 3000
    np.testing.assert_allclose(pd.crosstab(slips, frame["action"], normalize="index").to_numpy(), 0.25, atol=0.06)


def test_cliffwalking_posterior_env_matches_the_exact_believed_value(cliff) -> None:
    _, results, _ = cliff
    mean, se = results["monte_carlo"]["posterior_env"]
    believed, believed_se, _ = results["planning"][results["monte_carlo"]["world"]]
    assert abs(mean - believed) <= 4.5 * np.hypot(se, believed_se)


def test_cliffwalking_data_round_trip_and_assumption_check(cliff) -> None:
    _, results, _ = cliff
    if importlib.util.find_spec("minari") is not None:
        assert results["minari"] is True
    # a fall and a bump into the wall both take the start cell back to itself, with rewards −100 and −1
    assert results["conflicts"] == [(36, 36)]
    # a fall costs -100 however far the start is: no potential difference explains it
    assert results["potential"].startswith("rejected: the observed rewards are not a potential difference")
    # on the cliff edge, pressing down or right moves one cell right in the logs, against 1/3 in truth; a fall in
    # three becomes a rare one: the slip-sensing expert's signature
    edge = results["data"]["edge"].set_index("action")
    for action in "v>":
        assert edge.loc[action, "rows"] > 200
        assert edge.loc[action, "logged right"] > 0.9 and edge.loc[action, "true right"] == pytest.approx(1 / 3)
        assert edge.loc[action, "logged fall"] < 0.05 and edge.loc[action, "true fall"] == pytest.approx(1 / 3)


def test_cliffwalking_naive_bias_and_the_bootstrap_fix(cliff) -> None:
    """Exact planning: the naive model believes a walk along the edge beats the optimum and truly falls; the
    bounds with Manski rewards or the assumption-free support recover the slip-blind optimum."""
    _, results, _ = cliff
    optimum, planning = results["optimum"], results["planning"]
    naive_believed, _, naive_true = planning["naive"]
    assert naive_believed > optimum + 30  # believes it beats the slip-blind optimum ...
    assert naive_true < optimum - 300  # ... and truly falls again and again
    for name in ("causal-manski", "causal-all"):
        believed, _, true = planning[name]
        assert true == pytest.approx(optimum, abs=1e-6), name
        assert believed < true  # pessimistic, never fooled
    assert planning["causal"][2] > naive_true


def test_cliffwalking_ppo_is_evaluated_exactly(cliff) -> None:
    _, results, _ = cliff
    for name, (believed, true) in results["ppo"].items():
        assert np.isfinite(believed) and np.isfinite(true), name
    naive_believed, naive_true = results["ppo"]["naive"]
    assert naive_believed > naive_true + 100  # even an untrained policy: the naive world hides the falls


def test_cliffwalking_rejects_unknown_ppo_worlds(cliff) -> None:
    module, _, _ = cliff
    with pytest.raises(ValueError, match=r"unknown ppo_worlds \['oracle'\]"):
        module.main(fast=True, ppo_worlds=["oracle"])
