"""Closed-loop simulation demo: REMUS 100s tracking a yaw/depth reference schedule in a rough sea.

    python recipes/simulate.py                         # es sea, S-surface, 2 vehicles, 120 s
    python recipes/simulate.py sea_state=ves controller=pid duration_s=200

Prints the tracking-metrics table and writes ``<out_dir>/tracking.png`` and ``metrics.json``.
"""

from __future__ import annotations

import sys
import json
import math

import hydra
import torch
from omegaconf import DictConfig

from oceandiv.config import (CONF_DIR, check_recipe_keys, controller_from_cfg, float_setting, int_setting, path_setting,
                             refuse_multirun, resolve_device, sea_state_from_cfg, seed_setting, set_threads)
from oceandiv.control.autopilot import Autopilot, build_controller
from oceandiv.control.metrics import step_response_metrics, total_variation
from oceandiv.physics.kinematics import wrap_angle
from oceandiv.physics.ocean import Ocean
from oceandiv.physics.remus100 import Remus100
from oceandiv.rng import BatchRNG
from oceandiv.simulation import ClosedLoop, reference_schedule
from oceandiv.viz.plots import plot_tracking


@hydra.main(config_path=str(CONF_DIR), config_name="simulate", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    check_recipe_keys(cfg, "simulate")
    set_threads(cfg.threads)
    device = resolve_device(cfg.device)
    dt, duration = float_setting(cfg, "physics_dt_s", above=0.0), float_setting(cfg, "duration_s", above=0.0)
    n_auv, steps = int_setting(cfg, "n_auv", 1), int(round(duration / dt))
    out = path_setting(cfg, "out_dir")
    step_at, second_at = float_setting(cfg, "step_at_s"), float_setting(cfg, "second_at_s")
    if not dt <= step_at < second_at <= duration:
        raise ValueError(f"step_at_s={step_at}, second_at_s={second_at} and duration_s={duration} must satisfy "
                         f"physics_dt_s={dt} <= step_at_s < second_at_s <= duration_s (the first step's response "
                         "is measured between them)")
    for key, at in (("step_at_s", step_at), ("second_at_s", second_at)):
        # the references change at the first physics period at or after it: the metrics are measured
        # from the sample of a whole multiple (a fraction would start them before the step)
        if abs(at / dt - round(at / dt)) > 1e-9:
            raise ValueError(f"{key} must be a whole multiple of physics_dt_s={dt}, got {at}")
    vehicle = Remus100(dt=dt, device=device)
    rpm_max = vehicle.params.rpm_max
    rpm = float_setting(cfg, "rpm", above=0.0)
    if rpm > rpm_max:  # the autopilot would hold it at rpm_max without a word
        raise ValueError(f"rpm must be in (0, {rpm_max}] (remus100.rpm_max), got {rpm}")
    water_depth, start_depth = float_setting(cfg, "water_depth_m", above=0.0), float_setting(cfg, "start_depth_m")
    if not 0.0 <= start_depth < water_depth:
        raise ValueError(f"start_depth_m must be in [0, water_depth_m={water_depth}), got {start_depth}")

    sea = sea_state_from_cfg(cfg.sea_state)
    rng = BatchRNG([seed_setting(cfg)], device=device)
    ocean = Ocean(sea, (1,), water_depth_m=water_depth, device=device)
    ocean.reset(rng)
    ctrl = build_controller(controller_from_cfg(cfg.controller, dt=dt, dt_setting="physics_dt_s"))
    loop = ClosedLoop(vehicle, Autopilot(ctrl, dt=dt), ocean)

    spacing = torch.arange(n_auv, device=device, dtype=torch.float32) * 30.0
    eta0 = torch.zeros(1, n_auv, 6, device=device)
    eta0[..., 1], eta0[..., 2] = spacing, start_depth
    state = vehicle.initial_state((1, n_auv), u=1.5, rpm=rpm)
    state.eta = eta0
    refs = reference_schedule(steps, dt, (1, n_auv), start_depth_m=start_depth, rpm=rpm,
                              step_at_s=step_at, second_at_s=second_at,
                              device=device)
    run = loop.rollout(state, refs, rng=rng)

    yaw_err = wrap_angle(refs[..., 0] - run["eta"][..., 5])
    depth_err = refs[..., 1] - run["eta"][..., 2]
    # reference sample k holds at t = (k + 1) dt
    first_step = int(round(step_at / dt)) - 1
    second_step = int(round(second_at / dt)) - 1
    yaw_m = step_response_metrics(yaw_err[first_step:second_step], dt=dt, tol=math.radians(2.0))
    depth_m = step_response_metrics(depth_err[first_step:second_step], dt=dt, tol=0.5)
    tv = total_variation(run["command"][..., :2])
    rows = {}
    for a in range(n_auv):
        rows[f"auv{a}"] = {
            "yaw_err_mean_deg": math.degrees(yaw_err[:, 0, a].abs().mean().item()),
            "yaw_err_std_deg": math.degrees(yaw_err[:, 0, a].abs().std(unbiased=False).item()),
            "yaw_overshoot_pct": yaw_m["overshoot_pct"][0, a].item(),
            "yaw_settling_s": yaw_m["settling_time_s"][0, a].item(),
            "depth_err_mean_m": depth_err[:, 0, a].abs().mean().item(),
            "depth_err_std_m": depth_err[:, 0, a].abs().std(unbiased=False).item(),
            "depth_overshoot_pct": depth_m["overshoot_pct"][0, a].item(),
            "depth_settling_s": depth_m["settling_time_s"][0, a].item(),
            "rudder_tv_rad": tv[0, a, 0].item(),
            "stern_tv_rad": tv[0, a, 1].item(),
            "fin_saturated_frac": run["saturated"][..., a, :2].float().mean().item(),
        }
    cols = list(next(iter(rows.values())))
    print(f"closed loop: sea_state={sea.name} controller={cfg.controller.name} {duration:.0f} s, {n_auv} AUVs")
    print("| metric | " + " | ".join(rows) + " |")
    print("|---|" + "---|" * len(rows))
    for c in cols:
        print(f"| {c} | " + " | ".join(f"{rows[r][c]:.3f}" for r in rows) + " |")
    out.mkdir(parents=True, exist_ok=True)
    png = plot_tracking({cfg.controller.name: run}, out / "tracking.png",
                        title=f"REMUS 100, {sea.name} sea, {cfg.controller.name}")
    (out / "metrics.json").write_text(json.dumps(rows, indent=2))
    print(f"wrote {png} and {out / 'metrics.json'}")
    return rows


if __name__ == "__main__":
    refuse_multirun(sys.argv[1:], "simulate.py", "every job would write out_dir's tracking.png and metrics.json")
    main()
