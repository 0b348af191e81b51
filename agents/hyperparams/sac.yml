# Stable-Baselines3 SAC on the slicing envs (rl-baselines3-zoo format: one entry per env id).
# Read by agents/sb3.py; every value is recorded with the benchmark's results.
#
# CPU budget: SB3's defaults (batch 256, one gradient step per env step) train at about 7 env
# steps/s on this 2-core machine, so a 20k-step seed would take 45-50 minutes. One gradient step of
# batch 64 every 4 env steps (16x less gradient work per env step) ran at 55 env steps/s with two
# threads and a 64 px env; in the benchmark (128 px env, this 64 px view, one thread per job, two
# jobs at once) it trains at 24 env steps/s past learning_starts (measured 2026-12-15, load 1.3-3):
# 15 minutes per 20k-step seed. train_freq 8 would give 43 steps/s, but costs score (below).
# The replay buffer holds the whole budget (64 px uint8 obs and next obs: 25 kB a transition,
# 0.5 GB at 20k).
#
# Training less often does not pay: TD3 with train_freq 8 (half the gradient steps) on benchmark seed 7
# at 20k (`slice-bench run --preset standard --agents td3 --budgets 20000 --seeds 1 --first-seed 7
# --set td3.train_freq=8`) took 593 s against 1,162 s but scored 4.39 (normalised 0.68, on-class 0.69,
# |err| 5.5 mm) against 5.29 (0.81, 0.95, 1.5 mm) with train_freq 4, so every off-policy file keeps 4.
SliceVegetable-v0: &slice-defaults
  policy: MultiInputPolicy    # Dict obs: NatureCNN on the pixels + the target one-hot
  n_envs: 1
  image_size: 64              # the agent downscales the env's pixels to 64 px (cv2.INTER_AREA)
  buffer_size: 20000          # capped at the budget
  learning_starts: 1000       # random actions first ...
  learning_starts_max_fraction: 0.1   # ... but at most 10 % of the budget (tiny smoke budgets)
  batch_size: 64
  train_freq: 4
  gradient_steps: 1
  learning_rate: !!float 3e-4
  gamma: 0.99
  tau: 0.005
  ent_coef: auto
  policy_kwargs:
    features_extractor_kwargs:
      cnn_output_dim: 256
    net_arch: [256, 256]

SliceCucumber-v0:
  <<: *slice-defaults

SliceTomato-v0:
  <<: *slice-defaults
