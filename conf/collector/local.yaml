# In-process data collection: one TorchRL Collector over the batched env (the default; no extra installs).
# Validated by oceandiv.training.distributed.CollectorSettings. Exact resume (env state + in-flight step).
backend: local
