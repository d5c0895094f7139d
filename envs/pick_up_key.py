"""Windy Pick-Up-Key (paper §4, Experiment 1)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from .core import WindyLayout, WindyMiniGridEnv, WindyTask, lava_corridor_layout


class WindyPickUpKeyEnv(WindyMiniGridEnv):
    """
    ## Description

    A 15×9 grid.  The agent starts on the left at (1, 5); four keys of different colours lie on
    the right, uniformly in ``{(x, y) : 7 ≤ x ≤ 13, 4 ≤ y ≤ 7}``.  One colour is the task's target.
    Between start and keys a block of lava (columns 4–6, rows 3, 5, 7) leaves two short passages
    (rows 4 and 6) in which the wind blows hard towards the lava, and a calm corridor above
    (rows 1–2) that is six moves longer.  A demonstrator that *feels* the wind stops whenever a
    gust would push it into lava and crosses the passages safely; a learner that cannot feel it
    should take the calm corridor.  The wind is the hidden confounder.

    ## Action Space

    | Num | Name  | Action                       |
    |-----|-------|------------------------------|
    | 0   | up    | move up (y − 1)              |
    | 1   | down  | move down (y + 1)            |
    | 2   | left  | move left (x − 1)            |
    | 3   | right | move right (x + 1)           |
    | 4   | stay  | stay put (wind has no effect) |

    Mechanism ``S_{t+1} = S_t + X_t + U_t``: wind along the move carries the agent two cells,
    against it the agent does not move, across it the move is diagonal.  Walls and distractor
    keys block.

    ## Wind (the confounder ``U_t``)

    Drawn every step from a distribution that depends on the agent's cell, over
    (east, south, west, north, none): in the passages (.1, .35, .1, .35, .1) under
    ``confounding="strong"`` and (.025, .025, .025, .025, .9) under ``"weak"``; elsewhere
    (.01, .01, .01, .01, .96).  It appears in ``info["wind"]`` only with ``wind_in_info=True``.

    ## Observation

    A float32 vector: one-hot of the agent's cell (the 91 non-wall cells), one-hot of the phase
    (looking for the key / done), and for each key (listed by position, never by role) its
    normalised (x, y) and a one-hot of its colour over (red, green, blue, purple, yellow, grey).
    The target's identity and the wind are not in it: the task is inferred from reward.

    ## Rewards

    ``Y = g(S_t, S_{t+1})``: entering lava −1; picking up the target key (moving into it) +1;
    otherwise 0.05 per cell by which the lava-free path distance to the target key shrinks
    (negative when it grows).  ``reward_range = (-1, 1)``.

    ## Termination

    Lava, the target key picked up, or ``max_steps`` (truncation, default 512).

    ## Task distribution

    ``domain="source"``: four fixed tasks, key colours red/green/blue/purple, task ``i`` targets
    the ``i``-th colour.  ``domain="target"``: a fixed list of ``n_target_tasks`` (default 5) tasks
    whose four key colours are drawn from the six-colour palette; ``sample_tasks(n)`` draws fresh
    ones.

    ## Registered Configurations

    - ``WindyPickUpKey-v0``
    """

    phases: ClassVar[tuple[str, ...]] = ("find_key", "done")
    family: ClassVar[str] = "pick_up_key"
    task_seed: ClassVar[int] = 11

    @staticmethod
    def _mission() -> str:
        return "pick up the target key without touching the lava"

    @classmethod
    def make_layout(cls) -> WindyLayout:
        return lava_corridor_layout(15, 9)

    @classmethod
    def random_task(cls, rng: np.random.Generator, palette: Sequence[str]) -> WindyTask:
        cells = [(x, y) for x in range(7, 14) for y in range(4, 8)]
        picks = rng.choice(len(cells), size=4, replace=False)
        colours = [palette[i] for i in rng.choice(len(palette), size=4, replace=False)]
        keys = tuple((c, cells[i]) for c, i in zip(colours, picks, strict=True))
        return WindyTask(keys=keys, target=colours[int(rng.integers(4))])
