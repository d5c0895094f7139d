"""A gymnasium toy-text env (``env.unwrapped.P``) as a :class:`~cfb_sb3.core.cmdp.TabularCMDP` in one call.

Gymnasium's toy-text envs (FrozenLake, CliffWalking, Taxi, ...) keep their dynamics in a table
``P[s][a] = [(probability, next_state, reward, terminated), ...]`` and step by
``categorical_sample(probabilities, np_random)``: one uniform number ``r = np_random.random()`` and
the first outcome whose cumulative probability exceeds it.  That number is the natural confounder:
an expert who "feels the slip" is one who knows ``r`` before it acts.  :func:`cmdp_from_toy_text`
makes it the structural model's ``U``, discretised at the breakpoints of every action's cumulative
probabilities in ``s`` (one ``u`` per interval between consecutive breakpoints, ``P(u | s)`` its
length), so that ``f_S(s, x, u)`` and ``f_Y(s, x, u)`` are exactly the outcome gymnasium would pick
for action ``x`` given any ``r`` in interval ``u``.  When every action of a state lists equally
likely outcomes (the slippery grids: three outcomes at 1/3), ``u`` is the outcome index.

:func:`sense_confounder` reads the ``u`` of the coming step from a live env without changing its
random stream, for collecting confounded logs through gymnasium itself.

Nothing here imports gymnasium: any object with the ``P`` table (and ``initial_state_distrib``) works.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cfb_sb3.core.cmdp import TabularCMDP, TabularModel

__all__ = ["ToyTextTables", "cmdp_from_toy_text", "model_from_toy_text", "sense_confounder", "toy_text_tables"]

#: cumulative probabilities closer than this are one breakpoint (gymnasium lists 1/3 as 0.333...37 and 0.333...33)
BREAKPOINT_TOLERANCE = 1e-9


@dataclass(frozen=True)
class ToyTextTables:
    """The structural tables read from ``env.P``.

    :param wind_probs: (S, U) ``P(u | s)``: the lengths of the intervals of gymnasium's uniform draw.
    :param next_state: (S, X, U) ``f_S(s, x, u)``.
    :param reward_fn: (S, X, U) ``f_Y(s, x, u)``.
    :param terminated: (S, X, U) the ``terminated`` flag ``env.P`` gives the transition.
    :param terminal: (S,) the states some transition enters with ``terminated=True``.
    :param initial: (S,) ``env.unwrapped.initial_state_distrib`` (None if the env has none).
    :param breakpoints: (S, U) upper end of each interval of the draw (the last is 1; padding is +inf).
    """

    wind_probs: np.ndarray
    next_state: np.ndarray
    reward_fn: np.ndarray
    terminated: np.ndarray
    terminal: np.ndarray
    initial: np.ndarray | None
    breakpoints: np.ndarray


def _base(env: Any) -> Any:
    base = getattr(env, "unwrapped", env)
    if not hasattr(base, "P"):
        raise ValueError(
            f"{type(base).__name__} has no transition table P: expected a gymnasium toy-text env "
            "(FrozenLake-v1, CliffWalking-v1, Taxi-v4, ...) or an object with P[s][a] = [(p, s', r, terminated), ...]"
        )
    if getattr(base, "fickle_passenger", False):
        raise ValueError(
            "Taxi with fickle_passenger=True changes the destination outside env.P; its model would be wrong: "
            "make the env with fickle_passenger=False"
        )
    return base


def _outcomes(P: Any, s: int, a: int) -> list[tuple[float, int, float, bool]]:
    try:
        rows = P[s][a]
        out = [(float(p), int(s2), float(r), bool(done)) for p, s2, r, done in rows]
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise ValueError(f"env.P[{s}][{a}] must be a list of (probability, next_state, reward, terminated): {exc}") from exc
    if not out:
        raise ValueError(f"env.P[{s}][{a}] lists no outcomes")
    probs = np.array([p for p, *_ in out])
    if np.any(probs < 0) or not np.isclose(probs.sum(), 1.0, atol=1e-6):
        raise ValueError(f"env.P[{s}][{a}] probabilities must be >= 0 and sum to 1, got {probs.tolist()}")
    return out


def _breakpoints(cdfs: Sequence[np.ndarray]) -> np.ndarray:
    """Sorted distinct cumulative probabilities of all actions, the last one 1."""
    points = np.sort(np.concatenate([c[c > BREAKPOINT_TOLERANCE] for c in cdfs]))
    merged: list[float] = []
    for p in points:
        if not merged or p - merged[-1] > BREAKPOINT_TOLERANCE:
            merged.append(float(p))
        else:
            merged[-1] = max(merged[-1], float(p))
    merged[-1] = 1.0
    return np.asarray(merged)


def toy_text_tables(env: Any) -> ToyTextTables:
    """Read ``env.P`` into the (S, X, U) tables of a structural model (the module docstring says how).

    :param env: a gymnasium toy-text env (possibly wrapped) or any object with ``P`` (and ``initial_state_distrib``).
    """
    base = _base(env)
    P = base.P
    n_s = len(P)
    if n_s == 0:
        raise ValueError("env.P is empty: expected one entry per state")
    n_x = len(P[0])
    if n_x == 0:
        raise ValueError("env.P[0] lists no actions")
    outcomes = []
    for s in range(n_s):
        if len(P[s]) != n_x:
            raise ValueError(f"env.P[{s}] has {len(P[s])} actions, env.P[0] has {n_x}: expected the same in every state")
        outcomes.append([_outcomes(P, s, a) for a in range(n_x)])
    cdfs = [[np.cumsum([p for p, *_ in outcomes[s][a]]) for a in range(n_x)] for s in range(n_s)]
    points = [_breakpoints(c) for c in cdfs]
    n_u = max(len(b) for b in points)
    wind = np.zeros((n_s, n_u))
    breaks = np.full((n_s, n_u), np.inf)
    next_state = np.zeros((n_s, n_x, n_u), dtype=np.int64)
    reward = np.zeros((n_s, n_x, n_u))
    terminal = np.zeros(n_s, dtype=bool)
    ends = np.zeros((n_s, n_x, n_u), dtype=bool)
    for s in range(n_s):
        b = points[s]
        lower = np.concatenate([[0.0], b[:-1]])
        wind[s, : len(b)] = b - lower
        breaks[s, : len(b)] = b
        mid = 0.5 * (lower + b)
        for a in range(n_x):
            # gymnasium: the first outcome whose cumulative probability exceeds the draw r (r in [lower, b))
            idx = np.minimum(np.argmax(cdfs[s][a][None, :] > mid[:, None], axis=1), len(outcomes[s][a]) - 1)
            for u, i in enumerate(idx):
                _, s2, r, done = outcomes[s][a][i]
                if not 0 <= s2 < n_s:
                    raise ValueError(f"env.P[{s}][{a}] leads to state {s2}, outside [0, {n_s})")
                next_state[s, a, u], reward[s, a, u], ends[s, a, u] = s2, r, done
                terminal[s2] |= done
            next_state[s, a, len(b) :] = next_state[s, a, len(b) - 1]  # padding: probability 0
            reward[s, a, len(b) :] = reward[s, a, len(b) - 1]
            ends[s, a, len(b) :] = ends[s, a, len(b) - 1]
    initial = getattr(base, "initial_state_distrib", None)
    initial = None if initial is None else np.asarray(initial, dtype=np.float64)
    return ToyTextTables(wind, next_state, reward, ends, terminal, initial, breaks)


def cmdp_from_toy_text(
    env: Any,
    *,
    horizon: int | None = None,
    gamma: float = 0.99,
    reward_range: tuple[float, float] | None = None,
    initial: np.ndarray | None = None,
    behaviour: np.ndarray | Sequence[tuple[float, np.ndarray]] | None = None,
) -> TabularCMDP:
    """The structural model of a gymnasium toy-text env, confounder ``U`` = gymnasium's random draw of the step.

    ``env.P`` becomes ``f_S``, ``f_Y`` and ``P(u | s)`` exactly (see the module docstring); states that some
    transition enters with ``terminated=True`` are terminal (absorbing, zero reward); a transition that
    ``env.P`` marks ``terminated=False`` into such a state is an error (the model could not tell them apart).

    :param env: a toy-text env (``gymnasium.make("FrozenLake-v1")``, wrapped or not) or any object with
        ``P[s][a] = [(probability, next_state, reward, terminated), ...]`` and ``initial_state_distrib``.
    :param horizon: the episode length ``H`` (default: the env's ``TimeLimit``, ``env.spec.max_episode_steps``;
        required when the env has none, as ``CliffWalking-v1``).
    :param gamma: discount factor.
    :param reward_range: ``(a, b)`` containing every reward (default: the smallest and largest reward in ``env.P``).
    :param initial: (S,) initial distribution (default: ``env.unwrapped.initial_state_distrib``).
    :param behaviour: the demonstrator, as :class:`~cfb_sb3.core.cmdp.TabularCMDP` takes it (an (S, U, X) policy or
        ``[(weight, policy), ...]``); ``cfb_sb3.default_demonstrator(cmdp)`` builds the usual bold/cautious mixture.
    """
    tables = toy_text_tables(env)
    n_s = tables.next_state.shape[0]
    if horizon is None:
        spec = getattr(env, "spec", None)
        horizon = getattr(spec, "max_episode_steps", None)
        if horizon is None:
            name = getattr(spec, "id", type(getattr(env, "unwrapped", env)).__name__)
            raise ValueError(f"{name} has no time limit (env.spec.max_episode_steps is None): pass horizon=, e.g. 100")
    if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    if initial is None and tables.initial is None:
        raise ValueError(f"{type(_base(env)).__name__} has no initial_state_distrib: pass initial= (an (S,) distribution)")
    init = np.asarray(tables.initial if initial is None else initial, dtype=np.float64)
    if init.shape != (n_s,) or np.any(init < 0) or not np.isclose(init.sum(), 1.0):
        raise ValueError(f"initial must be a probability vector of shape ({n_s},), got shape {init.shape}")
    _check_termination(tables, init)
    live = ~tables.terminal
    rewards = tables.reward_fn[live] if live.any() else tables.reward_fn  # what a decision can earn (not in terminals)
    lo, hi = float(rewards.min()), float(rewards.max())
    if reward_range is None:
        reward_range = (lo, hi)
    else:
        reward_range = (float(reward_range[0]), float(reward_range[1]))
        if not reward_range[0] <= reward_range[1] or lo < reward_range[0] or hi > reward_range[1]:
            raise ValueError(f"reward_range {reward_range} must contain every reward of env.P, which span [{lo}, {hi}]")
    return TabularCMDP(
        tables.wind_probs,
        tables.next_state,
        tables.reward_fn,
        tables.terminal,
        init,
        behaviour=behaviour,
        horizon=int(horizon),
        gamma=float(gamma),
        reward_range=reward_range,
    )


def _check_termination(tables: ToyTextTables, initial: np.ndarray) -> None:
    """A reachable live state's step into a terminal state must be marked ``terminated`` in ``env.P`` (states no
    episode reaches, as Taxi's "passenger already delivered" states, do not matter)."""
    live = ~tables.terminal
    step = np.broadcast_to((tables.wind_probs[:, None, :] > 0) & live[:, None, None], tables.next_state.shape)
    reached = (initial > 0) & live
    frontier = reached
    while frontier.any():
        nxt = np.zeros_like(reached)
        nxt[tables.next_state[frontier][step[frontier]]] = True
        frontier = nxt & live & ~reached
        reached |= frontier
    bad = step & reached[:, None, None] & tables.terminal[tables.next_state] & ~tables.terminated
    if bad.any():
        s, a, u = (int(v[0]) for v in np.nonzero(bad))
        raise ValueError(
            f"env.P[{s}][{a}] enters state {int(tables.next_state[s, a, u])} with terminated=False, but other transitions "
            "end the episode there: a tabular model needs one answer per state"
        )


def model_from_toy_text(env: Any, **kwargs: Any) -> TabularModel:
    """The true interventional model ``(T, R)`` of a toy-text env: ``TabularModel.from_cmdp(cmdp_from_toy_text(env))``.

    :param env: as :func:`cmdp_from_toy_text`.
    :param kwargs: passed to :func:`cmdp_from_toy_text` (``horizon``, ``gamma``, ``reward_range``, ``initial``).
    """
    return TabularModel.from_cmdp(cmdp_from_toy_text(env, **kwargs))


def sense_confounder(env: Any, state: int | None = None) -> int:
    """The ``u`` of the env's coming step (the interval of the uniform number ``step`` will draw), read without using it.

    Saves the env's generator state, draws the number ``categorical_sample`` will draw, and restores the
    generator, so the step that follows is the one the env would have taken anyway: an expert that calls this
    before acting "feels the slip".  Valid for envs whose ``step`` draws nothing else before that number
    (FrozenLake, CliffWalking, Taxi without the fickle passenger).

    :param env: a toy-text env after ``reset``.
    :param state: the current state (default: ``env.unwrapped.s``).
    :return: the index ``u`` into the ``U`` axis of :func:`cmdp_from_toy_text`'s model.
    """
    base = _base(env)
    s = int(base.s if state is None else state)
    if not 0 <= s < len(base.P):
        raise ValueError(f"state {s} outside [0, {len(base.P)})")
    cdfs = [np.cumsum([p for p, *_ in _outcomes(base.P, s, a)]) for a in range(len(base.P[s]))]
    breaks = _breakpoints(cdfs)
    generator = base.np_random
    saved = generator.bit_generator.state
    r = float(generator.random())
    generator.bit_generator.state = saved
    return min(int(np.searchsorted(breaks, r, side="right")), len(breaks) - 1)
