"""MAML's fast path (``fast=True``, the default) against the reference code it replays, byte for byte.

Each fast piece -- the segment rollout over pre-drawn uniforms, GAE in Python floats, the cached DiCE mixing
matrix, the direct functional forward -- is compared with the reference on its own, then whole meta-gradients
(Eq. 10) and meta-iterations of the two learners on the same worlds and seeds.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure

from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.maml import MAML
from cfb_sb3.maml.heads import mlp_layers
from cfb_sb3.maml.rollout import TabularBatch, TabularSampler, collect_segments, collect_segments_numpy
from cfb_sb3.maml.surrogate import _episode_blocks, _gae_rows


@pytest.fixture(autouse=True)
def _one_thread():
    n = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(n)


def world(
    seed: int, n_states: int = 6, n_actions: int = 3, *, terminal: bool = True, start_in_terminal: bool = False
) -> TabularModel:
    """A random world with realised transition rewards and (``terminal``) its last two states absorbing.

    :param start_in_terminal: put initial mass on a terminal state (the rollout's re-draws of a start).
    """
    rng = np.random.default_rng(seed)
    T = rng.dirichlet(np.ones(n_states) * 0.5, size=(n_states, n_actions))
    term = np.zeros(n_states, dtype=bool)
    if terminal:
        term[-2:] = True
        T[term] = 0.0
        T[-2, :, -2] = T[-1, :, -1] = 1.0
    R_sas = rng.uniform(-1, 1, (n_states, n_actions, n_states)) * ~term[:, None, None]
    init = rng.dirichlet(np.ones(n_states))
    if not start_in_terminal:
        init[term] = 0.0
    return TabularModel(T, (T * R_sas).sum(-1), term, init / init.sum(), R_sas)


def assert_same_batch(a: TabularBatch, b: TabularBatch) -> None:
    for field in dataclasses.fields(TabularBatch):
        x, y = getattr(a, field.name), getattr(b, field.name)
        assert x.dtype == y.dtype and x.shape == y.shape, field.name
        assert x.flags.c_contiguous == y.flags.c_contiguous, field.name
        assert x.tobytes() == y.tobytes(), field.name


@pytest.mark.parametrize(
    ("n_envs", "n_steps", "max_steps"), [(1, 512, 512), (1, 300, 7), (1, 17, 1), (4, 128, 512), (8, 50, 5), (3, 17, 1)]
)
@pytest.mark.parametrize("start_in_terminal", [False, True])
@pytest.mark.parametrize("realised_rewards", [False, True])
def test_segment_rollout_replays_the_reference(n_envs, n_steps, max_steps, start_in_terminal, realised_rewards):
    """Same batch, same bytes, same generator state afterwards: the draws are consumed in the same order."""
    for seed in range(3):
        model = world(seed, start_in_terminal=start_in_terminal)
        if not realised_rewards:
            model = TabularModel(model.transition, model.reward, model.terminal, model.initial)
        probs = np.random.default_rng(100 + seed).dirichlet(np.ones(3) * 0.3, size=6)
        rng_fast, rng_ref = np.random.default_rng(seed), np.random.default_rng(seed)
        fast = collect_segments(TabularSampler(model, rng_fast), probs, n_envs, n_steps, max_steps)
        ref = collect_segments_numpy(TabularSampler(model, rng_ref), probs, n_envs, n_steps, max_steps)
        assert_same_batch(fast, ref)
        assert rng_fast.bit_generator.state == rng_ref.bit_generator.state
        assert rng_fast.random() == rng_ref.random()
        assert len(fast.episode_returns) == (fast.terminated | fast.truncated).sum() > n_envs  # resets exercised
        if max_steps == 1:
            assert fast.truncated.any()


def test_the_same_sampler_serves_two_rollouts_in_a_row():
    """MAML draws D_in and D_out from one sampler (its cached rows must not leak between policies)."""
    model = world(4)
    probs_a, probs_b = np.random.default_rng(1).dirichlet(np.ones(3), size=(2, 6))
    fast, ref = TabularSampler(model, np.random.default_rng(0)), TabularSampler(model, np.random.default_rng(0))
    for probs in (probs_a, probs_b, probs_a):
        assert_same_batch(collect_segments(fast, probs, 2, 200, 30), collect_segments_numpy(ref, probs, 2, 200, 30))


def test_unsorted_rows_take_the_reference():
    """Bisection counts ``row < u`` only in a sorted row; a signed 'probability' row falls back to the reference."""
    model = world(0)
    T = model.transition.copy()
    T[0, 0, :3] = [0.6, -0.3, 0.7]
    T[0, 0, 3:] = 0.0
    bad = TabularModel(T, model.reward, model.terminal, model.initial)
    sampler = TabularSampler(bad, np.random.default_rng(0))
    assert not sampler.sorted_rows and TabularSampler(model, np.random.default_rng(0)).sorted_rows
    probs = np.zeros((6, 3))
    probs[:, 0] = 1.0
    init_in_0 = TabularModel(T, model.reward, model.terminal, np.eye(6)[0])
    fast = collect_segments(TabularSampler(init_in_0, np.random.default_rng(0)), probs, 1, 400, 1)
    ref = collect_segments_numpy(TabularSampler(init_in_0, np.random.default_rng(0)), probs, 1, 400, 1)
    assert_same_batch(fast, ref)
    assert set(np.unique(ref.next_states)) == {0, 1, 2}  # count(row < u) reaches state 1 where bisection cannot


@pytest.mark.parametrize("runs", [True, False])
def test_episode_blocks_are_the_same_episode_mask(runs):
    """The DiCE mixing matrix's block copy equals the reference's masked product (a non-run counter: the mask)."""
    rng = np.random.default_rng(0)
    episode = np.cumsum(rng.random((3, 97)) < 0.05, axis=1) if runs else rng.integers(0, 3, (3, 97))
    episode[0] = 0
    decay = th.as_tensor(np.triu(rng.random((3, 97, 97))), dtype=th.float32)
    same = episode[:, :, None] == episode[:, None, :]
    expected = th.as_tensor(np.triu(decay.double().numpy()) * same, dtype=th.float32)
    got = _episode_blocks(decay, episode)
    assert got.dtype == expected.dtype and got.numpy().tobytes() == expected.numpy().tobytes()
    assert (episode[1:, -1] > 0).all() or not runs  # several episodes per row were exercised


def test_gae_rows_are_the_reference_loop():
    rng = np.random.default_rng(0)
    delta = rng.normal(size=(3, 257)) * 10.0 ** rng.integers(-8, 8, size=(3, 257))
    delta[0, :5] = [0.0, -0.0, 0.0, -0.0, 1e-300]
    cont = rng.random((3, 257)) < 0.9
    gl = 0.99 * 0.95
    ref = np.zeros_like(delta)
    acc = np.zeros(3)
    for t in reversed(range(delta.shape[1])):  # MAML._weights' reference loop
        acc = delta[:, t] + 0.99 * 0.95 * cont[:, t] * acc
        ref[:, t] = acc
    got = _gae_rows(delta, cont, gl)
    assert got.dtype == ref.dtype and got.shape == ref.shape and got.tobytes() == ref.tobytes()


@pytest.mark.parametrize(
    "policy_kwargs",
    [
        None,
        {"net_arch": []},
        {"net_arch": {"pi": [8], "vf": [4, 4]}, "activation_fn": th.nn.ReLU, "share_features_extractor": False},
        "wrapped action head",  # not an SB3 MLP: takes functional_call
    ],
)
def test_direct_forward_is_functional_call_to_second_order(policy_kwargs):
    """Values, gradients and the Hessian-vector product through an inner step (Eq. 10's path) are bit-equal."""
    model, obs = world(0), np.random.default_rng(0).random((6, 4), dtype=np.float32)
    wrapped = policy_kwargs == "wrapped action head"
    maml = MAML("MlpPolicy", [model], [obs], policy_kwargs=None if wrapped else policy_kwargs, n_envs=1, seed=0)
    if wrapped:
        maml.policy.action_net = th.nn.Sequential(maml.policy.action_net)
    assert (mlp_layers(maml.policy) is None) == wrapped
    obs_t = th.as_tensor(obs)

    def second_order(fast: bool) -> list[th.Tensor]:
        maml.fast = fast
        theta = maml._params()
        logits, values = maml._forward(theta, obs_t)
        inner = th.log_softmax(logits, -1)[:, 1].sum() + values.sum()
        grads = th.autograd.grad(inner, list(theta.values()), create_graph=True)
        theta_i = {k: v + 0.5 * g for (k, v), g in zip(theta.items(), grads, strict=True)}
        logits_i, values_i = maml._forward(theta_i, obs_t)
        outer = (th.softmax(logits_i, -1)[:, 0] * values_i).sum()
        meta = th.autograd.grad(outer, list(theta.values()))
        return [logits, values, logits_i, values_i, *grads, *meta]

    for a, b in zip(second_order(True), second_order(False), strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert a.detach().numpy().tobytes() == b.detach().numpy().tobytes()


def _quiet(model: MAML) -> MAML:
    model.set_logger(configure(None, []))  # train() outside learn() records into a logger
    return model


def _pair(models, obs_tables, **kwargs) -> tuple[MAML, MAML]:
    fast, ref = (_quiet(MAML("MlpPolicy", models, obs_tables, seed=3, fast=f, **kwargs)) for f in (True, False))
    return fast, ref


@pytest.mark.parametrize("terminal", [True, False])  # without: one episode per row (the cached DiCE matrix alone)
@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_envs": 1, "max_steps": 512, "frames_per_batch": 512},  # the grids' setting (one row per task)
        {"n_envs": 1, "max_steps": 40, "frames_per_batch": 512},  # many episodes per row: the DiCE episode mask
        {"n_envs": 4, "max_steps": 30, "frames_per_batch": 256, "dice_lambda": 1.0},
        {"n_envs": 2, "max_steps": 64, "frames_per_batch": 256, "inner_normalization": "episode", "first_order": True},
        {"estimator": "reinforce", "max_steps": 16, "frames_per_batch": 320},
    ],
)
def test_meta_gradient_and_meta_iterations_are_the_reference(kwargs, terminal):
    """Eq. (10)'s meta-gradient from the same draws is bit-equal, and so is everything after 3 meta-iterations."""
    models = [world(k, terminal=terminal) for k in range(4)]
    obs = [np.random.default_rng(k).random((6, 5), dtype=np.float32) for k in range(4)]
    fast, ref = _pair(models, obs, inner_lr=0.5, meta_batch_size=3, **kwargs)
    g_fast, g_ref = fast.meta_gradient(models[:3], [0, 1, 2]), ref.meta_gradient(models[:3], [0, 1, 2])
    assert float(g_fast.norm()) > 0 and g_fast.numpy().tobytes() == g_ref.numpy().tobytes()
    stats_fast, stats_ref = [fast.train() for _ in range(3)], [ref.train() for _ in range(3)]
    assert stats_fast == stats_ref
    for a, b in zip(fast.policy.parameters(), ref.policy.parameters(), strict=True):
        assert a.detach().numpy().tobytes() == b.detach().numpy().tobytes()
    assert fast._rng.bit_generator.state == ref._rng.bit_generator.state


def test_causal_sources_of_the_grids_are_the_reference():
    """WindyPickUpKey-v0's causal sources (posterior draws), gae, n_envs=1: two meta-iterations bit-equal."""
    from cfb_sb3 import build_sources

    learners = []
    for fast in (True, False):
        sources, tables = build_sources("WindyPickUpKey-v0", variant="causal", n_episodes=200)
        learners.append(_quiet(MAML("MlpPolicy", sources, tables, seed=0, n_envs=1, estimator="gae", fast=fast)))
    fast_stats = [learners[0].train() for _ in range(2)]
    ref_stats = [learners[1].train() for _ in range(2)]
    assert fast_stats == ref_stats
    assert list(learners[0].ep_info_buffer) == list(learners[1].ep_info_buffer)
    for a, b in zip(learners[0].policy.parameters(), learners[1].policy.parameters(), strict=True):
        assert a.detach().numpy().tobytes() == b.detach().numpy().tobytes()
