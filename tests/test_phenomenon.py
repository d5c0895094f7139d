"""The confounding phenomenon of the paper, exactly, on every family's source task 0.

1. the wind-sensing demonstrator goes through a windy passage in most of its episodes;
2. the wind-blind optimum avoids the passages;
3. the naive plug-in model overvalues its own optimal policy, whose true value is well below
   the wind-blind optimum (≥ 0.1 discounted);
4. the demonstrations also cover the safe route;
and under weak confounding the gap in 3 shrinks.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import cfb_sb3  # noqa: F401
from cfb_sb3.core.cmdp import TabularCMDP
from windy_minigrid import ENV_IDS


def naive_plug_in(cmdp: TabularCMDP) -> tuple[np.ndarray, np.ndarray]:
    """Observational conditionals used as interventional; unseen (s, x) take the state's marginal."""
    p_x, p_next, r = cmdp.observational()
    seen = p_x > 0
    marginal = np.einsum("sx,sxt->st", p_x, p_next)
    T = np.where(seen[..., None], p_next, marginal[:, None, :])
    R = np.where(seen, r, (p_x * r).sum(1, keepdims=True))
    for s in np.flatnonzero(cmdp.terminal | ~seen.any(1)):
        T[s] = 0.0
        T[s, :, s] = 1.0
        R[s] = 0.0
    return T, R


def probability_of_entering(cmdp: TabularCMDP, kernel: np.ndarray, cells: np.ndarray) -> float:
    """Probability that a Markov chain with (S, S) kernel visits ``cells`` within the horizon."""
    mu, hit = cmdp.initial.copy(), 0.0
    for _ in range(cmdp.horizon):
        hit += mu[cells].sum()
        mu = mu.copy()
        mu[cells | cmdp.terminal] = 0.0
        mu = mu @ kernel
    return float(hit)


def safe_route(cmdp: TabularCMDP) -> np.ndarray:
    """The calm corridor above the lava (rows 1–2, columns 4–6)."""
    return np.array([y in (1, 2) and 4 <= x <= 6 for x, y, _ in cmdp.state_labels])


def analyse(env_id: str, confounding: str = "strong") -> dict[str, float]:
    cmdp = gym.make(env_id, confounding=confounding).unwrapped.to_cmdp()
    T, _ = cmdp.interventional()
    pi_opt = cmdp.optimal_policy()
    Tn, Rn = naive_plug_in(cmdp)
    pi_naive = cmdp.optimal_policy(Tn, Rn)
    (w_bold, bold), (w_cautious, cautious) = cmdp.behaviour
    out = {
        "optimum": cmdp.evaluate(pi_opt),
        "naive_believed": cmdp.evaluate(pi_naive, Tn, Rn),
        "naive_true": cmdp.evaluate(pi_naive),
        "bold_through_passage": probability_of_entering(cmdp, cmdp._behaviour_kernel(bold), cmdp.passage),
        "optimum_through_passage": probability_of_entering(cmdp, np.einsum("sx,sxt->st", pi_opt, T), cmdp.passage),
        "demonstrations_on_safe_route": w_cautious
        * probability_of_entering(cmdp, cmdp._behaviour_kernel(cautious), safe_route(cmdp))
        + w_bold * probability_of_entering(cmdp, cmdp._behaviour_kernel(bold), safe_route(cmdp)),
        "demonstrations_through_passage": w_bold * probability_of_entering(cmdp, cmdp._behaviour_kernel(bold), cmdp.passage)
        + w_cautious * probability_of_entering(cmdp, cmdp._behaviour_kernel(cautious), cmdp.passage),
    }
    print(env_id, confounding, {k: round(v, 3) for k, v in out.items()})
    return out


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_phenomenon_strong_confounding(env_id: str) -> None:
    a = analyse(env_id)
    assert a["bold_through_passage"] > 0.9  # 1. the expert takes the windy passage
    assert a["demonstrations_through_passage"] > 0.5
    assert a["optimum_through_passage"] < 0.01  # 2. the blind optimum avoids it
    assert a["naive_believed"] > a["naive_true"] + 0.5  # 3. the naive model is fooled ...
    assert a["naive_true"] < a["optimum"] - 0.1  # ... and its policy is truly worse
    assert a["demonstrations_on_safe_route"] > 0.2  # 4. the data cover the safe route


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_weak_confounding_shrinks_the_gap(env_id: str) -> None:
    strong, weak = analyse(env_id, "strong"), analyse(env_id, "weak")
    gap_strong = strong["optimum"] - strong["naive_true"]
    gap_weak = weak["optimum"] - weak["naive_true"]
    assert gap_weak < 0.5 * gap_strong
    assert weak["naive_believed"] - weak["naive_true"] < strong["naive_believed"] - strong["naive_true"]
