# the baseline (σ_env 0.01): no candidate decided better than its scenario's baseline in the race (sweep 'study'; auc Δ [bounds], 99.3 % sequence each (95 % for all 7 at once), δ 27):
#   paper-latent-4: undecided, +10.2 [-7.6, +27.2], 64 seeds
#   search-2: equivalent (no effect larger than ±27), -0.1 [-21.2, +21.0], 48 seeds
#   paper-latent-2: equivalent (no effect larger than ±27), marginal: only 38 % of 200 other sign-flip sets give it, -2.4 [-26.97, +21.3], 48 seeds
#   search-3: equivalent (no effect larger than ±27), -4.5 [-24.1, +16.5], 64 seeds
#   search-1: equivalent (no effect larger than ±27), -9.2 [-26.0, +7.7], 64 seeds
#   search-rollouts: undecided, -12.8 [-28.9, +3.2], 64 seeds
#   paper-latent-12: worse, -60.7 [-89.4, -29.7], 48 seeds
seed: 0
seeds: 4
arm: baseline
scenario:
  env_id: LunarLander-v3
  obs_noise_std: 0.01
  backend: gymnasium
ae:
  latent_dim: 4
  hidden_dim: 64
  contractive_lambda: 0.0001
  noise_std: 0.01
  lr: 0.001
  batch_size: 64
  patience: 1000
  max_steps: 5000
  eval_every: 100
  dataset_size: 20000
  validation_size: 1000
  bounds: env
dqn:
  hidden_sizes:
  - 64
  - 64
  lr: 0.0005
  gamma: 0.99
  tau: 0.001
  batch_size: 64
  buffer_size: 100000
  learn_every: 4
  eps_start: 1.0
  eps_end: 0.01
  eps_decay: 0.995
budget:
  episodes: 1000
  max_env_steps: null
metrics:
  threshold: 200.0
  window: 100
  eval_episodes: 10
