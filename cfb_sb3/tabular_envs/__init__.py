"""Gymnasium and SB3 environments over tabular models, stepped in numpy.

:class:`~cfb_sb3.tabular_envs.posterior_env.PosteriorCMDPEnv` (one env, a posterior draw per episode) and the
vectorised :class:`~cfb_sb3.tabular_envs.tabular_vec_env.TabularVecEnv` / ``PosteriorVecEnv``.
"""
