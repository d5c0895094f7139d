"""Exact tabular confounded MDPs (paper §2, Definition 1).

A :class:`TabularCMDP` holds the structural model of a finite CMDP: the exogenous distribution
``P(u | s)``, the transition function ``f_S(s, x, u)``, the reward function ``f_Y(s, x, u)`` and the
behaviour policy ``f_X(s, u)`` of the demonstrator (possibly a per-episode mixture of demonstrator
types).  From it everything is computed exactly:

* the interventional model ``T(s, x, s') = P(s' | s, do(x))`` and ``R(s, x)`` (Eq. 1);
* the observational conditionals ``p(x | s)``, ``p(s' | x, s)`` and ``r(s, x)`` that an infinite
  dataset of demonstrations would show;
* finite-horizon planning and exact policy evaluation, in numpy and (differentiably) in torch.

Terminal states are absorbing with zero reward in every model this module builds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch as th

__all__ = ["TabularCMDP", "TabularModel", "evaluate_policy", "evaluate_policy_torch", "plan_optimal_policy", "q_values"]


def _as_policy(policy: np.ndarray, n_states: int, n_actions: int) -> np.ndarray:
    policy = np.asarray(policy, dtype=np.float64)
    if policy.ndim == 1:  # deterministic: one action index per state
        if policy.shape != (n_states,):
            raise ValueError(f"a deterministic policy must have shape ({n_states},), got {policy.shape}")
        idx = policy.astype(np.int64)
        if np.any(idx < 0) or np.any(idx >= n_actions):
            raise ValueError(f"policy actions must lie in [0, {n_actions}), got {idx.min()}..{idx.max()}")
        out = np.zeros((n_states, n_actions))
        out[np.arange(n_states), idx] = 1.0
        return out
    if policy.shape[-2:] != (n_states, n_actions) or policy.ndim not in (2, 3):
        raise ValueError(f"policy must have shape (S, X)=({n_states}, {n_actions}) or (H, S, X), got {policy.shape}")
    if np.any(policy < -1e-12) or not np.allclose(policy.sum(-1), 1.0, atol=1e-6):
        raise ValueError("policy rows must be probability vectors over actions")
    return policy


def evaluate_policy(
    policy: np.ndarray,
    transition: np.ndarray,
    reward: np.ndarray,
    initial: np.ndarray,
    horizon: int,
    gamma: float,
) -> float:
    """Exact expected discounted return ``E[sum_{t<H} gamma^t R(S_t, X_t)]`` of a policy.

    :param policy: (S, X) stationary, (H, S, X) time-dependent, or (S,) deterministic action indices.
    :param transition: (S, X, S) interventional transition ``T``.
    :param reward: (S, X) expected reward ``R``.
    :param initial: (S,) initial state distribution.
    :param horizon: number of decision steps ``H``.
    :param gamma: discount factor.
    """
    n_states, n_actions = reward.shape
    pi = _as_policy(policy, n_states, n_actions)
    value = np.zeros(n_states)
    for t in reversed(range(horizon)):
        pi_t = pi[t] if pi.ndim == 3 else pi
        q = reward + gamma * transition @ value
        value = np.einsum("sx,sx->s", pi_t, q)
    return float(initial @ value)


def evaluate_policy_torch(
    policy: th.Tensor,
    transition: th.Tensor,
    reward: th.Tensor,
    initial: th.Tensor,
    horizon: int,
    gamma: float,
) -> th.Tensor:
    """Differentiable twin of :func:`evaluate_policy` for a stationary (S, X) policy tensor.

    Gradients flow into ``policy`` (and the model tensors, if they require grad); this is the exact
    ``J(theta)`` that the exact meta-gradient of Eq. (2) is computed from.
    """
    value = th.zeros(reward.shape[0], dtype=reward.dtype, device=reward.device)
    for _ in range(horizon):
        q = reward + gamma * transition @ value
        value = (policy * q).sum(-1)
    return initial @ value


def q_values(transition: np.ndarray, reward: np.ndarray, horizon: int, gamma: float) -> np.ndarray:
    """Finite-horizon optimal Q-values ``Q_t(s, x)`` for ``t = 0..H-1``, shape (H, S, X)."""
    n_states, n_actions = reward.shape
    out = np.empty((horizon, n_states, n_actions))
    value = np.zeros(n_states)
    for t in reversed(range(horizon)):
        q = reward + gamma * transition @ value
        out[t] = q
        value = q.max(-1)
    return out


def plan_optimal_policy(
    transition: np.ndarray, reward: np.ndarray, horizon: int, gamma: float, *, stationary: bool = True
) -> np.ndarray:
    """Optimal policy by backward induction over ``horizon`` steps.

    :param stationary: if True (default) return the deterministic (S, X) policy greedy w.r.t. the
        first-step Q-values (what an observation without time can represent; with ``gamma < 1`` and a
        long horizon it is the discounted-optimal policy); else the full (H, S, X) policy.
    """
    q = q_values(transition, reward, horizon, gamma)
    n_actions = reward.shape[1]
    greedy = np.eye(n_actions)[q.argmax(-1)]
    return greedy[0] if stationary else greedy


@dataclass
class TabularCMDP:
    """Structural model of a finite confounded MDP (Definition 1).

    :param wind_probs: (S, U) exogenous distribution ``P(u | s)`` of the confounder.
    :param next_state: (S, X, U) integer transition function ``f_S(s, x, u)``.
    :param reward_fn: (S, X, U) reward function ``f_Y(s, x, u)``.
    :param terminal: (S,) bool; terminal states are absorbing with zero reward.
    :param initial: (S,) initial state distribution.
    :param behaviour: the demonstrator ``f_X``: an (S, U, X) array of action probabilities given
        state and confounder, or a sequence of ``(weight, (S, U, X) array)`` demonstrator types, one
        drawn per episode.
    :param horizon: episode length ``H`` (time limit).
    :param gamma: discount factor.
    :param obs_table: optional (S, obs_dim) observation emitted in each state.
    :param reward_range: optional ``(a, b)`` interval containing every reward; computed if omitted.
    :param state_labels: optional name of each state (the windy envs: ``(x, y, phase)``).
    :param success: optional (S,) bool mask of the states that count as reaching the goal
        (``info["is_success"]`` of the tabular envs).
    :param passage: optional (S,) bool mask of the states in a windy passage (diagnostics).
    """

    wind_probs: np.ndarray
    next_state: np.ndarray
    reward_fn: np.ndarray
    terminal: np.ndarray
    initial: np.ndarray
    behaviour: np.ndarray | Sequence[tuple[float, np.ndarray]] | None = None
    horizon: int = 512
    gamma: float = 0.99
    obs_table: np.ndarray | None = None
    reward_range: tuple[float, float] | None = None
    state_labels: list | None = None
    success: np.ndarray | None = None
    passage: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.wind_probs = np.asarray(self.wind_probs, dtype=np.float64)
        self.next_state = np.asarray(self.next_state, dtype=np.int64)
        self.reward_fn = np.asarray(self.reward_fn, dtype=np.float64)
        self.terminal = np.asarray(self.terminal, dtype=bool)
        self.initial = np.asarray(self.initial, dtype=np.float64)
        n_s, n_x, n_u = self.next_state.shape
        if self.wind_probs.shape != (n_s, n_u):
            raise ValueError(f"wind_probs must have shape {(n_s, n_u)}, got {self.wind_probs.shape}")
        if not np.allclose(self.wind_probs.sum(1), 1.0):
            raise ValueError("wind_probs rows must sum to 1")
        if self.reward_fn.shape != (n_s, n_x, n_u):
            raise ValueError(f"reward_fn must have shape {(n_s, n_x, n_u)}, got {self.reward_fn.shape}")
        if self.terminal.shape != (n_s,) or self.initial.shape != (n_s,):
            raise ValueError(f"terminal and initial must have shape ({n_s},)")
        if np.any(self.next_state < 0) or np.any(self.next_state >= n_s):
            raise ValueError("next_state entries must be state indices in [0, S)")
        if not np.isclose(self.initial.sum(), 1.0):
            raise ValueError(f"initial must sum to 1, got {self.initial.sum()}")
        if int(self.horizon) < 1:
            raise ValueError(f"horizon must be a positive integer, got {self.horizon}")
        if not 0.0 <= float(self.gamma) <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {self.gamma}")
        # terminal states: absorbing, zero reward
        term = np.flatnonzero(self.terminal)
        self.next_state[term] = term[:, None, None]
        self.reward_fn[term] = 0.0
        if self.reward_range is None:
            self.reward_range = (float(self.reward_fn.min()), float(self.reward_fn.max()))
        if self.behaviour is not None:
            self.behaviour = self._check_behaviour(self.behaviour)

    # ------------------------------------------------------------------ sizes
    @property
    def n_states(self) -> int:
        return int(self.next_state.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.next_state.shape[1])

    @property
    def n_confounders(self) -> int:
        return int(self.next_state.shape[2])

    def _check_behaviour(self, behaviour: np.ndarray | Sequence[tuple[float, np.ndarray]]) -> list[tuple[float, np.ndarray]]:
        shape = (self.n_states, self.n_confounders, self.n_actions)
        if isinstance(behaviour, np.ndarray):
            behaviour = [(1.0, behaviour)]
        comps = []
        for weight, pol in behaviour:
            pol = np.asarray(pol, dtype=np.float64)
            if pol.shape != shape:
                raise ValueError(f"behaviour policy must have shape (S, U, X)={shape}, got {pol.shape}")
            if not np.allclose(pol.sum(-1), 1.0):
                raise ValueError("behaviour rows must be probability vectors over actions")
            comps.append((float(weight), pol))
        total = sum(w for w, _ in comps)
        if total <= 0:
            raise ValueError("behaviour mixture weights must be positive")
        return [(w / total, p) for w, p in comps]

    # ----------------------------------------------------- interventional (Eq. 1)
    def interventional(self) -> tuple[np.ndarray, np.ndarray]:
        """``T[s, x, s'] = sum_u P(u|s) 1[f_S(s,x,u) = s']`` and ``R[s, x] = sum_u P(u|s) f_Y(s,x,u)``."""
        if "interventional" not in self._cache:
            n_s, n_x, n_u = self.next_state.shape
            T = np.zeros((n_s, n_x, n_s))
            s_idx, x_idx, _ = np.indices((n_s, n_x, n_u))
            w = np.broadcast_to(self.wind_probs[:, None, :], (n_s, n_x, n_u))
            np.add.at(T, (s_idx, x_idx, self.next_state), w)
            R = np.einsum("su,sxu->sx", self.wind_probs, self.reward_fn)
            self._cache["interventional"] = (T, R)
        T, R = self._cache["interventional"]
        return T.copy(), R.copy()

    # --------------------------------------------------------------- observational
    def _behaviour_kernel(self, pol: np.ndarray) -> np.ndarray:
        """State-to-state kernel (S, S) of the true world under a wind-reading policy (S, U, X)."""
        n_s = self.n_states
        K = np.zeros((n_s, n_s))
        s_idx = np.broadcast_to(np.arange(n_s)[:, None, None], self.next_state.shape)
        w = np.einsum("su,sux->sxu", self.wind_probs, pol)
        np.add.at(K, (s_idx, self.next_state), w)
        return K

    def visitation(self, pol: np.ndarray) -> np.ndarray:
        """Expected number of decisions taken in each state per episode under a wind-reading policy."""
        K = self._behaviour_kernel(pol)
        alive = ~self.terminal
        mu = self.initial * alive
        total = np.zeros(self.n_states)
        for _ in range(int(self.horizon)):
            total += mu
            mu = (mu @ K) * alive
            if mu.sum() < 1e-14:
                break
        return total

    def observational(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact observational conditionals ``(p_x, p_next, r)`` under the demonstrator.

        ``p_x[s, x] = P(x | s)``, ``p_next[s, x, s'] = P(s' | x, s)`` (zero rows where ``p_x`` is 0) and
        ``r[s, x] = E[Y | s, x]``.  With a mixture of demonstrator types the conditionals weight each
        type by its expected visits to ``s`` (what a large dataset converges to); in states that no
        type visits the prior weights are used.  Terminal states take no actions: zero rows.
        """
        if self.behaviour is None:
            raise ValueError("this TabularCMDP has no behaviour policy; pass behaviour= to build one")
        if "observational" not in self._cache:
            n_s, n_x, n_u = self.next_state.shape
            comps = self.behaviour
            visits = np.stack([w * self.visitation(p) for w, p in comps])  # (K, S)
            tot = visits.sum(0)
            prior = np.array([w for w, _ in comps])
            rho = np.where(tot > 0, visits / np.where(tot > 0, tot, 1.0), prior[:, None])  # (K, S)
            pol = np.einsum("ks,ksux->sux", rho, np.stack([p for _, p in comps]))  # effective f_X
            joint = np.einsum("su,sux->sxu", self.wind_probs, pol)  # P(x, u | s)
            p_x = joint.sum(-1)
            p_sx_next = np.zeros((n_s, n_x, n_s))
            s_idx, x_idx, _ = np.indices((n_s, n_x, n_u))
            np.add.at(p_sx_next, (s_idx, x_idx, self.next_state), joint)
            r_joint = (joint * self.reward_fn).sum(-1)
            p_x[self.terminal] = 0.0
            p_sx_next[self.terminal] = 0.0
            r_joint[self.terminal] = 0.0
            safe = np.where(p_x > 0, p_x, 1.0)
            p_next = p_sx_next / safe[..., None]
            r = r_joint / safe
            self._cache["observational"] = (p_x, p_next, r)
            self._cache["observational_visits"] = tot
        p_x, p_next, r = self._cache["observational"]
        return p_x.copy(), p_next.copy(), r.copy()

    def observational_visitation(self) -> np.ndarray:
        """Expected demonstrator decisions per state per episode (mixture-weighted), shape (S,)."""
        self.observational()
        return self._cache["observational_visits"].copy()

    # ------------------------------------------------------------ planning / evaluation
    def _model(self, T: np.ndarray | None, R: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        if T is None or R is None:
            T0, R0 = self.interventional()
            T = T0 if T is None else T
            R = R0 if R is None else R
        T = np.asarray(T, dtype=np.float64)
        R = np.asarray(R, dtype=np.float64)
        if T.shape != (self.n_states, self.n_actions, self.n_states) or R.shape != (self.n_states, self.n_actions):
            raise ValueError(f"model shapes must be T (S,X,S) and R (S,X); got {T.shape} and {R.shape}")
        return T, R

    def optimal_policy(
        self, T: np.ndarray | None = None, R: np.ndarray | None = None, *, stationary: bool = True
    ) -> np.ndarray:
        """Deterministic optimal policy (one-hot (S, X)) of the model ``(T, R)`` (default: the truth)."""
        T, R = self._model(T, R)
        return plan_optimal_policy(T, R, int(self.horizon), float(self.gamma), stationary=stationary)

    def evaluate(
        self, policy: np.ndarray, T: np.ndarray | None = None, R: np.ndarray | None = None, *, gamma: float | None = None
    ) -> float:
        """Exact finite-horizon return of ``policy`` in ``(T, R)`` (default: the true interventional model).

        :param gamma: override the discount (``gamma=1`` gives the undiscounted episode return).
        """
        T, R = self._model(T, R)
        g = float(self.gamma if gamma is None else gamma)
        return evaluate_policy(policy, T, R, self.initial, int(self.horizon), g)

    def optimal_confounded_policy(self) -> np.ndarray:
        """Optimal policy of an agent that *senses* the confounder: (S, U, X) one-hot.

        Backward induction over (state, wind); returned is the first-step (stationary) rule, ties
        broken towards the lowest action index.
        """
        value = np.zeros(self.n_states)
        q = None
        for _ in range(int(self.horizon)):
            q = self.reward_fn + self.gamma * value[self.next_state]  # (S, X, U)
            value = np.einsum("su,su->s", self.wind_probs, q.max(1))
        assert q is not None
        greedy = q.argmax(1)  # (S, U)
        return np.eye(self.n_actions)[greedy]

    def success_probability(self, policy: np.ndarray, success: np.ndarray, T: np.ndarray | None = None) -> float:
        """Probability that ``policy`` reaches a state flagged in ``success`` (S,) within the horizon."""
        T, _ = self._model(T, None)
        pi = _as_policy(policy, self.n_states, self.n_actions)
        P = np.einsum("sx,sxt->st", pi if pi.ndim == 2 else pi[0], T)
        mu = self.initial.copy()
        for _ in range(int(self.horizon)):
            mu = mu @ P
        return float(mu[np.asarray(success, dtype=bool)].sum())


@dataclass
class TabularModel:
    """An interventional tabular model ``(T, R)`` that learners can act in (a posterior draw, the
    naive plug-in model, or the truth).

    :param transition: (S, X, S) ``T[s, x, s'] = P(s' | s, do(x))``; rows are probability vectors.
    :param reward: (S, X) expected reward ``R[s, x]``.
    :param terminal: (S,) bool, absorbing zero-reward states.
    :param initial: (S,) initial state distribution.
    :param transition_reward: optional (S, X, S) reward earned on the transition ``s -x-> s'``
        (its expectation under ``T`` is ``reward``); environments emit it when given, else ``reward``.
    """

    transition: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray
    initial: np.ndarray
    transition_reward: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.transition = np.asarray(self.transition, dtype=np.float64)
        self.reward = np.asarray(self.reward, dtype=np.float64)
        self.terminal = np.asarray(self.terminal, dtype=bool)
        self.initial = np.asarray(self.initial, dtype=np.float64)
        n_s, n_x, n_s2 = self.transition.shape
        if n_s != n_s2 or self.reward.shape != (n_s, n_x):
            raise ValueError(
                f"transition must be (S, X, S) and reward (S, X); got {self.transition.shape}, {self.reward.shape}"
            )
        if self.terminal.shape != (n_s,) or self.initial.shape != (n_s,):
            raise ValueError(f"terminal and initial must have shape ({n_s},)")
        if self.transition_reward is not None:
            self.transition_reward = np.asarray(self.transition_reward, dtype=np.float64)
            if self.transition_reward.shape != self.transition.shape:
                raise ValueError("transition_reward must have the shape of transition")

    @property
    def n_states(self) -> int:
        return int(self.transition.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.transition.shape[1])

    @classmethod
    def from_cmdp(cls, cmdp: TabularCMDP) -> TabularModel:
        """The true interventional model of a :class:`TabularCMDP`."""
        T, R = cmdp.interventional()
        n_s, n_x, n_u = cmdp.next_state.shape
        # E[Y | s, do(x), s'] from the structural functions (exact realised rewards when Y = g(s, s'))
        mass = np.zeros((n_s, n_x, n_s))
        s_idx, x_idx, _ = np.indices((n_s, n_x, n_u))
        w = np.broadcast_to(cmdp.wind_probs[:, None, :], (n_s, n_x, n_u))
        np.add.at(mass, (s_idx, x_idx, cmdp.next_state), w * cmdp.reward_fn)
        transition_reward = np.divide(mass, T, out=np.zeros_like(T), where=T > 0)
        return cls(T, R, cmdp.terminal.copy(), cmdp.initial.copy(), transition_reward)
