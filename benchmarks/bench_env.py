"""Data-collection env throughput: env-steps per second (1 env-step = 1 s simulated, all AUVs).

    python benchmarks/bench_env.py [--batches 1 256] [--seas ideal es] [--steps 20] [--compile]

One intra-op thread; a fixed random action; the ratio batch-max / batch-min measured in the same run.
"""

from __future__ import annotations

import argparse
import time

import torch

from oceandiv.envs.data_collection import DataCollectionEnv


def measure(batch: int, sea: str, steps: int, compile: bool, device: str) -> float:
    env = DataCollectionEnv(sea_state=sea, batch_size=(batch,), seed=0, compile_physics=compile, device=device)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    td.set(("agents", "action"), (torch.rand(batch, env.n_auv, 3, generator=gen) * 2 - 1).to(device))
    t0 = time.perf_counter()
    env.step(td)  # warm-up (and compilation)
    warm = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(td)
    sec = (time.perf_counter() - t0) / steps
    if compile:
        print(f"    (first step incl. compilation: {warm:.1f} s)")
    return sec


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 256])
    ap.add_argument("--seas", nargs="+", default=["ideal", "es"])
    ap.add_argument("--steps", type=int, default=20)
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
                sec = measure(b, sea, args.steps, compile, args.device)
                res[b] = b / sec
                print(f"{mode:8s} sea {sea:5s} batch {b:4d}: {sec * 1e3:8.2f} ms/step {b / sec:10,.0f} env-steps/s")
            lo, hi = min(args.batches), max(args.batches)
            print(f"{mode:8s} sea {sea:5s} throughput ratio batch {hi} / batch {lo}: {res[hi] / res[lo]:.1f}x")


if __name__ == "__main__":
    main()
