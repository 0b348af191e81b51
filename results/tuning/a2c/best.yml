# The best of 10 complete trials (11 pruned) of slice-bench tune a2c: trial 20, mean return 3.877 at 10000 env steps over 50 tuning episodes. Every trial: summary.json.
SliceVegetable-v0:
  action_space: log
  ent_coef: 0.0010038282394785865
  gae_lambda: 0.95
  gamma: 0.9
  learning_rate: 0.00011811381976305251
  n_steps: 5
  policy_kwargs:
    log_std_init: -2.8059911662500006
    squash_output: true
  sde_sample_freq: -1
  use_sde: true
