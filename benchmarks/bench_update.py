"""What one gradient update of the training loop costs, part by part (CPU process time, one thread).

    python benchmarks/bench_update.py [--agent diffusion_td3] [--repeats 200] [--override agent.diffusion.target=replay]

Parts, as ``Trainer._update`` runs them: replay sampling (RL batch 64, diffusion batch 32),
``TD3Loss`` critic loss + backward + Adam, actor loss + backward + Adam and the Polyak target update
(both every ``policy_delay`` updates in training), the diffusion loss + backward + Adam, and the
whole ``_update``. The buffer holds one collected batch repeated to 512 rows; the numbers do not
depend on what is in it.
"""

from __future__ import annotations

import argparse
import time

import torch

from oceandiv.config import compose_config
from oceandiv.training.builders import make_collector
from oceandiv.training.loop import Trainer


def per_call_ms(fn, repeats: int) -> float:
    for _ in range(10):
        fn()
    t0 = time.process_time()
    for _ in range(repeats):
        fn()
    return (time.process_time() - t0) / repeats * 1e3


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agent", default="diffusion_td3")
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--override", nargs="*", default=[])
    args = ap.parse_args()
    torch.set_num_threads(1)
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
    print(f"torch {torch.__version__}, threads 1, agent {args.agent}, overrides {args.override}; "
          f"CPU ms per call, {args.repeats} calls")
    for name, fn in parts.items():
        print(f"{name:55s} {per_call_ms(fn, args.repeats):7.2f}")
    print(f"(actor and target run every {int(a.cfg['policy_delay'])} updates in training)")


if __name__ == "__main__":
    main()
