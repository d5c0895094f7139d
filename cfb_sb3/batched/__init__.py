"""A batched on-policy engine: K independent SB3-PPO learners on tabular worlds, trained at once.

SB3's PPO spends nearly all of an adaptation iteration in Python overhead around tiny tensors.  Here the K
learners' networks are stacked in one tensor and evaluated as batched matmuls, the frozen policy of a rollout
is a table over the world's states, and the K worlds are stepped together in numpy; the update is SB3's
``PPO.train()`` per learner (to float32 rounding, tested to 1e-6 against SB3 itself).

Modules, bottom up: :mod:`~cfb_sb3.batched.policy` (stacked ``MlpPolicy``), :mod:`~cfb_sb3.batched.optim`
(per-learner Adam), :mod:`~cfb_sb3.batched.config` (PPO hyperparameters), :mod:`~cfb_sb3.batched.world`
(the worlds), :mod:`~cfb_sb3.batched.buffer` (rollout data, truncation bootstrap, GAE),
:mod:`~cfb_sb3.batched.rollout` (collection), :mod:`~cfb_sb3.batched.ppo` (the update),
:mod:`~cfb_sb3.batched.export` (SB3 zips), :mod:`~cfb_sb3.batched.adaptation` (:func:`adapt_batch`),
:mod:`~cfb_sb3.batched.benchmark` (speed against SB3).

RecurrentPPO (RL², sb3-contrib's semantics), bottom up: :mod:`~cfb_sb3.batched.lstm` (the LSTM recurrence with
sequence starts), :mod:`~cfb_sb3.batched.recurrent_policy` (stacked ``MlpLstmPolicy``),
:mod:`~cfb_sb3.batched.fused_optim` (one-pass Adam), :mod:`~cfb_sb3.batched.trial_world` (RL² trials),
:mod:`~cfb_sb3.batched.recurrent_buffer` (rollout data, sequence minibatches), :mod:`~cfb_sb3.batched.recurrent_rollout`
(collection), :mod:`~cfb_sb3.batched.recurrent_ppo` (the update), :mod:`~cfb_sb3.batched.recurrent_export`
(RecurrentPPO zips), :mod:`~cfb_sb3.batched.recurrent_adaptation` (:func:`adapt_rl2_batch`).

Meta-training, Algorithms 2 and 3 as written (a spec method's ``engine: batched``):
:mod:`~cfb_sb3.batched.pretraining` (:func:`pretrain_ppo_batch`), :mod:`~cfb_sb3.batched.rl2_meta_training`
(:func:`meta_train_rl2_batch`).
"""

from __future__ import annotations

from cfb_sb3.batched.adaptation import adapt_batch, hidden_layers
from cfb_sb3.batched.buffer import Rollout, bootstrap_truncated, gae
from cfb_sb3.batched.config import PPOConfig
from cfb_sb3.batched.export import export_ppo, to_sb3
from cfb_sb3.batched.optim import StackedAdam
from cfb_sb3.batched.policy import StackedActorCritic, sb3_initial_state
from cfb_sb3.batched.ppo import TrainStats, ppo_train
from cfb_sb3.batched.rollout import EpisodeLog, RolloutCollector
from cfb_sb3.batched.world import BatchedTabularWorld, StepResult

__all__ = [
    "BatchedTabularWorld",
    "EpisodeLog",
    "PPOConfig",
    "Rollout",
    "RolloutCollector",
    "StackedActorCritic",
    "StackedAdam",
    "StepResult",
    "TrainStats",
    "adapt_batch",
    "bootstrap_truncated",
    "export_ppo",
    "gae",
    "hidden_layers",
    "ppo_train",
    "sb3_initial_state",
    "to_sb3",
]

# ---------------------------------------------------------------------- RecurrentPPO (RL²), added below the PPO engine
from cfb_sb3.batched.fused_optim import FusedStackedAdam
from cfb_sb3.batched.pretraining import pretrain_ppo_batch
from cfb_sb3.batched.recurrent_adaptation import adapt_rl2_batch, recurrent_architecture
from cfb_sb3.batched.recurrent_buffer import RecurrentRollout
from cfb_sb3.batched.recurrent_export import export_recurrent_ppo, to_recurrent_ppo
from cfb_sb3.batched.recurrent_policy import StackedRecurrentActorCritic, recurrent_initial_state
from cfb_sb3.batched.recurrent_ppo import recurrent_ppo_train
from cfb_sb3.batched.recurrent_rollout import InnerEpisodeLog, TrialRolloutCollector
from cfb_sb3.batched.rl2_meta_training import meta_train_rl2_batch
from cfb_sb3.batched.trial_world import BatchedTrialWorld, TrialStep

__all__ += [
    "BatchedTrialWorld",
    "FusedStackedAdam",
    "InnerEpisodeLog",
    "RecurrentRollout",
    "StackedRecurrentActorCritic",
    "TrialRolloutCollector",
    "TrialStep",
    "adapt_rl2_batch",
    "export_recurrent_ppo",
    "meta_train_rl2_batch",
    "pretrain_ppo_batch",
    "recurrent_architecture",
    "recurrent_initial_state",
    "recurrent_ppo_train",
    "to_recurrent_ppo",
]
