"""The tabular core: exact CMDPs and models (:mod:`~cfb_sb3.core.cmdp`), sparse models, model sources, array helpers.

Everything else is built on it; it imports nothing else from ``cfb_sb3``.
"""
