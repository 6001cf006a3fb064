# The paper's training budget for one sea state: both agents trained for 300 episodes x 1000 s
# (300,000 frames; the paper gives the 300 episodes, docs/DESIGN.md §5 the 1000 s) in ES, two training
# seeds, and the ES experiments (Figs. 3-6, Table II's ES rows) on those runs. What fits working
# sessions on the project's 2-core CPU: 30 envs side by side in a collector worker process
# (collector=process: collection overlaps the updates) and 0.5 updates per frame (the paper: one
# env; 1 update per frame, as read from Algorithm 1). Measured with train_jobs=2 (BENCHMARKS.md):
# seed 0 at commit 1a91305, diffusion-TD3 83 min and TD3 38 min side by side; seed 1 at d40836d,
# TD3 50 min beside diffusion-TD3, which then finished alone; then the experiments. Checkpoints
# hold the 300,000-frame replay buffer (about 1.4 GB each), so an interrupted run resumes exactly.
# Its RESULTS file is docs/RESULTS_paper_es.md, its figures docs/figures/paper_es/.
defaults:
  - paper
  - _self_

name: paper_es
description: 4 runs of 300 episodes x 1000 s in ES (30 envs in a worker process, 0.5 updates per frame), 2 seeds; 1.3-1.9 h per seed with train_jobs=2 on 2 cores (VM-dependent, BENCHMARKS.md)
seeds: [0, 1]
sea_states: [es]
# env.hold_when_stopped=false: the committed runs of paper_es, paper_ves and paper_ideal were trained
# before the autopilot held its integrators while hovering; the preset asks for them as they are
train_overrides: [experiment=paper, device=cpu, env.n_envs=30, collector=process, train.updates_per_step=0.5,
                  train.checkpoint_every=30, train.progress=false, eval.record=false, env.hold_when_stopped=false]
fig4:
  window: 30                     # one round of the 30 envs' episodes
  final_frac: 0.1                # the last round
fig5:
  seeds: 3
  episodes: 1
fig6:
  n_starts: 2
table2:
  sea_states: [es]
  policy: shared
  seeds: 3
  episodes: 1
results_md: docs/RESULTS_paper_es.md
docs_dir: docs/figures/paper_es
