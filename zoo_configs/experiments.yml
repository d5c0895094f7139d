# Experiment specs for `cfb experiment NAME` (keys are ExperimentSpec fields).
# The defaults are sized for ~10 minutes on 2 cores; the `-paper` entries use the paper's scale
# (appendix D: 300 meta-iterations, 4,000 adaptation iterations x 512 frames, 5 target tasks).
default: &default
  confounding: strong          # strong | weak (appendix C ablation)
  n_demo_episodes: 2000        # demonstrations per source task
  bounds: manski               # the causal variants' identified set: manski (Eqs. 5-8) | weak (Eqs. 13-14, needs alpha, beta)
  reward_model: potential      # potential (unseen landings from the potential fit) | transition | manski (Eqs. 7-8)
  methods: [ppo, pretrained_ppo, causal_pretrained_ppo, oracle_pretrained_ppo, maml, causal_maml, oracle_maml,
            rl2, causal_rl2]
  target_tasks: [0, 1, 2]      # indices into the target domain's task list
  seeds: [0]
  meta_iterations: 100         # meta-training iterations (Tables 1-3: 300)
  adaptation_iterations: 100   # PPO adaptation iterations of 512 frames (Tables 1-3: 4,000)
  n_workers: 2                 # parallel processes
  method_kwargs:               # per-method constructor overrides (n_iterations overrides meta_iterations)
    # Table 1's 300 meta-iterations; one rollout row of 512 frames, so episodes reach Table 1's 512 steps
    maml: {n_iterations: 300, n_envs: 1}
    causal_maml: {n_iterations: 300, n_envs: 1}
    oracle_maml: {n_iterations: 300, n_envs: 1}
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

# Weak confounding (appendix C): the weak worlds (passages .9 calm) with the weak-confounding bounds
# (Eqs. 13-14).  alpha, beta: the smallest constants under which Eqs. 13-14 hold for the true weak
# worlds and the default demonstrator, computed exactly by
# cfb_sb3.identification.bounds.weak_confounding_constants over the 12 source tasks: transitions need
# alpha 0.863, beta 0.903, rewards alpha 0.974 (Go-To-Goal task 1); rounded up.
pick-up-key-weak: &weak
  <<: *default
  env_id: WindyPickUpKey-v0
  confounding: weak
  bounds: weak
  alpha: 0.98
  beta: 0.91

go-to-door-weak:
  <<: *weak
  env_id: WindyGoToDoor-v0

go-to-goal-weak:
  <<: *weak
  env_id: WindyGoToGoal-v0

# the first round's worlds, for the record: unseen landing rewards uniform in [a, b] (Eqs. 7-8 for "manski")
pick-up-key-transition-rewards:
  <<: *default
  env_id: WindyPickUpKey-v0
  reward_model: transition

pick-up-key-manski-rewards:
  <<: *default
  env_id: WindyPickUpKey-v0
  reward_model: manski

# The paper's protocol (issue "The paper's protocol, run and judged"): appendix D's scale (5 target tasks x 3 seeds,
# 300 meta-iterations, 4,000 adaptation iterations of 512 frames), Tables 1-3, at the paper's shaping (the plain
# path length: passage_cost 1, which points through the passages), the PPO adaptation runs on the batched engine
# (cfb_sb3.batched: SB3's PPO maths to 1e-7, a grid's runs of one method at once).  RL² at Table 3 (30 epochs x
# batch 32) until the batched RecurrentPPO lands adapts on SB3 (~5-9 s per iteration: --dry-run prices it).
pick-up-key-paper: &paper
  <<: *default
  env_id: WindyPickUpKey-v0
  methods: [ppo, pretrained_ppo, causal_pretrained_ppo, oracle_pretrained_ppo, causal_mean_pretrained_ppo, maml,
            causal_maml, oracle_maml, rl2, causal_rl2, dpt, causal_dpt, oracle_dpt]
  target_tasks: [0, 1, 2, 3, 4]
  seeds: [0, 1, 2]
  meta_iterations: 300
  adaptation_iterations: 4000
  passage_cost: 1
  engine: batched
  n_workers: 1
  method_kwargs:               # Tables 1-3 throughout (MAML: one 512-frame row, episodes of 512 steps)
    maml: {n_envs: 1}
    causal_maml: {n_envs: 1}
    oracle_maml: {n_envs: 1}
    # Algorithm 2 as written on the batched engine (cfb_sb3.batched.pretraining: SB3's PPO maths, its own random
    # streams; results/algorithm2-init-study-batched compares its exact init values with the SB3 path's)
    pretrained_ppo: &batched_meta {engine: batched}
    causal_pretrained_ppo: *batched_meta
    oracle_pretrained_ppo: *batched_meta
    causal_mean_pretrained_ppo: *batched_meta
    # Table 3's RecurrentPPO with its LSTM over each minibatch sequence in one call (cfb_sb3.rl2.sequence:
    # the same maths, 2.8x less CPU per iteration at 30 epochs x batch 32)
    rl2: {sequence_lstm: true}
    causal_rl2: {sequence_lstm: true}
    rl2_adaptation: {sequence_lstm: true}
    causal_rl2_adaptation: {sequence_lstm: true}
    dpt: &paper_dpt {n_iterations: 2000, batch_size: 64, context_len: 128, behaviour: mixed}
    causal_dpt: *paper_dpt
    oracle_dpt: *paper_dpt

go-to-door-paper:
  <<: *paper
  env_id: WindyGoToDoor-v0

go-to-goal-paper:
  <<: *paper
  env_id: WindyGoToGoal-v0

# the same scale at the -fig grids' shaping (a windy passage cell counts as 5 cells), to join the new grids to the old
pick-up-key-paper-passage-cost-5:
  <<: *paper
  passage_cost: 5

# The shaping ablation: the env's shaping potential counts a windy passage cell as `passage_cost`
# cells (default 5, which points along the calm corridor; 1 is the plain path length, which points
# through the passages).  Pretrained PPO (naive, causal, oracle) and PPO from scratch at Table 2's 300
# meta-iterations, 5 target tasks x 2 seeds, 300 adaptation iterations: how much does the reward's own
# hint decide the outcome?
pick-up-key-passage-cost-1: &shaping
  <<: *default
  env_id: WindyPickUpKey-v0
  passage_cost: 1
  methods: [ppo, pretrained_ppo, causal_pretrained_ppo, oracle_pretrained_ppo]
  target_tasks: [0, 1, 2, 3, 4]
  seeds: [0, 1]
  meta_iterations: 300
  adaptation_iterations: 300

pick-up-key-passage-cost-2:
  <<: *shaping
  passage_cost: 2

pick-up-key-passage-cost-5:
  <<: *shaping
  passage_cost: 5

# The paper's figures at n = 10 runs per method (5 target tasks x 2 seeds) and 300 adaptation
# iterations (issue "The paper's figures"): Fig. 1b (Pick-Up-Key), Fig. 6a (Go-To-Door), Fig. 6b
# (Go-To-Goal).  Pretrained PPO: Table 2 (300 iterations); MAML: Table 1 with one 512-frame row and
# 3,000 meta-iterations, the outer budget results/maml-outer-budget shows to matter (Table 1's 300:
# the -fig-table1 spec); RL2: the cheaper 2 epochs x batch 128 of the default (Table 3's 30 x 32
# costs ~10x; README).  A grid spans sessions: the runner resumes, and the grid's extent (--methods,
# --tasks, --seeds) may differ between sessions.
pick-up-key-fig: &fig
  <<: *default
  env_id: WindyPickUpKey-v0
  # the paper's nine methods and the three oracles' ceilings, plus the ablation causal_mean_pretrained_ppo
  # (PPO in the posterior mean model; results/pretrain-ablation)
  methods: [ppo, pretrained_ppo, causal_pretrained_ppo, oracle_pretrained_ppo, causal_mean_pretrained_ppo, maml,
            causal_maml, oracle_maml, rl2, causal_rl2]
  target_tasks: [0, 1, 2, 3, 4]
  seeds: [0, 1]
  meta_iterations: 300
  adaptation_iterations: 300
  method_kwargs: &fig_kwargs
    maml: {n_iterations: 3000, n_envs: 1}
    causal_maml: {n_iterations: 3000, n_envs: 1}
    oracle_maml: {n_iterations: 3000, n_envs: 1}
    rl2: {n_epochs: 2, batch_size: 128}
    causal_rl2: {n_epochs: 2, batch_size: 128}
    rl2_adaptation: {ppo_kwargs: {n_epochs: 2, batch_size: 128}}
    causal_rl2_adaptation: {ppo_kwargs: {n_epochs: 2, batch_size: 128}}

# Fig. 1b's MAML rows in Table 1's own configuration (300 meta-iterations), beside the -fig ones
pick-up-key-fig-table1:
  <<: *fig
  methods: [ppo, maml, causal_maml, oracle_maml]
  method_kwargs:
    maml: {n_iterations: 300, n_envs: 1}
    causal_maml: {n_iterations: 300, n_envs: 1}
    oracle_maml: {n_iterations: 300, n_envs: 1}

# The -fig grids' RL² rows in Table 3's own configuration (30 epochs x batch 32, meta-training and adaptation),
# beside the -fig ones (2 x 128), with sequence_lstm (the same maths, about 3x cheaper at these settings); the
# adaptation runs on the batched engine (RecurrentPPO's maths to 1e-6; results/engine-equivalence), the RL²
# meta-training on SB3.  `cfb experiment <name> --dry-run` prices each.
pick-up-key-fig-table3: &fig_table3
  <<: *fig
  methods: [ppo, rl2, causal_rl2]
  engine: batched
  method_kwargs:
    rl2: {sequence_lstm: true}
    causal_rl2: {sequence_lstm: true}
    rl2_adaptation: {sequence_lstm: true}
    causal_rl2_adaptation: {sequence_lstm: true}

go-to-door-fig-table3:
  <<: *fig_table3
  env_id: WindyGoToDoor-v0

go-to-goal-fig-table3:
  <<: *fig_table3
  env_id: WindyGoToGoal-v0

# Issue 27's comparison of identified sets: Causal-MAML and causal pretrained PPO with the known-mechanism
# bounds (s' = f(s, x, u), the wind's law identified) beside the same methods with Manski's, and the oracles,
# n = 10 at the -fig budget on the batched engine.  The two grids share tasks and seeds, so their runs pair by
# (task, seed).  Declared, not run yet: `--dry-run` prices them.
pick-up-key-mechanism-fig:
  <<: *fig
  methods: [causal_pretrained_ppo, causal_maml]   # PPO and the oracles do not use the bounds: see the Manski grid
  bounds: mechanism
  engine: batched
  method_kwargs: &bounds_kwargs   # pretrained PPO's Algorithm 2 on the batched engine too, as in the -paper specs
    <<: *fig_kwargs
    causal_pretrained_ppo: {engine: batched}
    oracle_pretrained_ppo: {engine: batched}

pick-up-key-manski-fig:
  <<: *fig
  methods: [ppo, causal_pretrained_ppo, oracle_pretrained_ppo, causal_maml, oracle_maml]
  engine: batched
  method_kwargs: *bounds_kwargs

# Figs. 6a / 6b: the RL² rows run RecurrentPPO's LSTM over each minibatch sequence in one call
# (sequence_lstm, cfb_sb3.rl2.sequence: about 2x faster training, the same maths, other float rounding of
# the gradients).  Pick-Up-Key's RL² rows ran without it and keep reproducing byte for byte.
go-to-door-fig:
  <<: *fig
  env_id: WindyGoToDoor-v0
  method_kwargs: &fig_kwargs_sequence
    <<: *fig_kwargs
    rl2: {n_epochs: 2, batch_size: 128, sequence_lstm: true}
    causal_rl2: {n_epochs: 2, batch_size: 128, sequence_lstm: true}
    rl2_adaptation: {ppo_kwargs: {n_epochs: 2, batch_size: 128}, sequence_lstm: true}
    causal_rl2_adaptation: {ppo_kwargs: {n_epochs: 2, batch_size: 128}, sequence_lstm: true}

go-to-goal-fig:
  <<: *fig
  env_id: WindyGoToGoal-v0
  method_kwargs: *fig_kwargs_sequence

# The entropy ablation (not a paper figure; results/README Round 12): Round 11 found that causal
# pretrained PPO's slow start (many early iterations at the 512-step limit) goes with a low-entropy
# meta-policy.  The test: Algorithm 2's pretraining with a 100x entropy bonus (ent_coef 1e-2 instead of
# Table 2's 1e-4; adaptation unchanged), on Go-To-Goal (the largest early gap to the oracle), compared
# run for run with go-to-goal-fig's causal_pretrained_ppo (bench/curve_stats.py --against).  One
# setting, declared before the run.
go-to-goal-entropy-ablation:
  <<: *fig
  env_id: WindyGoToGoal-v0
  methods: [causal_pretrained_ppo]
  method_kwargs:
    causal_pretrained_ppo: {ppo_kwargs: {ent_coef: 0.01}}

# The naive twin of the entropy ablation (results/README Round 13): the same 100x entropy bonus in
# Algorithm 2's pretraining of *naive* pretrained PPO, compared run for run with go-to-goal-fig's
# pretrained_ppo.  It asks whether the ablation's gain belongs to the causal worlds or to any
# pretraining with more entropy.  Declared before the run.
go-to-goal-entropy-ablation-naive:
  <<: *fig
  env_id: WindyGoToGoal-v0
  methods: [pretrained_ppo]
  method_kwargs:
    pretrained_ppo: {ppo_kwargs: {ent_coef: 0.01}}

# ... and its oracle twin: the same bonus for oracle pretrained PPO (pretrained in the true source
# worlds), against go-to-goal-fig's oracle_pretrained_ppo, so that "the bonus brings the causal learner to
# the oracle" compares equal settings.  Declared before the run.
go-to-goal-entropy-ablation-oracle:
  <<: *fig
  env_id: WindyGoToGoal-v0
  methods: [oracle_pretrained_ppo]
  method_kwargs:
    oracle_pretrained_ppo: {ppo_kwargs: {ent_coef: 0.01}}

# The entropy ablation on the other two families (results/README Round 13), causal and naive with the same
# bonus, against the -fig grids' Table 2 rows run for run.  Declared after Go-To-Goal's result and before
# these runs: does the bonus's gain (and the wider causal - naive gap) carry over?
go-to-door-entropy-ablation: &entropy_ablation
  <<: *fig
  env_id: WindyGoToDoor-v0
  methods: [pretrained_ppo, causal_pretrained_ppo]
  method_kwargs:
    pretrained_ppo: {ppo_kwargs: {ent_coef: 0.01}}
    causal_pretrained_ppo: {ppo_kwargs: {ent_coef: 0.01}}

pick-up-key-entropy-ablation:
  <<: *entropy_ablation
  env_id: WindyPickUpKey-v0

# Fig. 8 (appendix C): weak confounding with the weak-confounding bounds (Eqs. 13-14) at the figures'
# scale: MAML vs Causal-MAML (the paper's Fig. 8; 3,000 meta-iterations as in the -fig specs, so that
# the gap compares with the strong-confounding one) and naive vs causal pretrained PPO (Table 2, 300
# iterations), with PPO from scratch and the oracle for scale, 5 target tasks x 2 seeds, 300
# adaptation iterations.
pick-up-key-weak-fig: &weak_fig
  <<: *weak
  env_id: WindyPickUpKey-v0
  methods: [ppo, pretrained_ppo, causal_pretrained_ppo, oracle_pretrained_ppo, maml, causal_maml]
  method_kwargs: *fig_kwargs
  target_tasks: [0, 1, 2, 3, 4]
  seeds: [0, 1]
  meta_iterations: 300
  adaptation_iterations: 300

go-to-door-weak-fig:
  <<: *weak_fig
  env_id: WindyGoToDoor-v0

go-to-goal-weak-fig:
  <<: *weak_fig
  env_id: WindyGoToGoal-v0

# Fig. 7 j-l: DPT (pretrained in the naive model of the confounded data), Causal-DPT (in posterior
# draws) and Oracle-DPT (in the true source worlds: the ceiling), with PPO from scratch for scale;
# 5 target tasks x 2 seeds.  The pretraining setting is the one bench/dpt_tuning.md chose on
# Oracle-DPT's accuracy on the target tasks' true optimal actions (2,000 steps of batch 64, contexts of
# 128 transitions, "mixed" behaviour), the same for the three variants.  DPT adapts in context only:
# an adaptation iteration is 512 frames of deployment in the target task with the agent's own most
# recent 128 transitions as the context and no weight update (cfb_sb3.dpt.dpt_adapt), so 300 of them
# are 153,600 frames of a policy that can improve only while its first 128 transitions fill the context.
pick-up-key-dpt-fig: &dpt_fig
  <<: *default
  env_id: WindyPickUpKey-v0
  methods: [ppo, dpt, causal_dpt, oracle_dpt]
  target_tasks: [0, 1, 2, 3, 4]
  seeds: [0, 1]
  meta_iterations: 300
  adaptation_iterations: 300
  method_kwargs:
    dpt: &dpt_setting {n_iterations: 2000, batch_size: 64, context_len: 128, behaviour: mixed}
    causal_dpt: *dpt_setting
    oracle_dpt: *dpt_setting

go-to-door-dpt-fig:
  <<: *dpt_fig
  env_id: WindyGoToDoor-v0

go-to-goal-dpt-fig:
  <<: *dpt_fig
  env_id: WindyGoToGoal-v0
