"""Causal and naive pretrained PPO (paper Algorithm 2) as an SB3 algorithm: :class:`PretrainedPPO`.

Algorithm 2 (Causal-pretrained-PPO), as the paper writes it::

    while not done do
        Nature samples a batch of CMDP tasks B = {M_i} from distribution p(M)
        for all task M_i ∈ B do
            Sample observation trajectories D_obs^i in environment M_i
            Sample a new environment M̂_i from the posterior p(M | D_obs^i)
            Sample experimental trajectories D̂_exp^i using agent policy π(· | ·; θ) in environment M̂_i
            Compute gradient ∇_θ J_i(θ, D̂_exp^i) using dataset D̂_exp^i
            Update parameter θ ← θ + α ∇_θ J_i(θ, D̂_exp^i)
        end
    end

``draw="task"`` (the default) is that loop: every outer iteration visits a batch ``B`` of source tasks; for each
task one fresh world ``M̂_i = sources[i].sample(rng)`` is drawn, one rollout of ``n_steps × n_envs`` frames is
collected in it (all copies in that one world, each rollout starting new episodes) and SB3's PPO makes one update
(``train()``: ``n_epochs`` passes over that rollout).  Table 2's 300 iterations are thus ``300 · |B|`` updates, each in
one world.  The observational data ``D_obs^i`` and the posterior are fixed per task (built once by
:func:`cfb_sb3.posterior.sources.build_sources`): "Sample observation trajectories" happens there.

The batch ``B``: Table 2 lists no task batch size ("Batch Size 128" is the PPO minibatch of the 512 frames per
batch), and the paper's setup says "Each environment comprises four source-domain tasks" and (Sec. 3.2, for
Alg. 1) "Nature (e.g., a system designer) selects a collection of source meta-training CMDP tasks B = {M_i}
following the distribution p".  So by default ``B`` is *every* source task, once per iteration, in an order drawn
afresh each iteration (a sample of all of them without replacement from the uniform ``p(M)`` over source tasks:
sequential updates in a fixed order would favour the last task).  ``meta_batch_size=k`` samples ``k`` tasks
instead (without replacement when there are enough, by ``task_weights`` if given), as :class:`~cfb_sb3.maml.MAML`.

``draw="episode"`` is the earlier reading, kept for the record and byte-for-byte what it was: the source tasks
are stepped together in one :class:`~cfb_sb3.tabular_envs.posterior_vec_env.PosteriorVecEnv` whose copies draw a
task and a world at every episode reset (``resample="reset"``), and an iteration is one PPO update over a rollout
that mixes worlds.

The *naive* variant (Pretrained-PPO in the paper's figures) learns in the plug-in observational model instead
(:class:`~cfb_sb3.posterior.sampler.NaiveModel`); the oracle and posterior-mean rows in fixed worlds
(:class:`~cfb_sb3.core.sources.FixedModelSource`).  The trained policy is an SB3 ``ActorCriticPolicy``: the zip
that :meth:`PretrainedPPO.save` writes loads as :class:`~stable_baselines3.PPO` and as a meta-initialisation of
:func:`cfb_sb3.common.adaptation.adapt`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar, TypeVar, cast

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule

from cfb_sb3.common.curves import check_positive
from cfb_sb3.common.policies import TABLE2_POLICY_KWARGS, TABLE2_PPO_KWARGS
from cfb_sb3.core.checks import check_task_weights
from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.core.sources import FixedModelSource, ModelSource, ModelSources, SourcesLike
from cfb_sb3.core.sparse_model import SparseTabularModel
from cfb_sb3.tabular_envs.posterior_vec_env import PosteriorVecEnv

__all__ = ["DRAWS", "PretrainedPPO", "check_draw"]

SelfPretrainedPPO = TypeVar("SelfPretrainedPPO", bound="PretrainedPPO")

#: when a pretraining world is drawn: once per task and update (Algorithm 2 as written), or per episode
DRAWS = ("task", "episode")


def check_draw(draw: object) -> str:
    """``draw`` if it names a world-drawing schedule of :data:`DRAWS`, else a ``ValueError`` naming it."""
    if not isinstance(draw, str) or draw not in DRAWS:
        raise ValueError(f"draw must be one of {DRAWS} ('task': a world per task and update, Algorithm 2), got {draw!r}")
    return draw


def as_sources(sources: SourcesLike) -> list[ModelSource]:
    """One source or a list as a list; a bare :class:`~cfb_sb3.core.cmdp.TabularModel` becomes a fixed source."""
    source_list = list(sources) if isinstance(sources, list | tuple) else [sources]
    # not a bare model (checked just before): a source with .sample()
    return [
        FixedModelSource(s) if isinstance(s, TabularModel) and not hasattr(s, "sample") else cast(ModelSource, s)
        for s in source_list
    ]


class TaskWorldVecEnv(PosteriorVecEnv):
    """``n_envs`` copies that all act in one world set from outside (:meth:`set_world`): Algorithm 2's ``M̂_i``.

    The machinery of :class:`~cfb_sb3.tabular_envs.posterior_vec_env.PosteriorVecEnv` (obs tables and success
    masks per task, padded rows, SB3 semantics) without its own draws: episode resets never redraw; the learner
    draws one world per task and update (:meth:`draw_world`) and sets it in every copy.  Before the first
    :meth:`set_world` the copies have no world (their resets start in state 0; stepping needs a world).

    :param samplers: one source per task (``.sample(rng) -> TabularModel``).
    :param n_envs: number of copies.
    :param obs_tables: one (S_task, obs_dim) observation table per source.
    :param max_steps: time limit of an episode.
    :param seed: seed of the random stream of initial states and steps.
    :param success: optional success mask per task.
    """

    def __init__(
        self,
        samplers: ModelSources,
        n_envs: int,
        *,
        obs_tables: np.ndarray | Sequence[np.ndarray],
        max_steps: int,
        seed: int | None = None,
        success: np.ndarray | Sequence[np.ndarray | None] | None = None,
    ) -> None:
        super().__init__(
            samplers, n_envs, obs_tables=obs_tables, max_steps=max_steps, resample="never", seed=seed, success=success
        )

    def _probe_actions(self) -> int:
        """The action count from ``samplers[0].n_actions``, else from one probe draw on a private stream."""
        self._probe = None
        n_actions = getattr(self.samplers[0], "n_actions", None)
        if n_actions is None:
            n_actions = self._call_sampler(0, np.random.default_rng(0) if self._pass_rng[0] else None).n_actions
        return int(n_actions)

    def _before_reset(self, ids: np.ndarray) -> None:
        """Resets keep the world (worlds come only from :meth:`set_world`)."""

    def draw_world(self, task: int, rng: np.random.Generator) -> TabularModel | SparseTabularModel:
        """One world ``M̂_i ~ p(M | D_obs^i)`` of ``task``: ``samplers[task].sample(rng)``, checked against its table."""
        return self._call_sampler(task, rng if self._pass_rng[task] else None)

    def set_world(self, task: int, model: TabularModel | SparseTabularModel) -> None:
        """Put every copy in ``model``, a world of ``task`` (call :meth:`reset` next to start episodes in it)."""
        if isinstance(task, bool) or not isinstance(task, int | np.integer) or not 0 <= task < len(self.samplers):
            raise ValueError(f"task must be a task index in [0, {len(self.samplers)}), got {task!r}")
        for copy in range(self.num_envs):
            self._store(copy, int(task), model)


class PretrainedPPO(PPO):
    """Causal / naive pretrained PPO (Algorithm 2): SB3's PPO trained in worlds drawn from per-task model sources.

    The constructor's defaults are Table 2's (:data:`~cfb_sb3.common.policies.TABLE2_PPO_KWARGS`,
    :data:`~cfb_sb3.common.policies.TABLE2_POLICY_KWARGS`); :meth:`learn` takes outer iterations (Table 2: 300).
    See the module docstring for what one iteration is under each ``draw``.

    :param policy: ``"MlpPolicy"`` or an :class:`~stable_baselines3.common.policies.ActorCriticPolicy` subclass.
    :param sources: one source or a list, one per source task: a :class:`~cfb_sb3.posterior.sampler.PosteriorSampler`
        (causal), a :class:`~cfb_sb3.posterior.sampler.NaiveModel` (naive), any object with
        ``sample(rng) -> TabularModel``, or a plain :class:`~cfb_sb3.core.cmdp.TabularModel` (used as it is).
        May be ``None`` when loading (then :meth:`set_sources` before learning again).
    :param obs_tables: one (S_task, obs_dim) observation table per source.
    :param draw: ``"task"`` (default, Algorithm 2: one world per task and update) or ``"episode"`` (a world per
        episode, one update per iteration mixing worlds; the earlier reading).
    :param meta_batch_size: ``draw="task"``: tasks per iteration (``None``: every source task once, in a random
        order; an int ``k``: ``k`` tasks drawn without replacement when there are enough).
    :param max_steps: episode time limit in the drawn worlds (Table 2: 512).
    :param n_envs: parallel copies (``draw="task"``: all in the update's world; ``"episode"``: each its own).
    :param learning_rate: Adam step size (Table 2: 3e-4).
    :param n_steps: frames per rollout and copy (Table 2: 512 frames per batch).
    :param batch_size: PPO minibatch (Table 2: 128).
    :param n_epochs: passes over each rollout (not in Table 2; SB3's 10).
    :param gamma: discount γ (Table 2: 0.99).
    :param gae_lambda: GAE λ (Table 2: 0.95).
    :param clip_range: PPO clip ratio (Table 2: 0.2).
    :param ent_coef: entropy coefficient (Table 2: 1e-4).
    :param vf_coef: critic coefficient (Table 2: 1.0).
    :param max_grad_norm: gradient clip (not in Table 2; SB3's 0.5).
    :param task_weights: task probabilities: of each episode's task (``"episode"``) or of the batch draw
        (``"task"`` with ``meta_batch_size``); default uniform.
    :param success: optional success mask per task, for ``info["is_success"]``.
    :param resample: ``draw="episode"`` only: when copies redraw their world (``"reset"``, ``"never"`` or every
        ``k`` resets; see :class:`~cfb_sb3.tabular_envs.posterior_vec_env.PosteriorVecEnv`).
    :param lazy: ``draw="episode"`` only: draw each world's rows when its episode first needs them.
    :param policy_kwargs: the architecture (default :data:`~cfb_sb3.common.policies.TABLE2_POLICY_KWARGS`).
    :param env: only for :meth:`load` (SB3 passes it); with ``sources`` the env is built from them.
    :param seed: seed of SB3 (python, numpy, torch), of the env's stream and of the task and world draws.
    :param verbose: SB3 verbosity.
    :param device: torch device.
    :param ppo_kwargs: further :class:`~stable_baselines3.PPO` arguments (``normalize_advantage``, ``target_kl``, …).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": ActorCriticPolicy}

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy] = "MlpPolicy",
        sources: SourcesLike | None = None,
        obs_tables: np.ndarray | Sequence[np.ndarray] | None = None,
        *,
        draw: str = "task",
        meta_batch_size: int | None = None,
        max_steps: int = 512,
        n_envs: int = 1,
        learning_rate: float | Schedule = TABLE2_PPO_KWARGS["learning_rate"],
        n_steps: int = TABLE2_PPO_KWARGS["n_steps"],
        batch_size: int = TABLE2_PPO_KWARGS["batch_size"],
        n_epochs: int = TABLE2_PPO_KWARGS["n_epochs"],
        gamma: float = TABLE2_PPO_KWARGS["gamma"],
        gae_lambda: float = TABLE2_PPO_KWARGS["gae_lambda"],
        clip_range: float | Schedule = TABLE2_PPO_KWARGS["clip_range"],
        ent_coef: float = TABLE2_PPO_KWARGS["ent_coef"],
        vf_coef: float = TABLE2_PPO_KWARGS["vf_coef"],
        max_grad_norm: float = TABLE2_PPO_KWARGS["max_grad_norm"],
        task_weights: Sequence[float] | None = None,
        success: Sequence[np.ndarray | None] | None = None,
        resample: str | int = "reset",
        lazy: bool = False,
        policy_kwargs: dict[str, Any] | None = None,
        env: GymEnv | None = None,
        seed: int | None = None,
        verbose: int = 0,
        device: th.device | str = "cpu",
        _init_setup_model: bool = True,
        **ppo_kwargs: Any,
    ) -> None:
        self.draw = check_draw(draw)
        if meta_batch_size is not None:
            meta_batch_size = check_positive("meta_batch_size", meta_batch_size)
            if draw != "task":
                raise ValueError(f"meta_batch_size={meta_batch_size} applies to draw='task' only, got draw={draw!r}")
        if draw == "task":
            if resample != "reset":
                raise ValueError(f"resample={resample!r} applies to draw='episode' only (draw='task' draws per update)")
            if lazy:
                raise ValueError("lazy=True applies to draw='episode' only (draw='task' draws one whole world per update)")
            if task_weights is not None and meta_batch_size is None:
                raise ValueError(
                    f"task_weights={list(task_weights)!r} need meta_batch_size with draw='task' "
                    "(without it every iteration visits every source task once)"
                )
        self.meta_batch_size = meta_batch_size
        self.max_steps = check_positive("max_steps", max_steps)
        self.task_weights = None if task_weights is None else [float(w) for w in task_weights]
        self.resample = resample
        self.lazy = bool(lazy)
        self.sources: list[ModelSource] | None = None
        self.obs_tables: list[np.ndarray] | None = None
        if sources is not None:
            if obs_tables is None:
                raise ValueError("obs_tables must be given with sources (one (S_task, obs_dim) table per source), got None")
            env = self._make_env(sources, obs_tables, n_envs=check_positive("n_envs", n_envs), seed=seed, success=success)
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]  # None only when loading (_init_setup_model=False)
            learning_rate=learning_rate,
            n_steps=check_positive("n_steps", n_steps),
            batch_size=batch_size,
            n_epochs=n_epochs,
            gamma=gamma,
            gae_lambda=gae_lambda,
            clip_range=clip_range,
            ent_coef=ent_coef,
            vf_coef=vf_coef,
            max_grad_norm=max_grad_norm,
            policy_kwargs=dict(TABLE2_POLICY_KWARGS if policy_kwargs is None else policy_kwargs),
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
            **ppo_kwargs,
        )
        self._world_rng = np.random.default_rng(None if seed is None else [int(seed), 2])

    # ------------------------------------------------------------------ setup
    def _make_env(
        self,
        sources: SourcesLike,
        obs_tables: np.ndarray | Sequence[np.ndarray],
        *,
        n_envs: int,
        seed: int | None,
        success: Sequence[np.ndarray | None] | None,
    ) -> PosteriorVecEnv:
        source_list = as_sources(sources)
        if self.draw == "episode":
            env: PosteriorVecEnv = PosteriorVecEnv(
                source_list,
                n_envs,
                obs_tables=obs_tables,
                max_steps=self.max_steps,
                resample=self.resample,
                seed=seed,
                task_weights=self.task_weights,
                success=success,
                lazy=self.lazy,
            )
        else:
            if self.task_weights is not None:
                check_task_weights(self.task_weights, len(source_list))
            env = TaskWorldVecEnv(
                source_list, n_envs, obs_tables=obs_tables, max_steps=self.max_steps, seed=seed, success=success
            )
        self.sources = source_list
        tables = [obs_tables] if isinstance(obs_tables, np.ndarray) and obs_tables.ndim == 2 else list(obs_tables)
        self.obs_tables = [np.asarray(t, dtype=np.float32) for t in tables]
        return env

    def set_sources(
        self,
        sources: SourcesLike,
        obs_tables: np.ndarray | Sequence[np.ndarray],
        *,
        success: Sequence[np.ndarray | None] | None = None,
    ) -> None:
        """Set (or replace, e.g. after :meth:`load`) the sources and build their env (same spaces, same copies).

        :param sources: one source per task, as for the constructor.
        :param obs_tables: one (S_task, obs_dim) observation table per source.
        :param success: optional success mask per task.
        """
        env = self._make_env(sources, obs_tables, n_envs=self.n_envs, seed=self.seed, success=success)
        self.set_env(env)
        self._world_rng = np.random.default_rng(None if self.seed is None else [int(self.seed), 2])

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "sources", "obs_tables", "_world_rng"]

    def _task_batch(self) -> np.ndarray:
        """Algorithm 2: "Nature samples a batch of CMDP tasks B = {M_i} from distribution p(M)"."""
        assert self.sources is not None
        n = len(self.sources)
        if self.meta_batch_size is None:  # every source task once, in a fresh order
            return self._world_rng.permutation(n)
        k = self.meta_batch_size
        return self._world_rng.choice(n, size=k, replace=k > n, p=check_task_weights(self.task_weights, n))

    # ------------------------------------------------------------------ learning
    def learn(  # iterations of Algorithm 2, not timesteps
        self: SelfPretrainedPPO,
        n_iterations: int = 300,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "PretrainedPPO",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfPretrainedPPO:
        """Run ``n_iterations`` outer iterations of Algorithm 2 (Table 2: 300).

        ``draw="task"``: ``n_iterations · |B|`` PPO updates, each on one rollout of ``n_steps · n_envs`` frames in
        one fresh world; SB3's callbacks see one rollout per update.  ``draw="episode"``: ``n_iterations`` PPO
        updates (SB3's ``learn`` over ``n_iterations · n_steps · n_envs`` frames).

        :param n_iterations: outer iterations.
        :param callback: SB3 callback(s).
        :param log_interval: PPO updates between log dumps (``None``: never).
        :param tb_log_name: tensorboard run name.
        :param reset_num_timesteps: reset the frame counter (and start new episodes).
        :param progress_bar: SB3's progress bar.
        :return: self
        """
        n_iterations = check_positive("n_iterations", n_iterations)
        if self.sources is None or self.env is None:
            raise ValueError(
                "no sources: pass sources and obs_tables to PretrainedPPO(...) or call set_sources() after load()"
            )
        frames = self.n_steps * self.n_envs
        if self.draw == "episode":
            return super().learn(n_iterations * frames, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)
        env = self.env
        assert isinstance(env, TaskWorldVecEnv)
        batches = [self._task_batch() for _ in range(n_iterations)]
        total, cb = self._setup_learn(
            sum(b.size for b in batches) * frames, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        cb.on_training_start(locals(), globals())
        update = 0
        for batch in batches:  # while not done do
            for task in batch.tolist():  # for all task M_i ∈ B do
                # Sample a new environment M̂_i from the posterior p(M | D_obs^i)
                env.set_world(task, env.draw_world(task, self._world_rng))
                self._last_obs = cast(np.ndarray, env.reset())  # the tabular envs observe Box arrays
                self._last_episode_starts = np.ones((env.num_envs,), dtype=bool)
                # Sample experimental trajectories D̂_exp^i using π(· | ·; θ) in M̂_i
                if not self.collect_rollouts(env, cb, self.rollout_buffer, n_rollout_steps=self.n_steps):
                    cb.on_training_end()
                    return self
                update += 1
                self._update_current_progress_remaining(self.num_timesteps, total)
                if log_interval is not None and update % log_interval == 0:
                    self.logger.record("meta/task", task)
                    self.dump_logs(update)
                # Compute ∇_θ J_i(θ, D̂_exp^i); update θ ← θ + α ∇_θ J_i (one PPO update: n_epochs over the rollout)
                self.train()
        cb.on_training_end()
        return self
