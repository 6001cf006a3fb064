"""Training checkpoints: written atomically, validated on load.

A checkpoint is one ``torch.save`` file holding a dict with ``format`` = :data:`FORMAT` and the
entries listed in :data:`REQUIRED`. Writing goes to ``<path>.tmp`` first and is renamed over
``path`` (``os.replace``), so a crash mid-write never leaves a truncated checkpoint behind.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

import torch

__all__ = ["FORMAT", "REQUIRED", "CheckpointError", "save_checkpoint", "load_checkpoint", "buffer_state",
           "load_buffer_state", "checkpoint_path", "run_dir_of", "restore_part"]

FORMAT = "oceandiv-checkpoint-v1"
REQUIRED = ("format", "config", "modules", "optimizers", "rng", "progress")


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used (missing, unreadable, wrong format or contents)."""


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` (must hold the :data:`REQUIRED` entries except ``format``) atomically: to a
    temporary file beside ``path``, flushed to disk, then renamed over it, so that ``path`` is always
    a whole checkpoint (the previous one if writing fails or the machine stops mid-write)."""
    path = Path(path)
    missing = [k for k in REQUIRED if k != "format" and k not in payload]
    if missing:
        raise CheckpointError(f"checkpoint payload lacks {missing}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with tmp.open("wb") as f:
            torch.save({"format": FORMAT, **payload}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def load_checkpoint(path: str | Path, map_location="cpu", mmap: bool = False) -> dict[str, Any]:
    """Read and validate a checkpoint; raises :class:`CheckpointError` naming what is wrong.

    ``mmap=True`` maps the tensors instead of reading them (cheap when only the config is needed)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint: no checkpoint file at {str(path)!r}")
    try:
        data = torch.load(path, map_location=map_location, weights_only=False, mmap=mmap)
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


def restore_part(path: str | Path, kind: str, name: str, load: Callable[[Any], Any], state: Any) -> None:
    """``load(state)`` for one part of checkpoint ``path`` (a module's or optimizer's state dict, an
    entry). A missing part (``state is None``) or one whose load fails (a module with other keys or
    shapes, an optimizer with other parameter groups; torch does not check an optimizer's state
    shapes) raises :class:`CheckpointError` naming the file and the part, with torch's reason."""
    if state is None:
        raise CheckpointError(f"checkpoint: {str(path)!r} lacks {kind} {name!r}")
    try:
        load(state)
    except (RuntimeError, KeyError, ValueError, TypeError) as e:
        reason = " ".join(str(e).split())[:800]  # torch lists the keys on the lines after its first
        raise CheckpointError(f"checkpoint: {kind} {name!r} of {str(path)!r} does not fit this code and config "
                              f"({type(e).__name__}: {reason})") from None


def checkpoint_path(run_dir: str | Path, name: str = "last.pt") -> Path:
    """Where a run keeps its checkpoint ``name``: ``<run_dir>/checkpoints/<name>`` (the layout
    :func:`run_dir_of` inverts; ``last.pt`` is the one a run resumes from)."""
    return Path(run_dir) / "checkpoints" / name


def run_dir_of(checkpoint: str | Path, instead: str | None = None) -> Path:
    """The run directory of a training checkpoint ``<run_dir>/checkpoints/<name>``, where a resumed
    run goes on writing. A file elsewhere raises :class:`CheckpointError`: its parent's parent is no
    run directory, and the run's logs and evaluation files would land beside unrelated files. With
    ``instead`` (a setting naming another directory, e.g. ``out_dir``) the error says to set that."""
    path = Path(checkpoint).resolve()
    if path.parent.name != "checkpoints":
        if instead is not None:
            raise CheckpointError(f"checkpoint={str(checkpoint)!r} is not inside a run's checkpoints/ directory, so it "
                                  f"has no run directory to write into: set {instead}=<a directory>")
        raise CheckpointError(f"resume={str(checkpoint)!r} is not inside a run's checkpoints/ directory; a run "
                              "continues in its own directory (<run_dir>/checkpoints/<name>.pt): copy the file to "
                              "<some run_dir>/checkpoints/ to continue it there")
    return path.parent.parent


def _resize_rows(data: dict, old: int, new: int) -> dict:
    """A TensorDict state dict (flat keys, ``_metadata`` with per-level batch sizes) whose leading
    dimension ``old`` becomes ``new``: cut (``new < old``) or zero-padded (``new > old``)."""

    def resize(v):
        if not (isinstance(v, torch.Tensor) and v.shape[:1] == (old,)):
            return v
        if new <= old:  # a compact copy (a view would save the whole storage), on the host: torch.save writes from there
            return v[:new].to("cpu", copy=True)
        full = v.new_zeros((new, *v.shape[1:]))
        full[:old] = v
        return full

    out = type(data)((k, resize(v)) for k, v in data.items())
    meta = getattr(data, "_metadata", None)
    if meta is not None:
        out._metadata = type(meta)(
            (level, {**m, "batch_size": torch.Size((new, *m["batch_size"][1:]))}
             if m.get("batch_size") is not None and tuple(m["batch_size"][:1]) == (old,) else m)
            for level, m in meta.items())
    return out


def buffer_state(buffer) -> dict[str, Any]:
    """``buffer.state_dict()`` holding only the filled rows of its storage.

    A ``LazyTensorStorage`` allocates its whole capacity on first write and its ``state_dict``
    holds all of it: 1.4 GB for the default 300 k frames of the data-collection task even when a
    short run filled 1 % of it. Rows past ``len(buffer)`` were never written, so they are dropped
    here and re-allocated (zeros) by :func:`load_buffer_state`."""
    state = buffer.state_dict()
    storage = state["_storage"]
    capacity, n, data = buffer.storage.max_size, storage.get("_len", 0), storage.get("_storage")
    if isinstance(data, dict) and n < capacity:
        storage["_storage"] = _resize_rows(data, capacity, n)
        storage["capacity"] = capacity
    return state


def load_buffer_state(buffer, state: dict[str, Any]) -> None:
    """Load a :func:`buffer_state` (or a plain ``state_dict``) into ``buffer``; its capacity must match."""
    storage = dict(state["_storage"])
    capacity = storage.pop("capacity", None)
    if capacity is not None:
        if capacity != buffer.storage.max_size:
            raise CheckpointError(f"checkpoint: replay buffer capacity {capacity} differs from "
                                  f"train.buffer_size={buffer.storage.max_size}")
        storage["_storage"] = _resize_rows(storage["_storage"], storage["_len"], capacity)
    buffer.load_state_dict({**state, "_storage": storage})
