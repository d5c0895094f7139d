"""Landing rewards of never-observed transitions from a potential fit (``reward_model="potential"``).

Under ``Y ⊥ X, U | S, S'`` the reward is a function ``g(s, s')`` of the transition, identified only on
the pairs the data observed.  Many reward designs are a *potential difference* with a constant step
cost, ``g(s, s') = c + γ Φ(s') − Φ(s)`` (Ng et al.'s shaping, ``γ = 1`` or discounted, step costs, or
both), plus *landing rewards* that depend on where an episode-changing move lands: entering a terminal
state (lava −1, goal +1) or making irreversible progress (a key picked up), paid flat or together with
the shaping of that step.  This module fits that model on the observed pairs and predicts the unseen
ones, so that the counterfactual bootstrap gives the misaligned mass the reward of where it lands
instead of a random number in ``[a, b]`` (``docs/design.md``: with 69% of the local support's pairs
unseen on Windy Pick-Up-Key, uniform rewards made cycles pay and lava free).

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

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import lsmr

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


def _reach(
    piece_s: np.ndarray, level_s: np.ndarray, piece_t: np.ndarray, level_t: np.ndarray, offset: int, discount: float
) -> np.ndarray:
    """Whether ``c + γ Φ(t) − Φ(s)`` (``offset=1``) or ``κ(t) − Φ(s)`` (``offset=0``) is identified (module docstring)."""
    same = (piece_s == piece_t) & (piece_s >= 0)
    if discount == 1.0:
        return same
    pinned = (piece_s >= 0) & (piece_t >= 0) & np.isnan(level_s) & np.isnan(level_t)
    with np.errstate(invalid="ignore"):
        graded = same & (np.abs(level_t - level_s - offset) < 0.5)  # NaN levels compare False
    return pinned | graded


@dataclass(frozen=True)
class PotentialFit:
    """A fitted landing-reward model ``g(s, s')`` (see the module docstring).

    :param potential: (S,) ``Φ`` (meaningful up to what :attr:`piece` and :attr:`level` leave free).
    :param step_cost: the constant ``c`` (0 with ``γ < 1``: folded into ``Φ``).
    :param step_cost_identified: whether the data identify ``c`` (``γ = 1``: a self-loop or a directed cycle).
    :param component: (S,) component label of every state (all zeros when one potential explains the data).
    :param piece: (S,) label of the connected piece of observed within-component pairs and shaped landings
        (``-1``: none).
    :param landing: (S,) per landing state ``ℓ``: ``h(ℓ)`` where flat, ``κ(ℓ)`` where :attr:`landing_shaped`.
    :param landing_known: (S,) bool, where :attr:`landing` was observed.
    :param terminal: (S,) bool terminal mask the fit used.
    :param residual: largest ``|observed − fitted|`` over the observed pairs.
    :param worst_pair: the ``(s, s')`` with that residual (``None`` without observed pairs).
    :param n_pairs: observed pairs the fit explains.
    :param split: whether the component split was needed.
    :param discount: the shaping's ``γ``.
    :param landing_shaped: (S,) bool, the landing states whose arrivals earn ``κ(ℓ) − Φ(s)``.
    :param landing_piece: (S,) the piece a shaped landing state's ``κ`` belongs to (``-1``: none).
    :param level: (S,) ``γ < 1``: integer level ``d`` of the states in a piece that leaves ``Φ ∝ γ^(−d)`` free
        (NaN: a pinned piece or none); unused (zeros) with ``γ = 1``.
    :param landing_level: (S,) the level of each shaped landing's ``κ``, likewise.
    """

    potential: np.ndarray
    step_cost: float
    step_cost_identified: bool
    component: np.ndarray
    piece: np.ndarray
    landing: np.ndarray
    landing_known: np.ndarray
    terminal: np.ndarray
    residual: float
    worst_pair: tuple[int, int] | None
    n_pairs: int
    split: bool
    discount: float
    landing_shaped: np.ndarray
    landing_piece: np.ndarray
    level: np.ndarray
    landing_level: np.ndarray

    @property
    def n_states(self) -> int:
        return int(self.potential.shape[0])

    def predict(self) -> tuple[np.ndarray, np.ndarray]:
        """``(g, reached)``: (S, S) predicted landing rewards and the bool mask of pairs the fit determines."""
        n = self.n_states
        src_live = ~self.terminal
        phi, gam = self.potential, self.discount
        g = self.step_cost + gam * phi[None, :] - phi[:, None]
        piece, level = self.piece[:, None], self.level[:, None]
        same_comp = self.component[:, None] == self.component[None, :]
        inner = _reach(piece, level, self.piece[None, :], self.level[None, :], 1, gam)
        inner &= same_comp & src_live[:, None] & src_live[None, :]
        arrive = src_live[:, None] & ((~same_comp & src_live[None, :]) | self.terminal[None, :])
        cross = arrive & (self.landing_known & ~self.landing_shaped)[None, :]
        shaped = arrive & self.landing_shaped[None, :]
        shaped &= _reach(piece, level, self.landing_piece[None, :], self.landing_level[None, :], 0, gam)
        loops = np.diag(src_live & self.step_cost_identified)  # g(s, s) = c for every live state (γ = 1)
        out = np.where(inner, g, 0.0)
        out = np.where(cross, np.broadcast_to(self.landing[None, :], (n, n)), out)
        out = np.where(shaped, self.landing[None, :] - phi[:, None], out)
        out = np.where(loops, self.step_cost, out)
        return out, inner | cross | shaped | loops

    def predict_pairs(self, src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(g, reached)`` of the pairs ``src -> dst`` only: :meth:`predict` restricted to them (for large ``S``)."""
        src = np.asarray(src, dtype=np.int64)
        dst = np.asarray(dst, dtype=np.int64)
        src_live = ~self.terminal[src]
        phi, gam = self.potential, self.discount
        g = self.step_cost + gam * phi[dst] - phi[src]
        piece, level = self.piece[src], self.level[src]
        same_comp = self.component[src] == self.component[dst]
        inner = _reach(piece, level, self.piece[dst], self.level[dst], 1, gam) & same_comp & src_live & ~self.terminal[dst]
        arrive = src_live & ((~same_comp & ~self.terminal[dst]) | self.terminal[dst])
        cross = arrive & self.landing_known[dst] & ~self.landing_shaped[dst]
        shaped = arrive & self.landing_shaped[dst]
        shaped &= _reach(piece, level, self.landing_piece[dst], self.landing_level[dst], 0, gam)
        loops = (src == dst) & src_live & self.step_cost_identified
        out = np.where(inner, g, 0.0)
        out = np.where(cross, self.landing[dst], out)
        out = np.where(shaped, self.landing[dst] - phi[src], out)
        out = np.where(loops, self.step_cost, out)
        return out, inner | cross | shaped | loops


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


@dataclass(frozen=True)
class PotentialCompletion:
    """Potentials for the states the fit leaves undetermined, drawn inside the identified set.

    Under the potential model the unknowns are not the rewards of unseen pairs one by one but the
    potentials ``Φ(u)`` of states outside the fitted pieces: every cycle then earns exactly ``c`` per step,
    in every draw, whatever ``Φ(u)`` is (the paying cycles of independent pair rewards cannot arise).
    Each component's largest fitted piece anchors it; the other states get ``Φ`` layer by layer in
    breadth-first order over the support graph, each inside the interval that ``a ≤ c + Φ(s') − Φ(s) ≤ b``
    leaves given its already assigned neighbours (uniform in a draw, the interval's centre in
    :meth:`fill` without a generator).  Conflicting constraints (an empty interval) take its midpoint and
    the rewards are clipped to ``[a, b]``.  A fit with a discounted shaping (``γ < 1``) has no completion (no
    layers, no pairs): its undetermined pairs keep ``[a, b]`` (the completion's rewards are the plain differences
    ``c + Φ(s') − Φ(s)`` wherever a world is drawn, :mod:`cfb_sb3.posterior.row_draws` included).

    :param potential: (S,) fitted ``Φ`` on the anchored states (NaN elsewhere).
    :param step_cost: ``c``.
    :param reward_range: ``(a, b)``.
    :param layers: per layer ``(states (k,), neighbours (k, m), is_out_edge (k, m), valid (k, m))``.
    :param pair_src: sources of the pairs whose reward a completion determines.
    :param pair_dst: their landing states.
    """

    potential: np.ndarray
    step_cost: float
    reward_range: tuple[float, float]
    layers: tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], ...]
    pair_src: np.ndarray
    pair_dst: np.ndarray

    def fill(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """(S,) ``Φ`` with the undetermined states assigned (NaN where no anchor reaches)."""
        a, b = self.reward_range
        c = self.step_cost
        phi = self.potential.copy()
        for states, nbr, out, valid in self.layers:
            pn = phi[nbr]
            # u -> n: a <= c + Φ(n) − Φ(u) <= b;  n -> u: a <= c + Φ(u) − Φ(n) <= b
            lo_c = np.where(out, c + pn - b, a - c + pn)
            hi_c = np.where(out, c + pn - a, b - c + pn)
            ok = valid & np.isfinite(pn)
            lo = np.where(ok, lo_c, -np.inf).max(1)
            hi = np.where(ok, hi_c, np.inf).min(1)
            mid = 0.5 * (lo + hi)
            if rng is None:
                phi[states] = mid
            else:
                draw = lo + (hi - lo) * rng.random(len(states))
                phi[states] = np.where(lo <= hi, draw, mid)
        return phi

    @functools.cached_property
    def _prepared_layers(self) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], ...]:
        """Per layer ``(states, neighbours, lower offset, upper offset)``, pads repeating the first neighbour."""
        a, b = self.reward_range
        c = self.step_cost
        out = []
        for states, nbr, is_out, valid in self.layers:
            first = np.broadcast_to(nbr[:, :1], nbr.shape)
            lo = np.where(is_out, c - b, a - c)  # u -> n: Φ(u) >= c + Φ(n) - b;  n -> u: Φ(u) >= a - c + Φ(n)
            hi = np.where(is_out, c - a, b - c)
            out.append(
                (
                    states,
                    np.where(valid, nbr, first),
                    np.where(valid, lo, np.broadcast_to(lo[:, :1], lo.shape)),
                    np.where(valid, hi, np.broadcast_to(hi[:, :1], hi.shape)),
                )
            )
        return tuple(out)

    def fill_many(self, n: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """(n, S) potentials of ``n`` independent completions, each distributed as :meth:`fill`'s, drawn
        together layer by layer (a lazily drawn world needs one per world; the random stream differs from
        ``n`` calls of :meth:`fill`, and the bounds of each interval may differ from :meth:`fill`'s in the
        last bit)."""
        phi = np.repeat(self.potential[None, :], int(n), axis=0)
        for states, nbr, off_lo, off_hi in self._prepared_layers:
            pn = phi[:, nbr]
            lo = (pn + off_lo).max(-1)
            hi = (pn + off_hi).min(-1)
            if rng is None:
                phi[:, states] = 0.5 * (lo + hi)
                continue
            value = lo + (hi - lo) * rng.random(lo.shape)
            empty = lo > hi  # conflicting constraints: the midpoint
            if empty.any():
                value[empty] = 0.5 * (lo[empty] + hi[empty])
            phi[:, states] = value
        return phi

    def pair_rewards(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """Rewards ``clip(c + Φ(s') − Φ(s), a, b)`` of :attr:`pair_src` → :attr:`pair_dst` under one completion."""
        phi = self.fill(rng)
        a, b = self.reward_range
        return np.clip(self.step_cost + phi[self.pair_dst] - phi[self.pair_src], a, b)


def complete_potential(
    fit: PotentialFit, support: np.ndarray, known: np.ndarray, reward_range: tuple[float, float]
) -> PotentialCompletion:
    """The :class:`PotentialCompletion` of ``fit`` over an (S, S) bool ``support`` graph.

    :param fit: a fitted potential model.
    :param support: (S, S) bool, the transitions deemed possible.
    :param known: (S, S) bool, pairs whose reward is already identified (left out of the completion).
    :param reward_range: ``(a, b)``.
    """
    if fit.discount != 1.0:
        return _no_completion(fit, reward_range)
    live = ~fit.terminal
    support = np.asarray(support, dtype=bool)
    comp = fit.component
    edges = support & live[:, None] & live[None, :] & (comp[:, None] == comp[None, :])
    np.fill_diagonal(edges, False)
    anchored = _anchored(fit)
    phi = np.where(anchored, fit.potential, np.nan)
    undirected = edges | edges.T
    layers = []
    assigned = anchored.copy()
    while True:
        frontier = np.flatnonzero(~assigned & live & (undirected[:, assigned].any(1)))
        if len(frontier) == 0:
            break
        rows = []
        for u in frontier:
            outs = np.flatnonzero(edges[u] & assigned)
            ins = np.flatnonzero(edges[:, u] & assigned)
            rows.append((np.concatenate([outs, ins]), np.concatenate([np.ones(len(outs), bool), np.zeros(len(ins), bool)])))
        m = max(len(r[0]) for r in rows)
        nbr = np.zeros((len(frontier), m), dtype=np.int64)
        out = np.zeros((len(frontier), m), dtype=bool)
        valid = np.zeros((len(frontier), m), dtype=bool)
        for i, (nb, o) in enumerate(rows):
            nbr[i, : len(nb)], out[i, : len(nb)], valid[i, : len(nb)] = nb, o, True
        layers.append((frontier, nbr, out, valid))
        assigned[frontier] = True
    completed = assigned & ~anchored
    touch = (
        edges
        & ~np.asarray(known, dtype=bool)
        & (completed[:, None] | completed[None, :])
        & assigned[:, None]
        & assigned[None, :]
    )
    src, dst = np.nonzero(touch)
    return PotentialCompletion(phi, fit.step_cost, (float(reward_range[0]), float(reward_range[1])), tuple(layers), src, dst)


def _no_completion(fit: PotentialFit, reward_range: tuple[float, float]) -> PotentialCompletion:
    """The empty completion of a discounted fit (see :class:`PotentialCompletion`)."""
    empty = np.zeros(0, dtype=np.int64)
    phi = np.where(_anchored(fit), fit.potential, np.nan)
    return PotentialCompletion(phi, fit.step_cost, (float(reward_range[0]), float(reward_range[1])), (), empty, empty)


def _anchored(fit: PotentialFit) -> np.ndarray:
    """(S,) bool: the anchor of each component of the live states, its largest fitted piece, whose
    potentials the completion keeps (the other states get theirs drawn)."""
    comp, live = fit.component, ~fit.terminal
    anchored = np.zeros(fit.n_states, dtype=bool)
    for k in np.unique(comp[live]):
        pieces = fit.piece[(comp == k) & (fit.piece >= 0)]
        if len(pieces):
            anchored |= (fit.piece == np.bincount(pieces).argmax()) & (comp == k)
    return anchored


def complete_potential_pairs(
    fit: PotentialFit, src: np.ndarray, dst: np.ndarray, known: np.ndarray, reward_range: tuple[float, float]
) -> PotentialCompletion:
    """:func:`complete_potential` over a list of support pairs instead of (S, S) arrays (the sparse path; same result).

    :param fit: a fitted potential model.
    :param src: (k,) sources of the transitions deemed possible, sorted with ``dst`` by ``(src, dst)``, no repeats.
    :param dst: (k,) their landing states.
    :param known: (k,) bool, pairs whose reward is already identified.
    :param reward_range: ``(a, b)``.
    """
    if fit.discount != 1.0:
        return _no_completion(fit, reward_range)
    live = ~fit.terminal
    comp = fit.component
    src = np.asarray(src, dtype=np.int64)
    dst = np.asarray(dst, dtype=np.int64)
    keep = live[src] & live[dst] & (comp[src] == comp[dst]) & (src != dst)
    es, ed, e_known = src[keep], dst[keep], np.asarray(known, dtype=bool)[keep]
    rev = np.lexsort((es, ed))  # the same edges sorted by (dst, src): the in-edges of each state
    anchored = _anchored(fit)
    phi = np.where(anchored, fit.potential, np.nan)
    layers = []
    assigned = anchored.copy()
    while True:
        out_m = ~assigned[es] & assigned[ed]  # u -> n, n assigned
        in_m = ~assigned[ed[rev]] & assigned[es[rev]]  # n -> u
        frontier = np.unique(np.concatenate([es[out_m], ed[rev][in_m]]))
        frontier = frontier[live[frontier]]
        if len(frontier) == 0:
            break
        # neighbours per frontier state: its assigned out-neighbours (sorted), then its assigned in-neighbours
        o_u, o_n = es[out_m], ed[out_m]
        i_u, i_n = ed[rev][in_m], es[rev][in_m]
        owner = np.concatenate([o_u, i_u])
        nbrs = np.concatenate([o_n, i_n])
        is_out = np.concatenate([np.ones(len(o_u), bool), np.zeros(len(i_u), bool)])
        order = np.lexsort((~is_out, owner))  # stable: outs before ins, each sorted by neighbour
        owner, nbrs, is_out = owner[order], nbrs[order], is_out[order]
        row = np.searchsorted(frontier, owner)
        counts = np.bincount(row, minlength=len(frontier))
        pos = np.arange(len(owner)) - np.repeat(np.cumsum(counts) - counts, counts)
        m = int(counts.max())
        nbr = np.zeros((len(frontier), m), dtype=np.int64)
        out = np.zeros((len(frontier), m), dtype=bool)
        valid = np.zeros((len(frontier), m), dtype=bool)
        nbr[row, pos], out[row, pos], valid[row, pos] = nbrs, is_out, True
        layers.append((frontier, nbr, out, valid))
        assigned[frontier] = True
    completed = assigned & ~anchored
    touch = ~e_known & (completed[es] | completed[ed]) & assigned[es] & assigned[ed]
    return PotentialCompletion(
        phi, fit.step_cost, (float(reward_range[0]), float(reward_range[1])), tuple(layers), es[touch], ed[touch]
    )
