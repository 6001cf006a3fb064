# Diffusion-augmented TD3 (the paper's method, Algorithm 1): K diffusion candidates ranked by the TD3 critic.
defaults:
  - td3
  - _self_

name: diffusion_td3
warmup: policy            # replay seeded with diffusion-generated transitions (Algorithm 1, line 1)
diffusion:
  n_candidates: 5         # K
  horizon: 1              # action chunk length H; the training loop needs 1 (its replay buffer stores single actions)
  n_steps: 50             # denoising steps at decision time
  method: ddpm            # ddpm (strided ancestral) | ddim
  ddim_eta: 0.0           # DDIM stochasticity in [0, 1] (Song et al. 2021 eq. 12; 0: deterministic); ddpm ignores it
  train_steps: 1000       # T
  beta_start: 1.0e-4
  beta_end: 0.02
  channels: [64, 128]     # U-Net widths of the two levels
  embed_dim: 256          # state / time embedding
  time_hidden: 1024       # time-MLP hidden width (Diffusion Policy's 4 x embed_dim); 256 = Table I's diffusion
                          #   hidden size: 25 % cheaper U-Net updates, learned a little worse here (README)
  precondition: gaussian_prior  # gaussian_prior: eps = c(t) x_t + U-Net (proposals start as N(0, prior_std^2),
                          #   not box corners; oceandiv/modules/precondition.py) | none: the paper's plain eps U-Net
  prior_std: 0.5          # std of that Gaussian action prior
  lr: 1.0e-4
  batch_size: 32
  target: q_best          # q_best (default): the better, by the critic, of the replay action and the TD3 actor's
                          #   (oceandiv/objectives/diffusion.py) | replay (the paper) | q_improved (DIPO's target, not
                          #   written back to the buffer) | q_weighted (QVPO)
  q_eta: 0.05             # step size of the Q-improved targets
  noise_scale_start: 1.0  # sigma_t of the proposal: decays over training (paper eq. 5)
  noise_scale_end: 0.2
  noise_decay_frames: 200000
  select_reduce: min      # min | mean | first over the twin critics
  select_mode: argmax     # argmax (paper eq. 7) | softmax over Q
  select_temperature: 1.0
  include_actor: false    # also offer the TD3 actor's action as candidate K+1
  compile: false          # torch.compile the sampler's U-Net body: ~2x faster decisions on CPU, ~15 s of
                          #   compilation per batch shape (benchmarks/bench_policy.py --compile)
