"""History encoding of the policy input (the paper's §II-A, eq. 3).

``s_t = [o_t, flatten(o_{t-L}, ..., o_{t-1}), flatten(a_{t-L}, ..., a_{t-1})]`` with ``L = 10`` and
zeros for the steps before the episode start.

Design: the encoded state is the only memory. It is an observation entry *and* a state entry of
the environment (as TorchRL's ``StepCounter`` does with ``step_count``), so it travels in the
tensordict: ``step_mdp`` carries it to the next step, collectors and batched envs pass it back in,
snapshots and replay data hold it, and the transform keeps no per-env buffers of its own. Stored
layout (chosen so that one step is a single ``torch.cat`` of views)::

    [ o_t | o_{t-L}, ..., o_{t-1} | a_{t-L}, ..., a_{t-1} ]      (oldest first in each block)

At a step ``o_t`` moves into the observation history and the action found in the step's input
tensordict (the policy's action, after any inverse action transforms of the same
``TransformedEnv``; as the policy gave it, before the env clips it to [-1, 1] or ignores it for a
hovering AUV) moves into the action history. At a reset, the envs flagged in the ``"_reset"``
masks start again from ``[o_0, 0, ..., 0]``; the other envs keep their state.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

__all__ = ["HistoryEncoding", "unwrap"]


def unwrap(env):
    """The base env under any ``TransformedEnv`` wrappers."""
    while hasattr(env, "base_env"):
        env = env.base_env
    return env


class HistoryEncoding(Transform):
    """Append the last ``L`` observations and actions to the current observation (paper eq. 3).

    Args:
        history_length: ``L >= 1`` (the paper: 10).
        observation_key: ``o_t`` ``[*batch, (n_auv,) obs_dim]``.
        action_key: ``a_t`` ``[*batch, (n_auv,) action_dim]``.
        out_key: ``s_t`` ``[*batch, (n_auv,) obs_dim (L + 1) + action_dim L]``, same dtype as ``o_t``.

    Works on single- and multi-agent, batched or not, envs; place it outside or inside the workers
    of a ``SerialEnv`` / ``ParallelEnv``. Not usable on stored data (``forward`` raises): the state
    is computed during ``env.step`` / ``env.reset`` only.
    """

    invertible = False

    def __init__(
        self,
        history_length: int = 10,
        observation_key: NestedKey = ("agents", "observation"),
        action_key: NestedKey = ("agents", "action"),
        out_key: NestedKey = ("agents", "state"),
    ):
        if int(history_length) != history_length or history_length < 1:
            raise ValueError(f"history_length must be an integer >= 1, got {history_length!r}")
        super().__init__(in_keys=[observation_key], out_keys=[out_key])
        self.history_length = int(history_length)
        self.observation_key = observation_key
        self.action_key = action_key
        self.out_key = out_key

    # ------------------------------------------------------------------ sizes and specs
    def _dims(self) -> tuple[int, int]:
        """``(obs_dim, action_dim)`` from the parent's specs."""
        obs_spec = self.parent.full_observation_spec[self.observation_key]
        act_spec = self.parent.full_action_spec[self.action_key]
        return obs_spec.shape[-1], act_spec.shape[-1]

    @property
    def state_dim(self) -> int:
        """Size of ``s_t``: ``obs_dim (L + 1) + action_dim L``."""
        d, a = self._dims()
        return d * (self.history_length + 1) + a * self.history_length

    def _state_spec(self, obs_spec) -> Unbounded:
        return Unbounded(shape=(*obs_spec.shape[:-1], self.state_dim), dtype=obs_spec.dtype,
                         device=obs_spec.device)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.out_key] = self._state_spec(observation_spec[self.observation_key])
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        input_spec = input_spec.clone()
        obs_spec = self.parent.full_observation_spec
        if input_spec["full_state_spec"] is None:
            input_spec["full_state_spec"] = Composite(shape=input_spec.shape, device=input_spec.device)
        state_spec = input_spec["full_state_spec"]
        key = self.out_key if isinstance(self.out_key, tuple) else (self.out_key,)
        # Create the groups (e.g. "agents", [*batch, n_auv]) with the observation groups' shapes, so the
        # state and action entries of one group share a batch shape.
        for depth in range(1, len(key)):
            group = key[0] if depth == 1 else key[:depth]
            if group not in state_spec.keys(True):
                state_spec[group] = Composite(shape=obs_spec[group].shape, device=obs_spec[group].device)
        state_spec[self.out_key] = self._state_spec(obs_spec[self.observation_key])
        return input_spec

    # ------------------------------------------------------------------ step / reset
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get(self.out_key, None)
        if state is None:
            raise KeyError(f"HistoryEncoding: {self.out_key!r} missing from the step input; step from a "
                           "tensordict returned by env.reset() / env.step() (it carries the history)")
        d = next_tensordict.get(self.observation_key).shape[-1]
        a = tensordict.get(self.action_key)
        lo, ao = d * 2, d * (self.history_length + 1) + a.shape[-1]
        next_state = torch.cat(
            [next_tensordict.get(self.observation_key),
             state[..., lo:ao - a.shape[-1]], state[..., :d],
             state[..., ao:], a.to(state.dtype)],
            -1,
        )
        next_tensordict.set(self.out_key, next_state)
        return next_tensordict

    def _reset_mask(self, tensordict: TensorDictBase, batch_ndim: int) -> torch.Tensor | None:
        """Per-env reset flags ``[*batch]`` (OR of every ``"_reset"`` entry), None if none is given."""
        reset_keys = self.parent.reset_keys if self.parent is not None else ["_reset"]
        mask = None
        for key in reset_keys:
            r = tensordict.get(key, None)
            if r is None:
                continue
            r = r.reshape(*r.shape[:batch_ndim], -1).any(-1)
            mask = r if mask is None else mask | r
        return mask

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        obs = tensordict_reset.get(self.observation_key)
        d, a = obs.shape[-1], self.parent.full_action_spec[self.action_key].shape[-1]
        pad = obs.new_zeros(*obs.shape[:-1], self.history_length * (d + a))
        fresh = torch.cat([obs, pad], -1)
        old = tensordict.get(self.out_key, None)
        mask = self._reset_mask(tensordict, tensordict_reset.batch_dims)
        if old is not None and mask is not None:
            mask = mask.reshape(*mask.shape, *([1] * (fresh.ndim - mask.ndim)))
            fresh = torch.where(mask, fresh, old)
        tensordict_reset.set(self.out_key, fresh)
        return tensordict_reset

    def _reset_on_native_autoreset(self, tensordict: TensorDictBase,
                                   tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._reset(tensordict, tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError(
            "HistoryEncoding works inside env.step / env.reset only (it needs the previous step's "
            f"{self.out_key!r}); stored transitions already hold the encoded state."
        )
