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
The rewards are those of the existing bounds: :func:`mechanism_bounds` builds a :class:`~cfb_sb3.CausalBounds` (or
its sparse form) from the same statistics (:func:`~cfb_sb3.manski_bounds`, with the mechanism's image
``{f(s, x, u)}`` as the support and the given ``reward_model``) and a :class:`~cfb_sb3.PosteriorSampler` over it,
and takes from its draws the landing reward ``g(s, s')`` (``reward_model="potential"`` or ``"transition"``, with its
``unseen_reward`` rule), so that ``transition_reward[s, x, s'] = g(s, s')`` and ``R = Σ_s' T g`` under the
mechanism's ``T``.  With ``reward_model="manski"`` ``R`` is that sampler's Eqs. (7)–(8) draw and ignores the
mechanism.  A declared ``f_Y(s, x, u)`` could be identified like ``f_S``; that is not done here (what a single draw's
rewards cost a planner: ``docs/design.md``).

Observed terminal states are absorbing with zero reward, as in every model of the package.

The sparse path
---------------
Everything above is kept per preimage group ``G(s, x, t)`` (:class:`~cfb_sb3.posterior.mechanism_table.Groups`,
at most ``S · X · U``): the masses, their posterior, the per-``u`` bounds, the transition bounds and the models'
rows.  With sparse statistics (``mechanism_bounds(..., sparse=True)``, or by size) nothing of size ``S · X · S`` is
built: the models are :class:`~cfb_sb3.core.sparse_model.SparseTabularModel` s over the mechanism's image and the
rewards come from :class:`~cfb_sb3.identification.sparse.SparseBounds` with that image as the support
(``docs/design.md``).
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import numpy.typing as npt
from scipy.optimize import linprog

import scipy.sparse as sp

from cfb_sb3.core.cmdp import TabularCMDP, TabularModel
from cfb_sb3.core.csr import csr_pointers, lookup, rows_of
from cfb_sb3.core.sparse_model import SparseTabularModel
from cfb_sb3.identification.bounds import CausalBounds, ObservationalStatistics, _statistics, manski_bounds
from cfb_sb3.identification.observations import DataLike, Terminal
from cfb_sb3.identification.reward_fit import discount_from_metadata
from cfb_sb3.identification.sparse import SparseBounds, SparseStatistics, sparse_statistics
from cfb_sb3.posterior.mechanism_table import (
    Mechanism,
    _group_sizes,
    check_consistent,
    groups_of,
    mechanism_table,
    observed_cells,
    split_key,
)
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
    ``n_actions``, ``sparse``), so it can stand where a model source is expected.  Everything is kept per preimage
    group (:class:`~cfb_sb3.posterior.mechanism_table.Groups`, at most ``S · X · U`` of them): with sparse statistics
    (:attr:`sparse`) nothing of size ``S · X · S`` is built and the models are
    :class:`~cfb_sb3.core.sparse_model.SparseTabularModel` s whose rows are the mechanism's image.

    :param mechanism: (S, X, U) integer table ``f(s, x, u)`` (:func:`~cfb_sb3.posterior.mechanism_table.mechanism_table`).
    :param statistics: the observational statistics: dense :class:`~cfb_sb3.ObservationalStatistics`, or
        :class:`~cfb_sb3.identification.sparse.SparseStatistics` (the sparse path).
    :param reward_bounds: the bounds whose reward estimate the models take (module docstring, "Rewards"): a
        :class:`~cfb_sb3.CausalBounds` for dense statistics, a :class:`~cfb_sb3.identification.sparse.SparseBounds`
        for sparse ones.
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
        statistics: ObservationalStatistics | SparseStatistics,
        reward_bounds: CausalBounds | SparseBounds,
        finite_sample: bool = False,
        unseen_reward: str = "uniform",
        initial: np.ndarray | None = None,
        seed: int | None = None,
        prior: float = 1.0,
    ) -> None:
        if not isinstance(statistics, ObservationalStatistics | SparseStatistics):
            raise ValueError(
                f"statistics must be ObservationalStatistics or SparseStatistics, got {type(statistics).__name__}"
            )
        #: whether the statistics, bounds and models are sparse (rows over the mechanism's image)
        self.sparse = isinstance(statistics, SparseStatistics)
        want: type = SparseBounds if self.sparse else CausalBounds
        if not isinstance(reward_bounds, want):
            kind = "sparse" if self.sparse else "dense"
            got = type(reward_bounds).__name__
            raise ValueError(f"reward_bounds must be a {want.__name__} for {kind} statistics, got {got}")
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
        n_u = table.shape[2]
        self._n_noise = n_u
        # the models' groups: the declared f, with the observed terminal states absorbing (one self-loop per row);
        # the identification reads only states with decisions, where the two agree
        absorbing = np.where(self.terminal[:, None, None], np.arange(n_s)[:, None, None], table)
        groups = groups_of(absorbing)
        self._groups = groups
        check_consistent(table, statistics, groups)
        keys, cell_joint, cell_counts = observed_cells(statistics)
        totals = np.bincount(keys // (n_x * n_s), weights=cell_joint, minlength=n_s)
        off = self.decided & ~np.isclose(totals, 1.0, atol=1e-6)
        if off.any():
            s = int(np.flatnonzero(off)[0])
            raise ValueError(f"statistics: p(s', x | s) of state {s} sums to {totals[s]!r}, expected 1")
        _, at = lookup(keys, groups.key)  # every observed cell is a group (checked above)
        state = groups.state
        self._group_state = state
        joint = np.zeros(len(groups.key))
        joint[at] = cell_joint
        self.prior = _nonnegative("prior", prior)
        self._concentration: np.ndarray | None = None
        if cell_counts is not None:  # (M7): the masses' posterior Dirichlet(n(s, x, t) + α |G(x, t)|)
            counts = np.zeros(len(groups.key))
            counts[at] = cell_counts
            conc = np.where(self.decided[state], counts + self.prior * groups.size, 0.0)
            self._concentration = conc
            tot = self._state_totals(conc)[state]
            joint = np.divide(conc, tot, out=np.zeros_like(conc), where=tot > 0)  # its mean
        self._joint = joint  # (G,) P(t, x | s) of every group (the posterior mean with counts)
        self._group_mass = joint[groups.index]  # (S, X, U) P(f(s, x, u), x | s)
        self._group_size = groups.size[groups.index]  # (S, X, U) |G(x, f(s, x, u))|
        # (M5): the exact per-u projections of Q(s)
        lower = np.where(self._group_size == 1, self._group_mass, 0.0).sum(1)
        upper = self._group_mass.sum(1)
        self.noise_lower = np.where(self.decided[:, None], lower, 0.0)
        self.noise_upper = np.where(self.decided[:, None], np.minimum(upper, 1.0), 1.0)
        #: the models' rows (CSR over rows ``s · X + x``): the mechanism's image, terminal rows a self-loop
        self.indptr = csr_pointers(groups.row, n_s * n_x)
        self.indices = groups.successor
        t_lower, t_upper = self._transition_bounds()
        #: elementwise bounds on ``T`` (M5): (S, X, S) dense, or (nnz,) on :attr:`indptr` / :attr:`indices` when sparse
        self.transition_lower = t_lower if self.sparse else self._dense(t_lower)
        self.transition_upper = t_upper if self.sparse else self._dense(t_upper)
        if initial is None:
            initial = statistics.initial
        initial = np.asarray(initial, dtype=np.float64)
        if initial.shape != (n_s,) or np.any(initial < 0) or not np.isclose(initial.sum(), 1.0):
            raise ValueError(f"initial must be a probability vector of shape ({n_s},), got shape {initial.shape}")
        self.initial = initial.copy()
        if isinstance(reward_bounds, SparseBounds):
            self._check_reward_support(reward_bounds)
        self._reward_sampler = PosteriorSampler(reward_bounds, initial=self.initial, unseen_reward=unseen_reward)

    def _check_reward_support(self, bounds: SparseBounds) -> None:
        """Sparse reward bounds must hold every live row entry of the mechanism's image (their draws give its landing
        rewards; :func:`mechanism_bounds` passes the image as their support)."""
        n_s = self.n_states
        keys = bounds.rows * n_s + bounds.indices
        found, _ = lookup(self._groups.key, keys)
        missing = ~found & ~self.terminal[self._group_state]
        if missing.any():
            s, x, t = split_key(self._groups.key[np.flatnonzero(missing)[0]], n_s, self.n_actions)
            raise ValueError(
                f"reward_bounds' support lacks (s={s}, x={x}, s'={t}) of the mechanism's image ({int(missing.sum())} such "
                "entries): build them with the image as support (mechanism_bounds does)"
            )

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
        """(S, X, S) bool: ``∃ u: f(s, x, u) = s'`` (the support handed to the reward bounds; dense: small worlds)."""
        return _group_sizes(self.mechanism) > 0

    def _state_totals(self, values: np.ndarray) -> np.ndarray:
        """(S,) the sum of per-group values over each state's groups (dense: summed as an (S, X, S) array is, so that
        the dense path's draws keep their bits)."""
        if self.sparse:
            return np.bincount(self._group_state, weights=values, minlength=self.n_states)
        return self._dense(values).sum((1, 2))

    def _dense(self, values: np.ndarray) -> np.ndarray:
        """(S, X, S) array of per-group values (zero off the models' rows)."""
        n_s, n_x = self.n_states, self.n_actions
        out = np.zeros(n_s * n_x * n_s)
        out[self._groups.key] = values
        return out.reshape(n_s, n_x, n_s)

    def _transition_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(M5) for (M3): per-group bounds on ``T`` over the identified set."""
        g = self._groups
        _, n_x, n_u = g.index.shape
        n_g = len(g.key)
        # states with decisions: over (s, x, u), the group (s, x, f(s, x, u)) meets (s, x', f(s, x', u)); one pass per
        # x' keeps the arrays (S, X, U)-sized
        decided = np.flatnonzero(self.decided)
        s_i, x_i, u_i = np.indices((len(decided), n_x, n_u)).reshape(3, -1)
        s_i = decided[s_i]
        src = g.index[s_i, x_i, u_i]
        mass = self._joint
        keep = mass[src] > 0
        src, s_i, u_i = src[keep], s_i[keep], u_i[keep]
        upper = np.zeros(n_g)
        lower = np.zeros(n_g)
        for xp in range(n_x):
            tgt = g.index[s_i, xp, u_i]
            pairs = np.unique(src * n_g + tgt)
            pg, pt = pairs // n_g, pairs % n_g
            upper += np.bincount(pt, weights=mass[pg], minlength=n_g)
            # a group lies inside G(x', s'') iff it meets exactly one target of action x'
            groups, n_targets = np.unique(pg, return_counts=True)
            single = np.isin(pg, groups[n_targets == 1])
            lower += np.bincount(pt[single], weights=mass[pg[single]], minlength=n_g)
        upper = np.minimum(upper, 1.0)
        # states without decisions: q ∈ Δ(U); terminal states: the self-loop
        free = (~self.decided & ~self.terminal)[self._group_state]
        lower[free] = (g.size[free] == n_u).astype(float)
        upper[free] = 1.0
        term = self.terminal[self._group_state]
        lower[term] = upper[term] = 1.0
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

    def _probs(self, noise: npt.ArrayLike) -> np.ndarray:
        """(G,) ``T`` on the models' rows by (M3), terminal rows a self-loop."""
        q = self._check_noise(noise)
        weights = np.broadcast_to(q[:, None, :], self.mechanism.shape)
        probs = np.bincount(self._groups.index.ravel(), weights=weights.ravel(), minlength=len(self._groups.key))
        probs[self.terminal[self._group_state]] = 1.0
        return probs

    def transition(self, noise: npt.ArrayLike) -> np.ndarray:
        """(S, X, S) ``T`` of a noise law by (M3), observed terminal states absorbing (dense, also for sparse
        statistics: a large world takes :meth:`model`, whose rows are sparse).

        :param noise: (S, U) ``P(u | s)`` (rows of terminal states are ignored).
        """
        return self._dense(self._probs(noise))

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
        n_s, _, n_u = self.mechanism.shape
        if n_u > 20:
            raise ValueError(f"method='hall' enumerates 2^U subsets; U={n_u} is too many, use method='lp'")
        bits = (1 << np.arange(n_u)).astype(np.int64)
        index = self._groups.index
        group_bits = np.bincount(index.ravel(), weights=np.broadcast_to(bits, index.shape).ravel(),
                                 minlength=len(self._groups.key)).astype(np.int64)  # fmt: skip
        member_bits = group_bits[index]  # (S, X, U) the bits of the group that u belongs to under x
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
        index = self._groups.index[s]  # (X, U) the group of (x, u)
        mass = self._joint
        n_u = index.shape[1]
        tried = np.flatnonzero(mass[index].sum(-1) > 0)
        groups = [(k, g) for k, x in enumerate(tried) for g in np.unique(index[x])]
        n_j = len(tried) * n_u
        n_eq = len(groups) + n_u
        a_eq = np.zeros((n_eq, n_j))
        b_eq = np.zeros(n_eq)
        for row, (k, g) in enumerate(groups):
            a_eq[row, k * n_u : (k + 1) * n_u] = index[tried[k]] == g  # (M1)
            b_eq[row] = mass[g]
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

    def contains(self, transition: np.ndarray | SparseTabularModel, atol: float = 1e-9) -> bool:
        """Whether a transition lies inside the elementwise bounds (M5) of (M3) (a necessary condition for
        membership; :meth:`contains_noise` is the exact test on the noise law).

        :param transition: an (S, X, S) ``T``, or a model with sparse rows (``indptr``, ``indices``, ``probs``: a
            :class:`~cfb_sb3.core.sparse_model.SparseTabularModel`), whose mass off the mechanism's image must be 0.
        """
        lo = self.transition_lower if self.sparse else self.transition_lower.reshape(-1)[self._groups.key]
        hi = self.transition_upper if self.sparse else self.transition_upper.reshape(-1)[self._groups.key]
        if isinstance(transition, SparseTabularModel):
            if transition.reward.shape != (self.n_states, self.n_actions):
                raise ValueError(f"model has (S, X)={transition.reward.shape}, the bounds {(self.n_states, self.n_actions)}")
            m_keys = rows_of(transition.indptr) * self.n_states + transition.indices
            probs = transition.probs
        else:
            T = np.asarray(transition, dtype=np.float64)
            shape = (self.n_states, self.n_actions, self.n_states)
            if T.shape != shape:
                raise ValueError(f"transition must have shape (S, X, S)={shape}, got {T.shape}")
            m_keys = np.flatnonzero(T)
            probs = T.reshape(-1)[m_keys]
        if not np.all(np.isfinite(probs)):
            return False
        on, at = lookup(m_keys, self._groups.key)
        if np.any(np.abs(probs[~on]) > atol):  # mass off the image
            return False
        value = np.zeros(len(self._groups.key))
        np.add.at(value, at[on], probs[on])
        return bool(np.all(value >= lo - atol) and np.all(value <= hi + atol))

    def sample_noise(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """(S, U) one noise law drawn by (M6) (with the counts' posterior first when ``finite_sample``).

        :param rng: generator to draw with (default: this object's own).
        """
        rng = self.rng if rng is None else rng
        index = self._groups.index
        n_g = len(self._groups.key)
        joint = self._joint
        if self.finite_sample:
            conc = self._concentration
            assert conc is not None  # checked in __init__
            mask = conc > 0
            w = np.zeros(conc.shape)
            w[mask] = rng.standard_gamma(conc[mask])  # (M7)
            tot = self._state_totals(w)[self._group_state]
            joint = np.divide(w, tot, out=np.zeros_like(w), where=tot > 0)
        e = rng.standard_exponential(index.shape)
        group_sum = np.bincount(index.ravel(), weights=e.ravel(), minlength=n_g)[index]
        q = (joint[index] * e / group_sum).sum(1)  # (M6)
        free = ~self.decided
        q[free] = e[free, 0, :] / e[free, 0, :].sum(-1, keepdims=True)  # Q(s) = Δ(U): Dirichlet(1)
        return q

    def mean_noise(self) -> np.ndarray:
        """(S, U) the expectation of a draw of (M6)–(M7): the mean masses, each group's split evenly over its preimage;
        uniform in states without decisions."""
        q = (self._group_mass / self._group_size).sum(1)
        q[~self.decided] = 1.0 / self.n_noise
        return q

    def _landing(self, reward: SparseTabularModel) -> np.ndarray:
        """(G,) the landing reward ``g(s, s')`` of a sparse reward draw on the models' rows (its support holds them)."""
        assert reward.transition_reward is not None
        keys = rows_of(reward.indptr) * self.n_states + reward.indices
        found, at = lookup(self._groups.key, keys)
        live = ~self.terminal[self._group_state]
        if not found[live].all():  # pragma: no cover - the reward bounds' support is the mechanism's image
            raise RuntimeError("a reward draw lacks entries of the mechanism's image")
        return np.where(found, reward.transition_reward[at], 0.0)

    def model(
        self, noise: npt.ArrayLike, reward: TabularModel | SparseTabularModel | None = None
    ) -> TabularModel | SparseTabularModel:
        """The interventional model of a noise law: ``T`` by (M3), rewards from ``reward`` (a
        :class:`~cfb_sb3.core.cmdp.TabularModel`, or a :class:`~cfb_sb3.core.sparse_model.SparseTabularModel` whose
        rows are the mechanism's image when :attr:`sparse`).

        :param noise: (S, U) ``P(u | s)``.
        :param reward: a draw of the reward bounds' sampler whose ``transition_reward`` (``g(s, s')``) or, for
            ``reward_model="manski"``, ``reward`` is used (default: that sampler's mean model).
        """
        probs = self._probs(noise)
        if reward is None:
            reward = self._reward_sampler.mean_model()
        want: type = SparseTabularModel if self.sparse else TabularModel
        if not isinstance(reward, want):
            kind = "sparse" if self.sparse else "dense"
            raise ValueError(f"reward must be a {want.__name__} for {kind} bounds, got {type(reward).__name__}")
        if reward.reward.shape != (self.n_states, self.n_actions):
            raise ValueError(f"reward has (S, X)={reward.reward.shape}, the bounds {(self.n_states, self.n_actions)}")
        if self.sparse:
            n_s, n_x = self.n_states, self.n_actions
            rows = self._groups.row
            TR: np.ndarray | None = None
            if reward.transition_reward is not None:
                TR = self._landing(cast(SparseTabularModel, reward))
                TR[self.terminal[self._group_state]] = 0.0
                R = np.bincount(rows, weights=probs * TR, minlength=n_s * n_x).reshape(n_s, n_x)
            else:
                R = reward.reward.copy()
            R[self.terminal] = 0.0
            return SparseTabularModel(self.indptr, self.indices, probs, R, self.terminal.copy(), self.initial.copy(), TR)
        T = self._dense(probs)
        dense = cast(TabularModel, reward)  # the reward sampler's bounds are a CausalBounds: its models are dense
        if dense.transition_reward is not None:
            TR = dense.transition_reward.copy()
            TR[self.terminal] = 0.0
            R = np.einsum("sxt,sxt->sx", T, TR)
        else:
            TR, R = None, dense.reward.copy()
        R[self.terminal] = 0.0
        return TabularModel(T, R, self.terminal.copy(), self.initial.copy(), TR)

    def sample(self, rng: np.random.Generator | None = None) -> TabularModel | SparseTabularModel:
        """One interventional model drawn from the identified set: the noise law by (M6), rewards as the reward
        bounds' sampler draws them (a :class:`~cfb_sb3.core.sparse_model.SparseTabularModel` when :attr:`sparse`).

        :param rng: generator to draw with (an env passes its ``np_random``); default this object's own.
        """
        rng = self.rng if rng is None else rng
        noise = self.sample_noise(rng)
        return self.model(noise, self._reward_sampler.sample(rng))

    def mean_model(self) -> TabularModel | SparseTabularModel:
        """The model of :meth:`mean_noise` with the reward bounds' mean rewards (``T`` is linear in ``q``, so this is
        also ``E[T]`` of the draws)."""
        return self.model(self.mean_noise())


def mechanism_bounds(
    data: DataLike | ObservationalStatistics | SparseStatistics,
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
    sparse: bool | None = None,
) -> MechanismBounds:
    """Known-mechanism identification of one task's interventional model from observational data.

    :param data: DataFrame / dataset with ``.to_dataframe()`` (the columns of :func:`~cfb_sb3.manski_bounds`), or
        statistics: dense :class:`~cfb_sb3.ObservationalStatistics` (e.g. :func:`~cfb_sb3.exact_statistics`) or
        :class:`~cfb_sb3.identification.sparse.SparseStatistics` (converted when ``sparse`` asks for the other form).
    :param mechanism: the structural function ``f(s, x, u) → s'``: an (S, X, U) integer table, a callable (with
        ``n_noise``) or a :class:`~cfb_sb3.core.cmdp.TabularCMDP` whose ``next_state`` is the table (its wind is not read).
    :param n_states: number of states ``S`` (default: from the data's metadata or the table).
    :param n_actions: number of actions ``X`` (default: from the data's metadata or the table).
    :param reward_range: ``(a, b)`` containing every reward (default: from the data's metadata).
    :param n_noise: number of noise values ``|U|`` (required for a callable mechanism).
    :param reward_model: ``"transition"`` (default), ``"potential"`` or ``"manski"``: the reward model of the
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
    :param sparse: as :func:`~cfb_sb3.manski_bounds`: ``True`` keeps everything per ``(s, x)`` row of the mechanism's
        image (no (S, X, S) array; the models are :class:`~cfb_sb3.core.sparse_model.SparseTabularModel` s),
        ``False`` the dense arrays, ``None`` (default) decides by size (statistics passed in: keep their form).
    :raises ValueError: on bad inputs, and when the data contradict ``mechanism`` (naming the ``(s, x, s')``).
    """
    table_shape = None
    if isinstance(mechanism, TabularCMDP):
        mechanism = mechanism.next_state
    if not callable(mechanism) or isinstance(mechanism, np.ndarray):
        arr = np.asarray(mechanism)
        table_shape = arr.shape if arr.ndim == 3 else None
    stats: ObservationalStatistics | SparseStatistics
    if sparse is not None and not isinstance(sparse, bool | np.bool_):
        raise ValueError(f"sparse must be True, False or None (by size), got {sparse!r}")
    if isinstance(data, ObservationalStatistics | SparseStatistics):
        stats = data
        for name, given, have in (("n_states", n_states, stats.n_states), ("n_actions", n_actions, stats.n_actions)):
            if given is not None and given != have:
                raise ValueError(f"statistics have {name}={have}, but {name}={given!r} was given")
        if sparse is not None and bool(sparse) != isinstance(stats, SparseStatistics):  # asked for the other form
            stats = sparse_statistics(stats) if isinstance(stats, ObservationalStatistics) else stats.to_dense()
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
        stats = _statistics(data, n_states, n_actions, reward_range, terminal, task, sparse)
    table = mechanism_table(mechanism, stats.n_states, stats.n_actions, n_noise)
    image = groups_of(table)
    check_consistent(table, stats, image)  # first: the reward bounds add the observed successors to their support
    n_s, n_x = stats.n_states, stats.n_actions
    support: np.ndarray | sp.csr_matrix
    if isinstance(stats, SparseStatistics):  # the mechanism's image as an (S * X, S) matrix
        flags = np.ones(len(image.key), dtype=bool)
        support = sp.csr_matrix((flags, image.successor, csr_pointers(image.row, n_s * n_x)), shape=(n_s * n_x, n_s))
    else:
        support = np.zeros(n_s * n_x * n_s, dtype=bool)
        support[image.key] = True
        support = support.reshape(n_s, n_x, n_s)
    kwargs: dict[str, Any] = {} if reward_tolerance is None else {"reward_tolerance": reward_tolerance}
    reward_bounds = cast(
        "CausalBounds | SparseBounds",
        manski_bounds(
            stats,
            support=support,
            reward_model=reward_model,
            sparse=isinstance(stats, SparseStatistics),
            reward_discount=discount_from_metadata(data),
            **kwargs,
        ),
    )
    return MechanismBounds(table, stats, reward_bounds, finite_sample, unseen_reward, initial, seed, prior)
