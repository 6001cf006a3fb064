# Evaluate a trained checkpoint (recipes/evaluate.py) against the greedy baseline.
#   python recipes/evaluate.py checkpoint=outputs/<run>/checkpoints/last.pt episodes=2 seeds=3
#   python recipes/evaluate.py checkpoint=... sea_state=ves controller=pid   # other conditions
defaults:
  - _self_
  - sea_state: null
  - controller: null
  - override hydra/job_logging: disabled

checkpoint: ???        # required: <run_dir>/checkpoints/last.pt
episodes: 1            # per seed
seeds: 2               # evaluated as one batched env, streams (seed, 0 .. seeds-1)
seed: null             # null: the run's own evaluation seed (its seed + 10000, as train.py evaluated it)
episode_s: null        # override the episode length (s); null keeps the trained one
baseline: true         # also run the greedy policy on the same episodes
record: true           # rerun .rrd of one episode
threads: 1
device: cpu
out_dir: null          # default: <run_dir>/eval, or eval_<sea>_<controller>_seed<N>... for other conditions (eval_dir_name)

# Results go to out_dir; Hydra leaves no outputs/<date>/<time> folder behind.
hydra:
  output_subdir: null
  run:
    dir: .
