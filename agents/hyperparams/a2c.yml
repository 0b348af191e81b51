# Stable-Baselines3 A2C on the slicing envs (rl-baselines3-zoo format: one entry per env id).
# Read by agents/sb3.py; every value is recorded with the benchmark's results.
#
# SB3's defaults (n_steps 5, RMSprop 7e-4) with 4 envs: an update every 20 env steps. A2C does one
# gradient step per rollout, so it is the cheapest learner per env step here: 187 env steps/s in the
# benchmark (128 px env, 64 px view, one thread per job, two jobs at once).
#
# Tuned: `slice-bench tune --algo a2c --budget 10000 --timeout-min 25` (results/tuning/a2c/: 21
# trials, 11 pruned, 28 minutes on one core). PPO's lessons alone (log interface, squashed gSDE,
# PPO's log-std) were not enough: on seed 7 at 20k that A2C commanded one thickness, 6.8 mm, for
# every observation (constant_policy). In the study 7 of the 10 complete trials ended constant
# too; trial 20 (return 3.88 over 50 tuning episodes at 10k, 172 distinct commands) is the best
# that does not, and its values are below (rounded to 3 digits). Not rechecked on a second seed.
SliceVegetable-v0: &slice-defaults
  policy: MultiInputPolicy    # Dict obs: NatureCNN on the pixels + the target one-hot
  n_envs: 4                   # DummyVecEnv inside the job's process
  image_size: 64              # the agent downscales the env's pixels to 64 px (cv2.INTER_AREA)
  action_space: log           # slice_env.LogThicknessAction: [-1, 1] linear in log(thickness)
  use_sde: true               # gSDE, its noise weights drawn once per rollout
  sde_sample_freq: -1
  n_steps: 5
  learning_rate: !!float 1.18e-4
  gamma: 0.9
  gae_lambda: 0.95
  ent_coef: !!float 1.0e-3
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs:
    squash_output: true       # tanh-squashed Gaussian: no mean past a bound
    log_std_init: -2.81       # a narrow start
    features_extractor_kwargs:
      cnn_output_dim: 256
    net_arch:
      pi: [64, 64]
      vf: [64, 64]

SliceCucumber-v0:
  <<: *slice-defaults

SliceTomato-v0:
  <<: *slice-defaults
