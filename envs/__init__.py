"""Windy MiniGrid: confounded MiniGrid worlds where a hidden wind pushes the agent towards lava.

Installed as the import package ``windy_minigrid``.  Importing it (or ``cfb_sb3``) registers
``WindyPickUpKey-v0``, ``WindyGoToDoor-v0`` and ``WindyGoToGoal-v0`` with Gymnasium.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from .core import (
    ACTIONS,
    COLOURS,
    SOURCE_PALETTE,
    TARGET_PALETTE,
    WINDS,
    WindyLayout,
    WindyMiniGridEnv,
    WindyTask,
)
from .go_to_door import WindyGoToDoorEnv
from .go_to_goal import WindyGoToGoalEnv
from .pick_up_key import WindyPickUpKeyEnv

ENV_IDS: dict[str, str] = {
    "WindyPickUpKey-v0": "windy_minigrid.pick_up_key:WindyPickUpKeyEnv",
    "WindyGoToDoor-v0": "windy_minigrid.go_to_door:WindyGoToDoorEnv",
    "WindyGoToGoal-v0": "windy_minigrid.go_to_goal:WindyGoToGoalEnv",
}


def register_windy_envs() -> None:
    """Register every Windy MiniGrid id with Gymnasium (idempotent)."""
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point)


register_windy_envs()

__all__ = [
    "ACTIONS",
    "COLOURS",
    "ENV_IDS",
    "SOURCE_PALETTE",
    "TARGET_PALETTE",
    "WINDS",
    "WindyGoToDoorEnv",
    "WindyGoToGoalEnv",
    "WindyLayout",
    "WindyMiniGridEnv",
    "WindyPickUpKeyEnv",
    "WindyTask",
    "register_windy_envs",
]
