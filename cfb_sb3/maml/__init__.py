"""Causal-MAML (Algorithm 1) for Stable-Baselines3 policies over tabular task models."""

from cfb_sb3.maml.maml import MAML, FixedModelSource, default_policy_kwargs

__all__ = ["MAML", "FixedModelSource", "default_policy_kwargs"]
