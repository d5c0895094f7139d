"""The counterfactual bootstrap: draws stay in the identified set, and planning on the posterior mean
avoids the naive model's confounding bias (the paper's phenomenon, exactly)."""

from __future__ import annotations

import time
from functools import cache

import gymnasium as gym
import numpy as np
import pytest

import cfb_sb3  # noqa: F401
from cfb_sb3.identification.bounds import bounds_from_statistics, exact_statistics, manski_bounds
from cfb_sb3.posterior.sampler import NaiveModel, PosteriorSampler
from windy_minigrid import ENV_IDS

ATOL = 1e-9


@cache
def windy(env_id: str, task: int = 0, confounding: str = "strong"):
    env = gym.make(env_id, task=task, confounding=confounding).unwrapped
    return env.to_cmdp(), env.successor_support()


@cache
def dataset(env_id: str, n_episodes: int = 300):
    from cfb_sb3.data import sample_demonstrations

    cmdp, _ = windy(env_id)
    return sample_demonstrations(cmdp, n_episodes, seed=7).to_dataframe()


def make_bounds(env_id: str, reward_model: str, kind: str, source: str = "exact"):
    cmdp, support = windy(env_id)
    if source == "exact":
        stats = exact_statistics(cmdp)
    else:
        from cfb_sb3.identification.bounds import statistics_from_data

        stats = statistics_from_data(dataset(env_id), cmdp.n_states, cmdp.n_actions, cmdp.reward_range)
    alpha = beta = 0.9 if kind == "weak" else None  # the α = β under which the weak worlds satisfy Eq. (13)
    return cmdp, bounds_from_statistics(stats, support=support, reward_model=reward_model, alpha=alpha, beta=beta)


CASES = [
    (env_id, reward_model, kind, source)
    for env_id in sorted(ENV_IDS)
    for reward_model in ("transition", "manski")
    for kind in ("manski", "weak")
    for source in ("exact", "data")
]


@pytest.mark.parametrize(("env_id", "reward_model", "kind", "source"), CASES)
def test_every_draw_is_a_model_inside_the_bounds(env_id: str, reward_model: str, kind: str, source: str) -> None:
    _, b = make_bounds(env_id, reward_model, kind, source)
    sampler = PosteriorSampler(b, seed=0)
    term = np.flatnonzero(b.terminal)
    for _ in range(5):
        m = sampler.sample()
        np.testing.assert_allclose(m.transition.sum(-1), 1.0, atol=1e-12)
        assert m.transition.min() >= 0.0
        assert b.contains(m.transition, m.reward, atol=ATOL)
        assert np.all(m.transition[term, :, term] == 1.0) and np.all(m.reward[term] == 0.0)
        assert not np.any(m.transition[~b.support])  # nothing lands off the support
        lo, hi = b.reward_range
        if reward_model == "transition":
            assert m.transition_reward is not None
            np.testing.assert_allclose(np.einsum("sxt,sxt->sx", m.transition, m.transition_reward), m.reward, atol=1e-12)
            assert m.transition_reward.min() >= lo and m.transition_reward.max() <= hi
        else:
            assert m.transition_reward is None
        np.testing.assert_array_equal(m.initial, b.initial)


@pytest.mark.parametrize("reward_model", ["transition", "manski"])
@pytest.mark.parametrize("kind", ["manski", "weak"])
def test_mean_of_draws_converges_to_mean_model(reward_model: str, kind: str) -> None:
    _, b = make_bounds("WindyPickUpKey-v0", reward_model, kind)
    sampler = PosteriorSampler(b, seed=1)
    n = 400
    T = np.zeros_like(b.transition_lower)
    R = np.zeros_like(b.reward_lower)
    for _ in range(n):
        m = sampler.sample()
        T += m.transition / n
        R += m.reward / n
    mean = sampler.mean_model()
    et, er = np.abs(T - mean.transition).max(), np.abs(R - mean.reward).max()
    print(f"{reward_model}/{kind}: max |mean of {n} draws - mean_model| T={et:.4f} R={er:.4f}")
    # Monte-Carlo error: a Dirichlet(1) coordinate has sd <= 0.5, a U[-1, 1] reward sd 0.58; 5 sd / sqrt(n)
    assert et < 5 * 0.5 / np.sqrt(n) and er < 5 * 0.58 / np.sqrt(n)
    assert b.contains(mean.transition, mean.reward)


def test_finite_sample_draws_vary_the_observed_part() -> None:
    cmdp, support = windy("WindyPickUpKey-v0")
    df = dataset("WindyPickUpKey-v0")
    b = manski_bounds(df, cmdp.n_states, cmdp.n_actions, cmdp.reward_range, support=support)
    fixed = PosteriorSampler(b, seed=0)
    fs = PosteriorSampler(b, seed=0, finite_sample=True)
    draws = [fs.sample() for _ in range(200)]
    for m in draws[:5]:
        np.testing.assert_allclose(m.transition.sum(-1), 1.0, atol=1e-12)
        assert not np.any(m.transition[~b.support])
    # the aligned part p(s', x | s) now varies between draws, and averages to the point estimate
    seen = b.p_x > 0.2
    aligned = np.stack([m.transition for m in draws])[:, seen].std(0).max()
    assert aligned > 0.01
    mean_T = np.mean([m.transition for m in draws], axis=0)
    err = np.abs(mean_T - fixed.mean_model().transition).max()
    print(f"finite-sample: max sd of a seen row {aligned:.3f}; |mean - point-estimate mean model| {err:.3f}")
    assert err < 0.1
    for reward_model in ("transition", "manski"):  # weak bounds: the shrinkage follows the drawn p(. | x, s)
        bw = manski_bounds(df, cmdp.n_states, cmdp.n_actions, cmdp.reward_range, support=support, reward_model=reward_model)
        bw = bounds_from_statistics(bw.statistics, support=support, reward_model=reward_model, alpha=0.75, beta=0.75)
        for m in [PosteriorSampler(bw, seed=1, finite_sample=True).sample() for _ in range(3)]:
            np.testing.assert_allclose(m.transition.sum(-1), 1.0, atol=1e-12)
            assert m.transition.min() >= -1e-12 and not np.any(m.transition[~bw.support])
            assert np.all(m.reward >= cmdp.reward_range[0] - 1e-9) and np.all(m.reward <= cmdp.reward_range[1] + 1e-9)
    with pytest.raises(ValueError, match="finite_sample=True needs counts"):
        PosteriorSampler(bounds_from_statistics(exact_statistics(cmdp)), finite_sample=True)


def test_sampler_seeding_and_rng_argument() -> None:
    _, b = make_bounds("WindyPickUpKey-v0", "transition", "manski")
    a, c = PosteriorSampler(b, seed=3).sample(), PosteriorSampler(b, seed=3).sample()
    np.testing.assert_array_equal(a.transition, c.transition)
    d = PosteriorSampler(b, seed=4).sample()
    assert not np.array_equal(a.transition, d.transition)
    e = PosteriorSampler(b, seed=99).sample(np.random.default_rng(3))
    np.testing.assert_array_equal(e.transition, a.transition)
    init = np.zeros(b.n_states)
    init[1] = 1.0
    assert PosteriorSampler(b, initial=init).sample().initial[1] == 1.0
    with pytest.raises(ValueError, match="initial must be a probability vector"):
        PosteriorSampler(b, initial=np.ones(b.n_states))


# --------------------------------------------------------------------------- the phenomenon
def plan_values(env_id: str, confounding: str, kind: str = "manski") -> dict[str, float]:
    cmdp, support = windy(env_id, 0, confounding)
    stats = exact_statistics(cmdp)
    alpha = beta = 0.9 if kind == "weak" else None  # the α = β under which the weak worlds satisfy Eq. (13)
    b = bounds_from_statistics(stats, support=support, alpha=alpha, beta=beta)
    mean = PosteriorSampler(b).mean_model()
    naive = NaiveModel.from_statistics(stats)
    pi_causal = cmdp.optimal_policy(mean.transition, mean.reward)
    pi_naive = cmdp.optimal_policy(naive.transition, naive.reward)
    out = {
        "optimum": cmdp.evaluate(cmdp.optimal_policy()),
        "causal": cmdp.evaluate(pi_causal),
        "naive": cmdp.evaluate(pi_naive),
        "naive_believed": cmdp.evaluate(pi_naive, naive.transition, naive.reward),
    }
    print(env_id, confounding, kind, {k: round(v, 3) for k, v in out.items()})
    return out


def test_mean_model_planning_recovers_the_wind_blind_optimum() -> None:
    v = plan_values("WindyPickUpKey-v0", "strong")
    assert abs(v["causal"] - v["optimum"]) < 0.05
    assert v["causal"] - v["naive"] >= 0.5
    assert v["naive_believed"] > v["naive"] + 0.5  # the naive model is fooled by the confounding


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_causal_beats_naive_on_every_family(env_id: str) -> None:
    v = plan_values(env_id, "strong")
    assert abs(v["causal"] - v["optimum"]) < 0.05 * max(1.0, abs(v["optimum"]))
    assert v["causal"] - v["naive"] >= 0.5


def test_gap_shrinks_under_weak_confounding() -> None:
    strong = plan_values("WindyPickUpKey-v0", "strong")
    weak = plan_values("WindyPickUpKey-v0", "weak", kind="weak")
    gap_strong, gap_weak = strong["causal"] - strong["naive"], weak["causal"] - weak["naive"]
    print(f"naive/causal gap: strong {gap_strong:.3f}, weak {gap_weak:.3f}")
    assert gap_weak < 0.25 * gap_strong
    # the weak-bounds learner is never worse than the naive one (appendix C: no added conservatism) ...
    assert weak["causal"] >= weak["naive"] - 1e-9
    # ... and the assumption-free Manski bounds still recover the optimum in the weak worlds
    manski = plan_values("WindyPickUpKey-v0", "weak", kind="manski")
    assert abs(manski["causal"] - manski["optimum"]) < 0.05


# --------------------------------------------------------------------------- naive model
def test_naive_model_rules() -> None:
    cmdp, _ = windy("WindyPickUpKey-v0")
    df = dataset("WindyPickUpKey-v0")
    naive = NaiveModel.from_dataset(df, cmdp.n_states, cmdp.n_actions, cmdp.reward_range)
    assert naive.sample() is naive
    np.testing.assert_allclose(naive.transition.sum(-1), 1.0, atol=1e-12)
    n = np.zeros((cmdp.n_states, cmdp.n_actions, cmdp.n_states))
    np.add.at(n, (df["state"].to_numpy(), df["action"].to_numpy(), df["next_state"].to_numpy()), 1)
    n_sx, n_s = n.sum(-1), n.sum((1, 2))
    observed_terminal = np.zeros(cmdp.n_states, dtype=bool)
    observed_terminal[df.loc[df["terminated"], "next_state"].to_numpy()] = True
    visited = n_s > 0
    seen = n_sx > 0
    # seen (s, x): the plug-in conditional
    np.testing.assert_allclose(naive.transition[seen], (n / np.maximum(n_sx, 1)[..., None])[seen], atol=1e-12)
    # unseen (s, x) of visited states: the state's marginal n(s, ., s') / n(s), never a zero-reward self-loop
    unseen = visited[:, None] & ~seen
    marginal = n.sum(1) / np.maximum(n_s, 1)[:, None]
    s, x = np.nonzero(unseen)
    assert len(s) > 0
    np.testing.assert_allclose(naive.transition[s, x], marginal[s], atol=1e-12)
    assert np.all(naive.transition[s, x, s] < 1.0)
    # unvisited non-terminal states end the episode (absorbing, zero reward) and are flagged
    np.testing.assert_array_equal(naive.unvisited, ~visited & ~observed_terminal)
    np.testing.assert_array_equal(naive.terminal, observed_terminal | naive.unvisited)
    assert np.all(naive.reward[naive.terminal] == 0.0)
    idx = np.flatnonzero(naive.terminal)
    assert np.all(naive.transition[idx, :, idx] == 1.0)
    print(f"naive: {unseen.sum()} unseen (s, x) of visited states, {naive.unvisited.sum()} unvisited states")


def test_draw_is_fast_on_the_largest_task() -> None:
    cmdp, support = windy("WindyGoToGoal-v0")
    b = bounds_from_statistics(exact_statistics(cmdp), support=support)
    sampler = PosteriorSampler(b, seed=0)
    sampler.sample()
    n = 20
    t0 = time.process_time()  # CPU time: a busy machine must not fail it
    for _ in range(n):
        sampler.sample()
    per = (time.process_time() - t0) / n
    print(f"one posterior draw on WindyGoToGoal-v0 (S={cmdp.n_states}): {per * 1e3:.1f} ms")
    assert per < 0.15


# --------------------------------------------------------------------------- the phenomenon from finite data
@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_mean_model_from_default_size_data_recovers_the_optimum(env_id: str) -> None:
    """The same claim as above from a real dataset of the default size (2,000 episodes), not exact statistics.

    Most landing pairs are unseen in finite data; for planning their pessimistic reward
    (``unseen_reward="lower"``) keeps the mean model from paying for cycles.  With the default
    ``"uniform"`` the planned policy is truly worse (0.61 against the optimum 1.51 on Pick-Up-Key),
    which this test also pins down.
    """
    from cfb_sb3.data import sample_demonstrations

    env = gym.make(env_id).unwrapped
    cmdp = env.to_cmdp()
    data = sample_demonstrations(cmdp, n_episodes=2000, seed=0)
    bounds = manski_bounds(data, cmdp.n_states, cmdp.n_actions, env.reward_range, support=env.successor_support())
    mean = PosteriorSampler(bounds, unseen_reward="lower").mean_model()
    uniform = PosteriorSampler(bounds).mean_model()
    naive = NaiveModel.from_dataset(data, cmdp.n_states, cmdp.n_actions, env.reward_range)
    optimum = cmdp.evaluate(cmdp.optimal_policy())
    causal = cmdp.evaluate(cmdp.optimal_policy(mean.transition, mean.reward))
    naive_true = cmdp.evaluate(cmdp.optimal_policy(naive.transition, naive.reward))
    with_uniform = cmdp.evaluate(cmdp.optimal_policy(uniform.transition, uniform.reward))
    print(
        f"{env_id} (2,000 episodes): optimum {optimum:.3f}, causal {causal:.3f} "
        f"(uniform unseen rewards: {with_uniform:.3f}), naive {naive_true:.3f}"
    )
    assert abs(causal - optimum) < 0.05 * max(1.0, abs(optimum))
    assert causal - naive_true >= 0.5
    assert with_uniform < optimum - 0.5  # the paying cycles of the uniform mean model
