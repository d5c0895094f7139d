tiny-all:
  env_id: WindyPickUpKey-v0
  confounding: strong
  n_demo_episodes: 200
  bounds: manski
  reward_model: potential
  methods: [ppo, pretrained_ppo, causal_pretrained_ppo, oracle_pretrained_ppo, causal_mean_pretrained_ppo, maml, causal_maml, oracle_maml, rl2, causal_rl2, dpt, causal_dpt, oracle_dpt]
  target_tasks: [0]
  seeds: [0]
  meta_iterations: 2
  adaptation_iterations: 3
  n_workers: 1
  method_kwargs:
    maml: {n_iterations: 2, n_envs: 1}
    causal_maml: {n_iterations: 2, n_envs: 1}
    oracle_maml: {n_iterations: 2, n_envs: 1}
    rl2: {n_epochs: 2, batch_size: 128}
    causal_rl2: {n_epochs: 2, batch_size: 128}
    rl2_adaptation: {ppo_kwargs: {n_epochs: 2, batch_size: 128}}
    causal_rl2_adaptation: {ppo_kwargs: {n_epochs: 2, batch_size: 128}}
    dpt: {n_iterations: 5, batch_size: 8, context_len: 16, behaviour: mixed}
    causal_dpt: {n_iterations: 5, batch_size: 8, context_len: 16, behaviour: mixed}
    oracle_dpt: {n_iterations: 5, batch_size: 8, context_len: 16, behaviour: mixed}
