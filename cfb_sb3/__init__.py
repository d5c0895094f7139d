"""cfb-sb3: counterfactual-bootstrap meta-RL from confounded demonstrations, on Stable-Baselines3.

Importing the package registers the Windy MiniGrid environments with Gymnasium.  The public API is
exported here, SB3-style (``from cfb_sb3 import manski_bounds, PosteriorSampler, MAML``); the names
are resolved on first use (PEP 562), so ``import cfb_sb3`` and ``cfb --help`` stay cheap.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

import windy_minigrid  # noqa: F401  (registers the envs)

__version__ = "0.1.0"

#: public name -> the module that defines it
_EXPORTS: dict[str, str] = {
    # the tabular core
    "TabularCMDP": "cfb_sb3.cmdp",
    "TabularModel": "cfb_sb3.cmdp",
    "evaluate_policy": "cfb_sb3.cmdp",
    "evaluate_policy_torch": "cfb_sb3.cmdp",
    "plan_optimal_policy": "cfb_sb3.cmdp",
    "q_values": "cfb_sb3.cmdp",
    "SparseTabularModel": "cfb_sb3.sparse_model",
    # data
    "ObservationalDataset": "cfb_sb3.dataset",
    "DatasetMetadata": "cfb_sb3.dataset_schema",
    "sample_demonstrations": "cfb_sb3.demonstrations",
    "collect_with_env": "cfb_sb3.demonstrations",
    "default_demonstrator": "cfb_sb3.demonstrator",
    # identification
    "CausalBounds": "cfb_sb3.identification",
    "ObservationalStatistics": "cfb_sb3.identification",
    "exact_statistics": "cfb_sb3.identification",
    "statistics_from_data": "cfb_sb3.identification",
    "manski_bounds": "cfb_sb3.identification",
    "weak_confounding_bounds": "cfb_sb3.identification",
    "weak_confounding_constants": "cfb_sb3.identification",
    # the posterior
    "NaiveModel": "cfb_sb3.posterior",
    "PosteriorSampler": "cfb_sb3.posterior",
    "build_sources": "cfb_sb3.pretrain",
    # SB3 envs over tabular models
    "PosteriorCMDPEnv": "cfb_sb3.posterior_env",
    "MultiTaskPosteriorCMDPEnv": "cfb_sb3.posterior_env",
    "TabularVecEnv": "cfb_sb3.vec_env",
    "PosteriorVecEnv": "cfb_sb3.vec_env",
    # the Windy tasks' tabular twins
    "compile_task": "cfb_sb3.tasks",
    "successor_support": "cfb_sb3.tasks",
    # common: evaluation of SB3 policies, adaptation, curves
    "policy_table": "cfb_sb3.evaluation",
    "policy_value": "cfb_sb3.evaluation",
    "adapt": "cfb_sb3.adaptation",
    "LearningCurveCallback": "cfb_sb3.curves",
    # algorithms
    "MAML": "cfb_sb3.maml",
    "pretrain_ppo": "cfb_sb3.pretrain",
    "RL2": "cfb_sb3.rl2",
    "RL2TrialEnv": "cfb_sb3.rl2",
    "make_rl2_adaptation_env": "cfb_sb3.rl2",
    "DPT": "cfb_sb3.dpt",
    "pretrain_dpt": "cfb_sb3.dpt",
    "dpt_adapt": "cfb_sb3.dpt",
}

__all__ = sorted([*_EXPORTS, "__version__"])


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'cfb_sb3' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # resolved once
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])


if TYPE_CHECKING:  # what static tools see; at run time the names resolve lazily
    from cfb_sb3.adaptation import adapt
    from cfb_sb3.cmdp import TabularCMDP, TabularModel, evaluate_policy, evaluate_policy_torch, plan_optimal_policy, q_values
    from cfb_sb3.curves import LearningCurveCallback
    from cfb_sb3.dataset import ObservationalDataset
    from cfb_sb3.dataset_schema import DatasetMetadata
    from cfb_sb3.demonstrations import collect_with_env, sample_demonstrations
    from cfb_sb3.demonstrator import default_demonstrator
    from cfb_sb3.dpt import DPT, dpt_adapt, pretrain_dpt
    from cfb_sb3.evaluation import policy_table, policy_value
    from cfb_sb3.identification import (
        CausalBounds,
        ObservationalStatistics,
        exact_statistics,
        manski_bounds,
        statistics_from_data,
        weak_confounding_bounds,
        weak_confounding_constants,
    )
    from cfb_sb3.maml import MAML
    from cfb_sb3.posterior import NaiveModel, PosteriorSampler
    from cfb_sb3.posterior_env import MultiTaskPosteriorCMDPEnv, PosteriorCMDPEnv
    from cfb_sb3.pretrain import build_sources, pretrain_ppo
    from cfb_sb3.rl2 import RL2, RL2TrialEnv, make_rl2_adaptation_env
    from cfb_sb3.sparse_model import SparseTabularModel
    from cfb_sb3.tasks import compile_task, successor_support
    from cfb_sb3.vec_env import PosteriorVecEnv, TabularVecEnv
