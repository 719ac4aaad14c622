# The paper's experiment: latent sizes 2, 4 and 12 at λ = 1e-4, σ = 0.01, under
# σ_env = 0.01, each against the paired DQN baseline on the same 8 seeds, 1000 episodes.
# Answers: does any latent size reach the threshold in fewer episodes than the baseline?
# 3 trials + 1 baseline, each about 20 minutes of one core here: about 50 minutes on
# 2 cores (measured: docs/results.md).
name: paper
seed: 0
seeds: 8
scenario: {env_id: LunarLander-v3, obs_noise_std: 0.01}
ae: {contractive_lambda: 1.0e-4, noise_std: 0.01}
budget: {episodes: 1000}
space:
  ae.latent_dim: {type: grid, values: [2, 4, 12]}
search: {max_concurrent: 2, seed: 0}
objective: {metric: episodes_to_threshold, mode: min}
baseline: true
report_every: 25
