"""``cfb bench``: throughput of the envs, the posterior and SB3 PPO, as ratios measured in one run."""
