"""Windy Go-To-Door (paper §4, Experiment 2)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from .core import WindyLayout, WindyMiniGridEnv, WindyTask, lava_corridor_layout

KEY_CELLS = ((7, 2), (9, 1), (9, 4), (9, 7))
DOOR_CELLS = ((13, 1), (13, 3), (13, 5), (13, 7))


class WindyGoToDoorEnv(WindyMiniGridEnv):
    """
    ## Description

    A 15×9 grid with the lava block and windy passages of Windy Pick-Up-Key on its left.  Four
    keys lie at a permutation of (7, 2), (9, 1), (9, 4), (9, 7) and four locked doors of the same
    four colours at a permutation of (13, 1), (13, 3), (13, 5), (13, 7) in a wall (column 13).
    The agent must pick up the key of the target colour and then open the door of that colour.

    ## Action Space

    ``Discrete(5)``: up, down, left, right, stay (see Windy Pick-Up-Key for the mechanism).

    ## Wind

    As in Windy Pick-Up-Key (strong or weak confounding in the passages, calm elsewhere).

    ## Observation

    One-hot cell (the 88 non-wall cells), one-hot phase (find key / find door / done), then the four keys and
    the four doors, each listed by position with normalised (x, y) and a colour one-hot.

    ## Rewards

    Lava −1; picking up the target key +0.5; opening the target door (moving into it carrying the
    key) +1; otherwise 0.05 per cell of approach to the current target (key, then door).

    ## Termination

    Lava, the target door opened, or ``max_steps`` (default 512).

    ## Task distribution

    Key and door positions are uniform permutations; source: colours red/green/blue/purple, task
    ``i`` targets the ``i``-th; target: four colours out of the six.

    ## Registered Configurations

    - ``WindyGoToDoor-v0``
    """

    phases: ClassVar[tuple[str, ...]] = ("find_key", "find_door", "done")
    family: ClassVar[str] = "go_to_door"
    task_seed: ClassVar[int] = 13

    @staticmethod
    def _mission() -> str:
        return "pick up the target key and open the door of its colour"

    @property
    def n_object_slots(self) -> int:
        return 8

    @classmethod
    def make_layout(cls) -> WindyLayout:
        return lava_corridor_layout(15, 9, extra_walls=[(13, 2), (13, 4), (13, 6)])

    @classmethod
    def random_task(cls, rng: np.random.Generator, palette: Sequence[str]) -> WindyTask:
        colours = [palette[i] for i in rng.choice(len(palette), size=4, replace=False)]
        keys = tuple((c, KEY_CELLS[i]) for c, i in zip(colours, rng.permutation(4), strict=True))
        doors = tuple((c, DOOR_CELLS[i]) for c, i in zip(colours, rng.permutation(4), strict=True))
        return WindyTask(keys=keys, doors=doors, target=colours[int(rng.integers(4))])
