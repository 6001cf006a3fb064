# The whole pipeline in about a minute (tests/test_reproduce.py): tiny episodes and budgets. The
# numbers mean nothing; the point is that every stage runs and writes its files.
defaults:
  - paper
  - _self_

name: quick
description: pipeline smoke test (2 episodes x 20 s per run, 5 denoising steps, a small U-Net)
seeds: [0]
train_overrides: [experiment=quick, env.episode_s=20.0, train.episodes=2, train.warmup_frames=10,
                  train.checkpoint_every=0, train.progress=false]
agent_overrides:
  diffusion_td3: [agent.diffusion.n_steps=5, "agent.diffusion.channels=[16,32]", agent.diffusion.embed_dim=32]
fig3:
  start_steps: 2
  steps: 5
fig4:
  window: 1
fig5:
  seeds: 1
fig6:
  n_starts: 1
table2:
  seeds: 1
  episodes: 1
results_md: ${out_dir}/RESULTS.md
docs_dir: null
