"""gymnasium adapters of the oceandiv TorchRL envs, registered on ``import oceandiv``.

- ``oceandiv/DataCollection-v0``: observation ``Box(n_auv, obs_dim)``, action ``Box(-1, 1, (n_auv, 3))``,
  reward = sum of the AUVs' rewards (team reward); ``info["metrics"]`` holds the episode metrics
  (not ``info["episode"]``, which gymnasium's ``RecordEpisodeStatistics`` and SB3's ``Monitor`` own).
- ``oceandiv/Tracking-v0``: observation ``Box(10)``, action ``Box(-1, 1, (2,))``.

Keyword arguments of ``gymnasium.make`` go to the env constructor (``sea_state="es"``,
``controller={"name": "pid"}``, ``config=...``). Both work with ``torchrl.envs.GymEnv`` too.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces

__all__ = ["TorchRLGymAdapter", "DataCollectionGym", "TrackingGym", "register_envs"]


class TorchRLGymAdapter(gymnasium.Env):
    """A batch-1 oceandiv TorchRL env seen as a gymnasium ``Env`` with numpy spaces.

    Args:
        env: a TorchRL env with ``batch_size=[1]``.
        obs_key, action_key, reward_key: its keys.
        info_key: optional key whose entries are returned in ``info["metrics"]`` (e.g. episode
            metrics), or a tuple of the env's root entries to return there.
    """

    metadata = {"render_modes": []}

    def __init__(self, env, obs_key, action_key, reward_key, info_key=None):
        if tuple(env.batch_size) != (1,):
            raise ValueError(f"the gymnasium adapter needs batch_size [1], got {list(env.batch_size)}")
        self.env = env
        self.obs_key, self.action_key, self.reward_key, self.info_key = obs_key, action_key, reward_key, info_key
        obs_shape = tuple(env.observation_spec[obs_key].shape[1:])
        act_shape = tuple(env.full_action_spec[action_key].shape[1:])
        self.observation_space = spaces.Box(-np.inf, np.inf, obs_shape, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, act_shape, dtype=np.float32)
        self._td = None

    def _info(self, td) -> dict[str, Any]:
        if self.info_key is None:
            return {}
        entries = (td.select(*self.info_key) if isinstance(self.info_key, tuple) else td[self.info_key]).items()
        return {"metrics": {k: float(v[0]) for k, v in entries}}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if options:
            raise ValueError(f"reset(options={options!r}): this env takes no reset options (seed= reseeds it)")
        super().reset(seed=seed)
        if seed is not None:
            self.env.set_seed(seed)
        td = self.env.reset()
        self._td = td
        return td[self.obs_key][0].cpu().numpy().astype(np.float32), self._info(td)

    def step(self, action):
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        a = torch.as_tensor(np.asarray(action, dtype=np.float32), device=self.env.device)
        expected = tuple(self.action_space.shape)
        if tuple(a.shape) != expected:
            raise ValueError(f"action must have shape {expected}, got {tuple(a.shape)}")
        td = self._td.clone(False)
        td.set(self.action_key, a.unsqueeze(0).to(self.env.full_action_spec[self.action_key].dtype))
        out = self.env.step(td)["next"]
        self._td = out
        obs = out[self.obs_key][0].cpu().numpy().astype(np.float32)
        reward = float(out[self.reward_key].sum())
        return obs, reward, bool(out["terminated"][0]), bool(out["truncated"][0]), self._info(out)


class DataCollectionGym(TorchRLGymAdapter):
    """``oceandiv/DataCollection-v0``: see :class:`oceandiv.envs.data_collection.DataCollectionEnv`."""

    def __init__(self, **kwargs):
        from oceandiv.envs.data_collection import DataCollectionEnv

        kwargs.setdefault("batch_size", (1,))
        super().__init__(DataCollectionEnv(**kwargs), ("agents", "observation"), ("agents", "action"),
                         ("agents", "reward"), info_key="episode")


class TrackingGym(TorchRLGymAdapter):
    """``oceandiv/Tracking-v0``: see :class:`oceandiv.envs.tracking.TrackingEnv`."""

    def __init__(self, **kwargs):
        from oceandiv.envs.tracking import TrackingEnv

        kwargs.setdefault("batch_size", (1,))
        super().__init__(TrackingEnv(**kwargs), "observation", "action", "reward",
                         info_key=("actions_clipped", "depth_ref_limited"))


def register_envs() -> None:
    """Register the oceandiv ids with gymnasium (idempotent)."""
    registry = gymnasium.envs.registry
    if "oceandiv/DataCollection-v0" not in registry:
        gymnasium.register("oceandiv/DataCollection-v0", entry_point="oceandiv.envs.gym:DataCollectionGym",
                           max_episode_steps=None)
    if "oceandiv/Tracking-v0" not in registry:
        gymnasium.register("oceandiv/Tracking-v0", entry_point="oceandiv.envs.gym:TrackingGym")

