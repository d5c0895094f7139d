"""Causal-MAML (paper §3.2, Algorithm 1) as a Stable-Baselines3 algorithm over tabular task models.

The learner never touches the true world: each meta-iteration draws a world ``M̂_i`` from every
task's sampler (a counterfactual-bootstrap posterior, the naive plug-in model, or a fixed model),
collects ``D_exp,in`` with ``π_θ``, takes one SGD policy-gradient step (Eq. 9) to ``θ_i``, collects
``D_exp,out`` with ``π_θi`` and moves ``θ`` with Adam along the meta-gradient (Eq. 10), whose
Hessian (Eq. 11) carries the score-function product ``∇log π ∇log πᵀ``.

This module is the SB3 algorithm (construction, saving, the training loop, logging, the hand-off to PPO).  The
per-task inner loop is :mod:`cfb_sb3.maml.inner_loop`; the DiCE surrogates that give Eqs. (9)-(11), and the note on
Eq. (10)'s second term (``outer_score``), :mod:`cfb_sb3.maml.surrogate`; the rollouts :mod:`cfb_sb3.maml.rollout`;
the functional forward of the policy :mod:`cfb_sb3.maml.heads`.

Estimators (``estimator=``):

* ``"reinforce"`` -- exact Eqs. (9)-(11): complete episodes (``frames_per_batch // max_steps`` of them,
  time limit ``max_steps``), ``W_t`` the discounted reward-to-go from the episode start, ``λ = 1``.
  Consistent, not unbiased at a finite batch (the bias shrinks with the trajectories per task; ``docs/theory.md``).
  The exactness test checks it against the tabular core's autograd meta-gradient at ``D = 2,000``.
* ``"gae"`` (default, for long-horizon grids with truncated batches) -- ``n_envs`` rows of
  ``frames_per_batch // n_envs`` frames with resets, ``W_t`` the GAE(γ, λ) advantage from the value
  head, Loaded-DiCE discounting ``λ = dice_lambda`` (default ``gae_lambda``) of the past log-probabilities.
  The value head is trained in the outer step with ``vf_coef`` on both batches.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from collections.abc import Sequence
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common import utils
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import safe_mean, update_learning_rate
from torch import nn

from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.core.sources import FixedModelSource
from cfb_sb3.maml.heads import Heads, Layers
from cfb_sb3.maml.inner_loop import InnerLoopMixin
from cfb_sb3.maml.surrogate import _tensor_sum

__all__ = ["MAML", "FixedModelSource", "default_policy_kwargs"]

SelfMAML = TypeVar("SelfMAML", bound="MAML")


def default_policy_kwargs() -> dict[str, Any]:
    """Table 1's actor-critic: actor and value MLPs [32, 32, 32], Tanh.

    ``PPO("MlpPolicy", env, policy_kwargs=default_policy_kwargs())`` builds the same network, so a MAML
    policy loads into it unchanged (:meth:`MAML.load_into_ppo`).
    """
    return {"net_arch": {"pi": [32, 32, 32], "vf": [32, 32, 32]}, "activation_fn": nn.Tanh}


class MAML(InnerLoopMixin, BaseAlgorithm):
    """Causal-MAML (Algorithm 1) over tabular task models, with an SB3 :class:`ActorCriticPolicy`.

    :param policy: the policy model to use (``"MlpPolicy"`` or an :class:`ActorCriticPolicy` subclass).
    :param tasks: task sources, each with ``.sample() -> TabularModel`` (a posterior sampler, the naive
        model, or :class:`FixedModelSource`); may be ``None`` when loading (see :meth:`set_tasks`).
    :param obs_tables: per task, the (S_i, obs_dim) float observation of each state.
    :param max_steps: episode time limit (Table 1: 512).
    :param outer_lr: outer-loop Adam step size β (Table 1: 3e-4); a float or an SB3 schedule.
    :param inner_lr: inner-loop SGD step size α of Eq. (9) (Table 1: 1e-4).
    :param frames_per_batch: frames in each of ``D_exp,in`` and ``D_exp,out`` (Table 1: 512).
    :param meta_batch_size: tasks per meta-iteration (drawn without replacement when there are enough).
    :param n_envs: parallel episodes of a ``"gae"`` batch (each ``frames_per_batch // n_envs`` frames).
    :param estimator: ``"gae"`` (default, practical) or ``"reinforce"`` (exact Eqs. 9-11); see module doc.
    :param first_order: drop the Hessian of Eq. (10) (first-order MAML).
    :param outer_score: add Eq. (10)'s score term ``Ĵ(θ_i) Σ ∇log π(D_in)`` and use an inner surrogate
        without the score product (the note in :mod:`cfb_sb3.maml.surrogate`; ``"reinforce"`` only).
    :param gamma: discount γ (Table 1: 0.99).
    :param gae_lambda: GAE λ (Table 1: 0.95).
    :param dice_lambda: discount of past log-probabilities in the DiCE score product; ``None``: 1 for
        ``"reinforce"`` (exact), ``gae_lambda`` for ``"gae"``.
    :param ent_coef: entropy bonus in the inner and outer objectives (Table 1: 1e-4; not part of Eqs. 9-11).
    :param vf_coef: value-loss coefficient of the outer step (Table 1's critic coefficient 1.0).
    :param inner_normalization: how the inner gradient of a ``"gae"`` batch is normalised: ``"frame"``
        (per-frame mean, as SB3's PPO/A2C) or ``"episode"`` (Eq. 9's ``1/N Σ_τ Σ_t``: the sum over frames
        divided by the number of episodes in the batch, about ``L`` times larger for episodes of length
        ``L``).  ``"reinforce"`` always uses Eq. 9's per-episode sum.
    :param exact_interval: every this many meta-iterations, log ``meta/inner_return_gain``: the exact
        change ``J_M(θ_i) − J_M(θ)`` of the discounted return that the inner step makes in each drawn world
        ``M`` (tabular policy evaluation; costs about one extra meta-iteration; 0: never).
    :param normalize_advantage: standardise GAE advantages per batch.
    :param max_grad_norm: clip the outer gradient norm (``None``: no clipping).
    :param fast: run the fast implementation (the default): the segment rollout as a scalar loop over pre-drawn
        uniforms (:func:`~cfb_sb3.maml.rollout.collect_segments`), GAE in Python floats, the DiCE mixing matrix
        cached, and a direct functional forward of SB3's MLP instead of ``functional_call``.  Every piece performs
        the reference's floating-point operations in the reference's order, so results are byte-identical
        (``tests/test_maml_fast.py``, ``tests/test_golden.py``); ``False`` runs the reference code (kept for
        those tests and for ``bench/maml_speed.py``).
    :param policy_kwargs: policy constructor arguments (default :func:`default_policy_kwargs`).
    :param env: optional Gymnasium env, only to take observation and action spaces from.
    :param observation_space: observation space (default an unbounded float32 Box of ``obs_dim``).
    :param action_space: action space (default ``Discrete(X)`` of the first task's model).
    :param stats_window_size: window for the rolling episode statistics.
    :param tensorboard_log: tensorboard log directory.
    :param verbose: 0 silent, 1 SB3-style log tables and a progress line with an ETA after the first meta-iteration
        and about every 10% of ``learn()`` (``learn(progress_bar=True)`` shows a tqdm bar instead or as well).
    :param seed: random seed (numpy rollouts, torch initialisation).
    :param device: torch device.
    :param _init_setup_model: build the network at construction (False when loading).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": ActorCriticPolicy}
    policy: ActorCriticPolicy

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        tasks: Sequence[Any] | None = None,
        obs_tables: Sequence[np.ndarray] | None = None,
        max_steps: int = 512,
        outer_lr: float | Schedule = 3e-4,
        inner_lr: float = 1e-4,
        frames_per_batch: int = 512,
        meta_batch_size: int = 4,
        n_envs: int = 8,
        estimator: str = "gae",
        first_order: bool = False,
        outer_score: bool = False,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        dice_lambda: float | None = None,
        ent_coef: float = 1e-4,
        vf_coef: float = 1.0,
        normalize_advantage: bool = False,
        inner_normalization: str = "frame",
        exact_interval: int = 0,
        max_grad_norm: float | None = None,
        fast: bool = True,
        policy_kwargs: dict[str, Any] | None = None,
        env: GymEnv | None = None,
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        super().__init__(
            policy,
            env=None,
            learning_rate=outer_lr,
            policy_kwargs=default_policy_kwargs() if policy_kwargs is None else policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
        )
        self._check_arguments(estimator, outer_score, max_steps, frames_per_batch, n_envs, meta_batch_size)
        self.max_steps = int(max_steps)
        self.inner_lr = float(inner_lr)
        self.frames_per_batch = int(frames_per_batch)
        self.meta_batch_size = int(meta_batch_size)
        self.n_envs = int(n_envs)
        self.estimator = estimator
        self.first_order = bool(first_order)
        self.outer_score = bool(outer_score)
        self.gamma = float(gamma)
        self.gae_lambda = float(gae_lambda)
        self.dice_lambda = dice_lambda
        self.ent_coef = float(ent_coef)
        self.vf_coef = float(vf_coef)
        self.normalize_advantage = bool(normalize_advantage)
        if inner_normalization not in ("frame", "episode"):
            raise ValueError(f"inner_normalization must be 'frame' or 'episode', got {inner_normalization!r}")
        self.inner_normalization = inner_normalization
        if isinstance(exact_interval, bool) or not isinstance(exact_interval, int | np.integer) or exact_interval < 0:
            raise ValueError(f"exact_interval must be an integer >= 0, got {exact_interval!r}")
        self.exact_interval = int(exact_interval)
        self.max_grad_norm = max_grad_norm
        self.fast = bool(fast)
        self.tasks: list[Any] | None = None
        self.obs_tables: list[np.ndarray] | None = None

        if env is not None:
            self.observation_space, self.action_space = env.observation_space, env.action_space
        if tasks is not None or obs_tables is not None:
            self.set_tasks(tasks, obs_tables, _check_spaces=False)
            assert self.obs_tables is not None and self.tasks is not None
            if observation_space is None and env is None:
                observation_space = spaces.Box(-np.inf, np.inf, (self.obs_tables[0].shape[1],), np.float32)
            if action_space is None and env is None:
                action_space = spaces.Discrete(self.tasks[0].sample().n_actions)
        if observation_space is not None:
            self.observation_space = observation_space
        if action_space is not None:
            self.action_space = action_space
        if _init_setup_model:
            if getattr(self, "observation_space", None) is None or getattr(self, "action_space", None) is None:
                raise ValueError("MAML needs tasks and obs_tables (or env / observation_space and action_space)")
            self._setup_model()

    # ------------------------------------------------------------------ setup
    @staticmethod
    def _check_arguments(
        estimator: str, outer_score: bool, max_steps: int, frames_per_batch: int, n_envs: int, meta_batch_size: int
    ) -> None:
        if estimator not in ("gae", "reinforce"):
            raise ValueError(f"estimator must be 'gae' or 'reinforce', got {estimator!r}")
        if outer_score and estimator != "reinforce":
            raise ValueError("outer_score=True needs estimator='reinforce' (complete episodes)")
        for name, value in (("max_steps", max_steps), ("frames_per_batch", frames_per_batch), ("n_envs", n_envs)):
            if int(value) < 1:
                raise ValueError(f"{name} must be a positive integer, got {value}")
        if int(meta_batch_size) < 1:
            raise ValueError(f"meta_batch_size must be a positive integer, got {meta_batch_size}")
        if estimator == "reinforce" and frames_per_batch < max_steps:
            raise ValueError(
                f"estimator='reinforce' collects frames_per_batch // max_steps complete episodes; "
                f"got frames_per_batch={frames_per_batch} < max_steps={max_steps}"
            )
        if estimator == "gae" and frames_per_batch < n_envs:
            raise ValueError(f"frames_per_batch={frames_per_batch} must be at least n_envs={n_envs}")

    def set_tasks(
        self, tasks: Sequence[Any] | None, obs_tables: Sequence[np.ndarray] | None, _check_spaces: bool = True
    ) -> None:
        """Set (or replace, e.g. after :meth:`load`) the task sources and their observation tables.

        :param tasks: objects with ``.sample() -> TabularModel``; a bare :class:`TabularModel` is wrapped
            in :class:`FixedModelSource`.
        :param obs_tables: one (S_i, obs_dim) array per task.
        """
        if tasks is None or obs_tables is None:
            raise ValueError("tasks and obs_tables must both be given")
        tasks = [FixedModelSource(t) if isinstance(t, TabularModel) else t for t in tasks]
        tables = [np.asarray(o, dtype=np.float32) for o in obs_tables]
        if len(tasks) == 0 or len(tasks) != len(tables):
            raise ValueError(
                f"need one obs_table per task and at least one task; got {len(tasks)} tasks, {len(tables)} tables"
            )
        for i, (task, table) in enumerate(zip(tasks, tables, strict=True)):
            if not callable(getattr(task, "sample", None)):
                raise TypeError(f"task {i} ({type(task).__name__}) has no .sample() -> TabularModel")
            if table.ndim != 2 or table.shape[1] != tables[0].shape[1]:
                raise ValueError(f"obs_tables must be (S_i, obs_dim) with one obs_dim; table {i} has shape {table.shape}")
        if _check_spaces and getattr(self, "observation_space", None) is not None:
            if tables[0].shape[1:] != self.observation_space.shape:
                raise ValueError(f"obs_dim {tables[0].shape[1]} does not match the policy's {self.observation_space.shape}")
        self.tasks, self.obs_tables = tasks, tables
        self._obs_tensors: dict[int, th.Tensor] = {}

    def _setup_model(self) -> None:
        if not isinstance(self.action_space, spaces.Discrete):
            raise ValueError(f"MAML over tabular models needs a Discrete action space, got {self.action_space}")
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs
        )
        self.policy = self.policy.to(self.device)
        if not isinstance(self.policy, ActorCriticPolicy):
            raise TypeError(f"MAML needs an ActorCriticPolicy, got {type(self.policy).__name__}")
        self._heads = Heads(self.policy)
        self._mix_cache: dict[tuple[Any, ...], Any] = {}  # DiCE decay matrices (see _past_logprob_sum)
        self._layers: Layers | None = None
        self._layers_of: ActorCriticPolicy | None = None
        self._rng = np.random.default_rng(self.seed)
        self._obs_tensors = {}
        self._score_baseline = 0.0  # any constant independent of D_in keeps Eq. (10) unbiased
        if self.ep_info_buffer is None:
            self.ep_info_buffer = deque(maxlen=self._stats_window_size)
            self.ep_success_buffer = deque(maxlen=self._stats_window_size)
        self._ep_out_buffer: deque[float] = deque(maxlen=self._stats_window_size)

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "tasks",
            "obs_tables",
            "_heads",
            "_rng",
            "_obs_tensors",
            "_mix_cache",
            "_layers",
            "_layers_of",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []

    # ------------------------------------------------------------------ meta-batches
    def _sample_task_indices(self) -> np.ndarray:
        assert self.tasks is not None
        n = len(self.tasks)
        return self._rng.choice(n, size=self.meta_batch_size, replace=n < self.meta_batch_size)

    def _draw(
        self, models: Sequence[TabularModel] | None, task_indices: Sequence[int] | None
    ) -> list[tuple[int, TabularModel]]:
        if self.tasks is None or self.obs_tables is None:
            raise ValueError("no tasks set: pass tasks and obs_tables to MAML(...) or call set_tasks() after load()")
        if models is None:
            idx = self._sample_task_indices() if task_indices is None else np.asarray(task_indices)
            return [(int(i), self.tasks[int(i)].sample()) for i in idx]
        idx = np.arange(len(models)) % len(self.tasks) if task_indices is None else np.asarray(task_indices)
        if len(idx) != len(models):
            raise ValueError(f"got {len(models)} models but {len(idx)} task indices")
        return [(int(i), m) for i, m in zip(idx, models, strict=True)]

    def meta_gradient(
        self,
        models: Sequence[TabularModel] | None = None,
        task_indices: Sequence[int] | None = None,
        first_order: bool | None = None,
    ) -> th.Tensor:
        """One stochastic meta-gradient (Eq. 10, ascent direction), averaged over a meta-batch.

        :param models: worlds to act in (default: one draw from each sampled task source).
        :param task_indices: which obs_table each model uses (default ``0, 1, ...`` modulo the tasks).
        :param first_order: override the instance's ``first_order``.
        :return: flat vector over ``self.policy.parameters()`` (value-loss and optimiser untouched).
        """
        fo = self.first_order if first_order is None else bool(first_order)
        drawn = self._draw(models, task_indices)
        objective = _tensor_sum([self._task_terms(i, m, fo)["objective"] for i, m in drawn]) / len(drawn)
        params = list(self.policy.parameters())
        grads = th.autograd.grad(objective, params, allow_unused=True)
        return th.cat([(th.zeros_like(p) if g is None else g).reshape(-1) for p, g in zip(params, grads, strict=True)])

    # ------------------------------------------------------------------ training
    def train(self) -> dict[str, Any]:
        """One meta-iteration of Algorithm 1: inner loop over a meta-batch, then the Adam outer step."""
        self.policy.set_training_mode(True)
        lr = self.lr_schedule(self._current_progress_remaining)
        update_learning_rate(self.policy.optimizer, lr)
        drawn = self._draw(None, None)
        terms = [self._task_terms(i, m, self.first_order) for i, m in drawn]
        objective = _tensor_sum([t["objective"] for t in terms]) / len(terms)
        value_loss = _tensor_sum([t["value_loss"] for t in terms]) / len(terms)
        loss = -objective + self.vf_coef * value_loss  # Eq. (10) ascent with Adam at β
        self.policy.optimizer.zero_grad()
        loss.backward()
        grad_norm = th.sqrt(sum(((p.grad**2).sum() for p in self.policy.parameters() if p.grad is not None), th.zeros(())))
        if self.max_grad_norm is not None:
            th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
        self.policy.optimizer.step()
        self._n_updates += 1
        frames = sum(t["frames"] for t in terms)
        self.num_timesteps += frames
        for t in terms:
            self.ep_info_buffer.extend({"r": float(r), "in": True} for r in t["returns_in"])  # type: ignore[union-attr]
            self._ep_out_buffer.extend(float(r) for r in t["returns_out"])
        stats = {
            "meta/surrogate": float(objective.detach()),
            "meta/value_loss": float(value_loss.detach()),
            "meta/grad_norm": float(grad_norm),
            "meta/inner_grad_norm": float(np.mean([t["inner_grad_norm"] for t in terms])),
            "meta/entropy": float(np.mean([t["entropy_in"] for t in terms])),
            "meta/reward_per_frame_in": float(np.mean([t["reward_in"] for t in terms])),
            "meta/reward_per_frame_out": float(np.mean([t["reward_out"] for t in terms])),
            "meta/inner_kl": float(np.mean([t["inner_kl"] for t in terms])),
            "meta/learning_rate": lr,
            "meta/n_updates": self._n_updates,
        }
        gains = [t["inner_gain"] for t in terms if not np.isnan(t["inner_gain"])]
        if gains:
            stats["meta/inner_return_gain"] = float(np.mean(gains))
        if self.estimator == "reinforce":
            stats["meta/discounted_return_out"] = float(np.mean([t["j_out"] for t in terms]))
        for key, value in stats.items():
            self.logger.record(key, value)
        return stats

    def learn(
        self: SelfMAML,
        n_iterations: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "MAML",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfMAML:
        """Run ``n_iterations`` meta-iterations of Algorithm 1.

        :param n_iterations: number of meta-iterations (Table 1: 300).
        :param callback: SB3 callback(s); ``on_step`` is called once per meta-iteration (return False to stop).
        :param log_interval: meta-iterations between log dumps (0: never).
        :param tb_log_name: tensorboard run name.
        :param reset_num_timesteps: reset the frame counter.
        :param progress_bar: show a tqdm bar over meta-iterations.
        :return: self
        """
        if self.tasks is None:
            raise ValueError("no tasks set: pass tasks and obs_tables to MAML(...) or call set_tasks() after load()")
        n_iterations = int(n_iterations)
        self.start_time = time.time_ns()
        if self.ep_info_buffer is None or reset_num_timesteps:
            self.ep_info_buffer = deque(maxlen=self._stats_window_size)
            self.ep_success_buffer = deque(maxlen=self._stats_window_size)
            self._ep_out_buffer = deque(maxlen=self._stats_window_size)
        if reset_num_timesteps:
            self.num_timesteps = 0
        self._num_timesteps_at_start = self.num_timesteps
        self._total_timesteps = n_iterations
        if not self._custom_logger:
            self._logger = utils.configure_logger(self.verbose, self.tensorboard_log, tb_log_name, reset_num_timesteps)
        cb: BaseCallback = self._init_callback(callback, progress_bar=False)
        pbar = None
        if progress_bar:
            from tqdm.auto import tqdm

            pbar = tqdm(total=n_iterations, desc="meta-iterations")
        cb.on_training_start(locals(), globals())
        iteration = 0
        try:
            while iteration < n_iterations:
                self._current_progress_remaining = 1.0 - iteration / n_iterations
                cb.on_rollout_start()
                self.train()
                iteration += 1
                cb.update_locals(locals())
                keep_going = cb.on_step()
                cb.on_rollout_end()
                if pbar is not None:
                    pbar.update(1)
                every = max(1, n_iterations // 10)  # the first iteration gives the first ETA, then about every 10%
                if self.verbose >= 1 and (iteration == 1 or iteration % every == 0 or iteration == n_iterations):
                    elapsed = (time.time_ns() - self.start_time) / 1e9
                    eta = elapsed / iteration * (n_iterations - iteration)
                    print(
                        f"MAML meta-iteration {iteration}/{n_iterations}  {elapsed:.1f} s elapsed  ETA {eta:.1f} s", flush=True
                    )
                if log_interval and iteration % log_interval == 0:
                    self.dump_logs(iteration)
                if not keep_going:
                    break
        finally:
            if pbar is not None:
                pbar.close()
        cb.on_training_end()
        return self

    def dump_logs(self, iteration: int = 0) -> None:
        """Write the log (SB3 layout: ``meta/`` for the algorithm, ``time/`` for throughput).

        ``meta/surrogate`` is the value of the outer surrogate (not a return); ``meta/ep_rew_mean_in`` and
        ``_out`` average the undiscounted returns of episodes that ended inside a batch (with truncated
        ``"gae"`` batches these favour short episodes); ``meta/reward_per_frame_*`` is unbiased.

        :param iteration: current meta-iteration.
        """
        elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        self.logger.record("meta/iterations", iteration, exclude="tensorboard")
        if self.ep_info_buffer:
            self.logger.record("meta/ep_rew_mean_in", safe_mean([e["r"] for e in self.ep_info_buffer]))
        if self._ep_out_buffer:
            self.logger.record("meta/ep_rew_mean_out", safe_mean(list(self._ep_out_buffer)))
        self.logger.record("time/fps", int((self.num_timesteps - self._num_timesteps_at_start) / elapsed))
        self.logger.record("time/time_elapsed", int(elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(step=self.num_timesteps)

    # ------------------------------------------------------------------ hand-off to SB3
    def load_into_ppo(self, ppo_model: BaseAlgorithm) -> BaseAlgorithm:
        """Copy the meta-policy into an SB3 ``PPO`` built with the same ``policy_kwargs``.

        Equivalent to ``ppo.policy.load_state_dict(maml.policy.state_dict())``; the optimiser of PPO is
        left fresh.

        :param ppo_model: e.g. ``PPO("MlpPolicy", env, policy_kwargs=default_policy_kwargs())``.
        :return: ``ppo_model``
        """
        if type(ppo_model.policy) is not type(self.policy):
            raise TypeError(f"PPO policy is {type(ppo_model.policy).__name__}, MAML's is {type(self.policy).__name__}")
        mine, theirs = self.policy.state_dict(), ppo_model.policy.state_dict()
        bad = [k for k in mine if k not in theirs or theirs[k].shape != mine[k].shape]
        if bad or set(theirs) != set(mine):
            raise ValueError(
                f"PPO policy does not match MAML's (build it with policy_kwargs={self.policy_kwargs}); mismatched: {bad[:5]}"
            )
        ppo_model.policy.load_state_dict(mine)
        return ppo_model
