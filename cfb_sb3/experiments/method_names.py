"""The names of the comparison's methods, below both the specs that name them and the registry that runs them.

:data:`METHOD_NAMES` is what a spec's ``methods:`` may list (validated in
:class:`~cfb_sb3.experiments.spec.ExperimentSpec`); :data:`cfb_sb3.experiments.methods.METHODS` maps each
to its meta-training and adaptation (a test checks that the two agree).
"""

from __future__ import annotations

__all__ = ["METHOD_NAMES"]

METHOD_NAMES: tuple[str, ...] = (
    "ppo",
    "pretrained_ppo",
    "causal_pretrained_ppo",
    "oracle_pretrained_ppo",
    "causal_mean_pretrained_ppo",
    "maml",
    "causal_maml",
    "oracle_maml",
    "rl2",
    "causal_rl2",
    "dpt",
    "causal_dpt",
    "oracle_dpt",
)
