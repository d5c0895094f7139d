"""Potentials for the states a potential fit leaves undetermined (``reward_model="potential"``).

:class:`PotentialCompletion` draws them inside the identified set, so every cycle earns exactly ``c`` per step in
every drawn world; :func:`complete_potential` builds it from (S, S) arrays, :func:`complete_potential_pairs` from a
list of support pairs (the sparse path).  The fit itself is :mod:`cfb_sb3.identification.reward_fit`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from cfb_sb3.identification.reward_potential import PotentialFit

__all__ = ["PotentialCompletion", "complete_potential", "complete_potential_pairs"]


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
