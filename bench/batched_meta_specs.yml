# The pretrained-PPO settings that pretrain on the batched engine (Algorithm 2 as written, cfb_sb3.batched.pretraining;
# the -paper specs and the mechanism / Manski -fig grids), for timing only their rows:
# python bench/measure_costs.py --methods pretrained_ppo causal_pretrained_ppo oracle_pretrained_ppo causal_mean_pretrained_ppo --spec-file bench/batched_meta_specs.yml --update
batched-meta:
  methods: [pretrained_ppo, causal_pretrained_ppo, oracle_pretrained_ppo, causal_mean_pretrained_ppo]
  method_kwargs:
    pretrained_ppo: {engine: batched}
    causal_pretrained_ppo: {engine: batched}
    oracle_pretrained_ppo: {engine: batched}
    causal_mean_pretrained_ppo: {engine: batched}
