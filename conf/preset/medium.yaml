# A real but small reproduction: about 60-90 min on one core of the project's 2-core CPU (RESULTS.md
# comes from the larger `large` preset). 12 training runs (2 agents x 3 sea states x 2 seeds) of 48 episodes x 200 s
# (4 envs, 9,600 frames, 0.25 updates per frame; the paper: 300,000 frames, 1 update per frame), and
# Table II with the S-surface policy of each sea state (autopilot swapped at evaluation), which
# saves the 8 runs per_controller would need. train.buffer_size=10000 holds every frame of a run (as the
# default 300,000 would) in a 10,000-row instead of a 300,000-row preallocated storage (memory).
defaults:
  - paper
  - _self_

name: medium
description: 12 runs of 48 episodes x 200 s (4 envs, 0.25 updates per frame), 2 seeds; about 60-90 min on one core
seeds: [0, 1]
train_overrides: [device=cpu, env.n_envs=4, env.episode_s=200.0, env.compile_physics=false, train.episodes=48,
                  train.warmup_frames=400, train.updates_per_step=0.25, train.checkpoint_every=8, train.buffer_size=10000,
                  train.progress=false, eval.record=false]
fig3:
  start_steps: 60
  steps: 40
fig4:
  window: 4
  final_frac: 0.25
fig5:
  seeds: 3
  episodes: 1
fig6:
  n_starts: 2
table2:
  policy: shared
  seeds: 3
  episodes: 1
