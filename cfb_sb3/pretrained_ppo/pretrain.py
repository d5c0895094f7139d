"""Causal and naive pretrained PPO (paper Algorithm 2), the functional form of :class:`PretrainedPPO`.

:func:`pretrain_ppo` builds a :class:`~cfb_sb3.pretrained_ppo.algorithm.PretrainedPPO` over the model sources of
:func:`cfb_sb3.posterior.sources.build_sources`, runs its :meth:`~cfb_sb3.pretrained_ppo.algorithm.PretrainedPPO.learn`
and returns it (a :class:`~stable_baselines3.PPO`): with ``draw="task"`` (the default) Algorithm 2 as the paper
writes it, a fresh world per task and update; with ``draw="episode"`` the earlier reading, a world per episode and
one update per iteration (see :mod:`cfb_sb3.pretrained_ppo.algorithm`).  The returned model's policy is a
meta-initialisation that :func:`cfb_sb3.common.adaptation.adapt` accepts as it is.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from cfb_sb3.common.curves import LearningCurveCallback
from cfb_sb3.common.curves import check_positive as _check_positive
from cfb_sb3.core.sources import SourcesLike
from cfb_sb3.pretrained_ppo.algorithm import PretrainedPPO

__all__ = ["pretrain_ppo"]


# ---------------------------------------------------------------------- Algorithm 2
def pretrain_ppo(
    sources: SourcesLike,
    obs_tables: np.ndarray | Sequence[np.ndarray],
    *,
    n_iterations: int = 300,
    draw: str = "task",
    meta_batch_size: int | None = None,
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
) -> PretrainedPPO | tuple[PretrainedPPO, pd.DataFrame]:
    """Pretrain SB3 PPO across source tasks in worlds drawn from their sources (Algorithm 2).

    ``PretrainedPPO(sources, obs_tables, draw=..., ...).learn(n_iterations)``: with ``draw="task"`` each of the
    ``n_iterations`` outer iterations makes one PPO update per task of its batch ``B`` (every source task by
    default), each on ``n_steps * n_envs`` frames in one fresh world of that task; with ``draw="episode"`` each
    iteration is one PPO update on ``n_steps * n_envs`` frames of a
    :class:`~cfb_sb3.tabular_envs.posterior_vec_env.PosteriorVecEnv` whose episodes each draw a task (uniformly,
    or by ``task_weights``) and a world.  PPO hyperparameters default to Table 2
    (:data:`~cfb_sb3.common.policies.TABLE2_PPO_KWARGS`), the architecture to Table 2's [32, 32, 32] Tanh MLPs.

    :param sources: one source or a list, one per task: a :class:`~cfb_sb3.posterior.sampler.PosteriorSampler`
        (causal), a :class:`~cfb_sb3.posterior.sampler.NaiveModel` (naive), any object with
        ``sample() -> TabularModel``, or a plain :class:`~cfb_sb3.core.cmdp.TabularModel` (used as it is).
    :param obs_tables: one (S_task, obs_dim) observation table per source.
    :param n_iterations: outer iterations (meta-iterations of Table 2).
    :param draw: ``"task"`` (Algorithm 2 as written: a world per task and update) or ``"episode"`` (a world per
        episode, one update per iteration).
    :param meta_batch_size: ``draw="task"``: tasks per iteration (default: every source task).
    :param max_steps: episode time limit in the drawn models (Table 2: 512).
    :param seed: seed of SB3 (python, numpy, torch), of the env's random stream and of the world draws.
    :param n_envs: parallel copies.
    :param n_steps: frames per rollout and copy.
    :param policy_kwargs: the architecture (default :data:`~cfb_sb3.common.policies.TABLE2_POLICY_KWARGS`).
    :param ppo_kwargs: overrides of the PPO hyperparameters (not ``n_steps``).
    :param task_weights: task probabilities (default uniform).
    :param success: optional success mask per task, for ``info["is_success"]``.
    :param resample: ``draw="episode"``: when copies redraw their model: ``"reset"`` (every episode), ``"never"``
        or every ``k`` resets.
    :param callback: extra SB3 callback(s).
    :param torch_threads: torch CPU threads during training (restored afterwards).
    :param progress_bar: SB3's progress bar.
    :param verbose: SB3 verbosity.
    :param return_curve: also return the pretraining curve (as :func:`cfb_sb3.common.adaptation.adapt`'s; one row
        per PPO update).
    :param lazy: ``draw="episode"``: draw each world's rows when its episode first needs them
        (``PosteriorVecEnv(lazy=True)``: the same distribution of worlds, another random stream, so a run differs
        from the default's; much cheaper per episode when episodes are short or worlds are large).
    :return: the trained :class:`~cfb_sb3.pretrained_ppo.algorithm.PretrainedPPO` (a
        :class:`~stable_baselines3.PPO`; and the curve).
    """
    n_iterations = _check_positive("n_iterations", n_iterations)
    n_steps = _check_positive("n_steps", n_steps)
    n_envs = _check_positive("n_envs", n_envs)
    kwargs = dict(ppo_kwargs or {})
    for key in ("n_steps", "seed", "policy_kwargs", "env", "policy"):
        if key in kwargs:
            raise ValueError(f"ppo_kwargs may not set {key!r} (got {kwargs[key]!r}); use pretrain_ppo's own argument")
    old_threads = th.get_num_threads()
    if torch_threads is not None:
        th.set_num_threads(_check_positive("torch_threads", torch_threads))
    try:
        model = PretrainedPPO(
            "MlpPolicy",
            sources,
            obs_tables,
            draw=draw,
            meta_batch_size=meta_batch_size,
            max_steps=max_steps,
            n_envs=n_envs,
            n_steps=n_steps,
            task_weights=task_weights,
            success=success,
            resample=resample,
            lazy=lazy,
            policy_kwargs=None if policy_kwargs is None else dict(policy_kwargs),
            seed=seed,
            verbose=verbose,
            device="cpu",
            **kwargs,
        )
        recorder = LearningCurveCallback(dict(method="pretrain", env_id="", task=-1, seed=int(seed)))
        extra = [] if callback is None else (list(callback) if isinstance(callback, list | tuple) else [callback])
        model.learn(n_iterations, callback=CallbackList([recorder, *extra]), progress_bar=progress_bar)
    finally:
        th.set_num_threads(old_threads)
    return (model, recorder.to_dataframe()) if return_curve else model
