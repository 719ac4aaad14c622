# The paper's future work, done: which autoencoder settings make the augmented DQN reach
# the threshold soonest? TPE over the latent size, the contractive λ and the denoising
# σ; ASHA stops trials whose mean return so far trails the others. σ_env stays fixed.
# 30 trials of 4 seeds x 600 episodes, two at a time: about 1.5 hours here.
name: optuna
seed: 0
seeds: 4
scenario: {env_id: LunarLander-v3, obs_noise_std: 0.01}
budget: {episodes: 600}
space:
  ae.latent_dim: {type: int, low: 1, high: 16}
  ae.contractive_lambda: {type: float, low: 1.0e-6, high: 1.0e-1, log: true}
  ae.noise_std: {type: float, low: 1.0e-3, high: 0.3, log: true}
search: {sampler: tpe, num_samples: 30, max_concurrent: 2, seed: 0}
objective: {metric: episodes_to_threshold, mode: min}
scheduler: {type: asha, metric: auc, mode: max, grace_period: 150, max_t: 600,
            reduction_factor: 2}
baseline: true
report_every: 25
