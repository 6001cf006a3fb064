# Record one episode for the rerun viewer (recipes/record.py); open it with `rerun <out>`.
#   python recipes/record.py checkpoint=outputs/<run>/checkpoints/last.pt out=runs/episode.rrd
#   python recipes/record.py checkpoint=... candidates_at=60     # + the K candidates per denoising stage at step 60
#   python recipes/record.py checkpoint=... sea_state=ves controller=pid   # other conditions
#   python recipes/record.py sea_state=es                         # no checkpoint: the greedy baseline
defaults:
  - _self_
  - sea_state: null
  - controller: null
  - override hydra/job_logging: disabled

checkpoint: null        # a training checkpoint (<run_dir>/checkpoints/last.pt); null: the greedy baseline
out: episode.rrd
png: true               # also <out>.png: a still of the episode drawn from the recording (oceandiv.viz.rrd_figure)
seed: 10000             # of the recorded env
steps: null             # null: a full episode
episode_s: null         # override the episode length (s)
candidates_at: null     # step at which the K candidates of each denoising stage are executed and drawn (diffusion agents)
candidate_steps: 30     # decisions each candidate is executed for
stages: [0.0, 0.5, 1.0] # denoising stages: fractions of the steps, or step indices
stage_output: x         # x: the sample after that step | x0: its clean prediction
threads: 1
device: cpu

hydra:
  output_subdir: null
  run:
    dir: .
