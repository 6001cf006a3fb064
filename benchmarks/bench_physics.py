"""Physics hot path: REMUS 100 dynamics + autopilot + ocean (waves and current) per control step.

    python benchmarks/bench_physics.py [--sea es] [--controller s_surface] [--steps 400] [--compile]

Prints vehicle-steps per second at batch 1, 64 and 1024 (one env per vehicle) with one intra-op
thread, and the ratio of batch 1024 to batch 1 measured in the same run. ``--compile`` also times
the substep under ``torch.compile`` (first call compiles; compile time is printed separately).
"""

from __future__ import annotations

import argparse
import statistics

import torch
from _timing import clock

from oceandiv.control.autopilot import Autopilot, make_controller
from oceandiv.physics.ocean import Ocean, get_sea_state
from oceandiv.physics.remus100 import Remus100
from oceandiv.rng import BatchRNG
from oceandiv.simulation import ClosedLoop


def build(batch: int, sea: str, controller: str, device: str, compile: bool = False):
    rng = BatchRNG(torch.arange(batch), device=device)
    ocean = Ocean(get_sea_state(sea), (batch,), water_depth_m=50.0, device=device)
    ocean.reset(rng)
    vehicle = Remus100(device=device)
    loop = ClosedLoop(vehicle, Autopilot(make_controller(controller), dt=vehicle.dt), ocean, compile=compile)
    state = vehicle.initial_state((batch, 1), u=1.5, rpm=1200)
    state.eta[..., 2] = 20.0
    t = torch.zeros(batch, device=device)
    refs = torch.tensor([0.5, 25.0, 1200.0], device=device).expand(batch, 1, 3)
    return loop, state, t, refs


def time_substeps(step_fn, state, t, refs, steps: int, repeats: int = 3) -> float:
    """Median seconds per control step over ``repeats`` runs of ``steps`` steps."""
    dt = 0.05
    for _ in range(20):  # warm-up
        state = step_fn(state, t, refs)
    runs = []
    for _ in range(repeats):
        t0 = clock(state.eta.device)
        for _ in range(steps):
            state = step_fn(state, t, refs)
            t = t + dt
        runs.append((clock(state.eta.device) - t0) / steps)
    return statistics.median(runs)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sea", default="es")
    ap.add_argument("--controller", default="s_surface")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--compile", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, device {args.device}, "
          f"sea {args.sea}, controller {args.controller}")
    modes = ["eager"] + (["compiled"] if args.compile else [])
    results = {}
    for mode in modes:
        for b in args.batches:
            loop, state, t, refs = build(b, args.sea, args.controller, args.device, compile=mode == "compiled")

            def fn(s, t, r, loop=loop):
                return loop.substep(s, t, r[..., 0], r[..., 1], r[..., 2])[0]

            if mode == "compiled":
                t0 = clock(args.device)
                fn(state, t, refs)
                print(f"  compile batch {b}: {clock(args.device) - t0:.1f} s")
            sec = time_substeps(fn, state, t, refs, args.steps)
            results[(mode, b)] = sec
            print(f"{mode:9s} batch {b:5d}: {sec * 1e3:8.3f} ms/step  {b / sec:12,.0f} vehicle-steps/s")
        lo, hi = min(args.batches), max(args.batches)
        ratio = (hi / results[(mode, hi)]) / (lo / results[(mode, lo)])
        print(f"{mode:9s} throughput ratio batch {hi} / batch {lo}: {ratio:.1f}x")
    if args.compile:
        for b in args.batches:
            print(f"speed-up compiled / eager at batch {b}: {results[('eager', b)] / results[('compiled', b)]:.2f}x")


if __name__ == "__main__":
    main()
