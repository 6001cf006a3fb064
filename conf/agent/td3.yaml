# Plain TD3 baseline (Fujimoto et al. 2018) with Gaussian exploration; paper Table I hyper-parameters.
name: td3
history_length: 10        # L of the state encoding s_t (paper eq. 3); shared with diffusion_td3
gamma: 0.97
lr_actor: 1.0e-3
lr_critic: 1.0e-3
batch_size: 64
policy_delay: 2           # actor and target updates every 2 critic updates
tau: 0.005
policy_noise: 0.2         # target-policy smoothing noise ...
noise_clip: 0.5           # ... clipped at c = 0.5
actor_hidden: [128, 128, 128]
critic_hidden: [128, 128]
exploration_sigma: 0.3    # Gaussian exploration noise, annealed linearly (td3 only: diffusion_td3 explores by agent.diffusion.noise_scale_*)
exploration_sigma_end: 0.05
exploration_anneal_frames: 200000
warmup: random            # replay seeding before learning: uniform random actions (train.warmup_frames, rounded up to whole collector batches)
