"""Data-collection env throughput: env-steps per second (1 env-step = 1 s simulated, all AUVs).

    python benchmarks/bench_env.py [--batches 1 256] [--seas ideal es] [--steps 20] [--repeats 3] [--compile]

One intra-op thread; a fixed random action; the ratio batch-max / batch-min measured in the same run.
Each figure is the best of ``--repeats`` timed runs of ``--steps`` steps: on a shared machine the
least disturbed run is the one that measures the env. Beside wall-clock, the process CPU time per
step is printed: on a loaded machine it excludes the time other processes hold the core (the
throughput then quoted is 1 / CPU time). With ``--compile`` the first step, which compiles (or loads
the compiled graphs from inductor's on-disk cache), is timed on its own.
"""

from __future__ import annotations

import argparse
import time

import torch
from _timing import clock

from oceandiv.envs.data_collection import DataCollectionEnv


def measure(batch: int, sea: str, steps: int, repeats: int, compile: bool,
            device: str) -> tuple[float, float, float]:
    """(wall seconds per env-step, CPU seconds per env-step, seconds of the first step)."""
    env = DataCollectionEnv(sea_state=sea, batch_size=(batch,), seed=0, compile_physics=compile, device=device)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    td.set(("agents", "action"), (torch.rand(batch, env.n_auv, 3, generator=gen) * 2 - 1).to(device))
    t0 = clock(device)
    env.step(td)
    first = clock(device) - t0
    best = best_cpu = float("inf")
    for _ in range(repeats):
        t0, c0 = clock(device), time.process_time()
        for _ in range(steps):
            env.step(td)
        best = min(best, (clock(device) - t0) / steps)
        best_cpu = min(best_cpu, (time.process_time() - c0) / steps)
    return best, best_cpu, first


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 256])
    ap.add_argument("--seas", nargs="+", default=["ideal", "es"])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--compile", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, device {args.device}")
    for compile in [False] + ([True] if args.compile else []):
        mode = "compiled" if compile else "eager"
        for sea in args.seas:
            res = {}
            for b in args.batches:
                sec, cpu, first = measure(b, sea, args.steps, args.repeats, compile, args.device)
                res[b] = b / sec
                extra = f"   (first step incl. compilation {first:.1f} s)" if compile else ""
                print(f"{mode:8s} sea {sea:5s} batch {b:4d}: {sec * 1e3:8.2f} ms/step {b / sec:10,.0f} env-steps/s"
                      f" | CPU {cpu * 1e3:8.2f} ms/step {b / cpu:10,.0f} env-steps/s" + extra)
            lo, hi = min(args.batches), max(args.batches)
            print(f"{mode:8s} sea {sea:5s} throughput ratio batch {hi} / batch {lo}: {res[hi] / res[lo]:.1f}x")


if __name__ == "__main__":
    main()
