"""Validation of the (yaw, depth) gain pairs shared by the controller configs."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["CHANNELS", "gain_pair"]

CHANNELS = ("yaw", "depth")


def gain_pair(owner: Any, key: str, *, positive: bool = False) -> tuple[float, float]:
    """Validate the (yaw, depth) pair ``owner.<key>`` (>= 0, or > 0 with ``positive``) and store it
    back on the frozen dataclass ``owner`` as a tuple of floats; errors name ``controller.<key>``."""
    value = getattr(owner, key)
    try:
        # float(True) would be a gain of 1, and the string "12" the pair (1, 2)
        if isinstance(value, (str, bytes)) or any(isinstance(v, bool) for v in value):
            raise TypeError
        pair = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"controller.{key} must be a (yaw, depth) pair of numbers, got {value!r}") from None
    if len(pair) != 2:
        raise ValueError(f"controller.{key} must have 2 entries (yaw, depth), got {len(pair)}: {value!r}")
    for channel, v in zip(CHANNELS, pair):
        if not math.isfinite(v):
            raise ValueError(f"controller.{channel}.{key} must be finite, got {v}")
        if positive and v <= 0:
            raise ValueError(f"controller.{channel}.{key} must be > 0, got {v}")
        if v < 0:
            raise ValueError(f"controller.{channel}.{key} must be >= 0, got {v}")
    object.__setattr__(owner, key, pair)
    return pair
