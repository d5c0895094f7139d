"""cfb-sb3: counterfactual-bootstrap meta-RL from confounded demonstrations, on Stable-Baselines3.

Importing the package registers the Windy MiniGrid environments with Gymnasium.
"""

from __future__ import annotations

import windy_minigrid  # noqa: F401  (registers the envs)

from .cmdp import TabularCMDP, TabularModel
from .dataset import ObservationalDataset
from .demonstrations import sample_demonstrations
from .maml import MAML
from .identification import CausalBounds, manski_bounds, weak_confounding_bounds
from .posterior import NaiveModel, PosteriorSampler
from .rl2 import RL2, RL2TrialEnv, make_rl2_adaptation_env
from .posterior_env import MultiTaskPosteriorCMDPEnv, PosteriorCMDPEnv

__version__ = "0.1.0"

__all__ = [
    "MAML",
    "RL2",
    "CausalBounds",
    "MultiTaskPosteriorCMDPEnv",
    "NaiveModel",
    "ObservationalDataset",
    "PosteriorCMDPEnv",
    "PosteriorSampler",
    "RL2TrialEnv",
    "TabularCMDP",
    "TabularModel",
    "__version__",
    "make_rl2_adaptation_env",
    "manski_bounds",
    "sample_demonstrations",
    "weak_confounding_bounds",
]
