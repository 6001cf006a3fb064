# The largest reproduction that fits a working session on the project's 2-core CPU, RESULTS.md:
# 18 training runs (2 agents x 3 sea states x 3 seeds) of 48 episodes of the paper's 1000 s (16 envs:
# three rounds of 16 episodes, 48,000 frames, 16 % of the paper's 300,000; 0.5 updates per frame, the
# paper: 1), and Table II with the S-surface policy of each sea state (autopilot swapped at
# evaluation). The replay buffer holds every frame of a run (train.buffer_size=48000, about 0.25 GB
# per checkpoint). With train_jobs=2 (two runs side by side): 83 min of training and 23 min of
# experiments on 2026-12-24 (commit bc8c0f0, BENCHMARKS.md); about 2.5 h on 2026-12-18 (slower VM state).
defaults:
  - paper
  - _self_

name: large
description: 18 runs of 48 episodes x 1000 s (16 envs, 0.5 updates per frame), 3 seeds; about 2 h with train_jobs=2
seeds: [0, 1, 2]
train_overrides: [device=cpu, env.n_envs=16, env.episode_s=1000.0, env.compile_physics=true, train.episodes=48,
                  train.warmup_frames=2000, train.updates_per_step=0.5, train.checkpoint_every=16,
                  train.buffer_size=48000, train.progress=false, eval.record=false,
                  env.hold_when_stopped=false]   # as its committed runs were trained (before the hold)
fig4:
  window: 16                     # one round of the 16 envs' episodes
  final_frac: 0.333              # the last round
fig5:
  seeds: 3
  episodes: 1
fig6:
  n_starts: 2
table2:
  policy: shared
  seeds: 3
  episodes: 1
