"""Posterior draws state by state: the rows of a world drawn when a learner first needs them (lazy draws).

A draw of :class:`~cfb_sb3.posterior.sampler.PosteriorSampler` is independent across states: the Dirichlet
``q`` of every ``(s, x)`` (Eqs. 5–6), the finite-sample posterior of ``p(s', x | s)`` (one Dirichlet per
state), the ``U[a, b]`` landing rewards of unidentified pairs ``(s, s')`` (shared by the actions of
``s``) and the rewards of Eqs. (7)–(8) are all drawn per state.  The one global piece is the potential
completion of ``reward_model="potential"`` (:class:`~cfb_sb3.identification.reward_completion.PotentialCompletion`): the
potentials ``Φ`` of the states the fit leaves undetermined, one vector per world, which fix the rewards
of the pairs they touch.  So a world can be drawn as ``Φ`` (when there is a completion) plus the rows of
each state at the moment an episode first needs them, with the same distribution as a full draw: a
draw then costs what an episode visits.  :class:`RowSampler` does this from padded per-state tables
(every ``(s, x)`` row padded to the widest support ``K``); :class:`FixedRows` serves a fixed model
(the naive model, the truth) through the same interface.

The interface a lazily drawing environment (:class:`~cfb_sb3.tabular_envs.posterior_vec_env.PosteriorVecEnv` with
``lazy=True``) uses: ``n_states``, ``n_actions``, ``width``, ``terminal``, ``initial``,
``has_potentials``, ``draw_potentials(n, rng)``, ``draw_rows(states, rng, potentials, worlds)`` and
``completed_rewards(potentials, worlds, src, dst)``; optionally ``vacuous`` (the states whose rows are implicit:
every state a successor, :attr:`~cfb_sb3.identification.sparse.SparseBounds.vacuous`) and
``step_vacuous(memos, states, actions, rng)``, which steps from them without drawing them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from cfb_sb3.core.csr import padded_rows, reduce_rows
from cfb_sb3.identification.bounds import weak_shrink
from cfb_sb3.identification.reward_fit import PotentialCompletion
from cfb_sb3.core.sources import FixedRows
from cfb_sb3.core.sparse_model import SparseTabularModel

__all__ = ["FULL_DRAW_MAX_ENTRIES", "FixedRows", "RowSampler", "RowTables"]

#: pair kinds: identified landing reward, reward fixed by the potential completion, unidentified (``[a, b]``)
KNOWN, COMPLETED, UNSEEN = 0, 1, 2
#: the most entries the vacuous rows of a whole drawn world may take (each ``S`` wide; 24 bytes an entry)
FULL_DRAW_MAX_ENTRIES = 2**26


@dataclass(frozen=True)
class RowTables:
    """Entries of the identified set, per ``(s, x)`` row, in CSR form (rows ``s * X + x``, successors sorted).

    :param n_states: ``S``.
    :param n_actions: ``X``.
    :param indptr: (S * X + 1,) row pointers.
    :param indices: (nnz,) successors ``s'`` on the support.
    :param joint: (nnz,) ``p(s', x | s)``.
    :param p_next: (nnz,) ``p(s' | x, s)``.
    :param counts: (nnz,) transition counts ``n(s, x, s')`` (``None`` without data).
    :param landing_known: (nnz,) bool, whether the landing reward ``g(s, s')`` is identified.
    :param landing_value: (nnz,) that reward (0 where not identified).
    :param miss: (S * X,) ``p(¬x | s)``.
    :param shrink: (S * X,) the weak-confounding ``λ`` (1 for Manski bounds).
    :param reward_lower: (S * X,) lower reward bound (Eq. 7 or 14).
    :param reward_upper: (S * X,) upper reward bound (Eq. 8 or 14).
    :param r: (S * X,) ``r(s, x)``, the observed mean reward.
    :param terminal: (S,) bool, absorbing zero-reward states (their rows are ignored: a self-loop).
    :param initial: (S,) initial distribution of the drawn worlds.
    :param reward_range: ``(a, b)``.
    :param reward_model: ``"potential"``, ``"transition"`` or ``"manski"``.
    :param alpha: weak-confounding ``α`` (``None`` for Manski bounds).
    :param beta: weak-confounding ``β``.
    :param vacuous: (S,) bool, the states whose rows are implicit (no entries: every state a successor, ``p(x | s) = 0``,
        :attr:`~cfb_sb3.identification.sparse.SparseBounds.vacuous`); ``None``: none.
    """

    n_states: int
    n_actions: int
    indptr: np.ndarray
    indices: np.ndarray
    joint: np.ndarray
    p_next: np.ndarray
    counts: np.ndarray | None
    landing_known: np.ndarray
    landing_value: np.ndarray
    miss: np.ndarray
    shrink: np.ndarray
    reward_lower: np.ndarray
    reward_upper: np.ndarray
    r: np.ndarray
    terminal: np.ndarray
    initial: np.ndarray
    reward_range: tuple[float, float]
    reward_model: str
    alpha: float | None = None
    beta: float | None = None
    vacuous: np.ndarray | None = None

    @classmethod
    def from_dense(
        cls,
        support: np.ndarray,
        joint: np.ndarray,
        p_next: np.ndarray,
        counts: np.ndarray | None,
        landing_known: np.ndarray,
        landing_value: np.ndarray,
        **rows: Any,  # the other RowTables fields, of several types
    ) -> RowTables:
        """Tables from dense (S, X, S) arrays (and (S, S) landing arrays); ``rows`` are the other fields, (S, X) ones
        flattened here."""
        n_s, n_x, _ = support.shape
        flat, succ = np.nonzero(support.reshape(n_s * n_x, n_s))
        indptr = np.zeros(n_s * n_x + 1, dtype=np.int64)
        np.cumsum(np.bincount(flat, minlength=n_s * n_x), out=indptr[1:])
        src = flat // n_x
        cut = (flat, succ)
        for key in ("miss", "shrink", "reward_lower", "reward_upper", "r"):
            rows[key] = np.asarray(rows[key], dtype=np.float64).reshape(n_s * n_x)
        rows.update(n_states=n_s, n_actions=n_x)
        return cls(
            indptr=indptr,
            indices=succ.astype(np.int64),
            joint=joint.reshape(n_s * n_x, n_s)[cut],
            p_next=p_next.reshape(n_s * n_x, n_s)[cut],
            counts=None if counts is None else counts.reshape(n_s * n_x, n_s)[cut],
            landing_known=landing_known[src, succ],
            landing_value=landing_value[src, succ],
            **rows,
        )


class RowSampler:
    """Draws the rows of posterior worlds state by state (see the module docstring).

    The distribution of the rows of one state, and of ``Φ``, is exactly that of the same rows in
    :meth:`PosteriorSampler.sample() <cfb_sb3.posterior.sampler.PosteriorSampler.sample>`; only the random stream
    differs.

    :param tables: the identified set's entries (:class:`RowTables`).
    :param completion: the potential completion (``reward_model="potential"``), or ``None``.
    :param unseen_reward: ``"uniform"`` or ``"lower"``, as :class:`~cfb_sb3.posterior.sampler.PosteriorSampler`.
    :param finite_sample: draw ``p(s', x | s)`` from its posterior given the counts, per state.
    """

    def __init__(
        self,
        tables: RowTables,
        completion: PotentialCompletion | None = None,
        unseen_reward: str = "uniform",
        finite_sample: bool = False,
    ) -> None:
        if unseen_reward not in ("lower", "uniform"):
            raise ValueError(f"unseen_reward must be 'lower' or 'uniform', got {unseen_reward!r}")
        if finite_sample and tables.counts is None:
            raise ValueError("finite_sample=True needs counts: build the bounds from data, not exact statistics")
        t = tables
        n_s, n_x = t.n_states, t.n_actions
        self.n_states, self.n_actions = n_s, n_x
        self.reward_model = t.reward_model
        self.reward_range = (float(t.reward_range[0]), float(t.reward_range[1]))
        self.terminal = np.asarray(t.terminal, dtype=bool).copy()
        self.initial = np.asarray(t.initial, dtype=np.float64).copy()
        self.unseen_reward = unseen_reward
        self.finite_sample = bool(finite_sample)
        self.weak = t.alpha is not None and t.beta is not None
        # weak: alpha and beta are not None (checked just above)
        self.alpha, self.beta = (float(cast(float, t.alpha)), float(cast(float, t.beta))) if self.weak else (0.0, 0.0)
        self.completion = completion if t.reward_model != "manski" else None
        self.landing = t.reward_model != "manski"
        self.vacuous = np.zeros(n_s, dtype=bool) if t.vacuous is None else np.asarray(t.vacuous, dtype=bool).copy()
        if np.any(self.vacuous & self.terminal):
            raise ValueError(f"vacuous states must not be terminal, got {np.flatnonzero(self.vacuous & self.terminal)[:5]}")
        if self.vacuous.any() and self.completion is not None:
            raise ValueError("vacuous (implicit) rows are not kept under reward_model='potential': its bounds fill them")
        term_rows = np.repeat(self.terminal, n_x)

        # terminal rows become a single self-loop entry (their probabilities and rewards are overridden)
        lengths = np.diff(t.indptr)
        keep = ~np.repeat(term_rows, lengths)
        indptr = np.zeros(n_s * n_x + 1, dtype=np.int64)
        np.cumsum(np.where(term_rows, 1, lengths), out=indptr[1:])
        n_e = int(indptr[-1])
        rows_t = np.flatnonzero(term_rows)
        dst = np.empty(n_e, dtype=np.int64)
        live_at = np.ones(n_e, dtype=bool)
        live_at[indptr[rows_t]] = False
        dst[live_at] = t.indices[keep]
        dst[~live_at] = rows_t // n_x

        def entries(values: np.ndarray, fill: float) -> np.ndarray:
            out = np.full(n_e, fill, dtype=values.dtype)
            out[live_at] = values[keep]
            return out

        row, pos, k = padded_rows(indptr, n_s * n_x)
        self._indptr = indptr
        self.width = k
        shape = (n_s * n_x, k)

        def pad(values: np.ndarray, fill: float = 0) -> np.ndarray:
            out = np.full(shape, fill, dtype=values.dtype)
            out[row, pos] = values
            return out.reshape(n_s, n_x, k)

        self._succ = pad(dst)
        self._valid = pad(np.ones(n_e, dtype=bool), False)
        self._joint = pad(entries(np.asarray(t.joint, dtype=np.float64), 1.0))
        self._p_next = pad(entries(np.asarray(t.p_next, dtype=np.float64), 1.0))
        self._counts = None if t.counts is None else pad(entries(np.asarray(t.counts, dtype=np.float64), 0.0))
        self._miss = np.where(term_rows, 0.0, t.miss).reshape(n_s, n_x)
        self._shrink = np.asarray(t.shrink, dtype=np.float64).reshape(n_s, n_x).copy()
        a, b = self.reward_range
        self._r = np.asarray(t.r, dtype=np.float64).reshape(n_s, n_x)
        self._r_lo = np.where(term_rows, 0.0, t.reward_lower).reshape(n_s, n_x)
        self._r_hi = np.where(term_rows, 0.0, t.reward_upper).reshape(n_s, n_x)

        # landing pairs (s, s'), shared by the actions of s: one table row per state
        src = row // n_x
        key = src * n_s + dst
        pairs, inverse = np.unique(key, return_inverse=True)
        pair_src = pairs // n_s
        first = np.searchsorted(pair_src, np.arange(n_s))
        local = np.arange(len(pairs)) - first[pair_src]
        self._n_pairs = n_p = max(int(local.max(initial=0)) + 1, 1)
        self._pair = pad(local[inverse].astype(np.int64))
        known = entries(np.asarray(t.landing_known, dtype=bool), True)
        value = entries(np.asarray(t.landing_value, dtype=np.float64), 0.0)
        kind = np.where(known, KNOWN, UNSEEN).astype(np.int8)
        if self.completion is not None:
            c = self.completion
            done = np.isin(key, c.pair_src.astype(np.int64) * n_s + c.pair_dst)
            kind[done] = COMPLETED
        self._pair_kind = np.full((n_s, n_p), KNOWN, dtype=np.int8)
        self._pair_value = np.zeros((n_s, n_p))
        self._pair_dst = np.zeros((n_s, n_p), dtype=np.int64)
        self._pair_kind[pair_src, local] = kind[np.unique(inverse, return_index=True)[1]]
        self._pair_value[pair_src, local] = value[np.unique(inverse, return_index=True)[1]]
        self._pair_dst[pair_src, local] = pairs % n_s
        # extremes of the landing reward over each row's support (the weak shrinkage of finite-sample draws)
        if self.landing:
            lo_e = np.where(kind == KNOWN, value, a)
            hi_e = np.where(kind == KNOWN, value, b)
            self._g_min = reduce_rows(np.minimum, lo_e, indptr, a).reshape(n_s, n_x)
            self._g_max = reduce_rows(np.maximum, hi_e, indptr, b).reshape(n_s, n_x)
            self._g_obs = pad(np.where(kind == KNOWN, value, 0.0))
        else:
            self._g_min = np.full((n_s, n_x), a)
            self._g_max = np.full((n_s, n_x), b)

    # ------------------------------------------------------------------ potentials
    @property
    def has_potentials(self) -> bool:
        """Whether a world has a global part (the potentials ``Φ`` of the completion)."""
        return self.completion is not None and len(self.completion.pair_src) > 0

    def draw_potentials(self, n: int, rng: np.random.Generator | None) -> np.ndarray | None:
        """(n, S) potentials of ``n`` worlds (``rng=None``: the centre of every interval), or ``None``."""
        if not self.has_potentials:
            return None
        assert self.completion is not None
        return self.completion.fill_many(int(n), rng)

    def completed_rewards(self, potentials: np.ndarray, worlds: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
        """``clip(c + Φ_w(dst) − Φ_w(src), a, b)`` (:meth:`PotentialCompletion.pair_rewards`), broadcasting
        ``worlds`` (indices into the rows of the (n, S) ``potentials``) against ``src`` and ``dst``."""
        assert self.completion is not None
        a, b = self.reward_range
        return np.clip(self.completion.step_cost + potentials[worlds, dst] - potentials[worlds, src], a, b)

    # ------------------------------------------------------------------ rows
    def _observed(self, states: np.ndarray, rng: np.random.Generator):
        """``(joint, miss, p_next, shrink)`` of ``states`` drawn from the counts' posterior (one Dirichlet per state)."""
        assert self._counts is not None
        counts = self._counts[states]
        w = rng.standard_gamma(counts)
        tot = w.sum((1, 2))
        joint = np.divide(w, tot[:, None, None], out=np.zeros_like(w), where=tot[:, None, None] > 0)
        p_x = joint.sum(-1)
        p_next = np.divide(joint, p_x[..., None], out=np.zeros_like(joint), where=p_x[..., None] > 0)
        term = self.terminal[states]
        miss = np.where(term[:, None], 0.0, 1.0 - p_x)
        shrink = self._shrink[states]
        if self.weak:
            valid = self._valid[states]
            r_obs = (p_next * self._g_obs[states]).sum(-1) if self.landing else self._r[states]
            # Eq. (13)'s shrinkage on the padded rows (pads: p_next 0 and off the support, as off a dense support)
            shrink = weak_shrink(
                p_next, p_x > 0, valid, r_obs, self._g_min[states], self._g_max[states], self.alpha, self.beta
            )
        joint[term] = 0.0
        joint[term, :, 0] = 1.0
        return joint, miss, p_next, shrink

    def draw_rows(
        self,
        states: np.ndarray,
        rng: np.random.Generator,
        potentials: np.ndarray | None = None,
        worlds: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The rows of ``states`` in independent worlds, one world per entry of ``states``.

        :param states: (m,) states (repeats allowed: each entry is its own world's row).
        :param rng: the generator to draw with.
        :param potentials: (n_worlds, S) potentials (:meth:`draw_potentials`) when :attr:`has_potentials`; without
            them the rewards the potentials fix are NaN (and so is ``expected`` there), for the caller to fill in
            with :meth:`completed_rewards` (an environment does so per step, for its worlds' current potentials).
        :param worlds: (m,) the row of ``potentials`` each entry belongs to.
        :return: ``(succ, prob, reward, expected)``: (m, X, K) successors, probabilities and landing rewards
            (pads: probability 0, any reward), and the (m, X) expected reward ``R(s, x)``.  The rows of :attr:`vacuous`
            states have no entries here (probability 0 throughout): :meth:`step_vacuous` steps from them,
            :meth:`draw_model` draws them whole.
        """
        states = np.asarray(states, dtype=np.int64)
        valid = self._valid.take(states, 0)  # (np.take and einsum: several times cheaper than fancy indexing and
        # reductions over a short last axis, which is what a lazily drawing env pays per world)
        # Eqs. (5)-(6): q ~ Dirichlet(1) over the support (normalised unit exponentials; vacuous rows have no entries)
        q = rng.standard_exponential(valid.shape)
        q *= valid
        tot = np.einsum("mxk->mx", q)
        tot[tot == 0] = 1.0
        q /= tot[..., None]
        if self.finite_sample:
            joint, miss, p_next, shrink = self._observed(states, rng)
        else:
            joint, miss = self._joint.take(states, 0), self._miss.take(states, 0)
            p_next, shrink = (self._p_next.take(states, 0), self._shrink.take(states, 0)) if self.weak else (None, None)
        if self.weak:
            assert p_next is not None and shrink is not None
            q = p_next + shrink[..., None] * (q - p_next)  # Eq. (13): stay in the weak-confounding box
            q *= valid
        prob = joint + miss[..., None] * q
        a, b = self.reward_range
        if self.landing:
            kind = self._pair_kind.take(states, 0)
            g = self._pair_value.take(states, 0)
            unseen = kind == UNSEEN
            g[unseen] = rng.uniform(a, b, int(np.count_nonzero(unseen))) if self.unseen_reward == "uniform" else a
            if self.has_potentials:
                i, j = np.nonzero(kind == COMPLETED)
                if potentials is None:
                    g[i, j] = np.nan  # the caller fills them in from its world's potentials (completed_rewards)
                else:
                    if worlds is None:
                        raise ValueError("potentials= needs worlds=, the row of potentials each state's world has")
                    world = np.asarray(worlds, dtype=np.int64)[i]
                    g[i, j] = self.completed_rewards(potentials, world, states[i], self._pair_dst[states[i], j])
            flat = self._pair.take(states, 0) + (np.arange(len(states)) * self._n_pairs)[:, None, None]
            reward = g.ravel().take(flat)  # g(s, s') of each entry (pads: some pair's; their probability is 0)
            expected = np.einsum("mxk,mxk->mx", prob, reward)
        else:
            lo, hi = self._r_lo.take(states, 0), self._r_hi.take(states, 0)
            if self.finite_sample:
                r = self._r[states]
                p_x = 1.0 - miss
                lo, hi = p_x * r + a * miss, p_x * r + b * miss  # Eqs. (7)-(8) with the drawn p(x | s)
                if self.weak:  # Eq. (14)
                    seen = p_x > 0
                    lo = np.where(seen, np.maximum(lo, r - self.alpha * miss), lo)
                    hi = np.where(seen, np.minimum(hi, r + self.beta * miss), hi)
            expected = lo + (hi - lo) * rng.random(lo.shape)
            reward = np.broadcast_to(expected[..., None], prob.shape).copy()
        term = self.terminal[states]
        if term.any():  # observed terminal states: absorbing, zero reward
            prob[term] = 0.0
            prob[term, :, 0] = 1.0
            reward[term] = 0.0
            expected[term] = 0.0
        return self._succ.take(states, 0), prob, reward, expected

    # ------------------------------------------------------------------ whole worlds
    def mean_rows(self, states: np.ndarray, potentials: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        """The rows of the expected world (``E[q]`` uniform on the support, ``E[U[a, b]]``, the completion at the centre
        of its intervals when ``potentials`` is ``None``): ``(succ, prob, reward, expected)`` as :meth:`draw_rows`."""
        states = np.asarray(states, dtype=np.int64)
        valid = self._valid[states]
        q = valid / np.maximum(valid.sum(-1, keepdims=True), 1)  # E[Dirichlet(1)] = uniform on the support
        if self.weak:
            p_next, shrink = self._p_next[states], self._shrink[states]
            q = p_next + shrink[..., None] * (q - p_next)
        prob = self._joint[states] + self._miss[states][..., None] * q
        a, b = self.reward_range
        if not self.landing:
            expected = 0.5 * (self._r_lo[states] + self._r_hi[states])
            return self._succ[states], prob, np.broadcast_to(expected[..., None], prob.shape).copy(), expected
        kind = self._pair_kind[states]
        g = np.where(kind == UNSEEN, 0.5 * (a + b) if self.unseen_reward == "uniform" else a, self._pair_value[states])
        if self.has_potentials:
            centre = self.draw_potentials(1, None) if potentials is None else potentials
            assert centre is not None
            i, j = np.nonzero(kind == COMPLETED)
            g[i, j] = self.completed_rewards(centre, np.zeros(len(i), dtype=np.int64), states[i], self._pair_dst[states[i], j])
        reward = np.where(valid, np.take_along_axis(g[:, None, :], self._pair[states], axis=2), 0.0)
        return self._succ[states], prob, reward, (prob * reward).sum(-1)

    def step_vacuous(
        self, memos: list[dict[tuple[int, int, int], Any]], states: np.ndarray, actions: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """One step from each of the rows ``(states[i], actions[i])`` of :attr:`vacuous` states, in world ``i``.

        Such a row of a draw is ``T(s, x, ·) = q ~ Dirichlet(1)`` over all ``S`` states (``p(x | s) = 0``: all mass is
        misaligned, Eqs. 5–6, and ``λ = 1``), so the successors of repeated steps from it in one world are a Pólya urn:
        a fresh uniform state with probability ``S / (S + n)``, else one of the ``n`` earlier successors, uniformly —
        the law of steps in a full draw, without the ``S`` entries.  Landing rewards ``g(s, s') ~ U[a, b]`` (or ``a``,
        ``unseen_reward="lower"``; no pair of a vacuous state is identified) and, for ``reward_model="manski"``,
        ``R(s, x) ~ U[lower, upper]``, are drawn on first use and kept, as a full draw keeps them.

        :param memos: one dict per step: its world's record (earlier successors and rewards), updated here.
        :param states: (m,) vacuous states.
        :param actions: (m,) actions.
        :param rng: the generator to draw with.
        :return: ``(succ, reward)``, (m,) each.
        """
        n_s = self.n_states
        m = len(states)
        u, v = rng.random(m), rng.random(m)
        a, b = self.reward_range
        uniform = self.unseen_reward == "uniform"
        succ = np.empty(m, dtype=np.int64)
        reward = np.empty(m)
        for i, (memo, s, x) in enumerate(zip(memos, np.asarray(states).tolist(), np.asarray(actions).tolist(), strict=True)):
            seen = memo.setdefault((0, s, x), [])
            j = int(u[i] * (n_s + len(seen)))
            nxt = j if j < n_s else seen[j - n_s]
            seen.append(nxt)
            succ[i] = nxt
            if self.landing:
                g = memo.get((1, s, nxt))
                if g is None:
                    g = memo[(1, s, nxt)] = a + (b - a) * v[i] if uniform else a
            else:
                g = memo.get((2, s, x))
                if g is None:
                    lo, hi = self._r_lo[s, x], self._r_hi[s, x]
                    g = memo[(2, s, x)] = lo + (hi - lo) * v[i]
            reward[i] = g
        return succ, reward

    def _vacuous_block(self, states: np.ndarray, rng: np.random.Generator | None) -> tuple[np.ndarray, ...]:
        """Whole rows of :attr:`vacuous` ``states`` (``rng=None``: their expectation): (m, X, S) probabilities and
        landing rewards, (m, X) expected rewards (the law :meth:`step_vacuous` steps by)."""
        n_s, n_x, m = self.n_states, self.n_actions, len(states)
        a, b = self.reward_range
        if rng is None:
            prob = np.full((m, n_x, n_s), 1.0 / n_s)
        else:
            prob = rng.standard_exponential((m, n_x, n_s))
            prob /= prob.sum(-1, keepdims=True)
        if self.landing:
            if self.unseen_reward == "lower":
                g = np.full((m, n_s), a)
            else:
                g = np.full((m, n_s), 0.5 * (a + b)) if rng is None else rng.uniform(a, b, (m, n_s))
            reward = np.broadcast_to(g[:, None, :], prob.shape)
            return prob, reward, np.einsum("mxs,ms->mx", prob, g)
        lo, hi = self._r_lo[states], self._r_hi[states]
        expected = 0.5 * (lo + hi) if rng is None else lo + (hi - lo) * rng.random(lo.shape)
        return prob, np.broadcast_to(expected[..., None], prob.shape), expected

    def draw_model(self, rng: np.random.Generator | None, chunk_entries: int = 2**20) -> SparseTabularModel:
        """A whole world (``rng=None``: the expected world), drawn state block by state block, as a
        :class:`~cfb_sb3.core.sparse_model.SparseTabularModel` (for learners that need the whole model: planning, DPT).

        The rows of :attr:`vacuous` states take ``S`` entries each here: a ``ValueError`` names the size when they
        would exceed :data:`FULL_DRAW_MAX_ENTRIES` (lazily drawing environments step from them without it).
        """
        n_s, n_x = self.n_states, self.n_actions
        vac = np.flatnonzero(self.vacuous)
        n_vac = len(vac) * n_x * n_s
        if n_vac > FULL_DRAW_MAX_ENTRIES:
            raise ValueError(
                f"a whole drawn world needs the rows of {len(vac):,} states the data never left over all {n_s:,} states: "
                f"{len(vac) * n_x:,} rows x {n_s:,} = {n_vac:,} entries (about {n_vac * 24 / 2**30:.1f} GiB), above "
                f"FULL_DRAW_MAX_ENTRIES = {FULL_DRAW_MAX_ENTRIES:,}; step in lazily drawn worlds "
                f"(PosteriorVecEnv(lazy=True)), or mark such states terminal"
            )
        potentials = self.draw_potentials(1, rng)
        chunk = max(1, int(chunk_entries) // (n_x * self.width))
        parts = []
        for start in range(0, n_s, chunk):
            states = np.arange(start, min(n_s, start + chunk))
            if rng is None:
                succ, prob, rew, expected = self.mean_rows(states, potentials)
            else:
                succ, prob, rew, expected = self.draw_rows(states, rng, potentials, np.zeros(len(states), dtype=np.int64))
            valid = self._valid[states]
            parts.append((succ[valid], prob[valid], rew[valid], expected))
        explicit = [np.concatenate([p[i] for p in parts]) for i in range(3)]
        expected = np.concatenate([p[3] for p in parts]).reshape(n_s, n_x)
        if not len(vac):
            indptr, (indices, probs, rewards) = self._indptr.copy(), explicit
        else:  # the vacuous rows' S entries each, between the explicit rows
            lengths = np.diff(self._indptr) + np.repeat(self.vacuous, n_x) * n_s
            indptr = np.zeros(n_s * n_x + 1, dtype=np.int64)
            np.cumsum(lengths, out=indptr[1:])
            row, pos, _ = padded_rows(self._indptr, n_s * n_x)
            at = indptr[row] + pos
            indices = np.empty(int(indptr[-1]), dtype=np.int64)
            probs, rewards = np.empty(len(indices)), np.empty(len(indices))
            indices[at], probs[at], rewards[at] = explicit
            block = max(1, int(chunk_entries) // (n_x * n_s))
            for i in range(0, len(vac), block):
                states = vac[i : i + block]
                prob, rew, exp_r = self._vacuous_block(states, rng)
                at = (indptr[states * n_x][:, None] + np.arange(n_x * n_s)).ravel()
                indices[at] = np.tile(np.arange(n_s), len(states) * n_x)
                probs[at], rewards[at] = prob.ravel(), rew.ravel()
                expected[states] = exp_r
        return SparseTabularModel(
            indptr,
            indices,
            probs,
            expected,
            self.terminal.copy(),
            self.initial.copy(),
            rewards if self.landing else None,
        )
