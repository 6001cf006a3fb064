"""20 Hz autopilot: yaw and depth references plus a propeller reference to REMUS 100 commands.

The autopilot turns a vehicle state and references into the ``[*B, 3]`` command (rudder rad,
stern plane rad, propeller rpm) of :meth:`oceandiv.physics.remus100.Remus100.step`:

- errors: yaw e = wrap(psi_ref - psi) (rad, in (-pi, pi]), e_dot = -psi_dot with psi_dot the
  heading rate (q sin(phi) + r cos(phi)) / cos(theta) (Fossen 2021, eq. 2.41; not the body rate r,
  which it differs from once the vehicle rolls or pitches); depth e = z_ref - z (m), e_dot = -z_dot
  with z_dot the NED heave rate (Fossen 2021, eq. 2.18, third row of R(Theta) times the body
  velocity). Taking e_dot from the measured rates rather than from a finite difference of
  e treats the reference as slowly varying: a step of the reference (the high level changes it
  once per second) then gives no derivative kick, and no noise is differentiated;
- one batched two-channel law (:class:`~oceandiv.control.s_surface.SSurfaceController`,
  :class:`~oceandiv.control.pid.PIDController` or :class:`~oceandiv.control.smc.SMCController`)
  maps (e, e_dot) ``[*B, 2]`` to a normalised command in [-1, 1];
- an inner pitch term, identical for every law: the stern plane sees
  ``u_depth + pitch_gain theta + pitch_rate_gain q``. Depth through the stern plane is a chain
  fin -> pitch rate -> pitch -> heave (heave rate ~ -U theta); the inner term gives the pitch mode
  stiffness and damping so that the outer law effectively commands pitch (Fossen 2021 §15.3,
  successive-loop depth autopilot). Its sign: positive stern plane pitches the nose down, so a
  nose-up pitch or pitch rate is answered by positive stern plane;
- fin commands are clipped to [-1, 1] and scaled to +-fin_limit_rad; the rpm reference is clipped
  to ``rpm_limits`` and rate-limited to ``rpm_rate_limit`` rpm/s, starting from the vehicle's
  actual rpm after a reset;
- the law's integrating state (S-surface du, PID and SMC integrals) is held while the rate-limited
  rpm command is 0 (``hold_when_stopped``, on by default): a vehicle with its propeller stopped (a
  hovering AUV of the data-collection task) loses its way and, with it, its fin authority, so its
  heading and depth errors cannot be corrected and integrating them only winds the state up,
  biasing the first turn and dive after the stop (conditional integration, Astrom & Hagglund 2006
  §3.5). The gate is the command, not the speed: the hold starts when the rate limiter reaches 0
  (1.5-3 s after a stop from cruise, the vehicle still coasting) and ends on the first step of
  the ramp-up.

Controllers are built by name with :func:`make_controller` / :func:`build_controller`.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from oceandiv.checks import is_real
from oceandiv.control.pid import PIDConfig, PIDController
from oceandiv.control.s_surface import SSurfaceConfig, SSurfaceController
from oceandiv.control.smc import SMCConfig, SMCController
from oceandiv.physics.kinematics import wrap_angle, yaw_rate
from oceandiv.physics.remus100 import VehicleState

__all__ = ["CONTROLLERS", "Autopilot", "make_controller", "build_controller", "build_env_controller", "with_physics_dt",
           "build_autopilot",
           "controller_config"]

CONTROLLERS: dict[str, tuple[type[nn.Module], type]] = {
    "s_surface": (SSurfaceController, SSurfaceConfig),
    "pid": (PIDController, PIDConfig),
    "smc": (SMCController, SMCConfig),
}
"""Controller name -> (module class, config dataclass)."""


def make_controller(name: str, **cfg: Any) -> nn.Module:
    """Controller ``name`` (one of :data:`CONTROLLERS`) with its config fields given as keywords.

    Unknown fields raise ValueError naming them and the allowed ones; values are validated by the
    controller's config dataclass.
    """
    if name not in CONTROLLERS:
        raise ValueError(f"controller.name must be one of {sorted(CONTROLLERS)}, got {name!r}")
    module_cls, config_cls = CONTROLLERS[name]
    allowed = config_cls.__dataclass_fields__
    unknown = sorted(set(cfg) - set(allowed))
    if unknown:
        raise ValueError(f"controller.{unknown[0]} is not a {name} setting; allowed: {sorted(allowed)}")
    return module_cls(config_cls(**cfg))


def controller_config(controller: str | Mapping[str, Any] | None) -> dict:
    """A controller given as a name (``"pid"``), a mapping with ``name`` and fields, or None (the
    S-surface controller), as a plain dict."""
    if controller is None:
        return {"name": "s_surface"}
    if isinstance(controller, str):
        return {"name": controller}
    if not isinstance(controller, Mapping):
        raise ValueError(f"controller must be a name {sorted(CONTROLLERS)} or a mapping like "
                         f"{{'name': 'pid', ...}}, got {controller!r}")
    return dict(controller)


def build_controller(cfg: Mapping[str, Any]) -> nn.Module:
    """Controller from a mapping (a dict or Hydra DictConfig) holding ``name`` and config fields."""
    if "name" not in cfg:
        raise ValueError(f"controller.name is required, one of {sorted(CONTROLLERS)}")
    fields = {k: v for k, v in cfg.items() if k != "name"}
    return make_controller(str(cfg["name"]), **fields)


def with_physics_dt(cfg: Mapping[str, Any], physics_dt_s: float, where: str = "env.physics_dt_s") -> dict:
    """The controller mapping ``cfg`` stepping at the physics step ``physics_dt_s`` (s, the setting
    ``where``): a ``controller.dt`` given must equal it, as the controller steps with the physics
    (it was replaced without a word)."""
    if "dt" in cfg and cfg["dt"] != physics_dt_s:
        raise ValueError(f"controller.dt={cfg['dt']!r} must equal {where}={physics_dt_s} (the controller steps with "
                         "the physics); leave controller.dt out")
    return {**cfg, "dt": physics_dt_s}


def build_env_controller(cfg: Mapping[str, Any], physics_dt_s: float) -> nn.Module:
    """:func:`build_controller` stepping at an env's physics step (:func:`with_physics_dt`)."""
    return build_controller(with_physics_dt(cfg, physics_dt_s))


def build_autopilot(controller_cfg: Mapping[str, Any], **autopilot_kwargs: Any) -> "Autopilot":
    """:class:`Autopilot` around ``build_controller(controller_cfg)``, sharing its ``dt``."""
    controller = build_controller(controller_cfg)
    autopilot_kwargs.setdefault("dt", controller.dt)
    return Autopilot(controller, **autopilot_kwargs)


def _check(key: str, value: float, *, positive: bool) -> float:
    if not is_real(value) or value < 0 or (positive and value == 0):
        raise ValueError(f"autopilot.{key} must be a finite number {'>' if positive else '>='} 0, got {value!r}")
    return float(value)


class Autopilot(nn.Module):
    """Batched yaw/depth/rpm autopilot for the REMUS 100 at a fixed control period.

    Args:
        controller: a two-channel law mapping (e, e_dot) ``[*B, 2]`` and an ``active [*B]`` mask
            (the rows whose propeller command is above 0; passed only with ``hold_when_stopped``)
            to [-1, 1] ``[*B, 2]``, with a ``dt`` attribute and ``reset(mask)``.
        fin_limit_rad: fin deflection at a normalised command of 1 (rad).
        rpm_limits: (min, max) propeller rpm.
        rpm_rate_limit: largest rpm change per second of the propeller command (rpm/s).
        dt: control period (s); must equal ``controller.dt``.
        pitch_gain: inner-loop pitch stiffness, normalised stern command per rad of pitch.
        pitch_rate_gain: inner-loop pitch damping, normalised stern command per rad/s of pitch rate.
        hold_when_stopped: hold the law's integrating state while the rpm command is 0 (default;
            False integrates regardless, as the autopilot did before it had the hold).
    """

    def __init__(
        self,
        controller: nn.Module,
        fin_limit_rad: float = math.radians(15.0),
        rpm_limits: tuple[float, float] = (0.0, 1525.0),
        rpm_rate_limit: float = 500.0,
        dt: float = 0.05,
        pitch_gain: float = 1.5,
        pitch_rate_gain: float = 1.0,
        hold_when_stopped: bool = True,
    ) -> None:
        super().__init__()
        self.fin_limit_rad = _check("fin_limit_rad", fin_limit_rad, positive=True)
        lo, hi = rpm_limits
        if not (is_real(lo) and is_real(hi) and 0 <= lo < hi):
            raise ValueError(f"autopilot.rpm_limits must be finite with 0 <= min < max, got {tuple(rpm_limits)}")
        self.rpm_limits = (float(lo), float(hi))
        self.rpm_rate_limit = _check("rpm_rate_limit", rpm_rate_limit, positive=True)
        self.dt = _check("dt", dt, positive=True)
        if not math.isclose(self.dt, float(controller.dt), rel_tol=1e-9):
            raise ValueError(f"autopilot.dt ({self.dt}) must equal controller.dt ({controller.dt})")
        self.pitch_gain = _check("pitch_gain", pitch_gain, positive=False)
        self.pitch_rate_gain = _check("pitch_rate_gain", pitch_rate_gain, positive=False)
        if not isinstance(hold_when_stopped, bool):
            raise ValueError(f"autopilot.hold_when_stopped must be true or false, got {hold_when_stopped!r}")
        self.hold_when_stopped = hold_when_stopped
        self.controller = controller
        self._rpm_step = self.rpm_rate_limit * self.dt
        self._key: tuple | None = None
        self._rpm: torch.Tensor | None = None

    def _allocate(self, ref: torch.Tensor) -> None:
        # Constants in the input's dtype/device, as non-persistent buffers: only per-row state
        # (the rpm below) lives in the instance dict, which is what env snapshots collect.
        for name, value in {
            # Inner pitch term as a matrix on (theta, q): it lands on the stern-plane column only.
            "_inner": [[0.0, self.pitch_gain], [0.0, self.pitch_rate_gain]],
            "_one": 1.0, "_neg_one": -1.0, "_fin": self.fin_limit_rad,
            "_rpm_lo": self.rpm_limits[0], "_rpm_hi": self.rpm_limits[1],
            "_dn_max": self._rpm_step, "_dn_min": -self._rpm_step,
        }.items():
            self.register_buffer(name, torch.tensor(value, dtype=ref.dtype, device=ref.device), persistent=False)
        # Previous rpm command; NaN marks "take the vehicle's actual rpm" (first call, after reset).
        self._rpm = torch.full(ref.shape, math.nan, dtype=ref.dtype, device=ref.device)
        self._key = (ref.shape, ref.dtype, ref.device)

    def forward(
        self, state: VehicleState, yaw_ref: torch.Tensor, depth_ref: torch.Tensor, rpm_ref: torch.Tensor
    ) -> torch.Tensor:
        """Command ``[*B, 3]`` (rudder rad, stern plane rad, rpm) from the state and references ``[*B]``.

        yaw_ref in rad (any branch; the error is wrapped), depth_ref in m (NED z, positive down),
        rpm_ref in rpm.
        """
        if self._key != (rpm_ref.shape, rpm_ref.dtype, rpm_ref.device):
            self._allocate(rpm_ref)
        _, _, z, _, theta, psi = state.eta.unbind(-1)
        u, v, w, _, q, r = state.nu.unbind(-1)
        ang = state.eta[..., 3:5].contiguous()  # strided sin/cos are ~10x slower on CPU
        sphi, sth = torch.sin(ang).unbind(-1)
        cphi, cth = torch.cos(ang).unbind(-1)
        # -z_dot = u sin(theta) - cos(theta) (v sin(phi) + w cos(phi))
        neg_z_dot = torch.addcmul(u * sth, cth, torch.addcmul(v * sphi, w, cphi), value=-1.0)
        error = torch.stack((wrap_angle(yaw_ref - psi), depth_ref - z), -1)
        error_rate = torch.stack((torch.neg(yaw_rate(cphi, sphi, cth, q, r)), neg_z_dot), -1)
        prev = self._rpm
        prev = torch.where(torch.isnan(prev), state.actuators[..., 2], prev)
        target = torch.clamp(rpm_ref, self._rpm_lo, self._rpm_hi)
        rpm = prev + torch.clamp(target - prev, self._dn_min, self._dn_max)
        self._rpm = rpm

        # without the hold, the law's documented two-argument call (custom laws need no mask then)
        if self.hold_when_stopped:
            cmd = self.controller(error, error_rate, rpm > 0)
        else:
            cmd = self.controller(error, error_rate)
        cmd = cmd + torch.stack((theta, q), -1) @ self._inner
        fins = torch.clamp(cmd, self._neg_one, self._one) * self._fin
        return torch.cat((fins, rpm.unsqueeze(-1)), -1)

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Reset the controller state and the rpm rate limiter of the rows where ``mask [*B]`` is True."""
        self.controller.reset(mask)
        if self._rpm is None:
            return
        if mask is None:
            self._rpm = torch.full_like(self._rpm, math.nan)
            return
        if mask.shape != self._rpm.shape:
            raise ValueError(f"reset mask must have the batch shape {tuple(self._rpm.shape)}, got {tuple(mask.shape)}")
        self._rpm = self._rpm.masked_fill(mask, math.nan)
