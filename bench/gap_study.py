"""Why does causal pretrained PPO start below the oracle? An exact decomposition on the source tasks.

For each family and seed of ``results/init-study`` this takes the causal and the oracle pretrained-PPO
meta-policies, and the greedy policy planned on the posterior mean model, and on every *source* task
(where the true model, the data and the identified set are all at hand), computes exactly

* ``true``: the policy's value in the source task's true interventional model ``M*``;
* ``posterior``: its mean value over ``--draws`` posterior draws (the objective causal PPO maximises);
* ``mean_model``: its value in the posterior mean model ``M̄``;
* the simulation-lemma split of ``V_M̄ − V_M*`` (finite horizon, exact):

  ``Σ_t γ^t Σ_{s,x} d_t(s, x) [R̄ − R* + γ (P̄ − P*)(· | s, x) · V̄_{t+1}]``, with ``d_t`` the policy's
  occupancy in ``M*``, summed separately over the ``(s, x)`` pairs the demonstrator tried
  (``p(x | s) > 0``: their rows are bounded by data; terminal states count as tried, their rows are
  known) and the pairs it never tried (vacuous rows);
* ``untried_mass``: the policy's expected number of decisions on never-tried pairs of live states in ``M*``.

If the oracle's policy scores higher than the causal one under the posterior too, causal PPO
under-optimises its own objective; if the causal policy scores higher under the posterior but lower in
truth, the worlds mislead it, and the split says whether through the tried or the never-tried rows.

    python bench/gap_study.py --out results/gap-study
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

import cfb_sb3  # noqa: F401
from cfb_sb3.core.cmdp import TabularModel, plan_optimal_policy
from cfb_sb3.common.evaluation import policy_table, policy_value
from cfb_sb3.experiments.diagnostics import policy_from_zip
from cfb_sb3.experiments.io import atomic_write_csv
from cfb_sb3.experiments.methods import _sources
from cfb_sb3.experiments.spec import load_spec
from cfb_sb3.windy.tasks import compile_task

FAMILIES = ("pick-up-key", "go-to-door", "go-to-goal")
METHODS = ("causal_pretrained_ppo", "oracle_pretrained_ppo")
#: the greedy policy planned on the posterior mean model: what an exact optimiser of (roughly) the
#: causal learner's objective would start from
PLANNED = "mean_model_plan"


def split_gap(pi: np.ndarray, model: TabularModel, truth: TabularModel, tried: np.ndarray, horizon: int, gamma: float):
    """``(gap, tried_part, untried_part, untried_mass)``: the simulation-lemma split of ``V_model − V_truth``."""
    T, R, Ts, Rs = model.transition, model.reward, truth.transition, truth.reward
    values = [np.zeros(T.shape[0])]  # V̄_H, V̄_{H-1}, ... (backwards)
    for _ in range(horizon):
        values.append(np.einsum("sx,sx->s", pi, R + gamma * T @ values[-1]))
    values = values[::-1]  # values[t] = V̄_t
    mu = truth.initial.copy()
    parts = np.zeros(2)
    untried_mass = 0.0
    for t in range(horizon):
        d = mu[:, None] * pi  # (S, X) occupancy at step t in the truth
        delta = (R - Rs) + gamma * (T - Ts) @ values[t + 1]
        contrib = gamma**t * d * delta
        parts += [contrib[tried].sum(), contrib[~tried].sum()]
        untried_mass += d[~tried].sum()
        mu = np.einsum("sx,sxt->t", d, Ts)
    return float(parts.sum()), float(parts[0]), float(parts[1]), float(untried_mass)


def study(family: str, seed: int, root: Path, n_draws: int) -> list[dict]:
    spec = load_spec(family)
    causal, obs_tables = _sources(spec, "causal", seed)
    oracle, _ = _sources(spec, "oracle", seed)
    env_kwargs = spec.env_kwargs()
    rows = []
    for method in (*METHODS, PLANNED):
        path = root / family / "models" / f"{method}__seed{seed}.zip"
        if method != PLANNED and not path.is_file():
            continue
        for task, (sampler, truth_src, obs) in enumerate(zip(causal, oracle, obs_tables, strict=True)):
            truth = truth_src.sample()
            cmdp = compile_task(spec.env_id, task, domain="source", **env_kwargs)
            horizon, gamma = int(cmdp.horizon), float(cmdp.gamma)
            if method == PLANNED:
                mean = sampler.mean_model()
                pi = plan_optimal_policy(mean.transition, mean.reward, horizon, gamma)
            else:
                pi = policy_table(policy_from_zip(path, obs.shape[1], truth.n_actions), obs)
            rng = np.random.default_rng([seed, task, 7])
            draws = [policy_value(pi, sampler.sample(rng), horizon, gamma) for _ in range(n_draws)]
            mean_model = sampler.mean_model()
            tried = (sampler.bounds.p_x > 0) | truth.terminal[:, None]  # terminal rows are known: absorbing
            gap, g_tried, g_untried, mass = split_gap(pi, mean_model, truth, tried, horizon, gamma)
            rows.append(
                {
                    "family": family,
                    "method": method,
                    "seed": seed,
                    "source_task": task,
                    "true": policy_value(pi, truth, horizon, gamma),
                    "posterior": float(np.mean(draws)),
                    "posterior_sd": float(np.std(draws)),
                    "mean_model": policy_value(pi, mean_model, horizon, gamma),
                    "gap": gap,
                    "gap_tried": g_tried,
                    "gap_untried": g_untried,
                    "untried_mass": mass,
                }
            )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/gap-study")
    parser.add_argument("--init-study", default="results/init-study")
    parser.add_argument("--families", nargs="+", default=list(FAMILIES))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--draws", type=int, default=32)
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    for family in args.families:
        for seed in args.seeds:
            rows += study(family, seed, Path(args.init_study), args.draws)
            frame = pd.DataFrame(rows)
            atomic_write_csv(out / "gap_study.csv", frame)
            print(f"[gap-study] {family} seed {seed} done", file=sys.stderr, flush=True)
    frame = pd.DataFrame(rows)
    cols = ["true", "posterior", "mean_model", "gap", "gap_tried", "gap_untried", "untried_mass"]
    summary = frame.groupby(["family", "method"], sort=False)[cols].mean().reset_index()
    atomic_write_csv(out / "summary.csv", summary)
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(summary.round(3).to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
