"""Training checkpoints: written atomically, validated on load.

A checkpoint is one ``torch.save`` file holding a dict with ``format`` = :data:`FORMAT` and the
entries listed in :data:`REQUIRED`. Writing goes to ``<path>.tmp`` first and is renamed over
``path`` (``os.replace``), so a crash mid-write never leaves a truncated checkpoint behind.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

__all__ = ["FORMAT", "REQUIRED", "CheckpointError", "save_checkpoint", "load_checkpoint"]

FORMAT = "oceandiv-checkpoint-v1"
REQUIRED = ("format", "config", "modules", "optimizers", "rng", "progress")


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used (missing, unreadable, wrong format or contents)."""


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` (must hold the :data:`REQUIRED` entries except ``format``) atomically."""
    path = Path(path)
    missing = [k for k in REQUIRED if k != "format" and k not in payload]
    if missing:
        raise CheckpointError(f"checkpoint payload lacks {missing}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": FORMAT, **payload}, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path, map_location="cpu") -> dict[str, Any]:
    """Read and validate a checkpoint; raises :class:`CheckpointError` naming what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint: no checkpoint file at {str(path)!r}")
    try:
        data = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means "not a checkpoint"
        raise CheckpointError(f"checkpoint: {str(path)!r} is not a readable checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        fmt = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise CheckpointError(f"checkpoint: {str(path)!r} is not an oceandiv checkpoint (format {fmt!r}, "
                              f"expected {FORMAT!r})")
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise CheckpointError(f"checkpoint: {str(path)!r} lacks entries {missing}")
    return data
