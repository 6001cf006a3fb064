"""The benchmarks' clock: ``time.perf_counter()`` after the device's queued work has finished.

CUDA kernels run asynchronously: without a synchronisation a timer reads when the work was
launched, not when it ended, and work queued before ``t0`` (warm-up, compilation) lands inside the
timed region. On CPU this is ``time.perf_counter()``.
"""

from __future__ import annotations

import time

import torch


def clock(device: torch.device | str | None = None) -> float:
    """Seconds (``time.perf_counter``), read after ``torch.cuda.synchronize()`` when ``device`` is
    CUDA (or, for None, whenever CUDA is initialised)."""
    dev = None if device is None else torch.device(device)
    if (dev is None and torch.cuda.is_initialized()) or (dev is not None and dev.type == "cuda"):
        torch.cuda.synchronize()
    return time.perf_counter()
