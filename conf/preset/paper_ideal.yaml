# paper_es's budget in the ideal sea (no waves, no current): both agents trained for 300 episodes x
# 1000 s (300,000 frames), two training seeds, and the ideal-sea experiments (Figs. 3, 5, 6 and a
# Table II row set the paper does not give: it reports ES and VES only) on those runs. Same settings
# as paper_es (30 envs in a collector worker, 0.5 updates per frame). With paper_es and paper_ves it
# covers Fig. 4's three sea states at the paper's episode budget.
# Its RESULTS file is docs/RESULTS_paper_ideal.md, its figures docs/figures/paper_ideal/.
# All 8 runs (seeds 0-3; Table II and Figs. 3, 5, 6 use seeds 0-1 / seed 0, Fig. 4 all four) trained at
# 0ee478c by `reproduce.py preset=paper_ideal train_jobs=2 out_dir=results/paper_ideal_v2` (resumed over
# three sessions), the experiments at cc381f1 (`train=false`). The older report's runs (47fc5b6-b37c1eb)
# are in git history.
defaults:
  - paper_es
  - _self_

name: paper_ideal
seeds: [0, 1]
description: 8 runs of 300 episodes x 1000 s in the ideal sea (30 envs in a worker process, 0.5 updates per frame), 2 seeds (4 for Fig. 4); 2.1-2.6 h a diffusion-TD3 run and 0.5-1.1 h a TD3 run, two side by side on 2 cores (2026-12-25, BENCHMARKS.md)
sea_states: [ideal]
fig4:
  seeds: [0, 1, 2, 3]
fig3:
  sea_state: ideal
fig5:
  sea_state: ideal
fig6:
  sea_state: ideal
table2:
  sea_states: [ideal]
results_md: docs/RESULTS_paper_ideal.md
docs_dir: docs/figures/paper_ideal
