# Data collection in worker processes on this machine: TorchRL's Collector(backend="process"), i.e. a
# MultiAsyncCollector (sync: false) or MultiSyncCollector (sync: true), num_workers workers each
# running a batched env of env.n_envs envs and the same policy; weights are synced after every round
# of updates (TorchRL's MultiProcessWeightSyncScheme). No extra installs.
# With sync: false a worker collects the next batch while the learner updates on the last one, so on
# a 2-core machine collection and learning overlap (README "Performance"; benchmarks/bench_train.py --overlap).
# Validated by oceandiv.training.distributed.CollectorSettings.
#   python recipes/train.py collector=process                          # one worker, overlapped
#   python recipes/train.py collector=process collector.num_workers=3 collector.sync=true
backend: process
num_workers: 1          # worker processes; a batch = env.n_envs x train.steps_per_batch frames of one worker
sync: false             # false: overlap collection with the updates | true: one batch of every worker per round
device: cpu             # the workers' env + policy device (cpu | cuda | cuda:N)
