"""Causal and naive pretrained PPO (paper Algorithm 2).

Algorithm 2 (Causal-pretrained-PPO): for each source task, observational data ``D_obs`` are turned
into an approximate environment — a posterior over interventional models inside the Manski bounds
(Eqs. 5–8), the counterfactual bootstrap — and PPO learns in experimental trajectories ``D̂_exp``
collected in models drawn from it.  Here the source tasks are stepped together in one
:class:`~cfb_sb3.tabular_envs.posterior_vec_env.PosteriorVecEnv`: every copy draws a task and a fresh model ``M̂_i`` at each
episode reset, so the PPO objective averages over tasks and draws (Eq. 4).  The *naive* variant
(Pretrained-PPO in the paper's figures) learns in the plug-in observational model instead
(:class:`~cfb_sb3.posterior.sampler.NaiveModel`), which is what inherits the demonstrator's confounding bias.

The model sources come from :func:`cfb_sb3.posterior.sources.build_sources`.  The returned
:class:`~stable_baselines3.PPO` model's policy is a meta-initialisation that
:func:`cfb_sb3.common.adaptation.adapt` accepts as it is.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.core.sources import FixedModelSource
from cfb_sb3.common.curves import LearningCurveCallback
from cfb_sb3.common.curves import check_positive as _check_positive
from cfb_sb3.common.policies import TABLE2_POLICY_KWARGS, TABLE2_PPO_KWARGS

__all__ = ["pretrain_ppo"]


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
    :class:`~cfb_sb3.tabular_envs.posterior_vec_env.PosteriorVecEnv` over ``sources``: each episode draws a task (uniformly,
    or by ``task_weights``) and a model from its source.  PPO hyperparameters default to Table 2
    (:data:`~cfb_sb3.common.policies.TABLE2_PPO_KWARGS`), the architecture to Table 2's [32, 32, 32] Tanh MLPs.

    :param sources: one source or a list, one per task: a :class:`~cfb_sb3.posterior.sampler.PosteriorSampler`
        (causal), a :class:`~cfb_sb3.posterior.sampler.NaiveModel` (naive), any object with
        ``sample() -> TabularModel``, or a plain :class:`~cfb_sb3.core.cmdp.TabularModel` (used as it is).
    :param obs_tables: one (S_task, obs_dim) observation table per source.
    :param n_iterations: PPO iterations (meta-iterations of Table 2).
    :param max_steps: episode time limit in the drawn models (Table 2: 512).
    :param seed: seed of SB3 (python, numpy, torch) and of the env's random stream.
    :param n_envs: parallel copies, each with its own drawn model.
    :param n_steps: frames per iteration and copy.
    :param policy_kwargs: the architecture (default :data:`~cfb_sb3.common.policies.TABLE2_POLICY_KWARGS`).
    :param ppo_kwargs: overrides of the PPO hyperparameters (not ``n_steps``).
    :param task_weights: task probabilities (default uniform).
    :param success: optional success mask per task, for ``info["is_success"]``.
    :param resample: when copies redraw their model: ``"reset"`` (every episode, Algorithm 2), ``"never"``
        or every ``k`` resets.
    :param callback: extra SB3 callback(s).
    :param torch_threads: torch CPU threads during training (restored afterwards).
    :param progress_bar: SB3's progress bar.
    :param verbose: SB3 verbosity.
    :param return_curve: also return the pretraining curve (as :func:`cfb_sb3.common.adaptation.adapt`'s).
    :param lazy: draw each world's rows when its episode first needs them
        (``PosteriorVecEnv(lazy=True)``: the same distribution of worlds, another random stream, so a run differs
        from the default's; much cheaper per episode when episodes are short or worlds are large).
    :return: the trained :class:`~stable_baselines3.PPO` (and the curve).
    """
    from cfb_sb3.tabular_envs.posterior_vec_env import PosteriorVecEnv

    n_iterations = _check_positive("n_iterations", n_iterations)
    n_steps = _check_positive("n_steps", n_steps)
    n_envs = _check_positive("n_envs", n_envs)
    source_list = list(sources) if isinstance(sources, list | tuple) else [sources]
    source_list = [FixedModelSource(s) if isinstance(s, TabularModel) and not hasattr(s, "sample") else s for s in source_list]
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
