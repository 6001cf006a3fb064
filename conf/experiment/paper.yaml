# @package _global_
# The paper's protocol (Table I, III-B): 300 episodes of 1000 s, one env, 50-step DDPM decisions.
env:
  n_envs: 1
  episode_s: 1000.0
  compile_physics: true
train:
  episodes: 300
  warmup_frames: 1000
  checkpoint_every: 10
eval:
  episodes: 5
  seeds: 3
