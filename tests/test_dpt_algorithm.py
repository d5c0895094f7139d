"""DPTLearner, the SB3-style DPT learner: pretrain_dpt's weights, a continuing data stream, predict, save/load, errors."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch as th

from cfb_sb3.common.adaptation import CURVE_COLUMNS
from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.dpt import DPT, ContextSampler, DPTLearner, dpt_adapt, pretrain_dpt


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


class RandomWorlds:
    """A source whose every draw is a fresh random 4-state, 3-action world, drawn from the generator it is given."""

    def sample(self, rng: np.random.Generator) -> TabularModel:
        T = rng.dirichlet(np.ones(4), size=(4, 3))
        T[3] = 0.0
        T[3, :, 3] = 1.0
        R = rng.normal(size=(4, 3))
        return TabularModel(T, R, np.array([False, False, False, True]), np.array([0.5, 0.5, 0.0, 0.0]))


SOURCES = {
    "bandits": ([_bandit(0), _bandit(1)], [np.eye(2, dtype=np.float32)] * 2),
    "random-worlds": ([RandomWorlds(), RandomWorlds()], [np.eye(4, dtype=np.float32)] * 2),
}
KW = dict(batch_size=8, context_len=4, max_steps=4, models_per_batch=2, d_model=16, n_heads=2, seed=3)


def _same_weights(a: DPT, b: DPT) -> bool:
    return all(th.equal(p, q) for p, q in zip(a.state_dict().values(), b.state_dict().values(), strict=True))


def _plain_loop(sources, tables, n_iterations: int, behaviour: str) -> DPT:
    """The loop pretrain_dpt ran before DPTLearner existed, written out: the reference the learner must reproduce."""
    sampler = ContextSampler(sources, tables, context_len=4, max_steps=4, behaviour=behaviour)
    rng = np.random.default_rng(np.random.SeedSequence([3, 7]))
    batch = sampler.sample(8, rng, models_per_batch=2)
    model = DPT(sampler.obs_dim, int(sampler.n_actions or 0), context_len=4, d_model=16, n_heads=2, seed=3)
    for it in range(n_iterations):
        if it:
            batch = sampler.sample(8, rng, models_per_batch=2)
        loss, acc = model.train_step(batch)
        model.history.append(dict(iteration=it + 1, loss=loss, accuracy=acc, wall_time=0.0))
    return model


def _learner(name: str = "bandits", **kw) -> DPTLearner:
    sources, tables = SOURCES[name]
    return DPTLearner(sources, tables, **{**KW, **kw})


# ---------------------------------------------------------------------- the same run as pretrain_dpt
@pytest.mark.parametrize("behaviour", ["random", "mixed"])
@pytest.mark.parametrize("name", ["bandits", "random-worlds"])
def test_learn_gives_pretrain_dpts_weights_tensor_for_tensor(name: str, behaviour: str) -> None:
    sources, tables = SOURCES[name]
    learner = _learner(name, behaviour=behaviour)
    assert learner.learn(5) is learner
    direct = pretrain_dpt(sources, tables, n_iterations=5, behaviour=behaviour, **KW)
    reference = _plain_loop(sources, tables, 5, behaviour)
    assert isinstance(direct, DPT)
    assert _same_weights(learner.policy, direct) and _same_weights(learner.policy, reference)
    losses = [row["loss"] for row in learner.history]
    assert losses == [row["loss"] for row in direct.history] == [row["loss"] for row in reference.history]
    assert [row["iteration"] for row in learner.history] == [1, 2, 3, 4, 5]
    untrained = DPT(learner.policy.obs_dim, learner.policy.n_actions, context_len=4, d_model=16, seed=3)
    assert not _same_weights(learner.policy, untrained)  # the comparison is between trained weights


def test_successive_learn_calls_continue_the_data_stream() -> None:
    split = _learner("random-worlds").learn(2).learn(3)
    whole = _learner("random-worlds").learn(5)
    assert _same_weights(split.policy, whole.policy)
    assert [row["loss"] for row in split.history] == [row["loss"] for row in whole.history]
    assert [row["iteration"] for row in split.history] == [1, 2, 3, 4, 5]
    # pretrain_dpt(model=...) starts the stream afresh on each call: another run
    sources, tables = SOURCES["random-worlds"]
    restarted = pretrain_dpt(sources, tables, n_iterations=2, **KW)
    assert isinstance(restarted, DPT)
    pretrain_dpt(sources, tables, n_iterations=3, model=restarted, **KW)
    assert not _same_weights(restarted, whole.policy)


def test_set_sources_before_learning_draws_the_first_batch_again() -> None:
    """The constructor's first batch came from the old sources; after set_sources the run is the new sources' run."""
    swapped = [_bandit(1), _bandit(0)]
    tables = SOURCES["bandits"][1]
    replaced = _learner()
    replaced.set_sources(swapped, tables)
    direct = DPTLearner(swapped, tables, **KW)
    assert _same_weights(replaced.learn(3).policy, direct.learn(3).policy)
    assert not _same_weights(replaced.policy, _learner().learn(3).policy)


def test_pretrain_dpt_curve_and_continued_model() -> None:
    sources, tables = SOURCES["bandits"]
    model, curve = pretrain_dpt(sources, tables, n_iterations=3, return_curve=True, **KW)
    assert curve["iteration"].tolist() == [1, 2, 3]
    again, more = pretrain_dpt(sources, tables, n_iterations=2, model=model, return_curve=True, **KW)
    assert again is model and more["iteration"].tolist() == [4, 5]


# ---------------------------------------------------------------------- predict
def _context(rng: np.random.Generator, lead: tuple[int, ...], obs_dim: int = 2, n_actions: int = 2) -> dict[str, np.ndarray]:
    return dict(
        obs=rng.random((*lead, obs_dim)).astype(np.float32),
        actions=rng.integers(n_actions, size=lead),
        rewards=rng.normal(size=lead).astype(np.float32),
        next_obs=rng.random((*lead, obs_dim)).astype(np.float32),
    )


def test_predict_is_the_networks_argmax_and_broadcasts_a_shared_context() -> None:
    learner = _learner().learn(3)
    policy = learner.policy
    rng = np.random.default_rng(0)
    obs = rng.random((5, 2)).astype(np.float32)
    per_query = _context(rng, (5, 3))
    actions, state = learner.predict(obs, per_query, deterministic=True)
    assert state is None and actions.shape == (5,)
    with th.no_grad():
        policy.eval()
        logits = policy(
            th.as_tensor(obs),
            *(th.as_tensor(per_query[k]) for k in ("obs", "actions", "rewards", "next_obs")),
            th.ones(5, 3, dtype=th.bool),
        )
    np.testing.assert_array_equal(actions, logits.argmax(1).numpy())
    # a shared context equals the same context repeated per query
    shared = {k: v[0] for k, v in per_query.items()}
    repeated = {k: np.repeat(v[None], 5, axis=0) for k, v in shared.items()}
    np.testing.assert_array_equal(learner.predict(obs, shared, True)[0], learner.predict(obs, repeated, True)[0])
    # padded slots do not count: a masked extra transition gives the answers of the shorter context
    padded = {k: np.concatenate([v, v[:1]]) for k, v in shared.items()}
    padded["actions"][-1] = 1 - padded["actions"][-1]
    padded["rewards"][-1] = 9.0
    padded["mask"] = np.array([True, True, True, False])
    np.testing.assert_allclose(learner.action_probabilities(obs, padded), learner.action_probabilities(obs, shared), atol=1e-6)
    # one observation gives one action; no context is the empty one
    one, _ = learner.predict(obs[0], shared, deterministic=True)
    assert one.shape == () and int(one) == learner.predict(obs, shared, deterministic=True)[0][0]
    empty = learner.policy.empty_context_policy(obs)
    np.testing.assert_allclose(learner.action_probabilities(obs), empty, atol=1e-6)
    np.testing.assert_array_equal(learner.predict(obs, deterministic=True)[0], empty.argmax(1))


def test_sampled_predictions_follow_torchs_seed() -> None:
    learner = _learner().learn(2)
    obs = np.tile(np.eye(2, dtype=np.float32), (50, 1))
    th.manual_seed(0)
    a, _ = learner.predict(obs)
    th.manual_seed(0)
    b, _ = learner.predict(obs)
    th.manual_seed(1)
    c, _ = learner.predict(obs)
    np.testing.assert_array_equal(a, b)
    assert set(np.unique(a)) <= {0, 1} and not np.array_equal(a, c)


# ---------------------------------------------------------------------- save / load
@pytest.mark.parametrize("trained", [0, 3])
def test_save_load_round_trip_predicts_and_continues_the_same_run(tmp_path, trained: int) -> None:
    sources, tables = SOURCES["random-worlds"]
    learner = _learner("random-worlds", behaviour="mixed", planning_horizon=3, task_weights=[1.0, 3.0])
    if trained:
        learner.learn(trained)
    learner.save(tmp_path / "learner.zip")
    loaded = DPTLearner.load(tmp_path / "learner.zip", sources, tables)
    assert {k: getattr(loaded, k) for k in DPTLearner.PRETRAINING_KEYS} == {
        k: getattr(learner, k) for k in DPTLearner.PRETRAINING_KEYS
    }
    assert loaded.policy.config == learner.policy.config and _same_weights(loaded.policy, learner.policy)
    assert loaded.history == learner.history
    obs = np.random.default_rng(1).random((6, 4)).astype(np.float32)
    context = _context(np.random.default_rng(2), (3,), obs_dim=4, n_actions=3)
    for deterministic in (True, False):
        th.manual_seed(5)
        mine, _ = learner.predict(obs, context, deterministic)
        th.manual_seed(5)
        theirs, _ = loaded.predict(obs, context, deterministic)
        np.testing.assert_array_equal(mine, theirs)
    # the optimiser state and the data stream travel too: two more iterations are the same two iterations
    loaded.learn(2)
    learner.learn(2)
    assert _same_weights(loaded.policy, learner.policy)
    assert [row["iteration"] for row in loaded.history] == list(range(1, trained + 3))


def test_files_of_the_network_and_of_the_learner_load_both_ways(tmp_path) -> None:
    sources, tables = SOURCES["bandits"]
    network = pretrain_dpt(sources, tables, n_iterations=2, **KW)
    assert isinstance(network, DPT)
    network.save(tmp_path / "network.zip")  # what pretrain_dpt users saved
    learner = DPTLearner.load(tmp_path / "network.zip", verbose=0)
    assert _same_weights(learner.policy, network)
    assert (learner.context_len, learner.seed, learner.batch_size) == (4, 3, 64)  # the network's, then the defaults
    assert learner.policy_kwargs == {k: network.config[k] for k in DPTLearner.NETWORK_KEYS}
    learner.save(tmp_path / "learner.zip")
    again = DPT.load(tmp_path / "learner.zip")  # what dpt_adapt and the diagnostics read
    assert again.config == network.config and _same_weights(again, network)


# ---------------------------------------------------------------------- adapt and progress output
def test_adapt_is_dpt_adapt_on_the_policy() -> None:
    """A 125-feature, 5-action learner deploys in WindyPickUpKey exactly as dpt_adapt deploys its network."""
    table = np.random.default_rng(0).random((2, 125)).astype(np.float32)
    learner = DPTLearner([_bandit(0, 5), _bandit(3, 5)], [table, table], **{**KW, "context_len": 8})
    kw = dict(n_iterations=2, n_steps=32, seed=3, method="causal-dpt")
    curve = learner.adapt("WindyPickUpKey-v0", 0, **kw)
    direct = dpt_adapt(learner.policy, "WindyPickUpKey-v0", 0, **kw)
    columns = [c for c in CURVE_COLUMNS if c != "wall_time"]
    assert list(curve.columns) == list(CURVE_COLUMNS) and curve[columns].equals(direct[columns])
    assert curve["timesteps"].tolist() == [32, 64]


LINE = re.compile(r"^DPT iteration (\d+)/(\d+)  loss [\d.]+  accuracy [\d.]+  [\d.]+ s elapsed  ETA [\d.]+ s$")


@pytest.mark.parametrize(("n_iterations", "expected"), [(3, [1, 2, 3]), (20, [1, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20])])
def test_verbose_prints_a_line_with_an_eta_after_the_first_iteration_and_every_tenth(
    capsys: pytest.CaptureFixture[str], n_iterations: int, expected: list[int]
) -> None:
    _learner(verbose=1, batch_size=2).learn(n_iterations)
    lines = [m for m in (LINE.match(line) for line in capsys.readouterr().out.splitlines()) if m]
    assert [int(m.group(1)) for m in lines] == expected
    assert {int(m.group(2)) for m in lines} == {n_iterations}


def test_silent_by_default_and_the_progress_bar_counts_iterations(capsys: pytest.CaptureFixture[str]) -> None:
    learner = _learner()
    learner.learn(2)
    out = capsys.readouterr()
    assert out.out == "" and "iterations" not in out.err
    learner.learn(3, progress_bar=True)
    err = capsys.readouterr().err
    assert "iterations" in err and "3/3" in err


# ---------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(batch_size=0), "batch_size must be a positive integer, got 0"),
        (dict(context_len=-1), "context_len must be a positive integer, got -1"),
        (dict(models_per_batch=1.5), "models_per_batch must be a positive integer, got 1.5"),
        (dict(gamma=1.5), r"gamma must be a number in \[0, 1\], got 1.5"),
        (dict(seed=None), "seed must be an integer, got None"),
        (dict(torch_threads=0), "torch_threads must be a positive integer, got 0"),
        (dict(verbose="yes"), "verbose must be an integer"),
        (dict(behaviour="expert"), "unknown behaviour 'expert'"),
        (dict(task_weights=[1.0]), r"task_weights must be 2 non-negative numbers"),
        (dict(d_model=10, n_heads=3), "n_heads=3 must divide d_model=10"),
    ],
)
def test_constructor_names_bad_values(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        _learner(**kwargs)


@pytest.mark.parametrize("n_iterations", [0, -2, 2.5, True])
def test_learn_names_a_bad_iteration_count(n_iterations) -> None:
    with pytest.raises(ValueError, match=rf"n_iterations must be a positive integer, got {n_iterations!r}"):
        _learner().learn(n_iterations)
    with pytest.raises(ValueError, match=rf"n_iterations must be a positive integer, got {n_iterations!r}"):
        pretrain_dpt(*SOURCES["bandits"], n_iterations=n_iterations, **KW)


def test_bad_inputs_elsewhere_are_named(tmp_path) -> None:
    from stable_baselines3.common.save_util import save_to_zip_file

    sources, tables = SOURCES["bandits"]
    learner = _learner()
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"observation must have shape \(2,\) or \(n, 2\), got \(3,\)"):
        learner.predict(np.zeros(3))
    with pytest.raises(ValueError, match=r"context misses \['rewards'\]"):
        learner.predict(np.zeros(2), {k: v for k, v in _context(rng, (3,)).items() if k != "rewards"})
    with pytest.raises(ValueError, match=r"context\['obs'\] must have shape \(3, 2\), got \(3, 5\)"):
        learner.predict(np.zeros(2), {**_context(rng, (3,)), "obs": np.zeros((3, 5))})
    with pytest.raises(ValueError, match=r"context actions must lie in \[0, 2\), got 0\.\.5"):
        learner.predict(np.zeros(2), {**_context(rng, (3,)), "actions": np.array([0, 5, 1])})
    with pytest.raises(ValueError, match="context has 5 slots, more than context_len=4"):
        learner.predict(np.zeros(2), _context(rng, (5,)))
    with pytest.raises(ValueError, match="sources and obs_tables are needed"):
        DPTLearner(None, None)
    with pytest.raises(ValueError, match="give both sources and obs_tables"):
        DPTLearner(sources, None)
    with pytest.raises(ValueError, match="obs_dim=4; the DPT expects 2"):
        learner.set_sources(*SOURCES["random-worlds"])
    with pytest.raises(ValueError, match=r"the DPT has obs_dim=2, n_actions=3, .* the sources need obs_dim=2, n_actions=2"):
        pretrain_dpt(sources, tables, n_iterations=1, model=DPT(2, 3, context_len=4, d_model=16), **KW)
    learner.save(tmp_path / "learner.zip")
    with pytest.raises(ValueError, match=r"load\(\) cannot set \['seed'\]"):
        DPTLearner.load(tmp_path / "learner.zip", seed=1)
    with pytest.raises(ValueError, match="no sources"):
        DPTLearner.load(tmp_path / "learner.zip").learn(1)
    save_to_zip_file(tmp_path / "ppo.zip", data={"class": "PPO"}, params={"policy": {}})
    with pytest.raises(ValueError, match="not a saved DPT"):
        DPTLearner.load(tmp_path / "ppo.zip")


def test_exported_from_the_package_top() -> None:
    import cfb_sb3
    import cfb_sb3.dpt.algorithm

    assert cfb_sb3.DPTLearner is DPTLearner is cfb_sb3.dpt.algorithm.DPTLearner
