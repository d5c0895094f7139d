"""The rl-zoo style YAML configs, shipped inside the package as ``cfb_sb3.zoo_configs``.

The folder is the repository's ``zoo_configs/``; setup.cfg maps it to this import name so that
``cfb train`` and ``cfb experiment`` find their default configs in a regular install too.
"""

from __future__ import annotations

from pathlib import Path

#: the folder holding ``ppo.yml``, ``maml.yml``, ``experiments.yml``, ...
CONFIG_DIR = Path(__file__).resolve().parent
