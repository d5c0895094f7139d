"""The Windy MiniGrid tasks' exact tabular twins (:mod:`~cfb_sb3.windy.twin`), cached per process.

:mod:`~cfb_sb3.windy.tasks` holds the cache.
"""
