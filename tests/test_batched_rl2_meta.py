"""Algorithm 3 (RL² meta-training) on the batched engine (cfb_sb3.batched.rl2_meta_training): a learner's
meta-training does not depend on the others in its batch, its result is the RL2 the SB3 path returns, and the RL²
adaptation (both engines) reads what it saves."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from sb3_contrib import RecurrentPPO

from cfb_sb3.batched.rl2_meta_training import meta_train_rl2_batch
from cfb_sb3.rl2 import RL2
from test_batched_pretraining import _sources

FAST = dict(frames_per_iteration=128, n_epochs=2, batch_size=64, max_steps=16)


def test_a_learner_meta_trains_the_same_alone_or_in_a_batch() -> None:
    (m0, o0), (m1, o1) = _sources(0), _sources(10)
    both = meta_train_rl2_batch([m0, m1], [o0, o1], [3, 4], 2, **FAST)
    alone = meta_train_rl2_batch([m1], [o1], [4], 2, **FAST)
    a, b = both[1].model.policy.state_dict(), alone[0].model.policy.state_dict()
    for key in a:
        th.testing.assert_close(a[key], b[key], atol=1e-6, rtol=0)
    assert both[1].history == alone[0].history
    for model in both:  # Algorithm 3 as written: 2 iterations x 3 source tasks = 6 updates of 128 frames
        assert isinstance(model, RL2) and [h["iteration"] for h in model.history] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
        assert [h["timesteps"] for h in model.history] == [128.0 * i for i in range(1, 7)]
        assert all(h["inner_episodes"] > 0 for h in model.history)  # 16-step inner episodes end in every rollout
    assert not th.equal(both[0].model.policy.state_dict()["action_net.weight"], a["action_net.weight"])


def test_the_result_saves_as_the_recurrent_ppo_the_adaptation_reads(tmp_path) -> None:
    sources, obs = _sources(0)
    (model,) = meta_train_rl2_batch([sources], [obs], [5], 1, sequence_lstm=True, **FAST)  # sequence_lstm: ignored
    steps = {float(s["step"]) for s in model.model.policy.optimizer.state_dict()["state"].values()}
    assert steps == {3 * 2 * 2.0}  # 3 updates x 2 epochs x 2 minibatches of 64
    model.save(str(tmp_path / "rl2.zip"))
    loaded = RecurrentPPO.load(tmp_path / "rl2.zip", device="cpu")
    for key, value in model.model.policy.state_dict().items():
        assert th.equal(loaded.policy.state_dict()[key], value)
    again = RL2.load(str(tmp_path / "rl2.zip"))
    obs0 = np.zeros((1, loaded.observation_space.shape[0]), dtype=np.float32)
    assert again.model.predict(obs0, deterministic=True)[0] == loaded.predict(obs0, deterministic=True)[0]


def test_the_batched_rl2_meta_training_checks_its_arguments() -> None:
    sources, obs = _sources(0)
    with pytest.raises(ValueError, match="multiple of n_envs=3"):
        meta_train_rl2_batch([sources], [obs], [0], 1, n_envs=3, frames_per_iteration=128)
    with pytest.raises(ValueError, match="pass frames_per_iteration instead of n_steps"):
        meta_train_rl2_batch([sources], [obs], [0], 1, n_steps=32)
    with pytest.raises(ValueError, match="same number of source tasks"):
        meta_train_rl2_batch([sources, sources[:1]], [obs, obs[:1]], [0, 1], 1)


@pytest.mark.parametrize(
    ("method", "kwargs", "loader"),
    [
        ("causal_pretrained_ppo", {"engine": "batched", "n_steps": 64}, "ppo"),
        ("causal_rl2", {"engine": "batched", "frames_per_iteration": 128, "n_epochs": 1, "sequence_lstm": True}, "rl2"),
    ],
)
def test_a_spec_meta_trains_on_the_batched_engine_through_its_method_keyword(method, kwargs, loader, tmp_path) -> None:
    from stable_baselines3 import PPO

    from cfb_sb3.experiments.methods import METHODS
    from cfb_sb3.experiments.spec import ExperimentSpec

    spec = ExperimentSpec(
        name="t",
        env_id="WindyPickUpKey-v0",
        methods=(method,),
        meta_iterations=1,
        n_demo_episodes=20,
        method_kwargs={method: kwargs},
    )
    path = tmp_path / f"{method}__seed0.zip"
    METHODS[method].meta_train(spec, 0, path)
    model = PPO.load(path, device="cpu") if loader == "ppo" else RecurrentPPO.load(path, device="cpu")
    assert model.observation_space.shape is not None
    bad = spec.replace(method_kwargs={method: {**kwargs, "engine": "tpu"}})
    with pytest.raises(ValueError, match="unknown engine 'tpu'"):
        METHODS[method].meta_train(bad, 0, tmp_path / "x.zip")


def test_learners_may_share_their_sources_and_the_history_has_sb3s_columns() -> None:
    from cfb_sb3.core.sources import FixedModelSource

    models, obs = _sources(0)
    fixed = [FixedModelSource(m) for m in models]  # the same model object drawn by both learners
    masks = [np.arange(m.n_states) == m.n_states - 1 for m in models]
    trained = meta_train_rl2_batch([fixed, fixed], [obs, obs], [0, 1], 1, success=[masks, masks], **FAST)
    for model in trained:
        row = model.history[0]
        assert {"inner_ep_rew_mean_0", "inner_ep_rew_mean_1", "inner_success_rate"} <= set(row)
        assert model.model.num_timesteps == 3 * 128 and model.model._n_updates == 3 * 2
    with pytest.raises(ValueError, match="need meta_batch_size"):
        meta_train_rl2_batch([fixed], [obs], [0], 1, task_weights=[0.2, 0.3, 0.5], **FAST)
    with pytest.raises(ValueError, match="draw='task'"):
        meta_train_rl2_batch([fixed], [obs], [0], 1, draw="episode", **FAST)
    trained[0].learn(1)  # on SB3, going on from the batch's counters
    # one more outer iteration: 3 updates, numbered on from the batch's 3
    assert [h["iteration"] for h in trained[0].history] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert trained[0].model.num_timesteps == 6 * 128
