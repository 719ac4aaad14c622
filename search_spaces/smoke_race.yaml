# Smoke racing search: does the search that races work end to end? Random proposals of
# the latent size and λ, raced as they come against the paired baseline: rounds of 4
# fresh seeds x 40 episodes shared by the round's configs and the baseline, up to 8
# seeds a config, at most 2 configs a round, 4 configs in all (α 0.05 over the 4). Far
# too short for results (40 episodes; only a clear case can be decided at 8 seeds); it
# shows the racing search working. `make run-race` runs it.
name: smoke-race
seeds: 2
scenario: {env_id: LunarLander-v3, obs_noise_std: 0.01}
ae: {max_steps: 300, dataset_size: 4000, validation_size: 500}
budget: {episodes: 40}
metrics: {window: 20, eval_episodes: 2}
space:
  ae.latent_dim: {type: int, low: 2, high: 12}
  ae.contractive_lambda: {type: float, low: 1.0e-6, high: 1.0e-2, log: true}
search:
  sampler: random
  num_samples: 4
  max_concurrent: 3
  seed: 0
  race: {round_seeds: 4, max_seeds: 8, alpha: 0.05, delta: 20}
baseline: true
report_every: 10
