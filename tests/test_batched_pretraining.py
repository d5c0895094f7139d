"""Algorithm 2 on the batched engine (cfb_sb3.batched.pretraining): its worlds step as the drawn models say, a
learner's pretraining does not depend on the others in its batch, and the result is the PretrainedPPO that the
SB3 path returns."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO

from cfb_sb3.batched.pretraining import SourceWorlds, pretrain_ppo_batch
from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.core.sparse_model import SparseTabularModel
from cfb_sb3.pretrained_ppo.algorithm import PretrainedPPO

OBS_DIM = 6


def _model(n_s: int, seed: int) -> TabularModel:
    """A random model on ``n_s`` states and 2 actions; the last state terminal, transition rewards s' - s."""
    rng = np.random.default_rng(seed)
    T = rng.dirichlet(np.ones(n_s) * 0.5, size=(n_s, 2))
    T[T < 0.05] = 0.0  # sparse rows: successors left out
    T /= T.sum(-1, keepdims=True)
    TR = np.arange(n_s)[None, None, :] - np.arange(n_s)[:, None, None] + np.zeros((1, 2, 1))
    R = (T * TR).sum(-1)
    terminal = np.zeros(n_s, dtype=bool)
    terminal[-1] = True
    initial = np.r_[np.ones(n_s - 1), 0.0] / (n_s - 1)
    return TabularModel(T, R, terminal, initial, TR)


def _obs(n_s: int) -> np.ndarray:
    return np.eye(n_s, OBS_DIM, dtype=np.float32)


@pytest.mark.parametrize("sparse", [False, True])
def test_source_worlds_step_each_learner_in_its_model(sparse: bool) -> None:
    """Stratified uniforms through the inverse CDF: every (s, x) row's successor counts are N T[s, x, .] to within
    one, with the transition's reward, in learner 1's slot as in learner 0's (worlds of 4 and 6 states)."""
    models = [_model(4, 0), _model(6, 1)]
    n = 400
    world = SourceWorlds(2, 6, 2, n, max_steps=100)
    for k, m in enumerate(models):
        world.set_world(k, SparseTabularModel.from_dense(m) if sparse else m, np.arange(m.n_states) == m.n_states - 1)
    u = np.tile((np.arange(n) + 0.5) / n, 2)
    for k, m in enumerate(models):
        for s in range(m.n_states - 1):
            for x in range(2):
                world.state[:] = s
                world.steps[:] = 0
                res = world.step(np.full(2 * n, x), u, np.zeros(2 * n))
                mine = slice(k * n, (k + 1) * n)
                counts = np.bincount(res.final_state[mine], minlength=m.n_states)
                assert np.abs(counts - n * m.transition[s, x]).max() <= 1.0
                np.testing.assert_array_equal(res.reward[mine], res.final_state[mine] - s)
                assert (res.terminated[mine] == (res.final_state[mine] == m.n_states - 1)).all()
                assert (res.success == True).all()  # noqa: E712 -- every ended episode entered the success state
    # a narrower world after a wider one: the old successors are gone
    world.set_world(1, models[0], None)
    world.state[:] = 0
    res = world.step(np.zeros(2 * n, dtype=np.int64), u, np.zeros(2 * n))
    assert res.final_state[n:].max() < 4 and not world.has_success[1]


def _sources(seed: int) -> tuple[list[TabularModel], list[np.ndarray]]:
    models = [_model(4, seed), _model(5, seed + 1), _model(6, seed + 2)]
    return models, [_obs(m.n_states) for m in models]


def test_a_learner_pretrains_the_same_alone_or_in_a_batch() -> None:
    (m0, o0), (m1, o1) = _sources(0), _sources(10)
    kw = dict(n_iterations=2, n_steps=32, ppo_kwargs=dict(batch_size=16, n_epochs=2))
    models, curves = pretrain_ppo_batch([m0, m1], [o0, o1], [3, 4], **kw)
    alone, alone_curves = pretrain_ppo_batch([m1], [o1], [4], **kw)
    a, b = models[1].policy.state_dict(), alone[0].policy.state_dict()
    for key in a:  # the same maths; batched products over 2 learners round as the engine's do (to ~1e-8)
        th.testing.assert_close(a[key], b[key], atol=1e-6, rtol=0)
    assert curves[1].drop(columns="wall_time").equals(alone_curves[0].drop(columns="wall_time"))
    for c in curves:  # Algorithm 2 as written: every source task once per iteration, one update each
        assert len(c) == 2 * 3 and list(c["iteration"]) == list(range(1, 7))
        assert sorted(c["source_task"][:3]) == sorted(c["source_task"][3:]) == [0, 1, 2]
        assert list(c["timesteps"]) == [32 * i for i in range(1, 7)]
    assert not th.equal(models[0].policy.state_dict()["action_net.weight"], a["action_net.weight"])


def test_the_result_is_a_pretrained_ppo_that_saves_loads_and_learns_on(tmp_path) -> None:
    sources, obs = _sources(0)
    kw = dict(n_iterations=1, n_steps=32, ppo_kwargs=dict(batch_size=16, n_epochs=2))
    (model,), (curve,) = pretrain_ppo_batch([sources], [obs], [5], **kw)
    assert isinstance(model, PretrainedPPO) and model.sources is not None
    # Adam state: 3 updates x 2 epochs x 2 minibatches
    steps = {float(s["step"]) for s in model.policy.optimizer.state_dict()["state"].values()}
    assert steps == {12.0}
    model.save(tmp_path / "m.zip")
    loaded = PPO.load(tmp_path / "m.zip", device="cpu")
    states = np.stack([_obs(6)[s] for s in range(5)])
    np.testing.assert_array_equal(loaded.predict(states, deterministic=True)[0], model.predict(states, deterministic=True)[0])
    model.learn(1)  # on SB3, from the trained weights
    assert len(curve) == 3 and {"iteration", "ep_rew_mean", "source_task"} <= set(curve.columns)


def test_the_batched_engine_names_what_it_does_not_take(tmp_path) -> None:
    from cfb_sb3.experiments.methods import METHODS
    from cfb_sb3.experiments.spec import ExperimentSpec

    sources, obs = _sources(0)
    for bad, name in ((dict(lazy=True), "lazy"), (dict(resample=3), "resample")):
        spec = ExperimentSpec(
            name="t", env_id="WindyPickUpKey-v0", methods=("causal_pretrained_ppo",), meta_iterations=1,
            n_demo_episodes=20, method_kwargs={"causal_pretrained_ppo": {"engine": "batched", **bad}},
        )  # fmt: skip
        with pytest.raises(ValueError, match=f"does not take \\['{name}'\\]"):
            METHODS["causal_pretrained_ppo"].meta_train(spec, 0, tmp_path / "m.zip")
    with pytest.raises(ValueError, match="draw='task'"):
        pretrain_ppo_batch([sources], [obs], [0], n_iterations=1, draw="episode")
    with pytest.raises(ValueError, match="same number of source tasks"):
        pretrain_ppo_batch([sources, sources[:2]], [obs, obs[:2]], [0, 1], n_iterations=1)
    with pytest.raises(ValueError, match="one entry of sources and obs_tables per seed"):
        pretrain_ppo_batch([sources], [obs], [0, 1], n_iterations=1)
    with pytest.raises(ValueError, match="n_steps through pretrain_ppo_batch"):
        pretrain_ppo_batch([sources], [obs], [0], ppo_kwargs=dict(n_steps=8))


def test_success_masks_are_read_as_the_sb3_envs_read_them() -> None:
    """One (S,) mask shared by every task; per-task masks; a task without a mask beside tasks with one never
    succeeds (success 0, not NaN), as TabularVecEnv builds the masks."""
    from cfb_sb3.batched.pretraining import _Learners

    sources, obs = _sources(0)
    shared = np.zeros(4, dtype=bool)
    shared[3] = True
    one = _Learners([sources[:1]], [obs[:1]], [0], [shared], max_steps=10)
    np.testing.assert_array_equal(one.masks[0][0], shared)  # not one boolean per state
    mixed = [None, np.arange(5) == 4, None]
    learners = _Learners([sources], [obs], [0], [mixed], max_steps=10)
    assert [m.tolist() for m in learners.masks[0]] == [[False] * 4, mixed[1].tolist(), [False] * 6]
    kw = dict(n_iterations=1, n_steps=64, ppo_kwargs=dict(batch_size=32, n_epochs=1))
    _, (curve,) = pretrain_ppo_batch([sources], [obs], [0], success=[mixed], **kw)
    assert curve["success_rate"].notna().all()
    assert (curve.loc[curve.source_task != 1, "success_rate"] == 0.0).all()


def test_the_schedules_see_sb3s_progress_and_the_counters_are_sb3s() -> None:
    sources, obs = _sources(0)
    seen: list[float] = []

    def lr(progress_remaining: float) -> float:
        seen.append(progress_remaining)
        return 3e-4 * progress_remaining

    (model,), _ = pretrain_ppo_batch(
        [sources], [obs], [0], n_iterations=2, n_steps=32, ppo_kwargs=dict(learning_rate=lr, batch_size=16, n_epochs=2)
    )
    # one value per update, after its rollout: 1 - frames so far / all frames (OnPolicyAlgorithm's order); the
    # exported PretrainedPPO's constructor reads the schedule at 1 (SB3 builds its optimizer with lr(1))
    assert sorted(set(seen) - {1.0}, reverse=True) == pytest.approx([1 - i / 6 for i in range(1, 7)])
    assert (model.num_timesteps, model._n_updates, model._current_progress_remaining) == (6 * 32, 6 * 2, 0.0)
    with pytest.raises(ValueError, match="need meta_batch_size"):
        pretrain_ppo_batch([sources], [obs], [0], n_iterations=1, task_weights=[0.2, 0.3, 0.5])
    _, (curve,) = pretrain_ppo_batch(
        [sources], [obs], [0], n_iterations=3, n_steps=32, meta_batch_size=2, task_weights=[0, 0.5, 0.5]
    )
    assert len(curve) == 6 and set(curve.source_task) <= {1, 2}
