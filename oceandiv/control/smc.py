"""Sliding-mode controller (SMC) for the yaw and depth channels of an AUV.

First-order sliding surface with an optional integral term (Slotine & Li 1991, "Applied Nonlinear
Control", §7.1-7.2; Healey & Lienard 1993, "Multivariable sliding mode control for autonomous
diving and steering of unmanned underwater vehicles", IEEE J. Oceanic Eng. 18(3)):

    s = e_dot + lambda e + lambda_i integral(e),      u = k_eq s + k_sw switch(s).

Sign: with e = y_ref - y, a constant reference and a plant whose output is accelerated by a
positive command (y_ddot = f + b u, b > 0: positive rudder gives a positive yaw rate, positive
stern plane a dive), s_dot = -f - b u - lambda y_dot (integral term aside). The reaching condition
s s_dot < 0 then needs u to carry the sign of s, so both gains enter with a plus sign, and
b k_sw > |f + lambda y_dot| makes the surface attractive in finite time.

``switch`` is ``sign(s)`` by default: the plain discontinuous law, whose chattering at the 20 Hz
control rate is a property to measure (see :mod:`oceandiv.control.metrics`), not to hide. The
option ``"sat"`` uses the boundary layer sat(s / phi) (Slotine & Li §7.3) instead.

Both channels run as one ``[*B, 2]`` tensor (channel 0 yaw, e in rad; channel 1 depth, e in m);
the output is a normalised fin command in [-1, 1].
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from oceandiv.checks import is_real
from oceandiv.control.gains import gain_pair

__all__ = ["SWITCHING_MODES", "SMCConfig", "SMCController"]

SWITCHING_MODES = ("sign", "sat")


@dataclass(frozen=True)
class SMCConfig:
    """Gains of :class:`SMCController`; every gain is a (yaw, depth) pair.

    lam: surface slope lambda, 1/s (s has the units of e_dot: rad/s for yaw, m/s for depth).
    k_eq: linear gain on s, normalised command per rad/s (yaw) and per m/s (depth).
    k_sw: switching gain (normalised command units).
    lam_i: integral weight lambda_i, 1/s^2; 0 disables the integral term.
    integral_limit: bound on |lambda_i integral(e)| (rad/s, m/s), the anti-windup clamp.
    switching: ``"sign"`` (default, plain discontinuous law) or ``"sat"`` (boundary layer).
    phi: boundary-layer half width (rad/s, m/s), used by ``"sat"`` only; must be > 0.
    dt: control period (s).
    """

    lam: tuple[float, float] = (2.0, 1.0)
    k_eq: tuple[float, float] = (0.5, 0.5)
    k_sw: tuple[float, float] = (0.1, 0.1)
    lam_i: tuple[float, float] = (0.0, 0.0)
    integral_limit: tuple[float, float] = (0.05, 0.05)
    switching: str = "sign"
    phi: tuple[float, float] = (0.05, 0.05)
    dt: float = 0.05

    def __post_init__(self) -> None:
        for key in ("lam", "k_eq", "k_sw", "lam_i", "integral_limit"):
            gain_pair(self, key)
        gain_pair(self, "phi", positive=True)
        if self.switching not in SWITCHING_MODES:
            raise ValueError(f"controller.switching must be one of {SWITCHING_MODES}, got {self.switching!r}")
        if not (is_real(self.dt) and self.dt > 0):
            raise ValueError(f"controller.dt must be a finite number > 0, got {self.dt}")


class SMCController(nn.Module):
    """Batched two-channel sliding-mode law: ``(e, e_dot) [*B, 2] -> u [*B, 2]`` in [-1, 1].

    u = clip(k_eq s + k_sw switch(s), -1, 1) with s = e_dot + lam e + lam_i I, I the integral of e
    (forward Euler, clamped to |lam_i I| <= integral_limit). ``I [*B, 2]`` is allocated on the first
    call with the input's shape, dtype and device (re-allocated at zero if those change) and stays
    zero while lam_i = 0 (the default); :meth:`reset` zeroes rows.
    """

    def __init__(self, config: SMCConfig | None = None, **overrides: Any) -> None:
        super().__init__()
        if config is not None and overrides:
            raise ValueError("pass either a SMCConfig or keyword overrides, not both")
        cfg = config if config is not None else SMCConfig(**overrides)
        self.config = cfg
        self.dt = cfg.dt
        self._use_integral = any(v > 0 for v in cfg.lam_i)
        self._sat = cfg.switching == "sat"
        self._i_max_cpu = tuple(lim / li if li > 0 else math.inf for lim, li in zip(cfg.integral_limit, cfg.lam_i))
        self._key: tuple | None = None
        self._integral: torch.Tensor | None = None

    def _allocate(self, e: torch.Tensor) -> None:
        # Constants in the input's dtype/device, as non-persistent buffers: only per-row state
        # (below) lives in the instance dict, which is what env snapshots collect.
        cfg = self.config
        for name, value in {
            "_lam": cfg.lam, "_k_eq": cfg.k_eq, "_k_sw": cfg.k_sw, "_lam_i": cfg.lam_i,
            "_inv_phi": [1.0 / p for p in cfg.phi], "_i_max": self._i_max_cpu,
            "_neg_i_max": [-v for v in self._i_max_cpu], "_one": 1.0, "_neg_one": -1.0,
        }.items():
            self.register_buffer(name, torch.tensor(value, dtype=e.dtype, device=e.device), persistent=False)
        self._integral = torch.zeros_like(e)
        self._key = (e.shape, e.dtype, e.device)

    @property
    def integral(self) -> torch.Tensor | None:
        """The error integral ``I [*B, 2]`` (rad s, m s); None before the first call."""
        return self._integral

    def sliding_variable(self, error: torch.Tensor, error_rate: torch.Tensor) -> torch.Tensor:
        """The surface ``s [*B, 2]`` for the current integral, without advancing any state."""
        if self._key != (error.shape, error.dtype, error.device):
            self._allocate(error)
        s = torch.addcmul(error_rate, self._lam, error)
        if self._use_integral:
            s = torch.addcmul(s, self._lam_i, self._integral)
        return s

    def forward(self, error: torch.Tensor, error_rate: torch.Tensor,
                active: torch.Tensor | None = None) -> torch.Tensor:
        """Normalised command ``[*B, 2]`` in [-1, 1] from error and error rate ``[*B, 2]``.

        ``active [*B]`` (bool, None for all rows): rows where it is False keep their integral
        (the autopilot passes "propeller turning": a stopped vehicle has no fin authority)."""
        if self._key != (error.shape, error.dtype, error.device):
            self._allocate(error)
        s = torch.addcmul(error_rate, self._lam, error)
        if self._use_integral:
            i_new = torch.clamp(torch.add(self._integral, error, alpha=self.dt), self._neg_i_max, self._i_max)
            if active is not None:
                i_new = torch.where(active.unsqueeze(-1), i_new, self._integral)
            self._integral = i_new
            s = torch.addcmul(s, self._lam_i, self._integral)
        switch = torch.clamp(s * self._inv_phi, self._neg_one, self._one) if self._sat else torch.sign(s)
        return torch.clamp(torch.addcmul(self._k_sw * switch, self._k_eq, s), self._neg_one, self._one)

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Zero the error integral of the rows where ``mask [*B]`` is True (all rows if None)."""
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
