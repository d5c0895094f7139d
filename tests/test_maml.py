"""Causal-MAML (Algorithm 1): the stochastic meta-gradient against the exact one, training, save/load, PPO hand-off."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

from cfb_sb3.core.cmdp import TabularModel, evaluate_policy, evaluate_policy_torch
from cfb_sb3.core.sources import FixedModelSource
from cfb_sb3.maml import MAML, default_policy_kwargs
from cfb_sb3.maml.rollout import TabularSampler, collect_episodes, collect_segments

S, X, H, GAMMA = 3, 2, 4, 0.9


@pytest.fixture(autouse=True)
def _one_thread():
    # tiny tensors: thread hand-offs dominate on a busy machine
    n = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(n)


def random_model(seed: int = 0, n_states: int = S, n_actions: int = X, terminal: bool = False) -> TabularModel:
    rng = np.random.default_rng(seed)
    T = rng.dirichlet(np.ones(n_states) * 0.5, size=(n_states, n_actions))
    R = rng.uniform(-1, 1, (n_states, n_actions))
    term = np.zeros(n_states, dtype=bool)
    if terminal:
        term[-1] = True
        T[-1] = 0.0
        T[-1, :, -1] = 1.0
        R[-1] = 0.0
    init = rng.dirichlet(np.ones(n_states))
    init[term] = 0.0
    return TabularModel(T, R, term, init / init.sum())


def _grads(y, xs, **kw):
    gs = th.autograd.grad(y, xs, allow_unused=True, **kw)
    return [th.zeros_like(x) if g is None else g for x, g in zip(xs, gs, strict=True)]


def exact_meta_gradients(maml: MAML, model: TabularModel, obs: np.ndarray, alpha: float):
    """Exact ∇F(θ) for F(θ) = J(θ + α∇J(θ)) (Eq. 2) and the exact first-order ∇J(θ + α∇J(θ)), flat."""
    params = list(maml.policy.parameters())
    names = [f"policy.{n}" for n, _ in maml.policy.named_parameters()]
    T, R, init = (th.as_tensor(a, dtype=th.float64) for a in (model.transition, model.reward, model.initial))
    obs_t = th.as_tensor(obs)

    def J(ps):
        logits, _ = maml._forward(dict(zip(names, ps, strict=True)), obs_t)
        return evaluate_policy_torch(th.softmax(logits.double(), -1), T, R, init, H, GAMMA)

    g = _grads(J(params), params, create_graph=True)
    full = _grads(J([p + alpha * gi for p, gi in zip(params, g, strict=True)]), params)
    first = _grads(J([p + alpha * gi.detach() for p, gi in zip(params, g, strict=True)]), params)
    return th.cat([x.reshape(-1) for x in full]), th.cat([x.reshape(-1) for x in first])


def test_meta_gradient_matches_exact_and_beats_first_order():
    """Eqs. (9)-(11): the averaged second-order estimator matches autograd through the exact J(θ)."""
    alpha, n_episodes, n_batches = 3.0, 2000, 100
    model, obs = random_model(0), np.eye(S, dtype=np.float32)
    maml = MAML(
        "MlpPolicy",
        [model],
        [obs],
        max_steps=H,
        frames_per_batch=n_episodes * H,
        estimator="reinforce",
        inner_lr=alpha,
        gamma=GAMMA,
        ent_coef=0.0,
        policy_kwargs={"net_arch": []},  # a linear softmax on one-hot states: a tabular softmax
        seed=1,
    )
    exact, exact_first = exact_meta_gradients(maml, model, obs, alpha)
    fo_gap = float((exact_first - exact).norm() / exact.norm())
    assert fo_gap >= 0.2, f"α={alpha} too small to separate first from second order (gap {fo_gap:.3f})"

    second = th.stack([maml.meta_gradient([model]).double() for _ in range(n_batches)]).mean(0)
    first = th.stack([maml.meta_gradient([model], first_order=True).double() for _ in range(n_batches)]).mean(0)
    err2 = float((second - exact).norm() / exact.norm())
    err1 = float((first - exact).norm() / exact.norm())
    print(f"first-order exact gap {fo_gap:.3f}; estimator rel. error: second order {err2:.4f}, first order {err1:.4f}")
    assert err2 <= 0.05
    assert err1 >= 3 * err2


def test_episode_rollouts_are_unbiased_for_J():
    """The mean discounted return of collected episodes is the exact J of the acting policy."""
    model = random_model(3, n_states=4, terminal=True)
    rng = np.random.default_rng(0)
    probs = rng.dirichlet(np.ones(X), size=4)
    batch = collect_episodes(TabularSampler(model, rng), probs, 20000, H)
    disc = GAMMA**batch.step
    returns = (disc * batch.rewards * batch.valid).sum(1)
    exact = evaluate_policy(probs, model.transition, model.reward, model.initial, H, GAMMA)
    assert abs(returns.mean() - exact) < 4 * returns.std() / np.sqrt(len(returns))
    assert not batch.valid[batch.states == 3].any()  # no decision in the terminal state


def test_segments_reset_and_truncate():
    model = random_model(1, n_states=4, terminal=True)
    batch = collect_segments(TabularSampler(model, np.random.default_rng(0)), np.full((4, X), 0.5), 8, 50, max_steps=5)
    assert batch.states.shape == (8, 50) and batch.n_frames == 400
    assert batch.step.max() == 4 and (batch.step[batch.truncated] == 4).all()
    assert not np.isin(batch.states, [3]).any()  # episodes never act in the terminal state
    ends = batch.terminated | batch.truncated
    assert len(batch.episode_returns) == ends.sum()


class _TabularEnv(gym.Env):
    """Minimal Gymnasium env over a TabularModel (for handing the policy to PPO)."""

    def __init__(self, model: TabularModel, obs: np.ndarray, max_steps: int = 20) -> None:
        self.model, self.obs_table, self.max_steps = model, obs, max_steps
        self.observation_space = gym.spaces.Box(0.0, 1.0, (obs.shape[1],), np.float32)
        self.action_space = gym.spaces.Discrete(model.n_actions)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s, self.t = int(self.np_random.choice(self.model.n_states, p=self.model.initial)), 0
        return self.obs_table[self.s], {}

    def step(self, action):
        r = float(self.model.reward[self.s, action])
        self.s = int(self.np_random.choice(self.model.n_states, p=self.model.transition[self.s, action]))
        self.t += 1
        return self.obs_table[self.s], r, bool(self.model.terminal[self.s]), self.t >= self.max_steps, {}


class _Recorder(BaseCallback):
    def __init__(self, stop_after: int | None = None) -> None:
        super().__init__()
        self.calls, self.keys, self.stop_after = 0, set(), stop_after

    def _on_step(self) -> bool:
        self.calls += 1
        self.keys |= set(self.model.logger.name_to_value)
        return self.stop_after is None or self.calls < self.stop_after


@pytest.mark.parametrize("estimator", ["gae", "reinforce"])
def test_learn_save_load_and_ppo_handoff(tmp_path, estimator):
    n_states = 6
    models = [random_model(k, n_states=n_states, n_actions=3, terminal=True) for k in range(3)]
    obs = np.eye(n_states, dtype=np.float32)
    maml = MAML(
        "MlpPolicy",
        [FixedModelSource(models[0]), models[1], models[2]],
        [obs] * 3,
        max_steps=16,
        frames_per_batch=64,
        meta_batch_size=2,
        n_envs=4,
        estimator=estimator,
        inner_lr=0.1,
        outer_lr=1e-3,
        seed=0,
    )
    before = {k: v.clone() for k, v in maml.policy.state_dict().items()}
    rec = _Recorder()
    assert maml.learn(3, callback=rec) is maml
    assert rec.calls == 3 and maml.num_timesteps > 0
    assert {"meta/surrogate", "meta/value_loss", "meta/grad_norm", "meta/inner_grad_norm"} <= rec.keys
    assert any(not th.equal(before[k], v) for k, v in maml.policy.state_dict().items())
    stopper = _Recorder(stop_after=2)
    maml.learn(5, callback=stopper)
    assert stopper.calls == 2

    path = tmp_path / "maml.zip"
    maml.save(path)
    loaded = MAML.load(path)
    for k, v in maml.policy.state_dict().items():
        assert th.equal(v, loaded.policy.state_dict()[k]), k
    opt_a, opt_b = maml.policy.optimizer.state_dict(), loaded.policy.optimizer.state_dict()
    assert all(th.equal(opt_a["state"][i]["exp_avg"], opt_b["state"][i]["exp_avg"]) for i in opt_a["state"])
    assert loaded.estimator == estimator and loaded.tasks is None
    with pytest.raises(ValueError, match="set_tasks"):
        loaded.learn(1)
    loaded.set_tasks(models, [obs] * 3)
    loaded.learn(1)

    ppo = PPO("MlpPolicy", _TabularEnv(models[0], obs), policy_kwargs=default_policy_kwargs(), n_steps=64, seed=0)
    assert type(ppo.policy) is type(maml.policy)
    maml.load_into_ppo(ppo)
    obs_t = th.as_tensor(obs)
    with th.no_grad():
        p_maml = maml.policy.get_distribution(obs_t).distribution.probs
        p_ppo = ppo.policy.get_distribution(obs_t).distribution.probs
    assert th.equal(p_maml, p_ppo)
    ppo.learn(64)  # trains on from the meta-initialisation


def test_rejects_bad_arguments():
    model, obs = random_model(0), np.eye(S, dtype=np.float32)
    with pytest.raises(ValueError, match="estimator"):
        MAML("MlpPolicy", [model], [obs], estimator="ppo")
    with pytest.raises(ValueError, match="obs_table"):
        MAML("MlpPolicy", [model, model], [obs])
    with pytest.raises(ValueError, match="complete episodes"):
        MAML("MlpPolicy", [model], [obs], estimator="reinforce", max_steps=512, frames_per_batch=256)
    maml = MAML("MlpPolicy", [model], [np.eye(4, dtype=np.float32)], max_steps=4, frames_per_batch=16)
    with pytest.raises(ValueError, match="states"):
        maml.meta_gradient([model])
