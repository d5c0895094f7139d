"""Windy Go-To-Goal (paper §4, Experiment 3)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from .core import WindyLayout, WindyMiniGridEnv, WindyTask, lava_corridor_layout
from .go_to_door import DOOR_CELLS, KEY_CELLS


class WindyGoToGoalEnv(WindyMiniGridEnv):
    """
    ## Description

    An 18×9 grid: Windy Go-To-Door's room (lava passages on the left, keys at a permutation of
    (7, 2), (9, 1), (9, 4), (9, 7), locked doors in the wall at column 13), and behind the wall a
    small room with a goal uniformly in ``{(x, y) : 14 ≤ x ≤ 16, 6 ≤ y ≤ 7}`` (the paper's region
    starts at column 13, which is the door wall on this map).  The agent must pick up the target
    key, open the door of its colour and reach the goal.

    ## Action Space

    ``Discrete(5)``: up, down, left, right, stay (see Windy Pick-Up-Key for the mechanism).

    ## Wind

    As in Windy Pick-Up-Key.

    ## Observation

    One-hot cell (the 109 non-wall cells), one-hot phase (find key / find door / find goal / done), the four
    keys and four doors (position, colour one-hot; listed by position) and the goal's position.

    ## Rewards

    Lava −1; target key +0.5; target door opened +0.5; goal reached +1; otherwise 0.05 per cell of
    approach to the current target (key, door, goal).

    ## Termination

    Lava, the goal reached with the door open, or ``max_steps`` (default 512).

    ## Task distribution

    As Windy Go-To-Door plus the goal cell.

    ## Registered Configurations

    - ``WindyGoToGoal-v0``
    """

    phases: ClassVar[tuple[str, ...]] = ("find_key", "find_door", "find_goal", "done")
    family: ClassVar[str] = "go_to_goal"
    task_seed: ClassVar[int] = 18
    _has_goal: ClassVar[bool] = True

    @staticmethod
    def _mission() -> str:
        return "pick up the target key, open its door and reach the goal"

    @property
    def n_object_slots(self) -> int:
        return 8

    @classmethod
    def make_layout(cls) -> WindyLayout:
        return lava_corridor_layout(18, 9, extra_walls=[(13, 2), (13, 4), (13, 6)])

    @classmethod
    def random_task(cls, rng: np.random.Generator, palette: Sequence[str]) -> WindyTask:
        colours = [palette[i] for i in rng.choice(len(palette), size=4, replace=False)]
        keys = tuple((c, KEY_CELLS[i]) for c, i in zip(colours, rng.permutation(4), strict=True))
        doors = tuple((c, DOOR_CELLS[i]) for c, i in zip(colours, rng.permutation(4), strict=True))
        goal = (int(rng.integers(14, 17)), int(rng.integers(6, 8)))
        return WindyTask(keys=keys, doors=doors, target=colours[int(rng.integers(4))], goal=goal)
