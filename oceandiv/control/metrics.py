"""Tracking metrics for the low-level controllers: error statistics, step-response figures, chattering.

Two forms, on the same definitions:

- functions on recorded trajectories, time first: ``[T, *B]`` (errors) or ``[T, *B, ...]``
  (commands), sample k at time k dt;
- :class:`TrackingStats`, a streaming accumulator the environment updates once per control step
  (no trajectory kept), reset by mask when episodes end.

Definitions. ``error = reference - measured`` (yaw wrapped to (-pi, pi], rad; depth in m).
Error statistics are those of the error magnitude |e|, as Ocean Diviner reports (its "mean" and
"std" of yaw and depth error are positive magnitudes): ``mean`` = mean |e|, ``std`` = population
standard deviation of |e|, ``mse`` = mean e^2. Step-response figures follow Ogata (2010), "Modern
Control Engineering", 5th ed., §5-3, measured on the error after a reference step of size
``e_0 = error[0]``: overshoot is the largest excursion past the reference, in % of |e_0|; settling
time is the first time after which |e| stays within a band (2 % of |e_0| by default, or an
absolute tolerance) to the end of the record, ``inf`` if the last sample is outside it. Fin total
variation sum_k |u_k - u_{k-1}| measures chattering (rad).
"""
from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import torch

from oceandiv.checks import is_real

__all__ = [
    "error_stats",
    "overshoot_pct",
    "settling_time",
    "total_variation",
    "step_response_metrics",
    "TrackingStats",
]


def _check_time_major(x: torch.Tensor, name: str) -> None:
    if x.ndim < 1 or x.shape[0] < 1:
        raise ValueError(f"{name} must be time-major [T, *B] with T >= 1, got shape {tuple(x.shape)}")


def error_stats(error: torch.Tensor) -> dict[str, torch.Tensor]:
    """Mean and (population) std of |e| and the MSE over time of ``error [T, *B]``; each ``[*B]``."""
    _check_time_major(error, "error")
    mag = error.abs()
    return {"mean": mag.mean(0), "std": mag.std(0, correction=0), "mse": (error * error).mean(0)}


def overshoot_pct(error: torch.Tensor, step: torch.Tensor | float | None = None) -> torch.Tensor:
    """Overshoot ``[*B]`` in % of |step| from ``error [T, *B]`` after a reference step.

    ``step`` (``[*B]`` or a number, same units as the error) is the error right after the step,
    ``error[0]`` by default. The output passes the reference when the error changes sign, so the
    overshoot is ``max(0, max_k(-e_k sign(step))) / |step| * 100``; NaN where the step is 0 (a
    channel that was not stepped has no overshoot to measure).
    """
    _check_time_major(error, "error")
    step = error[0] if step is None else torch.as_tensor(step, dtype=error.dtype, device=error.device)
    past = (-error * torch.sign(step)).amax(0).clamp_min(0.0)
    return past / step.abs() * 100.0


def settling_time(error: torch.Tensor, tol: torch.Tensor | float, dt: float) -> torch.Tensor:
    """Settling time ``[*B]`` (s): first k dt after which |e| <= tol for every later sample.

    ``error [T, *B]`` sampled every ``dt`` s; ``tol`` an absolute band (``[*B]`` or a number).
    0 if the record starts and stays inside; ``inf`` if the last sample is outside the band.
    """
    _check_time_major(error, "error")
    if not (is_real(dt) and dt > 0):
        raise ValueError(f"dt must be a finite number > 0, got {dt}")
    inside = error.abs() <= torch.as_tensor(tol, dtype=error.dtype, device=error.device)
    # Length of the final run of in-band samples: cumulative product from the end.
    tail = inside.flip(0).to(torch.int64).cumprod(0).sum(0)
    t = (error.shape[0] - tail).to(error.dtype) * dt
    return torch.where(tail > 0, t, torch.full_like(t, math.inf))


def total_variation(u: torch.Tensor) -> torch.Tensor:
    """Total variation sum_k |u_k - u_{k-1}| over time of ``u [T, *B, ...]``; shape ``[*B, ...]``."""
    _check_time_major(u, "u")
    return (u[1:] - u[:-1]).abs().sum(0)


def step_response_metrics(
    error: torch.Tensor, dt: float, band: float = 0.02, tol: torch.Tensor | float | None = None
) -> dict[str, torch.Tensor]:
    """Overshoot (%), settling time (s) and error statistics of a step response ``error [T, *B]``.

    The step is ``error[0]``; the settling band is ``band * |error[0]|`` unless an absolute ``tol``
    is given. Returns ``overshoot_pct``, ``settling_time_s``, ``mean``, ``std``, ``mse`` (each ``[*B]``).
    """
    _check_time_major(error, "error")
    if not (is_real(band) and band > 0):
        raise ValueError(f"band must be a finite number > 0, got {band}")
    step = error[0]
    out = {
        "overshoot_pct": overshoot_pct(error, step),
        "settling_time_s": settling_time(error, band * step.abs() if tol is None else tol, dt),
    }
    out.update(error_stats(error))
    return out


class TrackingStats:
    """Streaming yaw/depth tracking statistics and fin total variation for a batch ``[*B]``.

    Call :meth:`update` once per control step with the yaw error (rad), depth error (m) and the
    fin command ``[*B, 2]`` (rudder, stern plane; rad). :meth:`compute` returns, per row, the
    statistics of :func:`error_stats` since the row's last reset (``yaw_mean``, ``yaw_std``,
    ``yaw_mse``, ``depth_mean``, ``depth_std``, ``depth_mse``), the fin total variations
    ``rudder_tv`` and ``stern_tv`` (rad) and ``steps``; the error statistics of a row with no
    update since its reset are NaN.
    ``moving [*B]`` (bool, optional) marks the rows under way at that step: the same error statistics
    over those steps alone come as ``yaw_mean_moving`` ... ``depth_mse_moving`` with their count
    ``steps_moving``. A vehicle at 0 rpm (a data-collecting AUV hovering at its sensor node) has no fin
    authority, so its errors say little about the controller; without ``moving`` every step counts.
    Accumulators are float64 sums (std from E[e^2] - E[|e|]^2, clamped at 0), allocated on the
    first update; :meth:`compute` returns the inputs' dtype. In float32 that difference cancels: a
    1000-s episode at 20 Hz sums 20,000 steps, and an error of 10 +- 0.001 has E[e^2] - E[|e|]^2 =
    1e-6, below float32's resolution of E[e^2] = 100 (about 1e-5).
    """

    def __init__(self) -> None:
        self._n: torch.Tensor | None = None

    def _allocate(self, e: torch.Tensor) -> None:
        acc = torch.float64
        self._n = torch.zeros(e.shape[:-1], dtype=acc, device=e.device)
        self._sum_abs = torch.zeros_like(e, dtype=acc)
        self._sum_sq = torch.zeros_like(e, dtype=acc)
        self._n_moving = torch.zeros_like(self._n)
        self._sum_abs_moving = torch.zeros_like(e, dtype=acc)
        self._sum_sq_moving = torch.zeros_like(e, dtype=acc)
        self._tv = torch.zeros_like(e, dtype=acc)
        # NaN previous command: the next update adds no variation for that row.
        self._prev = torch.full_like(e, math.nan)
        self._key = (e.shape, e.dtype, e.device)

    def update(self, yaw_err: torch.Tensor, depth_err: torch.Tensor, fin_cmd: torch.Tensor,
               moving: torch.Tensor | None = None) -> None:
        """Accumulate one step: ``yaw_err [*B]`` (rad), ``depth_err [*B]`` (m), ``fin_cmd [*B, 2]``
        (rad), ``moving [*B]`` (bool, default all) the rows under way."""
        e = torch.stack((yaw_err, depth_err), -1)
        if fin_cmd.shape != e.shape:
            raise ValueError(f"fin_cmd must have shape {tuple(e.shape)} ([*B, 2]), got {tuple(fin_cmd.shape)}")
        if moving is not None and moving.shape != e.shape[:-1]:
            raise ValueError(f"moving must have the batch shape {tuple(e.shape[:-1])}, got {tuple(moving.shape)}")
        if self._n is None or self._key != (e.shape, e.dtype, e.device):
            self._allocate(e)
        self._n = self._n + 1.0
        e64 = e.to(torch.float64)
        abs_e, sq_e = e64.abs(), e64 * e64
        self._sum_abs = self._sum_abs + abs_e
        self._sum_sq = self._sum_sq + sq_e
        if moving is None:
            self._n_moving = self._n_moving + 1.0
            self._sum_abs_moving = self._sum_abs_moving + abs_e
            self._sum_sq_moving = self._sum_sq_moving + sq_e
        else:
            # where, not a 0/1 weight: a non-finite error of a row at rest must stay out (0 * inf = nan)
            m = moving.unsqueeze(-1)
            self._n_moving = self._n_moving + moving.to(torch.float64)
            self._sum_abs_moving = self._sum_abs_moving + torch.where(m, abs_e, 0.0)
            self._sum_sq_moving = self._sum_sq_moving + torch.where(m, sq_e, 0.0)
        # NaN marks "no previous command" (after a reset); a NaN or Inf command itself propagates
        self._tv = self._tv + torch.where(self._prev.isnan(), 0.0, (fin_cmd - self._prev).abs()).to(torch.float64)
        self._prev = fin_cmd

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Clear the rows where ``mask [*B]`` is True (all rows if None)."""
        if self._n is None:
            return
        if mask is None:
            mask = torch.ones(self._n.shape, dtype=torch.bool, device=self._n.device)
        if mask.shape != self._n.shape:
            raise ValueError(f"reset mask must have the batch shape {tuple(self._n.shape)}, got {tuple(mask.shape)}")
        m = mask.unsqueeze(-1)
        self._n = self._n.masked_fill(mask, 0.0)
        self._sum_abs = self._sum_abs.masked_fill(m, 0.0)
        self._sum_sq = self._sum_sq.masked_fill(m, 0.0)
        self._n_moving = self._n_moving.masked_fill(mask, 0.0)
        self._sum_abs_moving = self._sum_abs_moving.masked_fill(m, 0.0)
        self._sum_sq_moving = self._sum_sq_moving.masked_fill(m, 0.0)
        self._tv = self._tv.masked_fill(m, 0.0)
        self._prev = self._prev.masked_fill(m, math.nan)

    def restore_missing(self, names: Sequence[str]) -> None:
        """An env snapshot from before the ``*_moving`` statistics: the episode's steps so far count
        as under way (so its moving statistics include them), with a warning."""
        if not any(n.endswith("_moving") for n in names) or self._n is None:
            return
        warnings.warn("the env snapshot predates the moving-only tracking statistics: its episode's steps so far "
                      "count as moving in yaw/depth_err_*_moving", stacklevel=2)
        self._n_moving, self._sum_abs_moving, self._sum_sq_moving = (
            self._n.clone(), self._sum_abs.clone(), self._sum_sq.clone())

    def compute(self) -> dict[str, torch.Tensor]:
        """Per-row statistics since the last reset (see the class docstring); ``{}`` before any update."""
        if self._n is None:
            return {}
        out = {**_error_moments(self._n, self._sum_abs, self._sum_sq, ""),
               **_error_moments(self._n_moving, self._sum_abs_moving, self._sum_sq_moving, "_moving"),
               "rudder_tv": self._tv[..., 0], "stern_tv": self._tv[..., 1],
               "steps": self._n, "steps_moving": self._n_moving}
        dtype = self._key[1]
        return {k: v.to(dtype) for k, v in out.items()}


def _error_moments(n: torch.Tensor, sum_abs: torch.Tensor, sum_sq: torch.Tensor, suffix: str) -> dict:
    """Mean and std of |e| and the MSE per channel from the sums of |e| and e^2 over n steps."""
    n = n.unsqueeze(-1)
    mean = sum_abs / n
    mse = sum_sq / n
    std = (mse - mean * mean).clamp_min(0.0).sqrt()
    return {f"{ch}_{k}{suffix}": v[..., i] for i, ch in enumerate(("yaw", "depth"))
            for k, v in (("mean", mean), ("std", std), ("mse", mse))}
