# Smoke sweep: does the whole machine work? Random search over the latent size and λ,
# 2 seeds x 40 episodes per trial, 4 trials two at a time, with the paired baseline, then
# the top 2 raced against the baseline on fresh seeds: rounds of 4 seeds, up to 8.
# Far too short for results (40 episodes; the first round's 4 seeds cannot decide at
# α 0.025 each, the second's 8 can only on a clear case); it shows the whole machine
# working. `make run` runs it.
name: smoke
seeds: 2
scenario: {env_id: LunarLander-v3, obs_noise_std: 0.01}
ae: {max_steps: 300, dataset_size: 4000, validation_size: 500}
budget: {episodes: 40}
metrics: {window: 20, eval_episodes: 2}
space:
  ae.latent_dim: {type: int, low: 2, high: 12}
  ae.contractive_lambda: {type: float, low: 1.0e-6, high: 1.0e-2, log: true}
search: {sampler: random, num_samples: 4, max_concurrent: 2, seed: 0}
objective: {metric: auc, mode: max}
confirm: {top: 2, round_seeds: 4, max_seeds: 8}
baseline: true
report_every: 10
