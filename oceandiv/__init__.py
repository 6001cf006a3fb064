"""oceandiv: diffusion-augmented TorchRL framework for robust control of REMUS 100 AUVs.

Importing the package registers the gymnasium ids ``oceandiv/DataCollection-v0`` and
``oceandiv/Tracking-v0``.
"""

from oceandiv.envs.gym import register_envs

__version__ = "0.1.0"

register_envs()
