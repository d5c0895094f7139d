"""Partial identification of the interventional model from confounded demonstrations (paper §3.1, appendix C).

From observational data ``(s, x, y, s')`` of a demonstrator who saw the confounder ``U``, the
interventional transition ``T(s, x, ·) = P(· | s, do(x))`` and reward ``R(s, x)`` are not identified,
but they are bounded (Manski, 1990).  Write ``p(s', x | s) = p(s' | x, s) p(x | s)`` and
``p(¬x | s) = 1 - p(x | s)`` (the *misaligned* mass, Eq. 12).  Then

* Eqs. (5)–(6): ``T(s, x, ·) ∈ {p(·, x | s) + p(¬x | s) q : q ∈ Δ(support(s, x))}``, so
  ``p(s', x | s) ≤ T(s, x, s') ≤ p(s', x | s) + p(¬x | s)`` on the support and ``0`` off it;
* Eqs. (7)–(8): ``r(s, x) p(x | s) + a p(¬x | s) ≤ R(s, x) ≤ r(s, x) p(x | s) + b p(¬x | s)``;
* Eqs. (13)–(14), weak confounding with constants ``α, β``:
  ``T ∈ [p(s' | x, s) − α p(¬x | s), p(s' | x, s) + β p(¬x | s)]`` and
  ``R ∈ [r(s, x) − α p(¬x | s), r(s, x) + β p(¬x | s)]``, intersected with Manski's.

Two domain assumptions can tighten the bounds, each an explicit choice:

* the **support** of the misaligned mass: ``"observed"`` (successors seen from ``s`` under any
  action), ``"all"`` (assumption-free) or an explicit (S, X, S) bool array (e.g. the cells a move
  plus any wind can reach).  The observed successors of ``(s, x)`` are always added, so the truth
  stays inside;
* the **reward model**: ``"transition"`` assumes ``Y ⊥ X, U | S, S'``, i.e. ``E[Y | s, s'] = g(s, s')``
  is identified from every observed transition ``s → s'`` (any action) and the misaligned mass earns
  the reward of where it lands (``[a, b]`` for never-observed pairs); ``"potential"`` assumes in
  addition that ``g(s, s') = c + Φ(s') − Φ(s)`` with landing rewards for terminal (and irreversible)
  landings, fits it on the observed pairs (:mod:`cfb_sb3.identification.reward_fit`) and so identifies the reward of
  unseen pairs the fit reaches (``[a, b]`` elsewhere); the data can reject it (a named ``ValueError``
  when the residual exceeds ``reward_tolerance``); ``"manski"`` uses Eqs. (7)–(8).

Observed terminal states (the ``next_state`` of rows with ``terminated=True``, plus any given) are
absorbing with zero reward: termination is observed, not confounded.  Nothing here knows about grids.
"""

from __future__ import annotations

import os
from typing import TypeAlias, cast, overload

import numpy as np

from cfb_sb3.core.cmdp import TabularCMDP
from cfb_sb3.identification.observations import (
    DATA_COLUMNS,
    LANDING_REWARD_MODELS,
    REWARD_MODELS,
    SUPPORTS,
    DataLike,
    Support,
    Terminal,
    _check_size,
    _from_metadata,
    parse_transitions,
)
from cfb_sb3.identification.dense import CausalBounds, ObservationalStatistics, _landing_known
from cfb_sb3.identification.reward_fit import (
    DEFAULT_TOLERANCE,
    DiscountLike,
    PotentialFit,
    discount_from_metadata,
    fit_potential,
)
from cfb_sb3.identification.sparse import (
    SparseBounds,
    SparseStatistics,
    SparseSupport,
    sparse_bounds_from_statistics,
    sparse_statistics_from_data,
)

__all__ = [
    "DATA_COLUMNS",
    "SPARSE_ABOVE",
    "Bounds",
    "CausalBounds",
    "ObservationalStatistics",
    "Statistics",
    "bounds_from_statistics",
    "exact_statistics",
    "fit_landing_rewards",
    "manski_bounds",
    "statistics_from_data",
    "weak_confounding_bounds",
    "weak_confounding_constants",
]


#: with ``sparse=None`` (the default of manski_bounds, weak_confounding_bounds, NaiveModel.from_dataset) the sparse
#: path (cfb_sb3.identification.sparse) is taken when a dense (S, X, S) array would have more entries than this
#: (268 MB of float64 each; S > 2,590 at X = 5): smaller worlds keep the dense path and its exact results
SPARSE_ABOVE = 2**25

#: observational statistics, dense or sparse
Statistics: TypeAlias = ObservationalStatistics | SparseStatistics
#: an identified set, dense or sparse
Bounds: TypeAlias = CausalBounds | SparseBounds


def _check_data(data: object, caller: str) -> None:
    """A path (or a dataset id) is not data: say what to pass instead of failing later on a missing size."""
    if isinstance(data, str | bytes | os.PathLike):
        raise ValueError(
            f"{caller} got the {type(data).__name__} {data!r}, not data: pass a dataset "
            "(ObservationalDataset.load(path) for a CSV file, ObservationalDataset.from_minari(dataset_id) for a Minari "
            "dataset), a DataFrame with the columns DATA_COLUMNS, or ObservationalStatistics"
        )


# --------------------------------------------------------------------------- statistics
def statistics_from_data(
    data: DataLike,
    n_states: int,
    n_actions: int,
    reward_range: tuple[float, float],
    terminal: Terminal = None,
    task: int | None = None,
) -> ObservationalStatistics:
    """Plug-in observational statistics from a dataset of demonstrations.

    :param data: a DataFrame with columns :data:`DATA_COLUMNS`, or an object with ``.to_dataframe()``.
    :param n_states: number of states ``S``.
    :param n_actions: number of actions ``X``.
    :param reward_range: ``(a, b)``; every observed reward must lie inside.
    :param terminal: extra terminal states (an (S,) bool mask or indices), added to those observed.
    :param task: keep only the rows of this task (required when the data hold several tasks).
    """
    _check_data(data, "statistics_from_data")
    n_states = _check_size("n_states", n_states)
    n_actions = _check_size("n_actions", n_actions)
    parsed = parse_transitions(data, n_states, n_actions, reward_range, terminal, task)
    s, x, s2, y, term = parsed.state, parsed.action, parsed.next_state, parsed.reward, parsed.terminal
    a, b = parsed.reward_range

    counts = np.zeros((n_states, n_actions, n_states))
    np.add.at(counts, (s, x, s2), 1.0)
    n_sx = counts.sum(-1)
    n_s = n_sx.sum(-1)
    y_sx = np.zeros((n_states, n_actions))
    np.add.at(y_sx, (s, x), y)
    n_ss = counts.sum(1)
    y_ss = np.zeros((n_states, n_states))
    np.add.at(y_ss, (s, s2), y)

    visited = n_s > 0
    p_x = np.divide(n_sx, n_s[:, None], out=np.zeros_like(n_sx), where=n_s[:, None] > 0)
    p_next = np.divide(counts, n_sx[..., None], out=np.zeros_like(counts), where=n_sx[..., None] > 0)
    r = np.divide(y_sx, n_sx, out=np.zeros_like(y_sx), where=n_sx > 0)
    seen = n_ss > 0
    g = np.divide(y_ss, n_ss, out=np.zeros_like(y_ss), where=seen)

    initial = parsed.initial
    return ObservationalStatistics(p_x, p_next, r, g, seen, visited, term, initial, (a, b), counts)


def exact_statistics(cmdp: TabularCMDP, visited_only: bool = True) -> ObservationalStatistics:
    """The statistics an infinite dataset of ``cmdp``'s demonstrator would give, computed exactly.

    ``g(s, s') = E[Y | s, s']`` is computed from the structural functions and the (visit-weighted)
    behaviour, exactly as :meth:`TabularCMDP.observational` weights the conditionals.

    :param cmdp: a structural model with a ``behaviour``.
    :param visited_only: zero the conditionals of states the demonstrator never visits, as data would.
    """
    p_x, p_next, r = cmdp.observational()
    visits = cmdp.observational_visitation()
    n_s, n_x, n_u = cmdp.next_state.shape
    comps = cast(list[tuple[float, np.ndarray]], cmdp.behaviour)  # normalised by TabularCMDP
    per = np.stack([w * cmdp.visitation(p) for w, p in comps])
    tot = per.sum(0)
    prior = np.array([w for w, _ in comps])
    rho = np.where(tot > 0, per / np.where(tot > 0, tot, 1.0), prior[:, None])
    pol = np.einsum("ks,ksux->sux", rho, np.stack([p for _, p in comps]))
    joint_xu = np.einsum("su,sux->sxu", cmdp.wind_probs, pol)  # P(x, u | s)
    s_idx = np.broadcast_to(np.arange(n_s)[:, None, None], (n_s, n_x, n_u))
    mass = np.zeros((n_s, n_s))
    ymass = np.zeros((n_s, n_s))
    np.add.at(mass, (s_idx, cmdp.next_state), joint_xu)
    np.add.at(ymass, (s_idx, cmdp.next_state), joint_xu * cmdp.reward_fn)
    terminal = cmdp.terminal.copy()
    visited = ~terminal & ((visits > 0) if visited_only else np.ones(n_s, dtype=bool))
    mass[~visited] = 0.0
    seen = mass > 0
    g = np.divide(ymass, mass, out=np.zeros_like(mass), where=seen)
    p_x[~visited] = 0.0
    p_next[~visited] = 0.0
    r[~visited] = 0.0
    a, b = cast(tuple[float, float], cmdp.reward_range)
    return ObservationalStatistics(p_x, p_next, r, g, seen, visited, terminal, cmdp.initial.copy(), (float(a), float(b)))


# --------------------------------------------------------------------------- bounds
def _resolve_support(
    support: SparseSupport, stats: ObservationalStatistics, local_support: SparseSupport | None = None
) -> np.ndarray:
    n_s, n_x = stats.n_states, stats.n_actions
    shape = (n_s, n_x, n_s)
    observed = stats.observed_successors
    if isinstance(support, str):
        if support == "all":
            sup = np.ones(shape, dtype=bool)
        elif support == "observed":
            sup = np.broadcast_to(observed.any(1, keepdims=True), shape).copy()
        elif support == "local":
            if local_support is None:
                raise ValueError(
                    "support='local' needs the domain's geometry: pass local_support=, an (S, X, S) bool array of "
                    "the successors a move can reach (e.g. env.unwrapped.successor_support()), or pass that array "
                    "as support"
                )
            return _resolve_support(local_support, stats)
        else:
            raise ValueError(f"unknown support {support!r}; expected one of {list(SUPPORTS)} or an (S, X, S) bool array")
    else:
        sup = np.asarray(support)
        if sup.shape != shape:
            raise ValueError(f"support array must have shape (S, X, S)={shape}, got {sup.shape}")
        if sup.dtype != bool:
            if not np.all(np.isin(sup, (0, 1))):
                raise ValueError("support array must be boolean (or 0/1)")
            sup = sup.astype(bool)
        sup = sup.copy()
    sup |= observed  # the truth always stays inside
    empty = ~sup.any(-1)
    sup[empty] = True  # nothing known about where (s, x) leads: assumption-free
    sup[stats.terminal] = False
    term = np.flatnonzero(stats.terminal)
    sup[term, :, term] = True
    return sup


def fit_landing_rewards(
    stats: ObservationalStatistics,
    support: np.ndarray | None = None,
    tolerance: float = DEFAULT_TOLERANCE,
    discount: DiscountLike = None,
) -> PotentialFit:
    """The potential fit of ``reward_model="potential"`` on ``stats``.

    See :func:`cfb_sb3.identification.reward_fit.fit_potential`.

    :param stats: observational statistics.
    :param support: (S, X, S) or (S, S) bool support; its strongly connected components split the fit when
        one potential does not explain the data.
    :param tolerance: largest accepted ``|observed − fitted|`` reward.
    :param discount: the shaping's ``γ`` (or candidates in order; default 1).
    """
    sup: np.ndarray | None = None if support is None else np.asarray(support, dtype=bool)
    if sup is not None and sup.ndim == 3:
        sup = np.asarray(sup.any(1))
    weight = None if stats.counts is None else stats.counts.sum(1)
    return fit_potential(
        stats.landing_reward,
        stats.landing_seen,
        stats.terminal,
        support=sup,
        weight=weight,
        tolerance=tolerance,
        discount=discount,
    )


def _landing_bounds(stats: ObservationalStatistics, fit: PotentialFit | None = None) -> tuple[np.ndarray, np.ndarray]:
    a, b = stats.reward_range
    known, value = _landing_known(stats, fit)
    return np.where(known, value, a), np.where(known, value, b)


def observed_reward(stats: ObservationalStatistics, reward_model: str) -> np.ndarray:
    """(S, X) ``r(s, x)`` as the reward model sees it: ``Σ_s' p(s' | x, s) g(s, s')`` for ``"transition"`` and
    ``"potential"`` (equal to ``E[Y | s, x]`` when ``Y ⊥ X, U | S, S'``), the plain mean reward for ``"manski"``."""
    if reward_model in LANDING_REWARD_MODELS:
        return np.einsum("sxt,st->sx", stats.p_next, stats.landing_reward)
    return stats.r


def weak_shrink(
    p_next: np.ndarray,
    seen: np.ndarray,
    support: np.ndarray,
    r_obs: np.ndarray,
    g_min: np.ndarray,
    g_max: np.ndarray,
    alpha: float,
    beta: float,
) -> np.ndarray:
    """(S, X) largest ``λ ∈ [0, 1]`` such that ``q' = p(·|x,s) + λ (q − p(·|x,s))`` satisfies the weak-confounding
    box ``q' − p(·|x,s) ∈ [−α, β]`` (Eq. 13) and its landing reward stays in ``r ± (α, β)`` (Eq. 14) for *every*
    ``q ∈ Δ(support)``.  Unseen ``(s, x)`` (no ``p(·|x,s)``) get ``λ = 1``: weak confounding says nothing there.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        # q(s') - p(s') ranges over [-p(s'), 1 - p(s')] on the support
        lam_down = np.where(p_next > 0, alpha / p_next, np.inf).min(-1)
        up_room = np.where(support, 1.0 - p_next, 0.0)
        lam_up = np.where(up_room > 0, beta / up_room, np.inf).min(-1)
        # landing reward: sum_s' (q - p) g ranges over [g_min - r, g_max - r]
        lam_r_down = np.where(r_obs - g_min > 0, alpha / (r_obs - g_min), np.inf)
        lam_r_up = np.where(g_max - r_obs > 0, beta / (g_max - r_obs), np.inf)
    lam = np.minimum.reduce([np.ones_like(lam_down), lam_down, lam_up, lam_r_down, lam_r_up])
    return np.where(seen, lam, 1.0)


@overload
def bounds_from_statistics(
    stats: ObservationalStatistics,
    support: Support = ...,
    reward_model: str = ...,
    alpha: float | None = ...,
    beta: float | None = ...,
    local_support: np.ndarray | None = ...,
    reward_tolerance: float = ...,
    reward_discount: DiscountLike = ...,
) -> CausalBounds: ...


@overload
def bounds_from_statistics(
    stats: SparseStatistics,
    support: SparseSupport = ...,
    reward_model: str = ...,
    alpha: float | None = ...,
    beta: float | None = ...,
    local_support: SparseSupport | None = ...,
    reward_tolerance: float = ...,
    reward_discount: DiscountLike = ...,
) -> SparseBounds: ...


@overload
def bounds_from_statistics(
    stats: Statistics,
    support: SparseSupport = ...,
    reward_model: str = ...,
    alpha: float | None = ...,
    beta: float | None = ...,
    local_support: SparseSupport | None = ...,
    reward_tolerance: float = ...,
    reward_discount: DiscountLike = ...,
) -> Bounds: ...


def bounds_from_statistics(
    stats: Statistics,
    support: SparseSupport = "observed",
    reward_model: str = "transition",
    alpha: float | None = None,
    beta: float | None = None,
    local_support: SparseSupport | None = None,
    reward_tolerance: float = DEFAULT_TOLERANCE,
    reward_discount: DiscountLike = None,
) -> Bounds:
    """Manski (Eqs. 5–8) or, with ``alpha`` and ``beta``, weak-confounding (Eqs. 13–14) bounds.

    :param stats: observational statistics (:func:`statistics_from_data` or :func:`exact_statistics`).
    :param support: ``"observed"``, ``"all"`` or an (S, X, S) bool array (see the module docstring).
    :param reward_model: ``"transition"`` (``Y ⊥ X, U | S, S'``), ``"potential"`` (that, and
        ``g = c + Φ(s') − Φ(s)`` with landing rewards, fitted on the observed pairs) or ``"manski"`` (Eqs. 7–8).
    :param alpha: weak-confounding constant ``α ≥ 0`` (give both or neither).
    :param beta: weak-confounding constant ``β ≥ 0``.
    :param local_support: the (S, X, S) bool array that ``support="local"`` stands for.
    :param reward_tolerance: ``reward_model="potential"`` only: largest accepted ``|observed − fitted|``
        reward; beyond it a ``ValueError`` names the worst pair.
    :param reward_discount: ``reward_model="potential"`` only: the shaping's ``γ ∈ (0, 1]`` in
        ``c + γ Φ(s') − Φ(s)`` (Ng et al.'s ``γ < 1``), or candidates tried in order; default 1.
    :return: :class:`CausalBounds`, or :class:`~cfb_sb3.identification.sparse.SparseBounds` for sparse statistics.
    """
    if isinstance(stats, SparseStatistics):
        return sparse_bounds_from_statistics(
            stats, support, reward_model, alpha, beta, local_support, reward_tolerance, reward_discount=reward_discount
        )
    if reward_model not in REWARD_MODELS:
        raise ValueError(f"unknown reward_model {reward_model!r}; expected one of {list(REWARD_MODELS)}")
    if (alpha is None) != (beta is None):
        raise ValueError(f"give both alpha and beta or neither, got alpha={alpha!r}, beta={beta!r}")
    weak = alpha is not None and beta is not None
    al = be = 0.0
    if weak:
        al, be = float(cast(float, alpha)), float(cast(float, beta))
        for name, v in (("alpha", al), ("beta", be)):
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
    sup = _resolve_support(support, stats, local_support)
    fit = None
    if reward_model == "potential":  # components from the support as given (not the assumption-free filling)
        given = support if not (isinstance(support, str) and support == "local") else local_support
        graph = sup if isinstance(given, str) else np.asarray(given, dtype=bool) | stats.observed_successors
        fit = fit_landing_rewards(stats, graph, reward_tolerance, reward_discount)
    a, b = stats.reward_range
    joint = stats.joint
    miss = stats.misaligned
    term = stats.terminal
    t_idx = np.flatnonzero(term)

    # Eq. (5) and Eq. (6)
    t_lower = np.where(sup, joint, 0.0)
    t_upper = np.where(sup, np.minimum(joint + miss[..., None], 1.0), 0.0)

    r_obs = observed_reward(stats, reward_model)
    if reward_model == "manski":
        # Eq. (7) and Eq. (8)
        g_min = np.full(miss.shape, a)
        g_max = np.full(miss.shape, b)
    else:
        g_lo, g_hi = _landing_bounds(stats, fit)
        g_min = np.where(sup, g_lo[:, None, :], np.inf).min(-1)
        g_max = np.where(sup, g_hi[:, None, :], -np.inf).max(-1)
    r_lower = stats.p_x * r_obs + miss * g_min
    r_upper = stats.p_x * r_obs + miss * g_max

    seen = stats.p_x > 0
    shrink = np.ones(miss.shape)
    if weak:
        # Eq. (13), intersected with [0, 1] and with Manski's bounds
        w_lower = np.clip(stats.p_next - al * miss[..., None], 0.0, 1.0)
        w_upper = np.clip(stats.p_next + be * miss[..., None], 0.0, 1.0)
        t_lower = np.where(seen[..., None] & sup, np.maximum(t_lower, w_lower), t_lower)
        t_upper = np.where(seen[..., None] & sup, np.minimum(t_upper, w_upper), t_upper)
        # Eq. (14), intersected with Manski's
        r_lower = np.where(seen, np.maximum(r_lower, r_obs - al * miss), r_lower)
        r_upper = np.where(seen, np.minimum(r_upper, r_obs + be * miss), r_upper)
        shrink = weak_shrink(stats.p_next, seen, sup, r_obs, g_min, g_max, al, be)

    # observed terminal states: absorbing, zero reward
    t_lower[t_idx] = 0.0
    t_upper[t_idx] = 0.0
    t_lower[t_idx, :, t_idx] = 1.0
    t_upper[t_idx, :, t_idx] = 1.0
    r_lower[term] = 0.0
    r_upper[term] = 0.0
    return CausalBounds(t_lower, t_upper, r_lower, r_upper, stats, sup, reward_model, shrink, alpha, beta, fit)


def _use_sparse(sparse: bool | None, n_states: int, n_actions: int) -> bool:
    if sparse is None:
        return int(n_states) * int(n_actions) * int(n_states) > SPARSE_ABOVE
    if not isinstance(sparse, bool | np.bool_):
        raise ValueError(f"sparse must be True, False or None (by size), got {sparse!r}")
    return bool(sparse)


def _statistics(
    data: DataLike | Statistics,
    n_states: int | None,
    n_actions: int | None,
    reward_range: tuple[float, float] | None,
    terminal: Terminal,
    task: int | None,
    sparse: bool | None = False,
) -> Statistics:
    """Statistics of ``data`` (dense, or sparse when ``sparse`` asks for it: ``None`` decides by size); statistics
    passed in are returned as they are."""
    n_states, n_actions, reward_range = _from_metadata(data, n_states, n_actions, reward_range)
    if isinstance(data, ObservationalStatistics | SparseStatistics):
        if (data.n_states, data.n_actions) != (n_states, n_actions):
            raise ValueError(f"statistics have (S, X)={(data.n_states, data.n_actions)}, expected {(n_states, n_actions)}")
        return data
    if _use_sparse(sparse, n_states, n_actions):
        return sparse_statistics_from_data(data, n_states, n_actions, reward_range, terminal=terminal, task=task)
    return statistics_from_data(data, n_states, n_actions, reward_range, terminal=terminal, task=task)


def manski_bounds(
    data: DataLike | Statistics,
    n_states: int | None = None,
    n_actions: int | None = None,
    reward_range: tuple[float, float] | None = None,
    support: SparseSupport = "observed",
    reward_model: str = "transition",
    terminal: Terminal = None,
    task: int | None = None,
    local_support: SparseSupport | None = None,
    reward_tolerance: float = DEFAULT_TOLERANCE,
    sparse: bool | None = None,
    reward_discount: DiscountLike = None,
) -> Bounds:
    """Manski bounds (Eqs. 5–8) on one task's interventional model from observational data.

    :param data: DataFrame / dataset with ``.to_dataframe()`` (columns :data:`DATA_COLUMNS`), or
        :class:`ObservationalStatistics`.
    :param n_states: number of states ``S`` (default: from the dataset's metadata).
    :param n_actions: number of actions ``X`` (default: from the dataset's metadata).
    :param reward_range: ``(a, b)`` containing every reward (default: from the dataset's metadata).
    :param support: where the misaligned mass may land: ``"observed"`` (default: successors seen from
        ``s`` under any action), ``"all"`` (assumption-free), or an (S, X, S) bool array (the domain's
        local geometry, e.g. ``env.unwrapped.successor_support()``), or ``"local"`` together with
        ``local_support=`` that array (nothing here knows a domain's geometry).
    :param reward_model: ``"transition"`` (default, assumes ``Y ⊥ X, U | S, S'``), ``"potential"`` (that, and
        rewards ``c + γ Φ(s') − Φ(s)`` with landing rewards for terminal and irreversible landings, flat or plus
        the shaping of their step, fitted on the observed pairs: unseen pairs get their identified reward; see
        :mod:`cfb_sb3.identification.reward_fit`) or ``"manski"`` (Eqs. 7–8).
    :param terminal: extra terminal states (bool mask or indices) besides the observed ones.
    :param task: the task to use when ``data`` hold several.
    :param local_support: the (S, X, S) bool array that ``support="local"`` stands for.
    :param reward_tolerance: ``reward_model="potential"``: largest accepted ``|observed − fitted|`` reward.
    :param sparse: keep the identified set sparse (:class:`~cfb_sb3.identification.sparse.SparseBounds`: per ``(s, x)``
        only the support's successors, memory proportional to the data and the support); ``None`` (default) does so
        when a dense (S, X, S) array would exceed :data:`SPARSE_ABOVE` entries, ``False`` keeps the dense arrays.  A
        :class:`~cfb_sb3.posterior.sampler.PosteriorSampler` draws from either; the support may then also be an (S * X, S)
        ``scipy.sparse`` matrix.
    :param reward_discount: ``reward_model="potential"``: the shaping's ``γ ∈ (0, 1]`` (or candidates tried in order);
        default: ``(1, γ)`` when the dataset's metadata declare a ``gamma``
        (:func:`~cfb_sb3.identification.reward_fit.discount_from_metadata`), else 1.
    """
    _check_data(data, "manski_bounds")
    stats = _statistics(data, n_states, n_actions, reward_range, terminal, task, sparse)
    return bounds_from_statistics(
        stats,
        support=support,
        reward_model=reward_model,
        local_support=local_support,
        reward_tolerance=reward_tolerance,
        reward_discount=discount_from_metadata(data) if reward_discount is None else reward_discount,
    )


def weak_confounding_bounds(
    data: DataLike | Statistics,
    n_states: int | None = None,
    n_actions: int | None = None,
    reward_range: tuple[float, float] | None = None,
    alpha: float | None = None,
    beta: float | None = None,
    support: SparseSupport = "observed",
    reward_model: str = "transition",
    terminal: Terminal = None,
    task: int | None = None,
    local_support: SparseSupport | None = None,
    reward_tolerance: float = DEFAULT_TOLERANCE,
    sparse: bool | None = None,
    reward_discount: DiscountLike = None,
) -> Bounds:
    """Weak-confounding bounds (Eqs. 13–14), intersected with [0, 1] and the Manski bounds.

    Assumes the misaligned counterfactual ``P(s' | s, x, u)`` averaged over the misaligned ``u`` lies in
    ``[p(s' | x, s) − α, p(s' | x, s) + β]`` (appendix C).  Parameters as :func:`manski_bounds`, plus

    :param alpha: ``α ≥ 0`` (required).
    :param beta: ``β ≥ 0`` (required).
    :param sparse: as :func:`manski_bounds`.
    :param reward_discount: as :func:`manski_bounds`.
    """
    _check_data(data, "weak_confounding_bounds")
    if alpha is None or beta is None:
        raise ValueError(f"weak_confounding_bounds needs both alpha and beta, got alpha={alpha!r}, beta={beta!r}")
    stats = _statistics(data, n_states, n_actions, reward_range, terminal, task, sparse)
    return bounds_from_statistics(
        stats,
        support=support,
        reward_model=reward_model,
        alpha=alpha,
        beta=beta,
        local_support=local_support,
        reward_tolerance=reward_tolerance,
        reward_discount=discount_from_metadata(data) if reward_discount is None else reward_discount,
    )


def weak_confounding_constants(cmdp: TabularCMDP) -> tuple[float, float]:
    """The smallest ``(α, β)`` under which Eqs. (13)–(14) hold for a structural model and its demonstrator.

    ``α = max (p(s' | x, s) − T(s, x, s')) / p(¬x | s)`` and ``β = max (T − p(s' | x, s)) / p(¬x | s)`` over the
    visited ``(s, x)`` the demonstrator takes (``p(x | s) > 0``) and every ``s'``, and likewise for the
    reward ``R(s, x)`` against ``r(s, x)``: the tightest constants that keep the true interventional model
    inside :func:`weak_confounding_bounds`.  Computed exactly from the env's tabular twin (no data).

    :param cmdp: a structural model with a ``behaviour``.
    :return: ``(alpha, beta)``.
    """
    stats = exact_statistics(cmdp)
    T, R = cmdp.interventional()
    miss = stats.misaligned
    rows = (stats.p_x > 0) & (miss > 1e-12)
    if not rows.any():
        return 0.0, 0.0
    m = miss[rows]
    dt = (T[rows] - stats.p_next[rows]) / m[:, None]
    dr = (R[rows] - stats.r[rows]) / m
    alpha = max(float(-dt.min()), float(-dr.min()), 0.0)
    beta = max(float(dt.max()), float(dr.max()), 0.0)
    return alpha, beta
