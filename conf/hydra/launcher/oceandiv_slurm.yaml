# Slurm sweeps: hydra-submitit-launcher's `submitit_slurm` (optional extra: pip install -e '.[distributed]')
# with values sized for one oceandiv training run per Slurm job (one job array per sweep):
#   python recipes/train.py -m hydra/launcher=oceandiv_slurm hydra.launcher.partition=<partition> \
#       controller=s_surface,pid,smc sea_state=es,ves seed=0,1,2
# Every key of the plugin's SlurmQueueConf can be set as hydra.launcher.<key>
# (hydra/launcher=submitit_slurm is the plugin's config with its own defaults: 60-minute jobs).
defaults:
  - submitit_slurm
  - _self_

# minutes. The paper's 300 x 1000 s protocol took ~7 h on its GPU machine; on CPU (no gpus_per_node here)
# the paper defaults took 10.3-11.3 h on our VM (BENCHMARKS.md), or 1.3-2.6 h with env.n_envs=30
# env.compile_physics=true collector=process (preset paper_es's settings). A job at the limit is killed.
timeout_min: 1440
cpus_per_task: 4          # one training process (threads=1) plus headroom; raise it for collector=ray on the node
mem_gb: 16
max_num_timeout: 0        # requeues after a timeout; keep 0 unless the job passes resume=<checkpoint>
setup: null               # shell lines run before the job, e.g. ["source .venv/bin/activate"]
