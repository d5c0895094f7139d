"""RecurrentPPO's LSTM pass over a minibatch in one call instead of one call per time step.

sb3-contrib's ``RecurrentActorCriticPolicy._process_sequence`` runs the LSTM once over a whole padded
sequence only when no episode starts inside the minibatch; otherwise it steps the LSTM one time step at a
time, resetting the state where an episode starts.  RecurrentPPO's rollout buffer cuts every minibatch
into sequences *at* episode starts, so a start can only be a sequence's first step, and a reset there is
the same as resetting the initial state before one whole-sequence call.  :func:`process_sequence` takes
that path; any other pattern of starts (or a single step, as in rollout collection) goes to
sb3-contrib's own code.

The maths is sb3-contrib's, the floating point is not quite: the forward pass gives the same bytes, but
backpropagation through one whole-sequence LSTM call sums the weight gradients over the time steps in
another order than the step-by-step loop does, so they differ in the last bit or two of float32
(``tests/test_rl2_sequence.py``).  A run with it is therefore reproducible only against runs with it.
That is why it is opt-in (``RL2(sequence_lstm=True)``, ``adapt(sequence_lstm=True)``, the ``sequence_lstm``
key of an experiment spec's ``rl2`` / ``rl2_adaptation`` method kwargs): grids run without it keep
reproducing byte for byte.  What it saves: see docs/costs.md ("Speed").

:func:`use_sequence_lstm` installs it on one policy object (the class, and hence every saved zip, stays
sb3-contrib's ``RecurrentActorCriticPolicy``).
"""

from __future__ import annotations

from typing import cast

import torch as th
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3.common.policies import BasePolicy
from torch import nn

__all__ = ["process_sequence", "use_sequence_lstm"]

_library_process_sequence = RecurrentActorCriticPolicy._process_sequence


def process_sequence(
    features: th.Tensor,
    lstm_states: tuple[th.Tensor, th.Tensor],
    episode_starts: th.Tensor,
    lstm: nn.LSTM,
) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
    """``RecurrentActorCriticPolicy._process_sequence`` with one LSTM call when starts are only at step 0.

    :param features: ``(n_seq * max_len, features_dim)`` batch, sequence-major as sb3-contrib lays it out.
    :param lstm_states: hidden and cell states ``(num_layers, n_seq, hidden)`` before each sequence.
    :param episode_starts: ``(n_seq * max_len,)`` 1.0 where an episode starts.
    :param lstm: the LSTM.
    :return: LSTM output ``(n_seq * max_len, hidden)`` and the final states.
    """
    n_seq = lstm_states[0].shape[1]
    starts = episode_starts.reshape((n_seq, -1)).swapaxes(0, 1)  # (max_len, n_seq)
    if starts.shape[0] < 2 or bool(th.any(starts[1:] != 0.0)):
        return cast(
            "tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]",
            _library_process_sequence(features, lstm_states, episode_starts, lstm),
        )
    sequence = features.reshape((n_seq, -1, lstm.input_size)).swapaxes(0, 1)
    keep = (1.0 - starts[0]).view(1, n_seq, 1)  # reset the states of the sequences that start an episode
    output, states = lstm(sequence, (keep * lstm_states[0], keep * lstm_states[1]))
    return th.flatten(output.transpose(0, 1), start_dim=0, end_dim=1), states


def use_sequence_lstm(policy: BasePolicy) -> RecurrentActorCriticPolicy:
    """Make ``policy`` run :func:`process_sequence` (an instance attribute; returns ``policy``).

    :raises TypeError: if ``policy`` is not an sb3-contrib recurrent policy.
    """
    if not isinstance(policy, RecurrentActorCriticPolicy):
        raise TypeError(f"expected a sb3-contrib RecurrentActorCriticPolicy, got {type(policy).__name__}")
    # sb3-contrib annotates the states as one tensor; they are the (hidden, cell) pair
    policy._process_sequence = process_sequence  # type: ignore[method-assign,assignment]
    return policy
