# TorchRL WandbLogger (needs `pip install wandb`; offline by default)
backend: wandb
offline: true
project: oceandiv
