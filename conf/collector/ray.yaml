# Ray-backed data collection: TorchRL's Collector(backend="ray") with num_workers remote workers, each
# running a batched env of env.n_envs envs and the same policy; weights are synced after every round of
# updates. Needs the optional extra: pip install -e '.[distributed]' (make install-distributed).
# Validated by oceandiv.training.distributed.CollectorSettings (README "Scaling out").
#   python recipes/train.py collector=ray collector.num_workers=4                   # local Ray instance
#   python recipes/train.py collector=ray collector.address=auto collector.num_workers=32   # a running cluster
backend: ray
num_workers: 2          # Ray actors; a batch = num_workers x env.n_envs x train.steps_per_batch frames (sync: true)
sync: true              # true: one batch of every worker per round | false: each worker's batch when ready
address: null           # null: start a new local Ray instance (ray.init(address="local")) | auto | host:port | ray://host:10001 (join a cluster)
num_cpus: null          # CPUs of the local instance (null: num_workers x cpus_per_worker); ignored with address
cpus_per_worker: 1.0    # Ray resources reserved by each worker
gpus_per_worker: 0.0
device: cpu             # the workers' env + policy device (cpu | cuda: the worker's own GPU, as Ray numbers it from 0)
init_kwargs: {}         # further ray.init arguments, added with +: +collector.init_kwargs.namespace=oceandiv (the empty dict takes no plain override)
