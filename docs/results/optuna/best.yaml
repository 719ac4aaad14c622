# best confirmed config of sweep 'optuna': trial bd183bf9, first on 8 fresh seeds (searched rank 3)
seed: 0
seeds: 4
arm: ae
scenario:
  env_id: LunarLander-v3
  obs_noise_std: 0.01
ae:
  latent_dim: 2
  hidden_dim: 64
  contractive_lambda: 0.0015834527427829746
  noise_std: 0.0022651839469255306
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
  episodes: 600
  max_env_steps: null
metrics:
  threshold: 200.0
  window: 100
  eval_episodes: 10
