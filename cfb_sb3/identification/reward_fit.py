"""Landing rewards of never-observed transitions from a potential fit (``reward_model="potential"``).

Under ``Y ⊥ X, U | S, S'`` the reward is a function ``g(s, s')`` of the transition, identified only on
the pairs the data observed.  Many reward designs are a *potential difference* with a constant step
cost, ``g(s, s') = c + Φ(s') − Φ(s)`` (Ng et al.'s shaping, step costs, or both), plus *landing rewards*
that depend only on where an episode-changing move lands: entering a terminal state (lava −1, goal +1)
or making irreversible progress (a key picked up).  This module fits that model on the observed pairs
and predicts the unseen ones, so that the counterfactual bootstrap gives the misaligned mass the reward
of where it lands instead of a random number in ``[a, b]`` (``docs/design.md``: with 69% of the local support's
pairs unseen on Windy Pick-Up-Key, uniform rewards made cycles pay and lava free).

The model, fitted by :func:`fit_potential`:

* **terminal landings** ``s → s'`` with ``s'`` terminal: ``g = h(s')``, the observed reward of landing in
  ``s'`` (one value per terminal state, from every observed arrival);
* **within a component**: ``g = c + Φ(s') − Φ(s)``, ``Φ`` by sparse least squares
  (:func:`scipy.sparse.linalg.lsmr`) on the observed pairs, ``c`` shared by all pairs (identified by an
  observed self-loop or a directed cycle; where it is not, ``c = 0`` and :attr:`PotentialFit.step_cost_identified`
  is False).  ``Φ`` is determined up to a constant per connected piece of the observed pairs, so only
  pairs inside one piece are predicted;
* **between components** (only when a single potential does not explain the data): the components are
  the strongly connected components of the *support* graph (the transitions deemed possible), and a
  move into another component — progress that cannot be undone — earns ``h(s')``, the observed reward
  of entering ``s'`` from outside its component.

A single potential over every observed non-terminal pair is tried first; if its residual exceeds the
tolerance, the component split is tried; if that fails too, :func:`fit_potential` raises a
``ValueError`` naming the worst pair.  Pairs the fit cannot reach (another piece, a landing never
observed) are left to the caller (:class:`~cfb_sb3.posterior.sampler.PosteriorSampler` keeps ``[a, b]`` there).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import lsmr

__all__ = [
    "PotentialCompletion",
    "PotentialFit",
    "complete_potential",
    "complete_potential_pairs",
    "fit_potential",
    "fit_potential_pairs",
]

#: default largest ``|observed − fitted|`` reward the potential model may leave
DEFAULT_TOLERANCE = 1e-6


@dataclass(frozen=True)
class PotentialFit:
    """A fitted landing-reward model ``g(s, s')`` (see the module docstring).

    :param potential: (S,) ``Φ`` (meaningful up to a constant per :attr:`piece`).
    :param step_cost: the constant ``c``.
    :param step_cost_identified: whether the data identify ``c`` (a self-loop or a directed cycle).
    :param component: (S,) component label of every state (all zeros when one potential explains the data).
    :param piece: (S,) label of the connected piece of observed within-component pairs (``-1``: none).
    :param landing: (S,) ``h(s')``, the reward of landing in ``s'`` from another component or in a terminal state.
    :param landing_known: (S,) bool, where :attr:`landing` was observed.
    :param terminal: (S,) bool terminal mask the fit used.
    :param residual: largest ``|observed − fitted|`` over the observed pairs.
    :param worst_pair: the ``(s, s')`` with that residual (``None`` without observed pairs).
    :param n_pairs: observed pairs the fit explains.
    :param split: whether the component split was needed.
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

    @property
    def n_states(self) -> int:
        return int(self.potential.shape[0])

    def predict(self) -> tuple[np.ndarray, np.ndarray]:
        """``(g, reached)``: (S, S) predicted landing rewards and the bool mask of pairs the fit determines."""
        n = self.n_states
        src_live = ~self.terminal
        g = self.step_cost + self.potential[None, :] - self.potential[:, None]
        same_piece = (self.piece[:, None] == self.piece[None, :]) & (self.piece[:, None] >= 0)
        same_comp = self.component[:, None] == self.component[None, :]
        inner = same_piece & same_comp & src_live[:, None] & src_live[None, :]
        cross = src_live[:, None] & ((~same_comp & src_live[None, :]) | self.terminal[None, :])
        cross &= self.landing_known[None, :]
        loops = np.diag(src_live & self.step_cost_identified)  # g(s, s) = c for every live state
        out = np.where(inner, g, 0.0)
        out = np.where(cross, np.broadcast_to(self.landing[None, :], (n, n)), out)
        out = np.where(loops, self.step_cost, out)
        return out, inner | cross | loops

    def predict_pairs(self, src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(g, reached)`` of the pairs ``src -> dst`` only: :meth:`predict` restricted to them (for large ``S``)."""
        src = np.asarray(src, dtype=np.int64)
        dst = np.asarray(dst, dtype=np.int64)
        src_live = ~self.terminal[src]
        g = self.step_cost + self.potential[dst] - self.potential[src]
        same_piece = (self.piece[src] == self.piece[dst]) & (self.piece[src] >= 0)
        same_comp = self.component[src] == self.component[dst]
        inner = same_piece & same_comp & src_live & ~self.terminal[dst]
        cross = src_live & ((~same_comp & ~self.terminal[dst]) | self.terminal[dst]) & self.landing_known[dst]
        loops = (src == dst) & src_live & self.step_cost_identified
        out = np.where(inner, g, 0.0)
        out = np.where(cross, self.landing[dst], out)
        out = np.where(loops, self.step_cost, out)
        return out, inner | cross | loops


def _lsq(rows: np.ndarray, cols: np.ndarray, n_states: int, y: np.ndarray, w: np.ndarray, with_cost: bool):
    """Weighted least squares for ``c + Φ(s') − Φ(s) = y`` on pairs ``(rows, cols)``; returns ``(Φ, c, fitted)``."""
    k = len(y)
    idx = np.arange(k)
    n_cols = n_states + 1
    data = [np.ones(k), -np.ones(k)]
    r_idx = [idx, idx]
    c_idx = [cols, rows]
    if with_cost:
        data.append(np.ones(k))
        r_idx.append(idx)
        c_idx.append(np.full(k, n_states))
    a = sp.csr_matrix((np.concatenate(data), (np.concatenate(r_idx), np.concatenate(c_idx))), shape=(k, n_cols))
    sw = np.sqrt(w)
    aw = sp.diags(sw) @ a
    sol = lsmr(aw, y * sw, atol=1e-12, btol=1e-12, maxiter=20 * n_cols)[0]
    return sol[:n_states], float(sol[n_states]) if with_cost else 0.0, a @ sol


def _cost_identified(rows: np.ndarray, cols: np.ndarray, n_states: int) -> bool:
    """``c`` is identified unless some ``Φ`` gives ``Φ(s') − Φ(s) = 1`` on every pair (a graded graph)."""
    if len(rows) == 0:
        return False
    if np.any(rows == cols):
        return True
    ones = np.ones(len(rows))
    _, _, fitted = _lsq(rows, cols, n_states, ones, ones, with_cost=False)
    return bool(np.max(np.abs(fitted - 1.0)) > 1e-6)


def _pieces(rows: np.ndarray, cols: np.ndarray, n_states: int) -> np.ndarray:
    """Label of the weakly connected piece of the observed pairs for every state (``-1``: in no pair)."""
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_states, n_states))
    _, labels = connected_components(graph, directed=False)
    touched = np.zeros(n_states, dtype=bool)
    touched[rows] = True
    touched[cols] = True
    return np.where(touched, labels, -1)


def _fit(
    reward: np.ndarray,
    seen: np.ndarray,
    weight: np.ndarray,
    terminal: np.ndarray,
    component: np.ndarray,
) -> PotentialFit:
    src, dst = np.nonzero(seen & ~terminal[:, None])
    return _fit_pairs(reward.shape[0], src, dst, reward[src, dst], weight[src, dst], terminal, component)


def _fit_pairs(
    n: int,
    src: np.ndarray,
    dst: np.ndarray,
    y: np.ndarray,
    w: np.ndarray,
    terminal: np.ndarray,
    component: np.ndarray,
) -> PotentialFit:
    """The fit on observed pairs ``src -> dst`` from live sources (sorted by ``(src, dst)``), rewards ``y``, weights ``w``."""
    comp_src, comp_dst = component[src], component[dst]
    landing_pair = terminal[dst] | (comp_src != comp_dst)
    inner = ~landing_pair
    # landing rewards h(s'): weighted mean of the observed arrivals of each kind
    landing = np.zeros(n)
    mass = np.zeros(n)
    np.add.at(landing, dst[landing_pair], (w * y)[landing_pair])
    np.add.at(mass, dst[landing_pair], w[landing_pair])
    landing_known = mass > 0
    landing = np.divide(landing, mass, out=np.zeros(n), where=landing_known)

    ir, ic = src[inner], dst[inner]
    identified = _cost_identified(ir, ic, n)
    phi, cost, fitted_inner = (
        _lsq(ir, ic, n, y[inner], w[inner], with_cost=identified) if inner.any() else (np.zeros(n), 0.0, np.zeros(0))
    )
    fitted = np.empty_like(y)
    fitted[inner] = fitted_inner
    fitted[landing_pair] = landing[dst[landing_pair]]
    err = np.abs(fitted - y)
    worst = int(np.argmax(err)) if len(err) else -1
    return PotentialFit(
        potential=phi,
        step_cost=cost,
        step_cost_identified=identified,
        component=component,
        piece=_pieces(ir, ic, n),
        landing=landing,
        landing_known=landing_known,
        terminal=terminal.copy(),
        residual=float(err[worst]) if worst >= 0 else 0.0,
        worst_pair=(int(src[worst]), int(dst[worst])) if worst >= 0 else None,
        n_pairs=len(y),
        split=bool(component.max(initial=0) > 0),
    )


def fit_potential(
    reward: np.ndarray,
    seen: np.ndarray,
    terminal: np.ndarray,
    support: np.ndarray | None = None,
    weight: np.ndarray | None = None,
    tolerance: float = DEFAULT_TOLERANCE,
) -> PotentialFit:
    """Fit ``g(s, s') = c + Φ(s') − Φ(s)`` with landing rewards (module docstring) to observed transitions.

    :param reward: (S, S) observed mean reward ``g(s, s')`` (read where ``seen``).
    :param seen: (S, S) bool, the observed pairs.
    :param terminal: (S,) bool, terminal states (landing in one earns its landing reward).
    :param support: (S, S) bool, the transitions deemed possible (their strongly connected components
        define the components of the split; default: the observed pairs).
    :param weight: (S, S) weights of the observed pairs (e.g. their counts; default 1).
    :param tolerance: largest ``|observed − fitted|`` accepted.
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
    w = np.ones((n, n)) if weight is None else np.asarray(weight, dtype=np.float64)
    w = np.where(seen, np.maximum(w, 1e-12), 0.0)

    single = _fit(reward, seen, w, terminal, np.zeros(n, dtype=np.int64))
    if single.residual <= tolerance:
        return single
    graph = seen if support is None else np.asarray(support, dtype=bool) | seen
    live = ~terminal
    graph = graph & live[:, None] & live[None, :]
    _, labels = connected_components(sp.csr_matrix(graph), directed=True, connection="strong")
    split = _fit(reward, seen, w, terminal, labels.astype(np.int64))
    if split.residual <= tolerance:
        return split
    best = min((single, split), key=lambda f: f.residual)
    s, s2 = best.worst_pair if best.worst_pair is not None else (-1, -1)
    raise ValueError(
        f"the observed rewards are not a potential difference c + Phi(s') - Phi(s) with landing rewards: the pair "
        f"(s={s}, s'={s2}) with observed reward {reward[s, s2]:.6g} is off by {best.residual:.3g} (tolerance "
        f"{tolerance:g}); use reward_model='transition' (unseen pairs uniform in [a, b]) or 'manski' (Eqs. 7-8), "
        f"or raise the tolerance"
    )


def fit_potential_pairs(
    n_states: int,
    src: np.ndarray,
    dst: np.ndarray,
    reward: np.ndarray,
    terminal: np.ndarray,
    support: tuple[np.ndarray, np.ndarray] | None = None,
    weight: np.ndarray | None = None,
    tolerance: float = DEFAULT_TOLERANCE,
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
    w = np.ones(len(src)) if weight is None else np.maximum(np.asarray(weight, dtype=np.float64), 1e-12)
    live = ~terminal[src]
    args = (src[live], dst[live], reward[live], w[live])
    single = _fit_pairs(n, *args, terminal, np.zeros(n, dtype=np.int64))
    if single.residual <= tolerance:
        return single
    g_src, g_dst = (src, dst) if support is None else (np.concatenate([support[0], src]), np.concatenate([support[1], dst]))
    keep = ~terminal[g_src] & ~terminal[g_dst]
    graph = sp.csr_matrix((np.ones(int(keep.sum())), (g_src[keep], g_dst[keep])), shape=(n, n))
    _, labels = connected_components(graph, directed=True, connection="strong")
    split = _fit_pairs(n, *args, terminal, labels.astype(np.int64))
    if split.residual <= tolerance:
        return split
    best = min((single, split), key=lambda f: f.residual)
    s, s2 = best.worst_pair if best.worst_pair is not None else (-1, -1)
    at = np.flatnonzero((src == s) & (dst == s2))
    value = float(reward[at[0]]) if at.size else float("nan")
    raise ValueError(
        f"the observed rewards are not a potential difference c + Phi(s') - Phi(s) with landing rewards: the pair "
        f"(s={s}, s'={s2}) with observed reward {value:.6g} is off by {best.residual:.3g} (tolerance "
        f"{tolerance:g}); use reward_model='transition' (unseen pairs uniform in [a, b]) or 'manski' (Eqs. 7-8), "
        f"or raise the tolerance"
    )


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
    the rewards are clipped to ``[a, b]``.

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
