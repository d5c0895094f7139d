"""The one place where :mod:`cfb_sb3.batched` imports existing modules by their path.

Everything else in this package imports the tabular core through the stable top-level API
(``from cfb_sb3 import compile_task``).  Names the top level does not export are re-exported here, so
that moving a module (``cfb_sb3/curves.py`` -> ``cfb_sb3/common/curves.py``) needs one edit.
"""

from __future__ import annotations

from cfb_sb3.common.adaptation import default_method_label, load_init
from cfb_sb3.common.curves import CURVE_COLUMNS, check_positive
from cfb_sb3.common.policies import TABLE2_POLICY_KWARGS, TABLE2_PPO_KWARGS

__all__ = [
    "CURVE_COLUMNS",
    "TABLE2_POLICY_KWARGS",
    "TABLE2_PPO_KWARGS",
    "check_positive",
    "default_method_label",
    "load_init",
]
