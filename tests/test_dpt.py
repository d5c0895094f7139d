"""Decision-Pretrained Transformer: masking, persistence, in-context task inference, online deployment."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from cfb_sb3.common.adaptation import CURVE_COLUMNS
from cfb_sb3.core.cmdp import TabularModel, plan_optimal_policy, q_values
from cfb_sb3.dpt import DPT, ContextSampler, dpt_accuracy, dpt_adapt, optimal_action_sets, pretrain_dpt


@pytest.fixture(autouse=True)
def _one_thread():
    old = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(old)


def _bandit(best: int, n_actions: int = 2) -> TabularModel:
    """State 0: pull an arm and land in terminal state 1; arm ``best`` pays 1, the others 0."""
    T = np.zeros((2, n_actions, 2))
    T[:, :, 1] = 1.0
    R = np.zeros((2, n_actions))
    R[0, best] = 1.0
    return TabularModel(T, R, np.array([False, True]), np.array([1.0, 0.0]))


BANDITS = [_bandit(0), _bandit(1)]
BANDIT_OBS = [np.eye(2, dtype=np.float32)] * 2


def _random_batch(model: DPT, batch: int, length: int, gen: th.Generator) -> dict[str, th.Tensor]:
    return dict(
        query_obs=th.rand(batch, model.obs_dim, generator=gen),
        obs=th.rand(batch, length, model.obs_dim, generator=gen),
        actions=th.randint(model.n_actions, (batch, length), generator=gen),
        rewards=th.randn(batch, length, generator=gen),
        next_obs=th.rand(batch, length, model.obs_dim, generator=gen),
        mask=th.rand(batch, length, generator=gen) < 0.5,
    )


def _logits(model: DPT, b: dict[str, th.Tensor]) -> th.Tensor:
    model.eval()
    with th.no_grad():
        return model(b["query_obs"], b["obs"], b["actions"], b["rewards"], b["next_obs"], b["mask"])


@pytest.mark.parametrize("length", [0, 1, 7])
def test_shapes_and_padding_is_ignored(length: int) -> None:
    model = DPT(5, 3, context_len=7, d_model=16, n_heads=2, seed=0)
    gen = th.Generator().manual_seed(1)
    b = _random_batch(model, 4, length, gen)
    out = _logits(model, b)
    assert out.shape == (4, 3)
    assert th.isfinite(out).all()
    # overwrite every padded slot with other values (even NaN observations): logits must not move
    pad = ~b["mask"]
    other = {k: v.clone() for k, v in b.items()}
    other["obs"][pad] = float("nan")
    other["next_obs"][pad] = 1e6
    other["rewards"][pad] = -1e6
    other["actions"][pad] = 99
    assert th.allclose(_logits(model, other), out, atol=1e-6)
    if length:  # ... while a real slot does move them
        other = {k: v.clone() for k, v in b.items()}
        other["mask"][:] = True
        other["rewards"] += 5.0
        assert not th.allclose(_logits(model, other), out, atol=1e-4)


def test_embedding_path_equals_masked_forward() -> None:
    """Deployment's cached-embedding path on a filled prefix equals the masked forward on the padded context."""
    model = DPT(5, 3, context_len=6, d_model=16, seed=0).eval()
    b = _random_batch(model, 1, 6, th.Generator().manual_seed(4))
    for n in (0, 3, 6):
        b["mask"][:] = th.arange(6) < n
        with th.no_grad():
            emb = model.embed(model.tokens(b["obs"], b["actions"], b["rewards"], b["next_obs"]))[:, :n]
            fast = model.logits_from_embeddings(model.embed_query(b["query_obs"]), emb)
        assert th.allclose(fast, _logits(model, b), atol=1e-5)


@pytest.mark.parametrize("n_layers", [1, 2, 3])
def test_query_logits_equal_the_encoder(n_layers: int) -> None:
    """dpt_adapt's written-out path (cached first-layer projections, query-only last layer) equals the encoder."""
    model = DPT(5, 3, context_len=9, d_model=16, n_heads=4, n_layers=n_layers, seed=2).eval()
    b = _random_batch(model, 3, 9, th.Generator().manual_seed(7))
    with th.no_grad():
        query = model.embed_query(b["query_obs"])
        emb = model.embed(model.tokens(b["obs"], b["actions"], b["rewards"], b["next_obs"]))
        proj = model.context_projections(emb)
        for n in (0, 1, 4, 9):
            reference = model.logits_from_embeddings(query, emb[:, :n])
            fast = model.query_logits(query, emb[:, :n], proj[:, :n])
            assert fast.shape == (3, 3)
            assert th.allclose(fast, reference, atol=1e-5)
        assert not th.allclose(model.query_logits(query, emb, proj), model.query_logits(query, emb, 0 * proj), atol=1e-4)


def test_context_too_long_and_bad_heads_are_rejected() -> None:
    model = DPT(5, 3, context_len=4, d_model=16)
    b = _random_batch(model, 2, 5, th.Generator().manual_seed(0))
    with pytest.raises(ValueError, match="context_len=4"):
        _logits(model, b)
    with pytest.raises(ValueError, match="must divide"):
        DPT(5, 3, d_model=10, n_heads=3)


def test_same_seed_same_weights_and_global_rng_untouched() -> None:
    th.manual_seed(123)
    before = th.rand(1)
    th.manual_seed(123)
    a = DPT(5, 3, context_len=4, d_model=16, seed=3)
    after = th.rand(1)
    b = DPT(5, 3, context_len=4, d_model=16, seed=3)
    c = DPT(5, 3, context_len=4, d_model=16, seed=4)
    assert th.equal(before, after)
    assert all(th.equal(p, q) for p, q in zip(a.state_dict().values(), b.state_dict().values(), strict=True))
    assert not th.equal(a.embed.weight, c.embed.weight)


def test_save_load_identical_logits(tmp_path) -> None:
    model = pretrain_dpt(BANDITS, BANDIT_OBS, n_iterations=3, batch_size=16, context_len=4, max_steps=4, d_model=16, seed=0)
    path = tmp_path / "dpt.zip"
    model.save(path)
    loaded = DPT.load(path)
    assert loaded.config == model.config
    b = _random_batch(model, 6, 4, th.Generator().manual_seed(2))
    assert th.equal(_logits(loaded, b), _logits(model, b))
    # the optimiser state travels too: one more identical step gives identical weights
    sampler = ContextSampler(BANDITS, BANDIT_OBS, context_len=4, max_steps=4)
    batch = sampler.sample(16, np.random.default_rng(0))
    model.train_step(batch)
    loaded.train_step(batch)
    assert th.equal(model.head.weight, loaded.head.weight)


def test_load_rejects_other_zip(tmp_path) -> None:
    from stable_baselines3.common.save_util import save_to_zip_file

    save_to_zip_file(tmp_path / "x.zip", data={"class": "PPO"}, params={"policy": {}})
    with pytest.raises(ValueError, match="not a saved DPT"):
        DPT.load(tmp_path / "x.zip")


def test_labels_match_plan_optimal_policy() -> None:
    rng = np.random.default_rng(0)
    T = rng.dirichlet(np.ones(6), size=(6, 3))
    R = rng.normal(size=(6, 3))
    labels = optimal_action_sets(T, R, 200, 0.9)
    np.testing.assert_array_equal(labels, plan_optimal_policy(T, R, 200, 0.9))
    # ties are kept: equal Q-values share the label mass
    np.testing.assert_allclose(optimal_action_sets(T, np.zeros((6, 3)), 50, 0.9), np.full((6, 3), 1 / 3))


def test_sparse_planning_gives_the_dense_labels() -> None:
    # a gridworld-like model above the dense limit: 3 successors per move, two actions tied everywhere
    from cfb_sb3.dpt.context import DENSE_PLANNING_LIMIT

    rng = np.random.default_rng(1)
    n_s, n_x = 130, 4
    assert n_s * n_x * n_s > DENSE_PLANNING_LIMIT
    T = np.zeros((n_s, n_x, n_s))
    for s in range(n_s):
        for x in range(n_x):
            succ = rng.choice(n_s, size=3, replace=False)
            T[s, x, succ] = rng.dirichlet(np.ones(3))
    T[:, 3] = T[:, 2]
    R = rng.normal(size=(n_s, n_x))
    R[:, 3] = R[:, 2]
    labels = optimal_action_sets(T, R, 300, 0.95)
    q = q_values(T, R, 300, 0.95)[0]
    best = q >= q.max(1, keepdims=True) - 1e-8
    np.testing.assert_array_equal(labels, best / best.sum(1, keepdims=True))
    assert np.all(labels[:, 2] == labels[:, 3]) and np.any(labels[:, 2] == 0.5)


def test_context_sampler_batch_is_consistent() -> None:
    sampler = ContextSampler(BANDITS, BANDIT_OBS, context_len=6, max_steps=4)
    b = sampler.sample(32, np.random.default_rng(0), models_per_batch=4)
    assert b["obs"].shape == (32, 6, 2) and b["labels"].shape == (32, 2)
    np.testing.assert_array_equal(b["mask"].sum(1).numpy(), b["n_context"].numpy())
    # the label is the task's rewarding arm; a context's rewards say which it is
    np.testing.assert_array_equal(b["labels"].argmax(1).numpy(), b["task"].numpy())
    paid = (b["rewards"] > 0) & b["mask"]
    assert th.all(b["actions"][paid] == b["task"][:, None].expand(-1, 6)[paid])
    again = sampler.sample(32, np.random.default_rng(0), models_per_batch=4)
    assert all(th.equal(b[k], again[k]) for k in b)
    with pytest.raises(ValueError, match="n_context"):
        sampler.sample(4, np.random.default_rng(0), n_context=7)


def test_bandit_task_is_inferred_from_context_rewards() -> None:
    """The rewarding arm differs per task and shows only in the context's rewards."""
    model = pretrain_dpt(BANDITS, BANDIT_OBS, n_iterations=250, batch_size=64, context_len=8, max_steps=4, d_model=32, seed=0)
    informative = dpt_accuracy(model, BANDITS, BANDIT_OBS, n_context=4, max_steps=4, seed=1)
    empty = dpt_accuracy(model, BANDITS, BANDIT_OBS, n_context=0, max_steps=4, seed=1)
    assert informative["accuracy"] > 0.9
    assert informative["prob_optimal"] > 0.9
    assert abs(empty["prob_optimal"] - 0.5) < 0.1  # no information: about chance
    assert empty["max_prob"] < 0.7


def test_pretrain_is_deterministic_and_checks_sources() -> None:
    kw = dict(n_iterations=4, batch_size=8, context_len=4, max_steps=4, d_model=16, seed=5)
    a = pretrain_dpt(BANDITS, BANDIT_OBS, **kw)
    b = pretrain_dpt(BANDITS, BANDIT_OBS, **kw)
    assert [r["loss"] for r in a.history] == [r["loss"] for r in b.history]
    with pytest.raises(ValueError, match="observation tables"):
        pretrain_dpt(BANDITS, BANDIT_OBS[:1], **kw)
    with pytest.raises(ValueError, match="behaviour"):
        pretrain_dpt(BANDITS, BANDIT_OBS, behaviour="expert", **kw)


def test_dpt_adapt_columns_and_reproducible() -> None:
    model = DPT(125, 5, context_len=8, d_model=16, seed=0)
    kw = dict(n_iterations=2, n_steps=64, seed=3, method="causal-dpt")
    a = dpt_adapt(model, "WindyPickUpKey-v0", 0, **kw)
    b = dpt_adapt(model, "WindyPickUpKey-v0", 0, **kw)
    c = dpt_adapt(model, "WindyPickUpKey-v0", 0, **{**kw, "seed": 4})
    assert list(a.columns) == list(CURVE_COLUMNS)
    assert a["iteration"].tolist() == [1, 2] and a["timesteps"].tolist() == [64, 128]
    assert (a["method"] == "causal-dpt").all() and (a["task"] == 0).all() and (a["seed"] == 3).all()
    assert a["n_episodes"].dtype == np.int64 and a["ep_rew_mean"].dtype == np.float64
    assert a["n_episodes"].sum() > 0  # a random-ish policy dies in lava or times out: episodes end
    assert a["success_rate"].between(0, 1).all() or a["success_rate"].isna().all()
    cols = [k for k in CURVE_COLUMNS if k != "wall_time"]
    assert a[cols].equals(b[cols])
    assert not a[cols].equals(c[cols])
    two = dpt_adapt(model, "WindyPickUpKey-v0", 0, **{**kw, "n_envs": 2})
    assert two["timesteps"].tolist() == [128, 256]
    assert two["n_episodes"].sum() > a["n_episodes"].sum() // 2
    with pytest.raises(ValueError, match="obs_dim"):
        dpt_adapt(DPT(7, 5, context_len=4, d_model=16), "WindyPickUpKey-v0", 0, n_iterations=1, n_steps=4)


@pytest.mark.expensive
def test_causal_dpt_learns_pick_up_key_labels() -> None:
    """Causal-DPT on WindyPickUpKey's posterior draws beats a uniform guess on held-out contexts."""
    from cfb_sb3.posterior.sources import build_sources

    sources, tables = build_sources("WindyPickUpKey-v0", variant="causal", n_episodes=200, seed=0)
    model = pretrain_dpt(sources, tables, n_iterations=300, batch_size=64, context_len=64, max_steps=512, seed=0)
    acc = dpt_accuracy(model, sources, tables, n_context=64, seed=1)
    assert acc["accuracy"] > 0.5  # 5 actions: chance is about 0.2-0.4 (ties)


@pytest.mark.parametrize(("behaviour", "low", "high"), [("random", 0.45, 0.55), ("mixed", 0.7, 0.8)])
def test_behaviour_share_of_optimal_actions(behaviour: str, low: float, high: float) -> None:
    """Random contexts pull the rewarding arm half the time; mixed ones 3/4 (eps ~ U(0, 1))."""
    sampler = ContextSampler(BANDITS, BANDIT_OBS, context_len=8, max_steps=4, behaviour=behaviour)
    b = sampler.sample(512, np.random.default_rng(0))
    share = (b["actions"] == b["task"][:, None]).float().mean().item()
    assert low < share < high


# ---------------------------------------------------------------------- the runner's DPT methods
def _spec(**kw):
    from cfb_sb3.experiments.spec import ExperimentSpec

    tiny = dict(method_kwargs={"oracle_dpt": {"batch_size": 8, "context_len": 4, "d_model": 16}}, meta_iterations=3)
    return ExperimentSpec(name="x", env_id="WindyPickUpKey-v0", methods=("oracle_dpt",), **{**tiny, **kw})


def test_oracle_dpt_pretrains_in_the_true_source_worlds(tmp_path) -> None:
    """The method's DPT is pretrain_dpt on build_sources(variant="oracle"), bit for bit, labels from the truth."""
    from cfb_sb3.core.cmdp import TabularModel
    from cfb_sb3.experiments.methods import METHODS
    from cfb_sb3.posterior.sources import build_sources
    from cfb_sb3.windy.tasks import compile_task

    method = METHODS["oracle_dpt"]
    assert method.label == "Oracle-DPT" and method.needs_meta_training
    method.meta_train(_spec(), 1, tmp_path / "oracle_dpt__seed1.zip")
    saved = DPT.load(tmp_path / "oracle_dpt__seed1.zip")
    sources, tables = build_sources("WindyPickUpKey-v0", variant="oracle")
    direct = pretrain_dpt(sources, tables, n_iterations=3, seed=1, batch_size=8, context_len=4, d_model=16)
    assert all(th.equal(p, q) for p, q in zip(saved.state_dict().values(), direct.state_dict().values(), strict=True))
    # the sampler's labels are the true source task's optimal actions
    truth = TabularModel.from_cmdp(compile_task("WindyPickUpKey-v0", 2, domain="source"))
    sampler = ContextSampler([sources[2]], [tables[2]], context_len=4)
    batch = sampler.sample(16, np.random.default_rng(0))
    labels = optimal_action_sets(truth.transition, truth.reward, 512, 0.99)
    query = (batch["query_obs"].numpy()[:, None, :] == tables[2][None]).all(-1).argmax(1)
    np.testing.assert_allclose(batch["labels"].numpy(), labels[query], atol=1e-6)


def test_oracle_dpt_adapts_in_context_on_a_target_task(tmp_path) -> None:
    from cfb_sb3.experiments.methods import METHODS

    spec = _spec(adaptation_iterations=2, n_steps=64)
    METHODS["oracle_dpt"].meta_train(spec, 0, tmp_path / "m.zip")
    curve = METHODS["oracle_dpt"].adapt(spec, tmp_path / "m.zip", 3, 0)
    assert list(curve.columns) == list(CURVE_COLUMNS)
    assert (curve["method"] == "oracle_dpt").all() and (curve["task"] == 3).all()
    assert curve["timesteps"].tolist() == [64, 128]
    with pytest.raises(ValueError, match="needs a pretrained model"):
        METHODS["oracle_dpt"].adapt(spec, None, 3, 0)


def test_dpt_accuracy_reports_chance() -> None:
    """A uniform guess's accuracy: 1/2 in the bandits (one optimal arm of two), 1 where every action ties."""
    model = DPT(2, 2, context_len=4, d_model=16, seed=0)
    acc = dpt_accuracy(model, BANDITS, BANDIT_OBS, n_context=2, max_steps=4)
    assert acc["chance"] == pytest.approx(0.5)
    flat = TabularModel(BANDITS[0].transition, np.zeros((2, 2)), np.array([False, True]), np.array([1.0, 0.0]))
    assert dpt_accuracy(model, [flat], BANDIT_OBS[:1], n_context=2, max_steps=4)["chance"] == pytest.approx(1.0)
