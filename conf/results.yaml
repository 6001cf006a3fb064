# RESULTS.md from a results directory (recipes/results.py).
defaults:
  - _self_
  - override hydra/job_logging: disabled

results_dir: ???          # e.g. results/medium (written by recipes/reproduce.py)
out: RESULTS.md
docs_dir: docs/figures    # figures are copied here and linked; null links them inside results_dir

hydra:
  output_subdir: null
  run:
    dir: .
