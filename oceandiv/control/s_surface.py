"""S-surface (S-plane) controller for the yaw and depth channels of an AUV.

The law is eq. (8) of the Ocean Diviner paper, which cites its ref. [22] (the S-plane control of
Liu et al. for underwater vehicles):

    u = 2 / (1 + exp(-zeta1 e - zeta2 e_dot)) - 1 + du,

a sigmoid of a linear sliding variable, so the command saturates smoothly at +-1 without a hard
switch. ``2/(1+exp(-x)) - 1 == tanh(x/2)`` exactly; the code evaluates the tanh form (one op, no
overflow of exp for large |x|). ``du`` compensates slowly varying disturbances online. Table I of
the paper gives (zeta1, zeta2) = (2, 1) for yaw and (1, 1) for depth; here the errors are in SI
units (e in rad and m, e_dot in rad/s and m/s), the paper does not state its units.

Both channels run as one ``[*B, 2]`` tensor (channel 0 yaw, channel 1 depth); the output is a
normalised command in [-1, 1] that :class:`oceandiv.control.autopilot.Autopilot` scales to the fin
limit. Sign convention: positive error (reference ahead of the vehicle) gives a positive command,
which for the REMUS 100 turns to starboard (yaw) or dives (depth).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from oceandiv.checks import is_real
from oceandiv.control.gains import gain_pair

__all__ = ["DISTURBANCE_MODES", "SSurfaceConfig", "SSurfaceController"]

DISTURBANCE_MODES = ("none", "integral")


@dataclass(frozen=True)
class SSurfaceConfig:
    """Gains of :class:`SSurfaceController`; every gain is a (yaw, depth) pair.

    zeta1: error slope, 1/rad (yaw) and 1/m (depth). Paper Table I: (2, 1).
    zeta2: error-rate slope, s/rad and s/m. Paper Table I: (1, 1).
    disturbance: how ``du`` is estimated: ``"none"`` (du = 0, the bare eq. 8) or ``"integral"``, a
        leaky, bounded integral of the error near the reference,
        du_k = clip(a du_{k-1} + du_gain dt e_k [|e_k| <= du_band], +-du_limit), a = exp(-dt / du_tau_s).
        The offset that a slowly varying disturbance (a buoyancy or pitch-moment imbalance, a
        current's moment) leaves in the bare law is integrated away; integrating only inside the
        band (integral separation) keeps large reference steps from winding it up, the bound caps
        what it can add, and the leak forgets disturbances that have passed.
    du_gain: integral gain, 1/(rad s) and 1/(m s).
    du_band: error band (rad, m) inside which the estimate integrates.
    du_limit: bound on |du| (normalised command units).
    du_tau_s: leak time constant (s); ``inf`` gives a pure (bounded) integral.
    dt: control period (s).
    """

    zeta1: tuple[float, float] = (2.0, 1.0)
    zeta2: tuple[float, float] = (1.0, 1.0)
    disturbance: str = "integral"
    du_gain: tuple[float, float] = (0.05, 0.05)
    du_band: tuple[float, float] = (0.0873, 1.0)
    du_limit: tuple[float, float] = (0.2, 0.2)
    du_tau_s: float = 60.0
    dt: float = 0.05

    def __post_init__(self) -> None:
        for key in ("zeta1", "zeta2", "du_gain", "du_band", "du_limit"):
            gain_pair(self, key)
        if self.disturbance not in DISTURBANCE_MODES:
            raise ValueError(f"controller.disturbance must be one of {DISTURBANCE_MODES}, got {self.disturbance!r}")
        tau = self.du_tau_s
        if not ((is_real(tau) or tau == math.inf) and tau > 0):  # inf allowed; nan, bools, strings not
            raise ValueError(f"controller.du_tau_s must be a number > 0 (inf for no leak), got {tau!r}")
        if not (is_real(self.dt) and self.dt > 0):
            raise ValueError(f"controller.dt must be a finite number > 0, got {self.dt}")


class SSurfaceController(nn.Module):
    """Batched two-channel S-surface law (Ocean Diviner eq. 8): ``(e, e_dot) [*B, 2] -> u [*B, 2]``.

    Channel 0 is yaw (e in rad, e_dot in rad/s), channel 1 depth (e in m, e_dot in m/s). The output
    ``clip(tanh((zeta1 e + zeta2 e_dot) / 2) + du, -1, 1)`` is a normalised fin command. The only
    state is the disturbance estimate ``du [*B, 2]``, allocated on the first call with the input's
    shape, dtype and device (and re-allocated, at zero, if those change); :meth:`reset` zeroes rows.
    """

    def __init__(self, config: SSurfaceConfig | None = None, **overrides: Any) -> None:
        super().__init__()
        if config is not None and overrides:
            raise ValueError("pass either a SSurfaceConfig or keyword overrides, not both")
        cfg = config if config is not None else SSurfaceConfig(**overrides)
        self.config = cfg
        self.dt = cfg.dt
        self._integrate = cfg.disturbance == "integral"
        # tanh(x/2) form: halve the slopes once here instead of every step.
        self._h1_cpu = tuple(0.5 * z for z in cfg.zeta1)
        self._h2_cpu = tuple(0.5 * z for z in cfg.zeta2)
        self._leak = math.exp(-cfg.dt / cfg.du_tau_s)
        self._key: tuple | None = None
        self._du: torch.Tensor | None = None

    def _allocate(self, e: torch.Tensor) -> None:
        # Constants in the input's dtype/device, as non-persistent buffers: only per-row state
        # (below) lives in the instance dict, which is what env snapshots collect.
        cfg = self.config
        for name, value in {
            "_h1": self._h1_cpu, "_h2": self._h2_cpu, "_gdt": [g * self.dt for g in cfg.du_gain],
            "_lim": cfg.du_limit, "_neg_lim": [-v for v in cfg.du_limit], "_band": cfg.du_band,
            "_leak_t": self._leak, "_zero": 0.0, "_one": 1.0, "_neg_one": -1.0,
        }.items():
            self.register_buffer(name, torch.tensor(value, dtype=e.dtype, device=e.device), persistent=False)
        self._du = torch.zeros_like(e)
        self._key = (e.shape, e.dtype, e.device)

    @property
    def disturbance_estimate(self) -> torch.Tensor | None:
        """The current ``du [*B, 2]`` (None before the first call)."""
        return self._du

    def forward(self, error: torch.Tensor, error_rate: torch.Tensor,
                active: torch.Tensor | None = None) -> torch.Tensor:
        """Normalised command ``[*B, 2]`` in [-1, 1] from error and error rate ``[*B, 2]``.

        ``active [*B]`` (bool, None for all rows): rows where it is False keep their ``du`` as it
        was, neither integrating nor leaking (the autopilot passes "propeller turning": a stopped
        vehicle has no fin authority, so its error would only wind the estimate up)."""
        if self._key != (error.shape, error.dtype, error.device):
            self._allocate(error)
        u = torch.tanh(torch.addcmul(self._h1 * error, self._h2, error_rate))
        if self._integrate:
            near = torch.where(error.abs() <= self._band, error, self._zero)
            du = torch.addcmul(self._du * self._leak_t, self._gdt, near)
            du = torch.clamp(du, self._neg_lim, self._lim)
            if active is not None:
                du = torch.where(active.unsqueeze(-1), du, self._du)
            self._du = du
            u = u + du
        return torch.clamp(u, self._neg_one, self._one)

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Zero the disturbance estimate of the rows where ``mask [*B]`` is True (all if None)."""
        if self._du is None:
            return
        if mask is None:
            self._du = torch.zeros_like(self._du)
            return
        if mask.shape != self._du.shape[:-1]:
            raise ValueError(
                f"reset mask must have the batch shape {tuple(self._du.shape[:-1])}, got {tuple(mask.shape)}"
            )
        self._du = self._du.masked_fill(mask.unsqueeze(-1), 0.0)
