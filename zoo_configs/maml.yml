# Causal-MAML / MAML (paper Algorithm 1) on the Windy MiniGrid worlds, rl-baselines3-zoo format.
#   cfb train --algo maml --env WindyPickUpKey-v0 --conf-file zoo_configs/maml.yml [--variant naive]
#
# Keys are cfb_sb3.maml.MAML's constructor arguments, passed straight through, plus:
#   n_iterations    MAML.learn(n_iterations): meta-iterations (the zoo's n_timesteps; --n-iterations overrides)
#   policy          MAML's `policy` argument ('MlpPolicy' = SB3's ActorCriticPolicy)
#   policy_kwargs   a Python expression string, evaluated as the zoo does (`nn` is torch.nn;
#                   `get_policy_kwargs('two_headed')` gives the main text's two-headed MLP)
#   variant         causal (posterior samples of the identified set) | naive (plug-in model); --variant overrides
#   sources         cfb_sb3.pretrained_ppo.pretrain.build_sources keyword arguments (the tasks MAML meta-learns on);
#                   `seed` is cfb train's --seed
# Not allowed here: tasks, obs_tables (built from `sources`), seed (--seed), env/observation_space/action_space.
#
# Paper appendix D, Table 1 -> MAML arguments:
#   outer learning rate 3e-4, Adam    outer_lr: 3e-4        (Eq. 10, Adam)
#   inner learning rate 1e-4, SGD     inner_lr: 1e-4        (Eq. 9, one SGD step)
#   frames per batch 512              frames_per_batch: 512 (each of D_exp,in and D_exp,out, per task)
#   batch size 128                    n_envs: 4             MAML takes one full-batch gradient step per batch
#                                                           (no minibatches), so 128 is read as the length of
#                                                           a rollout row: 4 parallel rows x 128 frames = 512
#   meta-learning iterations 300      n_iterations: 300
#   env max steps 512                 max_steps: 512
#   Tanh, actor/value MLP [32]*3      policy_kwargs (= cfb_sb3.common.policies.TABLE1_POLICY_KWARGS)
#   gamma 0.99, GAE lambda 0.95       gamma, gae_lambda
#   entropy 1e-4, critic 1.0          ent_coef, vf_coef
#   (adaptation iterations 4,000 belong to the adaptation run: zoo_configs/ppo.yml)
default: &default
  n_iterations: 300             # Table 1: meta-learning iterations
  policy: 'MlpPolicy'
  policy_kwargs: "dict(net_arch=dict(pi=[32, 32, 32], vf=[32, 32, 32]), activation_fn=nn.Tanh)"  # Table 1
  variant: causal               # causal | naive
  outer_lr: !!float 3e-4        # Table 1: outer learning rate (Adam), beta of Eq. (10)
  inner_lr: !!float 1e-4        # Table 1: inner learning rate (SGD), alpha of Eq. (9)
  frames_per_batch: 512         # Table 1: frames per batch (D_exp,in and D_exp,out each)
  n_envs: 4                     # Table 1's batch size 128 = 512 / 4 frames per rollout row (see above)
  meta_batch_size: 4            # tasks per meta-iteration: all four source tasks
  max_steps: 512                # Table 1: env max steps (episode time limit)
  estimator: gae                # gae (truncated batches, value baseline) | reinforce (exact Eqs. 9-11)
  first_order: false            # true drops the Hessian of Eq. (10) (first-order MAML)
  gamma: 0.99                   # Table 1: discount
  gae_lambda: 0.95              # Table 1: GAE lambda
  ent_coef: !!float 1e-4        # Table 1: entropy coefficient
  vf_coef: 1.0                  # Table 1: critic coefficient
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
