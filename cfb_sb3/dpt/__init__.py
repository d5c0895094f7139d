"""Decision-Pretrained Transformer (Lee et al., 2023): Causal-DPT and DPT of paper Fig. 7 (j–l)."""

from cfb_sb3.dpt.dpt import DPT, ContextSampler, dpt_accuracy, dpt_adapt, optimal_action_sets, pretrain_dpt

__all__ = ["DPT", "ContextSampler", "dpt_accuracy", "dpt_adapt", "optimal_action_sets", "pretrain_dpt"]
