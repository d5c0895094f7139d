"""Known-mechanism identification (``bounds="mechanism"``): the interventional model when ``f_S`` is declared.

The Manski bounds (Eqs. 5–6) assume nothing about how ``s'`` arises from ``(s, x, u)``.  The paper's Example 1
states more: ``S' ← S + X + U``, a known structural function ``f(s, x, u)`` over a finite noise set ``U`` whose
law ``P(u | s)`` is unknown.  Declaring ``f`` identifies the noise law from the demonstrations (exactly where
``f(s, x, ·)`` is injective, partly elsewhere), and every row of the interventional model, tried or not, follows.
The declared ``f`` as a checked table, and the data's consistency with it: :mod:`cfb_sb3.posterior.mechanism_table`
(re-exported here).

Derivation
----------
Fix a non-terminal state ``s``.  The CMDP (Definition 1) draws ``U_t ~ P(u | s)`` afresh given ``S_t = s``
(exogenous: independent of the past, hence of the demonstrator's type, given ``S_t``); the demonstrator acts by
an unknown behaviour ``P(x | s, u)`` (``f_X``, possibly a per-episode mixture of types) and
``S_{t+1} = f(s, x, u)``.  Write the unknown joint

* (M0) ``J(x, u) = P(x, u | s) = P(u | s) P(x | s, u) ≥ 0``.

The data show

* (M1) ``P(s', x | s) = Σ_u P(u | s) P(x | s, u) 1[f(s, x, u) = s'] = Σ_{u ∈ G(x, s')} J(x, u)``, with the preimage
  ``G(x, s') = {u : f(s, x, u) = s'}``; for one ``x`` the sets ``G(x, ·)`` partition ``U``.

The noise law is ``J``'s marginal over *all* actions, and an untried action (``p(x | s) = Σ_u J(x, u) = 0``) has
``J(x, ·) = 0``:

* (M2) ``P(u | s) = Σ_{x: p(x | s) > 0} J(x, u)``.

The interventional model is Eq. (1) with the declared ``f`` — the *same* ``P(u | s)`` under every action, which is
what carries the tried actions' information to the untried ones (Eq. (12)'s misaligned term
``Σ_{u: f_X(s, u) ≠ x} 1[f(s, x, u) = s'] P(u | s)`` is now a function of ``P(u | s)``):

* (M3) ``T(s, x, s') = P(s' | s, do(x)) = Σ_u P(u | s) 1[f(s, x, u) = s']``.

Nothing else constrains ``J`` (the behaviour is free), so the identified set of ``P(· | s)`` is the image under (M2)
of the ``J`` satisfying (M0)–(M1):

* (M4) ``Q(s) = {Σ_x J(x, ·) : J ≥ 0, Σ_{u ∈ G(x, t)} J(x, u) = P(t, x | s) for every tried x and every t}``,

a polytope: the Minkowski sum over the tried actions of products of scaled simplices (each observed mass
``P(t, x | s)`` is split freely over its preimage ``G(x, t)``).  Hence

* ``f(s, x, ·)`` injective on every tried ``x``: every ``G`` is a singleton, ``J(x, u) = P(f(s, x, u), x | s)`` and
  ``P(u | s) = Σ_x p(x | s) P(u | s, x)`` is point-identified;
* (M5) the exact per-``u`` projections of ``Q(s)`` (its *width*; no LP needed):
  ``max q(u) = Σ_x P(f(s, x, u), x | s)`` and ``min q(u) = Σ_x P(f(s, x, u), x | s) 1[|G(x, f(s, x, u))| = 1]``;
  and of (M3): ``max T(s, x', s'') = Σ_{(x, t): G(x, t) ∩ G(x', s'') ≠ ∅} P(t, x | s)``,
  ``min T(s, x', s'') = Σ_{(x, t): G(x, t) ⊆ G(x', s'')} P(t, x | s)``;
* whether a given ``q`` lies in ``Q(s)`` is a transportation problem (supplies ``m(x, t) = P(t, x | s)`` on the
  groups, demands ``q(u)``, equal totals); by the supply–demand theorem (Gale 1957; Hall's condition)
  (M8) ``q ∈ Q(s)`` iff ``Σ_{(x, t): G(x, t) ⊆ A} m(x, t) ≤ Σ_{u ∈ A} q(u)`` for every ``A ⊆ U``
  (:meth:`MechanismBounds.noise_residual`; a linear programme for large ``U``);
* an observed ``(s, x, s')`` with ``G(x, s') = ∅`` contradicts ``f``: a ``ValueError`` names it;
* a state without observed decisions has ``Q(s) = Δ(U)``.

Sampling
--------
Put a Dirichlet(α) prior on the joint ``P(x, u | s)`` over its ``X · U`` cells (the canonical-model posterior of
Zhang, Tian & Bareinboim 2022, cited in §3.1, with ``U`` the declared noise set; ``α = prior``, default 1).  The
likelihood of the counts ``n(s, x, t)`` depends on ``J`` only through the group masses ``m(x, t) = Σ_{u ∈ G(x, t)}
J(x, u)`` (M1); by the Dirichlet's aggregation property the masses are a priori ``Dirichlet(α |G(x, t)|)`` and the
within-group split is independent of them, so the posterior is conjugate:

* (M7) ``m(x, ·) ~ Dirichlet(n(s, x, t) + α |G(x, t)|)`` jointly over all ``(x, t)`` with ``G(x, t) ≠ ∅``, untried
  actions included (the prior's share), and
* (M6) ``J(x, ·)|_{G(x, t)} = m(x, t) · Dirichlet(1 over G(x, t))``, ``q = Σ_x J(x, ·)``, ``T`` by (M3)

(the within-group split is drawn from Dirichlet(1) whatever α: in the infinite-data limit the posterior is uniform
on the fibre of (M1), a product of scaled simplices).  With exact statistics (no counts) the masses are
``m = P(t, x | s)``: every draw of (M6) lies in ``Q(s)`` and the draws cover it (a point mass where ``Q(s)`` is a
point).  From data the identified set is that of the posterior-mean masses ``(n + α|G|) / (N + α X U)`` (``α = 0``:
the plug-in ``n / N``), and with ``finite_sample=True`` each draw first draws the masses by (M7) (``α = 0``: the
Bayesian bootstrap ``Dirichlet(n)`` over the observed cells that :class:`~cfb_sb3.PosteriorSampler` uses), so the
draws also carry the estimate's sampling spread.  The prior matters where a state has few decisions: with
``α = 0`` one observed calm step makes a state's wind a point mass on "calm" (why ``α = 1`` is the default:
``docs/design.md``).  States without decisions have ``Q(s) = Δ(U)`` and draw ``q ~ Dirichlet(1)``.
:meth:`MechanismBounds.mean_model` is the expectation of a draw: the mean masses, each group's mass split evenly
over its preimage.

Rewards (first version)
-----------------------
The rewards are those of the existing dense bounds: :func:`mechanism_bounds` builds a :class:`~cfb_sb3.CausalBounds`
from the same statistics (:func:`~cfb_sb3.manski_bounds`, with the mechanism's image ``{f(s, x, u)}`` as the
support and the given ``reward_model``) and a :class:`~cfb_sb3.PosteriorSampler` over it, and takes from its draws
the landing reward ``g(s, s')`` (``reward_model="potential"`` or ``"transition"``, with its ``unseen_reward``
rule), so that ``transition_reward[s, x, s'] = g(s, s')`` and ``R = Σ_s' T g`` under the mechanism's ``T``.  With
``reward_model="manski"`` ``R`` is that sampler's Eqs. (7)–(8) draw and ignores the mechanism.  A declared
``f_Y(s, x, u)`` could be identified like ``f_S``; that is not done here (what a single draw's rewards cost a
planner: ``docs/design.md``).

Observed terminal states are absorbing with zero reward, as in every model of the package.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import numpy.typing as npt
from scipy.optimize import linprog

from cfb_sb3.core.cmdp import TabularCMDP, TabularModel
from cfb_sb3.identification.bounds import CausalBounds, ObservationalStatistics, manski_bounds, statistics_from_data
from cfb_sb3.identification.observations import DataLike, Terminal
from cfb_sb3.posterior.mechanism_table import Mechanism, _group_sizes, check_consistent, mechanism_table
from cfb_sb3.posterior.sampler import PosteriorSampler

__all__ = ["Mechanism", "MechanismBounds", "check_consistent", "mechanism_bounds", "mechanism_table"]


def _nonnegative(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating) or not value >= 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    if not np.isfinite(value):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


class MechanismBounds:
    """The identified set of one task's interventional model under a declared mechanism, and draws from it.

    Built by :func:`mechanism_bounds` (see the module docstring for the derivation, (M0)–(M6)).  It offers the
    sampler interface of :class:`~cfb_sb3.PosteriorSampler` (:meth:`sample`, :meth:`mean_model`, ``n_states``,
    ``n_actions``), so it can stand where a model source is expected.

    :param mechanism: (S, X, U) integer table ``f(s, x, u)`` (:func:`~cfb_sb3.posterior.mechanism_table.mechanism_table`).
    :param statistics: the observational statistics (dense :class:`~cfb_sb3.ObservationalStatistics`).
    :param reward_bounds: the dense bounds whose reward estimate the models take (module docstring, "Rewards").
    :param finite_sample: draw the group masses from their posterior given the counts (M7) before (M6) (needs counts).
    :param unseen_reward: ``"uniform"`` or ``"lower"``: the landing reward of pairs with no identified reward, as
        :class:`~cfb_sb3.PosteriorSampler`'s (``"lower"`` for planning on :meth:`mean_model`).
    :param initial: (S,) initial distribution of the models (default: the statistics' empirical one).
    :param seed: seed of the generator used when :meth:`sample` gets no ``rng``.
    :param prior: ``α ≥ 0``, the Dirichlet pseudo-count of every ``(x, u)`` cell of ``P(x, u | s)`` (M7); used only with
        counts (exact statistics have none).
    :raises ValueError: when the data contradict ``mechanism`` (naming the first ``(s, x, s')`` no ``u`` explains).
    """

    #: what :attr:`kind` reports (``CausalBounds.kind`` is ``"manski"`` or ``"weak"``)
    kind = "mechanism"

    def __init__(
        self,
        mechanism: np.ndarray,
        statistics: ObservationalStatistics,
        reward_bounds: CausalBounds,
        finite_sample: bool = False,
        unseen_reward: str = "uniform",
        initial: np.ndarray | None = None,
        seed: int | None = None,
        prior: float = 1.0,
    ) -> None:
        if not isinstance(statistics, ObservationalStatistics):
            raise ValueError(f"statistics must be dense ObservationalStatistics, got {type(statistics).__name__}")
        if not isinstance(reward_bounds, CausalBounds):
            raise ValueError(f"reward_bounds must be a CausalBounds, got {type(reward_bounds).__name__}")
        n_s, n_x = statistics.n_states, statistics.n_actions
        table = mechanism_table(mechanism, n_s, n_x)
        if (reward_bounds.n_states, reward_bounds.n_actions) != (n_s, n_x):
            raise ValueError(
                f"reward_bounds have (S, X)={(reward_bounds.n_states, reward_bounds.n_actions)}, statistics {(n_s, n_x)}"
            )
        if not isinstance(finite_sample, bool | np.bool_):
            raise ValueError(f"finite_sample must be True or False, got {finite_sample!r}")
        if finite_sample and statistics.counts is None:
            raise ValueError("finite_sample=True needs counts: build the bounds from data, not exact statistics")
        if unseen_reward not in ("lower", "uniform"):
            raise ValueError(f"unseen_reward must be 'lower' or 'uniform', got {unseen_reward!r}")
        self.mechanism = table
        self.statistics = statistics
        self.reward_bounds = reward_bounds
        self.finite_sample = bool(finite_sample)
        self.unseen_reward = unseen_reward
        self.rng = np.random.default_rng(seed)
        self.terminal = statistics.terminal.copy()
        #: (S,) bool: the non-terminal states with observed decisions (``Q(s) = Δ(U)`` elsewhere)
        self.decided = ~self.terminal & (statistics.p_x.sum(1) > 0)
        joint = np.where(self.decided[:, None, None], statistics.joint, 0.0)
        totals = joint.sum((1, 2))
        off = self.decided & ~np.isclose(totals, 1.0, atol=1e-6)
        if off.any():
            s = int(np.flatnonzero(off)[0])
            raise ValueError(f"statistics: p(s', x | s) of state {s} sums to {totals[s]!r}, expected 1")
        n_u = table.shape[2]
        s_idx, x_idx, _ = np.indices(table.shape)
        self._key = (s_idx * n_x + x_idx) * n_s + table  # (S, X, U) flat index of (s, x, f(s, x, u)) in (S, X, S)
        self._size = _group_sizes(table)  # |G(x, t)|
        check_consistent(table, statistics)
        self.prior = _nonnegative("prior", prior)
        self._concentration: np.ndarray | None = None
        if statistics.counts is not None:  # (M7): the masses' posterior Dirichlet(n(s, x, t) + α |G(x, t)|)
            conc = statistics.counts + self.prior * self._size
            conc = np.where(self.decided[:, None, None], conc, 0.0)
            self._concentration = conc
            tot = conc.sum((1, 2), keepdims=True)
            joint = np.divide(conc, tot, out=np.zeros_like(conc), where=tot > 0)  # its mean
        self._joint = joint
        self._group_mass = joint.reshape(-1)[self._key]  # (S, X, U) P(f(s, x, u), x | s)
        self._group_size = self._size.reshape(-1)[self._key]  # (S, X, U) |G(x, f(s, x, u))|
        # (M5): the exact per-u projections of Q(s)
        lower = np.where(self._group_size == 1, self._group_mass, 0.0).sum(1)
        upper = self._group_mass.sum(1)
        self.noise_lower = np.where(self.decided[:, None], lower, 0.0)
        self.noise_upper = np.where(self.decided[:, None], np.minimum(upper, 1.0), 1.0)
        self.transition_lower, self.transition_upper = self._transition_bounds()
        if initial is None:
            initial = statistics.initial
        initial = np.asarray(initial, dtype=np.float64)
        if initial.shape != (n_s,) or np.any(initial < 0) or not np.isclose(initial.sum(), 1.0):
            raise ValueError(f"initial must be a probability vector of shape ({n_s},), got shape {initial.shape}")
        self.initial = initial.copy()
        self._reward_sampler = PosteriorSampler(reward_bounds, initial=self.initial, unseen_reward=unseen_reward)
        self._n_noise = n_u

    # ------------------------------------------------------------------ sizes and the identified set
    @property
    def n_states(self) -> int:
        return self.statistics.n_states

    @property
    def n_actions(self) -> int:
        return self.statistics.n_actions

    @property
    def n_noise(self) -> int:
        """``|U|``, the number of noise values."""
        return self._n_noise

    @property
    def reward_model(self) -> str:
        return self.reward_bounds.reward_model

    @property
    def reward_range(self) -> tuple[float, float]:
        return self.statistics.reward_range

    @property
    def width(self) -> np.ndarray:
        """(S, U) ``max q(u) − min q(u)`` over the identified set ``Q(s)`` (M5); ``1`` in states without decisions."""
        return self.noise_upper - self.noise_lower

    @property
    def max_width(self) -> float:
        """The largest :attr:`width` over the states with decisions (``0``: the noise law is point-identified)."""
        return float(self.width[self.decided].max()) if self.decided.any() else 1.0

    @property
    def identified(self) -> np.ndarray:
        """(S,) bool: the states with decisions whose noise law ``P(· | s)`` is point-identified."""
        return self.decided & np.all(self.width <= 1e-12, axis=1)

    @property
    def reachable(self) -> np.ndarray:
        """(S, X, S) bool: ``∃ u: f(s, x, u) = s'`` (the support handed to the reward bounds)."""
        return self._size > 0

    def _transition_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(M5) for (M3): elementwise bounds on ``T`` over the identified set."""
        f = self.mechanism
        n_s, n_x, n_u = f.shape
        cells = n_s * n_x * n_s
        lower = np.zeros(cells)
        upper = np.zeros(cells)
        # states with decisions: over (s, x, x', u), the group g = (s, x, f(s, x, u)) meets (s, x', f(s, x', u))
        s_i, x_i, xp_i, u_i = np.indices((n_s, n_x, n_x, n_u)).reshape(4, -1)
        g = (s_i * n_x + x_i) * n_s + f[s_i, x_i, u_i]
        tgt = (s_i * n_x + xp_i) * n_s + f[s_i, xp_i, u_i]
        mass = self._joint.reshape(-1)
        keep = mass[g] > 0
        pairs = np.unique(g[keep] * cells + tgt[keep])
        pg, pt = pairs // cells, pairs % cells
        np.add.at(upper, pt, mass[pg])
        # g ⊆ G(x', s'') iff g meets exactly one target of action x'
        gx = pg * n_x + (pt // n_s) % n_x
        keys, n_targets = np.unique(gx, return_counts=True)
        single = np.isin(gx, keys[n_targets == 1])
        np.add.at(lower, pt[single], mass[pg[single]])
        lower = lower.reshape(n_s, n_x, n_s)
        upper = np.minimum(upper.reshape(n_s, n_x, n_s), 1.0)
        # states without decisions: q ∈ Δ(U)
        free = ~self.decided & ~self.terminal
        lower[free] = (self._size[free] == n_u).astype(float)
        upper[free] = (self._size[free] > 0).astype(float)
        term = np.flatnonzero(self.terminal)
        for arr in (lower, upper):
            arr[term] = 0.0
            arr[term, :, term] = 1.0
        return lower, upper

    # ------------------------------------------------------------------ noise laws and the models they give
    def _check_noise(self, noise: npt.ArrayLike) -> np.ndarray:
        q = np.asarray(noise, dtype=np.float64)
        shape = (self.n_states, self.n_noise)
        if q.shape != shape:
            raise ValueError(f"noise law must have shape (S, U)={shape}, got {q.shape}")
        if not np.all(np.isfinite(q)) or np.any(q < -1e-12):
            s = int(np.argwhere(~np.isfinite(q) | (q < -1e-12))[0][0])
            raise ValueError(f"noise law row {s} is not a probability vector: {q[s].tolist()}")
        sums = q.sum(1)
        off = ~self.terminal & ~np.isclose(sums, 1.0, atol=1e-8)
        if off.any():
            s = int(np.flatnonzero(off)[0])
            raise ValueError(f"noise law row {s} sums to {sums[s]!r}, expected 1")
        return q

    def transition(self, noise: npt.ArrayLike) -> np.ndarray:
        """(S, X, S) ``T`` of a noise law by (M3), observed terminal states absorbing.

        :param noise: (S, U) ``P(u | s)`` (rows of terminal states are ignored).
        """
        q = self._check_noise(noise)
        n_s, n_x, _ = self.mechanism.shape
        weights = np.broadcast_to(q[:, None, :], self.mechanism.shape)
        T = np.bincount(self._key.ravel(), weights=weights.ravel(), minlength=n_s * n_x * n_s).reshape(n_s, n_x, n_s)
        term = np.flatnonzero(self.terminal)
        T[term] = 0.0
        T[term, :, term] = 1.0
        return T

    def noise_residual(self, noise: npt.ArrayLike, method: str = "auto") -> np.ndarray:
        """(S,) how far a noise law is from the identified set ``Q(s)`` (M4): ``0`` inside, positive outside (and ``0``
        in states without decisions or terminal ones).

        :param noise: (S, U) ``P(u | s)``.
        :param method: ``"hall"``: the largest violation of the supply–demand (Hall / Gale) condition of the
            transportation problem, ``max_A (Σ_{(x, t): G(x, t) ⊆ A} m(x, t) − q(A))⁺`` over the ``2^U`` subsets ``A``
            of ``U`` (exact and vectorised; (M8) in the module docstring); ``"lp"``: the least ``L1`` violation of
            (M1)–(M2) over ``J ≥ 0``, one linear programme per partly identified state; ``"auto"`` (default):
            ``"hall"`` for ``U ≤ 10``, else ``"lp"``.
        """
        if method not in ("auto", "hall", "lp"):
            raise ValueError(f"method must be 'auto', 'hall' or 'lp', got {method!r}")
        q = self._check_noise(noise)
        if method == "hall" or (method == "auto" and self.n_noise <= 10):
            return self._residual_hall(q)
        out = np.zeros(self.n_states)
        point = self.identified
        out[point] = np.abs(q[point] - self.noise_lower[point]).sum(1)
        for s in np.flatnonzero(self.decided & ~point):
            out[s] = self._residual_lp(int(s), q[s])
        return out

    def _residual_hall(self, q: np.ndarray) -> np.ndarray:
        """(M8): per state, ``max_A (mass of the groups inside A − q(A))⁺``."""
        n_s, n_x, n_u = self.mechanism.shape
        if n_u > 20:
            raise ValueError(f"method='hall' enumerates 2^U subsets; U={n_u} is too many, use method='lp'")
        bits = (1 << np.arange(n_u)).astype(np.int64)
        group_bits = np.bincount(self._key.ravel(), weights=np.broadcast_to(bits, self.mechanism.shape).ravel(),
                                 minlength=n_s * n_x * n_s).astype(np.int64)  # fmt: skip
        member_bits = group_bits[self._key]  # (S, X, U) the bits of the group that u belongs to under x
        weight = (self._group_mass / self._group_size).reshape(n_s, -1)  # each group's mass, once over its members
        subsets = np.arange(1 << n_u, dtype=np.int64)
        out = np.zeros(n_s)
        for s in np.flatnonzero(self.decided):
            inside = (member_bits[s].reshape(-1, 1) & ~subsets) == 0  # (X * U, 2^U): the group lies in A
            group_mass = weight[s] @ inside
            demand = ((subsets[:, None] & bits) > 0) @ q[s]
            out[s] = max(float((group_mass - demand).max()), 0.0)
        return out

    def _residual_lp(self, s: int, q: np.ndarray) -> float:
        f = self.mechanism[s]
        n_u = f.shape[1]
        tried = np.flatnonzero(self._joint[s].sum(-1) > 0)
        groups = [(x, t) for x in tried for t in np.unique(f[x])]
        n_j = len(tried) * n_u
        n_eq = len(groups) + n_u
        a_eq = np.zeros((n_eq, n_j))
        b_eq = np.zeros(n_eq)
        for row, (x, t) in enumerate(groups):
            k = int(np.flatnonzero(tried == x)[0])
            a_eq[row, k * n_u : (k + 1) * n_u] = f[x] == t  # (M1)
            b_eq[row] = self._joint[s, x, t]
        for u in range(n_u):
            a_eq[len(groups) + u, u::n_u] = 1.0  # (M2)
            b_eq[len(groups) + u] = q[u]
        slack = np.hstack([np.eye(n_eq), -np.eye(n_eq)])
        cost = np.concatenate([np.zeros(n_j), np.ones(2 * n_eq)])
        res = linprog(cost, A_eq=np.hstack([a_eq, slack]), b_eq=b_eq, bounds=(0, None), method="highs")
        if res.status != 0:  # pragma: no cover - the LP is always feasible (slacks) and bounded (cost >= 0)
            raise RuntimeError(f"linprog failed on state {s}: {res.message}")
        return float(res.fun)

    def contains_noise(self, noise: npt.ArrayLike, atol: float = 1e-7) -> bool:
        """Whether a noise law lies in the identified set ``Q(s)`` of every state (M4), to ``atol``.

        :param noise: (S, U) ``P(u | s)``.
        :param atol: largest accepted :meth:`noise_residual`.
        """
        return bool(np.all(self.noise_residual(noise) <= atol))

    def contains(self, transition: np.ndarray, atol: float = 1e-9) -> bool:
        """Whether a transition ``T`` lies inside the elementwise bounds (M5) of (M3) (a necessary condition for
        membership; :meth:`contains_noise` is the exact test on the noise law)."""
        T = np.asarray(transition, dtype=np.float64)
        if T.shape != self.transition_lower.shape:
            raise ValueError(f"transition must have shape (S, X, S)={self.transition_lower.shape}, got {T.shape}")
        return bool(np.all(T >= self.transition_lower - atol) and np.all(T <= self.transition_upper + atol))

    def sample_noise(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """(S, U) one noise law drawn by (M6) (with the counts' posterior first when ``finite_sample``).

        :param rng: generator to draw with (default: this object's own).
        """
        rng = self.rng if rng is None else rng
        n_s, n_x, _ = self.mechanism.shape
        joint = self._joint
        if self.finite_sample:
            conc = self._concentration
            assert conc is not None  # checked in __init__
            mask = conc > 0
            w = np.zeros(conc.shape)
            w[mask] = rng.standard_gamma(conc[mask])  # (M7)
            tot = w.sum((1, 2), keepdims=True)
            joint = np.divide(w, tot, out=np.zeros_like(w), where=tot > 0)
        e = rng.standard_exponential(self.mechanism.shape)
        group_sum = np.bincount(self._key.ravel(), weights=e.ravel(), minlength=n_s * n_x * n_s)[self._key]
        q = (joint.reshape(-1)[self._key] * e / group_sum).sum(1)  # (M6)
        free = ~self.decided
        q[free] = e[free, 0, :] / e[free, 0, :].sum(-1, keepdims=True)  # Q(s) = Δ(U): Dirichlet(1)
        return q

    def mean_noise(self) -> np.ndarray:
        """(S, U) the expectation of a draw of (M6)–(M7): the mean masses, each group's split evenly over its preimage;
        uniform in states without decisions."""
        q = (self._group_mass / self._group_size).sum(1)
        q[~self.decided] = 1.0 / self.n_noise
        return q

    def model(self, noise: npt.ArrayLike, reward: TabularModel | None = None) -> TabularModel:
        """The interventional :class:`~cfb_sb3.core.cmdp.TabularModel` of a noise law: ``T`` by (M3), rewards from ``reward``.

        :param noise: (S, U) ``P(u | s)``.
        :param reward: a draw of the reward bounds' sampler whose ``transition_reward`` (``g(s, s')``) or, for
            ``reward_model="manski"``, ``reward`` is used (default: that sampler's mean model).
        """
        T = self.transition(noise)
        if reward is None:
            # the reward sampler's bounds are a CausalBounds (checked in __init__): its models are dense
            reward = cast(TabularModel, self._reward_sampler.mean_model())
        if reward.transition_reward is not None:
            TR = reward.transition_reward.copy()
            TR[self.terminal] = 0.0
            R = np.einsum("sxt,sxt->sx", T, TR)
        else:
            TR, R = None, reward.reward.copy()
        R[self.terminal] = 0.0
        return TabularModel(T, R, self.terminal.copy(), self.initial.copy(), TR)

    def sample(self, rng: np.random.Generator | None = None) -> TabularModel:
        """One interventional model drawn from the identified set: the noise law by (M6), rewards as the reward
        bounds' sampler draws them.

        :param rng: generator to draw with (an env passes its ``np_random``); default this object's own.
        """
        rng = self.rng if rng is None else rng
        noise = self.sample_noise(rng)
        # the reward sampler's bounds are a CausalBounds (checked in __init__): its draws are dense
        return self.model(noise, cast(TabularModel, self._reward_sampler.sample(rng)))

    def mean_model(self) -> TabularModel:
        """The model of :meth:`mean_noise` with the reward bounds' mean rewards (``T`` is linear in ``q``, so this is
        also ``E[T]`` of the draws)."""
        return self.model(self.mean_noise())


def mechanism_bounds(
    data: DataLike | ObservationalStatistics,
    mechanism: Mechanism,
    n_states: int | None = None,
    n_actions: int | None = None,
    reward_range: tuple[float, float] | None = None,
    n_noise: int | None = None,
    reward_model: str = "transition",
    terminal: Terminal = None,
    task: int | None = None,
    reward_tolerance: float | None = None,
    finite_sample: bool = False,
    unseen_reward: str = "uniform",
    initial: np.ndarray | None = None,
    seed: int | None = None,
    prior: float = 1.0,
) -> MechanismBounds:
    """Known-mechanism identification of one task's interventional model from observational data.

    :param data: DataFrame / dataset with ``.to_dataframe()`` (the columns of :func:`~cfb_sb3.manski_bounds`), or
        dense :class:`~cfb_sb3.ObservationalStatistics` (e.g. :func:`~cfb_sb3.exact_statistics`).
    :param mechanism: the structural function ``f(s, x, u) → s'``: an (S, X, U) integer table, a callable (with
        ``n_noise``) or a :class:`~cfb_sb3.core.cmdp.TabularCMDP` whose ``next_state`` is the table (its wind is not read).
    :param n_states: number of states ``S`` (default: from the data's metadata or the table).
    :param n_actions: number of actions ``X`` (default: from the data's metadata or the table).
    :param reward_range: ``(a, b)`` containing every reward (default: from the data's metadata).
    :param n_noise: number of noise values ``|U|`` (required for a callable mechanism).
    :param reward_model: ``"transition"`` (default), ``"potential"`` or ``"manski"``: the reward model of the dense
        bounds the rewards are taken from (see the module docstring, "Rewards").
    :param terminal: extra terminal states (bool mask or indices) besides the observed ones.
    :param task: the task to use when ``data`` hold several.
    :param reward_tolerance: ``reward_model="potential"``: largest accepted ``|observed − fitted|`` reward (default:
        :func:`~cfb_sb3.manski_bounds`').
    :param finite_sample: draws also carry the sampling spread of the estimate (the masses' posterior (M7) before
        identification); needs data, not exact statistics.
    :param unseen_reward: ``"uniform"`` (default) or ``"lower"``, as :class:`~cfb_sb3.PosteriorSampler`'s.
    :param initial: (S,) initial distribution of the models (default: the empirical one).
    :param seed: seed of the generator :meth:`MechanismBounds.sample` uses when given no ``rng``.
    :param prior: ``α ≥ 0`` (default 1), the Dirichlet pseudo-count of every ``(x, u)`` cell of ``P(x, u | s)`` in the
        posterior of the masses (M7); ``0`` takes the plug-in masses ``n / N`` (overconfident where a state has few
        decisions: see the module docstring).  Ignored for exact statistics.
    :raises ValueError: on bad inputs, and when the data contradict ``mechanism`` (naming the ``(s, x, s')``).
    """
    table_shape = None
    if isinstance(mechanism, TabularCMDP):
        mechanism = mechanism.next_state
    if not callable(mechanism) or isinstance(mechanism, np.ndarray):
        arr = np.asarray(mechanism)
        table_shape = arr.shape if arr.ndim == 3 else None
    if isinstance(data, ObservationalStatistics):
        stats = data
        for name, given, have in (("n_states", n_states, stats.n_states), ("n_actions", n_actions, stats.n_actions)):
            if given is not None and given != have:
                raise ValueError(f"statistics have {name}={have}, but {name}={given!r} was given")
    elif hasattr(data, "indptr"):
        raise ValueError("mechanism_bounds needs dense statistics or data; sparse statistics are not supported")
    else:
        if n_states is None:
            n_states = getattr(data, "n_states", None) or (table_shape[0] if table_shape else None)
        if n_actions is None:
            n_actions = getattr(data, "n_actions", None) or (table_shape[1] if table_shape else None)
        if reward_range is None:
            reward_range = getattr(data, "reward_range", None)
        for name, value in (("n_states", n_states), ("n_actions", n_actions), ("reward_range", reward_range)):
            if value is None:
                raise ValueError(f"{name} is required: pass it, or data that carry it (an ObservationalDataset)")
        assert n_states is not None and n_actions is not None and reward_range is not None
        stats = statistics_from_data(data, n_states, n_actions, reward_range, terminal=terminal, task=task)
    table = mechanism_table(mechanism, stats.n_states, stats.n_actions, n_noise)
    reach = np.zeros((stats.n_states, stats.n_actions, stats.n_states), dtype=bool)
    s_idx, x_idx, _ = np.indices(table.shape)
    reach[s_idx, x_idx, table] = True  # the mechanism's image: the support of the reward bounds
    check_consistent(table, stats)  # first: the reward bounds add the observed successors to their support
    kwargs: dict[str, Any] = {} if reward_tolerance is None else {"reward_tolerance": reward_tolerance}
    # dense statistics with sparse=False: the dense path, a CausalBounds
    reward_bounds = cast(CausalBounds, manski_bounds(stats, support=reach, reward_model=reward_model, sparse=False, **kwargs))
    return MechanismBounds(table, stats, reward_bounds, finite_sample, unseen_reward, initial, seed, prior)
