"""Spec pieces shared by the oceandiv environments."""

from __future__ import annotations

import torch
from torchrl.data import Categorical, Composite

__all__ = ["done_spec"]


def done_spec(n_envs: int, device) -> Composite:
    """Root ``done`` / ``terminated`` / ``truncated`` flags ``[n_envs, 1]`` (bool)."""
    def flag():
        return Categorical(2, (n_envs, 1), dtype=torch.bool, device=device)
    return Composite(done=flag(), terminated=flag(), truncated=flag(), shape=(n_envs,), device=device)
