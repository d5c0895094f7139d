"""A vectorised SB3 environment whose copies each act in their own posterior draw (Algorithm 2's ``M̂_i``).

:class:`PosteriorVecEnv` shares the stepping machinery and SB3 semantics of
:class:`~cfb_sb3.tabular_envs.tabular_vec_env.TabularVecEnv` (see that module); worlds are drawn from one
or several model sources and redrawn at episode resets, whole or lazily state by state.
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from typing import Any, ClassVar, cast

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs

from cfb_sb3.core.checks import check_resample, check_task_weights
from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.core.sources import LazyRows, ModelSource, ModelSources
from cfb_sb3.core.sparse_model import SparseTabularModel, inverse_cdf_rows
from cfb_sb3.tabular_envs.tabular_vec_env import _initial_cdf, _TabularVecEnvBase

__all__ = ["PosteriorVecEnv"]

#: lazy draws (PosteriorVecEnv(lazy=True)): at most this many spare world tables per task, within this many bytes,
#: and the largest store of drawn rows accepted
LAZY_SPARE_WORLDS = 32
LAZY_SPARE_BYTES = 256 * 2**20
LAZY_MAX_BYTES = 6 * 2**30
#: worlds of at most this many entries (S * X * K) are drawn whole when a table first serves one; a table keeps this
#: many entries of drawn rows between its worlds on average (beyond, a finished world's rows are freed)
LAZY_EAGER_ENTRIES = 2**17


def _accepts_rng(sampler: ModelSource) -> bool:
    try:
        return "rng" in inspect.signature(sampler.sample).parameters
    except (TypeError, ValueError):
        return False


class PosteriorVecEnv(_TabularVecEnvBase):
    """Copies that each act in their own sampled model (the posterior ``M̂_i`` of Algorithm 2).

    Every copy holds one :class:`~cfb_sb3.core.cmdp.TabularModel` drawn by ``samplers[task].sample()`` and
    stored in a padded stacked array (all tasks padded to the largest state count), so stepping stays
    vectorised over copies.  Draws happen only when a copy starts an episode:

    * ``resample="reset"``: a fresh model (and, with several samplers, a fresh task) on every reset;
    * ``resample="never"``: the first draw is kept for good;
    * ``resample=k`` (int ≥ 1): a fresh draw every ``k`` resets of that copy.

    A sampler whose ``sample`` method takes an ``rng`` keyword is given this env's generator, which
    makes whole runs bit-reproducible from the seed; other samplers use their own randomness.

    With ``lazy=True`` no world is drawn whole: the rows of a state are drawn the first time an episode
    steps from it (:mod:`cfb_sb3.posterior.row_draws`), so a draw costs what the episode visits.  The rows of one
    world are independent across states (the potentials of ``reward_model="potential"``'s completion,
    the one global piece, are drawn per world), so the worlds have exactly the distribution of
    ``sample()``'s; the random stream differs, which is why it is an option and not the default.  Every
    sampler must offer ``lazy_rows()`` (:class:`~cfb_sb3.posterior.sampler.PosteriorSampler`,
    :class:`~cfb_sb3.posterior.sampler.NaiveModel` and :class:`~cfb_sb3.core.sources.FixedModelSource` do);
    :attr:`models` is then
    ``None`` per copy (no copy holds a whole model: use full draws where a learner needs one).  Worlds
    are world tables (``n_envs`` plus a few spare per task), each a map from states to slots of one store
    of drawn rows: a row is drawn into a free slot when its world first steps from it (a small world's
    table is drawn whole once), and before a table serves a new world the rows its last world stepped
    from are redrawn, several worlds at once, or freed when the tables keep more than
    :data:`LAZY_EAGER_ENTRIES` entries each on average, so memory follows what the live worlds visit.  The
    rows of states the data never left (:attr:`~cfb_sb3.identification.sparse.SparseBounds.vacuous`) are
    never drawn: a step from one is a step of its world's Pólya urn
    (:meth:`~cfb_sb3.posterior.row_draws.RowSampler.step_vacuous`).  Seeding (``seed()``, then ``reset()``) starts every
    copy in a fresh world, as in a new env with that seed.

    :param samplers: one sampler or a list (one per task), each with ``.sample() -> TabularModel`` (or a
        :class:`~cfb_sb3.core.sparse_model.SparseTabularModel`, a draw from sparse bounds; e.g.
        :class:`cfb_sb3.posterior.sampler.PosteriorSampler`).
    :param n_envs: number of copies.
    :param obs_tables: one (S_task, obs_dim) observation table per sampler (a single array for one sampler).
    :param max_steps: time limit of an episode.
    :param resample: ``"reset"``, ``"never"`` or a positive int (see above).
    :param seed: seed of the random stream shared by all copies (task draws, initial states, steps).
    :param task_weights: probabilities of drawing each task (default uniform).
    :param success: optional success mask per task ((S_task,) bool; a single array for one sampler).
    :param lazy: draw the rows of a world when an episode first needs them (see above; default ``False``:
        one full ``sample()`` per world).
    """

    _PER_COPY: ClassVar[dict[str, str]] = {
        **_TabularVecEnvBase._PER_COPY,
        "task": "_task",
        "model": "_models",
        "n_draws": "_n_draws",
    }

    def __init__(
        self,
        samplers: ModelSources,
        n_envs: int,
        *,
        obs_tables: np.ndarray | Sequence[np.ndarray],
        max_steps: int,
        resample: str | int = "reset",
        seed: int | None = None,
        task_weights: Sequence[float] | None = None,
        success: np.ndarray | Sequence[np.ndarray | None] | None = None,
        lazy: bool = False,
    ) -> None:
        self.samplers: list[ModelSource] = (
            list(samplers) if isinstance(samplers, list | tuple) else [cast(ModelSource, samplers)]  # else: one source
        )
        if not self.samplers:
            raise ValueError("samplers must hold at least one sampler, got an empty list")
        for i, smp in enumerate(self.samplers):
            if not callable(getattr(smp, "sample", None)):
                raise ValueError(f"samplers[{i}] = {smp!r} has no sample() method")
        n_tasks = len(self.samplers)
        if isinstance(obs_tables, np.ndarray) and obs_tables.ndim == 2:
            obs_tables = [obs_tables]
        tables = [np.asarray(t, dtype=np.float32) for t in obs_tables]
        if len(tables) != n_tasks or any(t.ndim != 2 for t in tables):
            raise ValueError(f"obs_tables must be {n_tasks} arrays of shape (S_task, obs_dim), got {len(tables)}")
        masks: list[np.ndarray | None] | None = None
        if success is not None:
            masks = [success] if isinstance(success, np.ndarray) and success.ndim == 1 else list(success)
            if len(masks) != n_tasks:
                raise ValueError(f"success must hold one mask per sampler ({n_tasks}), got {len(masks)}")
        self.resample = check_resample(resample)
        weights = check_task_weights(task_weights, n_tasks)
        self.task_weights = weights
        self._task_cdf = np.cumsum(weights)
        self._task_cdf[-1] = 1.0
        self._task_states = np.array([t.shape[0] for t in tables])
        self._pass_rng = [_accepts_rng(s) for s in self.samplers]
        n_s = int(self._task_states.max())
        self._n_actions_hint: int | None = None
        # model storage, allocated lazily at the first draw (K grows when a draw needs more)
        self._k = 0
        self._succ = np.zeros((0, 0), dtype=np.int64)
        self._cdf = np.zeros((0, 0))
        self._rew = np.zeros((0, 0))
        self._terminal = np.zeros(0, dtype=bool)
        self._init_cdf = np.zeros((0, 0))
        self.lazy = bool(lazy)
        if self.lazy:
            engines = self._lazy_engines()
            super().__init__(n_envs, n_s, engines[0].n_actions, tables, masks, max_steps, seed)
        else:
            super().__init__(n_envs, n_s, self._probe_actions(), tables, masks, max_steps, seed)
        self._task = np.zeros(self.num_envs, dtype=np.int64)
        self._models: list[TabularModel | SparseTabularModel | None] = [None] * self.num_envs
        self._n_draws = np.zeros(self.num_envs, dtype=np.int64)
        self._n_resets = np.zeros(self.num_envs, dtype=np.int64)
        self._row_off = np.arange(self.num_envs) * (self.n_states * self.n_actions)
        self._state_off = np.arange(self.num_envs) * self.n_states
        self._task_off = np.zeros(self.num_envs, dtype=np.int64)  # task * S, the obs / success offset
        self._obs_off = self._task_off
        self._terminal = np.zeros(self.num_envs * self.n_states, dtype=bool)
        self._init_cdf = np.ones((self.num_envs, self.n_states))
        if self.lazy:
            self._setup_lazy(engines)

    def _probe_actions(self) -> int:
        """Draw one model from the first sampler to learn the number of actions (kept for copy 0)."""
        model = self._call_sampler(0, np.random.default_rng(0) if self._pass_rng[0] else None)
        self._probe: TabularModel | SparseTabularModel | None = None if self._pass_rng[0] else model
        return model.n_actions

    def _call_sampler(self, task: int, rng: np.random.Generator | None) -> TabularModel | SparseTabularModel:
        model = self.samplers[task].sample(rng=rng) if rng is not None else self.samplers[task].sample()
        if not isinstance(model, TabularModel | SparseTabularModel):
            raise ValueError(
                f"samplers[{task}].sample() must return a TabularModel or a SparseTabularModel, got {type(model).__name__}"
            )
        if model.n_states != self._task_states[task]:
            raise ValueError(
                f"samplers[{task}] drew a model with {model.n_states} states, but its obs table has {self._task_states[task]}"
            )
        if self._n_actions_hint is not None and model.n_actions != self._n_actions_hint:
            raise ValueError(f"samplers[{task}] drew a model with {model.n_actions} actions, expected {self._n_actions_hint}")
        self._n_actions_hint = model.n_actions
        return model

    def _slots_of(self, ids: np.ndarray) -> np.ndarray:
        return self._task[ids] if self.lazy else ids

    def _grow(self, k: int) -> None:
        rows = self.num_envs * self.n_states * self.n_actions
        succ = np.zeros((rows, k), dtype=np.int64)
        cdf = np.ones((rows, k))
        rew = np.zeros((rows, k))
        if self._k:
            succ[:, : self._k], cdf[:, : self._k], rew[:, : self._k] = self._succ, self._cdf, self._rew
        self._succ, self._cdf, self._rew, self._k = succ, cdf, rew, k

    def _store(self, copy: int, task: int, model: TabularModel | SparseTabularModel) -> None:
        succ, cdf, rew = inverse_cdf_rows(model)  # dense, or a draw from sparse bounds
        if succ.shape[1] > self._k:
            self._grow(succ.shape[1])
        k, n_task = succ.shape[1], model.n_states
        lo = copy * self.n_states * self.n_actions
        hi = lo + n_task * self.n_actions
        self._succ[lo:hi, :k], self._cdf[lo:hi, :k], self._rew[lo:hi, :k] = succ, cdf, rew
        self._cdf[lo:hi, k:] = 1.0
        self._succ[lo:hi, k:] = 0
        self._rew[lo:hi, k:] = 0.0
        base = copy * self.n_states
        self._terminal[base : base + self.n_states] = False
        self._terminal[base : base + n_task] = model.terminal
        self._init_cdf[copy] = _initial_cdf(model.initial, self.n_states)
        self._task[copy] = task
        self._task_off[copy] = task * self.n_states
        self._models[copy] = model
        self._n_draws[copy] += 1

    def _before_reset(self, ids: np.ndarray) -> None:
        if self.lazy:
            self._lazy_before_reset(ids)
            return
        if self.resample == "reset":
            redraw = ids
        elif self.resample == "never":
            redraw = ids[self._n_draws[ids] == 0]
        else:
            redraw = ids[self._n_resets[ids] % int(self.resample) == 0]
        self._n_resets[ids] += 1
        if redraw.size == 0:
            return
        tasks = (self._task_cdf[None, :] <= self._rng.random(redraw.size)[:, None]).sum(1)
        for copy, task in zip(redraw.tolist(), tasks.tolist(), strict=True):
            if self._probe is not None and task == 0 and not self._pass_rng[0]:
                model, self._probe = self._probe, None  # reuse the draw made to size the action space
            else:
                model = self._call_sampler(task, self._rng if self._pass_rng[task] else None)
            self._store(copy, task, model)

    @property
    def models(self) -> list[TabularModel | SparseTabularModel | None]:
        """The model each copy currently acts in (``None`` per copy with ``lazy=True``)."""
        return list(self._models)

    # ------------------------------------------------------------------ lazy draws
    def _lazy_engines(self) -> list[Any]:
        engines: list[Any] = []
        for i, smp in enumerate(self.samplers):
            make = getattr(smp, "lazy_rows", None)
            if not callable(make):
                raise ValueError(
                    f"lazy=True needs samplers with lazy_rows() (PosteriorSampler, NaiveModel); samplers[{i}] = {smp!r} "
                    f"has none: use lazy=False"
                )
            engine = make()
            if engine.n_states != self._task_states[i]:
                raise ValueError(
                    f"samplers[{i}] draws models with {engine.n_states} states, but its obs table has {self._task_states[i]}"
                )
            if engines and engine.n_actions != engines[0].n_actions:
                raise ValueError(
                    f"samplers[{i}] draws models with {engine.n_actions} actions, expected {engines[0].n_actions}"
                )
            engines.append(engine)
        return engines

    def _setup_lazy(self, engines: list[Any]) -> None:
        n, n_s, n_x = self.num_envs, self.n_states, self.n_actions
        n_tasks = len(engines)
        k = max(int(e.width) for e in engines)
        row_bytes = n_x * k * 24  # successors, CDF, rewards of one state's rows
        # rows a table keeps between its worlds (redrawn where exposed): all of a small world's, at most this many of a
        # large one's on average; beyond, a finished world's rows are freed (drawn again on the next visit)
        self._keep_states = max(1, min(n_s, LAZY_EAGER_ENTRIES // (n_x * k)))
        table_bytes = self._keep_states * row_bytes + n_s * 17  # kept rows; slot map, visited flags, potentials
        spare = int(min(LAZY_SPARE_WORLDS, max(1, LAZY_SPARE_BYTES // (n_tasks * table_bytes))))
        per_task = n + spare
        n_tables = n_tasks * per_task
        if n_tables * table_bytes > LAZY_MAX_BYTES:
            raise ValueError(
                f"lazy=True needs {n_tables * table_bytes / 2**30:.1f} GiB of row tables ({n_tasks} task(s) x {per_task} "
                f"worlds x {self._keep_states} states x {n_x} actions x width {k}), above {LAZY_MAX_BYTES / 2**30:.0f} "
                f"GiB: use fewer copies (n_envs={n}) or tasks"
            )
        self._engines = engines
        self._row_bytes = row_bytes
        self._slot = np.zeros(n_tables * n_s, dtype=np.int64)  # slot of (table, state); 0: not drawn (rows of -1)
        self._succ = np.full((n_x, k), -1, dtype=np.int64)  # the store: slot 0 (the undrawn rows), then drawn rows
        self._cdf = np.ones((n_x, k))
        self._rew = np.zeros((n_x, k))
        self._free: list[int] = []
        self._n_live = 0
        self._grow_store(min(n_tables * n_s, 4096))
        self._visited = np.zeros(n_tables * n_s, dtype=bool)  # rows a world has stepped from, by table * S + s
        self._exposed: list[np.ndarray] = []  # their keys, in the order of first visits
        self._potentials = np.zeros((n_tables, n_s)) if any(e.has_potentials for e in engines) else None
        self._table_task = np.repeat(np.arange(n_tasks), per_task)
        self._drawn = np.zeros(n_tables, dtype=bool)  # whether a table has served a world
        self._table_of = np.full(n, -1, dtype=np.int64)
        self._clean: list[list[int]] = [[] for _ in range(n_tasks)]
        self._dirty: list[list[int]] = [list(range(t * per_task, (t + 1) * per_task)) for t in range(n_tasks)]
        self._vis_off = np.zeros(n, dtype=np.int64)  # table * S
        self._state_off = self._task_off  # terminal masks are per task
        self._terminal = np.zeros(n_tasks * n_s, dtype=bool)
        self._init_cdf = np.ones((n_tasks, n_s))
        # the implicit rows of states the data never left (RowSampler.vacuous): stepped by RowSampler.step_vacuous,
        # with one record per world of what its steps from them drew
        self._vacuous = np.zeros(n_tasks * n_s, dtype=bool)
        for t, e in enumerate(engines):
            self._terminal[t * n_s : t * n_s + e.n_states] = e.terminal
            self._init_cdf[t] = _initial_cdf(e.initial, n_s)
            vacuous = getattr(e, "vacuous", None)
            if vacuous is not None:
                self._vacuous[t * n_s : t * n_s + e.n_states] = vacuous
        self._has_vacuous = bool(self._vacuous.any())
        self._memos: list[dict[Any, Any]] = [{} for _ in range(n_tables)] if self._has_vacuous else []

    def _lazy_before_reset(self, ids: np.ndarray) -> None:
        if self.resample == "reset":
            redraw = ids
        else:
            no_world = self._table_of[ids] < 0  # the first reset, or after seeding
            if self.resample == "never":
                redraw = ids[no_world]
            else:
                redraw = ids[no_world | (self._n_resets[ids] % int(self.resample) == 0)]
            self._n_resets[ids] += 1
            if redraw.size == 0:
                return
        if len(self._engines) == 1:
            tasks = np.zeros(redraw.size, dtype=np.int64)
        else:
            tasks = (self._task_cdf[None, :] <= self._rng.random(redraw.size)[:, None]).sum(1)
        self._start_worlds(redraw, tasks)

    def _start_worlds(self, copies: np.ndarray, tasks: np.ndarray) -> None:
        """Give ``copies`` fresh worlds of ``tasks``: their old tables go to be recycled, clean ones serve (a few numpy
        calls per task, whatever the number of copies or states)."""
        if len(self._engines) == 1:  # one task (the common case): list operations, no per-task masks
            held = self._table_of[copies].tolist()
            self._dirty[0].extend(t for t in held if t >= 0)
            clean = self._clean[0]
            if len(clean) < copies.size:
                self._recycle(0)
            one = np.array(clean[: -copies.size - 1 : -1], dtype=np.int64)
            del clean[-copies.size :]
            self._table_of[copies] = one
            self._vis_off[copies] = one * self.n_states
            self._n_draws[copies] += 1
            return
        old = self._table_of[copies]
        old = old[old >= 0]
        if old.size:
            old_tasks = self._table_task[old]
            for task in np.unique(old_tasks).tolist():
                self._dirty[task].extend(old[old_tasks == task].tolist())
        tables = np.empty(copies.size, dtype=np.int64)
        for task in np.unique(tasks).tolist():
            sel = np.flatnonzero(tasks == task)
            clean = self._clean[task]
            if len(clean) < sel.size:  # enough after: copies of other tasks hold at most n_envs - sel.size of its tables
                self._recycle(task)
            tables[sel] = clean[: -sel.size - 1 : -1]
            del clean[-sel.size :]
        self._table_of[copies] = tables
        self._vis_off[copies] = tables * self.n_states
        self._task[copies] = tasks
        self._task_off[copies] = tasks * self.n_states
        self._n_draws[copies] += 1

    def _recycle(self, task: int) -> None:
        """Make the finished worlds' tables of ``task`` fresh: new potentials, new draws of the rows they exposed."""
        tables = np.array(self._dirty[task], dtype=np.int64)
        self._dirty[task] = []
        engine = self._engines[task]
        n_s = self.n_states
        if engine.has_potentials:
            assert self._potentials is not None
            self._potentials[tables] = engine.draw_potentials(len(tables), self._rng)
        # the rows these tables' worlds exposed, from the log of first visits (no pass over all S states of a table)
        keys = np.concatenate(self._exposed) if self._exposed else np.zeros(0, dtype=np.int64)
        mine = np.zeros(len(self._drawn), dtype=bool)
        mine[tables] = True
        here = mine[keys // n_s]
        self._exposed = [keys[~here]] if not here.all() else []
        keys = keys[here]
        self._visited[keys] = False
        slot = self._slot
        assert slot is not None
        keys = keys[slot[keys] > 0]  # (the implicit rows of vacuous states have no slot)
        if self._n_live > len(self._drawn) * self._keep_states:  # too many rows kept: free these, drawn again when visited
            self._free.extend(slot[keys].tolist())
            self._n_live -= keys.size
            slot[keys] = 0
            keys = keys[:0]
        fresh = tables[~self._drawn[tables]]
        if fresh.size and self._keep_states == n_s:  # small worlds: a new table whole, once
            new = (fresh[:, None] * n_s + np.arange(engine.n_states)).ravel()
            new = new[~self._vacuous[task * n_s + new % n_s]]
            slot[new] = self._alloc(new.size)
            keys = np.concatenate([keys, new])
        self._drawn[tables] = True
        if self._has_vacuous:
            for table in tables.tolist():
                self._memos[table].clear()
        if keys.size:
            self._write_rows(engine, keys)
        self._clean[task].extend(tables[::-1].tolist())

    def _grow_store(self, n_slots: int) -> None:
        """Room for at least ``n_slots`` more drawn states (the store doubles, as a list does)."""
        have = self._succ.shape[0] // self.n_actions
        size = max(2 * have, have + int(n_slots))
        if size * self._row_bytes > LAZY_MAX_BYTES:
            raise ValueError(
                f"lazy=True: the drawn rows of the live worlds would take {size * self._row_bytes / 2**30:.1f} GiB "
                f"({size:,} states x {self._row_bytes} bytes), above {LAZY_MAX_BYTES / 2**30:.0f} GiB: use fewer copies "
                f"(n_envs={self.num_envs}) or resample more often"
            )
        rows, k = size * self.n_actions, self._succ.shape[1]
        succ, cdf = np.full((rows, k), -1, dtype=np.int64), np.ones((rows, k))
        rew = np.full((rows, k), 0.0)  # written now: first touches of fresh pages cost up to ~0.5 ms each
        old = self._succ.shape[0]
        succ[:old], cdf[:old], rew[:old] = self._succ, self._cdf, self._rew
        self._succ, self._cdf, self._rew = succ, cdf, rew
        self._free.extend(range(size - 1, have - 1, -1))

    def _alloc(self, n: int) -> np.ndarray:
        """``n`` free slots of the store."""
        if len(self._free) < n:
            self._grow_store(n - len(self._free))
        out = np.array(self._free[len(self._free) - n :], dtype=np.int64)
        del self._free[len(self._free) - n :]
        self._n_live += n
        return out

    def _write_rows(self, engine: LazyRows, keys: np.ndarray) -> None:
        """Draw the rows of ``keys`` (``table * S + state``, slots allocated, no vacuous state) into their slots."""
        assert self._slot is not None
        succ, prob, rew, _ = engine.draw_rows(keys % self.n_states, self._rng)  # potential-fixed rewards: NaN (_lazy_step)
        width = succ.shape[-1]
        cdf = prob.reshape(-1, width)
        for j in range(1, width):  # the CDF along the short last axis (several times cheaper than np.cumsum there)
            cdf[:, j] += cdf[:, j - 1]
        cdf /= cdf[:, -1:]
        rows = ((self._slot[keys] * self.n_actions)[:, None] + self._action_ids).ravel()
        if width == self._succ.shape[1]:
            self._succ[rows], self._cdf[rows], self._rew[rows] = succ.reshape(-1, width), cdf, rew.reshape(-1, width)
        else:
            self._succ[rows, :width], self._cdf[rows, :width], self._rew[rows, :width] = (
                succ.reshape(-1, width),
                cdf,
                rew.reshape(-1, width),
            )

    def _lazy_step(
        self, keys: np.ndarray, u: np.ndarray, nxt: np.ndarray, reward: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Complete a step in lazily drawn worlds: ``keys`` are the copies' ``table * S + state``, ``nxt`` and ``reward``
        what the store gave for the uniforms ``u`` (-1 where the row is not drawn yet)."""
        seen = self._visited.take(keys)
        if not seen.all():  # these rows are now exposed: redrawn before their table serves another world
            first = keys[~seen]
            self._visited.put(first, True)
            self._exposed.append(first)
        if self._has_vacuous:
            vac = self._vacuous.take(self._state + self._task_off)
            if vac.any():  # implicit rows (every state a successor): a step of each world's Pólya urn
                ids = np.flatnonzero(vac)
                tasks = self._task[ids]
                for task in [0] if len(self._engines) == 1 else np.unique(tasks).tolist():
                    sel = ids if len(self._engines) == 1 else ids[tasks == task]
                    memos = [self._memos[t] for t in self._table_of[sel].tolist()]
                    engine = self._engines[task]
                    nxt[sel], reward[sel] = engine.step_vacuous(memos, self._state[sel], self._actions[sel], self._rng)
        if nxt.min() < 0:  # rows this world has not drawn yet: draw them now, then step with the same u
            assert self._slot is not None
            ids = np.flatnonzero(nxt < 0)
            new = keys[ids]
            self._slot[new] = self._alloc(ids.size)
            if len(self._engines) == 1:
                self._write_rows(self._engines[0], new)
            else:
                tasks = self._task[ids]
                for task in np.unique(tasks).tolist():
                    self._write_rows(self._engines[task], new[tasks == task])
            rows = self._slot[new] * self.n_actions + self._actions[ids]
            k = (self._cdf[rows] > u[ids, None]).argmax(1)
            nxt[ids] = self._succ[rows, k]
            reward[ids] = self._rew[rows, k]
        if self._potentials is not None:  # rewards the world's potentials fix (reward_model="potential")
            fixed = np.isnan(reward)
            if fixed.any():
                ids = np.flatnonzero(fixed)
                tasks = self._task[ids]
                for task in [0] if len(self._engines) == 1 else np.unique(tasks).tolist():
                    sel = ids if len(self._engines) == 1 else ids[tasks == task]
                    reward[sel] = self._engines[task].completed_rewards(
                        self._potentials, self._table_of[sel], self._state[sel], nxt[sel]
                    )
        return nxt, reward

    def _lazy_clear(self) -> None:
        """Forget every drawn row and world (seeding: the run is then that of a new env with the seed)."""
        assert self._slot is not None
        self._slot.fill(0)
        self._free = list(range(self._succ.shape[0] // self.n_actions - 1, 0, -1))
        self._n_live = 0
        self._visited.fill(False)
        self._exposed = []
        self._drawn.fill(False)
        for memo in self._memos:
            memo.clear()
        n_tasks = len(self._engines)
        self._clean = [[] for _ in range(n_tasks)]
        self._dirty = [np.flatnonzero(self._table_task == t).tolist() for t in range(n_tasks)]
        self._table_of.fill(-1)
        self._n_resets.fill(0)

    def reset(self) -> VecEnvObs:
        if self.lazy and any(s is not None for s in self._seeds):
            self._lazy_clear()
        return super().reset()

    @property
    def tasks(self) -> np.ndarray:
        """The task (sampler index) of each copy."""
        return self._task.copy()
