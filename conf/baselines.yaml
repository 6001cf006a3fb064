# Scripted baselines on the data-collection task (recipes/baselines.py).
#   python recipes/baselines.py policies=[greedy,random] episodes=2 seeds=4 sea_state=ves
defaults:
  - sea_state: es
  - controller: s_surface
  - env: data_collection
  - _self_
  - override hydra/job_logging: disabled

threads: 1          # torch intra-op threads (0: torch default); 1 is fastest for these small ops
seed: 0          # env i of the batch runs stream (seed, i)
seeds: 2         # number of seeds, run as one batched env
episodes: 1      # episodes per seed
policies: [greedy, random]
device: cpu
out_dir: results/baselines/${sea_state.name}_${controller.name}_s${seed}   # one folder per sea state, controller and seed: a rerun of those (other policies, episodes or env settings) writes over it
env:
  n_envs: ${seeds}  # the batch is the seeds (recipes/baselines.py refuses another env.n_envs)

# Results go to out_dir; Hydra leaves no outputs/<date>/<time> folder behind.
hydra:
  output_subdir: null
  run:
    dir: .
