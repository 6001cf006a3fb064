"""Propulsion power from the speed through the water vs over ground, in the same run.

    python benchmarks/power_through_water.py [--seas es ves] [--envs 8] [--seconds 120]

AUVs of the data-collection env's first episode hold their start references (1140 rpm, near the
seabed) for ``--seconds`` s at 20 Hz; after a 20-s settling, each 1-s step's mean speed gives the
power of ``PropulsionEnergy`` (as the env computes it), once from the speed through the water
(``ClosedLoop.substep``'s fourth output, what the env uses) and once from the speed over ground
(what it used before commit a8b3f1e). Waves make the two differ: power goes with V^3.
"""

from __future__ import annotations

import argparse

import torch

from oceandiv.envs.data_collection import DataCollectionConfig, DataCollectionEnv
from oceandiv.physics.energy import PropulsionEnergy


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seas", nargs="+", default=["es", "ves"])
    ap.add_argument("--envs", type=int, default=8)
    ap.add_argument("--seconds", type=int, default=120)
    args = ap.parse_args()
    torch.set_num_threads(1)
    energy = PropulsionEnergy()
    for sea in args.seas:
        env = DataCollectionEnv(DataCollectionConfig(), sea_state=sea, batch_size=(args.envs,), seed=0)
        env.reset()
        state, t = env.vehicles, env.t_s
        ground, water = [], []
        for k in range(20 * args.seconds):
            state, _, _, speed = env.loop.substep(state, t, env.yaw_ref, env.depth_ref, env.rpm_ref)
            t = t + env.cfg.physics_dt_s
            if k >= 20 * 20:
                ground.append(state.nu[..., :3].norm(dim=-1))
                water.append(speed)
        moving = torch.zeros_like(env.rpm_ref, dtype=torch.bool)

        def power(v):  # per 1-s step, from its 20 periods' mean speed
            v = torch.stack(v)
            return energy.power_w(v.reshape(-1, 20, *v.shape[1:]).mean(1), moving).mean().item()

        print(f"{sea}: mean speed over ground {torch.stack(ground).mean():.2f} m/s, through the water "
              f"{torch.stack(water).mean():.2f} m/s; mean propulsion power {power(ground):.0f} W over ground vs "
              f"{power(water):.0f} W through the water ({args.envs} envs x {env.n_auv} AUVs, "
              f"{args.seconds - 20} s, rpm {env.rpm_ref.mean():.0f})")


if __name__ == "__main__":
    main()
