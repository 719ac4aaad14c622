# the baseline (σ_env 0.01): no candidate decided better than its scenario's baseline in the race (sweep 'study-racing'; auc Δ [bounds], 99.8 % sequence each (95 % for all 30 at once), δ 27):
#   config-9: undecided, dropped after 8 seeds (mean Δ below 13.5), +11.0 [−∞, +∞], 8 seeds
#   config-12: undecided, dropped after 8 seeds (mean Δ below 13.5), +9.9 [−∞, +∞], 8 seeds
#   config-8: undecided, dropped after 16 seeds (mean Δ below 13.5), +9.2 [-41.6, +53.6], 16 seeds
#   config-26: undecided, dropped after 4 seeds (mean Δ below 13.5), +8.5 [−∞, +∞], 4 seeds
#   config-13: undecided, dropped after 4 seeds (mean Δ below 13.5), +7.8 [−∞, +∞], 4 seeds
#   config-25: undecided, dropped after 8 seeds (mean Δ below 13.5), +7.3 [−∞, +∞], 8 seeds
#   config-18: undecided, dropped after 16 seeds (mean Δ below 13.5), +7.3 [-52.2, +58.2], 16 seeds
#   config-10: undecided, dropped after 16 seeds (mean Δ below 13.5), +6.0 [-60.9, +56.8], 16 seeds
#   config-16: undecided, dropped after 12 seeds (mean Δ below 13.5), +4.5 [−∞, +∞], 12 seeds
#   config-6: undecided, dropped after 12 seeds (mean Δ below 13.5), +3.6 [−∞, +∞], 12 seeds
#   config-17: undecided, dropped after 4 seeds (mean Δ below 13.5), -1.9 [−∞, +∞], 4 seeds
#   config-15: undecided, dropped after 8 seeds (mean Δ below 13.5), -5.4 [−∞, +∞], 8 seeds
#   config-2: undecided, dropped after 4 seeds (mean Δ below 13.5), -6.6 [−∞, +∞], 4 seeds
#   config-11: undecided, dropped after 4 seeds (mean Δ below 13.5), -7.2 [−∞, +∞], 4 seeds
#   config-21: undecided, dropped after 4 seeds (mean Δ below 13.5), -7.7 [−∞, +∞], 4 seeds
#   config-20: undecided, dropped after 4 seeds (mean Δ below 13.5), -9.4 [−∞, +∞], 4 seeds
#   config-5: undecided, dropped after 4 seeds (mean Δ below 13.5), -13.2 [−∞, +∞], 4 seeds
#   config-24: undecided, dropped after 4 seeds (mean Δ below 13.5), -16.5 [−∞, +∞], 4 seeds
#   config-27: undecided, dropped after 4 seeds (mean Δ below 13.5), -23.0 [−∞, +∞], 4 seeds
#   config-4: undecided, dropped after 4 seeds (mean Δ below 13.5), -29.0 [−∞, +∞], 4 seeds
#   config-22: undecided, dropped after 4 seeds (mean Δ below 13.5), -30.4 [−∞, +∞], 4 seeds
#   config-14: undecided, dropped after 4 seeds (mean Δ below 13.5), -31.9 [−∞, +∞], 4 seeds
#   config-28: undecided, dropped after 4 seeds (mean Δ below 13.5), -34.4 [−∞, +∞], 4 seeds
#   config-7: undecided, dropped after 4 seeds (mean Δ below 13.5), -35.8 [−∞, +∞], 4 seeds
#   config-19: undecided, dropped after 4 seeds (mean Δ below 13.5), -38.2 [−∞, +∞], 4 seeds
#   config-3: undecided, dropped after 4 seeds (mean Δ below 13.5), -39.2 [−∞, +∞], 4 seeds
#   config-23: undecided, dropped after 4 seeds (mean Δ below 13.5), -49.0 [−∞, +∞], 4 seeds
#   config-0: undecided, dropped after 4 seeds (mean Δ below 13.5), -79.1 [−∞, +∞], 4 seeds
#   config-29: undecided, dropped after 4 seeds (mean Δ below 13.5), -79.2 [−∞, +∞], 4 seeds
#   config-1: undecided, dropped after 4 seeds (mean Δ below 13.5), -83.7 [−∞, +∞], 4 seeds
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
