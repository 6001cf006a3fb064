"""bfloat16 autocast vs float32 for the diffusion actor on CPU: one U-Net training update
(forward + backward + fused Adam, batch 32 x 2 AUVs) and one 50-step decision (1 env, 2 AUVs, K = 5).

    python benchmarks/bench_bf16.py [--updates 100] [--decisions 10]

Both precisions are timed alternately twice in the same run (CPU process time, one intra-op thread)
and the ratio bf16 / fp32 is printed. Why it is measured: this VM's Xeon has AMX-BF16, the one CPU
feature that could make the U-Net (the training bound, BENCHMARKS.md) faster without changing it.
"""

from __future__ import annotations

import argparse
import time

import torch

from oceandiv.config import compose_config
from oceandiv.training.loop import Trainer


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=100)
    ap.add_argument("--decisions", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(1)
    tr = Trainer(compose_config(["device=cpu", "train.progress=false", "env.n_envs=1"]), "/tmp/oceandiv_bench_bf16")
    actor, opt = tr.agent.diffusion_actor, tr.agent.optimizers["diffusion"]
    net = actor.denoiser
    state_dim = tr.env.observation_spec[tr.keys.state].shape[-1]
    action_dim = tr.env.full_action_spec[tr.keys.action].shape[-1]
    n = int(tr.agent.cfg["diffusion"]["batch_size"]) * 2  # rows of one update: batch x AUVs
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(n, 1, action_dim, generator=gen)
    t = torch.randint(actor.schedule.alphas_cumprod.shape[0], (n,), generator=gen)
    s = torch.randn(n, state_dim, generator=gen)
    noise = torch.randn(n, 1, action_dim, generator=gen)
    td = tr.env.reset()

    def update(bf16: bool):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            eps = net(x, t, s)
        loss = (eps.float() - noise).square().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    def decide(bf16: bool):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            tr.agent.policy(td.clone())

    def timed(fn, bf16: bool, reps: int) -> float:
        for _ in range(3):
            fn(bf16)
        t0 = time.process_time()
        for _ in range(reps):
            fn(bf16)
        return (time.process_time() - t0) / reps * 1e3

    print(f"torch {torch.__version__}, threads 1, U-Net update rows {n}, decision 1 env x 2 AUVs x K=5, 50 steps")
    for name, fn, reps in (("U-Net update", update, args.updates), ("decision", decide, args.decisions)):
        res = {False: [], True: []}
        for _ in range(2):
            for bf16 in (False, True):
                res[bf16].append(timed(fn, bf16, reps))
        fp32, bf16 = min(res[False]), min(res[True])
        print(f"{name:12s}: fp32 {fp32:6.2f} ms, bf16 autocast {bf16:6.2f} ms, bf16/fp32 {bf16 / fp32:4.2f}x")


if __name__ == "__main__":
    main()
