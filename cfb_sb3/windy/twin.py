"""The exact tabular twin of a Windy MiniGrid task: the env's physics as a :class:`~cfb_sb3.core.cmdp.TabularCMDP`.

``windy_minigrid`` stays standalone (it imports nothing from ``cfb_sb3``): it enumerates its physics as
arrays (``env.unwrapped.tabular_tables()``).  :func:`to_cmdp` turns them into a ``TabularCMDP``, with the
default wind-sensing demonstrator as the behaviour policy if asked; :func:`install` (run by
``import cfb_sb3``) plugs both into the env class, so ``env.unwrapped.to_cmdp()`` and ``env.see()`` work.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from windy_minigrid.core import WindyMiniGridEnv

if TYPE_CHECKING:  # imported when a twin is built: core.cmdp imports torch, and `import cfb_sb3` stays cheap
    import gymnasium as gym

    from cfb_sb3.core.cmdp import TabularCMDP
    from cfb_sb3.data.demonstrator import Demonstrator

__all__ = ["GAMMA", "install", "to_cmdp"]

#: the discount of the Windy tasks' tabular twins (Tables 1–3: γ = 0.99)
GAMMA = 0.99


def to_cmdp(env: gym.Env, with_demonstrator: bool = True, **demonstrator_kwargs: Any) -> TabularCMDP:
    """Compile the current task of a Windy MiniGrid env to an exact :class:`~cfb_sb3.core.cmdp.TabularCMDP`.

    :param env: a ``WindyMiniGridEnv`` (or a wrapper around one).
    :param with_demonstrator: attach the default demonstrator mixture as ``behaviour``
        (keyword arguments go to :func:`cfb_sb3.data.demonstrator.default_demonstrator`).
    """
    from cfb_sb3.core.cmdp import TabularCMDP

    world = getattr(env, "unwrapped", env)
    if not isinstance(world, WindyMiniGridEnv):
        raise ValueError(f"to_cmdp needs a Windy MiniGrid env, got {type(world).__name__}")
    t = world.tabular_tables()
    cmdp = TabularCMDP(
        wind_probs=t["wind_probs"],
        next_state=t["next_state"],
        reward_fn=t["reward_fn"],
        terminal=t["terminal"],
        initial=t["initial"],
        horizon=int(t["horizon"]),
        gamma=GAMMA,
        obs_table=t["obs_table"],
        reward_range=t["reward_range"],
        state_labels=t["state_labels"],
        success=t["success"],
        passage=t["passage"],
    )
    if with_demonstrator:
        from cfb_sb3.data.demonstrator import default_demonstrator

        demo = default_demonstrator(cmdp, **demonstrator_kwargs)
        cmdp.behaviour = cmdp._check_behaviour(demo.mixture())
    return cmdp


def _default_demonstrator(env: WindyMiniGridEnv) -> Demonstrator:
    from cfb_sb3.data.demonstrator import default_demonstrator

    return default_demonstrator(to_cmdp(env, with_demonstrator=False))


def install() -> None:
    """Plug :func:`to_cmdp` and the default demonstrator into ``WindyMiniGridEnv`` (idempotent)."""
    WindyMiniGridEnv.tabular_compiler = staticmethod(to_cmdp)
    WindyMiniGridEnv.default_demonstrator_factory = staticmethod(_default_demonstrator)
