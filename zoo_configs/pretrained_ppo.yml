# Causal-pretrained-PPO / pretrained PPO (paper Algorithm 2) on the Windy MiniGrid worlds, rl-zoo format.
#   cfb train --algo pretrained_ppo --env WindyPickUpKey-v0 --conf-file zoo_configs/pretrained_ppo.yml
#
# Keys are cfb_sb3.pretrained_ppo.pretrain.pretrain_ppo's arguments, passed straight through (`ppo_kwargs` is its
# dict of SB3 PPO constructor arguments, keyed as PPO's), plus:
#   policy          must be 'MlpPolicy' (pretrain_ppo always builds PPO("MlpPolicy", ...))
#   policy_kwargs   a Python expression string, evaluated as the zoo does (`nn` is torch.nn)
#   variant         causal (posterior samples of the identified set) | naive (plug-in model); --variant overrides
#   sources         cfb_sb3.pretrained_ppo.pretrain.build_sources keyword arguments; `seed` is cfb train's --seed
# `n_iterations` (the zoo's n_timesteps) is pretrain_ppo's own argument; --n-iterations overrides it.
# Not allowed here: obs_tables (built from `sources`), seed (--seed), callback, return_curve, success.
#
# Paper appendix D, Table 2 -> pretrain_ppo arguments:
#   learning rate 3e-4, Adam          ppo_kwargs.learning_rate (SB3's optimizer is Adam)
#   frames per batch 512              n_steps: 512 with n_envs: 1 (frames per PPO iteration)
#   batch size 128                    ppo_kwargs.batch_size: 128 (PPO minibatch)
#   meta-learning iterations 300      n_iterations: 300
#   env max steps 512                 max_steps: 512
#   Tanh, actor/value MLP [32]*3      policy_kwargs (= cfb_sb3.common.policies.TABLE2_POLICY_KWARGS)
#   clip 0.2, gamma 0.99, lambda 0.95 ppo_kwargs.clip_range, .gamma, .gae_lambda
#   entropy 1e-4, critic 1.0          ppo_kwargs.ent_coef, .vf_coef
#   (not in the paper: n_epochs 10 and max_grad_norm 0.5 are SB3's defaults, as TABLE2_PPO_KWARGS)
default: &default
  n_iterations: 300             # Table 2: meta-learning iterations (PPO iterations of n_steps * n_envs frames)
  policy: 'MlpPolicy'
  policy_kwargs: "dict(net_arch=dict(pi=[32, 32, 32], vf=[32, 32, 32]), activation_fn=nn.Tanh)"  # Table 2
  variant: causal               # causal | naive
  n_steps: 512                  # Table 2: frames per batch (per copy)
  n_envs: 1                     # parallel copies, each with its own drawn model
  max_steps: 512                # Table 2: env max steps in the drawn models
  resample: reset               # redraw a task and model at every episode (Algorithm 2) | never | every k resets
  task_weights: null            # source task probabilities (null: uniform)
  ppo_kwargs:                   # stable_baselines3.PPO constructor arguments
    learning_rate: !!float 3e-4 # Table 2: learning rate (Adam)
    batch_size: 128             # Table 2: batch size (minibatch)
    n_epochs: 10                # SB3's default (the paper does not state it)
    gamma: 0.99                 # Table 2: discount
    gae_lambda: 0.95            # Table 2: GAE lambda
    clip_range: 0.2             # Table 2: clip ratio
    ent_coef: !!float 1e-4      # Table 2: entropy coefficient
    vf_coef: 1.0                # Table 2: critic coefficient
    max_grad_norm: 0.5          # SB3's default (the paper does not state it)
  sources: &sources             # cfb_sb3.pretrained_ppo.pretrain.build_sources(env_id, variant=..., seed=--seed, **sources)
    n_episodes: 2000            # demonstrations per source task
    confounding: strong         # strong | weak (appendix C: the env's wind level)
    bounds: manski              # manski (Eqs. 5-8) | weak (Eqs. 13-14, needs alpha and beta)
    alpha: 0.0                  # weak-confounding constant alpha (bounds: weak)
    beta: 0.0                   # weak-confounding constant beta (bounds: weak)
    reward_model: potential     # potential (unseen landings from the fitted potential) | transition | manski (Eqs. 7-8)
    known_terminal: true        # terminal cells known from the map
    tasks: null                 # source task indices (null: all four)
    max_steps: null             # demonstrations' episode limit (null: the env's, 512)

WindyPickUpKey-v0:
  <<: *default

WindyGoToDoor-v0:
  <<: *default

WindyGoToGoal-v0:
  <<: *default
