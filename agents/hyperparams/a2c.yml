# Stable-Baselines3 A2C on the slicing envs (rl-baselines3-zoo format: one entry per env id).
# Read by agents/sb3.py; every value is recorded with the benchmark's results.
#
# SB3's defaults (n_steps 5, RMSprop 7e-4) with 4 envs: an update every 20 env steps. A2C does one
# gradient step per rollout, so it is the cheapest learner per env step here: 187 env steps/s in the
# benchmark (128 px env, 64 px view, one thread per job, two jobs at once).
#
# Not tuned on its own: it takes what PPO's study taught (results/tuning/ppo/, ppo.yml) about the
# policy's output, which A2C's Gaussian shares: the untuned A2C ended with every command at 4 mm.
# So: the log-thickness interface, tanh-squashed gSDE, and a narrow initial log-std.
SliceVegetable-v0: &slice-defaults
  policy: MultiInputPolicy    # Dict obs: NatureCNN on the pixels + the target one-hot
  n_envs: 4                   # DummyVecEnv inside the job's process
  image_size: 64              # the agent downscales the env's pixels to 64 px (cv2.INTER_AREA)
  action_space: log           # slice_env.LogThicknessAction, as PPO's study chose
  use_sde: true               # gSDE (PPO's study: with squash_output below) ...
  sde_sample_freq: 4          # ... its noise weights drawn anew every 4 steps
  n_steps: 5
  learning_rate: !!float 7e-4
  gamma: 0.99
  gae_lambda: 1.0
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs:
    squash_output: true       # tanh-squashed Gaussian: no mean past a bound
    log_std_init: -2.52       # PPO's tuned value: wider starts drifted to the bound
    features_extractor_kwargs:
      cnn_output_dim: 256
    net_arch:
      pi: [64, 64]
      vf: [64, 64]

SliceCucumber-v0:
  <<: *slice-defaults

SliceTomato-v0:
  <<: *slice-defaults
