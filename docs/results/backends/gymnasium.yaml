seed: 0
seeds: 8
arm: baseline
scenario: {env_id: LunarLander-v3, obs_noise_std: 0.0, backend: gymnasium}
budget: {episodes: 1000}
