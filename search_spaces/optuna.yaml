# The question aesweep exists for: with which autoencoder settings, if any, does the
# latent make DQN learn faster under σ_env = 0.01? TPE over the latent size, the
# contractive λ, the denoising σ and the states the autoencoder learns from
# (ae.bounds); ASHA stops trials whose AUC so far trails the others. The objective is
# AUC (mean return over the budget), which never saturates: under σ_env 0.01 most seeds
# never reach the threshold, so episodes to threshold would be a flat objective.
# The top 3 are then raced against the baseline on fresh seeds x 1000 episodes (rounds of
# 16 seeds, up to 64) until each is decided better, worse or equivalent (±20 AUC points)
# at α 0.05 over the three: the race's figures are the ones to quote.
# Wall time on the project's 2-core machine (2026-12-13): the search 49 minutes (30
# trials + the baseline, two at a time; ASHA stopped 8 at 150 episodes and 6 at 300).
# Results: docs/results.md and docs/results/optuna/.
name: optuna
seed: 0
seeds: 4
scenario: {env_id: LunarLander-v3, obs_noise_std: 0.01}
budget: {episodes: 600}
space:
  ae.latent_dim: {type: int, low: 1, high: 16}
  ae.contractive_lambda: {type: float, low: 1.0e-6, high: 1.0e-1, log: true}
  ae.noise_std: {type: float, low: 1.0e-3, high: 0.3, log: true}
  ae.bounds: {type: choice, values: [env, paper, rollouts]}
search: {sampler: tpe, num_samples: 30, max_concurrent: 2, seed: 0}
objective: {metric: auc, mode: max}
scheduler: {type: asha, metric: auc, mode: max, grace_period: 150, max_t: 600,
            reduction_factor: 2}
confirm: {top: 3, round_seeds: 16, max_seeds: 64, episodes: 1000}
baseline: true
report_every: 25
