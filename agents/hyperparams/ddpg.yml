# Stable-Baselines3 DDPG on the slicing envs (rl-baselines3-zoo format: one entry per env id).
# Read by agents/sb3.py; every value is recorded with the benchmark's results.
#
# SB3's DDPG is TD3 with one critic, no policy delay and no target smoothing. CPU budget as for
# SAC (sac.yml): batch 64, one gradient step every 4 env steps; measured in the benchmark (one
# thread per job, two jobs at once): 25 env steps/s past learning_starts. Gaussian exploration
# noise 0.1.
#
# Not tuned on its own: it takes what TD3's study taught (results/tuning/td3/, td3.yml) about its
# deterministic tanh actor, which DDPG shares: a learning rate near 4e-5 (above 1e-4 the actor
# saturated at -1, every command 4 mm, as the untuned DDPG did), gamma 0.9, a fifth of the budget
# of warm-up, batches of 128, wide noise and the log-thickness interface.
#
# Training less often does not pay: TD3 with train_freq 8 (half the gradient steps) on benchmark seed 7
# at 20k (`slice-bench run --preset standard --agents td3 --budgets 20000 --seeds 1 --first-seed 7
# --set td3.train_freq=8`) took 593 s against 1,162 s but scored 4.39 (normalised 0.68, on-class 0.69,
# |err| 5.5 mm) against 5.29 (0.81, 0.95, 1.5 mm) with train_freq 4, so every off-policy file keeps 4.
SliceVegetable-v0: &slice-defaults
  policy: MultiInputPolicy    # Dict obs: NatureCNN on the pixels + the target one-hot
  n_envs: 1
  image_size: 64              # the agent downscales the env's pixels to 64 px (cv2.INTER_AREA)
  action_space: log           # slice_env.LogThicknessAction, as TD3's study chose
  buffer_size: 20000          # capped at the budget
  learning_starts: 2000       # uniform warm-up ...
  learning_starts_max_fraction: 0.2   # ... at most a fifth of the budget
  batch_size: 128
  train_freq: 4
  gradient_steps: 1
  learning_rate: !!float 3.8e-5
  gamma: 0.9
  tau: 0.005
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
