"""``torch.compile`` settings for the small fixed-shape tensor programs of this package.

The simulation step and the sampler's U-Net pass are hundreds of tiny ops at the batch sizes used
here, so on CPU their cost is per-call overhead, not arithmetic; inductor fuses the elementwise and
normalisation ops between the matmuls into a few C++ kernels (benchmarks/bench_physics.py,
benchmarks/bench_policy.py).
"""

from __future__ import annotations

import torch

__all__ = ["RECOMPILE_LIMIT", "compile_step"]

#: Graphs dynamo keeps per compiled function before it runs it eager for good. Its default, 8, is
#: one graph per batch shape (or sea state, controller) for 8 of them; the experiments step envs of
#: more in one process (Figs. 5, 6 and Table II tile different numbers of envs, per sea and
#: controller). Past the limit a stage's numbers depended on the stages run before it in the same
#: process: compiled and eager normal draws can differ in the last bit, and episodes diverge from
#: there (the ``large`` preset's Fig. 6 TD3 rows changed). Not a speed-up for the experiments:
#: re-measured, its Table II took 1841 s compiled against 1606 s with the eager fallback
#: (BENCHMARKS.md), as compiling a new shape costs about what it saves on a 1000-step evaluation.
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
    process-wide setting, so that a process serving many batch shapes runs them all compiled.
    """
    if torch._dynamo.config.recompile_limit < RECOMPILE_LIMIT:
        torch._dynamo.config.recompile_limit = RECOMPILE_LIMIT
    on_cpu = device is None or torch.device(device).type == "cpu"
    return torch.compile(fn, dynamic=False, options={"cpp_wrapper": True} if on_cpu else None)
