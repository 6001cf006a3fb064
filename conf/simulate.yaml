# Closed-loop simulation demo (recipes/simulate.py): REMUS 100s tracking a reference schedule.
defaults:
  - sea_state: es
  - controller: s_surface
  - _self_
  - override hydra/job_logging: disabled

threads: 1          # torch intra-op threads (0: torch default); 1 is fastest for these small ops
seed: 0
device: cpu
n_auv: 2
duration_s: 120.0
physics_dt_s: 0.05
water_depth_m: 60.0
start_depth_m: 20.0
rpm: 1200.0
step_at_s: 10.0     # 30 deg heading step and 10 m dive
second_at_s: 70.0   # reversal: to -15 deg and back up 5 m
out_dir: demo_out/simulate

# Results go to out_dir; Hydra leaves no outputs/<date>/<time> folder behind.
hydra:
  output_subdir: null
  run:
    dir: .
