"""Exact evaluation of SB3 policies on tabular worlds: a learner's starting point, measured without noise.

A feed-forward SB3 policy over a tabular world is a table ``π(x | s)``: one forward pass over the
observation table gives it, and the tabular core then gives its exact return (:func:`policy_value`) and
the exact probability that its episodes ever enter a set of states (:func:`hitting_probability`, e.g.
the windy passages).  No rollouts, no seeds: two meta-initialisations compare exactly.  Worlds may be dense
(:class:`~cfb_sb3.core.cmdp.TabularCMDP`, :class:`~cfb_sb3.core.cmdp.TabularModel`) or sparse
(:class:`~cfb_sb3.core.sparse_model.SparseTabularModel`: sparse matrix products, for large state spaces).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, cast

import numpy as np
import scipy.sparse as sp
import torch as th

from cfb_sb3.core.cmdp import TabularCMDP, TabularModel, evaluate_policy
from cfb_sb3.core.sparse_model import SparseTabularModel

if TYPE_CHECKING:  # SB3 loads with the policy, not with this module
    from stable_baselines3.common.distributions import CategoricalDistribution
    from stable_baselines3.common.policies import ActorCriticPolicy

    from cfb_sb3.common.policies import PolicyLike

__all__ = ["hitting_probability", "policy_entropy", "policy_table", "policy_value"]


def policy_table(policy: PolicyLike, obs_table: np.ndarray) -> np.ndarray:
    """(S, X) action probabilities of an SB3 policy (or algorithm) in every state of a tabular world.

    :param policy: an SB3 ``ActorCriticPolicy``, or an algorithm (``PPO``, ``MAML``) holding one as ``.policy``.
    :param obs_table: (S, obs_dim) observation emitted in each state.
    """
    pol = cast("ActorCriticPolicy", getattr(policy, "policy", policy))
    if not hasattr(pol, "get_distribution"):
        raise ValueError(f"policy must be an SB3 policy with get_distribution(), got {type(pol).__name__}")
    obs = th.as_tensor(np.asarray(obs_table, dtype=np.float32), device=pol.device)
    with th.no_grad():
        dist = cast("CategoricalDistribution", pol.get_distribution(obs))
        probs = dist.distribution.probs.double().cpu().numpy()
    return probs / probs.sum(-1, keepdims=True)


def _model(world: TabularCMDP | TabularModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if isinstance(world, TabularCMDP):
        T, R = world.interventional()
        return T, R, world.initial
    if isinstance(world, TabularModel):
        return world.transition, world.reward, world.initial
    raise ValueError(f"world must be a TabularCMDP or TabularModel, got {type(world).__name__}")


World = TabularCMDP | TabularModel | SparseTabularModel


def _state_transition(policy: np.ndarray, world: World) -> tuple[np.ndarray | sp.csr_matrix, np.ndarray, int]:
    """``(P, initial, S)``: the (S, S) state chain of a stationary policy (dense array or sparse matrix)."""
    if isinstance(world, SparseTabularModel):
        return world.state_transition(policy), world.initial, world.n_states
    T, _, initial = _model(world)
    return np.einsum("sx,sxt->st", policy, T), initial, T.shape[0]


def _step(mu: np.ndarray, P: np.ndarray | sp.csr_matrix) -> np.ndarray:
    return np.asarray(P.T @ mu) if sp.issparse(P) else mu @ P


def policy_value(policy: np.ndarray, world: World, horizon: int, gamma: float) -> float:
    """Exact expected discounted return of an (S, X) policy table in ``world`` (the interventional model).

    :param policy: (S, X) action probabilities (:func:`policy_table`).
    :param world: a structural model (its true interventional ``T, R``) or a tabular model.
    :param horizon: episode length.
    :param gamma: discount.
    """
    if isinstance(world, SparseTabularModel):
        return world.evaluate(policy, int(horizon), float(gamma))
    T, R, initial = _model(world)
    return evaluate_policy(policy, T, R, initial, int(horizon), float(gamma))


def hitting_probability(policy: np.ndarray, world: World, states: np.ndarray, horizon: int) -> float:
    """Exact probability that an episode of ``policy`` enters one of ``states`` within ``horizon`` steps.

    The flagged states are made absorbing, so the mass found there at the horizon is the probability
    of having entered them at least once (starting in one counts).

    :param policy: (S, X) action probabilities.
    :param world: a structural model or a tabular model.
    :param states: (S,) bool mask of the states to hit.
    :param horizon: episode length.
    """
    P, initial, n_s = _state_transition(policy, world)
    mask = np.asarray(states, dtype=bool)
    if mask.shape != (n_s,):
        raise ValueError(f"states must be an (S,) bool mask with S={n_s}, got shape {mask.shape}")
    if sp.issparse(P):  # the flagged states made absorbing
        P = sp.diags((~mask).astype(np.float64)) @ P + sp.diags(mask.astype(np.float64))
    else:
        P[mask] = 0.0
        P[mask, mask] = 1.0
    mu = np.asarray(initial, dtype=np.float64).copy()
    for _ in range(int(horizon)):
        mu = _step(mu, P)
    return float(mu[mask].sum())


def policy_entropy(policy: np.ndarray, world: World, horizon: int, terminal: np.ndarray | None = None) -> float:
    """Mean action entropy (nats) of ``policy`` over the states its own episodes visit (exact visitation).

    A near-zero value marks a deterministic policy, which explores a new task only through the
    adaptation's own entropy; ``log X`` is uniform.

    :param policy: (S, X) action probabilities.
    :param world: a structural model or a tabular model.
    :param horizon: episode length.
    :param terminal: (S,) bool states that end an episode (default: the world's terminal mask).
    """
    P, initial, _ = _state_transition(policy, world)
    stop = np.asarray(world.terminal if terminal is None else terminal, dtype=bool)
    ent = -(policy * np.log(np.maximum(policy, 1e-300))).sum(-1)
    mu = np.asarray(initial, dtype=np.float64).copy()
    visits = np.zeros_like(mu)
    for _ in range(int(horizon)):
        mu = np.where(stop, 0.0, mu)
        visits += mu
        mu = _step(mu, P)
    total = visits.sum()
    return float(visits @ ent / total) if total > 0 else 0.0
