# The best of 15 complete trials (15 pruned) of slice-bench tune ppo: trial 20, mean return 5.729 at 10000 env steps over 50 tuning episodes, mean 5.705 over it and a recheck on a second tuning seed. Every trial: summary.json.
SliceVegetable-v0:
  action_space: log
  batch_size: 32
  clip_range: 0.2
  ent_coef: 0.00029344385424541654
  gae_lambda: 1.0
  gamma: 0.99
  learning_rate: 0.0013643924637180176
  n_epochs: 8
  n_steps: 256
  policy_kwargs:
    log_std_init: -2.5153834710675675
    squash_output: true
  sde_sample_freq: 4
  use_sde: true
