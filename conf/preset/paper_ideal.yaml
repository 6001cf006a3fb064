# paper_es's budget in the ideal sea (no waves, no current): both agents trained for 300 episodes x
# 1000 s (300,000 frames), two training seeds, and the ideal-sea experiments (Figs. 3, 5, 6 and a
# Table II row set the paper does not give: it reports ES and VES only) on those runs. Same settings
# as paper_es (30 envs in a collector worker, 0.5 updates per frame). With paper_es and paper_ves it
# covers Fig. 4's three sea states at the paper's episode budget.
# Its RESULTS file is docs/RESULTS_paper_ideal.md, its figures docs/figures/paper_ideal/.
# Seed 0 trained at 47fc5b6, seed 1 at b234b4b (`preset.seeds=[0,1]`, seed 0's runs skipped as done).
# Fig. 4's curves have a third seed (fig4.seeds), trained at 699bbce by `reproduce.py preset=paper_ideal
# 'preset.seeds=[2]' 'stages=[fig4]' out_dir=results/paper_ideal_s2 train_jobs=2` after the VM had lost
# the checkpoints of seeds 0 and 1; its runs were moved into results/paper_ideal/runs/ beside the
# curves of seeds 0 and 1 copied back from docs/figures/paper_ideal/data/runs/, then `stages=[fig4,results]`.
# A fourth seed likewise (`'preset.seeds=[3]' 'preset.fig4.seeds=[3]' 'stages=[fig4]'
# out_dir=results/paper_ideal_s3`), started at b37c1eb and resumed at b37c1eb in the next session, so
# that its runs draw as seeds 0-2 did (the seeding changes of 419ad67 came in between).
# Fig. 4 reads training curves only; the other stages stay at two seeds (Figs. 3, 5, 6: seed 0).
# The committed report's manifest (trained before this count was corrected) says "6 runs": it ran 8.
defaults:
  - paper_es
  - _self_

name: paper_ideal
seeds: [0, 1]
description: 8 runs of 300 episodes x 1000 s in the ideal sea (30 envs in a worker process, 0.5 updates per frame), 2 seeds (4 for Fig. 4); 1.3-2.6 h a seed with train_jobs=2 on 2 cores (VM-dependent, BENCHMARKS.md)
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
