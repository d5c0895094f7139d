"""Algorithm 2 as written (``draw="task"``): a fresh world per task and update; ``draw="episode"`` as it was."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

from cfb_sb3 import PretrainedPPO as TopLevelPretrainedPPO
from cfb_sb3.common.adaptation import load_init
from cfb_sb3.common.policies import TABLE2_PPO_KWARGS, action_probabilities
from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.posterior.sources import build_sources
from cfb_sb3.pretrained_ppo import PretrainedPPO, pretrain_ppo

N_STATES, N_ACTIONS = 3, 2
#: small PPO settings for fast tests (the schedule, not the hyperparameters, is under test)
FAST: dict[str, Any] = dict(n_steps=32, batch_size=32, n_epochs=1)


class CountingSource:
    """A source whose ``sample(rng)`` counts its calls and returns a world that names itself in its reward.

    Every transition of draw ``k`` of task ``t`` pays ``1000 * t + k``, so the rewards of a rollout tell which
    worlds it was collected in.
    """

    n_actions = N_ACTIONS

    def __init__(self, task: int) -> None:
        self.task = task
        self.calls = 0

    def sample(self, rng: np.random.Generator | None = None) -> TabularModel:
        assert rng is not None  # Algorithm 2's draws come from the learner's seeded stream
        self.calls += 1
        T = np.zeros((N_STATES, N_ACTIONS, N_STATES))
        T[0, :, 1] = T[1, :, 2] = T[2, :, 2] = 1.0  # 0 -> 1 -> 2 (terminal): episodes of 2 steps
        reward = np.full((N_STATES, N_ACTIONS), 1000.0 * self.task + self.calls)
        return TabularModel(T, reward, np.array([False, False, True]), np.array([1.0, 0.0, 0.0]))


class RolloutRewards(BaseCallback):
    """The set of rewards seen in each rollout (one rollout per PPO update)."""

    def __init__(self) -> None:
        super().__init__()
        self.rollouts: list[set[float]] = []

    def _on_rollout_start(self) -> None:
        self.rollouts.append(set())

    def _on_step(self) -> bool:
        self.rollouts[-1].update(np.asarray(self.locals["rewards"]).tolist())
        return True


def _counting(n_tasks: int) -> tuple[list[CountingSource], list[np.ndarray]]:
    return [CountingSource(t) for t in range(n_tasks)], [np.eye(N_STATES, dtype=np.float32) + t for t in range(n_tasks)]


@pytest.mark.parametrize(("n_tasks", "n_envs"), [(3, 1), (2, 3)])
def test_an_iteration_is_one_update_per_task_each_in_one_fresh_world(n_tasks: int, n_envs: int) -> None:
    sources, tables = _counting(n_tasks)
    recorder = RolloutRewards()
    n_iterations = 4
    model = PretrainedPPO("MlpPolicy", sources, tables, n_envs=n_envs, seed=0, **FAST)
    assert model.learn(n_iterations, callback=recorder) is model
    # |B| = every source task: n_iterations · |B| updates, n_epochs gradient passes each, one draw per update
    assert len(recorder.rollouts) == n_iterations * n_tasks
    assert model._n_updates == n_iterations * n_tasks * FAST["n_epochs"]
    assert model.num_timesteps == n_iterations * n_tasks * FAST["n_steps"] * n_envs
    assert [s.calls for s in sources] == [n_iterations] * n_tasks
    worlds = []
    for rewards in recorder.rollouts:
        assert len(rewards) == 1  # the whole rollout (every copy) in exactly one world
        worlds.append(rewards.pop())
    assert len(set(worlds)) == len(worlds)  # each world fresh: no world serves two updates
    for it in range(n_iterations):  # every iteration's batch B visits every source task once
        tasks = sorted(int(w // 1000) for w in worlds[it * n_tasks : (it + 1) * n_tasks])
        assert tasks == list(range(n_tasks))


def test_a_batch_of_k_tasks_gives_k_updates_per_iteration() -> None:
    sources, tables = _counting(4)
    recorder = RolloutRewards()
    PretrainedPPO("MlpPolicy", sources, tables, meta_batch_size=2, seed=1, **FAST).learn(3, callback=recorder)
    assert len(recorder.rollouts) == 6
    assert sum(s.calls for s in sources) == 6
    assert all(len(r) == 1 for r in recorder.rollouts)


def test_draw_episode_mixes_worlds_within_an_update() -> None:
    """The earlier reading: a world per episode, so one update's rollout holds many worlds (and tasks)."""
    sources, tables = _counting(2)
    recorder = RolloutRewards()
    PretrainedPPO("MlpPolicy", sources, tables, draw="episode", seed=0, **FAST).learn(2, callback=recorder)
    assert len(recorder.rollouts) == 2  # one update per iteration
    assert all(len(r) > 2 for r in recorder.rollouts)


# pretrain_ppo(srcs, tables, n_iterations=2, seed=3, n_steps=128, n_envs=2, ppo_kwargs=dict(batch_size=64, n_epochs=2))
# at commit 0039b6d (the default then: a world per episode), Pick-Up-Key causal sources of 100 demonstrations,
# tasks [0, 1], seed 0: action probabilities of the policy in the first three states of task 1
OLD_DEFAULT_PROBABILITIES = [
    [0.20240649580955505, 0.19168269634246826, 0.2037927359342575, 0.19911323487758636, 0.20300480723381042],
    [0.2028658092021942, 0.1910286843776703, 0.2036619782447815, 0.19921782612800598, 0.20322565734386444],
    [0.20334091782569885, 0.1902208775281906, 0.20390278100967407, 0.19902744889259338, 0.20350797474384308],
]


def test_draw_episode_gives_exactly_what_the_old_default_gave() -> None:
    srcs, tables = build_sources("WindyPickUpKey-v0", variant="causal", n_episodes=100, seed=0, tasks=[0, 1])
    kwargs: dict[str, Any] = dict(n_iterations=2, seed=3, n_steps=128, n_envs=2, ppo_kwargs=dict(batch_size=64, n_epochs=2))
    old = pretrain_ppo(srcs, tables, draw="episode", **kwargs)
    assert isinstance(old, PretrainedPPO)
    assert old.num_timesteps == 2 * 128 * 2
    np.testing.assert_array_equal(action_probabilities(old, tables[1])[:3], np.array(OLD_DEFAULT_PROBABILITIES))
    new = pretrain_ppo(srcs, tables, **kwargs)
    assert isinstance(new, PretrainedPPO)  # the default is now Algorithm 2 as written: |B| = 2 updates each
    assert new.draw == "task" and new.num_timesteps == 2 * 2 * 128 * 2
    assert not np.array_equal(action_probabilities(new, tables[1])[:3], np.array(OLD_DEFAULT_PROBABILITIES))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(draw="per-task"), "'per-task'"),
        (dict(draw=None), "None"),
        (dict(draw="episode", meta_batch_size=2), "meta_batch_size=2"),
        (dict(meta_batch_size=0), "meta_batch_size"),
        (dict(resample="never"), "'never'"),
        (dict(lazy=True), "lazy"),
        (dict(task_weights=[0.5, 0.5]), r"task_weights=\[0.5, 0.5\]"),
    ],
)
def test_bad_schedule_arguments_are_named(kwargs: dict, message: str) -> None:
    sources, tables = _counting(2)
    with pytest.raises(ValueError, match=message):
        PretrainedPPO("MlpPolicy", sources, tables, **FAST, **kwargs)
    with pytest.raises(ValueError, match=message):
        pretrain_ppo(sources, tables, n_iterations=1, **kwargs)


def test_the_constructor_defaults_are_table_2s() -> None:
    sources, tables = _counting(1)
    model = PretrainedPPO("MlpPolicy", sources, tables)
    assert model.draw == "task" and model.meta_batch_size is None and model.max_steps == 512
    for key in ("n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "ent_coef", "vf_coef", "max_grad_norm"):
        assert getattr(model, key) == TABLE2_PPO_KWARGS[key], key
    assert model.learning_rate == TABLE2_PPO_KWARGS["learning_rate"]
    assert callable(model.clip_range) and model.clip_range(1.0) == TABLE2_PPO_KWARGS["clip_range"]
    assert model.policy_kwargs["net_arch"] == dict(pi=[32, 32, 32], vf=[32, 32, 32])
    assert TopLevelPretrainedPPO is PretrainedPPO


def test_save_load_round_trip_and_the_zip_loads_as_ppo(tmp_path) -> None:
    sources, tables = _counting(2)
    model = PretrainedPPO("MlpPolicy", sources, tables, seed=0, **FAST).learn(2)
    path = tmp_path / "pretrained.zip"
    model.save(path)
    want = action_probabilities(model, tables[0])
    loaded = PretrainedPPO.load(path)
    assert isinstance(loaded, PretrainedPPO) and loaded.draw == "task" and loaded.num_timesteps == model.num_timesteps
    np.testing.assert_array_equal(action_probabilities(loaded, tables[0]), want)
    as_ppo = PPO.load(path)  # what adaptation loads: a plain SB3 PPO
    np.testing.assert_array_equal(action_probabilities(as_ppo, tables[0]), want)
    state, _, name = load_init(str(path))
    assert name == "ActorCriticPolicy" and state is not None
    assert all(th.equal(state[k], v) for k, v in model.policy.state_dict().items())
    # continue training after load: the sources are not in the zip, so set them again
    with pytest.raises(ValueError, match="set_sources"):
        loaded.learn(1)
    loaded.set_sources(sources, tables)
    calls = [s.calls for s in sources]
    assert loaded.learn(1, reset_num_timesteps=False) is loaded
    assert [s.calls for s in sources] == [c + 1 for c in calls]
    assert loaded.num_timesteps == model.num_timesteps + 2 * FAST["n_steps"]
