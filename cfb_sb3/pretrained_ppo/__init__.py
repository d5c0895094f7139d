"""Pretrained PPO (paper Algorithm 2): PPO in the source worlds, causal (posterior draws) or naive (plug-in model)."""

from cfb_sb3.pretrained_ppo.pretrain import pretrain_ppo

__all__ = ["pretrain_ppo"]
