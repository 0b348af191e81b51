# The best of 11 complete trials (4 pruned) of slice-bench tune td3: trial 11, mean return 5.073 at 10000 env steps over 50 tuning episodes. Every trial: summary.json.
SliceVegetable-v0:
  action_space: log
  batch_size: 128
  gamma: 0.9
  learning_rate: 3.8044767138739126e-05
  learning_starts: 100000
  learning_starts_max_fraction: 0.2
  noise_std: 0.5361301778988469
  noise_type: normal
  policy_delay: 2
  target_policy_noise: 0.4
  tau: 0.005
