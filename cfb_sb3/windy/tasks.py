"""The exact tabular twins of Windy MiniGrid tasks, compiled once per process.

:func:`compile_task` and :func:`successor_support` are used by adaptation, pretraining, the
experiments and the tests; they live below all of them.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any, cast

import gymnasium as gym
import numpy as np
from windy_minigrid.core import WindyMiniGridEnv

from cfb_sb3.core.cmdp import TabularCMDP
from cfb_sb3.windy.twin import to_cmdp

__all__ = ["compile_task", "successor_support"]


@functools.lru_cache(maxsize=64)
def _compile(
    env_id: str, task: int, domain: str, env_items: tuple[tuple[str, Any], ...], with_demonstrator: bool
) -> tuple[TabularCMDP, np.ndarray]:
    env = gym.make(env_id, task=task, domain=domain, **dict(env_items))
    try:
        world = cast(WindyMiniGridEnv, env.unwrapped)  # env_id names a Windy MiniGrid family
        cmdp = to_cmdp(world, with_demonstrator=with_demonstrator)
        support = world.successor_support()
    finally:
        env.close()
    return cmdp, support


def _env_items(env_kwargs: Mapping[str, Any]) -> tuple[tuple[str, Any], ...]:
    for key in ("task", "domain"):
        if key in env_kwargs:
            raise ValueError(f"pass {key!r} as its own argument, not as an env keyword (got {env_kwargs[key]!r})")
    return tuple(sorted(env_kwargs.items()))


def compile_task(
    env_id: str, task: int, *, domain: str = "source", with_demonstrator: bool = False, **env_kwargs: Any
) -> TabularCMDP:
    """The exact :class:`~cfb_sb3.core.cmdp.TabularCMDP` of one Windy MiniGrid task, cached per process.

    The returned object is shared between callers: treat it as read-only.

    :param env_id: a registered Windy MiniGrid id.
    :param task: index into the domain's task list.
    :param domain: ``"source"`` or ``"target"``.
    :param with_demonstrator: attach the default demonstrator mixture as ``behaviour``.
    :param env_kwargs: further env constructor arguments (``confounding``, ``max_steps``, ...).
    """
    return _compile(env_id, int(task), domain, _env_items(env_kwargs), bool(with_demonstrator))[0]


def successor_support(env_id: str, task: int, *, domain: str = "source", **env_kwargs: Any) -> np.ndarray:
    """``env.unwrapped.successor_support()`` of one task (the local support of the bounds), cached."""
    return _compile(env_id, int(task), domain, _env_items(env_kwargs), False)[1]
