# Stable-Baselines3 TD3 on the slicing envs (rl-baselines3-zoo format: one entry per env id).
# Read by agents/sb3.py; every value is recorded with the benchmark's results.
#
# CPU budget as for SAC (sac.yml): batch 64, one gradient step every 4 env steps instead of SB3's
# batch 256 at every step (about 9 env steps/s). Measured in the benchmark (one thread per job, two
# jobs at once): 42 env steps/s past learning_starts (the actor updates every second step).
# Gaussian exploration noise of 0.1 in the [-1, 1] action space (the zoo's usual TD3 setting).
#
# Tuned: `slice-bench tune --algo td3 --budget 10000` (results/tuning/td3/: 15 trials in 72 minutes
# on one core, after a first study whose 3 trials all ended at 4 mm, results/tuning/td3_first_space).
# The study's picture: with SB3's defaults or a learning rate above about 1e-4 the actor's tanh
# saturates at -1 (every command 4 mm) within the first few thousand steps and never comes back
# (its gradient vanishes there); the trials that learn all have a learning rate of about 4e-5, a short
# horizon (gamma 0.8-0.9: the reward is paid per slice), a fifth of the budget of uniform warm-up,
# batches of 128, wide exploration noise (0.3-0.54) and the log-thickness interface. Trial 11's
# values (return 5.07 over 50 tuning episodes at 10k); the warm-up is its 2,000 steps, capped at a
# fifth of smaller budgets. Not rechecked on a second seed (the 3-hour tuning budget was spent).
#
# Training less often does not pay: TD3 with train_freq 8 (half the gradient steps) on benchmark seed 7
# at 20k (`slice-bench run --preset standard --agents td3 --budgets 20000 --seeds 1 --first-seed 7
# --set td3.train_freq=8`) took 593 s against 1,162 s but scored 4.39 (normalised 0.68, on-class 0.69,
# |err| 5.5 mm) against 5.29 (0.81, 0.95, 1.5 mm) with train_freq 4, so every off-policy file keeps 4.
SliceVegetable-v0: &slice-defaults
  policy: MultiInputPolicy    # Dict obs: NatureCNN on the pixels + the target one-hot
  n_envs: 1
  image_size: 64              # the agent downscales the env's pixels to 64 px (cv2.INTER_AREA)
  action_space: log           # slice_env.LogThicknessAction: [-1, 1] linear in log(thickness)
  buffer_size: 20000          # capped at the budget
  learning_starts: 2000       # uniform warm-up ...
  learning_starts_max_fraction: 0.2   # ... at most a fifth of the budget
  batch_size: 128
  train_freq: 4
  gradient_steps: 1
  learning_rate: !!float 3.8e-5
  gamma: 0.9
  tau: 0.005
  policy_delay: 2
  target_policy_noise: 0.4
  target_noise_clip: 0.5
  noise_type: normal
  noise_std: 0.536
  policy_kwargs:
    features_extractor_kwargs:
      cnn_output_dim: 256
    net_arch: [256, 256]

SliceCucumber-v0:
  <<: *slice-defaults

SliceTomato-v0:
  <<: *slice-defaults
