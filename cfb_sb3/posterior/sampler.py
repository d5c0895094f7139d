"""The counterfactual bootstrap: draw interventional models from the identified set (paper §3.1).

:class:`PosteriorSampler` draws models ``M̂ ~ p(M | D_obs)`` "uniformly from the bounds": the
misaligned mass ``p(¬x | s)`` of every ``(s, x)`` is split over the support by ``q ~ Dirichlet(1)``
(Eqs. 5–6), and the reward is either the landing reward ``g(s, s')`` of where the mass goes
(``reward_model="potential"``: observed pairs as observed, unseen pairs from the potential fit where it
reaches them; ``"transition"``: observed pairs only; ``U[a, b]`` for pairs with no identified reward) or
``R ~ U[lower, upper]`` (Eqs. 7–8, ``reward_model="manski"``).  One draw is a handful of vectorised
numpy operations over all ``(s, x)`` rows.

:class:`NaiveModel` is the baseline that ignores confounding: observational conditionals used as if
they were interventional.

What the logs cannot explain gets a reward the data do not determine: by default (``unseen_reward="uniform"``)
uniform in ``[a, b]``, so ``(a + b) / 2`` on average, which is *not* pessimistic when that middle is above what
ordinary steps earn (rewards in ``[0, 1]``: every unexplained step then pays 0.5, and loops through them pay
forever); :class:`UnexplainedRewardWarning` says so when ``(a + b) / 2 > 0``.  ``unseen_reward="lower"`` gives
all of it the lower end ``a`` (the pessimistic corner of the identified set).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import overload

import numpy as np

from cfb_sb3.core.sources import PointMass
from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.identification.reward_fit import PotentialCompletion, complete_potential, complete_potential_pairs
from cfb_sb3.posterior.row_draws import RowSampler, RowTables
from cfb_sb3.identification.sparse import SparseBounds, SparseStatistics
from cfb_sb3.core.sparse_model import SparseTabularModel
from cfb_sb3.identification.observations import DataLike, Terminal
from cfb_sb3.identification.bounds import (
    LANDING_REWARD_MODELS,
    CausalBounds,
    ObservationalStatistics,
    Statistics,
    _check_data,
    _statistics,
    observed_reward,
    weak_shrink,
)

__all__ = ["NaiveModel", "PosteriorSampler", "SparseNaiveModel", "UnexplainedRewardWarning"]

#: the values of ``PosteriorSampler(unseen_reward=...)``
UNSEEN_REWARDS = ("uniform", "lower")


class UnexplainedRewardWarning(UserWarning):
    """The reward that a sampler gives to what the logs cannot explain is positive on average: cycles through such
    transitions pay on every step (``unseen_reward="lower"`` is the pessimistic choice)."""


class PosteriorSampler:
    """Draws interventional :class:`~cfb_sb3.core.cmdp.TabularModel` s inside :class:`CausalBounds`.

    A draw (``finite_sample=False``) is

    * ``T(s, x, ·) = p(·, x | s) + p(¬x | s) q'``, ``q' = p(·|x,s) + λ (q − p(·|x,s))``,
      ``q ~ Dirichlet(1)`` over ``support(s, x)`` (Eqs. 5–6; ``λ = 1`` for Manski bounds, the
      weak-confounding shrinkage of Eq. 13 otherwise);
    * ``reward_model="transition"`` or ``"potential"``: ``transition_reward[s, x, s'] = g(s, s')``, the
      identified landing reward (:attr:`CausalBounds.landing_value`: observed, or from the potential fit);
      where the identified set only says ``a ≤ g ≤ b`` (never-observed pairs the fit does not reach),
      ``unseen_reward`` picks the value (``"uniform"``, the default: ``g ~ U[a, b]``, one value per pair and
      draw; ``"lower"``: ``a``); ``R = Σ_s' T g``;
    * ``reward_model="manski"``: ``R ~ U[reward_lower, reward_upper]`` (Eqs. 7–8 or 14), i.e. the misaligned
      mass earns a value in ``[a, b]``; with ``unseen_reward="lower"``, ``R = reward_lower`` (it earns ``a``);
    * observed terminal states absorbing with zero reward.

    :param bounds: the identified set (:func:`~cfb_sb3.identification.bounds.manski_bounds` or
        :func:`~cfb_sb3.identification.bounds.weak_confounding_bounds`).
    :param seed: seed of the sampler's own generator (used when ``sample`` gets no ``rng``).
    :param finite_sample: also draw the observed conditionals ``p(s', x | s)`` from their posterior
        given the counts (a Bayesian bootstrap: ``Dirichlet(n(s, x, s'))`` over the observed cells of
        each state); needs bounds estimated from data.  Draws may then leave the point-estimate bounds.
    :param initial: (S,) initial distribution of the drawn models (default: the empirical initial states).
    :param unseen_reward: the reward of what the logs cannot explain: under the ``"transition"`` and
        ``"potential"`` reward models the landing reward of ``(s, s')`` pairs with no identified reward (few such
        pairs are left under ``"potential"``), under ``"manski"`` the reward of the misaligned mass ``p(¬x | s)``
        (Eqs. 7–8): ``"uniform"`` (default) draws ``U[a, b]`` (``(a + b) / 2`` on average, and in
        :meth:`mean_model`), ``"lower"`` gives it the lower end ``a`` of the range: the pessimistic choice.
        ``"uniform"`` is not pessimistic when ``(a + b) / 2`` exceeds what ordinary steps earn (with rewards in
        ``[0, 1]`` unexplained loops pay: the mean models of ``"manski"`` and ``support="all"`` plan policies that
        truly earn nothing, and with ``"lower"`` at least the naive model's plan; ``tests/test_remedies.py``); the
        sampler then warns (:class:`UnexplainedRewardWarning`, when ``(a + b) / 2 > 0`` and some unexplained mass
        earns it).  Both lie in the identified set and each fails a different learner (docs/design.md, "Rewards of
        transitions nobody observed"): use ``"lower"`` for planning on :meth:`mean_model`, the default for learners
        that act in draws.
    """

    #: whether the bounds are sparse (SparseBounds): draws are then SparseTabularModel s, drawn state block by block
    sparse = False

    def __init__(
        self,
        bounds: CausalBounds | SparseBounds,
        seed: int | None = None,
        finite_sample: bool = False,
        initial: np.ndarray | None = None,
        unseen_reward: str = "uniform",
    ) -> None:
        if unseen_reward not in UNSEEN_REWARDS:
            raise ValueError(f"unseen_reward must be 'lower' or 'uniform', got {unseen_reward!r}")
        self.unseen_reward = unseen_reward
        if not isinstance(bounds, CausalBounds | SparseBounds):
            raise ValueError(f"bounds must be a CausalBounds (or SparseBounds), got {type(bounds).__name__}")
        stats = bounds.statistics
        if finite_sample and stats.counts is None:
            raise ValueError("finite_sample=True needs counts: build the bounds from data, not exact statistics")
        #: reward_model="manski" with unseen_reward="lower": R is the lower bound (Eq. 7), the misaligned mass earns a
        self._manski_lower = bounds.reward_model == "manski" and unseen_reward == "lower"
        self.bounds = bounds
        self.finite_sample = bool(finite_sample)
        self.rng = np.random.default_rng(seed)
        n_s = stats.n_states
        if initial is None:
            initial = stats.initial
        initial = np.asarray(initial, dtype=np.float64)
        if initial.shape != (n_s,) or np.any(initial < 0) or not np.isclose(initial.sum(), 1.0):
            raise ValueError(f"initial must be a probability vector of shape ({n_s},)")
        self.initial = initial.copy()
        self.terminal = stats.terminal.copy()
        self._rows: RowSampler | None = None
        if isinstance(bounds, SparseBounds):
            self._setup_sparse(bounds)
            return
        self._term_idx = np.flatnonzero(self.terminal)
        self._support = bounds.support.copy()
        self._support[self._term_idx] = False  # terminal rows are set explicitly
        self._live = ~self.terminal
        self._joint = stats.joint
        self._miss = stats.misaligned
        self._g = bounds.landing_value
        self._unseen_pairs = ~bounds.landing_known
        self._r_obs = observed_reward(bounds.statistics, bounds.reward_model)
        self._completion: PotentialCompletion | None = None
        if bounds.potential_fit is not None:
            self._completion = complete_potential(
                bounds.potential_fit, np.asarray(self._support.any(1)), bounds.landing_known, bounds.reward_range
            )
        self._counts_mask = None if stats.counts is None else stats.counts > 0
        unseen = self._unseen_pairs.copy()
        if self._completion is not None:  # the completion draws these inside intervals that leave no paying cycle
            unseen[self._completion.pair_src, self._completion.pair_dst] = False
        self._warn_unexplained(self._support & unseen[:, None, :] & (self._miss > 0)[..., None])

    def _setup_sparse(self, b: SparseBounds) -> None:
        """Sparse bounds: every draw goes through the row sampler (the same draw rules, per state)."""
        self.sparse = True
        n_s, n_x = b.n_states, b.n_actions
        completion = None
        if b.potential_fit is not None:  # over the support's pairs, terminal rows left out (as the dense sampler)
            rows = b.rows
            src = rows // n_x
            live = ~self.terminal[src]
            keys, first = np.unique(src[live] * n_s + b.indices[live], return_index=True)
            known = b.landing_known[live][first]
            completion = complete_potential_pairs(b.potential_fit, keys // n_s, keys % n_s, known, b.reward_range)
        self._completion = completion
        tables = RowTables(
            n_states=n_s,
            n_actions=n_x,
            indptr=b.indptr,
            indices=b.indices,
            joint=b.joint,
            p_next=b.p_next,
            counts=b.counts,
            landing_known=b.landing_known,
            landing_value=b.landing_value,
            miss=b.misaligned.reshape(-1),
            shrink=b.shrink.reshape(-1),
            reward_lower=b.reward_lower.reshape(-1),
            reward_upper=self._reward_upper(b).reshape(-1),
            r=b.r.reshape(-1),
            terminal=self.terminal,
            initial=self.initial,
            reward_range=b.reward_range,
            reward_model=b.reward_model,
            alpha=b.alpha,
            beta=b.beta,
            vacuous=b.vacuous,
        )
        self._check_row_path()
        self._rows = RowSampler(tables, completion, self.unseen_reward, self.finite_sample)
        entry_src = np.repeat(np.arange(n_s * n_x), np.diff(b.indptr)) // n_x
        unseen = np.repeat(b.misaligned.reshape(-1) > 0, np.diff(b.indptr)) & ~b.landing_known & ~self.terminal[entry_src]
        if completion is not None:  # drawn inside intervals that leave no paying cycle
            unseen &= ~np.isin(entry_src * n_s + b.indices, completion.pair_src.astype(np.int64) * n_s + completion.pair_dst)
        if b.vacuous is not None:  # rows of states the data never left: every landing unexplained
            unseen = np.concatenate([unseen, np.asarray(b.vacuous, dtype=bool)])
        self._warn_unexplained(unseen, stacklevel=4)

    def _reward_upper(self, b: CausalBounds | SparseBounds) -> np.ndarray:
        """The upper end of the Eqs. (7)-(8) reward interval the row tables use: the lower end when the
        pessimistic setting (``reward_model="manski"``, ``unseen_reward="lower"``) pins every draw there."""
        return b.reward_lower if self._manski_lower else b.reward_upper

    def _check_row_path(self) -> None:
        if self._manski_lower and self.finite_sample:
            raise ValueError(
                "unseen_reward='lower' with reward_model='manski' and finite_sample=True is not available for sparse "
                "bounds or lazily drawn rows (the row sampler redraws Eqs. 7-8 from [a, b]): use dense bounds "
                "(sparse=False) and eager draws, or finite_sample=False"
            )

    def _warn_unexplained(self, unseen_entries: np.ndarray, stacklevel: int = 3) -> None:
        """:class:`UnexplainedRewardWarning` when what the logs cannot explain earns ``(a + b) / 2 > 0`` on average.

        :param unseen_entries: bool, the support's entries (landing models) with misaligned mass and no identified reward.
        :param stacklevel: of :func:`warnings.warn`, pointing at the caller of ``PosteriorSampler(...)``.
        """
        if self.unseen_reward != "uniform":
            return
        a, b = self.bounds.reward_range
        middle = 0.5 * (a + b)
        if middle <= 0:
            return
        if self.bounds.reward_model == "manski":
            n = int(np.count_nonzero(np.asarray(self.bounds.statistics.misaligned) > 0))
            if n == 0:
                return
            what = f"the misaligned mass p(not x | s) of {n} (s, x) pairs, Eqs. 7-8"
        else:
            n = int(np.count_nonzero(unseen_entries))
            if n == 0:
                return
            what = f"{n} never-observed landings (s, x, s') of the support"
        warnings.warn(
            f"reward_range {(a, b)}, unseen_reward='uniform': what the logs cannot explain ({what}) earns U[{a:g}, {b:g}], "
            f"{middle:g} per step on average (the mean model gives it exactly that): with positive rewards a cycle through "
            f"transitions the logs cannot explain pays on every step, and plans may loop instead of reaching the goal "
            f"(slippery FrozenLake: plans that truly earn 0); pass unseen_reward='lower' for the pessimistic world (it "
            f"earns {a:g})",
            UnexplainedRewardWarning,
            stacklevel=stacklevel,
        )

    @property
    def n_states(self) -> int:
        return self.bounds.n_states

    @property
    def n_actions(self) -> int:
        return self.bounds.n_actions

    @property
    def reward_model(self) -> str:
        return self.bounds.reward_model

    # ------------------------------------------------------------------ pieces
    def _observed_part(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(joint, misaligned, p_next, shrink)``: fixed, or drawn from the counts' posterior."""
        b = self.bounds
        if not self.finite_sample:
            return self._joint, self._miss, b.p_next, b.shrink
        stats = b.statistics
        n_s = stats.n_states
        counts, mask = stats.counts, self._counts_mask
        assert counts is not None and mask is not None  # checked in __init__
        w = np.zeros(counts.shape)
        w[mask] = rng.standard_gamma(counts[mask])
        tot = w.reshape(n_s, -1).sum(-1)
        joint = np.divide(w, tot[:, None, None], out=np.zeros_like(w), where=tot[:, None, None] > 0)
        p_x = joint.sum(-1)
        p_next = np.divide(joint, p_x[..., None], out=np.zeros_like(joint), where=p_x[..., None] > 0)
        miss = np.where(self.terminal[:, None], 0.0, 1.0 - p_x)
        shrink = b.shrink
        if b.alpha is not None and b.beta is not None:
            r_obs = np.einsum("sxt,st->sx", p_next, self._g) if b.reward_model in LANDING_REWARD_MODELS else stats.r
            g_min, g_max = self._g_extremes()
            shrink = weak_shrink(p_next, p_x > 0, self._support, r_obs, g_min, g_max, float(b.alpha), float(b.beta))
        return joint, miss, p_next, shrink

    def _g_extremes(self) -> tuple[np.ndarray, np.ndarray]:
        a, b_ = self.bounds.reward_range
        if self.bounds.reward_model == "manski":
            shape = self._miss.shape
            return np.full(shape, a), np.full(shape, b_)
        g_lo = np.where(self._unseen_pairs, a, self._g)
        g_hi = np.where(self._unseen_pairs, b_, self._g)
        return (
            np.where(self._support, g_lo[:, None, :], np.inf).min(-1),
            np.where(self._support, g_hi[:, None, :], -np.inf).max(-1),
        )

    def _finish(self, T: np.ndarray, R: np.ndarray, TR: np.ndarray | None) -> TabularModel:
        term = self._term_idx
        T[term] = 0.0
        T[term, :, term] = 1.0
        R[term] = 0.0
        if TR is not None:
            TR[term] = 0.0
        return TabularModel(T, R, self.terminal.copy(), self.initial.copy(), TR)

    # ------------------------------------------------------------------ public
    def sample(self, rng: np.random.Generator | None = None) -> TabularModel | SparseTabularModel:
        """One model drawn from the identified set (a :class:`~cfb_sb3.core.sparse_model.SparseTabularModel` for sparse
        bounds).

        :param rng: generator to draw with (an env passes its ``np_random``); default the sampler's own.
        """
        rng = self.rng if rng is None else rng
        if self.sparse:
            assert self._rows is not None
            return self._rows.draw_model(rng)
        joint, miss, p_next, shrink = self._observed_part(rng)
        # q ~ Dirichlet(1) over the support of each (s, x): normalised unit exponentials (gamma(1) draws)
        e = rng.standard_exponential(self._support.shape)
        e *= self._support
        tot = e.sum(-1, keepdims=True)
        q = np.divide(e, tot, out=np.zeros_like(e), where=tot > 0)
        if self.bounds.alpha is not None:
            q = p_next + shrink[..., None] * (q - p_next)  # Eq. (13): stay in the weak-confounding box
        T = joint + miss[..., None] * q  # Eqs. (5)-(6)
        a, b = self.bounds.reward_range
        if self.bounds.reward_model in LANDING_REWARD_MODELS:
            unseen = rng.uniform(a, b, size=self._g.shape) if self.unseen_reward == "uniform" else a
            g = np.where(self._unseen_pairs, unseen, self._g)
            if self._completion is not None:  # potentials of the states outside the fitted pieces
                c = self._completion
                g[c.pair_src, c.pair_dst] = c.pair_rewards(rng)
            TR = np.repeat(g[:, None, :], self.n_actions, axis=1)
            R = np.einsum("sxt,sxt->sx", T, TR)
            return self._finish(T, R, TR)
        lo: np.ndarray = self.bounds.reward_lower
        hi: np.ndarray = self.bounds.reward_upper
        if self.finite_sample:
            r = self.bounds.r
            p_x = 1.0 - miss
            lo, hi = p_x * r + a * miss, p_x * r + b * miss  # Eqs. (7)-(8) with the drawn p(x | s)
            al, be = self.bounds.alpha, self.bounds.beta
            if al is not None and be is not None:  # Eq. (14)
                seen = p_x > 0
                lo = np.where(seen, np.maximum(lo, r - float(al) * miss), lo)
                hi = np.where(seen, np.minimum(hi, r + float(be) * miss), hi)
        R = lo.copy() if self._manski_lower else lo + (hi - lo) * rng.random(lo.shape)
        return self._finish(T, R, None)

    def lazy_rows(self) -> RowSampler:
        """The rows of this sampler's worlds, drawn state by state when needed (:mod:`cfb_sb3.posterior.row_draws`; what
        :class:`~cfb_sb3.tabular_envs.posterior_vec_env.PosteriorVecEnv` uses with ``lazy=True``): the same distribution as
        :meth:`sample`,
        another random stream."""
        if self._rows is None:
            b = self.bounds
            assert isinstance(b, CausalBounds)
            tables = RowTables.from_dense(
                self._support,
                self._joint,
                b.p_next,
                b.statistics.counts,
                b.landing_known,
                self._g,
                n_states=b.n_states,
                n_actions=b.n_actions,
                miss=self._miss,
                shrink=b.shrink,
                reward_lower=b.reward_lower,
                reward_upper=self._reward_upper(b),
                r=b.r,
                terminal=self.terminal,
                initial=self.initial,
                reward_range=b.reward_range,
                reward_model=b.reward_model,
                alpha=b.alpha,
                beta=b.beta,
            )
            self._check_row_path()
            self._rows = RowSampler(tables, self._completion, self.unseen_reward, self.finite_sample)
        return self._rows

    def mean_model(self) -> TabularModel | SparseTabularModel:
        """The exact expectation of a draw (``finite_sample=False``): ``E[T]``, ``E[R]``, ``E[g]`` (sparse for sparse
        bounds).

        With ``finite_sample=True`` the observed part is taken at its posterior mean (the point estimate).
        """
        if self.sparse:
            assert self._rows is not None
            return self._rows.draw_model(None)
        b = self.bounds
        sup = self._support
        u = sup / np.maximum(sup.sum(-1, keepdims=True), 1)  # E[Dirichlet(1)] = uniform on the support
        q = u if b.alpha is None else b.p_next + b.shrink[..., None] * (u - b.p_next)
        T = self._joint + self._miss[..., None] * q
        lo, hi = b.reward_range
        if b.reward_model in LANDING_REWARD_MODELS:
            g = np.where(self._unseen_pairs, 0.5 * (lo + hi) if self.unseen_reward == "uniform" else lo, self._g)
            if self._completion is not None:  # the centre of each undetermined potential's interval
                c = self._completion
                g[c.pair_src, c.pair_dst] = c.pair_rewards(None)
            TR = np.repeat(g[:, None, :], self.n_actions, axis=1)
            R = np.einsum("sxt,sxt->sx", T, TR)
            return self._finish(T, R, TR)
        R = b.reward_lower.copy() if self._manski_lower else 0.5 * (b.reward_lower + b.reward_upper)
        return self._finish(T, R, None)


@dataclass
class NaiveModel(PointMass, TabularModel):
    """The naive plug-in model: observational conditionals used as interventional (the confounding bias).

    * seen ``(s, x)``: ``T = p(· | x, s)``, ``R = r(s, x)``;
    * unseen ``(s, x)`` of a visited state: the state's marginal under the demonstrator,
      ``Σ_x p(x | s) p(· | x, s)`` and ``Σ_x p(x | s) r(s, x)`` — never a zero-reward self-loop, which
      beside negative step rewards becomes a haven a learner sits in forever (``docs/design.md``);
    * unvisited non-terminal states (no decision observed; the model reaches them only through the
      last transition of a truncated episode): the episode *ends* there — they are marked terminal
      (absorbing, zero reward), so no learner can sit in them collecting anything, and the value of
      reaching one is exactly 0, neither rewarded nor punished by invention;
    * observed terminal states: absorbing, zero reward.

    :attr:`unvisited` flags the states of the third kind.  :meth:`sample` returns the model itself, so
    learners treat naive and causal model sources alike.
    """

    unvisited: np.ndarray | None = field(default=None)

    @overload
    @classmethod
    def from_statistics(cls, stats: ObservationalStatistics, initial: np.ndarray | None = None) -> NaiveModel: ...

    @overload
    @classmethod
    def from_statistics(cls, stats: SparseStatistics, initial: np.ndarray | None = None) -> SparseNaiveModel: ...

    @overload
    @classmethod
    def from_statistics(cls, stats: Statistics, initial: np.ndarray | None = None) -> NaiveModel | SparseNaiveModel: ...

    @classmethod
    def from_statistics(cls, stats: Statistics, initial: np.ndarray | None = None) -> NaiveModel | SparseNaiveModel:
        """The naive model of given observational statistics (a :class:`SparseNaiveModel` for sparse ones).

        :param stats: from :func:`~cfb_sb3.identification.bounds.statistics_from_data` or
            :func:`~cfb_sb3.identification.bounds.exact_statistics` (or
            :class:`~cfb_sb3.identification.sparse.SparseStatistics`).
        :param initial: (S,) initial distribution (default: the empirical one).
        """
        if isinstance(stats, SparseStatistics):
            return SparseNaiveModel.from_statistics(stats, initial)
        seen = stats.p_x > 0
        marginal = np.einsum("sx,sxt->st", stats.p_x, stats.p_next)
        T = np.where(seen[..., None], stats.p_next, marginal[:, None, :])
        R = np.where(seen, stats.r, (stats.p_x * stats.r).sum(1, keepdims=True))
        unvisited = ~stats.terminal & ~seen.any(1)
        terminal = stats.terminal | unvisited
        idx = np.flatnonzero(terminal)
        T[idx] = 0.0
        T[idx, :, idx] = 1.0
        R[idx] = 0.0
        init = stats.initial if initial is None else np.asarray(initial, dtype=np.float64)
        return cls(T, R, terminal, init.copy(), None, unvisited)

    @classmethod
    def from_dataset(
        cls,
        data: DataLike | Statistics,
        n_states: int | None = None,
        n_actions: int | None = None,
        reward_range: tuple[float, float] | None = None,
        terminal: Terminal = None,
        task: int | None = None,
        sparse: bool | None = None,
    ) -> NaiveModel | SparseNaiveModel:
        """The naive model of a dataset (arguments as :func:`~cfb_sb3.identification.bounds.manski_bounds`).

        :param data: DataFrame / dataset with ``.to_dataframe()``, or ``ObservationalStatistics``.
        :param n_states: number of states.
        :param n_actions: number of actions.
        :param reward_range: ``(a, b)`` containing every reward.
        :param terminal: extra terminal states besides the observed ones.
        :param task: the task to use when ``data`` hold several.
        :param sparse: as :func:`~cfb_sb3.identification.bounds.manski_bounds`: a :class:`SparseNaiveModel` (default: when
            ``S * X * S`` exceeds :data:`~cfb_sb3.identification.bounds.SPARSE_ABOVE`).
        """
        _check_data(data, "NaiveModel.from_dataset")
        return cls.from_statistics(_statistics(data, n_states, n_actions, reward_range, terminal, task, sparse))


@dataclass
class SparseNaiveModel(PointMass, SparseTabularModel):
    """:class:`NaiveModel` with sparse rows (the same rules), from :class:`~cfb_sb3.identification.sparse.SparseStatistics`.

    :attr:`unvisited` flags the non-terminal states without observed decisions (made terminal).
    """

    unvisited: np.ndarray | None = field(default=None)

    @classmethod
    def from_statistics(cls, stats: SparseStatistics, initial: np.ndarray | None = None) -> SparseNaiveModel:
        """The naive model of sparse statistics.

        :param stats: :class:`~cfb_sb3.identification.sparse.SparseStatistics`.
        :param initial: (S,) initial distribution (default: the empirical one).
        """
        n_s, n_x = stats.n_states, stats.n_actions
        obs_rows = np.repeat(np.arange(n_s * n_x), np.diff(stats.indptr))
        seen = stats.p_x.reshape(-1) > 0
        unvisited = ~stats.terminal & ~seen.reshape(n_s, n_x).any(1)
        terminal = stats.terminal | unvisited
        # the state's marginal under the demonstrator: sum_x p(x | s) p(. | x, s)
        m_keys, m_of = np.unique((obs_rows // n_x) * n_s + stats.indices, return_inverse=True)
        m_probs = np.bincount(m_of.ravel(), weights=stats.joint, minlength=len(m_keys))
        m_src, m_dst = m_keys // n_s, m_keys % n_s
        m_ptr = np.searchsorted(m_src, np.arange(n_s + 1))
        rows = np.arange(n_s * n_x)
        state = rows // n_x
        kind = np.where(terminal[state], 2, np.where(seen, 0, 1))  # 0 observed row, 1 marginal, 2 self-loop
        lengths = np.where(kind == 0, np.diff(stats.indptr), np.where(kind == 1, m_ptr[state + 1] - m_ptr[state], 1))
        indptr = np.zeros(n_s * n_x + 1, dtype=np.int64)
        np.cumsum(lengths, out=indptr[1:])
        indices = np.empty(int(indptr[-1]), dtype=np.int64)
        probs = np.empty(int(indptr[-1]))
        entry_row = np.repeat(rows, lengths)
        offset = np.arange(len(entry_row)) - indptr[entry_row]
        k = kind[entry_row]
        obs_at = stats.indptr[entry_row] + offset
        m_at = m_ptr[entry_row // n_x] + offset
        on_obs, on_m, on_t = k == 0, k == 1, k == 2
        indices[on_obs], probs[on_obs] = stats.indices[obs_at[on_obs]], stats.p_next[obs_at[on_obs]]
        indices[on_m], probs[on_m] = m_dst[m_at[on_m]], m_probs[m_at[on_m]]
        indices[on_t], probs[on_t] = entry_row[on_t] // n_x, 1.0
        r = stats.r.reshape(-1)
        R = np.where(seen, r, np.repeat((stats.p_x * stats.r).sum(1), n_x))
        R[kind == 2] = 0.0
        init = stats.initial if initial is None else np.asarray(initial, dtype=np.float64)
        return cls(indptr, indices, probs, R.reshape(n_s, n_x), terminal, init.copy(), None, unvisited)
