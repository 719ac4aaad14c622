name: study-racing
seed: 0
scenario:
  env_id: LunarLander-v3
  obs_noise_std: 0.01
budget:
  episodes: 1000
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
  max_concurrent: 3
  seed: 0
  race:
    round_seeds: 4
    max_seeds: 64
    alpha: 0.05
    delta: 27
    metric: auc
resources:
  cpus_per_trial: 0.66
baseline: true
report_every: 25
