"""Landing rewards of never-observed transitions from a potential fit (``reward_model="potential"``).

Under ``Y ⊥ X, U | S, S'`` the reward is a function ``g(s, s')`` of the transition, identified only on
the pairs the data observed.  Many reward designs are a *potential difference* with a constant step
cost, ``g(s, s') = c + γ Φ(s') − Φ(s)`` (Ng et al.'s shaping, ``γ = 1`` or discounted, step costs, or
both), plus *landing rewards* that depend on where an episode-changing move lands: entering a terminal
state (lava −1, goal +1) or making irreversible progress (a key picked up), paid flat or together with
the shaping of that step.  This module fits that model on the observed pairs and predicts the unseen
ones, so that the counterfactual bootstrap gives the misaligned mass the reward of where it lands
instead of a random number in ``[a, b]`` (why: ``docs/design.md``, "Rewards of transitions nobody observed").
The fitted model is :class:`~cfb_sb3.identification.reward_potential.PotentialFit`; the potentials it leaves
undetermined are drawn by :mod:`cfb_sb3.identification.reward_completion` (both re-exported here).

The model, fitted by :func:`fit_potential` for a shaping discount ``γ ∈ (0, 1]``:

* **within a component**: ``g(s, s') = c + γ Φ(s') − Φ(s)``, ``Φ`` by sparse least squares
  (:func:`scipy.sparse.linalg.lsmr`) on the observed pairs.  With ``γ = 1``, ``c`` is shared by all pairs
  (identified by an observed self-loop or a directed cycle; where it is not, ``c = 0`` and
  :attr:`PotentialFit.step_cost_identified` is False) and ``Φ`` is determined up to a constant per
  connected piece of the observed pairs, so only pairs inside one piece are predicted.  With ``γ < 1`` a
  step cost is a constant shift of the potential, ``c + γ Φ(s') − Φ(s) = γ Ψ(s') − Ψ(s)`` with
  ``Ψ = Φ − c / (1 − γ)``, so ``c`` is folded into ``Φ`` (``step_cost = 0``); a piece whose observed pairs
  admit integer levels ``d(s') = d(s) + 1`` (no cycle, self-loop, or other unequal path) leaves
  ``Φ ∝ γ^(−d)`` free and predicts only the pairs one level apart (:attr:`PotentialFit.level`), any other
  piece pins ``Φ`` and predicts every pair between such pieces;
* **landings** ``s → ℓ`` with ``ℓ`` terminal (or, under the split below, in another component), one form
  per landing state ``ℓ``:

  - *flat*: ``g(s, ℓ) = h(ℓ)``, the observed reward of landing in ``ℓ`` (its weighted mean arrival);
  - *shaped*: the landing value plus the shaping of its step, ``g(s, ℓ) = h(ℓ) + c + γ Φ(ℓ) − Φ(s) =
    κ(ℓ) − Φ(s)``: only the sum ``κ(ℓ) = h(ℓ) + c + γ Φ(ℓ)`` is identified, a column of the least squares
    beside ``Φ``; arrivals from one piece fix ``κ(ℓ)`` and join ``ℓ`` to the piece;

* **between components** (only when a single potential does not explain the data): the components are
  the strongly connected components of the *support* graph (the transitions deemed possible), and a
  move into another component — progress that cannot be undone — is a landing in ``s'``.

The fit chooses, per landing state, what its observed arrivals show: flat when they all earn one reward
(within the tolerance), shaped when they do not.  A landing whose arrivals earn one reward and all come
from one piece is ambiguous (both forms fit them but predict the unseen arrivals differently): it follows
the landings the data decide when these are all shaped (the design pays the shaping on every landing
step) and stays flat otherwise (a flat landing decided by arrivals from unequal potentials, or no
decided landing at all).  Candidates in order, the first within the tolerance wins: for each ``γ``
(:func:`fit_potential`'s ``discount``; ``γ = 1`` by default), every landing flat with a single potential,
the same with the component split, then the shaped choice with a single potential, then with the split;
if none fits, :func:`fit_potential` raises a ``ValueError`` naming the worst pair of the closest
candidate.  Pairs the fit cannot reach (another piece, a landing never observed) are left to the caller
(:class:`~cfb_sb3.posterior.sampler.PosteriorSampler` keeps ``[a, b]`` there).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import cast

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import lsmr

from cfb_sb3.identification.reward_completion import PotentialCompletion, complete_potential, complete_potential_pairs
from cfb_sb3.identification.reward_potential import PotentialFit

__all__ = [
    "DiscountLike",
    "PotentialCompletion",
    "PotentialFit",
    "complete_potential",
    "complete_potential_pairs",
    "discount_from_metadata",
    "fit_potential",
    "fit_potential_pairs",
]

#: default largest ``|observed − fitted|`` reward the potential model may leave
DEFAULT_TOLERANCE = 1e-6

#: a shaping discount ``γ ∈ (0, 1]``, candidates tried in order, or ``None`` (``γ = 1``)
DiscountLike = float | Sequence[float] | None


def discount_from_metadata(data: object) -> tuple[float, ...] | None:
    """The shaping discounts to try for a dataset that declares its ``γ`` (``metadata.gamma``, or ``gamma`` in
    ``metadata.extra``): ``(1, γ)``, the undiscounted shaping first (so that every fit that succeeds without the
    declaration is unchanged), or ``None`` when the data declare none (or ``γ = 1``).

    :param data: a dataset with ``metadata`` (:class:`~cfb_sb3.data.schema.DatasetMetadata`), or anything else.
    """
    meta = getattr(data, "metadata", None)
    if meta is None:
        return None
    gamma = getattr(meta, "gamma", None)
    if gamma is None:
        gamma = (getattr(meta, "extra", None) or {}).get("gamma")
    if gamma is None:
        return None
    (value,) = _discounts(gamma)
    return None if value == 1.0 else (1.0, value)


def _design(
    rows: np.ndarray,
    cols: np.ndarray,
    n_states: int,
    with_cost: bool,
    discount: float = 1.0,
    land_src: np.ndarray | None = None,
    land_col: np.ndarray | None = None,
    n_land: int = 0,
) -> sp.csr_matrix:
    """The least-squares design: a row ``c + γ Φ(s') − Φ(s)`` per within-component pair ``(rows, cols)``, then a
    row ``κ(ℓ) − Φ(s)`` per shaped landing (``land_src``, index ``land_col`` of ``ℓ`` among the ``n_land``
    shaped landing states); columns ``[Φ (S) | c | κ (n_land)]``."""
    k = len(rows)
    idx = np.arange(k)
    n_cols = n_states + 1 + n_land
    data = [np.full(k, float(discount)), -np.ones(k)]
    r_idx = [idx, idx]
    c_idx = [cols, rows]
    if with_cost:
        data.append(np.ones(k))
        r_idx.append(idx)
        c_idx.append(np.full(k, n_states))
    if land_src is not None and land_col is not None and len(land_src):
        m = len(land_src)
        lidx = k + np.arange(m)
        data += [np.ones(m), -np.ones(m)]
        r_idx += [lidx, lidx]
        c_idx += [n_states + 1 + land_col, land_src]
    n_rows = k + (0 if land_src is None else len(land_src))
    return sp.csr_matrix((np.concatenate(data), (np.concatenate(r_idx), np.concatenate(c_idx))), shape=(n_rows, n_cols))


def _lsq(a: sp.csr_matrix, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least squares ``a θ = y``: ``(θ, a θ)``."""
    sw = np.sqrt(w)
    aw = sp.diags(sw) @ a
    sol = lsmr(aw, y * sw, atol=1e-12, btol=1e-12, maxiter=20 * a.shape[1])[0]
    return sol, a @ sol


def _level_fit(
    rows: np.ndarray, cols: np.ndarray, n_states: int, land_src: np.ndarray, land_col: np.ndarray, n_land: int
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares levels ``d(s') − d(s) = 1`` on the pairs, ``d(κ) − d(s) = 0`` on the shaped landings:
    ``(d, |residual| per row)``; zero residuals on a piece's rows mean the levels exist there."""
    a = _design(rows, cols, n_states, False, 1.0, land_src, land_col, n_land)
    y = np.concatenate([np.ones(len(rows)), np.zeros(len(land_src))])
    sol, fitted = _lsq(a, y, np.ones(len(y)))
    return sol, np.abs(fitted - y)


def _cost_identified(
    rows: np.ndarray,
    cols: np.ndarray,
    n_states: int,
    land_src: np.ndarray | None = None,
    land_col: np.ndarray | None = None,
    n_land: int = 0,
) -> bool:
    """``c`` is identified unless some ``Φ`` (and ``κ``) give ``Φ(s') − Φ(s) = 1`` on every pair and
    ``κ(ℓ) − Φ(s) = 0`` on every shaped landing (a graded graph)."""
    if len(rows) == 0:
        return False
    if np.any(rows == cols):
        return True
    if land_src is None or land_col is None or len(land_src) == 0:
        ones = np.ones(len(rows))
        _, fitted = _lsq(_design(rows, cols, n_states, False), ones, ones)
        return bool(np.max(np.abs(fitted - 1.0)) > 1e-6)
    _, err = _level_fit(rows, cols, n_states, land_src, land_col, n_land)
    return bool(err.max() > 1e-6)


def _pieces(
    rows: np.ndarray, cols: np.ndarray, n_states: int, land_src: np.ndarray | None = None, land_col: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Label of the weakly connected piece of the observed pairs (and shaped landings) for every state (``-1``: in
    no pair), and for every shaped landing's ``κ`` node."""
    n_land = 0 if land_col is None or len(land_col) == 0 else int(land_col.max()) + 1
    if n_land == 0:
        graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_states, n_states))
    else:
        assert land_src is not None and land_col is not None
        g_rows = np.concatenate([rows, land_src])
        g_cols = np.concatenate([cols, n_states + land_col])
        size = n_states + n_land
        graph = sp.coo_matrix((np.ones(len(g_rows)), (g_rows, g_cols)), shape=(size, size))
    _, labels = connected_components(graph, directed=False)
    touched = np.zeros(n_states, dtype=bool)
    touched[rows] = True
    touched[cols] = True
    if n_land:
        touched[land_src] = True
    return np.where(touched, labels[:n_states], -1), labels[n_states:]


def _fit_pairs(
    n: int,
    src: np.ndarray,
    dst: np.ndarray,
    y: np.ndarray,
    w: np.ndarray,
    terminal: np.ndarray,
    component: np.ndarray,
    discount: float = 1.0,
    shaped: np.ndarray | None = None,
) -> PotentialFit:
    """The fit on observed pairs ``src -> dst`` from live sources (sorted by ``(src, dst)``), rewards ``y``, weights ``w``,
    with the landing states in the (S,) bool ``shaped`` shaped (default: every landing flat)."""
    comp_src, comp_dst = component[src], component[dst]
    landing_pair = terminal[dst] | (comp_src != comp_dst)
    inner = ~landing_pair
    shaped_pair = np.zeros_like(landing_pair) if shaped is None else landing_pair & shaped[dst]
    flat_pair = landing_pair & ~shaped_pair
    # flat landing rewards h(s'): weighted mean of the observed arrivals of each kind
    landing = np.zeros(n)
    mass = np.zeros(n)
    np.add.at(landing, dst[flat_pair], (w * y)[flat_pair])
    np.add.at(mass, dst[flat_pair], w[flat_pair])
    landing = np.divide(landing, mass, out=np.zeros(n), where=mass > 0)
    np.add.at(mass, dst[shaped_pair], w[shaped_pair])
    landing_known = mass > 0

    ir, ic = src[inner], dst[inner]
    land_nodes = np.unique(dst[shaped_pair])
    lr, lk, m = src[shaped_pair], np.searchsorted(land_nodes, dst[shaped_pair]), len(land_nodes)
    discounted = discount != 1.0
    identified = False if discounted else _cost_identified(ir, ic, n, lr, lk, m)
    piece, land_piece = _pieces(ir, ic, n, lr, lk)
    fitted = np.empty_like(y)
    if inner.any() or m:
        rows_y = np.concatenate([y[inner], y[shaped_pair]])
        rows_w = np.concatenate([w[inner], w[shaped_pair]])
        sol, fitted_rows = _lsq(_design(ir, ic, n, identified, discount, lr, lk, m), rows_y, rows_w)
        phi, cost = sol[:n], float(sol[n]) if identified else 0.0
        landing[land_nodes] = sol[n + 1 :]
        fitted[inner] = fitted_rows[: len(ir)]
        fitted[shaped_pair] = fitted_rows[len(ir) :]
    else:
        phi, cost = np.zeros(n), 0.0
    fitted[flat_pair] = landing[dst[flat_pair]]
    err = np.abs(fitted - y)
    worst = int(np.argmax(err)) if len(err) else -1
    shaped_states = np.zeros(n, dtype=bool)
    shaped_states[land_nodes] = True
    landing_piece = np.full(n, -1, dtype=np.int64)
    landing_piece[land_nodes] = land_piece
    level = np.zeros(n)
    landing_level = np.zeros(n)
    if discounted:
        level[:] = np.nan
        landing_level[:] = np.nan
        if inner.any() or m:
            d, row_err = _level_fit(ir, ic, n, lr, lk, m)
            row_piece = piece[np.concatenate([ir, lr])]
            pinned = np.unique(row_piece[row_err > 1e-6])
            free = (piece >= 0) & ~np.isin(piece, pinned)
            level = np.where(free, d[:n], np.nan)
            landing_level[land_nodes] = np.where(np.isin(land_piece, pinned), np.nan, d[n + 1 :])
    return PotentialFit(
        potential=phi,
        step_cost=cost,
        step_cost_identified=identified,
        component=component,
        piece=piece,
        landing=landing,
        landing_known=landing_known,
        terminal=terminal.copy(),
        residual=float(err[worst]) if worst >= 0 else 0.0,
        worst_pair=(int(src[worst]), int(dst[worst])) if worst >= 0 else None,
        n_pairs=len(y),
        split=bool(component.max(initial=0) > 0),
        discount=float(discount),
        landing_shaped=shaped_states,
        landing_piece=landing_piece,
        level=level,
        landing_level=landing_level,
    )


def _fit_shaped(
    n: int,
    src: np.ndarray,
    dst: np.ndarray,
    y: np.ndarray,
    w: np.ndarray,
    terminal: np.ndarray,
    component: np.ndarray,
    discount: float,
    tolerance: float,
) -> PotentialFit | None:
    """The shaped choice per landing state (module docstring), or ``None`` when every landing fits flat (the
    all-flat candidate covers that)."""
    landing_pair = terminal[dst] | (component[src] != component[dst])
    mean = np.zeros(n)
    mass = np.zeros(n)
    np.add.at(mean, dst[landing_pair], (w * y)[landing_pair])
    np.add.at(mass, dst[landing_pair], w[landing_pair])
    mean = np.divide(mean, mass, out=np.zeros(n), where=mass > 0)
    off = landing_pair & (np.abs(y - mean[dst]) > tolerance)
    decided = np.zeros(n, dtype=bool)
    decided[dst[off]] = True  # the data reject the flat form
    if not decided.any():
        return None
    first = _fit_pairs(n, src, dst, y, w, terminal, component, discount, decided)
    if first.residual > tolerance:
        return first
    # ambiguous landings: flat, every arrival from one piece (a source in no piece is a piece of its own)
    flat_pair = landing_pair & ~decided[dst]
    key = np.where(first.piece[src] >= 0, first.piece[src], n + src)[flat_pair]
    lo = np.full(n, np.iinfo(np.int64).max)
    hi = np.full(n, -1)
    np.minimum.at(lo, dst[flat_pair], key)
    np.maximum.at(hi, dst[flat_pair], key)
    ambiguous = (hi >= 0) & (lo == hi)
    if not ambiguous.any():
        return first
    follow = _fit_pairs(n, src, dst, y, w, terminal, component, discount, decided | ambiguous)
    return follow if follow.residual <= tolerance else first


def _discounts(discount: DiscountLike) -> tuple[float, ...]:
    """The candidate shaping discounts, each checked to lie in ``(0, 1]``."""
    if discount is None:
        return (1.0,)
    # a scalar (np.isscalar), else a sequence of them
    values = (cast(float, discount),) if np.isscalar(discount) else tuple(cast(Sequence[float], discount))
    out = []
    for value in values:
        try:
            gam = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"discount must be a number in (0, 1] or a sequence of them, got {discount!r}") from None
        if not (np.isfinite(gam) and 0.0 < gam <= 1.0):
            raise ValueError(f"discount must lie in (0, 1], got {value!r}")
        out.append(gam)
    if not out:
        raise ValueError("discount must name at least one candidate, got an empty sequence")
    return tuple(dict.fromkeys(out))


def _search(
    n: int,
    pairs: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    terminal: np.ndarray,
    split_labels: Callable[[], np.ndarray],
    discounts: tuple[float, ...],
    tolerance: float,
) -> PotentialFit:
    """The first candidate (module docstring) within ``tolerance``; otherwise the ``ValueError`` of the closest one."""
    single = np.zeros(n, dtype=np.int64)
    labels: np.ndarray | None = None
    tried: list[PotentialFit] = []
    for gam in discounts:
        for shaping in (False, True):
            for split in (False, True):
                if split and labels is None:
                    labels = split_labels()
                comp = labels if split and labels is not None else single
                if shaping:
                    fit = _fit_shaped(n, *pairs, terminal, comp, gam, tolerance)
                else:
                    fit = _fit_pairs(n, *pairs, terminal, comp, gam)
                if fit is None:
                    continue
                if fit.residual <= tolerance:
                    return fit
                tried.append(fit)
    best = min(tried, key=lambda f: f.residual)
    s, s2 = best.worst_pair if best.worst_pair is not None else (-1, -1)
    src, dst, y = pairs[0], pairs[1], pairs[2]
    at = np.flatnonzero((src == s) & (dst == s2))
    value = float(y[at[0]]) if at.size else float("nan")
    gammas = ", ".join(f"{g:g}" for g in discounts)
    raise ValueError(
        f"the observed rewards are not a potential difference c + gamma*Phi(s') - Phi(s) (gamma in {{{gammas}}}) with "
        f"landing rewards, flat or plus the shaping of their step: the pair (s={s}, s'={s2}) with observed reward "
        f"{value:.6g} is off by {best.residual:.3g} (tolerance {tolerance:g}); use reward_model='transition' (unseen "
        f"pairs uniform in [a, b]) or 'manski' (Eqs. 7-8), declare the shaping's discount, or raise the tolerance"
    )


def fit_potential(
    reward: np.ndarray,
    seen: np.ndarray,
    terminal: np.ndarray,
    support: np.ndarray | None = None,
    weight: np.ndarray | None = None,
    tolerance: float = DEFAULT_TOLERANCE,
    discount: DiscountLike = None,
) -> PotentialFit:
    """Fit ``g(s, s') = c + γ Φ(s') − Φ(s)`` with landing rewards (module docstring) to observed transitions.

    :param reward: (S, S) observed mean reward ``g(s, s')`` (read where ``seen``).
    :param seen: (S, S) bool, the observed pairs.
    :param terminal: (S,) bool, terminal states (landing in one earns its landing reward).
    :param support: (S, S) bool, the transitions deemed possible (their strongly connected components
        define the components of the split; default: the observed pairs).
    :param weight: (S, S) weights of the observed pairs (e.g. their counts; default 1).
    :param tolerance: largest ``|observed − fitted|`` accepted.
    :param discount: the shaping's ``γ ∈ (0, 1]``, or candidates tried in order (default ``1``: ``Φ(s') − Φ(s)``).
    :raises ValueError: when the observed rewards are not of this form within ``tolerance``.
    """
    reward = np.asarray(reward, dtype=np.float64)
    n = reward.shape[0]
    if reward.shape != (n, n):
        raise ValueError(f"reward must be an (S, S) array, got shape {reward.shape}")
    seen = np.asarray(seen, dtype=bool)
    terminal = np.asarray(terminal, dtype=bool)
    if seen.shape != (n, n) or terminal.shape != (n,):
        raise ValueError(f"seen must be ({n}, {n}) and terminal ({n},), got {seen.shape} and {terminal.shape}")
    if not np.isfinite(tolerance) or tolerance < 0:
        raise ValueError(f"tolerance must be a finite number >= 0, got {tolerance!r}")
    discounts = _discounts(discount)
    w = np.ones((n, n)) if weight is None else np.asarray(weight, dtype=np.float64)
    w = np.where(seen, np.maximum(w, 1e-12), 0.0)

    def split_labels() -> np.ndarray:
        graph = seen if support is None else np.asarray(support, dtype=bool) | seen
        live = ~terminal
        graph = graph & live[:, None] & live[None, :]
        _, labels = connected_components(sp.csr_matrix(graph), directed=True, connection="strong")
        return labels.astype(np.int64)

    src, dst = np.nonzero(seen & ~terminal[:, None])
    return _search(n, (src, dst, reward[src, dst], w[src, dst]), terminal, split_labels, discounts, tolerance)


def fit_potential_pairs(
    n_states: int,
    src: np.ndarray,
    dst: np.ndarray,
    reward: np.ndarray,
    terminal: np.ndarray,
    support: tuple[np.ndarray, np.ndarray] | None = None,
    weight: np.ndarray | None = None,
    tolerance: float = DEFAULT_TOLERANCE,
    discount: DiscountLike = None,
) -> PotentialFit:
    """:func:`fit_potential` on a list of observed pairs instead of (S, S) arrays (the sparse path; same result).

    :param n_states: ``S``.
    :param src: (k,) sources of the observed pairs, sorted with ``dst`` by ``(src, dst)``, without repeats.
    :param dst: (k,) their landing states.
    :param reward: (k,) observed mean rewards ``g(s, s')``.
    :param terminal: (S,) bool.
    :param support: ``(src, dst)`` of the transitions deemed possible (default: the observed pairs).
    :param weight: (k,) weights of the observed pairs (default 1).
    :param tolerance: largest ``|observed − fitted|`` accepted.
    :param discount: as :func:`fit_potential`.
    :raises ValueError: when the observed rewards are not of this form within ``tolerance``.
    """
    n = int(n_states)
    src = np.asarray(src, dtype=np.int64)
    dst = np.asarray(dst, dtype=np.int64)
    reward = np.asarray(reward, dtype=np.float64)
    terminal = np.asarray(terminal, dtype=bool)
    if not (src.shape == dst.shape == reward.shape) or terminal.shape != (n,):
        raise ValueError(f"src, dst and reward must have one shape and terminal ({n},), got {src.shape}, {terminal.shape}")
    if not np.isfinite(tolerance) or tolerance < 0:
        raise ValueError(f"tolerance must be a finite number >= 0, got {tolerance!r}")
    discounts = _discounts(discount)
    w = np.ones(len(src)) if weight is None else np.maximum(np.asarray(weight, dtype=np.float64), 1e-12)
    live = ~terminal[src]

    def split_labels() -> np.ndarray:
        g_src, g_dst = (src, dst)
        if support is not None:
            g_src, g_dst = np.concatenate([support[0], src]), np.concatenate([support[1], dst])
        keep = ~terminal[g_src] & ~terminal[g_dst]
        graph = sp.csr_matrix((np.ones(int(keep.sum())), (g_src[keep], g_dst[keep])), shape=(n, n))
        _, labels = connected_components(graph, directed=True, connection="strong")
        return labels.astype(np.int64)

    return _search(n, (src[live], dst[live], reward[live], w[live]), terminal, split_labels, discounts, tolerance)
