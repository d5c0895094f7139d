"""cfb-sb3: counterfactual-bootstrap meta-RL from confounded demonstrations, on Stable-Baselines3.

Importing the package registers the Windy MiniGrid environments with Gymnasium.  The public API is
exported here, SB3-style (``from cfb_sb3 import manski_bounds, PosteriorSampler, MAML``); the names
are resolved on first use (PEP 562), so ``import cfb_sb3`` and ``cfb --help`` stay cheap.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

import windy_minigrid  # registers the envs

from cfb_sb3.windy import twin as _twin

_twin.install()  # env.unwrapped.to_cmdp() and env.see() use cfb_sb3's tabular twin and demonstrator

__version__ = "0.1.0"

#: public name -> the module that defines it
_EXPORTS: dict[str, str] = {
    # the tabular core
    "TabularCMDP": "cfb_sb3.core.cmdp",
    "TabularModel": "cfb_sb3.core.cmdp",
    "evaluate_policy": "cfb_sb3.core.cmdp",
    "evaluate_policy_torch": "cfb_sb3.core.cmdp",
    "plan_optimal_policy": "cfb_sb3.core.cmdp",
    "q_values": "cfb_sb3.core.cmdp",
    "SparseTabularModel": "cfb_sb3.core.sparse_model",
    "ModelSource": "cfb_sb3.core.sources",
    "FixedModelSource": "cfb_sb3.core.sources",
    "cmdp_from_toy_text": "cfb_sb3.core.toy_text",
    "model_from_toy_text": "cfb_sb3.core.toy_text",
    "sense_confounder": "cfb_sb3.core.toy_text",
    # data
    "ObservationalDataset": "cfb_sb3.data.dataset",
    "DatasetMetadata": "cfb_sb3.data.schema",
    "sample_demonstrations": "cfb_sb3.data.demonstrations",
    "collect_with_env": "cfb_sb3.data.demonstrations",
    "default_demonstrator": "cfb_sb3.data.demonstrator",
    # identification
    "CausalBounds": "cfb_sb3.identification.bounds",
    "ObservationalStatistics": "cfb_sb3.identification.bounds",
    "exact_statistics": "cfb_sb3.identification.bounds",
    "statistics_from_data": "cfb_sb3.identification.bounds",
    "manski_bounds": "cfb_sb3.identification.bounds",
    "weak_confounding_bounds": "cfb_sb3.identification.bounds",
    "weak_confounding_constants": "cfb_sb3.identification.bounds",
    # the posterior
    "NaiveModel": "cfb_sb3.posterior.sampler",
    "PosteriorSampler": "cfb_sb3.posterior.sampler",
    "build_sources": "cfb_sb3.posterior.sources",
    "MechanismBounds": "cfb_sb3.posterior.mechanism",
    "mechanism_bounds": "cfb_sb3.posterior.mechanism",
    # SB3 envs over tabular models
    "PosteriorCMDPEnv": "cfb_sb3.tabular_envs.posterior_env",
    "MultiTaskPosteriorCMDPEnv": "cfb_sb3.tabular_envs.posterior_env",
    "TabularVecEnv": "cfb_sb3.tabular_envs.tabular_vec_env",
    "PosteriorVecEnv": "cfb_sb3.tabular_envs.posterior_vec_env",
    # the Windy tasks' tabular twins
    "compile_task": "cfb_sb3.windy.tasks",
    "successor_support": "cfb_sb3.windy.tasks",
    # common: evaluation of SB3 policies, adaptation, curves
    "policy_table": "cfb_sb3.common.evaluation",
    "policy_value": "cfb_sb3.common.evaluation",
    "adapt": "cfb_sb3.common.adaptation",
    "LearningCurveCallback": "cfb_sb3.common.curves",
    # algorithms
    "MAML": "cfb_sb3.maml",
    "pretrain_ppo": "cfb_sb3.pretrained_ppo.pretrain",
    "PretrainedPPO": "cfb_sb3.pretrained_ppo.algorithm",
    "RL2": "cfb_sb3.rl2",
    "RL2TrialEnv": "cfb_sb3.rl2",
    "make_rl2_adaptation_env": "cfb_sb3.rl2",
    "DPT": "cfb_sb3.dpt",
    "DPTLearner": "cfb_sb3.dpt",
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
    from cfb_sb3.common.adaptation import adapt
    from cfb_sb3.core.cmdp import (
        TabularCMDP,
        TabularModel,
        evaluate_policy,
        evaluate_policy_torch,
        plan_optimal_policy,
        q_values,
    )
    from cfb_sb3.common.curves import LearningCurveCallback
    from cfb_sb3.data.dataset import ObservationalDataset
    from cfb_sb3.data.schema import DatasetMetadata
    from cfb_sb3.data.demonstrations import collect_with_env, sample_demonstrations
    from cfb_sb3.data.demonstrator import default_demonstrator
    from cfb_sb3.dpt import DPT, DPTLearner, dpt_adapt, pretrain_dpt
    from cfb_sb3.common.evaluation import policy_table, policy_value
    from cfb_sb3.identification.bounds import (
        CausalBounds,
        ObservationalStatistics,
        exact_statistics,
        manski_bounds,
        statistics_from_data,
        weak_confounding_bounds,
        weak_confounding_constants,
    )
    from cfb_sb3.maml import MAML
    from cfb_sb3.posterior.sampler import NaiveModel, PosteriorSampler
    from cfb_sb3.tabular_envs.posterior_env import MultiTaskPosteriorCMDPEnv, PosteriorCMDPEnv
    from cfb_sb3.posterior.mechanism import MechanismBounds, mechanism_bounds
    from cfb_sb3.posterior.sources import build_sources
    from cfb_sb3.pretrained_ppo.algorithm import PretrainedPPO
    from cfb_sb3.pretrained_ppo.pretrain import pretrain_ppo
    from cfb_sb3.rl2 import RL2, RL2TrialEnv, make_rl2_adaptation_env
    from cfb_sb3.core.sources import FixedModelSource, ModelSource
    from cfb_sb3.core.sparse_model import SparseTabularModel
    from cfb_sb3.core.toy_text import cmdp_from_toy_text, model_from_toy_text, sense_confounder
    from cfb_sb3.windy.tasks import compile_task, successor_support
    from cfb_sb3.tabular_envs.posterior_vec_env import PosteriorVecEnv
    from cfb_sb3.tabular_envs.tabular_vec_env import TabularVecEnv
