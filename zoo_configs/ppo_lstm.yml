# RecurrentPPO (sb3-contrib) on the Windy MiniGrid worlds: the learner that adapts RL2 policies.
# Paper appendix D, Table 3: lr 3e-4, batch epochs 30, LSTM 64, BPTT length 32, Tanh MLP [32, 32],
# env max steps 128; read as cfb_sb3.rl2.rl2_hyperparameters and cfb_sb3.common.policies.TABLE3_PPO_KWARGS do
# (batch_size 32 = the BPTT window of RecurrentPPO's minibatches, n_epochs 30).
# Cost: 30 epochs of 32-frame minibatches take 5-9 s per 512-frame iteration (measured, 1 torch thread),
# so the paper's 4,000 iterations are 6-10 hours per run.  Run the zoo with OMP_NUM_THREADS=1: with
# torch's default thread count one iteration took ~90 s on a busy 2-core machine.
#   python -m rl_zoo3.train --algo ppo_lstm --env WindyPickUpKey-v0 --gym-packages cfb_sb3 --conf-file zoo_configs/ppo_lstm.yml
WindyPickUpKey-v0: &windy-ppo-lstm
  n_envs: 1
  n_timesteps: !!float 2048000  # 4,000 iterations x 512 frames
  policy: 'MlpLstmPolicy'
  n_steps: 512
  batch_size: 32                # Table 3: length of BPTT 32 (minibatch of 32 consecutive frames)
  n_epochs: 30                  # Table 3: batch epochs 30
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
