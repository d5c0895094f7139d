"""``build_sources(..., bounds="mechanism")``: the known-mechanism identification as every learner's source."""

from __future__ import annotations

import numpy as np
import pytest

from cfb_sb3 import MechanismBounds, build_sources, compile_task, evaluate_policy, plan_optimal_policy
from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.experiments.spec import ExperimentSpec


def test_mechanism_sources_plan_to_the_wind_blind_optimum():
    env_id = "WindyPickUpKey-v0"
    sources, obs = build_sources(env_id, variant="causal", bounds="mechanism", tasks=[3], n_episodes=2000, seed=0)
    assert isinstance(sources[0], MechanismBounds) and obs[0].shape[0] == sources[0].n_states
    cmdp = compile_task(env_id, 3, domain="source")
    truth = TabularModel.from_cmdp(cmdp)
    optimum = evaluate_policy(
        plan_optimal_policy(truth.transition, truth.reward, cmdp.horizon, cmdp.gamma),
        truth.transition,
        truth.reward,
        cmdp.initial,
        cmdp.horizon,
        cmdp.gamma,
    )
    mean = sources[0].mean_model()
    plan = plan_optimal_policy(mean.transition, mean.reward, cmdp.horizon, cmdp.gamma)
    value = evaluate_policy(plan, truth.transition, truth.reward, cmdp.initial, cmdp.horizon, cmdp.gamma)
    # Pick-Up-Key task 3: the Manski default's mean model misses by 0.285 (a never-tried blocked move)
    assert optimum - value <= 0.02
    # draws carry the counts' sampling spread: two draws differ
    a, b = sources[0].sample(np.random.default_rng(0)), sources[0].sample(np.random.default_rng(1))
    assert not np.allclose(a.transition, b.transition)
    mean_sources, _ = build_sources(env_id, variant="causal_mean", bounds="mechanism", tasks=[3], n_episodes=2000, seed=0)
    assert np.allclose(mean_sources[0].sample().transition, mean.transition)


def test_specs_and_build_sources_name_the_bounds():
    with pytest.raises(ValueError, match="unknown bounds 'exact'"):
        build_sources("WindyPickUpKey-v0", bounds="exact")
    assert ExperimentSpec(name="m", env_id="WindyPickUpKey-v0", bounds="mechanism").bounds == "mechanism"
    with pytest.raises(ValueError, match="'mechanism'"):
        ExperimentSpec(name="m", env_id="WindyPickUpKey-v0", bounds="exact")


def test_every_causal_learner_meta_trains_and_adapts_on_mechanism_sources(tmp_path):
    """A tiny grid with ``bounds: mechanism``: each causal learner (MAML, pretrained PPO, RL², DPT) takes the
    MechanismBounds sources, and the runner writes its run and (but for RL²) its init diagnostics."""
    import pandas as pd

    from cfb_sb3.experiments.runner import ExperimentRunner

    methods = ("causal_maml", "causal_pretrained_ppo", "causal_rl2", "causal_dpt")
    spec = ExperimentSpec(
        name="tiny-mechanism",
        env_id="WindyPickUpKey-v0",
        n_demo_episodes=200,
        bounds="mechanism",
        reward_model="potential",
        methods=methods,
        target_tasks=(0,),
        seeds=(0,),
        meta_iterations=2,
        adaptation_iterations=2,
        n_workers=1,
        method_kwargs={
            "causal_maml": {"n_iterations": 2, "n_envs": 1},
            "causal_rl2": {"n_epochs": 2, "batch_size": 128},
            "causal_rl2_adaptation": {"ppo_kwargs": {"n_epochs": 2, "batch_size": 128}},
            "causal_dpt": {"n_iterations": 5, "batch_size": 8, "context_len": 16, "behaviour": "mixed"},
        },
    )
    out = tmp_path / "grid"
    ExperimentRunner(spec, out, progress=False).run()
    for method in methods:
        curve = pd.read_csv(out / "runs" / f"{method}__task0__seed0.csv")
        assert len(curve) == 2 and curve["ep_rew_mean"].notna().all(), method
    diagnostics = pd.read_csv(out / "init_diagnostics.csv")
    assert set(methods) - {"causal_rl2"} <= set(diagnostics["method"])  # a recurrent policy has no exact init value
