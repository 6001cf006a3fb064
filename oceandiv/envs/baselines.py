"""Scripted high-level policies for the data-collection task: the floor learned agents must beat.

Both are ``TensorDictModule``-compatible ``nn.Module``s reading ``("agents", "observation")`` and
writing ``("agents", "action")``, so they run in the env's ``rollout`` and in collectors.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import nn

from oceandiv.envs.data_collection import DataCollectionConfig
from oceandiv.physics.kinematics import wrap_angle

__all__ = ["GreedyPolicy", "RandomPolicy", "make_baseline"]


class GreedyPolicy(nn.Module):
    """Steer straight at the current target, ``hover_above_m`` above it, at full propeller.

    From the observation alone: the target bearing is ``atan2`` of the relative target position;
    the yaw-reference change is ``wrap(bearing - psi_ref) / yaw_step``; the depth-reference change
    brings the reference to the target depth minus ``hover_above_m``; all clipped to [-1, 1].
    """

    def __init__(self, config: DataCollectionConfig | None = None, hover_above_m: float = 5.0,
                 rpm_action: float = 1.0, obs_key=("agents", "observation"), action_key=("agents", "action")):
        super().__init__()
        self.cfg = config or DataCollectionConfig()
        self.layout = self.cfg.obs_layout
        self.hover_above_m = hover_above_m
        self.rpm_action = rpm_action
        self.obs_key, self.action_key = obs_key, action_key

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        L, cfg = self.layout, self.cfg
        if obs.shape[-1] != cfg.obs_dim:  # the slices below would read other features
            raise ValueError(f"GreedyPolicy: the observation has {obs.shape[-1]} features, its config's obs_dim is "
                             f"{cfg.obs_dim} (n_auv={cfg.n_auv}); build it with the env's config (env.cfg)")
        tgt = obs[..., L["target"]]
        scale_xy, scale_z = cfg.area_m, cfg.seabed_depth_m[1]
        bearing = torch.atan2(tgt[..., 1] * scale_xy, tgt[..., 0] * scale_xy)
        heading = torch.atan2(obs[..., L["heading_sin"]], obs[..., L["heading_cos"]]).squeeze(-1)
        yaw_ref = heading + obs[..., L["yaw_ref_err"]].squeeze(-1)
        d_yaw = wrap_angle(bearing - yaw_ref) / cfg.yaw_step_rad
        dz_target = tgt[..., 2] * scale_z - self.hover_above_m  # wanted depth - own depth
        d_depth = (dz_target - obs[..., L["depth_ref_err"]].squeeze(-1) * 10.0) / cfg.depth_step_m
        rpm = torch.full_like(d_yaw, self.rpm_action)
        return torch.stack((d_depth, d_yaw, rpm), -1).clamp(-1.0, 1.0)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        td.set(self.action_key, self.act(td.get(self.obs_key)))
        return td


class RandomPolicy(nn.Module):
    """Uniform random actions in [-1, 1]^3 per AUV from a seeded generator."""

    def __init__(self, seed: int = 0, obs_key=("agents", "observation"), action_key=("agents", "action")):
        super().__init__()
        self.gen = torch.Generator().manual_seed(seed)
        self.obs_key, self.action_key = obs_key, action_key

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        obs = td.get(self.obs_key)
        a = torch.rand(*obs.shape[:-1], 3, generator=self.gen) * 2 - 1
        td.set(self.action_key, a.to(device=obs.device, dtype=obs.dtype))
        return td


def make_baseline(name: str, config: DataCollectionConfig | None = None, seed: int = 0) -> nn.Module:
    """``greedy`` or ``random``."""
    if name == "greedy":
        return GreedyPolicy(config)
    if name == "random":
        return RandomPolicy(seed)
    raise ValueError(f"baseline policy must be one of ['greedy', 'random'], got {name!r}")

