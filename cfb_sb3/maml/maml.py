"""Causal-MAML (paper §3.2, Algorithm 1) as a Stable-Baselines3 algorithm over tabular task models.

The learner never touches the true world: each meta-iteration draws a world ``M̂_i`` from every
task's sampler (a counterfactual-bootstrap posterior, the naive plug-in model, or a fixed model),
collects ``D_exp,in`` with ``π_θ``, takes one SGD policy-gradient step (Eq. 9) to ``θ_i``, collects
``D_exp,out`` with ``π_θi`` and moves ``θ`` with Adam along the meta-gradient (Eq. 10), whose
Hessian (Eq. 11) carries the score-function product ``∇log π ∇log πᵀ``.

Second-order terms are obtained by automatic differentiation of a DiCE ("magic box",
Foerster et al. 2018; Farquhar et al. 2019) inner surrogate through ``torch.func.functional_call`` (with
``fast=True``, the default, through the same layers called as functions on the parameter dict: the same
operations, without ``functional_call``'s module reparametrisation):

    L_in(θ) = 1/N Σ_τ Σ_t [□(Λ_t) − □(Λ_t − log π_t)] · W_t,    □(x) = exp(x − ⊥x),
    Λ_t = Σ_{t' ≤ t} λ^{t−t'} log π(x_t' | s_t'; θ)

Its value is 0, its gradient is ``1/N Σ_τ Σ_t ∇log π_t · W_t`` (Eq. 9 when ``W_t`` is the discounted
reward-to-go ``Σ_{t'≥t} γ^{t'} r_t'``) and, for ``λ = 1``, its Hessian is
``1/N Σ_τ Σ_t γ^t r_t (Σ_{t'≤t} ∇² log π_t' + ∇Λ_t ∇Λ_tᵀ)``: Eq. (11) in its causal form (each reward
scored only by the actions before it; same expectation, the exact ``∇² J``, lower variance).
Differentiating the outer surrogate at ``θ_i = θ + α ∇L_in(θ)`` with respect to ``θ`` then gives
``(I + α ∇̂² J) ∇̂ J(θ_i)``, the first term of Eq. (10).

A note on Eq. (10)'s second term ``Ĵ(θ_i) Σ_{D_in} ∇log π``: it is the score of ``D_in``'s own
distribution, and in expectation it equals ``α E[∇Λ ∇Aᵀ] ∇J(θ_i)`` (``A = Σ_t log π_t W_t``) -- the same
score-product part of the Hessian that Eq. (11) already contains, so using both counts that part twice.
The unbiased pairs are (a) Eq. (11)'s Hessian without the score term (``outer_score=False``, the default,
checked against the exact meta-gradient in ``tests/test_maml.py``) and (b) the score term with only the
``Σ ∇² log π · W`` part of the Hessian (``outer_score=True``; the score term uses ``Ĵ(θ_i) − b`` with ``b`` a
running mean of earlier ``Ĵ``, independent of ``D_in``).  (b) is unbiased in theory but its variance grows
with the batch size (``Σ`` over all of ``D_in``): on the 3-state test CMDP 100 batches of 2,000 episodes
left a 50% standard error, against 0.8% for (a).

Estimators (``estimator=``):

* ``"reinforce"`` -- exact Eqs. (9)-(11): complete episodes (``frames_per_batch // max_steps`` of them,
  time limit ``max_steps``), ``W_t`` the discounted reward-to-go from the episode start, ``λ = 1``.
  Consistent, not unbiased at a finite batch: the inner step is taken on the batch's own estimate, so the
  expected meta-gradient differs from the exact one by a bias that shrinks with the trajectories per task
  ``D`` (measured on a 3-state world: 0.42·‖∇F‖ at ``D = 1``, squared bias ~ D^-1.4; ``docs/theory.md``).
  The exactness test checks it against the tabular core's autograd meta-gradient at ``D = 2,000``.
* ``"gae"`` (default, for long-horizon grids with truncated batches) -- ``n_envs`` rows of
  ``frames_per_batch // n_envs`` frames with resets, ``W_t`` the GAE(γ, λ) advantage from the value
  head (bootstrapped at truncation), per-frame mean instead of per-episode sum (as in SB3's PPO/A2C),
  no ``γ^t`` factor, and Loaded-DiCE discounting ``λ = dice_lambda`` (default ``gae_lambda``) of the
  past log-probabilities in the score product.  Biased like every actor-critic estimator, far lower
  variance.  The value head is trained in the outer step with ``vf_coef`` on both batches.
"""

from __future__ import annotations

import functools
import itertools
import operator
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
from torch.func import functional_call

from cfb_sb3.core.cmdp import TabularModel, evaluate_policy
from cfb_sb3.core.sources import FixedModelSource
from cfb_sb3.maml.heads import Heads, Layers, direct_forward, mlp_layers
from cfb_sb3.maml.rollout import TabularBatch, TabularSampler, collect_episodes, collect_segments, collect_segments_numpy

__all__ = ["MAML", "FixedModelSource", "default_policy_kwargs"]

SelfMAML = TypeVar("SelfMAML", bound="MAML")


def default_policy_kwargs() -> dict[str, Any]:
    """Table 1's actor-critic: actor and value MLPs [32, 32, 32], Tanh.

    ``PPO("MlpPolicy", env, policy_kwargs=default_policy_kwargs())`` builds the same network, so a MAML
    policy loads into it unchanged (:meth:`MAML.load_into_ppo`).
    """
    return {"net_arch": {"pi": [32, 32, 32], "vf": [32, 32, 32]}, "activation_fn": nn.Tanh}


def _n_episodes(batch: TabularBatch) -> int:
    """Episodes (complete or cut by the batch) in a batch: the ``N`` of Eq. (9)."""
    ep = np.where(batch.valid, batch.episode, -1)
    return int(max((ep.max(1) + 1).sum(), 1))


def _tensor_sum(tensors: Sequence[th.Tensor]) -> th.Tensor:
    """``t_0 + t_1 + ...`` in order (Python's ``sum`` without its int start, so the type is a tensor)."""
    return functools.reduce(operator.add, tensors)


def _gae_rows(delta: np.ndarray, cont: np.ndarray, gamma_lambda: float) -> np.ndarray:
    """GAE(γ, λ) advantages ``A_t = δ_t + γλ·c_t·A_{t+1}`` row by row in Python floats.

    The same IEEE operations in the same order as the vectorised reference loop in :meth:`MAML._weights`
    (``δ + ((γλ · c) · A)``), hence the same bits, without a numpy call per frame.
    """
    out = []
    for d_row, c_row in zip(delta.tolist(), cont.tolist(), strict=True):
        acc = 0.0
        row = [0.0] * len(d_row)
        for t in range(len(d_row) - 1, -1, -1):
            acc = d_row[t] + gamma_lambda * c_row[t] * acc
            row[t] = acc
        out.append(row)
    return np.array(out, dtype=np.float64).reshape(delta.shape)


def _episode_blocks(decay: th.Tensor, episode: np.ndarray) -> th.Tensor:
    """``decay`` where frames ``s, t`` of a row belong to the same episode, +0 elsewhere, shape (n, L, L).

    Episodes of a row are contiguous runs of one counter value (a counter that never decreases), so the mask of
    equal counters is a block diagonal: copying the blocks is the masked product at a fraction of its cost.
    """
    if (np.diff(episode, axis=1) < 0).any():  # not runs: the plain mask
        same = th.as_tensor(episode, device=decay.device)
        return decay * (same[:, :, None] == same[:, None, :])
    out = th.zeros_like(decay)
    L = episode.shape[1]
    for i, row in enumerate(episode):
        edges = [0, *(np.flatnonzero(np.diff(row)) + 1).tolist(), L]
        for a, b in itertools.pairwise(edges):
            out[i, a:b, a:b] = decay[i, a:b, a:b]
    return out


def _magic_box(x: th.Tensor) -> th.Tensor:
    """DiCE's □(x) = exp(x − ⊥x): value 1, derivatives those of exp(x)."""
    return th.exp(x - x.detach())


class MAML(BaseAlgorithm):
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
        without the score product (see the module note; ``"reinforce"`` only).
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

    # ------------------------------------------------------------------ networks
    def _params(self) -> dict[str, th.Tensor]:
        return {f"policy.{name}": p for name, p in self.policy.named_parameters()}

    def _forward(self, params: dict[str, th.Tensor], obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        if self.fast:
            if self._layers_of is not self.policy:  # the policy's layer list, found once per policy object
                self._layers, self._layers_of = mlp_layers(self.policy), self.policy
            if self._layers is not None:
                return direct_forward(self.policy, self._layers, params, obs)
        return functional_call(self._heads, params, (obs,))

    def _obs(self, task_index: int) -> th.Tensor:
        if task_index not in self._obs_tensors:
            assert self.obs_tables is not None
            self._obs_tensors[task_index] = th.as_tensor(self.obs_tables[task_index], device=self.device)
        return self._obs_tensors[task_index]

    def _tables(self, params: dict[str, th.Tensor], obs: th.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """Action-probability (S, X) and value (S,) tables of the policy at ``params`` (no gradient)."""
        with th.no_grad():
            logits, values = self._forward(params, obs)
            probs = th.softmax(logits.double(), -1)
        return probs.cpu().numpy(), values.double().cpu().numpy()

    def _evaluate(
        self, params: dict[str, th.Tensor], obs: th.Tensor, batch: TabularBatch
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Per-frame ``log π(x_t | s_t)``, entropy and value at ``params``, shape (n, L); zero on padding."""
        uniq, inv = np.unique(batch.states, return_inverse=True)
        logits, values = self._forward(params, obs[th.as_tensor(uniq, device=self.device)])
        logp = th.log_softmax(logits, -1)
        entropy = -(logp.exp() * logp).sum(-1)
        inv_t = th.as_tensor(inv.reshape(batch.states.shape), device=self.device)
        act = th.as_tensor(batch.actions, device=self.device)
        valid = th.as_tensor(batch.valid, device=self.device, dtype=logp.dtype)
        lp = logp[inv_t, act] * valid
        return lp, entropy[inv_t] * valid, values[inv_t] * valid

    # ------------------------------------------------------------------ data
    def _collect(self, sampler: TabularSampler, probs: np.ndarray) -> TabularBatch:
        if self.estimator == "reinforce":
            return collect_episodes(sampler, probs, self.frames_per_batch // self.max_steps, self.max_steps)
        collect = collect_segments if self.fast else collect_segments_numpy
        return collect(sampler, probs, self.n_envs, self.frames_per_batch // self.n_envs, self.max_steps)

    def _weights(self, batch: TabularBatch, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """``(W, value_targets, norm)``: the per-frame weights of the surrogates and their normaliser."""
        valid = batch.valid
        r = batch.rewards * valid
        n, L = r.shape
        if self.estimator == "reinforce":
            disc = self.gamma ** batch.step.astype(np.float64)
            weights = np.cumsum((disc * r)[:, ::-1], axis=1)[:, ::-1] * valid  # Σ_{t'≥t} γ^{t'} r_t'  (Eq. 9)
            targets = np.zeros_like(r)
            acc = np.zeros(n)
            for t in reversed(range(L)):
                acc = r[:, t] + self.gamma * acc
                targets[:, t] = acc
            return weights, targets * valid, float(n)
        v = values[batch.states]
        v_next = values[batch.next_states] * ~batch.terminated
        delta = batch.rewards + self.gamma * v_next - v
        cont = ~(batch.terminated | batch.truncated)
        if self.fast:
            adv = _gae_rows(delta, cont, self.gamma * self.gae_lambda)
        else:
            adv = np.zeros_like(delta)
            acc = np.zeros(n)
            for t in reversed(range(L)):
                acc = delta[:, t] + self.gamma * self.gae_lambda * cont[:, t] * acc
                adv[:, t] = acc
        targets = adv + v
        if self.normalize_advantage and adv.size > 1:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        return adv, targets, float(batch.n_frames)

    def _past_logprob_sum(self, lp: th.Tensor, batch: TabularBatch, lam: float) -> th.Tensor:
        """``Λ_t = Σ_{t'≤t, same episode} λ^{t−t'} log π_t'`` for every frame, shape (n, L)."""
        single_episode = bool((batch.episode == 0).all())
        if lam == 1.0 and single_episode:
            return th.cumsum(lp, dim=1)
        n, L = lp.shape
        key = (n, L, float(lam), lp.dtype, lp.device)
        if self.fast and key in self._mix_cache:
            # the cached (n, L, L) decay in lp's dtype on the same-episode blocks, +0 elsewhere: exactly the
            # reference's as_tensor(decay * same) below; the cache is read-only in the graph
            mix = self._mix_cache[key]
            if not single_episode:
                mix = _episode_blocks(mix, batch.episode)
            return th.einsum("es,est->et", lp, mix)
        t = np.arange(L)
        lag = t[None, :] - t[:, None]  # [t', t] -> t - t'
        decay = np.where(lag >= 0, float(lam) ** np.clip(lag, 0, None), 0.0)
        same = batch.episode[:, :, None] == batch.episode[:, None, :]
        mix = th.as_tensor(decay[None] * same, dtype=lp.dtype, device=lp.device)
        if self.fast:  # one entry: a gae batch's (n, L) is fixed, a reinforce batch's L varies
            self._mix_cache = {key: th.as_tensor(np.repeat(decay[None], n, axis=0), dtype=lp.dtype, device=lp.device)}
        return th.einsum("es,est->et", lp, mix)

    # ------------------------------------------------------------------ Eqs. (9)-(11)
    def _task_terms(self, task_index: int, model: TabularModel, first_order: bool) -> dict[str, Any]:
        """One task of Algorithm 1 (lines 6-10): the outer objective whose θ-gradient is Eq. (10)."""
        obs = self._obs(task_index)
        if model.n_states != obs.shape[0]:
            raise ValueError(f"task {task_index}: model has {model.n_states} states, obs_table {obs.shape[0]} rows")
        sampler = TabularSampler(model, self._rng)
        theta = self._params()
        names = list(theta)
        dt = next(iter(theta.values())).dtype

        # D_exp,in with π_θ  (Alg. 1 line 7)
        probs, values = self._tables(theta, obs)
        d_in = self._collect(sampler, probs)
        w_in, tgt_in, norm_in = self._weights(d_in, values)
        lp_in, ent_in, val_in = self._evaluate(theta, obs, d_in)
        w_in_t = th.as_tensor(w_in, dtype=dt, device=self.device)
        valid_in = th.as_tensor(d_in.valid, dtype=dt, device=self.device)
        if self.estimator == "gae" and self.inner_normalization == "episode":
            norm_in = float(_n_episodes(d_in))  # Eq. (9): 1/N Σ_τ Σ_t
        if first_order or self.outer_score:
            # gradient = Eq. (9); Hessian = Σ ∇² log π · W only (the score product comes from Eq. 10's score term)
            inner = (lp_in * w_in_t).sum() / norm_in
        else:
            lam = (
                self.dice_lambda
                if self.dice_lambda is not None
                else (1.0 if self.estimator == "reinforce" else self.gae_lambda)
            )
            big_lambda = self._past_logprob_sum(lp_in, d_in, float(lam))
            # gradient = Eq. (9); Hessian = Eq. (11) (causal form)
            inner = ((_magic_box(big_lambda) - _magic_box(big_lambda - lp_in)) * w_in_t * valid_in).sum() / norm_in
        if self.ent_coef:
            inner = inner + self.ent_coef * ent_in.sum() / valid_in.sum()
        grads = th.autograd.grad(inner, [theta[n] for n in names], create_graph=not first_order, allow_unused=True)
        # θ_i = θ + α ∇̂J(θ, D_in)  (Alg. 1 line 9, SGD ascent on Eq. 9)
        theta_i = {}
        for n, g in zip(names, grads, strict=True):
            if g is None:
                theta_i[n] = theta[n]
            else:
                theta_i[n] = theta[n] + self.inner_lr * (g.detach() if first_order else g)

        # D_exp,out with π_θi  (Alg. 1 line 10)
        probs_i, values_i = self._tables(theta_i, obs)
        # how far the inner step moved the policy on D_in's states: mean KL(π_θ || π_θi)
        kl_s = (probs * (np.log(np.maximum(probs, 1e-300)) - np.log(np.maximum(probs_i, 1e-300)))).sum(-1)
        inner_kl = float(kl_s[d_in.states][d_in.valid].mean()) if d_in.valid.any() else 0.0
        gain = float("nan")
        if self.exact_interval and self._n_updates % self.exact_interval == 0:
            world = (model.transition, model.reward, model.initial, self.max_steps, self.gamma)
            gain = evaluate_policy(probs_i, *world) - evaluate_policy(probs, *world)
        d_out = self._collect(sampler, probs_i)
        w_out, tgt_out, norm_out = self._weights(d_out, values_i)
        lp_out, ent_out, val_out = self._evaluate(theta_i, obs, d_out)
        w_out_t = th.as_tensor(w_out, dtype=dt, device=self.device)
        valid_out = th.as_tensor(d_out.valid, dtype=dt, device=self.device)
        # ∇_θ of this = (I + α ∇̂²J(θ, D_in)) ∇̂J(θ_i, D_out)  (Eq. 10, first term)
        objective = (lp_out * w_out_t).sum() / norm_out
        if self.ent_coef:
            objective = objective + self.ent_coef * ent_out.sum() / valid_out.sum()
        j_out = float(w_out[:, 0].mean()) if self.estimator == "reinforce" else float("nan")
        if self.outer_score and not first_order:
            # + Ĵ(θ_i, D_out) Σ_{τ∈D_in} Σ_t ∇ log π(x_t | s_t; θ)  (Eq. 10, second term)
            objective = objective + (j_out - self._score_baseline) * lp_in.sum()
            self._score_baseline = 0.9 * self._score_baseline + 0.1 * j_out

        value_loss = (
            ((val_in - th.as_tensor(tgt_in, dtype=dt, device=self.device)) ** 2).sum()
            + ((val_out - th.as_tensor(tgt_out, dtype=dt, device=self.device)) ** 2).sum()
        ) / (valid_in.sum() + valid_out.sum())
        return {
            "objective": objective,
            "value_loss": value_loss,
            "inner_grad_norm": float(th.sqrt(sum(((g.detach() ** 2).sum() for g in grads if g is not None), th.zeros(())))),
            "entropy_in": float(ent_in.detach().sum() / valid_in.sum()),
            "frames": d_in.n_frames + d_out.n_frames,
            "returns_in": d_in.episode_returns,
            "returns_out": d_out.episode_returns,
            "reward_in": float((d_in.rewards * d_in.valid).sum() / max(d_in.n_frames, 1)),
            "reward_out": float((d_out.rewards * d_out.valid).sum() / max(d_out.n_frames, 1)),
            "j_out": j_out,
            "inner_kl": inner_kl,
            "inner_gain": gain,
        }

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
