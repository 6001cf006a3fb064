# Sweeps on Ray: hydra-ray-launcher's `ray` launcher (optional extra: pip install -e '.[distributed]').
# Each run of the sweep is one Ray task, on a new local instance (address: local) or on a running
# cluster (hydra.launcher.ray.init.address=auto or ray://host:10001):
#   python recipes/train.py -m hydra/launcher=oceandiv_ray hydra.launcher.ray.init.address=auto \
#       controller=s_surface,pid,smc sea_state=es,ves seed=0,1,2
# A run that itself uses collector=ray joins the same Ray runtime (its workers are actors there,
# so reserve their CPUs: runs x (1 + collector.num_workers)).
defaults:
  - ray
  - _self_

ray:
  init:                   # ray.init arguments
    address: local        # local: start a new local instance (null would join RAY_ADDRESS or a `ray start` cluster) | auto | ray://host:10001
    num_cpus: null        # local instance only (null: all cores)
    include_dashboard: false
    # the plugin sets a default when the key is absent, which ray.init refuses when it connects to a
    # running cluster (address=auto or ray://...): an explicit null keeps it out
    object_store_memory: null
  remote:                 # ray.remote options of each run's task
    num_cpus: 1
