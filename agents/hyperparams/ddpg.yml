# Stable-Baselines3 DDPG on the slicing envs (rl-baselines3-zoo format: one entry per env id).
# Read by agents/sb3.py; every value is recorded with the benchmark's results.
#
# SB3's DDPG is TD3 with one critic, no policy delay and no target smoothing. CPU budget as for
# SAC (sac.yml): batch 64, one gradient step every 4 env steps; measured in the benchmark (one
# thread per job, two jobs at once): 25 env steps/s past learning_starts. Gaussian exploration
# noise 0.1.
SliceVegetable-v0: &slice-defaults
  policy: MultiInputPolicy    # Dict obs: NatureCNN on the pixels + the target one-hot
  n_envs: 1
  image_size: 64              # the agent downscales the env's pixels to 64 px (cv2.INTER_AREA)
  buffer_size: 20000          # capped at the budget
  learning_starts: 1000
  learning_starts_max_fraction: 0.1
  batch_size: 64
  train_freq: 4
  gradient_steps: 1
  learning_rate: !!float 1e-3
  gamma: 0.99
  tau: 0.005
  noise_type: normal
  noise_std: 0.1
  policy_kwargs:
    features_extractor_kwargs:
      cnn_output_dim: 256
    net_arch: [256, 256]

SliceCucumber-v0:
  <<: *slice-defaults

SliceTomato-v0:
  <<: *slice-defaults
