seed: 0
seeds: 16
arm: ae
scenario: {env_id: LunarLander-v3, obs_noise_std: 0.01}
ae: {latent_dim: 12, max_steps: 1000}
budget: {episodes: 100}
