# Stable-Baselines3 PPO on the slicing envs (rl-baselines3-zoo format: one entry per env id).
# Read by agents/sb3.py; every value is recorded with the benchmark's results. Keys that SB3 does
# not take (n_envs, image_size) are documented in agents/sb3.py.
#
# Why these values: an episode is 5-24 cuts (one cut per step) and the benchmark's budgets are
# 1e3-2e4 env steps on a 2-core CPU. SB3's default rollout (n_steps 2048 x 4 envs = 8192 steps)
# would leave a 16k-step run two policy updates; 128 steps x 4 envs = 512 steps per update gives 32.
# Four epochs instead of ten keep the CNN's gradient work per env step near the env's own cost:
# 93 env steps/s in the benchmark (128 px env, 64 px view, one thread per job, two jobs at once).
SliceVegetable-v0: &slice-defaults
  policy: MultiInputPolicy    # Dict obs: NatureCNN on the pixels + the target one-hot
  n_envs: 4                   # DummyVecEnv inside the job's process
  image_size: 64              # the agent downscales the env's pixels to 64 px (cv2.INTER_AREA)
  n_steps: 128                # per env: 512 env steps per rollout
  batch_size: 64
  n_epochs: 4
  learning_rate: !!float 3e-4
  gamma: 0.99                 # episodes are short; the return counts slices cut to spec
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs:
    features_extractor_kwargs:
      cnn_output_dim: 256     # CombinedExtractor's default
    net_arch:
      pi: [64, 64]
      vf: [64, 64]

SliceCucumber-v0:
  <<: *slice-defaults

SliceTomato-v0:
  <<: *slice-defaults
