"""Pretrained PPO (paper Algorithm 2): PPO in the source worlds, causal (posterior draws) or naive (plug-in model)."""

from cfb_sb3.pretrained_ppo.algorithm import DRAWS, PretrainedPPO
from cfb_sb3.pretrained_ppo.pretrain import pretrain_ppo

__all__ = ["DRAWS", "PretrainedPPO", "pretrain_ppo"]
