"""Causal and naive pretrained PPO (paper Algorithm 2), and the model sources every meta-learner uses.

Algorithm 2 (Causal-pretrained-PPO): for each source task, observational data ``D_obs`` are turned
into an approximate environment — a posterior over interventional models inside the Manski bounds
(Eqs. 5–8), the counterfactual bootstrap — and PPO learns in experimental trajectories ``D̂_exp``
collected in models drawn from it.  Here the source tasks are stepped together in one
:class:`~cfb_sb3.vec_env.PosteriorVecEnv`: every copy draws a task and a fresh model ``M̂_i`` at each
episode reset, so the PPO objective averages over tasks and draws (Eq. 4).  The *naive* variant
(Pretrained-PPO in the paper's figures) learns in the plug-in observational model instead
(:class:`~cfb_sb3.posterior.NaiveModel`), which is what inherits the demonstrator's confounding bias.

:func:`build_sources` compiles a family's source tasks, samples the demonstrations and builds the
samplers (or naive models); :func:`compile_task` caches compilations per process.  The returned
:class:`~stable_baselines3.PPO` model's policy is a meta-initialisation that
:func:`cfb_sb3.adaptation.adapt` accepts as it is.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from cfb_sb3.cmdp import TabularCMDP, TabularModel
from cfb_sb3.curves import LearningCurveCallback
from cfb_sb3.curves import check_positive as _check_positive
from cfb_sb3.policies import TABLE2_POLICY_KWARGS, TABLE2_PPO_KWARGS
from cfb_sb3.row_draws import FixedRows
from cfb_sb3.tasks import compile_task, successor_support

__all__ = [
    "FixedModelSampler",
    "build_sources",
    "compile_task",
    "pretrain_ppo",
    "successor_support",
]

_VARIANTS = ("causal", "naive", "oracle", "causal_mean")
_BOUNDS = ("manski", "weak")


# ---------------------------------------------------------------------- model sources
class FixedModelSampler:
    """A sampler that always returns the same :class:`~cfb_sb3.cmdp.TabularModel` (e.g. the truth).

    :param model: the model to return from :meth:`sample`.
    """

    def __init__(self, model: TabularModel) -> None:
        if not isinstance(model, TabularModel):
            raise ValueError(f"model must be a TabularModel, got {type(model).__name__}")
        self.model = model

    @property
    def n_states(self) -> int:
        return self.model.n_states

    @property
    def n_actions(self) -> int:
        return self.model.n_actions

    def sample(self, rng: np.random.Generator | None = None) -> TabularModel:
        """The fixed model."""
        return self.model

    def lazy_rows(self) -> FixedRows:
        """The fixed model's rows behind the lazy-draw interface (``PosteriorVecEnv(lazy=True)``)."""
        return FixedRows.from_model(self.model)


def _sub_seed(seed: int, *keys: int) -> int:
    return int(np.random.SeedSequence([int(seed), *keys]).generate_state(1)[0])


def build_sources(
    env_id: str,
    *,
    variant: str = "causal",
    n_episodes: int = 2000,
    seed: int = 0,
    confounding: str = "strong",
    bounds: str = "manski",
    alpha: float = 0.0,
    beta: float = 0.0,
    reward_model: str = "potential",
    known_terminal: bool = True,
    tasks: Sequence[int] | None = None,
    max_steps: int | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
) -> tuple[list[Any], list[np.ndarray]]:
    """Model sources (one per source-domain task) and their observation tables, for Algorithms 1–3.

    For each source task: compile it (cached), draw ``n_episodes`` demonstrations of the wind-sensing
    demonstrator (:func:`cfb_sb3.data.sample_demonstrations`), and build

    * ``variant="causal"``: the identified set (:func:`~cfb_sb3.identification.manski_bounds`, or
      :func:`~cfb_sb3.identification.weak_confounding_bounds` with ``bounds="weak"``) with the map's
      local support (``env.unwrapped.successor_support()``), and a
      :class:`~cfb_sb3.posterior.PosteriorSampler` over it;
    * ``variant="naive"``: the plug-in :class:`~cfb_sb3.posterior.NaiveModel` (its ``sample()`` is itself);
    * ``variant="oracle"``: the *true* interventional model of each source task (a
      :class:`FixedModelSampler`; no demonstrations): the ceiling of a learner that could intervene in the
      source tasks, against which the bootstrap is measured;
    * ``variant="causal_mean"``: the posterior *mean* model of the causal variant's identified set, one fixed
      world per task (a :class:`FixedModelSampler`; no draws). Not the paper's method: the ablation of
      ``results/pretrain-ablation`` (the draws' noise removed, the identified set's centre kept).

    :param env_id: a registered Windy MiniGrid id.
    :param variant: ``"causal"``, ``"naive"``, ``"oracle"`` or ``"causal_mean"``.
    :param n_episodes: demonstrations per source task (2,000 by default).
    :param seed: master seed; the data and sampler of task ``i`` use seeds derived from ``(seed, i)``.
    :param confounding: the env's wind level, ``"strong"`` or ``"weak"``.
    :param bounds: ``"manski"`` (Eqs. 5–8) or ``"weak"`` (Eqs. 13–14, needs ``alpha``/``beta``).
    :param alpha: weak-confounding constant α.
    :param beta: weak-confounding constant β.
    :param reward_model: ``"potential"`` (default: landing reward ``g(s, s')``, unseen pairs from the
        potential fit ``c + Φ(s') − Φ(s)`` with landing rewards, :mod:`cfb_sb3.reward_fit`), ``"transition"``
        (observed pairs only, ``U[a, b]`` elsewhere) or ``"manski"`` (Eqs. 7–8).
    :param known_terminal: tell the bounds which states are terminal from the map (lava and goal cells
        are visible to the learner), not only those the data ended in.
    :param tasks: the source task indices (default: all of the family's source tasks).
    :param max_steps: episode limit of the demonstrations (default: the env's, 512).
    :param env_kwargs: further env constructor arguments of the source tasks (e.g. ``passage_cost``);
        not ``confounding``, ``max_steps``, ``task`` or ``domain``, which have their own arguments.
    :return: ``(sources, obs_tables)``, lists aligned by task.
    """
    from cfb_sb3.data import sample_demonstrations
    from cfb_sb3.identification import manski_bounds, weak_confounding_bounds
    from cfb_sb3.posterior import NaiveModel, PosteriorSampler

    if variant not in _VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; expected one of {list(_VARIANTS)}")
    if bounds not in _BOUNDS:
        raise ValueError(f"unknown bounds {bounds!r}; expected one of {list(_BOUNDS)}")
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, int | np.integer) or n_episodes < 1:
        raise ValueError(f"n_episodes must be a positive integer, got {n_episodes!r}")
    from cfb_sb3.identification import REWARD_MODELS

    if reward_model not in REWARD_MODELS:
        raise ValueError(f"unknown reward_model {reward_model!r}; expected one of {list(REWARD_MODELS)}")
    if bounds == "weak":
        for name, value in (("alpha", alpha), ("beta", beta)):
            if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value) or value < 0:
                raise ValueError(f"bounds='weak' needs {name} >= 0 (a finite number), got {value!r}")
    extra = dict(env_kwargs or {})
    clash = sorted(set(extra) & {"confounding", "max_steps", "task", "domain"})
    if clash:
        raise ValueError(f"env_kwargs may not set {clash}; use build_sources' own arguments")
    env_kwargs = {"confounding": confounding, **extra}
    if max_steps is not None:
        env_kwargs["max_steps"] = int(max_steps)
    if tasks is None:
        env = gym.make(env_id, domain="source", **env_kwargs)
        world: Any = env.unwrapped
        tasks = list(range(len(world.tasks)))
        env.close()
    sources: list[Any] = []
    obs_tables: list[np.ndarray] = []
    for i in tasks:
        if variant == "oracle":
            truth = compile_task(env_id, int(i), domain="source", **env_kwargs)
            sources.append(FixedModelSampler(TabularModel.from_cmdp(truth)))
            obs_tables.append(np.asarray(truth.obs_table, dtype=np.float32))
            continue
        cmdp = compile_task(env_id, int(i), domain="source", with_demonstrator=True, **env_kwargs)
        support = successor_support(env_id, int(i), domain="source", **env_kwargs)
        data = _demonstrations(
            sample_demonstrations, cmdp, env_id, int(i), confounding, int(n_episodes), _sub_seed(seed, i, 0), extra
        )
        terminal = cmdp.terminal if known_terminal else None
        low, high = cmdp.reward_range if cmdp.reward_range is not None else (-1.0, 1.0)
        reward_range = (float(low), float(high))
        if variant == "naive":
            sources.append(NaiveModel.from_dataset(data, cmdp.n_states, cmdp.n_actions, reward_range, terminal=terminal))
        else:
            if bounds == "manski":
                ident = manski_bounds(
                    data,
                    cmdp.n_states,
                    cmdp.n_actions,
                    reward_range,
                    support=support,
                    reward_model=reward_model,
                    terminal=terminal,
                )
            else:
                ident = weak_confounding_bounds(
                    data,
                    cmdp.n_states,
                    cmdp.n_actions,
                    reward_range,
                    alpha=alpha,
                    beta=beta,
                    support=support,
                    reward_model=reward_model,
                    terminal=terminal,
                )
            sampler = PosteriorSampler(ident, seed=_sub_seed(seed, i, 1))
            sources.append(FixedModelSampler(sampler.mean_model()) if variant == "causal_mean" else sampler)
        obs_tables.append(np.asarray(cmdp.obs_table, dtype=np.float32))
    return sources, obs_tables


_DATA_CACHE: dict[tuple[Any, ...], Any] = {}


def _demonstrations(
    sampler, cmdp: TabularCMDP, env_id: str, task: int, confounding: str, n_episodes: int, seed: int, extra: dict[str, Any]
):
    """Demonstrations of one compiled task, cached per process (datasets are not mutated downstream)."""
    key = (env_id, task, confounding, int(cmdp.horizon), n_episodes, seed, tuple(sorted(extra.items())))
    if key not in _DATA_CACHE:
        if len(_DATA_CACHE) >= 32:
            _DATA_CACHE.pop(next(iter(_DATA_CACHE)))
        _DATA_CACHE[key] = sampler(cmdp, n_episodes, seed, task=task, env_id=env_id, confounding=confounding)
    return _DATA_CACHE[key]


# ---------------------------------------------------------------------- Algorithm 2
def pretrain_ppo(
    sources: Any,
    obs_tables: np.ndarray | Sequence[np.ndarray],
    *,
    n_iterations: int = 300,
    max_steps: int = 512,
    seed: int = 0,
    n_envs: int = 1,
    n_steps: int = 512,
    policy_kwargs: Mapping[str, Any] | None = None,
    ppo_kwargs: Mapping[str, Any] | None = None,
    task_weights: Sequence[float] | None = None,
    success: Sequence[np.ndarray | None] | None = None,
    resample: str | int = "reset",
    callback: BaseCallback | list[BaseCallback] | None = None,
    torch_threads: int | None = 1,
    progress_bar: bool = False,
    verbose: int = 0,
    return_curve: bool = False,
    lazy: bool = False,
) -> PPO | tuple[PPO, pd.DataFrame]:
    """Pretrain SB3 PPO across source tasks in models drawn per episode (Algorithm 2).

    ``n_iterations`` PPO iterations of ``n_steps * n_envs`` frames (Table 2: 300 × 512) in a
    :class:`~cfb_sb3.vec_env.PosteriorVecEnv` over ``sources``: each episode draws a task (uniformly,
    or by ``task_weights``) and a model from its source.  PPO hyperparameters default to Table 2
    (:data:`~cfb_sb3.policies.TABLE2_PPO_KWARGS`), the architecture to Table 2's [32, 32, 32] Tanh MLPs.

    :param sources: one source or a list, one per task: a :class:`~cfb_sb3.posterior.PosteriorSampler`
        (causal), a :class:`~cfb_sb3.posterior.NaiveModel` (naive), any object with
        ``sample() -> TabularModel``, or a plain :class:`~cfb_sb3.cmdp.TabularModel` (used as it is).
    :param obs_tables: one (S_task, obs_dim) observation table per source.
    :param n_iterations: PPO iterations (meta-iterations of Table 2).
    :param max_steps: episode time limit in the drawn models (Table 2: 512).
    :param seed: seed of SB3 (python, numpy, torch) and of the env's random stream.
    :param n_envs: parallel copies, each with its own drawn model.
    :param n_steps: frames per iteration and copy.
    :param policy_kwargs: the architecture (default :data:`~cfb_sb3.policies.TABLE2_POLICY_KWARGS`).
    :param ppo_kwargs: overrides of the PPO hyperparameters (not ``n_steps``).
    :param task_weights: task probabilities (default uniform).
    :param success: optional success mask per task, for ``info["is_success"]``.
    :param resample: when copies redraw their model: ``"reset"`` (every episode, Algorithm 2), ``"never"``
        or every ``k`` resets.
    :param callback: extra SB3 callback(s).
    :param torch_threads: torch CPU threads during training (restored afterwards).
    :param progress_bar: SB3's progress bar.
    :param verbose: SB3 verbosity.
    :param return_curve: also return the pretraining curve (as :func:`cfb_sb3.adaptation.adapt`'s).
    :param lazy: draw each world's rows when its episode first needs them
        (``PosteriorVecEnv(lazy=True)``: the same distribution of worlds, another random stream, so a run differs
        from the default's; much cheaper per episode when episodes are short or worlds are large).
    :return: the trained :class:`~stable_baselines3.PPO` (and the curve).
    """
    from cfb_sb3.vec_env import PosteriorVecEnv

    n_iterations = _check_positive("n_iterations", n_iterations)
    n_steps = _check_positive("n_steps", n_steps)
    n_envs = _check_positive("n_envs", n_envs)
    source_list = list(sources) if isinstance(sources, list | tuple) else [sources]
    source_list = [
        FixedModelSampler(s) if isinstance(s, TabularModel) and not hasattr(s, "sample") else s for s in source_list
    ]
    kwargs = dict(ppo_kwargs or {})
    for key in ("n_steps", "seed", "policy_kwargs", "env", "policy"):
        if key in kwargs:
            raise ValueError(f"ppo_kwargs may not set {key!r} (got {kwargs[key]!r}); use pretrain_ppo's own argument")
    old_threads = th.get_num_threads()
    if torch_threads is not None:
        th.set_num_threads(_check_positive("torch_threads", torch_threads))
    try:
        env = PosteriorVecEnv(
            source_list,
            n_envs,
            obs_tables=obs_tables,
            max_steps=max_steps,
            resample=resample,
            seed=seed,
            task_weights=task_weights,
            success=success,
            lazy=lazy,
        )
        pk = dict(TABLE2_POLICY_KWARGS if policy_kwargs is None else policy_kwargs)
        model = PPO(
            "MlpPolicy",
            env,
            seed=seed,
            policy_kwargs=pk,
            verbose=verbose,
            device="cpu",
            **{**TABLE2_PPO_KWARGS, **kwargs, "n_steps": n_steps},
        )
        recorder = LearningCurveCallback(dict(method="pretrain", env_id="", task=-1, seed=int(seed)))
        extra = [] if callback is None else (list(callback) if isinstance(callback, list | tuple) else [callback])
        model.learn(n_iterations * n_steps * n_envs, callback=CallbackList([recorder, *extra]), progress_bar=progress_bar)
    finally:
        th.set_num_threads(old_threads)
    return (model, recorder.to_dataframe()) if return_curve else model
