# Measured cost of one iteration of each method, read by `cfb experiment NAME --dry-run`
# (cfb_sb3/experiments/costs.py).  Written by bench/measure_costs.py; rerun it to refresh.
# One row per method and setting: meta_kwargs = method_kwargs[<method>] without n_iterations,
# adapt_kwargs = method_kwargs[<method>_adaptation], as the specs of zoo_configs/experiments.yml set them.
# CPU seconds of one job (one torch thread): *_setup_s once per job, *_iteration_s per iteration (adaptation:
# per iteration of conditions.n_steps frames; medians of the repeats); *_wall_iteration_s: the wall-clock time
# of an iteration under the load recorded in conditions.
conditions:
  measured: 2026-12-15T10:28:04+0000
  command: python bench/measure_costs.py --note 'two background experiments (bench/maml_sweep.py, one busy process each) kept
    both cores loaded; this bench was a third process'
  seconds: 1313.0
  env_id: WindyPickUpKey-v0
  n_steps: 512
  n_demo_episodes: 2000
  budget_s: 4.0
  repeats: 3
  load_average_at_each_pass: [4.52, 4.45, 6.06]
  cpus: 2
  torch_threads: 1
  load_average_before: [4.48, 4.44, 4.02]
  load_average_after: [6.02, 5.98, 5.29]
  note: two background experiments (bench/maml_sweep.py, one busy process each) kept both cores loaded; this bench was a third
    process
  machine: x86_64, Linux 6.18.44-fc-v1782
  versions: {python: 3.11.7, torch: 2.13.0+cpu, stable-baselines3: 2.9.2, sb3-contrib: 2.9.2, numpy: 2.4.6, cfb-sb3: 0.1.0}
  speed_probe:
    cpu_s: 0.36
    workload: one SB3 PPO iteration (512 frames, 10 epochs of 64-frame minibatches, MLP policy) on an env that costs nothing,
      one torch thread; CPU seconds, the least of 2 repeats (cfb_sb3/experiments/speed.py)
    transferred:
      probe_here_s: 1.1603
      ratios_here_to_table: {ppo adapt: 3.459, causal_pretrained_ppo meta: 2.689, causal_pretrained_ppo adapt: 3.223, maml meta: 4.269,
        maml adapt: 2.84}
      median_ratio: 3.223
      measured: 2026-12-17T07:37:06+0000
      command: python bench/measure_costs.py --methods ppo causal_pretrained_ppo maml --transfer-probe --repeats 1 --budget
        3 --note 'two experiment workers (cfb experiment go-to-door-fig) kept both cores busy; this bench was a third process,
        as when the table was measured'
      env_id: WindyPickUpKey-v0
      load_average_before: [2.48, 2.79, 2.64]
      load_average_after: [2.94, 2.87, 2.68]
  updates:
  - measured: 2026-12-15T14:16:03+0000
    command: python bench/measure_costs.py --methods dpt causal_dpt oracle_dpt --update --repeats 2 --budget 3 --note 'two
      experiment workers (cfb experiment pick-up-key-fig) and a third study kept both cores loaded; this bench was one more
      process (nice 10)'
    seconds: 119.5
    env_id: WindyPickUpKey-v0
    n_steps: 512
    n_demo_episodes: 2000
    budget_s: 3.0
    repeats: 2
    load_average_at_each_pass: [3.87, 3.98]
    cpus: 2
    torch_threads: 1
    load_average_before: [3.86, 5.64, 7.0]
    load_average_after: [5.3, 5.49, 6.77]
    note: two experiment workers (cfb experiment pick-up-key-fig) and a third study kept both cores loaded; this bench was
      one more process (nice 10)
    machine: x86_64, Linux 6.18.44-fc-v1782
    versions: {python: 3.11.7, torch: 2.13.0+cpu, stable-baselines3: 2.9.2, sb3-contrib: 2.9.2, numpy: 2.4.6, cfb-sb3: 0.1.0}
  - measured: 2026-12-18T02:26:04+0000
    command: "python bench/measure_costs.py --methods rl2 causal_rl2 --spec-file bench/rl2_sequence_specs.yml --update --repeats\
      \ 2 --budget 3 --note 'RL\xB2 with sequence_lstm (cfb_sb3.rl2.sequence): two experiment workers (cfb experiment go-to-goal-entropy-ablation-naive)\
      \ kept both cores loaded; this bench was a third process'"
    seconds: 682.4
    env_id: WindyPickUpKey-v0
    n_steps: 512
    n_demo_episodes: 2000
    budget_s: 3.0
    repeats: 2
    load_average_at_each_pass: [2.66, 4.03]
    cpus: 2
    torch_threads: 1
    load_average_before: [2.5, 2.96, 3.41]
    load_average_after: [4.03, 3.94, 3.76]
    speed_probe:
      cpu_s: 1.3469
      passes: [1.2675, 1.4263]
      workload: one SB3 PPO iteration (512 frames, 10 epochs of 64-frame minibatches, MLP policy) on an env that costs nothing,
        one torch thread; CPU seconds, the least of 2 repeats (cfb_sb3/experiments/speed.py)
    note: "RL\xB2 with sequence_lstm (cfb_sb3.rl2.sequence): two experiment workers (cfb experiment go-to-goal-entropy-ablation-naive)\
      \ kept both cores loaded; this bench was a third process"
    machine: x86_64, Linux 6.18.44-fc-v2771
    versions: {python: 3.11.7, torch: 2.13.0+cpu, stable-baselines3: 2.9.2, sb3-contrib: 2.9.2, numpy: 2.4.6, cfb-sb3: 0.1.0}
    rescaled_to_the_table_by: 0.2673
  - measured: 2026-12-18T04:41:35+0000
    command: python bench/measure_costs.py --methods rl2 causal_rl2 --spec-file bench/rl2_sequence_specs.yml --update --repeats
      3 --note 'quiet cores'
    seconds: 250.6
    env_id: WindyPickUpKey-v0
    n_steps: 512
    n_demo_episodes: 2000
    budget_s: 4.0
    repeats: 3
    load_average_at_each_pass: [0.56, 1.01, 1.0]
    cpus: 2
    torch_threads: 1
    load_average_before: [0.56, 0.23, 0.09]
    load_average_after: [1.0, 0.69, 0.32]
    speed_probe:
      cpu_s: 0.269
      passes: [0.2446, 0.2729, 0.269]
      workload: one SB3 PPO iteration (512 frames, 10 epochs of 64-frame minibatches, MLP policy) on an env that costs nothing,
        one torch thread; CPU seconds, the least of 2 repeats (cfb_sb3/experiments/speed.py)
    note: quiet cores
    machine: x86_64, Linux 6.18.44-fc-v2836
    versions: {python: 3.11.7, torch: 2.13.0+cpu, stable-baselines3: 2.9.2, sb3-contrib: 2.9.2, numpy: 2.4.6, cfb-sb3: 0.1.0}
    rescaled_to_the_table_by: 1.3383
  - measured: 2026-12-21T20:03:14+0000
    command: python bench/measure_costs.py --methods pretrained_ppo causal_pretrained_ppo oracle_pretrained_ppo causal_mean_pretrained_ppo
      --spec-file bench/batched_meta_specs.yml --update --repeats 2 --budget 3 --note 'three experiment jobs (an engine-equivalence
      batch, an init study, cfb experiment pick-up-key-mechanism-fig) kept both cores loaded; this bench was a fourth process'
    seconds: 273.1
    env_id: WindyPickUpKey-v0
    n_steps: 512
    n_demo_episodes: 2000
    budget_s: 3.0
    repeats: 2
    load_average_at_each_pass: [3.12, 3.96]
    cpus: 2
    torch_threads: 1
    load_average_before: [2.97, 2.7, 2.92]
    load_average_after: [4.0, 3.5, 3.21]
    speed_probe:
      cpu_s: 0.8278
      passes: [1.0171, 0.6385]
      workload: one SB3 PPO iteration (512 frames, 10 epochs of 64-frame minibatches, MLP policy) on an env that costs nothing,
        one torch thread; CPU seconds, the least of 2 repeats (cfb_sb3/experiments/speed.py)
    note: three experiment jobs (an engine-equivalence batch, an init study, cfb experiment pick-up-key-mechanism-fig) kept
      both cores loaded; this bench was a fourth process
    machine: x86_64, Linux 6.18.44-fc-v4990
    versions: {python: 3.11.7, torch: 2.13.0+cpu, stable-baselines3: 2.9.2, sb3-contrib: 2.9.2, numpy: 2.4.6, cfb-sb3: 0.1.0}
    rescaled_to_the_table_by: 0.4349
batched:
  about: >-
    engine: batched (cfb_sb3.batched): per-learner speed of the batched PPO engine against SB3's adapt() (PPO, Table 2,
    512-frame iterations), both engines interleaved in one process, one torch thread: OMP_NUM_THREADS=1 python
    bench/engine_speed.py (medians of the repeats).  A batched adaptation run is the SB3 row's cost over the speedup
    at its batch's size (interpolated in log K).
  speedup_by_batch_size: {1: 4.9, 5: 17.0, 15: 30.6, 45: 41.5}
  measured: 2026-12-21
  command: OMP_NUM_THREADS=1 python bench/engine_speed.py
  load_average: 8.0
  note: a second run at load 3.6 gave 3.8 / 21 / 30.9 / 30 at K = 1 / 5 / 15 / 45; the machine was shared with other work
  recurrent_about: >-
    RL²'s RecurrentPPO at Table 3 (30 epochs x batch 32) against sb3-contrib's: OMP_NUM_THREADS=1 python
    bench/engine_speed.py --recurrent --iterations 2 --repeats 2 (load 4.8-7.1)
  recurrent_speedup_by_batch_size: {1: 3.9, 5: 12.3, 15: 12.4, 45: 13.7}
  dpt_about: >-
    DPT's in-context deployment (the -paper specs' DPT: context 128, d_model 64, 2 layers): per-run CPU time of
    dpt_adapt over dpt_adapt_batch's at K runs (the grid's first K: 5 target tasks x 3 seeds, a model per seed), each
    pair interleaved in one process, one torch thread, 2 iterations of 512 frames: OMP_NUM_THREADS=1 python
    bench/dpt_speed.py.  Noisy on the shared cores (load 3.9-7.8 on 2): at K = 15 eight pairs gave 1.3-3.0, median 2.5
    (the batch's per-run CPU time held at 0.37-0.69 s per iteration, dpt_adapt's swung 0.55-1.9 s); K = 5: 1.5-2.0;
    K = 1: 0.6-2.0 (the same work, one run).  The curves are dpt_adapt's bit for bit
  dpt_speedup_by_batch_size: {1: 1.0, 5: 1.8, 15: 2.5}
  dpt_measured: 2026-12-21
costs:
- method: ppo
  meta_kwargs: {}
  adapt_kwargs: {}
  meta_setup_s: null
  meta_iteration_s: null
  adapt_setup_s: 0.101
  adapt_iteration_s: 0.3016
  adapt_iteration_s_repeats: [0.3016, 0.3994, 0.2721]
  adapt_wall_iteration_s: 0.4077
  adapt_points:
  - [1, 0.4, 0.61, 22, 6.74, 7.24]
  - [1, 0.35, 0.36, 13, 5.15, 5.25]
  - [1, 0.56, 0.85, 18, 5.18, 7.92]
- method: pretrained_ppo
  meta_kwargs: {}
  adapt_kwargs: {}
  meta_setup_s: 0.018
  meta_iteration_s: 0.3548
  meta_iteration_s_repeats: [0.3219, 0.4085, 0.3548]
  meta_wall_iteration_s: 0.4207
  meta_points:
  - [1, 0.42, 0.46, 22, 7.18, 7.4]
  - [1, 0.43, 0.46, 22, 9.01, 9.29]
  - [1, 0.37, 0.55, 24, 8.53, 12.95]
  adapt_setup_s: 0.0
  adapt_iteration_s: 0.341
  adapt_iteration_s_repeats: [0.3062, 0.341, 0.3966]
  adapt_wall_iteration_s: 0.416
  adapt_points:
  - [1, 0.28, 0.28, 32, 9.77, 10.05]
  - [1, 0.35, 0.36, 13, 4.45, 5.35]
  - [1, 0.34, 0.52, 13, 5.1, 7.54]
- method: pretrained_ppo
  meta_kwargs: {engine: batched}
  adapt_kwargs: {}
  meta_setup_s: 0.1079
  meta_iteration_s: 0.3634
  meta_iteration_s_repeats: [0.335, 0.3918]
  meta_wall_iteration_s: 0.723
  meta_points:
  - [1, 1.18, 2.48, 8, 6.57, 12.78]
  - [1, 0.99, 2.03, 5, 4.59, 9.45]
  adapt_setup_s: 0.0357
  adapt_iteration_s: 0.3847
  adapt_iteration_s_repeats: [0.369, 0.4004]
  adapt_wall_iteration_s: 0.7596
  adapt_points:
  - [1, 0.83, 1.67, 5, 4.22, 8.06]
  - [1, 1.08, 2.27, 8, 7.53, 15.55]
  measured_in: 3
- method: causal_pretrained_ppo
  meta_kwargs: {}
  adapt_kwargs: {}
  meta_setup_s: 0.0
  meta_iteration_s: 0.4613
  meta_iteration_s_repeats: [0.4613, 0.3592, 0.5051]
  meta_wall_iteration_s: 0.4672
  meta_points:
  - [1, 0.45, 0.5, 10, 4.6, 4.7]
  - [1, 0.51, 0.76, 18, 6.62, 7.0]
  - [1, 0.49, 0.74, 20, 10.09, 15.1]
  adapt_setup_s: 0.008
  adapt_iteration_s: 0.3809
  adapt_iteration_s_repeats: [0.3809, 0.3543, 0.4071]
  adapt_wall_iteration_s: 0.3923
  adapt_points:
  - [1, 0.39, 0.45, 12, 4.58, 4.76]
  - [1, 0.34, 0.34, 13, 4.59, 4.69]
  - [1, 0.6, 0.9, 16, 6.71, 10.02]
- method: causal_pretrained_ppo
  meta_kwargs: {engine: batched}
  adapt_kwargs: {}
  meta_setup_s: 0.1144
  meta_iteration_s: 0.3418
  meta_iteration_s_repeats: [0.3578, 0.3258]
  meta_wall_iteration_s: 0.6855
  meta_points:
  - [1, 0.98, 2.02, 5, 4.27, 8.58]
  - [1, 1.12, 2.2, 8, 6.36, 12.79]
  adapt_setup_s: 0.0
  adapt_iteration_s: 0.4127
  adapt_iteration_s_repeats: [0.4389, 0.3865]
  adapt_wall_iteration_s: 0.8515
  adapt_points:
  - [1, 1.0, 2.04, 5, 5.04, 10.32]
  - [1, 0.77, 1.46, 5, 4.32, 8.85]
  measured_in: 3
- method: oracle_pretrained_ppo
  meta_kwargs: {}
  adapt_kwargs: {}
  meta_setup_s: 0.0
  meta_iteration_s: 0.3643
  meta_iteration_s_repeats: [0.3643, 0.278, 0.4046]
  meta_wall_iteration_s: 0.3813
  meta_points:
  - [1, 0.35, 0.36, 13, 4.72, 4.94]
  - [1, 0.39, 0.4, 24, 6.78, 6.87]
  - [1, 0.33, 0.5, 14, 5.59, 8.56]
  adapt_setup_s: 0.0
  adapt_iteration_s: 0.3701
  adapt_iteration_s_repeats: [0.347, 0.3701, 0.4365]
  adapt_wall_iteration_s: 0.383
  adapt_points:
  - [1, 0.35, 0.35, 26, 9.02, 9.27]
  - [1, 0.27, 0.27, 16, 5.83, 6.02]
  - [1, 0.37, 0.55, 24, 10.41, 15.82]
- method: oracle_pretrained_ppo
  meta_kwargs: {engine: batched}
  adapt_kwargs: {}
  meta_setup_s: 0.0
  meta_iteration_s: 0.3543
  meta_iteration_s_repeats: [0.3772, 0.3315]
  meta_wall_iteration_s: 0.7094
  meta_points:
  - [1, 0.72, 1.5, 6, 5.06, 10.28]
  - [1, 0.73, 1.47, 6, 4.54, 9.0]
  adapt_setup_s: 0.0552
  adapt_iteration_s: 0.388
  adapt_iteration_s_repeats: [0.3607, 0.4152]
  adapt_wall_iteration_s: 0.791
  adapt_points:
  - [1, 1.08, 2.25, 8, 6.89, 14.08]
  - [1, 0.86, 1.66, 5, 4.68, 9.45]
  measured_in: 3
- method: causal_mean_pretrained_ppo
  meta_kwargs: {engine: batched}
  adapt_kwargs: {}
  meta_setup_s: 0.1218
  meta_iteration_s: 0.3502
  meta_iteration_s_repeats: [0.3636, 0.3367]
  meta_wall_iteration_s: 0.7205
  meta_points:
  - [1, 1.0, 1.97, 5, 4.34, 8.85]
  - [1, 1.18, 2.52, 8, 6.6, 13.68]
  adapt_setup_s: 0.0878
  adapt_iteration_s: 0.4052
  adapt_iteration_s_repeats: [0.3151, 0.4953]
  adapt_wall_iteration_s: 0.8217
  adapt_points:
  - [1, 1.13, 2.34, 8, 6.2, 12.44]
  - [1, 0.98, 1.99, 5, 5.53, 11.33]
  measured_in: 3
- method: maml
  meta_kwargs: {n_envs: 1}
  adapt_kwargs: {}
  meta_setup_s: 0.082
  meta_iteration_s: 0.172
  meta_iteration_s_repeats: [0.1935, 0.146, 0.172]
  meta_wall_iteration_s: 0.257
  meta_points:
  - [1, 0.32, 0.35, 28, 5.55, 7.29]
  - [1, 0.23, 0.26, 38, 5.63, 8.19]
  - [1, 0.25, 0.38, 36, 6.27, 9.55]
  adapt_setup_s: 0.013
  adapt_iteration_s: 0.4036
  adapt_iteration_s_repeats: [0.4036, 0.3145, 0.5599]
  adapt_wall_iteration_s: 0.4032
  adapt_points:
  - [1, 0.42, 0.62, 22, 8.89, 9.08]
  - [1, 0.34, 0.5, 26, 8.2, 10.29]
  - [1, 0.44, 0.65, 22, 12.19, 18.49]
- method: causal_maml
  meta_kwargs: {n_envs: 1}
  adapt_kwargs: {}
  meta_setup_s: 0.136
  meta_iteration_s: 0.1629
  meta_iteration_s_repeats: [0.1629, 0.1432, 0.1915]
  meta_wall_iteration_s: 0.1819
  meta_points:
  - [1, 0.3, 0.33, 30, 5.02, 5.12]
  - [1, 0.26, 0.37, 34, 4.99, 6.37]
  - [1, 0.4, 0.61, 44, 8.64, 13.18]
  adapt_setup_s: 0.0
  adapt_iteration_s: 0.3521
  adapt_iteration_s_repeats: [0.3521, 0.3036, 0.5035]
  adapt_wall_iteration_s: 0.4148
  adapt_points:
  - [1, 0.34, 0.35, 13, 4.57, 5.05]
  - [1, 0.3, 0.32, 15, 4.55, 6.13]
  - [1, 0.47, 0.71, 10, 5.0, 7.61]
- method: oracle_maml
  meta_kwargs: {n_envs: 1}
  adapt_kwargs: {}
  meta_setup_s: 0.005
  meta_iteration_s: 0.165
  meta_iteration_s_repeats: [0.165, 0.1443, 0.2006]
  meta_wall_iteration_s: 0.2155
  meta_points:
  - [1, 0.17, 0.2, 50, 8.25, 8.4]
  - [1, 0.15, 0.23, 56, 8.09, 12.08]
  - [1, 0.19, 0.26, 23, 4.6, 7.03]
  adapt_setup_s: 0.0
  adapt_iteration_s: 0.469
  adapt_iteration_s_repeats: [0.5024, 0.3277, 0.469]
  adapt_wall_iteration_s: 0.5105
  adapt_points:
  - [1, 0.42, 0.44, 11, 5.44, 5.55]
  - [1, 0.31, 0.34, 14, 4.57, 4.69]
  - [1, 0.52, 0.79, 18, 8.49, 12.94]
- method: rl2
  meta_kwargs: {n_epochs: 2, batch_size: 128}
  adapt_kwargs:
    ppo_kwargs: {n_epochs: 2, batch_size: 128}
  meta_setup_s: 0.248
  meta_iteration_s: 0.8251
  meta_iteration_s_repeats: [0.8251, 0.8137, 1.0025]
  meta_wall_iteration_s: 1.2386
  meta_points:
  - [1, 1.32, 1.47, 10, 8.75, 8.94]
  - [1, 1.02, 1.04, 10, 8.34, 12.19]
  - [1, 1.25, 1.9, 10, 10.27, 15.66]
  adapt_setup_s: 0.244
  adapt_iteration_s: 1.2582
  adapt_iteration_s_repeats: [1.2131, 1.2582, 1.4758]
  adapt_wall_iteration_s: 1.9623
  adapt_points:
  - [1, 1.77, 1.89, 8, 10.26, 13.97]
  - [1, 1.47, 2.17, 8, 10.28, 15.91]
  - [1, 1.72, 2.54, 4, 6.15, 9.28]
- method: rl2
  meta_kwargs: {}
  adapt_kwargs: {}
  meta_setup_s: 0.0
  meta_iteration_s: 10.6826
  meta_iteration_s_repeats: [5.5689, 10.6826, 13.4522]
  meta_wall_iteration_s: 15.8736
  meta_points:
  - [1, 8.75, 9.95, 2, 14.32, 14.64]
  - [1, 8.31, 12.62, 2, 19.0, 28.49]
  - [1, 9.45, 14.35, 2, 22.9, 34.97]
  adapt_setup_s: 1.39
  adapt_iteration_s: 10.4177
  adapt_iteration_s_repeats: [5.1238, 10.9496, 10.4177]
  adapt_wall_iteration_s: 15.946
  adapt_points:
  - [1, 12.37, 13.11, 2, 17.5, 19.14]
  - [1, 11.63, 18.22, 2, 22.58, 34.87]
  - [1, 11.81, 17.95, 2, 22.23, 33.89]
- method: rl2
  meta_kwargs: {n_epochs: 2, batch_size: 128, sequence_lstm: true}
  adapt_kwargs:
    ppo_kwargs: {n_epochs: 2, batch_size: 128}
    sequence_lstm: true
  meta_setup_s: 0.1164
  meta_iteration_s: 0.2389
  meta_iteration_s_repeats: [0.2271, 0.2389, 0.2469]
  meta_wall_iteration_s: 0.239
  meta_points:
  - [1, 0.4, 0.4, 48, 8.37, 8.38]
  - [1, 0.27, 0.27, 34, 6.16, 6.16]
  - [1, 0.26, 0.26, 34, 6.34, 6.35]
  adapt_setup_s: 0.0589
  adapt_iteration_s: 0.6128
  adapt_iteration_s_repeats: [0.6112, 0.6128, 0.6762]
  adapt_wall_iteration_s: 0.6129
  adapt_points:
  - [1, 0.51, 0.51, 18, 8.27, 8.27]
  - [1, 0.5, 0.5, 18, 8.29, 8.29]
  - [1, 0.52, 0.52, 9, 4.56, 4.56]
  measured_in: 2
- method: rl2
  meta_kwargs: {sequence_lstm: true}
  adapt_kwargs: {sequence_lstm: true}
  meta_setup_s: 0.0
  meta_iteration_s: 3.2917
  meta_iteration_s_repeats: [3.2917, 3.161, 3.4982]
  meta_wall_iteration_s: 3.2934
  meta_points:
  - [1, 2.3, 2.3, 3, 7.22, 7.22]
  - [1, 2.35, 2.35, 3, 7.08, 7.08]
  - [1, 2.48, 2.48, 3, 7.71, 7.71]
  adapt_setup_s: 0.0
  adapt_iteration_s: 3.7926
  adapt_iteration_s_repeats: [3.7926, 3.8433, 3.7358]
  adapt_wall_iteration_s: 3.7939
  adapt_points:
  - [1, 2.77, 2.77, 3, 8.44, 8.44]
  - [1, 2.7, 2.7, 3, 8.44, 8.45]
  - [1, 2.87, 2.87, 3, 8.46, 8.46]
  measured_in: 2
- method: causal_rl2
  meta_kwargs: {n_epochs: 2, batch_size: 128}
  adapt_kwargs:
    ppo_kwargs: {n_epochs: 2, batch_size: 128}
  meta_setup_s: 0.162
  meta_iteration_s: 0.8399
  meta_iteration_s_repeats: [0.8227, 0.8399, 0.8996]
  meta_wall_iteration_s: 0.8934
  meta_points:
  - [1, 0.73, 0.74, 7, 5.67, 5.78]
  - [1, 1.0, 1.03, 10, 8.56, 9.07]
  - [1, 1.32, 2.01, 10, 9.41, 14.41]
  adapt_setup_s: 0.252
  adapt_iteration_s: 1.3675
  adapt_iteration_s_repeats: [1.3675, 1.3619, 1.5055]
  adapt_wall_iteration_s: 1.4536
  adapt_points:
  - [1, 1.62, 1.63, 4, 5.72, 5.99]
  - [1, 1.32, 1.36, 5, 6.77, 7.04]
  - [1, 1.77, 2.73, 4, 6.28, 9.6]
- method: causal_rl2
  meta_kwargs: {}
  adapt_kwargs: {}
  meta_setup_s: 0.0
  meta_iteration_s: 10.4523
  meta_iteration_s_repeats: [5.8241, 10.4523, 14.7138]
  meta_wall_iteration_s: 15.7711
  meta_points:
  - [1, 10.99, 11.5, 2, 16.81, 17.79]
  - [1, 9.75, 10.07, 2, 20.2, 25.85]
  - [1, 13.84, 20.93, 2, 28.55, 43.61]
  adapt_setup_s: 4.397
  adapt_iteration_s: 6.6958
  adapt_iteration_s_repeats: [4.7407, 6.6958, 13.2554]
  adapt_wall_iteration_s: 5.377
  adapt_points:
  - [1, 9.14, 9.44, 2, 13.88, 14.18]
  - [1, 13.75, 17.77, 2, 20.45, 23.15]
  - [1, 16.36, 25.19, 2, 29.62, 45.38]
- method: causal_rl2
  meta_kwargs: {n_epochs: 2, batch_size: 128, sequence_lstm: true}
  adapt_kwargs:
    ppo_kwargs: {n_epochs: 2, batch_size: 128}
    sequence_lstm: true
  meta_setup_s: 0.1365
  meta_iteration_s: 0.256
  meta_iteration_s_repeats: [0.2417, 0.2714, 0.256]
  meta_wall_iteration_s: 0.256
  meta_points:
  - [1, 0.31, 0.31, 28, 5.19, 5.19]
  - [1, 0.3, 0.3, 30, 6.18, 6.18]
  - [1, 0.29, 0.29, 30, 5.84, 5.84]
  adapt_setup_s: 0.0616
  adapt_iteration_s: 0.6936
  adapt_iteration_s_repeats: [0.6637, 0.6936, 0.7599]
  adapt_wall_iteration_s: 0.6939
  adapt_points:
  - [1, 0.54, 0.54, 18, 8.97, 8.98]
  - [1, 0.57, 0.57, 9, 4.72, 4.72]
  - [1, 0.55, 0.55, 9, 5.1, 5.1]
  measured_in: 2
- method: causal_rl2
  meta_kwargs: {sequence_lstm: true}
  adapt_kwargs: {sequence_lstm: true}
  meta_setup_s: 0.0669
  meta_iteration_s: 3.3603
  meta_iteration_s_repeats: [3.488, 3.265, 3.3603]
  meta_wall_iteration_s: 3.3612
  meta_points:
  - [1, 2.66, 2.66, 3, 7.87, 7.87]
  - [1, 2.67, 2.67, 3, 7.55, 7.55]
  - [1, 2.51, 2.52, 3, 7.54, 7.54]
  adapt_setup_s: 0.103
  adapt_iteration_s: 3.7362
  adapt_iteration_s_repeats: [3.8754, 3.7362, 3.5387]
  adapt_wall_iteration_s: 3.7374
  adapt_points:
  - [1, 2.87, 2.87, 3, 8.66, 8.67]
  - [1, 2.87, 2.87, 3, 8.45, 8.45]
  - [1, 3.47, 3.47, 3, 8.75, 8.76]
  measured_in: 2
- method: dpt
  meta_kwargs: {}
  adapt_kwargs: {}
  meta_setup_s: 0.113
  meta_iteration_s: 0.084
  meta_iteration_s_repeats: [0.0908, 0.0818, 0.084]
  meta_wall_iteration_s: 0.1243
  meta_points:
  - [1, 0.2, 0.24, 53, 4.93, 5.26]
  - [1, 0.19, 0.19, 53, 4.44, 6.66]
  - [1, 0.2, 0.31, 88, 7.51, 11.66]
  adapt_setup_s: 0.0
  adapt_iteration_s: 0.5593
  adapt_iteration_s_repeats: [0.5625, 0.5593, 0.5434]
  adapt_wall_iteration_s: 0.8335
  adapt_points:
  - [1, 0.92, 1.33, 12, 7.11, 8.39]
  - [1, 0.55, 0.84, 9, 5.02, 7.65]
  - [1, 0.54, 0.79, 9, 4.89, 7.46]
- method: dpt
  meta_kwargs: {batch_size: 64, context_len: 128, behaviour: mixed}
  adapt_kwargs: {}
  meta_setup_s: 0.103
  meta_iteration_s: 0.1466
  meta_iteration_s_repeats: [0.1427, 0.1505]
  meta_wall_iteration_s: 0.1525
  meta_points:
  - [1, 0.28, 0.29, 24, 3.56, 3.72]
  - [1, 0.22, 0.22, 30, 4.58, 4.74]
  adapt_setup_s: 0.0
  adapt_iteration_s: 0.5609
  adapt_iteration_s_repeats: [0.5563, 0.5655]
  adapt_wall_iteration_s: 0.5851
  adapt_points:
  - [1, 0.55, 0.58, 7, 3.89, 4.09]
  - [1, 0.55, 0.56, 7, 3.94, 4.07]
  measured_in: 0
- method: causal_dpt
  meta_kwargs: {}
  adapt_kwargs: {}
  meta_setup_s: 0.12
  meta_iteration_s: 0.1408
  meta_iteration_s_repeats: [0.1345, 0.1436, 0.1408]
  meta_wall_iteration_s: 0.2136
  meta_points:
  - [1, 0.25, 0.26, 34, 4.69, 5.83]
  - [1, 0.26, 0.41, 34, 5.0, 7.53]
  - [1, 0.29, 0.44, 32, 4.65, 7.06]
  adapt_setup_s: 0.014
  adapt_iteration_s: 0.5548
  adapt_iteration_s_repeats: [0.5685, 0.5548, 0.5467]
  adapt_wall_iteration_s: 0.8255
  adapt_points:
  - [1, 0.68, 0.69, 14, 8.07, 8.47]
  - [1, 0.57, 0.88, 9, 5.01, 7.59]
  - [1, 0.55, 0.85, 9, 4.92, 7.45]
- method: causal_dpt
  meta_kwargs: {batch_size: 64, context_len: 128, behaviour: mixed}
  adapt_kwargs: {}
  meta_setup_s: 0.101
  meta_iteration_s: 0.2082
  meta_iteration_s_repeats: [0.2008, 0.2155]
  meta_wall_iteration_s: 0.3244
  meta_points:
  - [1, 0.3, 0.32, 24, 4.92, 5.21]
  - [1, 0.32, 0.41, 22, 4.84, 9.56]
  adapt_setup_s: 0.034
  adapt_iteration_s: 0.5867
  adapt_iteration_s_repeats: [0.5535, 0.62]
  adapt_wall_iteration_s: 1.2342
  adapt_points:
  - [1, 0.53, 0.56, 7, 3.85, 4.05]
  - [1, 0.69, 2.24, 6, 3.79, 11.68]
  measured_in: 0
- method: oracle_dpt
  meta_kwargs: {batch_size: 64, context_len: 128, behaviour: mixed}
  adapt_kwargs: {}
  meta_setup_s: 0.024
  meta_iteration_s: 0.1583
  meta_iteration_s_repeats: [0.1449, 0.1717]
  meta_wall_iteration_s: 0.3357
  meta_points:
  - [1, 0.18, 0.19, 36, 5.25, 5.8]
  - [1, 0.19, 0.57, 34, 5.86, 17.44]
  adapt_setup_s: 0.0
  adapt_iteration_s: 0.6054
  adapt_iteration_s_repeats: [0.5466, 0.6642]
  adapt_wall_iteration_s: 1.2928
  adapt_points:
  - [1, 0.55, 0.56, 7, 3.82, 3.98]
  - [1, 0.6, 1.8, 7, 4.58, 13.89]
  measured_in: 0
