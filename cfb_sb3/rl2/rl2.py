"""RL² (paper Algorithm 3) as sb3-contrib's RecurrentPPO over :class:`~cfb_sb3.rl2.RL2TrialEnv` trials.

Causal-RL² and RL² differ only in their task sources: posterior samplers of the identified set
(``cfb_sb3.posterior.sampler.PosteriorSampler``) for the causal variant, the naive plug-in model
(``NaiveModel``) for the baseline.  Adaptation on a target task continues RecurrentPPO from the
meta-trained weights in :func:`~cfb_sb3.rl2.make_rl2_adaptation_env` trials.

Table 3 → RecurrentPPO (:func:`rl2_hyperparameters`):

==========================  =================================================================
Table 3                     RecurrentPPO
==========================  =================================================================
learning rate 3e-4, Adam    ``learning_rate=3e-4`` (SB3's optimizer is Adam)
batch epochs 30             ``n_epochs=30`` (passes over each 512-frame rollout)
LSTM, 64                    ``policy_kwargs["lstm_hidden_size"]=64`` (separate actor/critic LSTMs)
length of BPTT 32           ``batch_size=32``: RecurrentPPO cuts a minibatch of ``batch_size``
                            consecutive frames of one env into sequences at episode starts and
                            starts each from the LSTM state stored in the rollout, so gradients
                            flow through at most 32 steps (truncated BPTT of length 32)
actor/value MLP [32, 32]    ``net_arch=dict(pi=[32, 32], vf=[32, 32])``, ``activation_fn=nn.Tanh``
env max steps 128           the inner episodes' time limit (``max_steps=128``)
clip 0.2, γ .99, λ .95      ``clip_range``, ``gamma``, ``gae_lambda``
entropy 1e-4, critic 1.0    ``ent_coef``, ``vf_coef``
meta-iterations 300         ``learn(300)``: per iteration one update per task of ``B`` (below)
==========================  =================================================================

Algorithm 3 (Causal-RL²), as the paper writes it::

    while not done do
        Nature samples a batch of CMDP tasks B = {M_i} from distribution p(M)
        for all task M_i ∈ B do
            Initialize RNN hidden state h
            Sample observation trajectories D_obs^i in environment M_i
            Sample a new environment M̂_i from the posterior p̂(M | D_obs^i)
            Sample experimental trajectories D̂_exp^i and update RNN hidden state h using π(· | ·; θ) in M̂_i
            Compute gradient ∇_θ J_i(θ, D̂_exp^i) using dataset D̂_exp^i
            Update parameter θ ← θ + α ∇_θ J_i(θ, D̂_exp^i)
        end
    end

``draw="task"`` (the default) is that loop: each iteration visits the batch ``B`` (every source task, in a fresh
order, as for :class:`~cfb_sb3.pretrained_ppo.PretrainedPPO`; ``meta_batch_size=k`` samples ``k``), and for each
task draws one world ``M̂_i``, sets it in every trial env (:meth:`RL2TrialEnv.set_world`), starts new trials in
it with the hidden state reset (``episode_starts`` set, so RecurrentPPO zeroes the LSTM state: "Initialize RNN
hidden state h"; it is reset again at every trial start), collects one rollout of ``frames_per_iteration`` frames
and makes one RecurrentPPO update: 300 iterations are ``300 · |B|`` updates, each in one world.
``draw="episode"`` is the earlier reading, kept byte-for-byte: every *trial* draws its task and world, and an
iteration is one update over a rollout that mixes worlds.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np
import torch as th
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from cfb_sb3.common.curves import check_positive
from cfb_sb3.core.checks import check_task_weights
from cfb_sb3.core.sources import ModelSource, ModelSources
from cfb_sb3.pretrained_ppo.algorithm import check_draw
from cfb_sb3.rl2.sequence import use_sequence_lstm
from cfb_sb3.rl2.trial_env import RL2TrialEnv, _accepts_rng

__all__ = ["RL2", "InnerEpisodeCallback", "evaluate_trials", "make_rl2_vec_env", "rl2_hyperparameters"]

#: frames collected per (meta-)iteration, over all envs (Tables 1–3)
FRAMES_PER_ITERATION = 512


def rl2_hyperparameters() -> dict[str, Any]:
    """RecurrentPPO keyword arguments of paper Table 3 (keys named as RecurrentPPO's arguments)."""
    return {
        "learning_rate": 3e-4,
        "batch_size": 32,  # = BPTT length (see the module docstring)
        "n_epochs": 30,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "clip_range": 0.2,
        "ent_coef": 1e-4,
        "vf_coef": 1.0,
        "policy_kwargs": {
            "lstm_hidden_size": 64,
            "net_arch": {"pi": [32, 32], "vf": [32, 32]},
            "activation_fn": th.nn.Tanh,
        },
    }


def make_rl2_vec_env(
    sources: ModelSources,
    obs_tables: np.ndarray | Sequence[np.ndarray],
    *,
    n_envs: int = 4,
    seed: int | None = None,
    **env_kwargs: Any,
) -> DummyVecEnv:
    """``n_envs`` Monitor-wrapped :class:`RL2TrialEnv` copies in a DummyVecEnv (seeded ``seed + i``).

    :param sources: task source(s), see :class:`RL2TrialEnv`.
    :param obs_tables: observation table(s), see :class:`RL2TrialEnv`.
    :param n_envs: number of copies.
    :param seed: base seed (applied at the first reset).
    :param env_kwargs: further :class:`RL2TrialEnv` arguments (``episodes_per_trial``, ``max_steps``, …).
    """
    if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
    proto = RL2TrialEnv(sources, obs_tables, **env_kwargs)
    env_kwargs = {**env_kwargs, "n_actions": proto.n_actions}

    def make() -> gym.Env:
        return Monitor(RL2TrialEnv(sources, obs_tables, **env_kwargs))

    vec = DummyVecEnv([make] * int(n_envs))
    vec.seed(seed)
    return vec


def _as_vec_env(env: VecEnv | gym.Env) -> VecEnv:
    """A VecEnv as it is; a single env in a DummyVecEnv over a ``Monitor``."""
    if isinstance(env, VecEnv):
        return env
    single: gym.Env = env
    return DummyVecEnv([lambda: Monitor(single)])


class InnerEpisodeCallback(BaseCallback):
    """Per-iteration statistics of the *inner* episodes (SB3's ``ep_rew_mean`` averages whole trials).

    At each rollout end it logs ``rollout/inner_ep_rew_mean``, ``rollout/inner_ep_len_mean`` and
    ``rollout/inner_ep_rew_mean_<k>`` (inner episode ``k`` of its trial, the in-context adaptation
    curve), ``rollout/inner_success_rate`` when the envs report success, and appends the same numbers
    (over the inner episodes that *ended in that rollout*; NaN if none did) to :attr:`history`, one
    dict per iteration with ``iteration`` and ``timesteps``: the learning curve.
    """

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.history: list[dict[str, float]] = []
        self._records: list[dict[str, Any]] = []

    def _on_rollout_start(self) -> None:
        self._records = []

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            record = info.get("inner_episode")
            if record is not None:
                self._records.append(record)
        return True

    def _on_rollout_end(self) -> None:
        rows = self._records
        returns = np.array([r["r"] for r in rows], dtype=np.float64)
        entry: dict[str, float] = {
            "iteration": float(len(self.history) + 1),
            "timesteps": float(self.num_timesteps),
            "inner_ep_rew_mean": float(returns.mean()) if rows else float("nan"),
            "inner_ep_len_mean": float(np.mean([r["l"] for r in rows])) if rows else float("nan"),
            "inner_episodes": float(len(rows)),
        }
        by_index: dict[int, list[float]] = defaultdict(list)
        for r in rows:
            by_index[int(r["index"])].append(float(r["r"]))
        for k in sorted(by_index):
            entry[f"inner_ep_rew_mean_{k}"] = float(np.mean(by_index[k]))
        successes = [r["success"] for r in rows if "success" in r]
        if successes:
            entry["inner_success_rate"] = float(np.mean(successes))
        self.history.append(entry)
        for key, value in entry.items():
            if key not in ("iteration", "timesteps", "inner_episodes"):
                self.logger.record(f"rollout/{key}", value)


def evaluate_trials(
    model: RecurrentPPO,
    env: RL2TrialEnv,
    n_trials: int,
    *,
    deterministic: bool = False,
    seed: int | None = None,
) -> np.ndarray:
    """Play ``n_trials`` trials with a recurrent policy; returns the inner returns, shape (n_trials, E).

    The LSTM state is reset at each trial start and carried across its inner episodes, as in training.

    :param model: a RecurrentPPO (e.g. ``RL2.model``).
    :param env: an :class:`RL2TrialEnv` (not vectorised).
    :param n_trials: number of trials.
    :param deterministic: greedy actions instead of samples.
    :param seed: seed of the first reset.
    """
    base = env.unwrapped
    if not isinstance(base, RL2TrialEnv):
        raise ValueError(f"env must be an RL2TrialEnv, got {type(base).__name__}")
    out = np.full((int(n_trials), base.episodes_per_trial), np.nan)
    for trial in range(int(n_trials)):
        obs, _ = env.reset(seed=seed if trial == 0 else None)
        state, start, done = None, np.ones(1, dtype=bool), False
        while not done:
            action, state = model.predict(obs, state=state, episode_start=start, deterministic=deterministic)
            obs, _, terminated, truncated, info = env.step(int(action))
            start = np.zeros(1, dtype=bool)
            done = terminated or truncated
            if "inner_episode" in info:
                out[trial, info["inner_episode"]["index"]] = info["inner_episode"]["r"]
    return out


class RL2:
    """RL² / Causal-RL² (Algorithm 3): RecurrentPPO(``"MlpLstmPolicy"``) over trials of sampled task models.

    :param sources: task source(s) with ``.sample() -> TabularModel``: posterior samplers
        (Causal-RL²) or naive models (RL²); see :class:`RL2TrialEnv`.
    :param obs_tables: observation table(s), one per task.
    :param draw: ``"task"`` (default, Algorithm 3 as written: one world per task and update, see the module
        docstring) or ``"episode"`` (a world per trial, one update per iteration mixing worlds).
    :param meta_batch_size: ``draw="task"``: tasks per iteration (``None``: every source task once, in a random
        order; ``k``: ``k`` tasks drawn without replacement when there are enough, by ``task_weights``).
    :param n_envs: parallel trial envs; a rollout is ``FRAMES_PER_ITERATION // n_envs`` steps per env.
    :param episodes_per_trial: inner episodes per trial.
    :param max_steps: inner time limit (Table 3: 128).
    :param task_weights: task probabilities (default uniform).
    :param success: success mask(s), for ``rollout/inner_success_rate``.
    :param frames_per_iteration: frames per rollout over all envs (default 512).
    :param seed: seed of the envs and of RecurrentPPO.
    :param verbose: RecurrentPPO verbosity.
    :param device: torch device.
    :param sequence_lstm: run the LSTM over each minibatch sequence in one call
        (:mod:`cfb_sb3.rl2.sequence`): faster training (docs/costs.md), the same maths, gradients rounded
        differently in the last float32 bits (so not byte-identical to runs without it).
    :param ppo_kwargs: RecurrentPPO arguments overriding :func:`rl2_hyperparameters` (a given
        ``policy_kwargs`` is merged into the defaults).
    """

    def __init__(
        self,
        sources: ModelSources,
        obs_tables: np.ndarray | Sequence[np.ndarray],
        *,
        draw: str = "task",
        meta_batch_size: int | None = None,
        n_envs: int = 4,
        episodes_per_trial: int = 2,
        max_steps: int = 128,
        task_weights: Sequence[float] | None = None,
        success: np.ndarray | Sequence[np.ndarray] | None = None,
        frames_per_iteration: int = FRAMES_PER_ITERATION,
        seed: int | None = None,
        verbose: int = 0,
        device: th.device | str = "cpu",
        sequence_lstm: bool = False,
        **ppo_kwargs: Any,
    ) -> None:
        self.draw = check_draw(draw)
        if meta_batch_size is not None:
            meta_batch_size = check_positive("meta_batch_size", meta_batch_size)
            if draw != "task":
                raise ValueError(f"meta_batch_size={meta_batch_size} applies to draw='task' only, got draw={draw!r}")
        if draw == "task" and task_weights is not None and meta_batch_size is None:
            raise ValueError(
                f"task_weights={list(task_weights)!r} need meta_batch_size with draw='task' "
                "(without it every iteration visits every source task once)"
            )
        self.meta_batch_size = meta_batch_size
        env = make_rl2_vec_env(
            sources,
            obs_tables,
            n_envs=n_envs,
            seed=seed,
            episodes_per_trial=episodes_per_trial,
            max_steps=max_steps,
            task_weights=task_weights,
            success=success,
        )
        self._build(
            env,
            frames_per_iteration=frames_per_iteration,
            seed=seed,
            verbose=verbose,
            device=device,
            sequence_lstm=sequence_lstm,
            **ppo_kwargs,
        )
        self.sources: list[ModelSource] = (
            list(sources) if isinstance(sources, list | tuple) else [cast(ModelSource, sources)]  # else: one source
        )
        self.task_weights = None if task_weights is None else check_task_weights(task_weights, len(self.sources))
        self._world_rng = np.random.default_rng(None if seed is None else [int(seed), 3])

    @classmethod
    def from_env(
        cls,
        env: VecEnv | gym.Env,
        *,
        frames_per_iteration: int = FRAMES_PER_ITERATION,
        seed: int | None = None,
        verbose: int = 0,
        device: th.device | str = "cpu",
        sequence_lstm: bool = False,
        **ppo_kwargs: Any,
    ) -> RL2:
        """Build RL² over a ready env (a VecEnv of trial envs, or one trial env), trained as ``draw="episode"``
        (each trial draws its own task and world from its env; the world-per-update schedule needs the sources).

        :param env: the environment(s); a single :class:`gymnasium.Env` is wrapped in a DummyVecEnv.
        """
        self = cls.__new__(cls)
        self.draw, self.meta_batch_size, self.task_weights, self.sources = "episode", None, None, []
        self._build(
            env,
            frames_per_iteration=frames_per_iteration,
            seed=seed,
            verbose=verbose,
            device=device,
            sequence_lstm=sequence_lstm,
            **ppo_kwargs,
        )
        return self

    def _build(
        self,
        env: VecEnv | gym.Env,
        *,
        frames_per_iteration: int,
        seed: int | None,
        verbose: int,
        device: th.device | str,
        sequence_lstm: bool = False,
        **ppo_kwargs: Any,
    ) -> None:
        if not isinstance(sequence_lstm, bool):
            raise ValueError(f"sequence_lstm must be True or False, got {sequence_lstm!r}")
        env = _as_vec_env(env)
        if frames_per_iteration < 1 or frames_per_iteration % env.num_envs:
            raise ValueError(
                f"frames_per_iteration must be a positive multiple of n_envs={env.num_envs}, got {frames_per_iteration}"
            )
        if "n_steps" in ppo_kwargs:
            raise ValueError(f"pass frames_per_iteration instead of n_steps (got n_steps={ppo_kwargs['n_steps']!r})")
        kwargs = rl2_hyperparameters()
        policy_kwargs = {**kwargs.pop("policy_kwargs"), **(ppo_kwargs.pop("policy_kwargs", None) or {})}
        kwargs.update(ppo_kwargs)
        self.frames_per_iteration = int(frames_per_iteration)
        self.model = RecurrentPPO(
            "MlpLstmPolicy",
            env,
            n_steps=self.frames_per_iteration // env.num_envs,
            policy_kwargs=policy_kwargs,
            seed=seed,
            verbose=verbose,
            device=device,
            **kwargs,
        )
        if sequence_lstm:
            use_sequence_lstm(self.model.policy)
        self.inner_stats = InnerEpisodeCallback()

    # --------------------------------------------------------------------- API
    @property
    def env(self) -> VecEnv | None:
        """The training VecEnv."""
        return self.model.get_env()

    @property
    def history(self) -> list[dict[str, float]]:
        """Per-iteration inner-episode statistics (see :class:`InnerEpisodeCallback`)."""
        return self.inner_stats.history

    def learn(
        self,
        n_iterations: int,
        *,
        callback: BaseCallback | None = None,
        log_interval: int = 1,
        reset_num_timesteps: bool = False,
        progress_bar: bool = False,
    ) -> RL2:
        """Run ``n_iterations`` iterations of Algorithm 3.

        ``draw="task"``: ``n_iterations · |B|`` RecurrentPPO updates, each on one rollout of ``frames_per_iteration``
        frames in one fresh world (new trials, hidden state reset); ``draw="episode"``: ``n_iterations`` updates
        (RecurrentPPO's ``learn`` over ``n_iterations · frames_per_iteration`` frames).

        :param n_iterations: number of (meta-)iterations.
        :param callback: extra SB3 callback, run after :class:`InnerEpisodeCallback`.
        :param log_interval: SB3 log interval, in updates.
        :param reset_num_timesteps: SB3's flag; the default ``False`` makes successive calls continue.
        :param progress_bar: show SB3's progress bar.
        :return: self
        """
        n_iterations = check_positive("n_iterations", n_iterations)
        callbacks: list[BaseCallback] = [self.inner_stats] + ([callback] if callback is not None else [])
        reset = reset_num_timesteps or self.model.num_timesteps == 0
        if self.draw == "episode":
            self.model.learn(
                n_iterations * self.frames_per_iteration,
                callback=CallbackList(callbacks),
                log_interval=log_interval,
                reset_num_timesteps=reset,
                progress_bar=progress_bar,
            )
            return self
        self._learn_per_task(n_iterations, CallbackList(callbacks), log_interval, reset, progress_bar)
        return self

    def _task_batch(self) -> np.ndarray:
        """Algorithm 3: "Nature samples a batch of CMDP tasks B = {M_i} from distribution p(M)"."""
        n = len(self.sources)
        if self.meta_batch_size is None:  # every source task once, in a fresh order
            return self._world_rng.permutation(n)
        k = self.meta_batch_size
        return self._world_rng.choice(n, size=k, replace=k > n, p=check_task_weights(self.task_weights, n))

    def _set_world(self, env: VecEnv, task: int) -> None:
        """Sample a new environment M̂_i from the posterior p̂(M | D_obs^i) and put every trial env in it."""
        src = self.sources[task]
        world = src.sample(rng=self._world_rng) if _accepts_rng(src) else src.sample()
        env.env_method("set_world", task, world)

    def _learn_per_task(
        self, n_iterations: int, callback: BaseCallback, log_interval: int, reset_num_timesteps: bool, progress_bar: bool
    ) -> None:
        """SB3's on-policy loop with Algorithm 3's schedule: per task of each batch a world, a rollout, an update."""
        model, env = self.model, self.model.get_env()
        if env is None or not self.sources:
            raise ValueError("draw='task' needs the task sources: build RL2(sources, obs_tables, ...)")
        tasks = [int(t) for _ in range(n_iterations) for t in self._task_batch()]
        self._set_world(env, tasks[0])  # so that SB3's first reset already starts in the first world
        total, cb = model._setup_learn(
            len(tasks) * self.frames_per_iteration, callback, reset_num_timesteps, "RecurrentPPO", progress_bar
        )
        cb.on_training_start(locals(), globals())
        for update, task in enumerate(tasks, 1):  # for all task M_i ∈ B do
            if update > 1:
                self._set_world(env, task)
            model._last_obs = cast(np.ndarray, env.reset())  # new trials in M̂_i (trial envs observe Box arrays)
            # Initialize RNN hidden state h: RecurrentPPO zeroes the LSTM state where an episode starts
            model._last_episode_starts = np.ones((env.num_envs,), dtype=bool)
            # Sample experimental trajectories D̂_exp^i and update h using π(· | ·; θ) in M̂_i
            if not model.collect_rollouts(env, cb, model.rollout_buffer, n_rollout_steps=model.n_steps):
                break
            model._update_current_progress_remaining(model.num_timesteps, total)
            if log_interval is not None and update % log_interval == 0:
                model.logger.record("meta/task", task)
                model.dump_logs(update)
            model.train()  # ∇_θ J_i(θ, D̂_exp^i) and θ ← θ + α ∇_θ J_i (one RecurrentPPO update)
        env.env_method("clear_world")
        cb.on_training_end()

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """RecurrentPPO's ``predict`` (pass ``state`` and ``episode_start``)."""
        return self.model.predict(observation, state=state, episode_start=episode_start, deterministic=deterministic)

    def set_env(self, env: VecEnv | gym.Env) -> None:
        """Switch to another env with the same number of copies (for another count, :meth:`save` and
        :meth:`load` with ``env=``, which rebuilds the rollout buffer)."""
        env = _as_vec_env(env)
        if env.num_envs != self.model.n_envs:
            raise ValueError(f"env has {env.num_envs} copies, expected {self.model.n_envs}; use save() and load(path, env)")
        self.model.set_env(env)

    def save(self, path: str, **kwargs: Any) -> None:
        """Save the RecurrentPPO in SB3's zip format."""
        self.model.save(path, **kwargs)

    @classmethod
    def load(
        cls,
        path: str,
        env: VecEnv | gym.Env | None = None,
        *,
        frames_per_iteration: int = FRAMES_PER_ITERATION,
        device: th.device | str = "cpu",
        sequence_lstm: bool = False,
        **kwargs: Any,
    ) -> RL2:
        """Load a saved RL² (the RecurrentPPO zip); give ``env`` to continue training, e.g. adaptation.

        :param path: the zip written by :meth:`save`.
        :param env: trial env(s) to train on; a single env is wrapped in a DummyVecEnv.
        :param frames_per_iteration: frames per iteration from now on.
        :param device: torch device.
        :param sequence_lstm: as for :class:`RL2` (a property of the run, not of the saved zip).
        :param kwargs: passed to ``RecurrentPPO.load``.
        """
        if env is not None:
            env = _as_vec_env(env)
            if frames_per_iteration % env.num_envs:
                raise ValueError(f"frames_per_iteration={frames_per_iteration} is not a multiple of n_envs={env.num_envs}")
            kwargs.setdefault("custom_objects", {})["n_steps"] = frames_per_iteration // env.num_envs
        self = cls.__new__(cls)
        self.draw, self.meta_batch_size, self.task_weights, self.sources = "episode", None, None, []
        self.model = RecurrentPPO.load(path, env=env, device=device, **kwargs)
        if sequence_lstm:
            use_sequence_lstm(self.model.policy)
        self.frames_per_iteration = int(frames_per_iteration)
        self.inner_stats = InnerEpisodeCallback()
        return self
