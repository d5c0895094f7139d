"""Registry-driven checks of every Windy MiniGrid env: API, seeding, pickling, the tabular twin."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cfb_sb3  # noqa: F401  (registers the envs)
from windy_minigrid import ENV_IDS, WINDS, WindyTask

ALL_IDS = sorted(ENV_IDS)


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_check_env(env_id: str) -> None:
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.action_space == gym.spaces.Discrete(5)
    assert env.observation_space.dtype == np.float32


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_observation_space_is_shared_by_all_tasks(env_id: str) -> None:
    spaces = {gym.make(env_id, domain=d, task=i).observation_space.shape for d in ("source", "target") for i in range(4)}
    assert len(spaces) == 1


def _rollout(env: gym.Env, seed: int, n: int = 200) -> list:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs.tobytes()]
    for _ in range(n):
        obs, r, term, trunc, _ = env.step(int(rng.integers(5)))
        out.append((obs.tobytes(), r, term, trunc))
        if term or trunc:
            obs, _ = env.reset()
    return out


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_same_seed_same_trajectory(env_id: str) -> None:
    a = _rollout(gym.make(env_id), seed=3)
    b = _rollout(gym.make(env_id), seed=3)
    c = _rollout(gym.make(env_id), seed=4)
    assert a == b
    assert a != c


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_pickle_roundtrip(env_id: str) -> None:
    env = gym.make(env_id)
    env.reset(seed=1)
    env.step(3)
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(20):
        o1 = env.step(3)
        o2 = clone.step(3)
        assert np.array_equal(o1[0], o2[0]) and o1[1:4] == o2[1:4]


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_wind_only_in_info_when_asked(env_id: str) -> None:
    env = gym.make(env_id)
    env.reset(seed=0)
    _, _, _, _, info = env.step(3)
    assert "wind" not in info
    env = gym.make(env_id, wind_in_info=True)
    env.reset(seed=0)
    _, _, _, _, info = env.step(3)
    assert info["wind"] in range(len(WINDS))


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_observation_hides_target_identity(env_id: str) -> None:
    """Tasks that differ only in the target colour emit identical observations."""
    base = gym.make(env_id).unwrapped
    t0 = base.task
    other = next(c for c, _ in t0.keys if c != t0.target)
    twin = WindyTask(t0.keys, other, t0.doors, t0.goal)
    env2 = gym.make(env_id, task=twin)
    o1, _ = base.reset(seed=0)
    o2, _ = env2.reset(seed=0)
    assert np.array_equal(o1, o2)


@pytest.mark.parametrize("env_id", ALL_IDS)
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"task": 99}, "99"),
        ({"domain": "moon"}, "moon"),
        ({"confounding": "medium"}, "medium"),
        ({"max_steps": 0}, "max_steps"),
        ({"max_steps": 2.5}, "max_steps"),
        ({"passage_cost": 0.5}, "passage_cost"),
        ({"passage_cost": "5"}, "passage_cost"),
        ({"passage_cost": float("nan")}, "passage_cost"),
    ],
)
def test_bad_arguments_raise(env_id: str, kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        gym.make(env_id, **kwargs)


def test_bad_palette_colour_raises() -> None:
    env = gym.make("WindyPickUpKey-v0").unwrapped
    task = WindyTask((("yellow", (8, 4)), ("red", (9, 4)), ("green", (10, 4)), ("blue", (11, 4))), "yellow")
    with pytest.raises(ValueError, match="yellow"):
        env.set_task(task)
    with pytest.raises(ValueError, match="magenta"):
        WindyTask((("magenta", (8, 4)),), "magenta")


def test_target_domain_uses_the_wider_palette() -> None:
    env = gym.make("WindyPickUpKey-v0", domain="target").unwrapped
    colours = {c for t in env.tasks for c, _ in t.keys}
    assert colours & {"yellow", "grey"}
    env.reset(seed=0)
    sampled = env.sample_tasks(20)
    assert len(sampled) == 20 and len(set(sampled)) > 1
    env.set_task(sampled[0])
    assert env.task == sampled[0]


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_obs_table_and_state_index_match_the_env(env_id: str) -> None:
    """Visit every reachable state: the env's observation equals ``obs_table[state_index()]``."""
    env = gym.make(env_id).unwrapped
    cmdp = env.to_cmdp(with_demonstrator=False)
    labels = cmdp.state_labels
    env.reset(seed=0)
    for i, (x, y, phase) in enumerate(labels):
        env.agent_pos, env.phase = (x, y), phase
        assert env.state_index() == i
        assert np.array_equal(env.observation((x, y), phase), cmdp.obs_table[i])
    # and along real trajectories
    obs, info = env.reset(seed=1)
    rng = np.random.default_rng(1)
    for _ in range(300):
        assert np.array_equal(obs, cmdp.obs_table[info["state_index"]])
        obs, _, term, trunc, info = env.step(int(rng.integers(5)))
        if term or trunc:
            obs, info = env.reset()


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_next_state_frequencies_match_T(env_id: str) -> None:
    """From a passage state and the start state, MiniGrid's successor frequencies match ``T``."""
    env = gym.make(env_id).unwrapped
    cmdp = env.to_cmdp(with_demonstrator=False)
    T, R = cmdp.interventional()
    labels = cmdp.state_labels
    passage = int(np.flatnonzero(cmdp.passage)[0])
    start = int(np.argmax(cmdp.initial))
    env.reset(seed=5)
    n = 4000
    for s in (start, passage):
        for a in (0, 3):
            counts = np.zeros(cmdp.n_states)
            rewards = 0.0
            for _ in range(n):
                env.agent_pos, env.phase = labels[s][:2], labels[s][2]
                env.step_count = 0
                _, r, _, _, info = env.step(a)
                counts[info["state_index"]] += 1
                rewards += r
            freq = counts / n
            # 5 standard errors per entry, plus a floor
            tol = 5 * np.sqrt(T[s, a] * (1 - T[s, a]) / n) + 1e-3
            assert np.all(np.abs(freq - T[s, a]) <= tol), (s, a, freq[T[s, a] > 0], T[s, a][T[s, a] > 0])
            assert abs(rewards / n - R[s, a]) < 0.05


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_reward_range_and_support(env_id: str) -> None:
    env = gym.make(env_id).unwrapped
    assert env.reward_range == (-1.0, 1.0)
    cmdp = env.to_cmdp(with_demonstrator=False)
    assert cmdp.reward_fn.min() >= -1 and cmdp.reward_fn.max() <= 1
    T, _ = cmdp.interventional()
    support = env.successor_support()
    assert support.shape == T.shape and support.dtype == bool
    assert np.all(support[T > 0])  # the geometric support covers the truth
    assert np.all(support.sum(-1) <= 5)  # at most one successor per wind
    stay = 4
    alive = ~cmdp.terminal
    assert np.all(support[alive, stay].sum(-1) == 1)  # staying ignores the wind


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_render_rgb_array(env_id: str) -> None:
    env = gym.make(env_id, render_mode="rgb_array", show_wind=True, tile_size=8)
    env.reset(seed=0)
    img = env.render()
    w, h = env.unwrapped.width, env.unwrapped.height
    assert img.shape == (h * 8, w * 8, 3) and img.dtype == np.uint8
    plain = gym.make(env_id, render_mode="rgb_array", tile_size=8)
    plain.reset(seed=0)
    assert not np.array_equal(img, plain.render())  # the wind shading is visible


def test_physics_of_the_wind() -> None:
    """Along: two cells; against: none; across: diagonal; stay ignores the wind (Example 1)."""
    env = gym.make("WindyPickUpKey-v0").unwrapped
    east, _south, west, north, none = range(5)
    up, _down, _left, right, stay = range(5)
    p = (2, 2)
    assert env.physics(p, 0, right, east) == ((4, 2), 0)
    assert env.physics(p, 0, right, west) == ((2, 2), 0)
    assert env.physics(p, 0, right, north) == ((3, 1), 0)
    assert env.physics(p, 0, right, none) == ((3, 2), 0)
    assert env.physics(p, 0, stay, north) == ((2, 2), 0)
    # walls block: from (1, 1) moving up is blocked whatever the wind
    assert env.physics((1, 1), 0, up, none) == ((1, 1), 0)
    # in a passage, a northern gust while moving east lands in lava
    assert env.physics((4, 4), 0, right, north) == ((5, 3), 0)
    assert env.is_terminal((5, 3), 0)


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_see_mode_demonstrator_acts_on_the_wind(env_id: str) -> None:
    env = gym.make(env_id, wind_in_info=True).unwrapped
    env.reset(seed=0)
    steps, done = 0, False
    while not done and steps < 600:
        _, action, _, term, trunc, info = env.see()
        assert action in range(5) and info["wind"] in range(5)
        done = term or trunc
        steps += 1
    assert done


def test_see_mode_actions_depend_on_the_wind() -> None:
    """In a passage the bold demonstrator holds its cell when a gust blows across (it stays, or steps
    against the wind), and moves on otherwise: its action reads the confounder."""
    env = gym.make("WindyPickUpKey-v0", wind_in_info=True).unwrapped
    env.reset(seed=0)
    cmdp = env.to_cmdp()
    cell = (5, 6)
    passage = next(i for i, (x, y, ph) in enumerate(cmdp.state_labels) if (x, y) == cell and ph == 0)
    held: dict[int, list[bool]] = {w: [] for w in range(5)}
    for _ in range(600):
        env.reset()
        env._demo_type = 0  # the bold, wind-sensing type
        env.agent_pos, env.phase = cell, 0
        _, _, _, _, _, info = env.see()
        held[info["wind"]].append(info["state_index"] == passage)
    south, north, none = 1, 3, 4
    across = np.mean(held[south] + held[north])
    calm = np.mean(held[none])
    print(f"P(hold the cell | gust across) = {across:.2f}, P(hold the cell | no wind) = {calm:.2f}")
    assert across > 0.9 and calm < 0.1


def test_passage_cost_sets_the_shaping_potential() -> None:
    """``passage_cost`` 1 is the plain path length; the default 5 makes passage cells dearer (shaping ablation)."""
    plain = gym.make("WindyPickUpKey-v0", passage_cost=1).unwrapped
    default = gym.make("WindyPickUpKey-v0").unwrapped
    dear = gym.make("WindyPickUpKey-v0", passage_cost=2.5).unwrapped
    target = plain._phase_target(0)
    passage = sorted(plain.layout.passages)[0]
    for env in (plain, default, dear):
        assert env._distance(target, 0) == 0
    # a passage cell next to its neighbours: entering it costs passage_cost cells
    d1, d5, d25 = (env._bfs_distances(0) for env in (plain, default, dear))
    assert all(d1[c] <= d25[c] <= d5[c] for c in d1)
    assert d1[passage] < d5[passage]
    # plain path length: neighbouring reachable cells differ by exactly one step
    for (x, y), d in d1.items():
        for n in ((x + 1, y), (x, y + 1)):
            if n in d1:
                assert abs(d1[n] - d) <= 1
    assert default.passage_cost == 5.0
    # the compiled twin follows the env's kwarg
    from cfb_sb3.windy.tasks import compile_task

    r1 = compile_task("WindyPickUpKey-v0", 0, domain="source", passage_cost=1).reward_fn
    r5 = compile_task("WindyPickUpKey-v0", 0, domain="source").reward_fn
    assert not np.allclose(r1, r5)
