"""What one gradient update of the training loop costs, part by part (CPU and wall time; one thread by default).

    python benchmarks/bench_update.py [--agent diffusion_td3] [--repeats 200] [--override agent.diffusion.target=replay]
    python benchmarks/bench_update.py --profile    # where the diffusion update's time goes, per operator
    python benchmarks/bench_update.py --threads 2  # intra-op threads (compare the wall column with 1)


Parts, as ``Trainer._update`` runs them: replay sampling (RL batch 64, diffusion batch 32),
``TD3Loss`` critic loss + backward + Adam, actor loss + backward + Adam and the Polyak target update
(both every ``policy_delay`` updates in training), the diffusion loss + backward + Adam, and the
whole ``_update``. The buffer holds one collected batch repeated to 512 rows; the numbers do not
depend on what is in it.

``--profile`` runs the diffusion update (loss + backward + Adam) under the torch profiler and prints
each operator's share of its CPU time, the matmuls' achieved GFLOP/s (the profiler's FLOP count),
and, measured in the same process, this core's GFLOP/s on the update's largest matmul shape alone:
the ratio says whether the update is arithmetic or everything around it.
"""

from __future__ import annotations

import argparse
import time

import torch
from _timing import clock

from oceandiv.config import compose_config
from oceandiv.training.builders import make_collector
from oceandiv.training.loop import Trainer


def per_call_ms(fn, repeats: int) -> tuple[float, float]:
    """(CPU process time, wall time) per call in ms: with more than one thread the CPU time counts
    every thread's, so the wall time is what a run waits."""
    for _ in range(10):
        fn()
    t0, w0 = time.process_time(), clock()
    for _ in range(repeats):
        fn()
    return (time.process_time() - t0) / repeats * 1e3, (clock() - w0) / repeats * 1e3


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agent", default="diffusion_td3")
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--override", nargs="*", default=[])
    ap.add_argument("--profile", action="store_true", help="per-operator profile of the diffusion update")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (the configs' threads)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = compose_config([f"agent={args.agent}", "env.n_envs=4", "device=cpu", "train.progress=false",
                          *args.override])
    tr = Trainer(cfg, "/tmp/oceandiv_bench_update")
    collector = make_collector(tr.env, tr.agent.policy, tr.frames_per_batch, tr.frames_per_batch, device=tr.device)
    batch = next(iter(collector))
    collector.shutdown()
    while len(tr.buffer) < 512:
        tr.store(batch)
    a = tr.agent
    bs = int(a.cfg["batch_size"])
    sample = tr.buffer.sample(bs)

    def step(name, loss):
        a.optimizers[name].zero_grad(set_to_none=True)
        loss.backward()
        a.optimizers[name].step()

    parts = {
        f"sample {bs}": lambda: tr.buffer.sample(bs),
        "critic (TD3Loss.value_loss + backward + Adam)": lambda: step("critic", a.td3_loss.value_loss(sample)[0]),
        "actor (TD3Loss.actor_loss + backward + Adam)": lambda: step("actor", a.td3_loss.actor_loss(sample)[0]),
        "target update (Polyak)": a.target_updater.step,
    }
    if a.diffusion_loss is not None:
        dbs = int(a.cfg["diffusion"]["batch_size"])
        dsample = tr.buffer.sample(dbs)
        parts[f"sample {dbs}"] = lambda: tr.buffer.sample(dbs)
        parts[f"diffusion ({a.cfg['diffusion']['target']} target + backward + Adam)"] = \
            lambda: step("diffusion", a.diffusion_loss(dsample)["loss_diffusion"])
    parts["whole _update"] = tr._update
    if args.profile:
        if a.diffusion_loss is None:
            raise SystemExit(f"--profile profiles the diffusion update; agent {args.agent!r} has none")
        profile_update(lambda: step("diffusion", a.diffusion_loss(dsample)["loss_diffusion"]), args.repeats)
        return
    print(f"torch {torch.__version__}, threads {args.threads}, agent {args.agent}, overrides {args.override}; "
          f"ms per call, {args.repeats} calls")
    print(f"{'':55s} {'CPU':>7s} {'wall':>7s}")
    for name, fn in parts.items():
        cpu, wall = per_call_ms(fn, args.repeats)
        print(f"{name:55s} {cpu:7.2f} {wall:7.2f}")
    print(f"(actor and target run every {int(a.cfg['policy_delay'])} updates in training)")


MATMULS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")


def profile_update(update, repeats: int) -> None:
    from torch.profiler import ProfilerActivity, profile

    for _ in range(10):
        update()
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True, with_flops=True) as prof:
        for _ in range(repeats):
            update()
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    print(f"diffusion update under the profiler: {total / repeats / 1e3:.2f} ms CPU per update ({repeats} updates)")
    for e in sorted(events, key=lambda e: -e.self_cpu_time_total)[:12]:
        print(f"  {e.key:45s} {100 * e.self_cpu_time_total / total:5.1f} %  {e.count / repeats:5.1f} calls")
    mm = [e for e in events if e.key in MATMULS]
    mm_us = sum(e.self_cpu_time_total for e in mm)
    flops = sum(e.flops for e in mm)
    print(f"matmuls: {100 * mm_us / total:.1f} % of the update, {flops / repeats / 1e9:.3f} GFLOP per update "
          f"at {flops / mm_us / 1e3:.1f} GFLOP/s")
    # The update's largest matmul (the time MLP's, [rows, 256] x [256, 1024] with rows = 2 x 32) alone:
    x, w = torch.randn(64, 256), torch.randn(256, 1024)
    per = per_call_ms(lambda: x @ w, 2000)[0] / 1e3
    print(f"the same core on [64, 256] x [256, 1024] alone: {2 * 64 * 256 * 1024 / per / 1e9:.1f} GFLOP/s")


if __name__ == "__main__":
    main()
