# The best of 3 complete trials (0 pruned) of slice-bench tune td3: trial 0, mean return 0.195 at 10000 env steps over 50 tuning episodes. Every trial: summary.json.
SliceVegetable-v0:
  action_space: log
  batch_size: 64
  gamma: 0.99
  learning_rate: 0.0004815573400076282
  learning_starts: 100000
  learning_starts_max_fraction: 0.2
  noise_std: 0.14972524073852087
  noise_type: normal
  policy_delay: 4
  target_policy_noise: 0.4
  tau: 0.005
