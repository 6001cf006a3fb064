"""Training throughput: collection (env + policy) frames/s, gradient updates/s, and the projected
wall-clock of the paper's protocol (300 episodes x 1000 steps, one update per frame).

    python benchmarks/bench_train.py [--agent diffusion_td3] [--n-envs 1 8] [--batches 5] [--updates 200]
           [--override agent.diffusion.method=ddim agent.diffusion.n_steps=10] [--compile] [--overlap]

Each configuration is measured in the same run: ``--batches`` collector batches (10 env steps each,
no learning) and ``--updates`` gradient updates from a filled buffer; the in-process training
iteration alternates the two, so its cost per frame is their sum. ``--overlap`` also measures the
real training iteration with ``collector=process`` (one worker process collecting the next batch
while this process updates on the last): ``--batches`` batches of collection + updates, timed from
the third batch on (the first two fill the pipeline). One intra-op thread per process.
"""

from __future__ import annotations

import argparse
import time

import torch
from _timing import clock

from oceandiv.config import compose_config
from oceandiv.training.builders import make_collector
from oceandiv.training.loop import Trainer

PAPER_FRAMES = 300 * 1000


def build(agent: str, n_envs: int, overrides: list[str], compile_physics: bool) -> Trainer:
    over = [f"agent={agent}", f"env.n_envs={n_envs}", "device=cpu", "train.progress=false",
            f"env.compile_physics={str(compile_physics).lower()}", *overrides]
    return Trainer(compose_config(over), "/tmp/oceandiv_bench_train")


def measure(tr: Trainer, batches: int, updates: int) -> tuple[float, float]:
    collector = make_collector(tr.env, tr.agent.policy, tr.frames_per_batch, tr.frames_per_batch * (batches + 1),
                               device=tr.device)
    it = iter(collector)
    first = next(it)  # warm-up (and compilation when enabled)
    t0 = clock(tr.device)
    frames = 0
    for batch in it:
        frames += tr.store(batch).numel()
    collect_fps = frames / (clock(tr.device) - t0)
    collector.shutdown()
    while len(tr.buffer) < 256:
        tr.store(first)
    for _ in range(5):
        tr._update()
    t0 = clock(tr.device)
    for _ in range(updates):
        tr._update()
    ups = updates / (clock(tr.device) - t0)
    return collect_fps, ups


def measure_overlapped(agent: str, n_envs: int, overrides: list[str], compile_physics: bool, batches: int) -> float:
    """Frames/s of the training iteration with ``collector=process``: the worker collects, this
    process adds each batch to the buffer and takes the batch's updates (as ``Trainer.run``)."""
    tr = build(agent, n_envs, ["collector=process", *overrides], compile_physics)
    collector = make_collector(tr.env, tr.agent.policy, tr.frames_per_batch, tr.frames_per_batch * (batches + 1),
                               device=tr.device, cfg=tr.cfg)
    frames, t0 = 0, None
    for i, batch in enumerate(collector):
        batch = tr.store(batch)
        while len(tr.buffer) < 256:  # the first batch fills the buffer enough to sample from
            tr.store(batch)
        for _ in range(int(round(batch.numel() * tr.settings.updates_per_step))):
            tr._update()
        if i == 1:  # steady state from here: worker start-up, compilation and the pipeline fill not timed
            t0 = clock(tr.device)
        elif i > 1:
            frames += batch.numel()
    elapsed = clock(tr.device) - t0  # before the shutdown: joining the worker is not training time
    collector.shutdown()
    return frames / elapsed


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agent", default="diffusion_td3")
    ap.add_argument("--n-envs", type=int, nargs="+", default=[1, 8])
    ap.add_argument("--batches", type=int, default=5)
    ap.add_argument("--updates", type=int, default=200)
    ap.add_argument("--override", nargs="*", default=[])
    ap.add_argument("--compile", action="store_true", help="env.compile_physics=true")
    ap.add_argument("--overlap", action="store_true", help="also measure the iteration with collector=process")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, threads 1, agent {args.agent}, overrides {args.override}, "
          f"compile_physics {args.compile}")
    for n in args.n_envs:
        tr = build(args.agent, n, args.override, args.compile)
        fps, ups = measure(tr, args.batches, args.updates)
        per_frame = 1 / fps + tr.settings.updates_per_step / ups
        hours = PAPER_FRAMES * per_frame / 3600
        print(f"n_envs {n:3d}: collection {fps:8.1f} frames/s, updates {ups:7.1f}/s, "
              f"training iteration (modelled: collection + updates, timed apart) {1 / per_frame:7.1f} frames/s -> paper protocol (300k frames, "
              f"{tr.settings.updates_per_step:g} update/frame) {hours:5.2f} h "
              f"(collection {PAPER_FRAMES / fps / 3600:.2f} h + updates "
              f"{PAPER_FRAMES * tr.settings.updates_per_step / ups / 3600:.2f} h)")
        if args.overlap:
            fps_o = measure_overlapped(args.agent, n, args.override, args.compile, args.batches)
            print(f"n_envs {n:3d}, collector=process (overlapped): training iteration {fps_o:7.1f} frames/s "
                  f"-> paper protocol {PAPER_FRAMES / fps_o / 3600:5.2f} h; {fps_o * per_frame:.2f}x the "
                  f"modelled in-process iteration (same run; measured against the sum of the parts above)")


if __name__ == "__main__":
    main()
