"""The autopilot's hold of its law's state while the propeller is stopped: on vs off, in the same run.

    python benchmarks/hold_when_stopped.py [--seas ideal ves] [--controllers s_surface pid] [--envs 4]

The greedy policy runs one episode (the env's default 1000 s) on ``--envs`` envs of the
data-collection task, seed 0, once with ``env.hold_when_stopped=false`` (the law integrates while an
AUV's rpm command is 0, as before the hold) and once with the hold (the default). Printed per
sea and controller: the integrating state's size while stopped, as a fraction of its bound (mean
over the AUV-steps whose rpm command is 0 at the end of the 1-s step, of max over the channels of
|du| / du_limit for the S-surface, |ki I| / integral_limit for the PID: the state a hovering AUV
holds, what it had built up under way and in the 1.5-3 s ramp-down included), and the Table II
metrics of both runs. SMC has no integral by default
(lam_i = 0), so the hold does not change it.
"""

from __future__ import annotations

import argparse

import torch

from oceandiv.control.pid import PIDController
from oceandiv.envs.baselines import GreedyPolicy
from oceandiv.envs.data_collection import DataCollectionConfig, DataCollectionEnv
from oceandiv.training.evaluation import run_episodes, summarize

METRICS = ("sdr_mbps", "ssn", "ec_w", "yaw_err_mean_moving", "depth_err_mean_moving", "fin_tv")


def bound_fraction(ctrl) -> torch.Tensor:
    """Per-row max over channels of the law's integrating state over its bound ``[*B]``."""
    cfg = ctrl.config
    if isinstance(ctrl, PIDController):
        used = ctrl.integral.abs() * torch.tensor(cfg.ki, dtype=ctrl.integral.dtype)
        bound = cfg.integral_limit
    else:
        used, bound = ctrl.disturbance_estimate.abs(), cfg.du_limit
    return (used / torch.tensor(bound, dtype=used.dtype)).amax(-1)


def run(sea: str, controller: str, envs: int, hold: bool) -> tuple[float, dict]:
    env = DataCollectionEnv(DataCollectionConfig(hold_when_stopped=hold), sea_state=sea, controller=controller,
                            batch_size=(envs,), seed=0)
    seen = []

    def on_step(_):
        stopped = env.loop.autopilot._rpm == 0
        if bool(stopped.any()):
            seen.append(bound_fraction(env.loop.autopilot.controller)[stopped])

    rows = run_episodes(env, GreedyPolicy(env.cfg), 1, seed=0, on_step=on_step)
    return torch.cat(seen).mean().item(), summarize(rows, METRICS)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seas", nargs="+", default=["ideal", "ves"])
    ap.add_argument("--controllers", nargs="+", default=["s_surface", "pid"], choices=["s_surface", "pid"])
    ap.add_argument("--envs", type=int, default=4)
    args = ap.parse_args()
    torch.set_num_threads(1)
    for sea in args.seas:
        for controller in args.controllers:
            (f_off, off), (f_on, on) = (run(sea, controller, args.envs, hold) for hold in (False, True))
            table = ", ".join(f"{m} {off[m]['mean']:.3f} -> {on[m]['mean']:.3f}" for m in METRICS)
            print(f"{sea} {controller}: state/bound while stopped {f_off:.2f} -> {f_on:.2f}; {table} "
                  f"(hold off -> on, {args.envs} envs x 1 episode, greedy, seed 0)", flush=True)


if __name__ == "__main__":
    main()
