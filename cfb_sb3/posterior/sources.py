"""The model sources every meta-learner uses: demonstrations -> identified set -> a source per task.

:func:`build_sources` compiles a family's source tasks, samples the wind-sensing demonstrator's
demonstrations and builds, per task, a :class:`~cfb_sb3.posterior.sampler.PosteriorSampler` (the causal
variant: the counterfactual bootstrap), the plug-in :class:`~cfb_sb3.posterior.sampler.NaiveModel`, the
truth or the posterior mean (:class:`~cfb_sb3.core.sources.FixedModelSource`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import numpy as np

from cfb_sb3.core.cmdp import TabularCMDP, TabularModel
from cfb_sb3.core.sources import FixedModelSource, SizedModelSource
from cfb_sb3.windy.tasks import compile_task, successor_support

if TYPE_CHECKING:  # for the annotations only: at run time these load inside build_sources, when a source is built
    from windy_minigrid import WindyMiniGridEnv

    from cfb_sb3.data.dataset import ObservationalDataset
    from cfb_sb3.identification.bounds import Bounds
    from cfb_sb3.identification.observations import DataLike
    from cfb_sb3.posterior.mechanism import MechanismBounds
    from cfb_sb3.posterior.sampler import PosteriorSampler

__all__ = ["build_sources"]

_VARIANTS = ("causal", "naive", "oracle", "causal_mean")
_BOUNDS = ("manski", "weak", "mechanism")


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
) -> tuple[list[SizedModelSource], list[np.ndarray]]:
    """Model sources (one per source-domain task) and their observation tables, for Algorithms 1–3.

    For each source task: compile it (cached), draw ``n_episodes`` demonstrations of the wind-sensing
    demonstrator (:func:`cfb_sb3.data.sample_demonstrations`), and build

    * ``variant="causal"``: the identified set (:func:`~cfb_sb3.identification.bounds.manski_bounds`, or
      :func:`~cfb_sb3.identification.bounds.weak_confounding_bounds` with ``bounds="weak"``) with the map's
      local support (``env.unwrapped.successor_support()``), and a
      :class:`~cfb_sb3.posterior.sampler.PosteriorSampler` over it; with ``bounds="mechanism"`` (opt-in: the
      env's structural function ``f(s, x, u)`` is declared known) a
      :class:`~cfb_sb3.posterior.mechanism.MechanismBounds` whose draws carry the counts' sampling spread;
    * ``variant="naive"``: the plug-in :class:`~cfb_sb3.posterior.sampler.NaiveModel` (its ``sample()`` is itself);
    * ``variant="oracle"``: the *true* interventional model of each source task (a
      :class:`FixedModelSource`; no demonstrations): the ceiling of a learner that could intervene in the
      source tasks, against which the bootstrap is measured;
    * ``variant="causal_mean"``: the posterior *mean* model of the causal variant's identified set, one fixed
      world per task (a :class:`FixedModelSource`; no draws). Not the paper's method: the ablation of
      ``results/pretrain-ablation`` (the draws' noise removed, the identified set's centre kept).

    :param env_id: a registered Windy MiniGrid id.
    :param variant: ``"causal"``, ``"naive"``, ``"oracle"`` or ``"causal_mean"``.
    :param n_episodes: demonstrations per source task (2,000 by default).
    :param seed: master seed; the data and sampler of task ``i`` use seeds derived from ``(seed, i)``.
    :param confounding: the env's wind level, ``"strong"`` or ``"weak"``.
    :param bounds: ``"manski"`` (Eqs. 5–8), ``"weak"`` (Eqs. 13–14, needs ``alpha``/``beta``) or ``"mechanism"``
        (the known-mechanism identification, :func:`~cfb_sb3.posterior.mechanism.mechanism_bounds`).
    :param alpha: weak-confounding constant α.
    :param beta: weak-confounding constant β.
    :param reward_model: ``"potential"`` (default: landing reward ``g(s, s')``, unseen pairs from the
        potential fit ``c + Φ(s') − Φ(s)`` with landing rewards, :mod:`cfb_sb3.identification.reward_fit`), ``"transition"``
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
    from cfb_sb3.posterior.sampler import NaiveModel

    if variant not in _VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; expected one of {list(_VARIANTS)}")
    if bounds not in _BOUNDS:
        raise ValueError(f"unknown bounds {bounds!r}; expected one of {list(_BOUNDS)}")
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, int | np.integer) or n_episodes < 1:
        raise ValueError(f"n_episodes must be a positive integer, got {n_episodes!r}")
    from cfb_sb3.identification.bounds import REWARD_MODELS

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
        world = cast("WindyMiniGridEnv", env.unwrapped)  # env_id names a Windy MiniGrid env
        tasks = list(range(len(world.tasks)))
        env.close()
    sources: list[SizedModelSource] = []
    obs_tables: list[np.ndarray] = []
    for i in tasks:
        if variant == "oracle":
            truth = compile_task(env_id, int(i), domain="source", **env_kwargs)
            sources.append(FixedModelSource(TabularModel.from_cmdp(truth)))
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
            ident = _causal_source(
                data, cmdp, reward_range, bounds, alpha, beta, support, reward_model, terminal, _sub_seed(seed, i, 1)
            )
            # a Windy task's bounds are dense (far below SPARSE_ABOVE): its mean model is a TabularModel (which
            # FixedModelSource checks)
            sources.append(FixedModelSource(cast(TabularModel, ident.mean_model())) if variant == "causal_mean" else ident)
        obs_tables.append(np.asarray(cmdp.obs_table, dtype=np.float32))
    return sources, obs_tables


def _causal_source(
    data: DataLike,
    cmdp: TabularCMDP,
    reward_range: tuple[float, float],
    bounds: str,
    alpha: float,
    beta: float,
    support: np.ndarray,
    reward_model: str,
    terminal: np.ndarray | None,
    seed: int,
) -> PosteriorSampler | MechanismBounds:
    """The causal variant's source of one task: a sampler inside the identified set that ``bounds`` names."""
    from cfb_sb3.identification.bounds import manski_bounds, weak_confounding_bounds
    from cfb_sb3.posterior.mechanism import mechanism_bounds
    from cfb_sb3.posterior.sampler import PosteriorSampler

    ident: Bounds | MechanismBounds
    if bounds == "mechanism":  # opt-in: the known structural function s' = f(s, x, u) of the env's physics
        ident = mechanism_bounds(
            data,
            cmdp,
            cmdp.n_states,
            cmdp.n_actions,
            reward_range,
            reward_model=reward_model,
            terminal=terminal,
            finite_sample=True,
            seed=seed,
        )
    elif bounds == "manski":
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
    if bounds == "mechanism":
        return cast("MechanismBounds", ident)  # the bounds of mechanism_bounds, assigned above
    return PosteriorSampler(cast("Bounds", ident), seed=seed)  # those of manski_bounds or weak_confounding_bounds


_DATA_CACHE: dict[tuple[Any, ...], ObservationalDataset] = {}


def _demonstrations(
    sampler: Callable[..., ObservationalDataset],
    cmdp: TabularCMDP,
    env_id: str,
    task: int,
    confounding: str,
    n_episodes: int,
    seed: int,
    extra: dict[str, Any],
) -> ObservationalDataset:
    """Demonstrations of one compiled task, cached per process (datasets are not mutated downstream)."""
    key = (env_id, task, confounding, int(cmdp.horizon), n_episodes, seed, tuple(sorted(extra.items())))
    if key not in _DATA_CACHE:
        if len(_DATA_CACHE) >= 32:
            _DATA_CACHE.pop(next(iter(_DATA_CACHE)))
        _DATA_CACHE[key] = sampler(cmdp, n_episodes, seed, task=task, env_id=env_id, confounding=confounding)
    return _DATA_CACHE[key]
