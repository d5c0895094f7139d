"""Exact initialisation diagnostics, oracle methods, weak bounds from a spec, MAML's inner-step logging."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch as th
from stable_baselines3.common.logger import configure

import cfb_sb3
from cfb_sb3.core.cmdp import TabularModel, evaluate_policy
from cfb_sb3.common.evaluation import hitting_probability, policy_table, policy_value
from cfb_sb3.experiments.diagnostics import DIAGNOSTIC_COLUMNS, TABLE_METHODS, init_diagnostics, passage_states
from cfb_sb3.experiments.methods import METHODS
from cfb_sb3.experiments.spec import ExperimentSpec
from cfb_sb3.identification.bounds import weak_confounding_bounds, weak_confounding_constants
from cfb_sb3.maml import MAML
from cfb_sb3.posterior.sources import build_sources
from cfb_sb3.windy.tasks import compile_task

ENV_ID = "WindyPickUpKey-v0"


def chain(p: float) -> TabularModel:
    """0 -> 1 with probability p per step (else stay), 1 -> 2 surely; 2 terminal."""
    T = np.zeros((3, 1, 3))
    T[0, 0, 0], T[0, 0, 1] = 1 - p, p
    T[1, 0, 2] = 1.0
    T[2, 0, 2] = 1.0
    return TabularModel(T, np.zeros((3, 1)), np.array([False, False, True]), np.array([1.0, 0.0, 0.0]))


@pytest.mark.parametrize("horizon", [1, 3, 10])
def test_hitting_probability_is_exact(horizon: int) -> None:
    p = 0.3
    pi = np.ones((3, 1))
    assert hitting_probability(pi, chain(p), np.array([False, True, False]), horizon) == pytest.approx(1 - (1 - p) ** horizon)
    # state 2 needs one more step; starting in a flagged state counts
    assert hitting_probability(pi, chain(p), np.array([False, False, True]), horizon) == pytest.approx(
        1 - (1 - p) ** (horizon - 1) if horizon > 1 else 0.0
    )
    assert hitting_probability(pi, chain(p), np.array([True, False, False]), horizon) == 1.0
    # entropy over the visited states: a one-action world has none
    from cfb_sb3.common.evaluation import policy_entropy

    assert policy_entropy(pi, chain(p), horizon) == 0.0
    with pytest.raises(ValueError, match="bool mask"):
        hitting_probability(pi, chain(p), np.array([True, False]), horizon)


def test_policy_table_matches_the_network() -> None:
    src, tables = build_sources(ENV_ID, variant="oracle", tasks=[0])
    model = MAML("MlpPolicy", src, tables, seed=3)
    pi = policy_table(model, tables[0])
    with th.no_grad():
        logits = model.policy.action_net(model.policy.mlp_extractor.forward_actor(th.as_tensor(tables[0])))
    np.testing.assert_allclose(pi, th.softmax(logits.double(), -1).numpy(), atol=1e-6)
    cmdp = compile_task(ENV_ID, 0)
    T, R = cmdp.interventional()
    assert policy_value(pi, cmdp, cmdp.horizon, cmdp.gamma) == pytest.approx(
        evaluate_policy(pi, T, R, cmdp.initial, cmdp.horizon, cmdp.gamma)
    )
    with pytest.raises(ValueError, match="SB3 policy"):
        policy_table(object(), tables[0])


def test_passage_states_are_the_passage_cells() -> None:
    cmdp = compile_task(ENV_ID, 1, domain="target")
    mask = passage_states(ENV_ID, 1)
    cells = {(x, y) for (x, y, *_), m in zip(cmdp.state_labels, mask, strict=True) if m}
    assert cells == {(x, y) for x in (4, 5, 6) for y in (4, 6)}


def test_init_diagnostics_of_a_tiny_experiment(tmp_path) -> None:
    spec = ExperimentSpec(
        name="diag",
        env_id=ENV_ID,
        methods=("ppo", "oracle_pretrained_ppo", "causal_maml", "rl2"),
        target_tasks=(0, 2),
        seeds=(0,),
        meta_iterations=1,
        n_demo_episodes=200,
        method_kwargs={"causal_maml": {"n_envs": 1}},
    )
    (tmp_path / "models").mkdir()
    for name in ("oracle_pretrained_ppo", "causal_maml"):
        METHODS[name].meta_train(spec, 0, tmp_path / "models" / f"{name}__seed0.zip")
    frame = init_diagnostics(spec, tmp_path)
    assert list(frame.columns) == DIAGNOSTIC_COLUMNS
    assert sorted(set(frame["method"])) == ["causal_maml", "oracle_pretrained_ppo", "ppo"]  # rl2 has no table
    assert len(frame) == 3 * 2
    assert frame["passage_prob"].between(0, 1).all()
    assert frame["lava_prob"].between(0, 1).all()
    assert frame["init_entropy"].between(0, np.log(5) + 1e-9).all()
    assert (frame["init_value"] < frame["optimum"] + 1e-9).all()
    # the random initialisation of PPO from scratch, evaluated independently
    row = frame[(frame["method"] == "ppo") & (frame["task"] == 2)].iloc[0]
    from cfb_sb3.experiments.diagnostics import _scratch_policy

    cmdp = compile_task(ENV_ID, 2, domain="target")
    pi = policy_table(_scratch_policy(spec, 2, 0), cmdp.obs_table)
    assert row["init_value"] == pytest.approx(cmdp.evaluate(pi))


def test_oracle_methods_are_registered() -> None:
    for name in ("oracle_maml", "oracle_pretrained_ppo", "oracle_dpt", "causal_mean_pretrained_ppo"):
        assert METHODS[name].needs_meta_training
    assert "causal_mean_pretrained_ppo" in TABLE_METHODS  # its init is a table: diagnosed like the others


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        (dict(bounds="tight"), "bounds must be 'manski', 'weak' or 'mechanism'"),
        (dict(bounds="weak"), "needs alpha"),
        (dict(bounds="weak", alpha=0.5), "needs beta"),
        (dict(alpha=0.5, beta=0.5), "bounds='manski'"),
        (dict(bounds="weak", alpha=-0.1, beta=0.5), "alpha must be a finite number"),
        (dict(bounds="weak", alpha=0.5, beta=float("inf")), "beta must be a finite number"),
        (dict(reward_model="shaped"), "reward_model must be one of"),
    ],
)
def test_spec_bounds_fields_are_checked(changes: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ExperimentSpec(name="x", env_id=ENV_ID, **changes)


def test_spec_weak_bounds_reach_the_sources() -> None:
    spec = ExperimentSpec(name="x", env_id=ENV_ID, bounds="weak", alpha=0.98, beta=0.91, confounding="weak")
    assert spec.bounds_kwargs() == {"bounds": "weak", "reward_model": "potential", "alpha": 0.98, "beta": 0.91}
    src, _ = build_sources(ENV_ID, variant="causal", confounding="weak", tasks=[0], n_episodes=300, **spec.bounds_kwargs())
    assert src[0].bounds.kind == "weak" and src[0].bounds.alpha == 0.98
    assert ExperimentSpec(name="x", env_id=ENV_ID).bounds_kwargs() == {"bounds": "manski", "reward_model": "potential"}


def test_weak_confounding_constants_keep_the_truth_inside() -> None:
    from cfb_sb3.identification.bounds import exact_statistics

    cmdp = compile_task(ENV_ID, 0, with_demonstrator=True, confounding="weak")
    alpha, beta = weak_confounding_constants(cmdp)
    assert 0.8 < alpha < 1.0 and 0.8 < beta < 1.0  # documented in zoo_configs/experiments.yml
    T, R = cmdp.interventional()
    stats = exact_statistics(cmdp)
    support = cfb_sb3.windy.tasks.successor_support(ENV_ID, 0, confounding="weak")
    inside = weak_confounding_bounds(stats, alpha=alpha, beta=beta, support=support, reward_model="manski")
    assert inside.contains(T, R, atol=1e-9)
    tighter = weak_confounding_bounds(stats, alpha=alpha * 0.9, beta=beta * 0.9, support=support, reward_model="manski")
    assert not tighter.contains(T, R, atol=1e-9)


def test_maml_logs_the_inner_step() -> None:
    src, tables = build_sources(ENV_ID, variant="oracle", tasks=[0, 1])
    kls, gains = {}, {}
    for lr in (1e-4, 1.0):
        model = MAML("MlpPolicy", src, tables, seed=0, n_envs=1, inner_lr=lr, exact_interval=1, meta_batch_size=2)
        model.set_logger(configure(None, []))
        stats = model.train()
        kls[lr], gains[lr] = stats["meta/inner_kl"], stats["meta/inner_return_gain"]
    assert kls[1e-4] < 1e-6 < kls[1.0]  # Table 1's step barely moves the policy
    assert abs(gains[1e-4]) < abs(gains[1.0])
    with pytest.raises(ValueError, match="inner_normalization"):
        MAML("MlpPolicy", src, tables, inner_normalization="batch")
    with pytest.raises(ValueError, match="exact_interval"):
        MAML("MlpPolicy", src, tables, exact_interval=-1)


def test_episode_normalisation_scales_the_inner_step() -> None:
    """Eq. (9)'s per-episode sum moves the policy about L times further than the per-frame mean."""
    src, tables = build_sources(ENV_ID, variant="oracle", tasks=[0])
    kl = {}
    for norm in ("frame", "episode"):
        model = MAML("MlpPolicy", src, tables, seed=0, n_envs=1, inner_lr=0.01, inner_normalization=norm, meta_batch_size=1)
        model.set_logger(configure(None, []))
        kl[norm] = model.train()["meta/inner_kl"]
    assert kl["episode"] > 10 * kl["frame"]


def _rows(method: str, value: float, seeds=(0, 1), tasks=(0, 1)) -> pd.DataFrame:
    return pd.DataFrame(
        [
            {
                "method": method,
                "seed": s,
                "task": t,
                "init_value": value,
                "passage_prob": 0.0,
                "lava_prob": 0.0,
                "init_entropy": 1.0,
                "optimum": 2.0,
            }
            for s in seeds
            for t in tasks
        ],
        columns=DIAGNOSTIC_COLUMNS,
    )


def test_a_restricted_rerun_keeps_the_other_methods_diagnostics(tmp_path, monkeypatch) -> None:
    """`--methods oracle_maml` in a folder that holds MAML's rows must not drop them (it once did)."""
    from cfb_sb3.experiments import diagnostics

    path = tmp_path / "init_diagnostics.csv"
    _rows("maml", -0.5).to_csv(path, index=False)
    spec = ExperimentSpec(name="t", env_id=ENV_ID, methods=("oracle_maml",), target_tasks=(0, 1), seeds=(0, 1))
    monkeypatch.setattr(diagnostics, "init_diagnostics", lambda spec, out_dir: _rows("oracle_maml", 0.6))
    diagnostics.write_init_diagnostics(spec, tmp_path)
    frame = pd.read_csv(path)
    assert sorted(frame.method.unique()) == ["maml", "oracle_maml"] and len(frame) == 8
    assert (frame[frame.method == "maml"].init_value == -0.5).all()
    # a re-measured (method, seed, task) replaces its old row instead of repeating it
    monkeypatch.setattr(diagnostics, "init_diagnostics", lambda spec, out_dir: _rows("maml", 0.1, seeds=(1,), tasks=(0,)))
    diagnostics.write_init_diagnostics(spec, tmp_path)
    frame = pd.read_csv(path)
    assert len(frame) == 8
    maml = frame[frame.method == "maml"].set_index(["seed", "task"]).init_value
    assert maml[(1, 0)] == 0.1 and maml[(0, 0)] == -0.5 and maml[(1, 1)] == -0.5


def test_merge_diagnostics_names_a_malformed_file() -> None:
    from cfb_sb3.experiments.diagnostics import merge_diagnostics

    with pytest.raises(ValueError, match="seed"):
        merge_diagnostics(pd.DataFrame({"method": ["maml"], "task": [0]}), _rows("maml", 0.0))


def test_dpt_rows_measure_the_empty_context_policy(tmp_path) -> None:
    from cfb_sb3.dpt import DPT

    spec = ExperimentSpec(name="diag", env_id=ENV_ID, methods=("dpt", "causal_dpt"), target_tasks=(1,), seeds=(0, 1))
    cmdp = compile_task(ENV_ID, 1, domain="target")
    obs = np.asarray(cmdp.obs_table, dtype=np.float32)
    model = DPT(obs.shape[1], cmdp.n_actions, context_len=8, d_model=16, n_layers=1, n_heads=2, seed=3)
    (tmp_path / "models").mkdir()
    model.save(tmp_path / "models" / "causal_dpt__seed1.zip")  # the only DPT saved: one row
    frame = init_diagnostics(spec, tmp_path)
    assert list(frame[["method", "seed", "task"]].itertuples(index=False, name=None)) == [("causal_dpt", 1, 1)]
    # the empty-context table is what the network answers when every context slot is padding
    n, length = obs.shape[0], 8
    padded = dict(
        query_obs=th.as_tensor(obs),
        obs=th.randn(n, length, obs.shape[1]),
        actions=th.randint(0, cmdp.n_actions, (n, length)),
        rewards=th.randn(n, length),
        next_obs=th.randn(n, length, obs.shape[1]),
        mask=th.zeros(n, length, dtype=th.bool),
    )
    table = model.empty_context_policy(obs)
    np.testing.assert_allclose(table, model.action_probs(padded).double().numpy(), atol=1e-6)
    assert frame["init_value"].iloc[0] == pytest.approx(cmdp.evaluate(table))
    with pytest.raises(ValueError, match=r"obs_table must have shape \(S, "):
        model.empty_context_policy(obs[:, :-1])
