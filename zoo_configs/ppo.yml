# PPO on the Windy MiniGrid worlds (rl-baselines3-zoo format).
# Paper appendix D, Table 2 (the adaptation learner): lr 3e-4, 512 frames per iteration, batch 128,
# clip 0.2, gamma 0.99, GAE lambda 0.95, entropy 1e-4, critic 1.0, Tanh MLP [32, 32, 32] per head.
#   python -m rl_zoo3.train --algo ppo --env WindyPickUpKey-v0 --gym-packages cfb_sb3 --conf-file zoo_configs/ppo.yml
WindyPickUpKey-v0: &windy-ppo
  n_envs: 1                     # the paper adapts in one environment
  n_timesteps: !!float 2048000  # 4,000 adaptation iterations x 512 frames
  policy: 'MlpPolicy'
  n_steps: 512                  # frames per iteration
  batch_size: 128
  n_epochs: 10                  # SB3's default (the paper does not state it)
  learning_rate: !!float 3e-4
  clip_range: 0.2
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: !!float 1e-4
  vf_coef: 1.0
  policy_kwargs: "dict(net_arch=dict(pi=[32, 32, 32], vf=[32, 32, 32]), activation_fn=nn.Tanh)"
  env_kwargs:                   # passed to gymnasium.make(env_id, **env_kwargs)
    task: 0                     # index into the domain's task list
    domain: target              # adaptation happens on target-domain tasks
    confounding: strong         # strong | weak
    max_steps: 512              # Table 2: environment max steps

WindyGoToDoor-v0:
  <<: *windy-ppo

WindyGoToGoal-v0:
  <<: *windy-ppo
