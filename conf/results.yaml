# RESULTS.md from a results directory (recipes/results.py).
defaults:
  - _self_
  - override hydra/job_logging: disabled

results_dir: ???          # e.g. results/medium (written by recipes/reproduce.py)
out: null                 # the report's path; null: where the reproduction's preset writes it (manifest preset.results_md)
docs_dir: preset          # figures are copied here and linked; preset: the reproduction's (manifest preset.docs_dir);
                          #   null links them inside results_dir

hydra:
  output_subdir: null
  run:
    dir: .
