"""Compatibility module: the dataset names under their old home.

The pieces live in modules of one purpose each: :mod:`cfb_sb3.data.schema` (columns, metadata,
validation), :mod:`cfb_sb3.data.dataset` (:class:`ObservationalDataset`, CSV and Minari I/O),
:mod:`cfb_sb3.data.demonstrations` (:func:`sample_demonstrations`, :func:`collect_with_env`) and
:mod:`cfb_sb3.data.cli` (``cfb demos``).  ``from cfb_sb3.data import ...`` keeps working.
"""

from __future__ import annotations

from cfb_sb3.data.dataset import ObservationalDataset
from cfb_sb3.data.schema import COLUMNS, CONFOUNDER_COLUMNS, DatasetMetadata
from cfb_sb3.data.demonstrations import collect_with_env, sample_demonstrations
from cfb_sb3.data.cli import add_cli_arguments, cli_help, run_cli

__all__ = [
    "COLUMNS",
    "CONFOUNDER_COLUMNS",
    "DatasetMetadata",
    "ObservationalDataset",
    "add_cli_arguments",
    "cli_help",
    "collect_with_env",
    "run_cli",
    "sample_demonstrations",
]
