# Experiment specs for `cfb experiment NAME` (keys are ExperimentSpec fields).
# The defaults are sized for ~10 minutes on 2 cores; the `-paper` entries use the paper's scale
# (appendix D: 300 meta-iterations, 4,000 adaptation iterations x 512 frames, 5 target tasks).
default: &default
  confounding: strong          # strong | weak (appendix C ablation)
  n_demo_episodes: 2000        # demonstrations per source task
  methods: [ppo, pretrained_ppo, causal_pretrained_ppo, maml, causal_maml, rl2, causal_rl2]
  target_tasks: [0, 1, 2]      # indices into the target domain's task list
  seeds: [0]
  meta_iterations: 100         # meta-training iterations (Tables 1-3: 300)
  adaptation_iterations: 100   # PPO adaptation iterations of 512 frames (Tables 1-3: 4,000)
  n_workers: 2                 # parallel processes
  method_kwargs:               # per-method constructor overrides (n_iterations overrides meta_iterations)
    maml: {n_iterations: 300}          # a MAML iteration is cheap: Table 1's 300
    causal_maml: {n_iterations: 300}
    # RecurrentPPO with Table 3's 30 epochs x batch 32 costs ~5-9 s per 512 frames here; the
    # minutes-sized job uses 2 epochs x batch 128 (~0.7 s); the -paper entries use Table 3
    rl2: {n_epochs: 2, batch_size: 128}
    causal_rl2: {n_epochs: 2, batch_size: 128}
    rl2_adaptation: {ppo_kwargs: {n_epochs: 2, batch_size: 128}}
    causal_rl2_adaptation: {ppo_kwargs: {n_epochs: 2, batch_size: 128}}

pick-up-key:
  <<: *default
  env_id: WindyPickUpKey-v0

go-to-door:
  <<: *default
  env_id: WindyGoToDoor-v0

go-to-goal:
  <<: *default
  env_id: WindyGoToGoal-v0

pick-up-key-weak:
  <<: *default
  env_id: WindyPickUpKey-v0
  confounding: weak

pick-up-key-paper: &paper
  <<: *default
  env_id: WindyPickUpKey-v0
  target_tasks: [0, 1, 2, 3, 4]
  seeds: [0, 1, 2]
  meta_iterations: 300
  adaptation_iterations: 4000
  method_kwargs: {}            # Tables 1-3 throughout

go-to-door-paper:
  <<: *paper
  env_id: WindyGoToDoor-v0

go-to-goal-paper:
  <<: *paper
  env_id: WindyGoToGoal-v0
