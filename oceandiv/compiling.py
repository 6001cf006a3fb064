"""``torch.compile`` settings for the small fixed-shape tensor programs of this package.

The simulation step and the sampler's U-Net pass are hundreds of tiny ops at the batch sizes used
here, so on CPU their cost is per-call overhead, not arithmetic; inductor fuses the elementwise and
normalisation ops between the matmuls into a few C++ kernels (benchmarks/bench_physics.py,
benchmarks/bench_policy.py).
"""

from __future__ import annotations

import torch

__all__ = ["RECOMPILE_LIMIT", "compile_step"]

#: Graphs dynamo keeps per compiled function before it falls back to eager for good. Its default, 8,
#: is one graph per batch shape for 8 shapes; the experiments evaluate envs of more sizes than that in
#: one process (Fig. 5, Fig. 6 and Table II tile different numbers of envs from one state), and the
#: eager fallback made the ``large`` preset's Table II take 27 min instead of a few.
RECOMPILE_LIMIT = 64


def compile_step(fn, device: torch.device | str | None = None):
    """``torch.compile`` for a small fixed-shape tensor program on ``device`` (None: CPU).

    ``dynamic=False`` gives each batch shape its own fully specialised graph (no symbolic-shape
    guards). On CPU, ``cpp_wrapper`` makes inductor launch the fused kernels from generated C++
    instead of a Python wrapper, which removes ~2 us of Python per kernel argument (~30 % of a
    physics call at batch 1) for a few extra seconds of compilation; that measurement is CPU-only,
    and a CUDA C++ wrapper needs the CUDA toolkit's headers at run time, so CUDA keeps inductor's
    default (Triton kernels launched from Python; not yet measured on a GPU).

    Dynamo's per-function recompile limit is raised to at least :data:`RECOMPILE_LIMIT`, a
    process-wide setting, so that a process serving many batch shapes keeps compiling them.
    """
    if torch._dynamo.config.recompile_limit < RECOMPILE_LIMIT:
        torch._dynamo.config.recompile_limit = RECOMPILE_LIMIT
    on_cpu = device is None or torch.device(device).type == "cpu"
    return torch.compile(fn, dynamic=False, options={"cpp_wrapper": True} if on_cpu else None)
