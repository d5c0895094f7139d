"""Drawing confounded demonstrations: from the exact tabular twin, or through a Windy MiniGrid env.

:func:`sample_demonstrations` draws demonstrations from a :class:`cfb_sb3.core.cmdp.TabularCMDP`, all
episodes stepping together in numpy; :func:`collect_with_env` is the slow reference path through
the MiniGrid env's observational mode (``env.unwrapped.see()``).  Both return an
:class:`~cfb_sb3.data.dataset.ObservationalDataset`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numpy as np
import pandas as pd

from cfb_sb3.core.cmdp import TabularCMDP
from cfb_sb3.data.dataset import ObservationalDataset
from cfb_sb3.data.schema import COLUMNS, CONFOUNDER_COLUMNS, INT_COLUMNS, DatasetMetadata
from cfb_sb3.data.demonstrator import Demonstrator, default_demonstrator

__all__ = ["collect_with_env", "sample_demonstrations"]


def _resolve_behaviour(
    cmdp: TabularCMDP, demonstrator: Demonstrator | np.ndarray | Sequence[tuple[float, np.ndarray]] | None
) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """(K,) weights, (K, S, U, X) policies and names of the demonstrator types to sample from."""
    if isinstance(demonstrator, Demonstrator):
        policies, weights, names = demonstrator.policies, demonstrator.weights, tuple(demonstrator.names)
        shape = (cmdp.n_states, cmdp.n_confounders, cmdp.n_actions)
        if policies.shape[1:] != shape:
            raise ValueError(f"demonstrator policies must be (K, S, U, X) with (S, U, X)={shape}, got {policies.shape}")
        return weights, policies, names
    if demonstrator is None:
        if cmdp.behaviour is None:
            demo = default_demonstrator(cmdp)
            return demo.weights, demo.policies, tuple(demo.names)
        comps = cmdp.behaviour
    else:
        comps = cmdp._check_behaviour(demonstrator)
    weights = np.array([w for w, _ in comps], dtype=np.float64)
    policies = np.stack([p for _, p in comps])
    return weights, policies, tuple(f"type{k}" for k in range(len(comps)))


def _inverse_cdf(cdf: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Row-wise inverse-CDF draw: ``cdf`` (n, K) cumulative probabilities, ``r`` (n,) uniforms."""
    return np.minimum((r[:, None] * cdf[:, -1:] >= cdf).sum(1), cdf.shape[1] - 1)


def sample_demonstrations(
    cmdp: TabularCMDP,
    n_episodes: int,
    seed: int | None = None,
    *,
    task: int = 0,
    include_confounder: bool = False,
    demonstrator: Demonstrator | np.ndarray | Sequence[tuple[float, np.ndarray]] | None = None,
    progress: bool = False,
    env_id: str | None = None,
    confounding: str | None = None,
    extra: dict[str, Any] | None = None,
) -> ObservationalDataset:
    """Draw confounded demonstrations from the exact tabular model, all episodes stepping together.

    Per episode a demonstrator type ``k`` is drawn from the mixture weights and the initial state
    from ``cmdp.initial``; per step ``u ~ P(u | s)``, ``x ~ f_X^k(s, u)``, ``s' = f_S(s, x, u)``,
    ``y = f_Y(s, x, u)``.  An episode ends when ``s'`` is terminal (``terminated``) or at the time
    limit ``cmdp.horizon`` (``truncated``).  Episodes that start in a terminal state have no rows.

    :param cmdp: the structural model.
    :param n_episodes: number of episodes, >= 0.
    :param seed: seed of ``numpy.random.default_rng``; the same seed gives bit-identical data.
    :param task: value of the ``task`` column.
    :param include_confounder: add the hidden ``wind`` and ``demonstrator`` columns.
    :param demonstrator: a :class:`Demonstrator`, an (S, U, X) policy or ``[(weight, policy), ...]``;
        default ``cmdp.behaviour``, else :func:`default_demonstrator`.
    :param progress: show a tqdm bar of finished episodes.
    :param env_id: recorded in the metadata.
    :param confounding: recorded in the metadata.
    :param extra: further JSON-serialisable metadata.
    """
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, int | np.integer) or n_episodes < 0:
        raise ValueError(f"n_episodes must be a non-negative integer, got {n_episodes!r}")
    if isinstance(task, bool) or not isinstance(task, int | np.integer) or task < 0:
        raise ValueError(f"task must be a non-negative integer, got {task!r}")
    from tqdm.auto import tqdm

    weights, policies, names = _resolve_behaviour(cmdp, demonstrator)
    rng = np.random.default_rng(seed)
    n = int(n_episodes)
    horizon = int(cmdp.horizon)
    wind_cdf = np.cumsum(cmdp.wind_probs, axis=-1)
    pol_cdf = np.cumsum(policies, axis=-1)  # (K, S, U, X)
    types = rng.choice(len(weights), size=n, p=weights / weights.sum())
    state = rng.choice(cmdp.n_states, size=n, p=cmdp.initial / cmdp.initial.sum())
    alive = np.flatnonzero(~cmdp.terminal[state])
    records: list[tuple[np.ndarray, ...]] = []
    bar = tqdm(total=n, disable=not progress, unit="ep", desc="demonstrations")
    bar.update(n - len(alive))
    for t in range(horizon):
        if len(alive) == 0:
            break
        s = state[alive]
        u = _inverse_cdf(wind_cdf[s], rng.random(len(alive)))
        x = _inverse_cdf(pol_cdf[types[alive], s, u], rng.random(len(alive)))
        s2 = cmdp.next_state[s, x, u]
        y = cmdp.reward_fn[s, x, u]
        term = cmdp.terminal[s2]
        trunc = ~term if t == horizon - 1 else np.zeros(len(alive), dtype=bool)
        records.append((alive, np.full(len(alive), t), s, x, y, s2, term, trunc, u))
        state[alive] = s2
        done = term | trunc
        bar.update(int(done.sum()))
        alive = alive[~done]
    bar.close()
    if records:
        ep, tt, s, x, y, s2, term, trunc, u = (np.concatenate(c) for c in zip(*records, strict=True))
    else:
        ep, tt, s, x, s2, u = (np.zeros(0, dtype=np.int64) for _ in range(6))
        y = np.zeros(0)
        term = trunc = np.zeros(0, dtype=bool)
    order = np.lexsort((tt, ep))
    data = {
        "task": np.full(len(ep), int(task), dtype=np.int64),
        "episode": ep[order].astype(np.int64),
        "t": tt[order].astype(np.int64),
        "state": s[order].astype(np.int64),
        "action": x[order].astype(np.int64),
        "reward": y[order].astype(np.float64),
        "next_state": s2[order].astype(np.int64),
        "terminated": term[order],
        "truncated": trunc[order],
    }
    if include_confounder:
        data["wind"] = u[order].astype(np.int64)
        data["demonstrator"] = types[ep[order]].astype(np.int64)
    meta = DatasetMetadata(
        n_states=cmdp.n_states,
        n_actions=cmdp.n_actions,
        # a pair: TabularCMDP.__post_init__ sets it when it is not given
        reward_range=cast(tuple[float, float], tuple(cast(tuple[float, float], cmdp.reward_range))),
        env_id=env_id,
        confounding=confounding,
        seed=None if seed is None else int(seed),
        n_confounders=cmdp.n_confounders,
        horizon=horizon,
        demonstrator_types=names,
        extra={"task": int(task), "sampler": "tabular", **(extra or {})},
    )
    return ObservationalDataset(pd.DataFrame(data), meta)


def collect_with_env(
    env,
    n_episodes: int,
    seed: int | None = None,
    *,
    task: int | None = None,
    include_confounder: bool = False,
    progress: bool = False,
) -> ObservationalDataset:
    """Collect demonstrations through a Windy MiniGrid env's observational mode (slow reference path).

    Each episode is ``env.reset()`` (seeded with ``seed`` the first time) followed by
    ``env.unwrapped.see()`` until termination or truncation; the demonstrator is the env's default
    one.  States are the env's tabular indices (``info["state_index"]``).

    :param env: a Windy MiniGrid env (possibly wrapped).
    :param n_episodes: number of episodes, >= 0.
    :param seed: seed of the first reset.
    :param task: value of the ``task`` column (default: the env's index of its current task, or 0).
    :param include_confounder: add the ``wind`` and ``demonstrator`` columns.
    :param progress: show a tqdm bar.
    """
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, int | np.integer) or n_episodes < 0:
        raise ValueError(f"n_episodes must be a non-negative integer, got {n_episodes!r}")
    from tqdm.auto import tqdm

    base = env.unwrapped
    if not hasattr(base, "see") or not hasattr(base, "to_cmdp"):
        raise ValueError(f"collect_with_env needs a Windy MiniGrid env with see() and to_cmdp(), got {type(base).__name__}")
    if task is None:
        task = base.tasks.index(base.task) if base.task in base.tasks else 0
    cmdp = base.to_cmdp(with_demonstrator=False)
    cols: dict[str, list] = {c: [] for c in (*COLUMNS, *CONFOUNDER_COLUMNS)}
    old_flag = base.wind_in_info
    base.wind_in_info = True
    try:
        for k in tqdm(range(int(n_episodes)), disable=not progress, unit="ep", desc="demonstrations (env)"):
            _, info = env.reset(seed=seed if k == 0 else None)
            state, t = int(info["state_index"]), 0
            while True:
                _, action, reward, terminated, truncated, info = base.see()
                nxt = int(info["state_index"])
                for c, v in zip(
                    (*COLUMNS, *CONFOUNDER_COLUMNS),
                    (task, k, t, state, action, reward, nxt, terminated, truncated, info["wind"], base._demo_type),
                    strict=True,
                ):
                    cols[c].append(v)
                state, t = nxt, t + 1
                if terminated or truncated:
                    break
    finally:
        base.wind_in_info = old_flag
    frame = pd.DataFrame({c: np.asarray(v) for c, v in cols.items()})
    frame = frame.astype({c: np.int64 for c in INT_COLUMNS}).astype({"reward": np.float64})
    if not include_confounder:
        frame = frame.drop(columns=list(CONFOUNDER_COLUMNS))
    demo = base.demonstrator
    meta = DatasetMetadata(
        n_states=cmdp.n_states,
        n_actions=cmdp.n_actions,
        reward_range=tuple(cmdp.reward_range),
        env_id=env.spec.id if getattr(env, "spec", None) is not None else None,
        confounding=getattr(base, "confounding", None),
        seed=None if seed is None else int(seed),
        n_confounders=cmdp.n_confounders,
        horizon=int(cmdp.horizon),
        demonstrator_types=tuple(demo.names) if demo is not None else None,
        extra={"task": int(task), "domain": getattr(base, "domain", None), "sampler": "env.see"},
    )
    return ObservationalDataset(frame, meta)
