# A local check of the Slurm path: hydra-submitit-launcher's `submitit_local` runs each job of the
# sweep as a subprocess of this machine, through submitit like on Slurm (optional extra:
# pip install -e '.[distributed]'):
#   python recipes/train.py -m hydra/launcher=oceandiv_local experiment=quick seed=0,1
defaults:
  - submitit_local
  - _self_

timeout_min: 60
cpus_per_task: 1          # threads=1: one core per training process
gpus_per_node: 0
mem_gb: 4
