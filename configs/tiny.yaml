# A few seconds end to end: for trying the CLI, not for results.
seeds: 2
scenario: {env_id: LunarLander-v3, obs_noise_std: 0.01}
ae: {latent_dim: 4, max_steps: 300, dataset_size: 2000, validation_size: 500}
budget: {episodes: 10}
metrics: {window: 5, eval_episodes: 2}
