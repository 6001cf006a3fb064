"""Type predicates shared by the config and argument checks.

Python's ``bool`` is a subclass of ``int``, so ``isinstance(True, int)`` holds and a YAML ``true``
typed where a count or a length belongs would pass a plain ``isinstance`` check as 1; these
predicates refuse it."""

from __future__ import annotations

import math
import numbers
import typing
from typing import Optional

__all__ = ["is_int", "is_real", "checked_seed", "field_types", "whole_floats_as_ints", "SEED_RANGE"]

#: Seeds are int64 (torch generators, the per-env streams of :mod:`oceandiv.rng`).
SEED_RANGE = (-(2**63), 2**63 - 1)


def is_int(v) -> bool:
    """``v`` is an integer (Python or numpy), not a bool."""
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def is_real(v) -> bool:
    """``v`` is a finite real number (int or float, Python or numpy), not a bool."""
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def checked_seed(seed, key: str = "seed") -> int:
    """``seed`` as an ``int``; ``ValueError`` naming ``key`` unless it is an integer (not a bool, not
    None: streams are seeded explicitly, so a missing seed is an error rather than a silent 0)."""
    if not (is_int(seed) and SEED_RANGE[0] <= seed <= SEED_RANGE[1]):
        raise ValueError(f"{key} must be an integer, got {seed!r}" if not is_int(seed) else
                         f"{key} must be an integer in [-2**63, 2**63 - 1] (int64), got {seed!r}")
    return int(seed)


def field_types(schema: type) -> dict:
    """The resolved type hints of dataclass ``schema``'s fields ({} where they do not resolve)."""
    try:
        return typing.get_type_hints(schema)
    except Exception:  # noqa: BLE001 -- unresolvable annotations: callers then check nothing by type
        return {}


def whole_floats_as_ints(schema: type, values: dict) -> dict:
    """``values`` with each whole float given for an ``int`` field of dataclass ``schema`` as that
    int: Hydra reads ``2e5`` or ``2.0`` on the command line as a float. ``2.5`` stays a float, for the
    dataclass to refuse by name."""
    hints = field_types(schema)
    return {k: int(v) if isinstance(v, float) and v.is_integer() and hints.get(k) in (int, Optional[int]) else v
            for k, v in values.items()}
