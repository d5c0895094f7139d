# The two RL² settings with sequence_lstm (cfb_sb3.rl2.sequence) that zoo_configs/experiments.yml uses (go-to-*-fig
# and the -paper specs), for timing only their rows: python bench/measure_costs.py --methods rl2 causal_rl2 --spec-file bench/rl2_sequence_specs.yml --update
fig-sequence:
  methods: [rl2, causal_rl2]
  method_kwargs:
    rl2: {n_epochs: 2, batch_size: 128, sequence_lstm: true}
    causal_rl2: {n_epochs: 2, batch_size: 128, sequence_lstm: true}
    rl2_adaptation: {ppo_kwargs: {n_epochs: 2, batch_size: 128}, sequence_lstm: true}
    causal_rl2_adaptation: {ppo_kwargs: {n_epochs: 2, batch_size: 128}, sequence_lstm: true}
paper-sequence:
  methods: [rl2, causal_rl2]
  method_kwargs:
    rl2: {sequence_lstm: true}
    causal_rl2: {sequence_lstm: true}
    rl2_adaptation: {sequence_lstm: true}
    causal_rl2_adaptation: {sequence_lstm: true}
