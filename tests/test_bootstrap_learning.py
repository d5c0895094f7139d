"""PPO pretrained across causal draws starts better than across the naive model (expensive).

Algorithm 2 with Table 2's hyperparameters, 300 iterations × 512 frames, over the four source tasks of
each family (2,000 demonstrations each, the default :func:`~cfb_sb3.posterior.sources.build_sources`).  The
meta-policy is then evaluated *exactly* on the family's five target tasks (true interventional model,
:mod:`cfb_sb3.common.evaluation`): its mean discounted value must be at least 0.5 above the naive variant's, and
its probability of entering a windy passage lower.  ``bench/init_study.py`` runs the same measurement
over several seeds and writes ``results/init-study/``.

Run: ``pytest -m expensive tests/test_bootstrap_learning.py -s`` (about 2 × 1 min per family on 2 cores).
"""

from __future__ import annotations

import numpy as np
import pytest

import cfb_sb3  # noqa: F401
from cfb_sb3.experiments.diagnostics import TargetTask
from cfb_sb3.posterior.sources import build_sources
from cfb_sb3.pretrained_ppo.pretrain import pretrain_ppo

FAMILIES = ("WindyPickUpKey-v0", "WindyGoToDoor-v0", "WindyGoToGoal-v0")


def init_quality(env_id: str, variant: str, seed: int = 0) -> tuple[float, float]:
    """``(mean exact value, mean passage probability)`` over the five target tasks after pretraining."""
    sources, tables = build_sources(env_id, variant=variant, seed=seed)
    model = pretrain_ppo(sources, tables, n_iterations=300, seed=seed)
    rows = [TargetTask(env_id, task).measure(model) for task in range(5)]
    return float(np.mean([r["init_value"] for r in rows])), float(np.mean([r["passage_prob"] for r in rows]))


@pytest.fixture(scope="module")
def measured() -> dict[tuple[str, str], tuple[float, float]]:
    return {}


def quality(measured: dict, env_id: str, variant: str) -> tuple[float, float]:
    if (env_id, variant) not in measured:
        measured[env_id, variant] = init_quality(env_id, variant)
    return measured[env_id, variant]


@pytest.mark.expensive
@pytest.mark.parametrize("env_id", FAMILIES)
def test_causal_pretraining_starts_at_least_half_a_return_above_naive(measured, env_id: str) -> None:
    causal_value, causal_passage = quality(measured, env_id, "causal")
    naive_value, naive_passage = quality(measured, env_id, "naive")
    print(
        f"{env_id}: exact init value on the target tasks causal {causal_value:.3f} (passage {causal_passage:.3f}), "
        f"naive {naive_value:.3f} (passage {naive_passage:.3f})"
    )
    assert causal_value >= naive_value + 0.5


@pytest.mark.expensive
@pytest.mark.parametrize(
    "env_id",
    [
        pytest.param(
            "WindyPickUpKey-v0",
            marks=pytest.mark.xfail(
                strict=True,
                reason="measured (results/init-study, seed 0): naive 0.025 < causal 0.030; the naive init ends in "
                "lava with probability 1.00 before it reaches a passage (seeds 1-2: naive 0.96-0.97, causal 0.03-0.04)",
            ),
        ),
        "WindyGoToDoor-v0",
        "WindyGoToGoal-v0",
    ],
)
def test_causal_pretraining_enters_the_passages_less_than_naive(measured, env_id: str) -> None:
    _, causal_passage = quality(measured, env_id, "causal")
    _, naive_passage = quality(measured, env_id, "naive")
    assert causal_passage < naive_passage
