"""Lazy draws (cfb_sb3.posterior.row_draws, PosteriorVecEnv(lazy=True)): a world drawn state by state when an episode needs it
has the distribution of a full PosteriorSampler.sample() draw, and the env steps in it like in a full draw."""

from __future__ import annotations

from functools import cache

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats as st

import cfb_sb3  # noqa: F401  (registers the envs)
from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.identification.bounds import bounds_from_statistics, exact_statistics, manski_bounds, statistics_from_data
from cfb_sb3.posterior.sampler import NaiveModel, PosteriorSampler
from cfb_sb3.core.sources import FixedModelSource
from cfb_sb3.posterior.sources import build_sources
from cfb_sb3.identification.sparse import SparseBounds
from cfb_sb3.tabular_envs.posterior_vec_env import PosteriorVecEnv


@cache
def windy(env_id: str = "WindyPickUpKey-v0"):
    env = gym.make(env_id).unwrapped
    cmdp = env.to_cmdp()
    return cmdp, env.successor_support()


@cache
def data_statistics(env_id: str = "WindyPickUpKey-v0", n_episodes: int = 300):
    from cfb_sb3.data import sample_demonstrations

    cmdp, _ = windy(env_id)
    df = sample_demonstrations(cmdp, n_episodes, seed=7).to_dataframe()
    return statistics_from_data(df, cmdp.n_states, cmdp.n_actions, cmdp.reward_range)


def sampler_for(reward_model: str, kind: str, source: str, **kwargs) -> PosteriorSampler:
    cmdp, support = windy()
    stats = exact_statistics(cmdp) if source == "exact" else data_statistics()
    alpha = beta = 0.75 if kind == "weak" else None
    bounds = bounds_from_statistics(stats, support=support, reward_model=reward_model, alpha=alpha, beta=beta)
    return PosteriorSampler(bounds, seed=0, finite_sample=source == "finite", **kwargs)


def lazy_world(sampler: PosteriorSampler, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A whole world assembled from the rows of every state drawn lazily: dense ``(T, transition reward, R)``."""
    rows = sampler.lazy_rows()
    n_s, n_x = rows.n_states, rows.n_actions
    states = np.arange(n_s)
    potentials = rows.draw_potentials(1, rng)
    succ, prob, rew, expected = rows.draw_rows(states, rng, potentials, np.zeros(n_s, dtype=np.int64))
    T = np.zeros((n_s, n_x, n_s))
    TR = np.zeros((n_s, n_x, n_s))
    s_idx = np.broadcast_to(states[:, None, None], succ.shape)
    x_idx = np.broadcast_to(np.arange(n_x)[None, :, None], succ.shape)
    real = prob > 0  # pads (probability 0) repeat successor 0
    np.add.at(T, (s_idx[real], x_idx[real], succ[real]), prob[real])
    TR[s_idx[real], x_idx[real], succ[real]] = rew[real]
    return T, TR, expected


def z_scores(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Two-sample z statistics of the means of paired columns (draws along axis 0), for the columns that vary."""
    diff = a.mean(0) - b.mean(0)
    se = np.sqrt(a.var(0, ddof=1) / len(a) + b.var(0, ddof=1) / len(b))
    constant = se < 1e-9  # fixed (up to rounding) in both kinds of draws
    assert np.all(np.abs(diff[constant]) < 1e-9), "a quantity fixed in one kind of draw differs in the other"
    return diff[~constant] / se[~constant]


CASES = [
    ("potential", "manski", "exact"),
    ("potential", "manski", "finite"),
    ("transition", "weak", "finite"),
    ("manski", "weak", "exact"),
    ("manski", "manski", "finite"),
]


@pytest.mark.parametrize(("reward_model", "kind", "source"), CASES)
def test_lazy_rows_have_the_distribution_of_full_draws(reward_model: str, kind: str, source: str) -> None:
    sampler = sampler_for(reward_model, kind, source)
    n = 300
    rng = np.random.default_rng(1)
    full = [sampler.sample(rng) for _ in range(n)]
    lazy = [lazy_world(sampler, rng) for _ in range(n)]
    # entries that vary: where misaligned mass lands (and, with finite samples, every observed entry too); rewards of
    # landings where a draw puts mass (a landing of probability 0 has no reward in a lazily drawn row)
    landing = sampler.bounds.support & (sampler.bounds.misaligned[..., None] > 0)
    sup = sampler.bounds.support if source == "finite" else landing
    T_full = np.stack([m.transition[sup] for m in full])
    T_lazy = np.stack([t[sup] for t, _, _ in lazy])
    R_full = np.stack([m.reward.ravel() for m in full])
    R_lazy = np.stack([r.ravel() for _, _, r in lazy])
    z = {
        "T": z_scores(T_lazy, T_full),
        "T^2": z_scores(T_lazy**2, T_full**2),
        "R": z_scores(R_lazy, R_full),
        "R^2": z_scores(R_lazy**2, R_full**2),
    }
    if reward_model != "manski":
        TR_full = np.stack([m.transition_reward[landing] for m in full])  # type: ignore[index]
        TR_lazy = np.stack([tr[landing] for _, tr, _ in lazy])
        z["g"] = z_scores(TR_lazy, TR_full)
        z["g^2"] = z_scores(TR_lazy**2, TR_full**2)
    print(
        {
            k: (round(float(np.abs(v).max(initial=0)), 2), round(float(np.mean(v**2)) if v.size else 0.0, 2))
            for k, v in z.items()
        }
    )
    for v in z.values():
        # ~1,000 entries: the largest |z| of as many standard normals stays below ~4.5; their mean square near 1
        # (entries of one state are correlated, which widens its spread: 0.9-1.6 measured; Dirichlet(2) rows give 2.8-3.7)
        assert np.abs(v).max(initial=0.0) < 5.5
        assert v.size == 0 or np.mean(v**2) < 2.0
    # the row with the most misaligned mass: its Dirichlet coordinates' law (KS on the first coordinate and on a sum)
    s, x = np.unravel_index(np.argmax(np.where(sup.sum(-1) >= 3, sampler.bounds.misaligned, -1.0)), sup.shape[:2])
    cols = np.flatnonzero(sup[s, x])
    first_full = np.array([m.transition[s, x, cols[0]] for m in full])
    first_lazy = np.array([t[s, x, cols[0]] for t, _, _ in lazy])
    assert st.ks_2samp(first_full, first_lazy).pvalue > 1e-3
    pair_full = np.array([m.transition[s, x, cols[:2]].sum() for m in full])
    pair_lazy = np.array([t[s, x, cols[:2]].sum() for t, _, _ in lazy])
    assert st.ks_2samp(pair_full, pair_lazy).pvalue > 1e-3


def test_lazy_worlds_lie_inside_the_bounds_and_share_landing_rewards_across_actions() -> None:
    sampler = sampler_for("potential", "manski", "exact")
    b = sampler.bounds
    rng = np.random.default_rng(2)
    for _ in range(5):
        T, TR, R = lazy_world(sampler, rng)
        np.testing.assert_allclose(T.sum(-1), 1.0, atol=1e-12)
        assert b.contains(T, R, atol=1e-9)
        assert not np.any(T[~b.support & ~b.terminal[:, None, None]])
        # g(s, s') is one value per pair and world, whatever the action
        spread = np.where(b.support, TR, -np.inf).max(1) - np.where(b.support, TR, np.inf).min(1)
        assert spread[b.support.any(1)].max() < 1e-12
        np.testing.assert_allclose(np.einsum("sxt,sxt->sx", T, TR), R, atol=1e-12)


def two_step_outcomes(
    env: PosteriorVecEnv, state: int, action: int, n_rounds: int, second_action: int | None = None
) -> np.ndarray:
    """Per world: the successors and rewards of two steps from ``(state, action)`` (the second with ``second_action``
    if given; ``max_steps=2``: a new world after the pair). Returns rows ``(s1, s2, r1 rounded, r2 rounded)``."""
    env.reset()
    out = []
    n = env.num_envs
    for _ in range(n_rounds):
        env.set_attr("state", state)
        obs, r1, first_done, infos = env.step(np.full(n, action))
        s1 = np.array([info["terminal_observation"] if d else o for o, d, info in zip(obs, first_done, infos, strict=True)])
        s1 = s1.argmax(1)
        env.set_attr("state", state)  # (a copy that ended its episode is in a new world: both envs alike)
        env.set_attr("elapsed_steps", 1)
        _, r2, dones, infos = env.step(np.full(n, action if second_action is None else second_action))
        s2 = np.array([info["terminal_observation"].argmax() for info in infos])
        assert dones.all()
        out.append(np.stack([s1, s2, np.round(r1, 6), np.round(r2, 6)], 1))
    return np.concatenate(out)


def contingency_pvalue(a: np.ndarray, b: np.ndarray) -> float:
    """Chi-square test that two samples of discrete outcomes (rows) come from one distribution."""
    keys, inverse = np.unique(np.concatenate([a, b]), axis=0, return_inverse=True)
    counts = np.zeros((2, len(keys)))
    np.add.at(counts, (np.repeat([0, 1], [len(a), len(b)]), inverse.ravel()), 1)
    counts = counts[:, counts.sum(0) >= 5]  # sparse cells would void the chi-square approximation
    return float(st.chi2_contingency(counts)[1])


def test_lazy_env_steps_like_full_draws_within_and_across_worlds() -> None:
    """Two steps from one (s, x) in each world: the joint law of (s1, s2, r1, r2) tests that a lazily drawn row is
    kept for the episode (s1, s2 correlated through q) and redrawn for the next world, with the completed rewards."""
    sources, _ = build_sources("WindyGoToGoal-v0", variant="causal")
    sampler = sources[0]
    b = sampler.bounds
    n_s = b.n_states
    # a row with a large misaligned mass, several successors and a reward fixed by the completion
    comp = sampler._completion
    assert comp is not None
    touched = np.zeros((n_s, n_s), dtype=bool)
    touched[comp.pair_src, comp.pair_dst] = True
    width = b.support.sum(-1)
    score = np.where((width >= 3) & (b.misaligned > 0.5) & (b.support & touched[:, None, :]).any(-1), width, 0)
    state, action = np.unravel_index(int(score.argmax()), score.shape)
    assert score[state, action] > 0
    eye = np.eye(n_s, dtype=np.float32)  # one-hot observations, so the landing state reads off terminal_observation
    samples = {}
    for lazy in (False, True):
        env = PosteriorVecEnv(sampler, 16, obs_tables=eye, max_steps=2, resample="reset", seed=3, lazy=lazy)
        samples[lazy] = two_step_outcomes(env, int(state), int(action), 120)
    full, lazy_ = samples[False], samples[True]
    same = (full[:, 0] == full[:, 1]).mean(), (lazy_[:, 0] == lazy_[:, 1]).mean()
    print(f"(s={state}, x={action}): P(s1 == s2) full {same[0]:.3f}, lazy {same[1]:.3f}")
    assert contingency_pvalue(full[:, :2], lazy_[:, :2]) > 1e-3
    assert contingency_pvalue(full[:, [0, 2]], lazy_[:, [0, 2]]) > 1e-3
    # the two steps share the world's row: landing twice on one state is likelier than under independent rows
    p1 = np.bincount(lazy_[:, 0].astype(int), minlength=n_s) / len(lazy_)
    assert same[1] > (p1**2).sum() + 0.02


@cache
def never_left_sampler(reward_model: str) -> PosteriorSampler:
    """Sparse bounds from data with ``support="observed"``: the states the data never left have implicit rows."""
    from cfb_sb3.data import sample_demonstrations

    cmdp, _ = windy()
    df = sample_demonstrations(cmdp, 300, seed=7).to_dataframe()
    bounds = manski_bounds(df, cmdp.n_states, cmdp.n_actions, cmdp.reward_range, reward_model=reward_model, sparse=True)
    assert isinstance(bounds, SparseBounds) and bounds.vacuous is not None and bounds.vacuous.sum() > 10
    return PosteriorSampler(bounds, seed=0)


@pytest.mark.parametrize("reward_model", ["transition", "manski"])
def test_lazy_steps_from_never_left_states_have_the_law_of_full_draws(reward_model: str) -> None:
    """From a state the data never left, ``T(s, x, ·) ~ Dirichlet(1)`` over all states: in one world two steps with the
    same action land on one state with probability ``E[Σ q²] = 2 / (S + 1)`` (the lazy env's Pólya urn), with different
    actions ``1 / S``; a landing reward is one value per pair and world (per row and world for ``"manski"``)."""
    sampler = never_left_sampler(reward_model)
    b = sampler.bounds
    n_s = b.n_states
    vacuous = np.flatnonzero(b.vacuous)  # type: ignore[arg-type]
    state = int(vacuous[len(vacuous) // 2])
    # full draws: the rows of the state, drawn whole, have that law
    rng = np.random.default_rng(4)
    rows = np.stack([m.to_dense().transition[state] for m in (sampler.sample(rng) for _ in range(400))])  # type: ignore[union-attr]
    collide = (rows[:, 1] ** 2).sum(-1)
    assert abs(collide.mean() - 2 / (n_s + 1)) < 4.5 * collide.std() / np.sqrt(len(collide))
    assert abs((rows[:, 1] * rows[:, 3]).sum(-1).mean() - 1 / n_s) < 1e-3
    # the lazy env: no row materialised, steps by the urn
    env = PosteriorVecEnv(sampler, 32, obs_tables=np.eye(n_s, dtype=np.float32), max_steps=2, seed=5, lazy=True)
    live = ~b.terminal
    a, bb = b.reward_range
    for second, p_equal in ((1, 2 / (n_s + 1)), (3, 1 / n_s)):
        outcomes = two_step_outcomes(env, state, 1, 150, second_action=second)
        s1, s2 = outcomes[:, 0].astype(int), outcomes[:, 1].astype(int)
        r1, r2 = outcomes[:, 2], outcomes[:, 3]
        assert st.chisquare(np.bincount(s1, minlength=n_s)).pvalue > 1e-4  # the first step: uniform over all S states
        stay = live[s1]  # (after a terminal landing the copy is in a new world)
        hits = int((s1 == s2)[stay].sum())
        assert st.binomtest(hits, int(stay.sum()), p_equal).pvalue > 1e-4, (second, hits, int(stay.sum()), p_equal)
        assert st.kstest((r1 - a) / (bb - a), "uniform").pvalue > 1e-4  # g(s, s') (or R(s, x)) ~ U[a, b]
        if reward_model == "transition":  # one g per pair and world, whatever the action
            np.testing.assert_array_equal(r1[stay & (s1 == s2)], r2[stay & (s1 == s2)])
            assert np.all(r1[stay & (s1 != s2)] != r2[stay & (s1 != s2)])
        elif second == 1:  # one R per row and world
            np.testing.assert_array_equal(r1[stay], r2[stay])


def test_full_draws_of_never_left_states_are_refused_beyond_a_size(monkeypatch: pytest.MonkeyPatch) -> None:
    import cfb_sb3.posterior.row_draws as row_draws

    sampler = never_left_sampler("transition")
    model = sampler.sample()
    n_s = sampler.n_states
    vac_rows = np.repeat(sampler.bounds.vacuous, sampler.n_actions)  # type: ignore[arg-type]
    assert np.all(np.diff(model.indptr)[vac_rows] == n_s)  # drawn whole: every state
    assert sampler.bounds.contains(model)  # type: ignore[call-arg]
    monkeypatch.setattr(row_draws, "FULL_DRAW_MAX_ENTRIES", int(vac_rows.sum()) * n_s - 1)
    with pytest.raises(ValueError, match=rf"never left .* = {int(vac_rows.sum()) * n_s:,} entries"):
        sampler.sample()
    with pytest.raises(ValueError, match="FULL_DRAW_MAX_ENTRIES"):
        sampler.mean_model()
    env = PosteriorVecEnv(sampler, 4, obs_tables=np.eye(n_s, dtype=np.float32), max_steps=20, seed=0, lazy=True)
    env.reset()
    for a in np.random.default_rng(0).integers(0, 5, (50, 4)):
        env.step(a)  # lazily drawn worlds need no whole rows


def test_lazy_env_is_seeded_reproducibly_and_serves_fixed_models() -> None:
    sampler = sampler_for("transition", "manski", "exact")
    cmdp, _ = windy()
    obs = cmdp.obs_table

    def run(seed: int, reseed: bool = False) -> np.ndarray:
        env = PosteriorVecEnv(sampler, 4, obs_tables=obs, max_steps=20, seed=seed, lazy=True)
        if reseed:
            env.reset()
            for a in np.random.default_rng(9).integers(0, 5, (30, 4)):
                env.step(a)
            env.seed(seed)
        out = [env.reset()]
        for a in np.random.default_rng(0).integers(0, 5, (60, 4)):
            o, r, _, _ = env.step(a)
            out += [o, r[:, None]]
        return np.concatenate([np.ravel(x) for x in out])

    a = run(5)
    np.testing.assert_array_equal(a, run(5))
    np.testing.assert_array_equal(a, run(5, reseed=True))  # seed() + reset(): a fresh env's run
    assert not np.array_equal(a, run(6))

    # a fixed model (the naive model, the truth) steps exactly as its rows say
    naive = NaiveModel.from_statistics(exact_statistics(cmdp))
    truth = FixedModelSource(TabularModel.from_cmdp(cmdp))
    env = PosteriorVecEnv(
        [naive, truth], 32, obs_tables=[np.eye(cmdp.n_states, dtype=np.float32)] * 2, max_steps=5, lazy=True, seed=0
    )
    env.reset()
    counts = np.zeros((2, cmdp.n_states))
    state, action = 20, 3
    for _ in range(300):
        env.set_attr("state", state)
        env.set_attr("elapsed_steps", 0)
        env.step(np.full(32, action))
        np.add.at(counts, (env.tasks, np.array(env.get_attr("state"))), 1)
    for task, model in enumerate((naive, truth.model)):
        probs = model.transition[state, action]
        assert counts[task][probs == 0].sum() == 0
        keep = probs > 0
        if keep.sum() > 1:
            assert st.chisquare(counts[task][keep], probs[keep] / probs[keep].sum() * counts[task].sum()).pvalue > 1e-4
    assert env.models == [None] * 32


@pytest.mark.parametrize(("resample", "draws_after_5"), [("reset", 6), ("never", 1), (2, 3)])
def test_lazy_resample_modes_count_worlds(resample: str | int, draws_after_5: int) -> None:
    sampler = sampler_for("transition", "manski", "exact")
    env = PosteriorVecEnv(sampler, 3, obs_tables=windy()[0].obs_table, max_steps=1, resample=resample, seed=0, lazy=True)
    env.reset()
    for _ in range(5):
        env.step(np.zeros(3, dtype=int))
    assert env.get_attr("n_draws") == [draws_after_5] * 3


def test_lazy_needs_lazy_rows() -> None:
    class Plain:
        n_states, n_actions = 3, 2

        def sample(self) -> TabularModel:
            return TabularModel(np.full((3, 2, 3), 1 / 3), np.zeros((3, 2)), np.zeros(3, dtype=bool), np.full(3, 1 / 3))

    with pytest.raises(ValueError, match="lazy_rows"):
        PosteriorVecEnv(Plain(), 2, obs_tables=np.eye(3), max_steps=5, lazy=True)
    PosteriorVecEnv(Plain(), 2, obs_tables=np.eye(3), max_steps=5)  # the default draws whole worlds


def test_lazy_env_frees_the_rows_of_finished_worlds_beyond_its_budget(monkeypatch: pytest.MonkeyPatch) -> None:
    """With a store budget of a few rows per table the rows a finished world exposed are freed, not redrawn: the next
    world draws them again on its first visit, with the same law (two steps from one row per world, against the env
    that keeps whole tables)."""
    import cfb_sb3.tabular_envs.posterior_vec_env as vec_env

    sampler = sampler_for("transition", "manski", "exact")
    b = sampler.bounds
    n_s = b.n_states
    width = b.support.sum(-1)
    state, action = np.unravel_index(int(np.argmax(np.where(width >= 3, b.misaligned, -1.0))), width.shape)
    eye = np.eye(n_s, dtype=np.float32)
    kept = PosteriorVecEnv(sampler, 16, obs_tables=eye, max_steps=2, seed=3, lazy=True)
    monkeypatch.setattr(vec_env, "LAZY_EAGER_ENTRIES", 64)
    freeing = PosteriorVecEnv(sampler, 16, obs_tables=eye, max_steps=2, seed=4, lazy=True)
    assert freeing._keep_states < n_s <= kept._keep_states
    freeing._keep_states = 0  # no rows kept between worlds (each world here exposes one row: never above 1 per table)
    samples = [two_step_outcomes(env, int(state), int(action), 150) for env in (kept, freeing)]
    assert freeing._slot is not None
    assert freeing._n_live == int((freeing._slot > 0).sum())  # every live slot is mapped, once
    assert len(np.unique(freeing._slot[freeing._slot > 0])) == freeing._n_live
    assert freeing._n_live <= len(freeing._drawn) < kept._n_live  # at most a row per table; the kept env: whole tables
    assert contingency_pvalue(samples[0][:, :2], samples[1][:, :2]) > 1e-3
    assert contingency_pvalue(samples[0][:, [0, 2]], samples[1][:, [0, 2]]) > 1e-3
    for outcomes in samples:
        same = outcomes[:, 0] == outcomes[:, 1]
        p1 = np.bincount(outcomes[:, 0].astype(int), minlength=n_s) / len(same)
        assert same.mean() > (p1**2).sum() + 0.02  # one row per world: the two steps share it
        s1 = outcomes[:, 0].reshape(150, 16)
        across = (s1[:-1] == s1[1:]).mean()  # a copy's consecutive worlds: independent rows
        assert abs(across - (p1**2).sum()) < 4.5 * np.sqrt((p1**2).sum() / s1[1:].size), (across, (p1**2).sum())
