"""The one place where the recurrent half of :mod:`cfb_sb3.batched` imports RL²'s modules by their path.

:mod:`cfb_sb3.batched._compat` does this for the PPO half; the RL² names live apart so that the PPO engine does
not import sb3-contrib.  ``_model_rows`` is :class:`~cfb_sb3.rl2.RL2TrialEnv`'s own table of sparse successor
rows: the batched trial world steps exactly those rows (:mod:`cfb_sb3.batched.trial_world`).
"""

from __future__ import annotations

from cfb_sb3.common.policies import TABLE3_POLICY_KWARGS, TABLE3_PPO_KWARGS
from cfb_sb3.core.cmdp import TabularModel
from cfb_sb3.rl2.trial_env import FixedModelSource, RL2TrialEnv, _model_rows, make_rl2_adaptation_env

__all__ = [
    "TABLE3_POLICY_KWARGS",
    "TABLE3_PPO_KWARGS",
    "FixedModelSource",
    "RL2TrialEnv",
    "TabularModel",
    "make_rl2_adaptation_env",
    "model_rows",
]

#: ``(succ, cdf, rew)`` padded sparse rows of a :class:`~cfb_sb3.core.cmdp.TabularModel` (``RL2TrialEnv``'s)
model_rows = _model_rows
