"""Closed-loop fleet simulation: REMUS 100 dynamics + ocean + low-level autopilot at 20 Hz.

This is the shared inner loop of every environment, demo and benchmark: one call advances all
vehicles of all envs by one control period in a single batched tensor program.
"""

from __future__ import annotations

import math

import torch

from oceandiv.compiling import compile_step
from oceandiv.control.autopilot import Autopilot
from oceandiv.physics.ocean import Ocean
from oceandiv.physics.remus100 import Remus100, VehicleState
from oceandiv.rng import BatchRNG

__all__ = ["ClosedLoop"]


class ClosedLoop:
    """Vehicles ``[*E, A]`` tracking (yaw, depth, rpm) references through an autopilot in a sea.

    Args:
        vehicle: the dynamics model (its ``dt`` is the control period).
        autopilot: low-level controller; its ``dt`` must equal the vehicle's.
        ocean: water motion over ``[*E]`` envs, or None for still water.
        compile: run :meth:`substep` through :func:`oceandiv.compiling.compile_step` (inductor). It fuses the ~300
            small ops of a step into a few kernels: about 3x faster on CPU (see
            benchmarks/bench_physics.py), at the cost of 10-30 s of compilation per batch shape on
            first use.
    """

    def __init__(self, vehicle: Remus100, autopilot: Autopilot, ocean: Ocean | None = None,
                 compile: bool = False):
        if abs(vehicle.dt - autopilot.dt) > 1e-12:
            raise ValueError(f"autopilot.dt ({autopilot.dt}) must equal the vehicle dt ({vehicle.dt})")
        self.vehicle = vehicle
        self.autopilot = autopilot
        self.ocean = ocean
        self.still_water = ocean is None or not (ocean.sea.has_waves or ocean.sea.has_current)
        self._substep = compile_step(self._substep_eager, vehicle.device) if compile else self._substep_eager

    @property
    def dt(self) -> float:
        return self.vehicle.dt

    def water(self, state: VehicleState, t_s: torch.Tensor):
        """Water velocity and acceleration at the vehicles, or (None, None) in still water."""
        if self.still_water:
            return None, None
        return self.ocean.water(state.eta[..., :3], t_s)

    def substep(self, state: VehicleState, t_s: torch.Tensor, yaw_ref: torch.Tensor,
                depth_ref: torch.Tensor, rpm_ref: torch.Tensor):
        """One control period: returns (next state, actuator command ``[*E, A, 3]``, saturated mask
        ``[*E, A, 3]``, speed through the water ``[*E, A]`` in m/s).

        Saturated: a fin command at the autopilot's fin limit (its controller asked for at least
        the limit), an rpm reference outside the autopilot's rpm range, or an entry the vehicle
        clipped to its own limits.

        The speed through the water is that of the new velocity relative to the water velocity at
        the start of the period (what propulsion power is computed from); in still water, the speed.
        """
        return self._substep(state, t_s, yaw_ref, depth_ref, rpm_ref)

    def _substep_eager(self, state, t_s, yaw_ref, depth_ref, rpm_ref):
        vel, acc = self.water(state, t_s)
        cmd = self.autopilot(state, yaw_ref, depth_ref, rpm_ref)
        nxt, saturated = self.vehicle.step(state, cmd, vel, acc)
        if vel is None:
            speed = nxt.nu[..., :3].norm(dim=-1)
        else:
            # |nu - R^T v_c| = |R nu - v_c|, and R nu is the position update over the period
            # (semi-implicit Euler), so no second rotation matrix is needed
            speed = ((nxt.eta[..., :3] - state.eta[..., :3]) * (1.0 / self.dt) - vel).norm(dim=-1)
        # The autopilot clips to the limits itself, so the vehicle's own clipping rarely fires: a fin
        # command at the fin limit and an rpm reference outside the rpm range count as saturated too.
        lo, hi = self.autopilot.rpm_limits
        at_limit = torch.cat((cmd[..., :2].abs() >= self.autopilot.fin_limit_rad,
                              ((rpm_ref < lo) | (rpm_ref > hi)).unsqueeze(-1)), -1)
        return nxt, cmd, saturated | at_limit, speed

    def rollout(self, state: VehicleState, references: torch.Tensor, t0_s: torch.Tensor | float = 0.0,
                rng: BatchRNG | None = None) -> dict:
        """Run ``T`` control periods against a reference schedule; record the trajectory.

        Args:
            state: initial state ``[*E, A]``.
            references: ``[T, *E, A, 3]`` (yaw rad, depth m, rpm) per control period.
            t0_s: start time (s), scalar or ``[*E]``.
            rng: the envs' random streams; when given, the mean current evolves every period
                (without, it stays as sampled at the ocean's last reset).

        Returns a dict of time-major tensors: ``t_s [T]`` (s after ``t0_s``), ``eta [T, *E, A, 6]``, ``nu``,
        ``command [T, *E, A, 3]``, ``actuators``, ``saturated``, ``references``, and the final
        ``state``.
        """
        n = references.shape[0]
        batch = state.eta.shape[:-2]
        t0 = torch.as_tensor(t0_s, dtype=state.eta.dtype, device=state.eta.device).expand(batch)
        rec = {k: [] for k in ("eta", "nu", "command", "actuators", "saturated")}
        for k in range(n):
            ref = references[k]
            # from the step count, not accumulated: t + dt repeated drifts in float32 (0.17 s by 1000 s)
            t = t0 + k * self.dt
            state, cmd, sat, _ = self.substep(state, t, ref[..., 0], ref[..., 1], ref[..., 2])
            if rng is not None and not self.still_water:
                self.ocean.step(self.dt, rng)
            for key, val in (("eta", state.eta), ("nu", state.nu), ("command", cmd),
                             ("actuators", state.actuators), ("saturated", sat)):
                rec[key].append(val)
        out = {k: torch.stack(v) for k, v in rec.items()}
        out["t_s"] = torch.arange(1, n + 1, dtype=state.eta.dtype, device=state.eta.device) * self.dt
        out["references"] = references
        out["state"] = state
        return out


def reference_schedule(steps: int, dt: float, batch_shape, start_depth_m: float = 20.0, rpm: float = 1200.0,
                       step_at_s: float = 10.0, second_at_s: float = 70.0, yaw_step_rad: float = math.radians(30.0),
                       depth_step_m: float = 10.0, start_yaw_rad: float | torch.Tensor = 0.0,
                       device=None, dtype=torch.float32) -> torch.Tensor:
    """A two-step yaw/depth reference schedule ``[steps, *batch_shape, 3]`` (yaw rad, depth m, rpm).

    Heading ``start_yaw`` and depth ``start_depth_m`` until ``step_at_s``; then a ``yaw_step_rad``
    heading step and a ``depth_step_m`` dive; from ``second_at_s`` a step back through half of each
    (to -yaw/2 and +depth/2), which shows the response to a reversal.
    """
    t = torch.arange(1, steps + 1, device=device, dtype=dtype) * dt
    first = (t >= step_at_s).to(dtype)
    second = (t >= second_at_s).to(dtype)
    yaw = yaw_step_rad * (first - 1.5 * second)
    depth = start_depth_m + depth_step_m * (first - 0.5 * second)
    shape = (steps,) + (1,) * len(tuple(batch_shape))
    yaw = yaw.reshape(shape) + torch.as_tensor(start_yaw_rad, device=device, dtype=dtype)
    refs = torch.stack(torch.broadcast_tensors(yaw, depth.reshape(shape), torch.full(shape, rpm, device=device,
                                                                                       dtype=dtype)), -1)
    return refs.expand(steps, *batch_shape, 3).clone()
