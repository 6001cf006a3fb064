"""Spec pieces shared by the oceandiv environments."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Composite

__all__ = ["done_spec", "step_action", "reset_mask"]


def done_spec(n_envs: int, device) -> Composite:
    """Root ``done`` / ``terminated`` / ``truncated`` flags ``[n_envs, 1]`` (bool)."""
    def flag():
        return Categorical(2, (n_envs, 1), dtype=torch.bool, device=device)
    return Composite(done=flag(), terminated=flag(), truncated=flag(), shape=(n_envs,), device=device)


def reset_mask(tensordict: TensorDictBase | None, n_envs: int, started: bool, env: str) -> torch.Tensor | None:
    """The ``_reset`` mask ``[n_envs]`` of a reset's input, None when it resets every env (no mask, or
    the first reset with an all-true one). A first reset (``started`` False) with a partial mask is
    refused, naming ``env``: TorchRL merges only the masked envs' outputs, and the others have no
    episode yet."""
    if tensordict is None or "_reset" not in tensordict.keys():
        return None
    mask = tensordict["_reset"].reshape(n_envs)
    if started:
        return mask
    if not bool(mask.all()):
        raise ValueError(f"the first reset of a {env} must reset all {n_envs} envs; its '_reset' mask selects "
                         f"{int(mask.sum())} (call reset() without one)")
    return None


def step_action(tensordict: TensorDictBase, key) -> torch.Tensor:
    """``tensordict[key]``, the action a step reads; KeyError naming ``key`` and the keys the input
    holds when it is absent (e.g. a policy writing ``"action"`` for a multi-agent env's
    ``("agents", "action")``), where tensordict's ``get`` returns None."""
    action = tensordict.get(key, None)
    if action is None:
        held = ", ".join(sorted(map(repr, tensordict.keys(True, True))))
        raise KeyError(f"the step input has no action {key!r}; it holds {held}")
    return action
