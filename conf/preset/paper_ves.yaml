# paper_es's budget in VES: both agents trained for 300 episodes x 1000 s (300,000 frames)
# in the very extreme sea, one training seed, and the VES experiments (Figs. 3-6, Table II's VES rows)
# on those runs. Same settings as paper_es (30 envs in a collector worker, 0.5 updates per frame).
# Measured with train_jobs=2 at commit f87c363, on the VM in its slow state: diffusion-TD3 2.34 h and
# TD3 1.13 h side by side, then 17 min of experiments (BENCHMARKS.md).
# Its RESULTS file is docs/RESULTS_paper_ves.md, its figures docs/figures/paper_ves/.
# One seed, set here because paper_es trains two: `preset=paper_ves preset.seeds=[0,1]` adds the second
# (about another 2.3 h for diffusion-TD3 on this VM), resuming seed 0's runs where they are trained.
defaults:
  - paper_es
  - _self_

name: paper_ves
seeds: [0]
description: 2 runs of 300 episodes x 1000 s in VES (30 envs in a worker process, 0.5 updates per frame), 1 seed; 1.3-2.6 h with train_jobs=2 on 2 cores (VM-dependent, BENCHMARKS.md)
sea_states: [ves]
fig3:
  sea_state: ves
fig5:
  sea_state: ves
fig6:
  sea_state: ves
table2:
  sea_states: [ves]
results_md: docs/RESULTS_paper_ves.md
docs_dir: docs/figures/paper_ves
