"""PID controller with anti-windup for the yaw and depth channels of an AUV.

Discrete parallel-form PID (Astrom & Hagglund 2006, "Advanced PID Control", §3.5), with the
derivative taken on the measured rate (the caller passes e_dot = -psi_dot or -z_dot, so a step of the
reference gives no derivative kick) and two anti-windup measures (ibid. §3.5, "integrator windup"):

- conditional integration: the integrator is frozen on steps where the unclipped command is already
  beyond the actuator limit in the direction the error pushes it, and
- an integral clamp: the integral contribution |ki I| never exceeds ``integral_limit``.

Limitation: "beyond the limit" is judged on this controller's own output. The autopilot adds its
inner pitch terms (``1.5 theta + q`` on the stern plane) before the fins saturate, so the depth
integrator can keep integrating while the stern plane is clipped; the clamp bounds what that adds.
The autopilot also has the integrator keep its value while the propeller command is 0 (the
``active`` mask of :meth:`PIDController.forward`).

Both channels run as one ``[*B, 2]`` tensor (channel 0 yaw, e in rad; channel 1 depth, e in m);
the output is a normalised fin command in [-1, 1]. Positive error gives a positive command.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from oceandiv.checks import is_real
from oceandiv.control.gains import gain_pair

__all__ = ["PIDConfig", "PIDController"]



@dataclass(frozen=True)
class PIDConfig:
    """Gains of :class:`PIDController`; every gain is a (yaw, depth) pair in normalised command units.

    kp: per rad (yaw) and per m (depth).
    ki: per (rad s) and per (m s).
    kd: per (rad/s) and per (m/s), applied to the error rate.
    integral_limit: bound on the integral contribution |ki I| (normalised command units).
    dt: control period (s).
    """

    kp: tuple[float, float] = (1.0, 0.5)
    ki: tuple[float, float] = (0.02, 0.02)
    kd: tuple[float, float] = (0.5, 0.5)
    integral_limit: tuple[float, float] = (0.1, 0.1)
    dt: float = 0.05

    def __post_init__(self) -> None:
        for key in ("kp", "ki", "kd", "integral_limit"):
            gain_pair(self, key)
        if not (is_real(self.dt) and self.dt > 0):
            raise ValueError(f"controller.dt must be a finite number > 0, got {self.dt}")


class PIDController(nn.Module):
    """Batched two-channel PID: ``(e, e_dot) [*B, 2] -> u [*B, 2]`` in [-1, 1].

    u = clip(kp e + ki I + kd e_dot, -1, 1), I the integral of e (rad s, m s) updated by forward
    Euler, I_k = I_{k-1} + e_k dt, except that the update is skipped where the unclipped command
    is saturated in the direction of e (conditional integration), and I is clamped to
    |ki I| <= integral_limit. The state ``I [*B, 2]`` is allocated on the first call with the
    input's shape, dtype and device (re-allocated at zero if those change); :meth:`reset` zeroes
    rows.
    """

    def __init__(self, config: PIDConfig | None = None, **overrides: Any) -> None:
        super().__init__()
        if config is not None and overrides:
            raise ValueError("pass either a PIDConfig or keyword overrides, not both")
        cfg = config if config is not None else PIDConfig(**overrides)
        self.config = cfg
        self.dt = cfg.dt
        # Clamp on I itself (not on ki I) so the update is one clamp; ki = 0 leaves I unbounded
        # but then it never reaches the command.
        self._i_max_cpu = tuple(lim / ki if ki > 0 else math.inf for lim, ki in zip(cfg.integral_limit, cfg.ki))
        self._key: tuple | None = None
        self._integral: torch.Tensor | None = None

    def _allocate(self, e: torch.Tensor) -> None:
        # Constants in the input's dtype/device, as non-persistent buffers: only per-row state
        # (below) lives in the instance dict, which is what env snapshots collect.
        cfg = self.config
        for name, value in {
            "_kp": cfg.kp, "_ki": cfg.ki, "_kd": cfg.kd, "_i_max": self._i_max_cpu,
            "_neg_i_max": [-v for v in self._i_max_cpu], "_one": 1.0, "_neg_one": -1.0,
        }.items():
            self.register_buffer(name, torch.tensor(value, dtype=e.dtype, device=e.device), persistent=False)
        self._integral = torch.zeros_like(e)
        self._key = (e.shape, e.dtype, e.device)

    @property
    def integral(self) -> torch.Tensor | None:
        """The integrator state ``I [*B, 2]`` (rad s, m s); None before the first call."""
        return self._integral

    def forward(self, error: torch.Tensor, error_rate: torch.Tensor,
                active: torch.Tensor | None = None) -> torch.Tensor:
        """Normalised command ``[*B, 2]`` in [-1, 1] from error and error rate ``[*B, 2]``.

        ``active [*B]`` (bool, None for all rows): rows where it is False keep their integrator
        (the autopilot passes "propeller turning": a stopped vehicle has no fin authority)."""
        if self._key != (error.shape, error.dtype, error.device):
            self._allocate(error)
        i_old = self._integral
        pd = torch.addcmul(self._kp * error, self._kd, error_rate)
        i_new = torch.add(i_old, error, alpha=self.dt)
        u_raw = torch.addcmul(pd, self._ki, i_new)
        # Saturated in the direction of e: integrating would only wind the integrator up.
        frozen = u_raw * torch.sign(error) > self._one
        if active is not None:
            frozen = frozen | ~active.unsqueeze(-1)
        i_new = torch.clamp(torch.where(frozen, i_old, i_new), self._neg_i_max, self._i_max)
        self._integral = i_new
        return torch.clamp(torch.addcmul(pd, self._ki, i_new), self._neg_one, self._one)

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Zero the integrator of the rows where ``mask [*B]`` is True (all rows if None)."""
        if self._integral is None:
            return
        if mask is None:
            self._integral = torch.zeros_like(self._integral)
            return
        if mask.shape != self._integral.shape[:-1]:
            raise ValueError(
                f"reset mask must have the batch shape {tuple(self._integral.shape[:-1])}, got {tuple(mask.shape)}"
            )
        self._integral = self._integral.masked_fill(mask.unsqueeze(-1), 0.0)
