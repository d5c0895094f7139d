"""cfb_sb3.rl2.sequence: RecurrentPPO's LSTM over a whole sequence gives sb3-contrib's maths.

The forward pass is byte-identical; the weight gradients differ in the last float32 bits (another
summation order over the time steps), which is why the path is opt-in.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3 import PPO
from torch import nn

import cfb_sb3  # noqa: F401  (registers the envs)
from cfb_sb3.common.adaptation import adapt
from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.rl2 import RL2, FixedModelSource
from cfb_sb3.rl2.sequence import process_sequence, use_sequence_lstm

library = RecurrentActorCriticPolicy._process_sequence


@pytest.fixture(autouse=True)
def _one_torch_thread():
    old = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(old)


def _batch(starts: np.ndarray, seed: int = 0) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor], th.Tensor, nn.LSTM]:
    """A sequence-major batch like RecurrentPPO's: ``starts`` is (n_seq, max_len)."""
    gen = th.Generator().manual_seed(seed)
    n_seq, max_len = starts.shape
    lstm = nn.LSTM(5, 8)
    with th.no_grad():
        for p in lstm.parameters():
            p.copy_(th.randn(p.shape, generator=gen) * 0.5)
    features = th.randn(n_seq * max_len, 5, generator=gen, requires_grad=True)
    states = (th.randn(1, n_seq, 8, generator=gen), th.randn(1, n_seq, 8, generator=gen))
    return features, states, th.as_tensor(starts.reshape(-1), dtype=th.float32), lstm


def _run(fn, features, states, starts, lstm) -> tuple[th.Tensor, th.Tensor, th.Tensor, list[th.Tensor]]:
    lstm.zero_grad()
    features.grad = None
    out, (h, c) = fn(features, states, starts, lstm)
    (out.square().sum() + h.sum() + c.sum()).backward()
    return out.detach(), h.detach(), c.detach(), [features.grad.clone()] + [p.grad.clone() for p in lstm.parameters()]


@pytest.mark.parametrize(
    "starts",
    [
        np.array([[1, 0, 0, 0], [0, 0, 0, 0], [1, 0, 0, 0]]),  # starts only at step 0: one LSTM call
        np.array([[0, 0, 0, 0, 0, 0]]),  # no start at all (sb3-contrib's own fast path)
        np.array([[1, 0, 1, 0], [0, 1, 0, 0]]),  # a start inside a sequence: sb3-contrib's loop
        np.array([[1], [0], [1]]),  # one step per sequence (rollout collection)
    ],
)
def test_outputs_are_the_library_bytes_and_gradients_its_values(starts):
    args = _batch(starts)
    ours, theirs = _run(process_sequence, *args), _run(library, *args)
    for a, b in zip(ours[:3], theirs[:3], strict=True):
        assert th.equal(a, b)  # output, final hidden and cell states
    for a, b in zip(ours[3], theirs[3], strict=True):
        assert th.allclose(a, b, rtol=1e-5, atol=1e-6)  # input and weight gradients


def test_starts_only_at_step_zero_take_one_lstm_call():
    features, states, starts, lstm = _batch(np.array([[1, 0, 0, 0], [0, 0, 0, 0]]))
    calls: list[int] = []
    lstm.register_forward_hook(lambda module, inputs, output: calls.append(inputs[0].shape[0]))
    with th.no_grad():
        process_sequence(features, states, starts, lstm)
        assert calls == [4]
        library(features, states, starts, lstm)
    assert calls == [4, 1, 1, 1, 1]  # sb3-contrib steps it


def test_a_reset_at_step_zero_ignores_the_stored_state():
    features, states, starts, lstm = _batch(np.array([[1, 0, 0], [1, 0, 0]]))
    zero = (th.zeros_like(states[0]), th.zeros_like(states[1]))
    with th.no_grad():
        assert th.equal(process_sequence(features, states, starts, lstm)[0], process_sequence(features, zero, starts, lstm)[0])


def _chain(p_end: float = 0.05) -> TabularModel:
    """Two alive states and a terminal one; long episodes (mean 1 / p_end steps), so minibatches hold long sequences."""
    T = np.zeros((3, 3, 3))
    T[0, :, :] = [0.0, 1.0 - p_end, p_end]
    T[1, :, :] = [1.0 - p_end, 0.0, p_end]
    T[2, :, 2] = 1.0
    R = 0.1 * np.arange(3)[None, :] + np.arange(3)[:, None]
    return TabularModel(T, R, np.array([False, False, True]), np.array([0.5, 0.5, 0.0]))


def test_rl2_training_with_it_matches_training_without_it():
    obs = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])

    def train(sequence_lstm: bool) -> list[th.Tensor]:
        source = FixedModelSource(_chain())
        rl2 = RL2([source], obs, episodes_per_trial=2, seed=3, n_epochs=2, batch_size=64, sequence_lstm=sequence_lstm)
        installed = rl2.model.policy.__dict__.get("_process_sequence") is process_sequence
        assert installed == sequence_lstm  # opt-in: the default keeps sb3-contrib's loop (and its bytes)
        rl2.learn(2)
        return [p.detach().clone() for p in rl2.model.policy.parameters()]

    before = RL2([FixedModelSource(_chain())], obs, episodes_per_trial=2, seed=3)
    start = [p.detach().clone() for p in before.model.policy.parameters()]
    fast, slow = train(True), train(False)
    assert max(float((a - b).abs().max()) for a, b in zip(slow, start, strict=True)) > 1e-3  # it trained
    assert all(th.allclose(a, b, rtol=1e-4, atol=1e-5) for a, b in zip(fast, slow, strict=True))


def test_adapt_and_rl2_check_the_flag():
    with pytest.raises(ValueError, match="sequence_lstm applies to algo='recurrent_ppo'"):
        adapt(None, "WindyPickUpKey-v0", 0, n_iterations=1, sequence_lstm=True)
    with pytest.raises(ValueError, match="sequence_lstm must be True or False, got 'yes'"):
        RL2([FixedModelSource(_chain())], np.eye(3)[:, :2], sequence_lstm="yes")


def test_use_sequence_lstm_rejects_a_feed_forward_policy():
    model = PPO("MlpPolicy", "CartPole-v1", device="cpu")
    with pytest.raises(TypeError, match="ActorCriticPolicy"):
        use_sequence_lstm(model.policy)


def test_an_experiment_spec_turns_it_on_for_meta_training_and_adaptation(tmp_path, monkeypatch):
    from cfb_sb3.experiments.runner import ExperimentRunner
    from cfb_sb3.experiments.spec import ExperimentSpec, load_spec
    from cfb_sb3.rl2 import sequence

    calls = {"sequences": 0}

    def counting(*args):
        calls["sequences"] += 1
        return process_sequence(*args)

    monkeypatch.setattr(sequence, "process_sequence", counting)
    fast = {"n_epochs": 1, "batch_size": 128, "sequence_lstm": True}
    spec = ExperimentSpec(
        name="tiny-sequence",
        env_id="WindyPickUpKey-v0",
        methods=("rl2",),
        target_tasks=(0,),
        seeds=(0,),
        meta_iterations=1,
        adaptation_iterations=1,
        n_demo_episodes=100,
        n_workers=1,
        method_kwargs={
            "rl2": fast,
            "rl2_adaptation": {"ppo_kwargs": {"n_epochs": 1, "batch_size": 128}, "sequence_lstm": True},
        },
    )
    ExperimentRunner(spec, tmp_path / "a", progress=False).run()
    assert (tmp_path / "a" / "runs" / "rl2__task0__seed0.csv").exists()
    # actor and critic LSTMs at every collection step: meta-training steps its 4 trial envs together (128
    # batched steps), adaptation its one env 512 times; either stage alone falls short of the sum
    assert calls["sequences"] >= 2 * (512 // 4 + 512), calls
    # Figs. 6a / 6b run their RL² rows with it; Fig. 1b's ran without it and keeps its bytes
    for name in ("go-to-door-fig", "go-to-goal-fig"):
        kwargs = load_spec(name).method_kwargs
        assert all(
            kwargs[m]["sequence_lstm"] is True for m in ("rl2", "causal_rl2", "rl2_adaptation", "causal_rl2_adaptation")
        )
    assert "sequence_lstm" not in load_spec("pick-up-key-fig").method_kwargs["rl2"]
