"""The fitted landing-reward model of ``reward_model="potential"``: :class:`PotentialFit` and what it predicts.

``g(s, s') = c + γ Φ(s') − Φ(s)`` within a component, landing rewards ``h(ℓ)`` (flat) or ``κ(ℓ) − Φ(s)`` (shaped)
into terminal states and across components; :mod:`cfb_sb3.identification.reward_fit` describes the model and fits
it, :mod:`cfb_sb3.identification.reward_completion` draws the potentials it leaves undetermined.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PotentialFit"]


def _reach(
    piece_s: np.ndarray, level_s: np.ndarray, piece_t: np.ndarray, level_t: np.ndarray, offset: int, discount: float
) -> np.ndarray:
    """Whether ``c + γ Φ(t) − Φ(s)`` (``offset=1``) or ``κ(t) − Φ(s)`` (``offset=0``) is identified (the rules:
    :mod:`cfb_sb3.identification.reward_fit`)."""
    same = (piece_s == piece_t) & (piece_s >= 0)
    if discount == 1.0:
        return same
    pinned = (piece_s >= 0) & (piece_t >= 0) & np.isnan(level_s) & np.isnan(level_t)
    with np.errstate(invalid="ignore"):
        graded = same & (np.abs(level_t - level_s - offset) < 0.5)  # NaN levels compare False
    return pinned | graded


@dataclass(frozen=True)
class PotentialFit:
    """A fitted landing-reward model ``g(s, s')`` (the model: :mod:`cfb_sb3.identification.reward_fit`'s docstring).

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
