# The paper's experiments (Figs. 3-7, Table II) in one command (recipes/reproduce.py, make reproduce):
#   python recipes/reproduce.py                      # preset=paper: the paper's budget (days on a CPU)
#   python recipes/reproduce.py preset=medium        # about 60-90 min on one core
#   python recipes/reproduce.py preset=quick         # minutes: the pipeline's smoke test
#   python recipes/reproduce.py preset=quick stages=[fig4,table2]     # some stages only
#   python recipes/reproduce.py preset=paper plan_only=true            # list the runs and their budget
#   python recipes/reproduce.py preset=large train_jobs=2              # two runs at a time (2 cores)
#   python recipes/reproduce.py preset=paper_es train_jobs=2           # the paper's 300 episodes, ES, 2 seeds (1.3-1.9 h per seed)
#   python recipes/reproduce.py preset=paper_ves train_jobs=2          # the same in VES
# Training runs a stage needs are trained first; finished runs and up-to-date stages are skipped,
# so an interrupted reproduction continues where it stopped. See oceandiv/experiments/pipeline.py.
defaults:
  - _self_
  - preset: paper

out_dir: results/${preset.name}   # runs/, one folder per stage, manifest.json
stages: [fig3, fig4, fig5, fig6, table2, results]
train: true            # false: fail on a missing training run instead of training it
train_jobs: 1          # training runs at once, one process each (e.g. the number of free cores)
force: false           # recompute the requested stages and, with train=true, retrain their runs
plan_only: false       # true: list the training runs the stages need (and which exist), do nothing
device: cpu            # of the experiments (training runs take theirs from the run config)
threads: 1

hydra:
  run:
    dir: ${out_dir}/logs/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
