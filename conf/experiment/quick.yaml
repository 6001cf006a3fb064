# @package _global_
# Smallest end-to-end run (tests, smoke checks): seconds, not minutes.
device: cpu
env:
  n_envs: 2
  episode_s: 20.0
train:
  episodes: 4
  warmup_frames: 20
  checkpoint_every: 2
  buffer_size: 2000
  progress: false
agent:
  batch_size: 16
eval:
  episodes: 1
  seeds: 1
  record: false
