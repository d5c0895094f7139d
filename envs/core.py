"""Shared machinery of the Windy MiniGrid families: the base env :class:`WindyMiniGridEnv`.

One physics function, :meth:`WindyMiniGridEnv.physics`, moves the agent; the MiniGrid env steps
with it and :meth:`WindyMiniGridEnv.tabular_tables` enumerates it, so the tabular twin is exact by
construction.  A state is ``(x, y, phase)``: the agent's cell and how far the task has progressed
(``0`` = looking for the target key, ``1`` = carrying it, ``2`` = its door open, and the family's
``done`` phase once the task is solved).  Lava cells are terminal states.  The pieces a world is made of
(actions, winds, colours, rewards, :class:`~windy_minigrid.layout.WindyTask`, :class:`~windy_minigrid.layout.WindyLayout`)
are in :mod:`windy_minigrid.layout`, re-exported here.
"""

from __future__ import annotations

import heapq
from collections import deque
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from minigrid.core.grid import Grid
from minigrid.core.mission import MissionSpace
from minigrid.core.world_object import Door, Goal, Key, Lava, Wall, WorldObj
from minigrid.minigrid_env import MiniGridEnv

# the world's pieces (.layout), re-exported where the families and cfb_sb3 import them from
from .layout import (
    ACTION_VECTORS,
    ACTIONS,
    CALM_WIND,
    COLOURS,
    LAVA_REWARD,
    NO_WIND,
    PASSAGE_COST,
    PASSAGE_WIND,
    SHAPING_PER_CELL,
    SOURCE_PALETTE,
    STAY,
    SUBGOAL_REWARD,
    SUCCESS_REWARD,
    TARGET_PALETTE,
    WIND_VECTORS,
    WINDS,
    WindyLayout,
    WindyTask,
)
from .layout import canonical_colour as canonical_colour
from .layout import lava_corridor_layout as lava_corridor_layout


class WindyMiniGridEnv(MiniGridEnv):
    """Base class of the Windy MiniGrid families (see the family classes for the full docs).

    :param task: index into the domain's task list, or a :class:`~windy_minigrid.layout.WindyTask`.
    :param domain: ``"source"`` (palette red/green/blue/purple) or ``"target"`` (adds yellow, grey).
    :param confounding: ``"strong"`` (passage wind .1/.35/.1/.35/.1) or ``"weak"`` (no wind .9).
    :param max_steps: time limit of an episode.
    :param render_mode: ``None`` or ``"rgb_array"`` (``"human"`` needs a display).
    :param show_wind: shade the windy passage cells when rendering.
    :param wind_in_info: put the confounder ``U_t`` in ``info["wind"]`` (diagnostics only; no
        learner should see it).
    :param n_target_tasks: size of the target domain's fixed evaluation task list.
    :param passage_cost: how many cells a windy passage cell counts as in the shaping potential
        (default :data:`~windy_minigrid.layout.PASSAGE_COST`; ``1`` is the plain path length, which points through the
        passages).  The shaping ablation varies it to show how much the reward's own hint decides the outcome.
    """

    #: phases of the task, overridden by each family; the last one is ``done``
    phases: ClassVar[tuple[str, ...]] = ("find_key", "done")
    family: ClassVar[str] = "base"
    n_source_tasks: ClassVar[int] = 4
    task_seed: ClassVar[int] = 0
    # MiniGrid assigns these two without annotations, so mypy infers ``tuple[int, int]`` from its ``(0, 1)``
    # and ``None`` from its ``None``; these are the types they hold here (and in MiniGrid's own ``step``)
    #: (lava reward, success reward)
    reward_range: tuple[float, float]  # type: ignore[assignment]
    #: the object carried (the key once picked up), else ``None``
    carrying: WorldObj | None  # type: ignore[assignment]

    def __init__(
        self,
        task: int | WindyTask = 0,
        domain: str = "source",
        confounding: str = "strong",
        max_steps: int = 512,
        render_mode: str | None = None,
        show_wind: bool = False,
        wind_in_info: bool = False,
        n_target_tasks: int = 5,
        tile_size: int = 32,
        passage_cost: float = PASSAGE_COST,
    ) -> None:
        if domain not in ("source", "target"):
            raise ValueError(f"unknown domain {domain!r}; expected 'source' or 'target'")
        if confounding not in PASSAGE_WIND:
            raise ValueError(f"unknown confounding level {confounding!r}; expected one of {list(PASSAGE_WIND)}")
        if isinstance(max_steps, bool) or not isinstance(max_steps, int | np.integer) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
        number = not isinstance(passage_cost, bool) and isinstance(passage_cost, int | float | np.integer | np.floating)
        if not number or not np.isfinite(passage_cost) or passage_cost < 1:
            raise ValueError(
                f"passage_cost must be a finite number >= 1 (a passage cell costs at least a plain cell), got {passage_cost!r}"
            )
        if render_mode not in (None, "rgb_array", "human"):
            raise ValueError(f"unknown render_mode {render_mode!r}; expected None, 'rgb_array' or 'human'")
        self.layout = self.make_layout()
        self.domain = domain
        self.confounding = confounding
        self.passage_cost = float(passage_cost)
        self.show_wind = bool(show_wind)
        self.wind_in_info = bool(wind_in_info)
        self.n_target_tasks = int(n_target_tasks)
        super().__init__(
            mission_space=MissionSpace(mission_func=self._mission),
            width=self.layout.width,
            height=self.layout.height,
            max_steps=int(max_steps),
            see_through_walls=True,
            render_mode=render_mode,
            highlight=False,
            tile_size=tile_size,
        )
        self.action_space = spaces.Discrete(len(ACTIONS))
        self._cells = [
            (x, y) for y in range(self.layout.height) for x in range(self.layout.width) if (x, y) not in self.layout.walls
        ]
        self._cell_index = {c: i for i, c in enumerate(self._cells)}
        self.observation_space = spaces.Box(0.0, 1.0, shape=(self.obs_dim,), dtype=np.float32)
        self.reward_range = (LAVA_REWARD, SUCCESS_REWARD)
        wind = np.tile(np.asarray(CALM_WIND), (self.layout.width, self.layout.height, 1))
        for x, y in self.layout.passages:
            wind[x, y] = PASSAGE_WIND[confounding]
        self._wind_table = wind
        self._wind_cdf = np.cumsum(wind, axis=-1)
        self._cmdp_cache: dict[Any, Any] = {}
        self.set_task(task)
        self.agent_pos = self.layout.start
        self.agent_dir = 0
        self.phase = 0
        self.demonstrator = None

    # ------------------------------------------------------------------ family hooks
    @staticmethod
    def _mission() -> str:
        return "reach the target object without touching the lava"

    @classmethod
    def make_layout(cls) -> WindyLayout:
        raise NotImplementedError

    @classmethod
    def random_task(cls, rng: np.random.Generator, palette: Sequence[str]) -> WindyTask:
        raise NotImplementedError

    @property
    def n_object_slots(self) -> int:
        return 4

    @property
    def obs_dim(self) -> int:
        goal = 2 if self._has_goal else 0
        return len(self._cells) + len(self.phases) + self.n_object_slots * (2 + len(COLOURS)) + goal

    _has_goal: ClassVar[bool] = False

    # ------------------------------------------------------------------ tasks
    @classmethod
    def task_list(cls, domain: str, n_target_tasks: int = 5) -> list[WindyTask]:
        """The fixed, reproducible task list of a domain (4 source tasks; ``n_target_tasks`` target ones)."""
        if domain == "source":
            rng = np.random.default_rng([cls.task_seed, 0])
            tasks = []
            for target in SOURCE_PALETTE:  # each source colour is the target once
                task = cls.random_task(rng, SOURCE_PALETTE)
                tasks.append(WindyTask(task.keys, target, task.doors, task.goal))
            return tasks
        if domain == "target":
            rng = np.random.default_rng([cls.task_seed, 1])
            return [cls.random_task(rng, TARGET_PALETTE) for _ in range(n_target_tasks)]
        raise ValueError(f"unknown domain {domain!r}; expected 'source' or 'target'")

    @property
    def tasks(self) -> list[WindyTask]:
        return self.task_list(self.domain, self.n_target_tasks)

    def sample_tasks(self, n: int) -> list[WindyTask]:
        """Draw ``n`` tasks from the domain's task distribution, with ``self.np_random``."""
        if n < 0:
            raise ValueError(f"n must be non-negative, got {n}")
        palette = SOURCE_PALETTE if self.domain == "source" else TARGET_PALETTE
        return [self.random_task(self.np_random, palette) for _ in range(n)]

    def set_task(self, task: int | WindyTask) -> None:
        """Switch to a task (an index into :attr:`tasks` or a :class:`~windy_minigrid.layout.WindyTask`); takes effect
        at once."""
        if isinstance(task, WindyTask):
            resolved = task
        elif isinstance(task, int | np.integer) and not isinstance(task, bool):
            tasks = self.tasks
            if not 0 <= int(task) < len(tasks):
                raise ValueError(f"unknown task index {task!r} for domain {self.domain!r}; expected 0..{len(tasks) - 1}")
            resolved = tasks[int(task)]
        else:
            raise ValueError(f"task must be an int index or a WindyTask, got {task!r}")
        palette = SOURCE_PALETTE if self.domain == "source" else TARGET_PALETTE
        for colour, _ in resolved.keys + resolved.doors:
            if colour not in palette:
                raise ValueError(f"colour {colour!r} is not in the {self.domain} palette {list(palette)}")
        self._check_task_geometry(resolved)
        self.task = resolved
        self._keys = {p: c for c, p in resolved.keys}
        self._doors = {p: c for c, p in resolved.doors}
        self._distances = [self._bfs_distances(phase) for phase in range(len(self.phases) - 1)]
        self._static_obs = self._encode_objects()
        self.demonstrator = None

    def _check_task_geometry(self, task: WindyTask) -> None:
        lay = self.layout
        for _, p in task.keys + task.doors + ((("goal", task.goal),) if task.goal else ()):
            if not (0 < p[0] < lay.width - 1 and 0 < p[1] < lay.height - 1) or p in lay.lava or p == lay.start:
                raise ValueError(f"object position {p} is outside the interior, on lava or on the start cell")

    # ------------------------------------------------------------------ geometry
    def _phase_target(self, phase: int) -> tuple[int, int] | None:
        name = self.phases[phase]
        if name == "find_key":
            return self.task.target_key
        if name == "find_door":
            return self.task.target_door
        if name == "find_goal":
            return self.task.goal
        return None

    def _enter(self, cell: tuple[int, int], phase: int) -> tuple[str, int]:
        """What happens when the agent moves into ``cell`` in ``phase``: (kind, new phase).

        kind is ``"blocked"``, ``"free"``, ``"lava"`` or ``"event"`` (the phase advanced; the move stops).
        """
        if cell in self.layout.walls:
            return "blocked", phase
        if cell in self.layout.lava:
            return "lava", phase
        name = self.phases[phase]
        if cell in self._keys:
            if self._keys[cell] == self.task.target and phase == 0:
                return "event", phase + 1
            if self._keys[cell] == self.task.target:  # picked up already: the cell is empty
                return "free", phase
            return "blocked", phase
        if cell in self._doors:
            if self._doors[cell] == self.task.target:
                if name == "find_door":
                    return "event", phase + 1
                if phase > self.phases.index("find_door"):
                    return "free", phase  # open
            return "blocked", phase
        if self.task.goal is not None and cell == self.task.goal and name == "find_goal":
            return "event", phase + 1
        return "free", phase

    def physics(self, pos: tuple[int, int], phase: int, action: int, wind: int) -> tuple[tuple[int, int], int]:
        """The mechanism ``S_{t+1} = S_t + X_t + U_t`` (paper Example 1).

        Staying ignores the wind.  A move with the wind along it goes two cells, against it none,
        across it diagonally (if the diagonal cell is a wall or a closed object, the plain move
        happens instead).  Walls block; lava stops the agent (terminal); reaching the phase's target
        stops it too.
        """
        if phase == len(self.phases) - 1 or pos in self.layout.lava or action == STAY:
            return pos, phase
        dx, dy = ACTION_VECTORS[action]
        ux, uy = WIND_VECTORS[wind]
        if wind == NO_WIND:
            path = [(pos[0] + dx, pos[1] + dy)]
        elif (ux, uy) == (dx, dy):
            path = [(pos[0] + dx, pos[1] + dy), (pos[0] + 2 * dx, pos[1] + 2 * dy)]
        elif (ux, uy) == (-dx, -dy):
            path = []
        else:
            diag = (pos[0] + dx + ux, pos[1] + dy + uy)
            kind, _ = self._enter(diag, phase)
            path = [(pos[0] + dx, pos[1] + dy)] if kind == "blocked" else [diag]
        for cell in path:
            kind, new_phase = self._enter(cell, phase)
            if kind == "blocked":
                break
            pos = cell
            if kind in ("lava", "event"):
                return pos, new_phase
        return pos, phase

    def is_terminal(self, pos: tuple[int, int], phase: int) -> bool:
        return pos in self.layout.lava or phase == len(self.phases) - 1

    def _bfs_distances(self, phase: int) -> dict[tuple[int, int], float]:
        """Shaping potential: the length of the shortest lava-free path from every cell to the phase's
        target, where entering a windy passage cell counts as ``passage_cost`` cells (default
        :data:`~windy_minigrid.layout.PASSAGE_COST`).

        The potential thus points along the route a wind-blind agent should take (the calm
        corridor); plain path length would point through the passages and leave PPO stuck at
        their mouths, where every way forward first loses shaping reward.
        """
        target = self._phase_target(phase)
        if target is None:
            raise ValueError(f"phase {phase} ({self.phases[phase]!r}) has no target to measure distances to")
        dist: dict[tuple[int, int], float] = {target: 0.0}
        heap: list[tuple[float, tuple[int, int]]] = [(0.0, target)]
        while heap:
            d, c = heapq.heappop(heap)
            if d > dist[c]:
                continue
            # moving from n into c costs the entry cost of c
            step = self.passage_cost if c in self.layout.passages else 1
            for dx, dy in ACTION_VECTORS[:4]:
                n = (c[0] + dx, c[1] + dy)
                if n in self.layout.walls or n in self.layout.lava:
                    continue
                kind, _ = self._enter(n, phase)
                if kind == "blocked" and n != target:
                    continue
                if d + step < dist.get(n, 1 << 30):
                    dist[n] = d + step
                    heapq.heappush(heap, (d + step, n))
        return dist

    def _distance(self, pos: tuple[int, int], phase: int) -> float:
        return self._distances[phase].get(pos, self.layout.width * self.layout.height)

    def reward(self, pos: tuple[int, int], phase: int, new_pos: tuple[int, int], new_phase: int) -> float:
        """``Y = g(S_t, S_{t+1})``: lava −1, success +1, a sub-goal +0.5, otherwise 0.05 per unit of approach
        (the potential of :meth:`_bfs_distances`)."""
        if pos in self.layout.lava or phase == len(self.phases) - 1:
            return 0.0
        if new_pos in self.layout.lava:
            return LAVA_REWARD
        if new_phase == len(self.phases) - 1:
            return SUCCESS_REWARD
        if new_phase > phase:
            return SUBGOAL_REWARD
        return SHAPING_PER_CELL * (self._distance(pos, phase) - self._distance(new_pos, phase))

    # ------------------------------------------------------------------ observation
    def _encode_objects(self) -> np.ndarray:
        objects = sorted(self.task.keys, key=lambda o: (o[1][1], o[1][0]))
        objects += sorted(self.task.doors, key=lambda o: (o[1][1], o[1][0]))
        vec = np.zeros(self.n_object_slots * (2 + len(COLOURS)) + (2 if self._has_goal else 0), dtype=np.float32)
        for i, (colour, (x, y)) in enumerate(objects):
            base = i * (2 + len(COLOURS))
            vec[base] = x / (self.layout.width - 1)
            vec[base + 1] = y / (self.layout.height - 1)
            vec[base + 2 + COLOURS.index(colour)] = 1.0
        if self._has_goal and self.task.goal is not None:
            vec[-2] = self.task.goal[0] / (self.layout.width - 1)
            vec[-1] = self.task.goal[1] / (self.layout.height - 1)
        return vec

    def observation(self, pos: tuple[int, int], phase: int) -> np.ndarray:
        """The float32 observation of a state: one-hot cell, one-hot phase, the object layout.

        It never contains the wind, nor which colour is the target (objects are listed by position).
        """
        obs = np.zeros(self.obs_dim, dtype=np.float32)
        obs[self._cell_index[pos]] = 1.0
        obs[len(self._cells) + phase] = 1.0
        obs[len(self._cells) + len(self.phases) :] = self._static_obs
        return obs

    # ------------------------------------------------------------------ gym API
    def _gen_grid(self, width: int, height: int) -> None:
        self.grid = Grid(width, height)
        for x, y in self.layout.walls:
            self.grid.set(x, y, Wall())
        for x, y in self.layout.lava:
            self.grid.set(x, y, Lava())
        for colour, (x, y) in self.task.keys:
            self.grid.set(x, y, Key(colour))
        for colour, (x, y) in self.task.doors:
            self.grid.set(x, y, Door(colour, is_locked=True))
        if self.task.goal is not None:
            self.grid.set(*self.task.goal, Goal())
        self.agent_pos = self.layout.start
        self.agent_dir = 0
        self.mission = self._mission()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.phase = 0
        self._demo_type = None
        return self.observation(self.agent_cell, self.phase), {"state_index": self.state_index()}

    def draw_wind(self) -> int:
        """Draw ``U_t ~ P(u | agent cell)`` with ``self.np_random``."""
        x, y = self.agent_pos
        return int(np.searchsorted(self._wind_cdf[x, y], self.np_random.random(), side="right").clip(0, 4))

    def _apply(self, action: int, wind: int):
        ax, ay = self.agent_pos
        pos, phase = (int(ax), int(ay)), self.phase
        new_pos, new_phase = self.physics(pos, phase, action, wind)
        reward = self.reward(pos, phase, new_pos, new_phase)
        self._sync_grid(phase, new_phase)
        self.agent_pos, self.phase = new_pos, new_phase
        self.step_count += 1
        terminated = self.is_terminal(new_pos, new_phase)
        truncated = self.step_count >= self.max_steps and not terminated
        info: dict[str, Any] = {"success": new_phase == len(self.phases) - 1, "state_index": self.state_index()}
        if self.wind_in_info:
            info["wind"] = wind
        if self.render_mode == "human":
            self.render()
        return self.observation(new_pos, new_phase), float(reward), terminated, truncated, info

    def _sync_grid(self, phase: int, new_phase: int) -> None:
        """Keep the MiniGrid grid (used for rendering) in step with the phase."""
        if new_phase == phase:
            return
        if self.phases[phase] == "find_key":
            self.grid.set(*self.task.target_key, None)
            self.carrying = Key(self.task.target)
        elif self.phases[phase] == "find_door" and self.task.target_door is not None:
            door = self.grid.get(*self.task.target_door)
            if isinstance(door, Door):
                door.is_locked, door.is_open = False, True

    def step(self, action):
        """The learner's intervention ``do(X_t = action)``: the wind is drawn and hidden."""
        if not self.action_space.contains(action):
            raise ValueError(f"invalid action {action!r}; expected an integer in [0, {len(ACTIONS)})")
        return self._apply(int(action), self.draw_wind())

    def see(self, behaviour=None):
        """Observational mode (Causal-Gymnasium's ``see``): a wind-reading behaviour policy acts.

        :param behaviour: callable ``(state_index, wind, rng) -> action``, or ``None`` for the task's
            default demonstrator (installed by ``cfb_sb3``: its ``default_demonstrator``).
        :return: ``(obs, action, reward, terminated, truncated, info)``; the wind is in ``info`` only
            with ``wind_in_info=True``.
        """
        wind = self.draw_wind()
        if behaviour is None:
            if self.demonstrator is None:
                if type(self).default_demonstrator_factory is None:
                    raise RuntimeError("see() without a behaviour uses cfb_sb3's demonstrator: `import cfb_sb3` first")
                self.demonstrator = type(self).default_demonstrator_factory(self)
            if getattr(self, "_demo_type", None) is None:
                self._demo_type = self.demonstrator.draw_type(self.np_random)
            action = self.demonstrator.act(self.state_index(), wind, self.np_random, self._demo_type)
        else:
            action = int(behaviour(self.state_index(), wind, self.np_random))
        obs, reward, terminated, truncated, info = self._apply(action, wind)
        return obs, action, reward, terminated, truncated, info

    def render(self):
        if self.show_wind:
            mask = np.zeros((self.width, self.height), dtype=bool)
            for x, y in self.layout.passages:
                mask[x, y] = True
            img = self.grid.render(self.tile_size, self.agent_pos, self.agent_dir, highlight_mask=mask)
            if self.render_mode == "rgb_array":
                return img
        return super().render()

    # ------------------------------------------------------------------ tabular twin
    @property
    def agent_cell(self) -> tuple[int, int]:
        """``agent_pos`` as a tuple of Python ints (MiniGrid keeps either a tuple or an array)."""
        return (int(self.agent_pos[0]), int(self.agent_pos[1]))

    def _state_key(self) -> tuple[int, int, int]:
        return (*self.agent_cell, int(self.phase))

    def _enumerate_states(self) -> list[tuple[int, int, int]]:
        key = ("states", self.task)
        if key not in self._cmdp_cache:
            start = (*self.layout.start, 0)
            seen = {start}
            order = [start]
            queue = deque([start])
            while queue:
                x, y, ph = queue.popleft()
                if self.is_terminal((x, y), ph):
                    continue
                for a in range(len(ACTIONS)):
                    for u in range(len(WINDS)):
                        (nx, ny), nph = self.physics((x, y), ph, a, u)
                        s = (nx, ny, nph)
                        if s not in seen:
                            seen.add(s)
                            order.append(s)
                            queue.append(s)
            self._cmdp_cache[key] = sorted(order, key=lambda s: (s[2], s[1], s[0]))
        return self._cmdp_cache[key]

    def state_index(self) -> int:
        """Index of the current state in :meth:`to_cmdp`'s tables."""
        index = self._cmdp_cache.get(("index", self.task))
        if index is None:
            index = {s: i for i, s in enumerate(self._enumerate_states())}
            self._cmdp_cache[("index", self.task)] = index
        return index[self._state_key()]

    def state_labels(self) -> list[tuple[int, int, int]]:
        """``(x, y, phase)`` of every tabular state, in index order."""
        return list(self._enumerate_states())

    #: installed by ``cfb_sb3`` on import (``cfb_sb3.windy.twin``): ``(env, with_demonstrator, **kwargs) ->
    #: TabularCMDP``.  This package stays standalone: it exposes the physics (:meth:`tabular_tables`) and
    #: imports nothing from ``cfb_sb3``.
    tabular_compiler: ClassVar[Any] = None
    #: installed by ``cfb_sb3``: ``env -> demonstrator`` (the default wind-sensing behaviour of :meth:`see`)
    default_demonstrator_factory: ClassVar[Any] = None

    def tabular_tables(self) -> dict[str, Any]:
        """The structural model of the current task as arrays, enumerated from :meth:`physics`.

        :return: ``wind_probs`` (S, U) ``P(u | s)``; ``next_state`` (S, X, U) ``f_S(s, x, u)``; ``reward_fn``
            (S, X, U) ``f_Y(s, x, u)``; ``terminal`` (S,); ``initial`` (S,); ``horizon``; ``obs_table`` (S, obs_dim)
            (what :meth:`step` emits in each state); ``reward_range``; ``state_labels``; ``success`` and
            ``passage`` (S,) bool masks.
        """
        states = self._enumerate_states()
        index = {s: i for i, s in enumerate(states)}
        n_s, n_x, n_u = len(states), len(ACTIONS), len(WINDS)
        nxt = np.zeros((n_s, n_x, n_u), dtype=np.int64)
        rew = np.zeros((n_s, n_x, n_u))
        wind = np.zeros((n_s, n_u))
        terminal = np.zeros(n_s, dtype=bool)
        obs = np.zeros((n_s, self.obs_dim), dtype=np.float32)
        for i, (x, y, ph) in enumerate(states):
            wind[i] = self._wind_table[x, y]
            terminal[i] = self.is_terminal((x, y), ph)
            obs[i] = self.observation((x, y), ph)
            for a in range(n_x):
                for u in range(n_u):
                    (nx_, ny_), nph = self.physics((x, y), ph, a, u)
                    nxt[i, a, u] = index[(nx_, ny_, nph)]
                    rew[i, a, u] = self.reward((x, y), ph, (nx_, ny_), nph)
        initial = np.zeros(n_s)
        initial[index[(*self.layout.start, 0)]] = 1.0
        return {
            "wind_probs": wind,
            "next_state": nxt,
            "reward_fn": rew,
            "terminal": terminal,
            "initial": initial,
            "horizon": int(self.max_steps),
            "obs_table": obs,
            "reward_range": self.reward_range,
            "state_labels": states,
            "success": np.array([ph == len(self.phases) - 1 for _, _, ph in states]),
            "passage": np.array([(x, y) in self.layout.passages for x, y, _ in states]),
        }

    def to_cmdp(self, with_demonstrator: bool = True, **demonstrator_kwargs: Any) -> Any:
        """The exact tabular twin of the current task (a ``cfb_sb3`` ``TabularCMDP``).

        Provided by ``cfb_sb3`` (``cfb_sb3.windy.twin.to_cmdp``), which installs it when imported.

        :param with_demonstrator: attach the default demonstrator mixture as ``behaviour``
            (keyword arguments go to ``cfb_sb3``'s ``default_demonstrator``).
        """
        if type(self).tabular_compiler is None:
            raise RuntimeError(
                "to_cmdp() is provided by cfb_sb3: `import cfb_sb3` first (windy_minigrid alone exposes "
                "the physics as arrays: env.unwrapped.tabular_tables())"
            )
        return type(self).tabular_compiler(self, with_demonstrator, **demonstrator_kwargs)

    def successor_support(self) -> np.ndarray:
        """(S, X, S) bool: the successors that a move plus *any* wind could reach, from the map alone.

        The geometric prior of the counterfactual bootstrap (``docs/design.md``): it does not look at the wind
        probabilities, only at where the mechanism can land.
        """
        states = self._enumerate_states()
        index = {s: i for i, s in enumerate(states)}
        n_s = len(states)
        support = np.zeros((n_s, len(ACTIONS), n_s), dtype=bool)
        for i, (x, y, ph) in enumerate(states):
            for a in range(len(ACTIONS)):
                for u in range(len(WINDS)):
                    (nx_, ny_), nph = self.physics((x, y), ph, a, u)
                    support[i, a, index[(nx_, ny_, nph)]] = True
        return support
