"""cfb-sb3: counterfactual-bootstrap meta-RL from confounded demonstrations, on Stable-Baselines3.

Importing the package registers the Windy MiniGrid environments with Gymnasium.
"""

from __future__ import annotations

import windy_minigrid  # noqa: F401  (registers the envs)

from .cmdp import TabularCMDP

__version__ = "0.1.0"

__all__ = ["TabularCMDP", "__version__"]
