name: optuna
seed: 0
seeds: 4
scenario:
  env_id: LunarLander-v3
  obs_noise_std: 0.01
budget:
  episodes: 600
space:
  ae.latent_dim:
    type: int
    low: 1
    high: 16
  ae.contractive_lambda:
    type: float
    low: 1.0e-06
    high: 0.1
    log: true
  ae.noise_std:
    type: float
    low: 0.001
    high: 0.3
    log: true
  ae.bounds:
    type: choice
    values:
    - env
    - paper
    - rollouts
search:
  sampler: tpe
  num_samples: 30
  max_concurrent: 2
  seed: 0
objective:
  metric: auc
  mode: max
scheduler:
  type: asha
  metric: auc
  mode: max
  grace_period: 150
  max_t: 600
  reduction_factor: 2
confirm:
  top: 3
  seeds: 8
  episodes: 1000
baseline: true
report_every: 25
