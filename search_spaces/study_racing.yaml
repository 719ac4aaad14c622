# The study's question searched again as a race (issue 28, item 7): search_spaces/
# optuna.yaml's space (latent size, contractive λ, denoising σ, the states the
# autoencoder learns from) under σ_env = 0.01 and 1000 episodes, but each config TPE
# proposes is raced as it comes against the paired baseline (docs/race.md "The racing
# search"): rounds of 4 fresh seeds shared by the round's configs and the baseline, at
# most 2 configs a round (the shipped policy), each decided after each round at
# α 0.05 / 30, δ 27 (the study's margin), up to 64 seeds; a config whose mean Δ falls
# below δ/2 is dropped; the first config decided better ends the search.
#
# The committed study (docs/results.md) searched 30 configs x 4 seeds x 600 episodes
# (1.6 core-hours), then raced 7 configs to 64 seeds x 1000 episodes (14.3 core-hours),
# and found none better. Results of this one: docs/results.md, docs/results/study_racing/.
name: study-racing
seed: 0
scenario: {env_id: LunarLander-v3, obs_noise_std: 0.01}
budget: {episodes: 1000}
space:
  ae.latent_dim: {type: int, low: 1, high: 16}
  ae.contractive_lambda: {type: float, low: 1.0e-6, high: 1.0e-1, log: true}
  ae.noise_std: {type: float, low: 1.0e-3, high: 0.3, log: true}
  ae.bounds: {type: choice, values: [env, paper, rollouts]}
search:
  sampler: tpe
  num_samples: 30
  max_concurrent: 3
  seed: 0
  race: {round_seeds: 4, max_seeds: 64, alpha: 0.05, delta: 27, metric: auc}
# A round's 3 trials (2 configs and the baseline) at once on 2 cores: a round lasts about
# 1.5 trials' time, not 2.
resources: {cpus_per_trial: 0.66}
baseline: true
report_every: 25
