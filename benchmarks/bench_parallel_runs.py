"""Training runs side by side: aggregate frames/s of ``train_parallel`` with 1 job vs N jobs.

    python benchmarks/bench_parallel_runs.py [--runs 2] [--jobs 2] [--episodes 32] [--override ...]

``--runs`` short training runs (diffusion-TD3 by default, seeds 0 .. runs-1, 16 envs, 100-s
episodes, 0.5 updates per frame: the ``large`` preset's shape at a few minutes' budget) are trained
twice with :func:`oceandiv.experiments.runs.train_parallel` (what ``reproduce.py train_jobs=N``
calls): once one at a time, once ``--jobs`` at a time, each run in a fresh spawned process both
times. Printed: wall time, aggregate frames/s and the speed-up, measured in the same invocation.
The wall time includes each process's start (imports, building the env and networks).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from oceandiv.experiments.runs import RunSpec, run_config, train_parallel


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agent", default="diffusion_td3")
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=32)
    ap.add_argument("--override", nargs="*", default=[])
    args = ap.parse_args()
    over = ["device=cpu", "env.n_envs=16", "env.episode_s=100.0", "env.compile_physics=false",
            f"train.episodes={args.episodes}", "train.warmup_frames=400", "train.updates_per_step=0.5",
            "train.checkpoint_every=0", "train.progress=false", "eval.record=false", *args.override]
    specs = [RunSpec(args.agent, "es", "s_surface", seed) for seed in range(args.runs)]
    configs = {s: run_config(s, over) for s in specs}
    print(f"{args.runs} runs of {args.agent}: {' '.join(over)}")
    results = {}
    for jobs in (1, args.jobs):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            recs = train_parallel(configs, {s: Path(tmp) / s.name for s in specs}, jobs=jobs, log=lambda m: None)
            wall = time.perf_counter() - t0
        frames = sum(r["frames"] for r in recs.values())
        results[jobs] = frames / wall
        per_run = ", ".join(f"{r['wall_s']:.0f}" for r in recs.values())
        print(f"jobs {jobs}: {frames} frames in {wall:6.1f} s -> {frames / wall:6.1f} frames/s "
              f"(each run's training loop: {per_run} s)")
    print(f"speed-up jobs {args.jobs} / jobs 1: {results[args.jobs] / results[1]:.2f}x")


if __name__ == "__main__":
    main()
