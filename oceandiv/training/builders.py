"""``make_*`` factories that turn a composed Hydra config into library objects.

Recipes call these; every piece is also usable by hand (see the README and notebooks).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from oceandiv.config import check_against, controller_from_cfg, resolve_device, sea_state_from_cfg, to_dict
from oceandiv.envs.data_collection import DataCollectionEnv, config_from_dict
from oceandiv.physics.acoustics import AcousticChannel

__all__ = ["resolve_dtype", "make_env"]

_DTYPES = {"float32": torch.float32, "float64": torch.float64}


def resolve_dtype(name: str) -> torch.dtype:
    if name not in _DTYPES:
        raise ValueError(f"env.dtype must be one of {sorted(_DTYPES)}, got {name!r}")
    return _DTYPES[name]


def make_env(cfg: Mapping[str, Any], n_envs: int | None = None, seed: int | None = None,
             device: str | torch.device | None = None) -> DataCollectionEnv:
    """The data-collection env of a composed config (groups ``env``, ``sea_state``, ``controller``).

    ``n_envs``, ``seed`` and ``device`` override ``env.n_envs``, ``seed`` and ``device``."""
    env_cfg = to_dict(cfg["env"])
    n = int(env_cfg.pop("n_envs", 1) if n_envs is None else n_envs)
    env_cfg.pop("n_envs", None)
    if n < 1:
        raise ValueError(f"env.n_envs must be >= 1, got {n}")
    dtype = resolve_dtype(env_cfg.pop("dtype", "float32"))
    compile_ = bool(env_cfg.pop("compile_physics", False))
    channel = AcousticChannel(**check_against(AcousticChannel, env_cfg.pop("channel", {}) or {}, "env.channel"))
    task = config_from_dict(env_cfg)
    return DataCollectionEnv(
        task, sea_state=sea_state_from_cfg(cfg["sea_state"]),
        controller=controller_from_cfg(cfg["controller"], dt=task.physics_dt_s), channel=channel,
        batch_size=(n,), seed=int(cfg.get("seed", 0) if seed is None else seed),
        device=resolve_device(cfg.get("device", "auto") if device is None else device), dtype=dtype,
        compile_physics=compile_)
