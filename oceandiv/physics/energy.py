"""AUV power draw (propulsion + hotel load, or hovering).

The model is the one of docs/DESIGN.md §4.5, itself taken from the predecessor code of the Ocean Diviner
paper's authors: while moving at speed V (m/s)

    F = 0.5 Cd S V^2,   eta(V) = c3 V^3 + c2 V^2 + c1 V + c0,   P = F V / eta(V) + P_hotel,

with Cd = 0.7, S = 60, (c3, c2, c1, c0) = (-0.081, 0.215, -0.01, 0.541) and P_hotel = 15 W; while
hovering over a sensor node to collect data, P = P_hover + P_hotel = 90 + 15 W. The drag is the
quadratic drag law (Fossen 2021, Handbook of Marine Craft Hydrodynamics, §6.4) with the water
density folded into S; the efficiency cubic is an empirical propeller/motor fit of that code, with
no published source. The paper reports energy consumption (EC) as mean power over the episode (W).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from oceandiv.checks import is_real

__all__ = ["MIN_EFFICIENCY", "PropulsionEnergy"]

MIN_EFFICIENCY = 0.05
"""Smallest propulsive efficiency `PropulsionEnergy` accepts over its speed range; it bounds
P = F V / eta away from the division blow-up a fitted polynomial reaches past its zero."""


@dataclass(frozen=True)
class PropulsionEnergy:
    """Electrical power of a REMUS-class AUV, moving or hovering (docs/DESIGN.md §4.5; predecessor code).

    Fields (validated; ValueError names the field):
    - `drag_coefficient` Cd (> 0), default 0.7.
    - `reference_area` S (> 0), default 60. Honest caveat: this is the predecessor code's value, and
      with F = 0.5 Cd S V^2 (no density term) it is a lumped rho*A coefficient in kg/m, not an area
      in m^2. Read as rho*A with rho = 1026 kg/m^3 it means A = 0.058 m^2, about twice the REMUS 100
      frontal area pi (0.19/2)^2 = 0.028 m^2; with Cd = 0.7 the drag at 1.5 m/s (47 N) is about 3.4x
      that of the REMUS figures of Allen et al. (2000) (Cd = 0.42 on the frontal area, 14 N). Kept
      for comparability with the paper's EC numbers.
    - `efficiency_coeffs` (c3, c2, c1, c0) of eta(V), highest power first.
    - `efficiency_max_speed_mps` (> 0), default 2.5 (the REMUS 100 top speed at 1525 rpm): the
      validity range of the efficiency fit is taken as [0, 2.5] m/s, where the default cubic lies in
      [0.541, 0.748]. Beyond it the cubic falls to 0 near 3.25 m/s and then goes negative, so eta is
      evaluated at min(|V|, efficiency_max_speed_mps): above the range, power keeps the cubic drag
      growth at the efficiency of the range's end. The coefficients are rejected unless
      MIN_EFFICIENCY <= eta <= 1 on the whole range, so the division can never blow up.
    - `hotel_power_w` (>= 0), default 15 W: sensors, computer, always on.
    - `hover_thruster_power_w` (>= 0), default 90 W: station keeping over a node, on top of the
      hotel load (named so that `hover_power_w()`, the total 105 W, stays the method name).

    Speeds are magnitudes in m/s: a negative value (sternway) costs what its absolute value does.
    """

    drag_coefficient: float = 0.7
    reference_area: float = 60.0
    efficiency_coeffs: tuple[float, float, float, float] = (-0.081, 0.215, -0.01, 0.541)
    efficiency_max_speed_mps: float = 2.5
    hotel_power_w: float = 15.0
    hover_thruster_power_w: float = 90.0

    _eta_over_drag: tuple[float, float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        checks = (  # the ranges are tested after is_real: a string or None is refused by name, not a TypeError
            ("drag_coefficient", lambda v: v > 0.0, "> 0"),
            ("reference_area", lambda v: v > 0.0, "> 0"),
            ("efficiency_max_speed_mps", lambda v: v > 0.0, "> 0"),
            ("hotel_power_w", lambda v: v >= 0.0, ">= 0"),
            ("hover_thruster_power_w", lambda v: v >= 0.0, ">= 0"),
        )
        for name, ok, allowed in checks:
            value = getattr(self, name)
            if not (is_real(value) and ok(value)):
                raise ValueError(f"PropulsionEnergy.{name} must be finite and {allowed}, got {value!r}")
        coeffs = tuple(float(c) for c in self.efficiency_coeffs)
        if len(coeffs) != 4 or not all(math.isfinite(c) for c in coeffs):
            raise ValueError(
                f"PropulsionEnergy.efficiency_coeffs must be 4 finite numbers (c3, c2, c1, c0), "
                f"got {self.efficiency_coeffs!r}"
            )
        object.__setattr__(self, "efficiency_coeffs", coeffs)
        lo, hi = _cubic_range(coeffs, self.efficiency_max_speed_mps)
        if not (lo >= MIN_EFFICIENCY and hi <= 1.0):
            raise ValueError(
                f"PropulsionEnergy.efficiency_coeffs must give {MIN_EFFICIENCY} <= eta(V) <= 1 for V in "
                f"[0, efficiency_max_speed_mps={self.efficiency_max_speed_mps}] m/s, got eta in "
                f"[{lo:.4g}, {hi:.4g}] for {coeffs}"
            )
        drag_factor = 0.5 * self.drag_coefficient * self.reference_area
        object.__setattr__(self, "_eta_over_drag", tuple(c / drag_factor for c in coeffs))

    def propulsion_efficiency(self, speed_mps: torch.Tensor) -> torch.Tensor:
        """eta(min(|V|, efficiency_max_speed_mps)), dimensionless, any shape; dtype/device of V."""
        return self._cubic_of_magnitude(speed_mps.abs(), self.efficiency_coeffs)

    def _cubic_of_magnitude(self, v: torch.Tensor, coeffs: tuple[float, ...]) -> torch.Tensor:
        c3, c2, c1, c0 = coeffs
        v = v.clamp_max(self.efficiency_max_speed_mps)
        return (v * c3).add_(c2).mul_(v).add_(c1).mul_(v).add_(c0)

    def moving_power_w(self, speed_mps: torch.Tensor) -> torch.Tensor:
        """P = 0.5 Cd S |V|^3 / eta(V) + P_hotel in W, V in m/s (any shape; dtype/device of V)."""
        v = speed_mps.abs()
        # |V|^3 / (eta / (0.5 Cd S)): the drag factor is folded into the cubic, one multiply fewer.
        return v.pow(3).div_(self._cubic_of_magnitude(v, self._eta_over_drag)).add_(self.hotel_power_w)

    def hover_power_w(self) -> float:
        """Power while hovering to collect, P_hover + P_hotel in W (105 W by default)."""
        return self.hover_thruster_power_w + self.hotel_power_w

    def power_w(self, speed_mps: torch.Tensor, hovering: torch.Tensor) -> torch.Tensor:
        """Per-AUV power in W: `hover_power_w()` where the bool tensor `hovering` is True, else
        `moving_power_w(speed_mps)`; the two broadcast together (e.g. both `[*E, A]`)."""
        return torch.where(hovering, self.hover_power_w(), self.moving_power_w(speed_mps))


def _cubic_range(coeffs: tuple[float, float, float, float], v_max: float) -> tuple[float, float]:
    """Min and max of c3 v^3 + c2 v^2 + c1 v + c0 over [0, v_max]: endpoints and interior stationary points."""
    c3, c2, c1, c0 = coeffs
    candidates = [0.0, v_max]
    a, b, c = 3.0 * c3, 2.0 * c2, c1  # derivative a v^2 + b v + c
    if a != 0.0:
        disc = b * b - 4.0 * a * c
        if disc >= 0.0:
            candidates += [(-b + s * math.sqrt(disc)) / (2.0 * a) for s in (1.0, -1.0)]
    elif b != 0.0:
        candidates.append(-c / b)
    values = [((c3 * v + c2) * v + c1) * v + c0 for v in candidates if 0.0 <= v <= v_max]
    return min(values), max(values)
