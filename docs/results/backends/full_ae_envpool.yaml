seed: 0
seeds: 16
arm: ae
scenario: {env_id: LunarLander-v3, obs_noise_std: 0.01, backend: envpool}
ae: {latent_dim: 12}
budget: {episodes: 1000}
