"""RL²'s trial (Duan et al. 2016; paper Algorithm 3) over tabular task models.

A *trial* is one task and one model ``M̂`` (``source.sample()``: a posterior draw for Causal-RL², the
naive plug-in model for RL², or the true model for adaptation) in which the agent plays
``episodes_per_trial`` *inner* episodes back to back.  The trial is the environment's episode: inner
terminations and time limits reset the inner state but are not reported as ``terminated`` /
``truncated``, so sb3-contrib's RecurrentPPO, which resets its LSTM state exactly where
``episode_starts`` (the previous step's ``done``) is set, keeps the hidden state ``h`` across all inner
episodes of one task and resets it between tasks ("Initialize RNN hidden state h" of Alg. 3).
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from cfb_sb3.core.sources import FixedModelSource, ModelSource, ModelSources, WorldModel
from cfb_sb3.core.checks import check_task_weights
from gymnasium import spaces

from cfb_sb3.core.cmdp import TabularCMDP, TabularModel

__all__ = ["FixedModelSource", "RL2TrialEnv", "make_rl2_adaptation_env"]


def _accepts_rng(source: ModelSource) -> bool:
    try:
        return "rng" in inspect.signature(source.sample).parameters
    except (TypeError, ValueError):
        return False


def _model_rows(model: TabularModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Padded sparse rows ``(succ, cdf, rew)`` of shape (S * X, K) for inverse-CDF stepping.

    Row ``s * X + x`` lists the successors of ``(s, x)`` with positive probability, their CDF
    (normalised so the last real entry is exactly 1; pads repeat 1) and the reward emitted on landing
    in each (``transition_reward`` when the model has it, else ``reward[s, x]``).
    """
    T = model.transition
    n_s, n_x, _ = T.shape
    if T.min() < -1e-12:
        s, x, t = np.unravel_index(int(T.argmin()), T.shape)
        raise ValueError(f"transition[{s}, {x}, {t}] = {T[s, x, t]} is negative; rows must be probability vectors")
    sums = T.sum(-1)
    bad = (np.abs(sums - 1.0) > 1e-6) & ~model.terminal[:, None]
    if bad.any():
        s, x = np.argwhere(bad)[0]
        raise ValueError(f"transition[{s}, {x}] sums to {sums[s, x]}, expected 1 (a probability vector over next states)")
    T = np.clip(T, 0.0, None).copy()
    term = np.flatnonzero(model.terminal)  # never stepped from; keep their rows well defined
    T[term] = 0.0
    T[term[:, None], np.arange(n_x)[None, :], term[:, None]] = 1.0
    nz = T > 0.0
    counts = nz.sum(-1).ravel()
    k = int(counts.max())
    flat = np.flatnonzero(nz)
    row, col = np.divmod(flat, n_s)
    pos = np.arange(flat.size) - (np.cumsum(counts) - counts)[row]
    succ = np.zeros((n_s * n_x, k), dtype=np.int64)
    succ[row, pos] = col
    probs = np.zeros((n_s * n_x, k))
    probs[row, pos] = T.ravel()[flat]
    cdf = np.cumsum(probs, axis=1)
    cdf /= cdf[:, -1:]
    rew = np.zeros((n_s * n_x, k))
    if model.transition_reward is not None:
        rew[row, pos] = model.transition_reward.ravel()[flat]
    else:
        rew[row, pos] = model.reward.ravel()[row]
    return succ, cdf, rew


class RL2TrialEnv(gym.Env):
    """RL²'s trial environment: one sampled task model per episode, several inner episodes in it.

    ## Description

    At every :meth:`reset` a task ``i`` is drawn (``task_weights``, uniform by default) and a model
    ``M̂ = sources[i].sample()``; a source whose ``sample`` takes an ``rng`` keyword gets this env's
    ``np_random``, so then *all* randomness comes from the env's seed.  The agent then plays
    ``episodes_per_trial`` inner episodes in that same ``M̂``; each starts from ``M̂.initial`` and ends
    when a terminal state is entered or after ``max_steps`` steps.  Stepping is inverse-CDF sampling
    over per-model precomputed sparse rows: one uniform and one ``searchsorted`` per step.

    ## Action Space

    ``Discrete(X)``, the models' actions.

    ## Observation

    float32 vector ``[obs_table[i][s], one_hot(a_prev), r_prev, d_prev]`` (length
    ``obs_dim + X + 2``): the state's observation, the previous action (zeros at the trial's first
    step), the previous reward (0 at the first step) and the previous *inner* done flag (1 on the
    first step of every inner episode but the first, else 0).

    ## Rewards

    Those of ``M̂``: ``transition_reward[s, a, s']`` when the model has it, else ``reward[s, a]``.

    ## Termination

    Inner terminations and time limits are not reported as ``terminated``/``truncated``; they reset
    the inner state and are reported in ``info["inner_episode"] = {"r": return, "l": length,
    "index": k, "task": i, "terminated": bool[, "success": bool]}`` on the step that ends inner
    episode ``k``.  After the last inner episode the trial ends: ``terminated`` if that episode
    entered a terminal state, ``truncated`` if its time limit cut it (Gymnasium's convention, so SB3
    bootstraps there as it does for any time limit).  ``info["is_success"]`` is then the last inner
    episode's success when ``success`` masks are given.

    SB3's ``Monitor`` (and ``rollout/ep_rew_mean``) sees *trials*: its episode return is the sum of
    the inner returns and its length the sum of the inner lengths.  For the inner-episode mean use
    :class:`cfb_sb3.rl2.InnerEpisodeCallback` (``rollout/inner_ep_rew_mean``) or
    :func:`cfb_sb3.rl2.evaluate_trials`.

    ## Task distribution

    ``sources`` (one per task) and ``task_weights``; the env never exposes the task in the
    observation (only in ``info`` for diagnostics).

    :param sources: a task source or a list of them (one per task), each with ``.sample() ->
        TabularModel`` (e.g. :class:`cfb_sb3.posterior.sampler.PosteriorSampler` for Causal-RL²,
        ``NaiveModel`` for RL², :class:`FixedModelSource` for adaptation).
    :param obs_tables: (S_i, obs_dim) observation table per task (a single array for one task or
        when all tasks share it).
    :param episodes_per_trial: number of inner episodes per trial.
    :param max_steps: time limit of an inner episode (Table 3: 128).
    :param task_weights: probabilities of drawing each task (default uniform).
    :param success: optional (S_i,) bool mask per task (a single array for one task or when shared);
        an inner episode succeeds if it visits a flagged state.
    :param n_actions: number of actions; if omitted, read from ``sources[0].n_actions`` or from one
        probe draw of ``sources[0]``.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 (gymnasium's convention)

    def __init__(
        self,
        sources: ModelSources,
        obs_tables: np.ndarray | Sequence[np.ndarray],
        *,
        episodes_per_trial: int = 2,
        max_steps: int = 128,
        task_weights: Sequence[float] | None = None,
        success: np.ndarray | Sequence[np.ndarray] | None = None,
        n_actions: int | None = None,
    ) -> None:
        super().__init__()
        self.sources: list[ModelSource] = (
            list(sources) if isinstance(sources, list | tuple) else [cast(ModelSource, sources)]  # else: one source
        )
        if not self.sources:
            raise ValueError("sources must hold at least one task source, got an empty list")
        for i, src in enumerate(self.sources):
            if not callable(getattr(src, "sample", None)):
                raise ValueError(f"sources[{i}] = {src!r} has no sample() method")
        n_tasks = len(self.sources)
        for name, value in (("episodes_per_trial", episodes_per_trial), ("max_steps", max_steps)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        self.episodes_per_trial = int(episodes_per_trial)
        self.max_steps = int(max_steps)
        self.obs_tables = self._per_task(obs_tables, n_tasks, "obs_tables", np.float32, 2)
        dims = {t.shape[1] for t in self.obs_tables}
        if len(dims) != 1:
            raise ValueError(f"obs_tables must share one obs_dim, got dims {sorted(dims)}")
        self.success = None if success is None else self._per_task(success, n_tasks, "success", bool, 1)
        if self.success is not None:
            for i, (m, t) in enumerate(zip(self.success, self.obs_tables, strict=True)):
                if m.shape[0] != t.shape[0]:
                    raise ValueError(f"success[{i}] has {m.shape[0]} states but obs_tables[{i}] has {t.shape[0]}")
        self.task_weights = check_task_weights(task_weights, n_tasks)
        self._pass_rng = [_accepts_rng(s) for s in self.sources]
        if n_actions is None:
            n_actions = getattr(self.sources[0], "n_actions", None)
        if n_actions is None:
            probe = self.sources[0].sample(rng=np.random.default_rng(0)) if self._pass_rng[0] else self.sources[0].sample()
            n_actions = self._check_model(probe, 0, None).n_actions
        if isinstance(n_actions, bool) or not isinstance(n_actions, int | np.integer) or n_actions < 1:
            raise ValueError(f"n_actions must be a positive integer, got {n_actions!r}")
        self.n_actions = int(n_actions)
        self.obs_dim = int(dims.pop())
        low = min(float(t.min()) for t in self.obs_tables)
        high = max(float(t.max()) for t in self.obs_tables)
        d, x = self.obs_dim, self.n_actions
        lows = np.concatenate([np.full(d, low), np.zeros(x), [-np.inf], [0.0]]).astype(np.float32)
        highs = np.concatenate([np.full(d, high), np.ones(x), [np.inf], [1.0]]).astype(np.float32)
        self.observation_space = spaces.Box(lows, highs, dtype=np.float32)
        self.action_space = spaces.Discrete(self.n_actions)
        self._obs = np.zeros(d + x + 2, dtype=np.float32)
        self._model: TabularModel | None = None
        self._task = 0
        self._state = 0
        self._world: tuple[int, TabularModel] | None = None

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _per_task(
        value: np.ndarray | Sequence[np.ndarray], n_tasks: int, name: str, dtype: npt.DTypeLike, ndim: int
    ) -> list[np.ndarray]:
        if isinstance(value, np.ndarray) and value.ndim == ndim:
            value = [value] * n_tasks
        arrays = [np.asarray(v, dtype=dtype) for v in value]
        if len(arrays) != n_tasks or any(a.ndim != ndim for a in arrays):
            shapes = [a.shape for a in arrays]
            raise ValueError(f"{name} must be {n_tasks} arrays of {ndim} dimensions (one per task), got shapes {shapes}")
        return arrays

    def _check_model(self, model: WorldModel, task: int, n_actions: int | None) -> TabularModel:
        if not isinstance(model, TabularModel):
            raise ValueError(f"sources[{task}].sample() must return a TabularModel, got {type(model).__name__}")
        n_s = self.obs_tables[task].shape[0]
        if model.n_states != n_s:
            raise ValueError(f"sources[{task}] drew a model with {model.n_states} states, but obs_tables[{task}] has {n_s}")
        if n_actions is not None and model.n_actions != n_actions:
            raise ValueError(f"sources[{task}] drew a model with {model.n_actions} actions, expected {n_actions}")
        return model

    def _set_model(self, model: TabularModel) -> None:
        if model is not self._model:  # fixed sources return the same object: reuse its rows
            self._succ, self._cdf, self._rew = _model_rows(model)
            self._terminal = model.terminal.copy()
            init = np.clip(model.initial, 0.0, None)
            if init.sum() <= 0:
                raise ValueError(f"the drawn model's initial distribution has no mass: {model.initial}")
            self._init_cdf = np.cumsum(init) / init.sum()
            self._init_cdf[-1] = 1.0
            self._model = model

    def _draw_initial(self) -> int:
        s = int(np.searchsorted(self._init_cdf, self.np_random.random(), side="right"))
        return min(s, self._init_cdf.size - 1)

    def _observe(self, state: int, action: int | None, reward: float, done: bool) -> np.ndarray:
        d = self.obs_dim
        obs = self._obs
        obs[:d] = self.obs_tables[self._task][state]
        obs[d : d + self.n_actions] = 0.0
        if action is not None:
            obs[d + action] = 1.0
        obs[-2] = reward
        obs[-1] = float(done)
        return obs.copy()

    # ---------------------------------------------------------------- properties
    @property
    def model(self) -> TabularModel | None:
        """The model of the current trial (``None`` before the first reset)."""
        return self._model

    @property
    def task(self) -> int:
        """Index of the current trial's task."""
        return self._task

    @property
    def state(self) -> int:
        """The current (inner) state index."""
        return self._state

    def set_world(self, task: int, model: TabularModel) -> None:
        """Play every following trial in ``model``, a world of ``task``, until :meth:`clear_world` (no draws at reset).

        Algorithm 3 as written (:class:`cfb_sb3.rl2.RL2` with ``draw="task"``): the learner draws one world
        ``M̂_i`` per task and update and sets it here; each trial in it starts with a fresh hidden state.

        :param task: the task index (its observation table and success mask are used).
        :param model: the world, checked against the task's observation table and the action count.
        """
        n_tasks = len(self.sources)
        if isinstance(task, bool) or not isinstance(task, int | np.integer) or not 0 <= task < n_tasks:
            raise ValueError(f"task must be a task index in [0, {n_tasks}), got {task!r}")
        self._world = (int(task), self._check_model(model, int(task), self.n_actions))

    def clear_world(self) -> None:
        """Draw a task and a world at every reset again (undo :meth:`set_world`)."""
        self._world = None

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a trial: draw a task (or take ``options["task"]``) and a model, then an initial state."""
        super().reset(seed=seed)
        n_tasks = len(self.sources)
        model: WorldModel
        if self._world is not None:  # the world set by the learner (Algorithm 3: one per task and update)
            if options is not None and options.get("task") is not None and options["task"] != self._world[0]:
                raise ValueError(f"options['task'] = {options['task']!r}, but the world set is of task {self._world[0]}")
            task, model = self._world
        elif options is not None and options.get("task") is not None:
            task = options["task"]
            if isinstance(task, bool) or not isinstance(task, int | np.integer) or not 0 <= task < n_tasks:
                raise ValueError(f"options['task'] must be a task index in [0, {n_tasks}), got {task!r}")
        else:
            task = int(self.np_random.choice(n_tasks, p=self.task_weights))
        if self._world is None:
            src = self.sources[task]
            model = src.sample(rng=self.np_random) if self._pass_rng[task] else src.sample()
        self._task = int(task)
        self._set_model(self._check_model(model, self._task, self.n_actions))
        self._state = self._draw_initial()
        self._inner_index = 0
        self._inner_t = 0
        self._inner_return = 0.0
        self._inner_success = self._is_success(self._state)
        return self._observe(self._state, None, 0.0, False), {"task": self._task}

    def _is_success(self, state: int) -> bool:
        return bool(self.success is not None and self.success[self._task][state])

    def step(self, action: int | np.integer) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._model is None:
            raise RuntimeError("call reset() before step()")
        a = int(action)
        if not 0 <= a < self.n_actions:
            raise ValueError(f"action must lie in [0, {self.n_actions}), got {action!r}")
        row = self._state * self.n_actions + a
        cdf = self._cdf[row]
        j = min(int(np.searchsorted(cdf, self.np_random.random(), side="right")), cdf.size - 1)
        nxt = int(self._succ[row, j])
        reward = float(self._rew[row, j])
        self._inner_t += 1
        self._inner_return += reward
        self._inner_success = self._inner_success or self._is_success(nxt)
        inner_term = bool(self._terminal[nxt])
        inner_trunc = not inner_term and self._inner_t >= self.max_steps
        info: dict[str, Any] = {}
        terminated = truncated = False
        if inner_term or inner_trunc:
            record = {
                "r": self._inner_return,
                "l": self._inner_t,
                "index": self._inner_index,
                "task": self._task,
                "terminated": inner_term,
            }
            if self.success is not None:
                record["success"] = self._inner_success
            info["inner_episode"] = record
            self._inner_index += 1
            if self._inner_index >= self.episodes_per_trial:  # the trial ends with its last inner episode
                terminated, truncated = inner_term, inner_trunc
                if self.success is not None:
                    info["is_success"] = self._inner_success
                self._state = nxt
            else:  # next inner episode in the same model; the LSTM state carries over
                self._state = self._draw_initial()
                self._inner_t = 0
                self._inner_return = 0.0
                self._inner_success = self._is_success(self._state)
            obs = self._observe(self._state, a, reward, True)
        else:
            self._state = nxt
            obs = self._observe(nxt, a, reward, False)
        return obs, reward, terminated, truncated, info


def make_rl2_adaptation_env(
    model_or_cmdp: TabularModel | TabularCMDP,
    obs_table: np.ndarray | None = None,
    *,
    episodes_per_trial: int = 2,
    max_steps: int = 128,
    success: np.ndarray | None = None,
) -> RL2TrialEnv:
    """The trial env over one fixed target task (its true dynamics), to adapt RL² with RecurrentPPO.

    :param model_or_cmdp: the target task as a :class:`~cfb_sb3.core.cmdp.TabularModel`, or a
        :class:`~cfb_sb3.core.cmdp.TabularCMDP` (its exact interventional model with transition rewards).
    :param obs_table: (S, obs_dim) observations; defaults to the CMDP's ``obs_table``.
    :param episodes_per_trial: inner episodes per trial (as in meta-training).
    :param max_steps: inner time limit.
    :param success: (S,) success mask; defaults to the CMDP's ``success`` attribute when it has one.
    """
    if obs_table is None:
        obs_table = getattr(model_or_cmdp, "obs_table", None)
        if obs_table is None:
            raise ValueError("obs_table is required when model_or_cmdp carries none (a TabularModel or a CMDP without one)")
    if success is None:
        success = getattr(model_or_cmdp, "success", None)
    source = FixedModelSource(model_or_cmdp)
    return RL2TrialEnv(
        source,
        np.asarray(obs_table),
        episodes_per_trial=episodes_per_trial,
        max_steps=max_steps,
        success=None if success is None else np.asarray(success, dtype=bool),
        n_actions=source.model.n_actions,
    )
