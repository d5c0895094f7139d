# RecurrentPPO (sb3-contrib) on the Windy MiniGrid worlds: the learner that adapts RL2 policies.
# Paper appendix D, Table 3: lr 3e-4, LSTM 64, Tanh MLP [32, 32], env max steps 128.
#   python -m rl_zoo3.train --algo ppo_lstm --env WindyPickUpKey-v0 --gym-packages cfb_sb3 --conf-file zoo_configs/ppo_lstm.yml
WindyPickUpKey-v0: &windy-ppo-lstm
  n_envs: 1
  n_timesteps: !!float 2048000  # 4,000 iterations x 512 frames
  policy: 'MlpLstmPolicy'
  n_steps: 512
  batch_size: 128
  n_epochs: 10
  learning_rate: !!float 3e-4
  clip_range: 0.2
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: !!float 1e-4
  vf_coef: 1.0
  policy_kwargs: "dict(net_arch=dict(pi=[32, 32], vf=[32, 32]), activation_fn=nn.Tanh, lstm_hidden_size=64)"
  env_kwargs:
    task: 0
    domain: target
    confounding: strong
    max_steps: 128              # Table 3: environment max steps

WindyGoToDoor-v0:
  <<: *windy-ppo-lstm

WindyGoToGoal-v0:
  <<: *windy-ppo-lstm
