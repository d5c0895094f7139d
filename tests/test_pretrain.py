"""Pretrained PPO (Algorithm 2): model sources, pretraining, and hand-over to adaptation."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO

from cfb_sb3.common.adaptation import adapt
from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.common.policies import action_probabilities
from cfb_sb3.posterior.sampler import NaiveModel, PosteriorSampler
from cfb_sb3.core.sources import FixedModelSource
from cfb_sb3.posterior.sources import build_sources
from cfb_sb3.pretrained_ppo.pretrain import pretrain_ppo
from cfb_sb3.windy.tasks import compile_task

ENV_ID = "WindyPickUpKey-v0"


@pytest.fixture(scope="module", params=["causal", "naive"])
def sources(request) -> tuple[str, list, list]:
    srcs, tables = build_sources(ENV_ID, variant=request.param, n_episodes=300, seed=0)
    return request.param, srcs, tables


def test_build_sources_one_per_source_task(sources) -> None:
    variant, srcs, tables = sources
    cmdp = compile_task(ENV_ID, 0, domain="source")
    assert len(srcs) == len(tables) == 4
    kind = PosteriorSampler if variant == "causal" else NaiveModel
    assert all(isinstance(s, kind) for s in srcs)
    for task, (src, table) in enumerate(zip(srcs, tables, strict=True)):
        true = compile_task(ENV_ID, task, domain="source")
        np.testing.assert_array_equal(table, true.obs_table)
        model = src.sample()
        assert isinstance(model, TabularModel)
        assert model.n_states == table.shape[0] == true.n_states
        np.testing.assert_allclose(model.transition.sum(-1), 1.0, atol=1e-9)
        # the map's terminal states (lava, goal) are terminal in every model
        assert model.terminal[true.terminal].all()
    assert tables[0].shape[1] == cmdp.obs_table.shape[1]


def test_compile_is_cached_and_sources_are_reproducible() -> None:
    assert compile_task(ENV_ID, 1) is compile_task(ENV_ID, 1)
    a, _ = build_sources(ENV_ID, variant="causal", n_episodes=300, seed=5)
    b, _ = build_sources(ENV_ID, variant="causal", n_episodes=300, seed=5)
    np.testing.assert_array_equal(a[2].sample().transition, b[2].sample().transition)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(variant="truth"), "'truth'"),
        (dict(bounds="tight"), "'tight'"),
        (dict(reward_model="shaped"), "'shaped'"),
        (dict(bounds="weak", alpha=-1.0, beta=0.5), "alpha >= 0"),
        (dict(bounds="weak", alpha=0.5, beta=float("nan")), "beta >= 0"),
        (dict(env_kwargs={"confounding": "weak"}), "confounding"),
        (dict(env_kwargs={"passage_cost": 0}), "passage_cost"),
    ],
)
def test_build_sources_bad_arguments(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        build_sources(ENV_ID, n_episodes=10, **kwargs)


def test_pretrained_policy_loads_into_adapt(sources) -> None:
    _, srcs, tables = sources
    model, curve = pretrain_ppo(srcs, tables, n_iterations=1, seed=0, return_curve=True)
    assert isinstance(model, PPO)
    assert curve["timesteps"].tolist() == [512, 1024, 1536, 2048]  # Algorithm 2: one update per source task
    want = {k: v.detach().clone() for k, v in model.policy.state_dict().items()}
    # adaptation on a *target* task (same family, same observation layout) starts from these weights
    for init in (model, model.policy):
        out, adapted = adapt(init, ENV_ID, 0, n_iterations=1, return_model=True, ppo_kwargs=dict(learning_rate=0.0))
        got = adapted.policy.state_dict()
        assert all(th.equal(got[k], want[k]) for k in want)  # lr 0: the loaded weights, unchanged
        assert len(out) == 1


def test_pretraining_in_the_true_model_improves_the_exact_value() -> None:
    """A short pretraining in the true model (source task 0) beats the random initialisation, exactly."""
    cmdp = compile_task(ENV_ID, 0, domain="source")
    truth = FixedModelSource(TabularModel.from_cmdp(cmdp))
    before = pretrain_ppo(truth, cmdp.obs_table, n_iterations=1, seed=0, ppo_kwargs=dict(learning_rate=0.0))
    after = pretrain_ppo(truth, cmdp.obs_table, n_iterations=10, seed=0)
    v_before = cmdp.evaluate(action_probabilities(before, cmdp.obs_table))
    v_after = cmdp.evaluate(action_probabilities(after, cmdp.obs_table))
    # random init walks into the lava (measured ≈ −0.65); ten iterations learn to avoid it (≈ 0.0)
    assert v_before < -0.4
    assert v_after > v_before + 0.3


def test_pretrain_bad_arguments() -> None:
    cmdp = compile_task(ENV_ID, 0, domain="source")
    truth = TabularModel.from_cmdp(cmdp)  # a plain model is accepted and wrapped
    with pytest.raises(ValueError, match="n_steps"):
        pretrain_ppo(truth, cmdp.obs_table, n_iterations=1, ppo_kwargs=dict(n_steps=64))
    with pytest.raises(ValueError, match="n_iterations"):
        pretrain_ppo(truth, cmdp.obs_table, n_iterations=0)
    with pytest.raises(ValueError, match="TabularModel"):
        FixedModelSource("truth")


def test_oracle_sources_are_the_true_source_worlds() -> None:
    srcs, tables = build_sources(ENV_ID, variant="oracle", tasks=[0, 2])
    for i, (src, table) in zip((0, 2), zip(srcs, tables, strict=True), strict=True):
        cmdp = compile_task(ENV_ID, i)
        T, R = cmdp.interventional()
        np.testing.assert_array_equal(src.sample().transition, T)
        np.testing.assert_array_equal(src.sample().reward, R)
        np.testing.assert_array_equal(table, cmdp.obs_table)


def test_causal_mean_sources_are_the_posterior_mean_models() -> None:
    """The ablation's worlds: one fixed world per task, the causal sampler's mean model (not a draw)."""
    causal, tables = build_sources(ENV_ID, variant="causal", n_episodes=300, tasks=[0, 1])
    mean, mean_tables = build_sources(ENV_ID, variant="causal_mean", n_episodes=300, tasks=[0, 1])
    for sampler, fixed, table, mean_table in zip(causal, mean, tables, mean_tables, strict=True):
        assert isinstance(fixed, FixedModelSource)
        expected = sampler.mean_model()
        for _ in range(2):  # the same world every time
            got = fixed.sample(np.random.default_rng(0))
            np.testing.assert_array_equal(got.transition, expected.transition)
            np.testing.assert_array_equal(got.reward, expected.reward)
        np.testing.assert_array_equal(table, mean_table)
    with pytest.raises(ValueError, match="causal_median"):
        build_sources(ENV_ID, variant="causal_median", tasks=[0])


def test_env_kwargs_reach_the_source_worlds_and_their_data() -> None:
    """``env_kwargs`` (the shaping ablation's ``passage_cost``) build the source tasks, data and bounds."""
    plain, _ = build_sources(ENV_ID, variant="oracle", tasks=[0], env_kwargs={"passage_cost": 1})
    _, R = compile_task(ENV_ID, 0, passage_cost=1).interventional()
    np.testing.assert_array_equal(plain[0].sample().reward, R)
    causal, _ = build_sources(ENV_ID, variant="causal", n_episodes=300, tasks=[0], env_kwargs={"passage_cost": 1})
    truth = compile_task(ENV_ID, 0, passage_cost=1)
    g = np.full((truth.n_states, truth.n_states), np.nan)  # the true landing reward g(s, s')
    g[np.arange(truth.n_states)[:, None, None], truth.next_state] = truth.reward_fn
    b = causal[0].bounds
    known = b.landing_known & ~np.isnan(g)
    assert known.sum() > 100
    np.testing.assert_allclose(b.landing_value[known], g[known], atol=1e-6)  # the fit follows passage_cost 1
