# @package _global_
# The README's main job (make demo): a few minutes of diffusion-TD3 on this CPU, then evaluation
# against the greedy baseline, a training-curve PNG and a rerun recording of one episode.
defaults:
  - override /sea_state: es
  - override /agent: diffusion_td3

device: cpu
env:
  n_envs: 4
  episode_s: 200.0
  compile_physics: false
train:
  episodes: 16
  warmup_frames: 400
  checkpoint_every: 8
eval:
  episodes: 1
  seeds: 2
  record: true
hydra:
  run:
    # a resume of the demo run writes its Hydra files to demo_out/train/resumes/<stamp>, as config.yaml does
    dir: ${oceandiv_run_dir:${resume},demo_out/train,${now:%Y-%m-%d_%H-%M-%S}}
