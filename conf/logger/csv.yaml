# TorchRL CSVLogger: scalars under <run_dir>/<experiment>/scalars/*.csv
backend: csv
