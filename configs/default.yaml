# The paper's settings (every value here is also the default): one AE arm of 4 seeds,
# latent 4, 1000 episodes, σ_env = 0.01. About 10 minutes on one core here; with
# --baseline the paired baseline runs too (about twice as long).
seed: 0
seeds: 4
arm: ae
scenario: {env_id: LunarLander-v3, obs_noise_std: 0.01}
ae: {latent_dim: 4, contractive_lambda: 1.0e-4, noise_std: 0.01}
budget: {episodes: 1000}
