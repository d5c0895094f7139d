"""Pieces every algorithm shares: the paper's network and PPO settings, learning curves, exact evaluation of SB3
policies on tabular worlds, and adaptation (:func:`~cfb_sb3.common.adaptation.adapt`).
"""
