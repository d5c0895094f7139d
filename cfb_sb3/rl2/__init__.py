"""RL² (paper Algorithm 3): RecurrentPPO over trials of several episodes in one sampled task model."""

from cfb_sb3.rl2.rl2 import RL2, InnerEpisodeCallback, evaluate_trials, make_rl2_vec_env, rl2_hyperparameters
from cfb_sb3.rl2.trial_env import FixedModelSource, RL2TrialEnv, make_rl2_adaptation_env

__all__ = [
    "RL2",
    "FixedModelSource",
    "InnerEpisodeCallback",
    "RL2TrialEnv",
    "evaluate_trials",
    "make_rl2_adaptation_env",
    "make_rl2_vec_env",
    "rl2_hyperparameters",
]
