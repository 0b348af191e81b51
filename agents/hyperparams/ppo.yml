# Stable-Baselines3 PPO on the slicing envs (rl-baselines3-zoo format: one entry per env id).
# Read by agents/sb3.py; every value is recorded with the benchmark's results. Keys that SB3 does
# not take (n_envs, image_size, action_space) are documented in agents/sb3.py.
#
# Tuned: `slice-bench tune --algo ppo --budget 10000 --trials 30 --recheck 3` (results/tuning/ppo/:
# 30 trials, 15 pruned, 52 minutes on one core; trial 20, mean return 5.73 on the tuning seed and
# 5.68 on the recheck's, over 50 tuning episodes at 10k env steps; the values below are its,
# rounded to 3 digits). What the study says: every trial whose initial log-std was above about -2
# ended with the Gaussian's mode at the 4 mm bound (the failure of the untuned defaults, whose
# return was 0.37 at 20k); the good ones start narrow (log_std_init -2.2 to -2.9), act through the
# log-thickness interface and tanh-squashed gSDE (fixed in the search), and keep rollouts of 256
# steps x 4 envs. The single best trial (29, 5.92) fell to 2.22 on the recheck's seed.
SliceVegetable-v0: &slice-defaults
  policy: MultiInputPolicy    # Dict obs: NatureCNN on the pixels + the target one-hot
  n_envs: 4                   # DummyVecEnv inside the job's process
  image_size: 64              # the agent downscales the env's pixels to 64 px (cv2.INTER_AREA)
  action_space: log           # slice_env.LogThicknessAction: [-1, 1] linear in log(thickness)
  use_sde: true               # gSDE ...
  sde_sample_freq: 4          # ... its noise weights drawn anew every 4 steps
  n_steps: 256                # per env: 1024 env steps per rollout
  batch_size: 32
  n_epochs: 8
  learning_rate: !!float 1.36e-3
  gamma: 0.99
  gae_lambda: 1.0
  clip_range: 0.2
  ent_coef: !!float 2.93e-4
  vf_coef: 0.5
  max_grad_norm: 0.5
  target_kl: 1.0              # not tuned: added after the standard run's 100k training on seed 3
                              # diverged to a NaN policy mean without it (and 100k scored below 20k on 3
                              # of 4 seeds). SB3 ends an update's epochs once a minibatch's approx KL
                              # passes 1.5 x this. The tuned lr moves far per update (median approx KL
                              # 0.3-0.5 per update, train.diagnostics update_approx_kl), so the guard
                              # ends about a third of the epochs by 20k and 60 % over 100k, and the
                              # policy's std stays near 0.04-0.06 instead of falling to 0.02; 0.05
                              # stopped nearly every update after one epoch (seed 3: 20k return 1.64
                              # against 4.06). docs/experiments.md, 2026-12-24.
  policy_kwargs:
    squash_output: true       # tanh-squashed Gaussian (needs gSDE): no mean past a bound
    log_std_init: -2.52       # a narrow start: wider ones drifted to the bound
    features_extractor_kwargs:
      cnn_output_dim: 256     # CombinedExtractor's default
    net_arch:
      pi: [64, 64]
      vf: [64, 64]

SliceCucumber-v0:
  <<: *slice-defaults

SliceTomato-v0:
  <<: *slice-defaults
