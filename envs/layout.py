"""What a Windy world is made of: its actions and winds, colours, rewards, a task's objects and a family's map.

The constants of the mechanism ``S_{t+1} = S_t + X_t + U_t`` (:data:`ACTIONS`, :data:`WINDS` and their vectors),
the wind distributions of paper §4 and appendix C, the rewards, :class:`WindyTask` (where the objects are, which
colour is the target) and :class:`WindyLayout` (walls, lava, windy passages).  The env that moves an agent through
them is :class:`~windy_minigrid.core.WindyMiniGridEnv`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

__all__ = [
    "ACTIONS",
    "ACTION_VECTORS",
    "CALM_WIND",
    "COLOURS",
    "LAVA_REWARD",
    "NO_WIND",
    "PASSAGE_COST",
    "PASSAGE_WIND",
    "SHAPING_PER_CELL",
    "SOURCE_PALETTE",
    "STAY",
    "SUBGOAL_REWARD",
    "SUCCESS_REWARD",
    "TARGET_PALETTE",
    "WINDS",
    "WIND_VECTORS",
    "WindyLayout",
    "WindyTask",
    "canonical_colour",
    "lava_corridor_layout",
]

# ---------------------------------------------------------------------------- constants
ACTIONS: tuple[str, ...] = ("up", "down", "left", "right", "stay")
ACTION_VECTORS: tuple[tuple[int, int], ...] = ((0, -1), (0, 1), (-1, 0), (1, 0), (0, 0))
STAY = 4
WINDS: tuple[str, ...] = ("east", "south", "west", "north", "none")
WIND_VECTORS: tuple[tuple[int, int], ...] = ((1, 0), (0, 1), (-1, 0), (0, -1), (0, 0))
NO_WIND = 4

#: all colours an object can take, in the order of the observation's colour one-hot
COLOURS: tuple[str, ...] = ("red", "green", "blue", "purple", "yellow", "grey")
SOURCE_PALETTE: tuple[str, ...] = ("red", "green", "blue", "purple")
TARGET_PALETTE: tuple[str, ...] = COLOURS
_COLOUR_ALIASES = {"gray": "grey"}

#: wind distributions (east, south, west, north, none), paper §4 and appendix C
PASSAGE_WIND = {"strong": (0.10, 0.35, 0.10, 0.35, 0.10), "weak": (0.025, 0.025, 0.025, 0.025, 0.90)}
CALM_WIND = (0.01, 0.01, 0.01, 0.01, 0.96)

#: rewards (documented in each family's docstring)
LAVA_REWARD = -1.0
SUCCESS_REWARD = 1.0
SUBGOAL_REWARD = 0.5
SHAPING_PER_CELL = 0.05
#: a windy passage cell counts as this many cells in the shaping potential (``WindyMiniGridEnv._bfs_distances``)
PASSAGE_COST = 5


def canonical_colour(colour: str) -> str:
    """Normalise a colour name (``"gray"`` is accepted for MiniGrid's ``"grey"``)."""
    c = _COLOUR_ALIASES.get(str(colour).lower(), str(colour).lower())
    if c not in COLOURS:
        raise ValueError(f"unknown colour {colour!r}; expected one of {list(COLOURS)} (or 'gray')")
    return c


@dataclass(frozen=True)
class WindyTask:
    """One task of a family: where the objects are and which colour is the target.

    :param keys: ``((colour, (x, y)), ...)`` the keys on the map.
    :param target: the target colour (must be one of the keys' colours).
    :param doors: ``((colour, (x, y)), ...)`` doors (Go-To-Door, Go-To-Goal).
    :param goal: goal cell (Go-To-Goal).
    """

    keys: tuple[tuple[str, tuple[int, int]], ...]
    target: str
    doors: tuple[tuple[str, tuple[int, int]], ...] = ()
    goal: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        keys = tuple((canonical_colour(c), (int(p[0]), int(p[1]))) for c, p in self.keys)
        doors = tuple((canonical_colour(c), (int(p[0]), int(p[1]))) for c, p in self.doors)
        object.__setattr__(self, "keys", keys)
        object.__setattr__(self, "doors", doors)
        object.__setattr__(self, "target", canonical_colour(self.target))
        if self.goal is not None:
            object.__setattr__(self, "goal", (int(self.goal[0]), int(self.goal[1])))
        if self.target not in [c for c, _ in keys]:
            raise ValueError(f"target colour {self.target!r} is not among the key colours {[c for c, _ in keys]}")
        cells = [p for _, p in keys] + [p for _, p in doors] + ([self.goal] if self.goal else [])
        if len(set(cells)) != len(cells):
            raise ValueError(f"objects overlap: {cells}")

    @property
    def target_key(self) -> tuple[int, int]:
        return next(p for c, p in self.keys if c == self.target)

    @property
    def target_door(self) -> tuple[int, int] | None:
        return next((p for c, p in self.doors if c == self.target), None)


@dataclass(frozen=True)
class WindyLayout:
    """The fixed geometry of a family: walls, lava and windy passage cells (``(x, y)`` tuples)."""

    width: int
    height: int
    walls: frozenset[tuple[int, int]]
    lava: frozenset[tuple[int, int]]
    passages: frozenset[tuple[int, int]]
    start: tuple[int, int]


def lava_corridor_layout(width: int, height: int, extra_walls: Sequence[tuple[int, int]] = ()) -> WindyLayout:
    """The map all three families share on their left side.

    A block of lava in columns 4–6 on rows 3, 5 and 7 leaves two windy passages (rows 4 and 6)
    between lava, and a calm corridor above (rows 1–2).  The agent starts at (1, 7): through a
    passage the right side is 7 moves away, along the calm corridor 15.
    """
    walls = {(x, 0) for x in range(width)} | {(x, height - 1) for x in range(width)}
    walls |= {(0, y) for y in range(height)} | {(width - 1, y) for y in range(height)}
    walls |= set(extra_walls)
    lava = {(x, y) for x in (4, 5, 6) for y in (3, 5, 7)}
    passages = {(x, y) for x in (4, 5, 6) for y in (4, 6)}
    return WindyLayout(width, height, frozenset(walls), frozenset(lava), frozenset(passages), (1, 7))
