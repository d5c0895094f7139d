# Causal-RL2 / RL2 (paper Algorithm 3) on the Windy MiniGrid worlds, rl-baselines3-zoo format.
#   cfb train --algo rl2 --env WindyPickUpKey-v0 --conf-file zoo_configs/rl2.yml [--variant naive]
#
# Keys are cfb_sb3.rl2.RL2's constructor arguments, passed straight through; RL2 forwards the ones it
# does not name itself (learning_rate, batch_size, n_epochs, ...) to sb3-contrib's RecurrentPPO, so
# they are keyed as RecurrentPPO's arguments. Plus:
#   n_iterations    RL2.learn(n_iterations): meta-iterations (the zoo's n_timesteps; --n-iterations overrides)
#   policy          must be 'MlpLstmPolicy' (RL2 always builds RecurrentPPO("MlpLstmPolicy", ...))
#   policy_kwargs   a Python expression string, evaluated as the zoo does; merged into RL2's Table 3 defaults
#   variant         causal (posterior samples of the identified set) | naive (plug-in model); --variant overrides
#   sources         cfb_sb3.pretrained_ppo.pretrain.build_sources keyword arguments; `seed` is cfb train's --seed
# Not allowed here: obs_tables (built from `sources`), seed (--seed), success, n_steps (= frames_per_iteration / n_envs).
#
# Paper appendix D, Table 3 -> RL2 / RecurrentPPO arguments (as cfb_sb3.rl2.rl2_hyperparameters):
#   learning rate 3e-4, Adam          learning_rate: 3e-4
#   batch epochs 30                   n_epochs: 30 (passes over each 512-frame rollout)
#   LSTM 64                           policy_kwargs lstm_hidden_size=64
#   length of BPTT 32                 batch_size: 32 (RecurrentPPO's minibatch of 32 consecutive frames
#                                     is the truncated-BPTT window)
#   actor/value MLP [32, 32], Tanh    policy_kwargs net_arch, activation_fn (= cfb_sb3.common.policies.TABLE3_POLICY_KWARGS)
#   env max steps 128                 max_steps: 128 (inner episodes), and sources.max_steps: 128
#   meta-learning iterations 300      n_iterations: 300 (one rollout of frames_per_iteration = 512 frames each)
#   clip 0.2, gamma .99, lambda .95   clip_range, gamma, gae_lambda
#   entropy 1e-4, critic 1.0          ent_coef, vf_coef
# Cost: 30 epochs of 32-frame minibatches take 5-9 s per 512-frame iteration (measured, 1 torch thread).
default: &default
  n_iterations: 300             # Table 3: meta-learning iterations
  policy: 'MlpLstmPolicy'
  policy_kwargs: "dict(net_arch=dict(pi=[32, 32], vf=[32, 32]), activation_fn=nn.Tanh, lstm_hidden_size=64)"  # Table 3
  variant: causal               # causal | naive
  n_envs: 4                     # parallel trial envs (each rollout: 512 / 4 = 128 steps per env)
  frames_per_iteration: 512     # frames per rollout over all envs
  episodes_per_trial: 2         # inner episodes per trial (hidden state kept across them)
  max_steps: 128                # Table 3: env max steps (inner episode limit)
  task_weights: null            # source task probabilities (null: uniform)
  learning_rate: !!float 3e-4   # Table 3: learning rate (Adam)
  batch_size: 32                # Table 3: BPTT length 32
  n_epochs: 30                  # Table 3: batch epochs
  gamma: 0.99                   # Table 3: discount
  gae_lambda: 0.95              # Table 3: GAE lambda
  clip_range: 0.2               # Table 3: clip ratio
  ent_coef: !!float 1e-4        # Table 3: entropy coefficient
  vf_coef: 1.0                  # Table 3: critic coefficient
  sources: &sources             # cfb_sb3.pretrained_ppo.pretrain.build_sources(env_id, variant=..., seed=--seed, **sources)
    n_episodes: 2000            # demonstrations per source task
    confounding: strong         # strong | weak (appendix C: the env's wind level)
    bounds: manski              # manski (Eqs. 5-8) | weak (Eqs. 13-14, needs alpha and beta)
    alpha: 0.0                  # weak-confounding constant alpha (bounds: weak)
    beta: 0.0                   # weak-confounding constant beta (bounds: weak)
    reward_model: potential     # potential (unseen landings from the fitted potential) | transition | manski (Eqs. 7-8)
    known_terminal: true        # terminal cells known from the map
    tasks: null                 # source task indices (null: all four)
    max_steps: 128              # Table 3: the demonstrations' episode limit, as the inner episodes'

WindyPickUpKey-v0:
  <<: *default

WindyGoToDoor-v0:
  <<: *default

WindyGoToGoal-v0:
  <<: *default
