"""Collection throughput of the Ray path (collector=ray) against the in-process collector.

    python benchmarks/bench_ray.py [--agent diffusion_td3] [--envs 4] [--steps 10] [--batches 6]
           [--override agent.diffusion.n_steps=10 ...]

Configurations, all measured in this one run on a local Ray instance of ``--cpus`` CPUs (default:
``os.cpu_count()``), collecting ``--batches`` batches of ``--steps`` env steps per env after one
warm-up batch (worker start-up and the first weight sync are reported apart, not in frames/s):

    local       in-process TorchRL Collector, --envs envs
    ray 1x E    1 Ray worker of --envs envs          (equal total envs: the Ray path's overhead)
    ray 2x E/2  2 Ray workers of --envs / 2 envs     (equal total envs, split over 2 workers)
    ray 2x E    2 Ray workers of --envs envs each    (twice the envs: what a second worker adds)

Each Ray batch is followed by a weight sync to every worker, as in training (no gradient updates
here: this measures collection). One intra-op thread per process. Requires the distributed extra.
"""

from __future__ import annotations

import argparse
import os
import time

import torch

from oceandiv.config import compose_config
from oceandiv.training.builders import keys_for, make_agent, make_collector, make_env, make_transformed_env
from oceandiv.training.distributed import require_ray


def config(agent: str, n_envs: int, overrides: list[str], workers: int | None) -> dict:
    over = [f"agent={agent}", f"env.n_envs={n_envs}", "device=cpu", *overrides]
    if workers is not None:
        over += ["collector=ray", f"collector.num_workers={workers}"]
    return compose_config(over)


def measure(cfg: dict, steps: int, batches: int) -> dict:
    """Frames/s over ``batches`` batches after a warm-up one; seconds to the first batch."""
    torch.manual_seed(0)
    base = make_env(cfg)
    keys = keys_for(base)
    env = make_transformed_env(base, int(cfg["agent"]["history_length"]), keys)
    agent = make_agent(cfg["agent"], env, keys)
    fpb = base.n_envs * steps  # per worker for collector=ray
    workers = cfg["collector"].get("num_workers", 1) if cfg["collector"]["backend"] == "ray" else 1
    t0 = time.perf_counter()
    collector = make_collector(env, agent.policy, fpb, fpb * workers * (batches + 1), cfg=cfg)
    it = iter(collector)
    next(it)
    startup = time.perf_counter() - t0
    t1 = time.perf_counter()
    frames = sum(b.numel() for b in it)
    fps = frames / (time.perf_counter() - t1)
    collector.shutdown()
    return {"fps": fps, "startup_s": startup, "frames": frames}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agent", default="diffusion_td3", choices=["diffusion_td3", "td3"])
    ap.add_argument("--envs", type=int, default=4, help="total envs of the equal-envs comparison (even)")
    ap.add_argument("--steps", type=int, default=10, help="env steps per env per batch")
    ap.add_argument("--batches", type=int, default=6, help="measured batches (after one warm-up batch)")
    ap.add_argument("--cpus", type=int, default=os.cpu_count(), help="CPUs of the local Ray instance")
    ap.add_argument("--override", nargs="*", default=[], help="extra Hydra overrides")
    args = ap.parse_args()
    if args.envs % 2:
        ap.error("--envs must be even (it is split over 2 workers)")
    torch.set_num_threads(1)
    ray = require_ray("benchmarks/bench_ray.py")
    ray.init(num_cpus=args.cpus, include_dashboard=False, log_to_driver=False)
    e = args.envs
    runs = [("local", e, None), (f"ray 1x{e}", e, 1), (f"ray 2x{e // 2}", e // 2, 2), (f"ray 2x{e}", e, 2)]
    print(f"agent={args.agent} steps/batch={args.steps} batches={args.batches} ray CPUs={args.cpus} "
          f"overrides={args.override} (machine: {os.cpu_count()} cores)")
    out = {}
    for name, n_envs, workers in runs:
        res = measure(config(args.agent, n_envs, args.override, workers), args.steps, args.batches)
        out[name] = res
        print(f"{name:>10}: {res['fps']:8.1f} frames/s  ({res['frames']} frames; "
              f"{res['startup_s']:.1f} s to the first batch)", flush=True)
    ray.shutdown()
    local, r1, r2, r2full = (out[n]["fps"] for n, _, _ in runs)
    print(f"Ray overhead at {e} envs (1 worker / in-process): {r1 / local:.2f}x")
    print(f"2 workers vs 1 at {e} envs total: {r2 / r1:.2f}x;  vs in-process: {r2 / local:.2f}x")
    print(f"2 workers x {e} envs vs 1 worker x {e} envs: {r2full / r1:.2f}x")


if __name__ == "__main__":
    main()
