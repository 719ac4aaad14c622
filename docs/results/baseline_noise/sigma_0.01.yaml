seed: 0
seeds: 4
arm: baseline
scenario: {env_id: LunarLander-v3, obs_noise_std: 0.01}
budget: {episodes: 1000}
