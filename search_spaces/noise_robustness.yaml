# Does the autoencoder help more as the observations get noisier? Three scenarios of
# observation noise (σ_env 0.01, 0.05, 0.1), each a grid of latent sizes against its own
# paired baseline. 3 x (3 trials + 1 baseline) of 4 seeds x 600 episodes: about 45 minutes
# on 2 cores here.
name: noise_robustness
seed: 0
seeds: 4
scenario: {env_id: LunarLander-v3}
budget: {episodes: 600}
space:
  ae.latent_dim: {type: grid, values: [2, 4, 12]}
scenarios: [0.01, 0.05, 0.1]
search: {max_concurrent: 2, seed: 0}
baseline: true
report_every: 25
