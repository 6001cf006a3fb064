"""Fig. 5: yaw / depth tracking of S-surface, PID and SMC under the same trained high-level policy.

One trained diffusion-TD3 checkpoint drives the fleet; only the low-level autopilot changes
(controller config override). Each controller runs ``episodes`` deterministic episodes on
``seeds`` batched envs with the same seeds, and the diffusion proposal restarts from the same
generator seed, so the controllers see the same episodes and the same proposal noise (their
trajectories still diverge, since the policy reacts to what the vehicles do). Writes

- ``fig5_tracking.png/.pdf``: (a) yaw and depth of AUV 0 in env 0 (first episode), actual and
  reference, per controller; (b) error statistics;
- ``fig5_trajectories.csv``: that episode for every env and AUV, at the 1 Hz decision rate;
- ``fig5_episodes.csv``: per controller, episode and env: the env's 20 Hz tracking statistics
  (``yaw_err_mean`` / ``yaw_err_std``: mean and std of |e| (rad), ``depth_err_*`` (m), fleet-averaged;
  ``*_moving`` the same over the steps each AUV is under way, leaving out its hovering steps),
  the MSE of the 1 Hz samples (``yaw_mse`` rad^2, ``depth_mse`` m^2), fin total variation, the task
  metrics (SDR, EC, SSN) and how fast the policy moved the references (``yaw_ref_rate`` rad/s,
  ``depth_ref_rate`` m/s: mean |change| between consecutive decisions over the decision period, fleet
  mean; a hovering AUV holds its references, so its steps count as zero). The rates tell the policy's
  share of the errors from the autopilot's: each controller's policy reacts to its own vehicles;
- ``fig5_errors.csv``: their mean and std over episodes x envs per controller.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from oceandiv.experiments.io import write_csv
from oceandiv.experiments.rollouts import TrajectoryLog, require_full_episodes, with_episode_s

__all__ = ["FIG5_METRICS", "controller_experiment", "reference_rates"]

FIG5_METRICS = ("yaw_err_mean", "yaw_err_std", "yaw_mse", "depth_err_mean", "depth_err_std", "depth_mse", "fin_tv",
                "yaw_err_mean_moving", "yaw_err_std_moving", "depth_err_mean_moving", "depth_err_std_moving",
                "yaw_ref_rate", "depth_ref_rate", "sdr_mbps", "ec_w", "ssn")


def _wrap(x: np.ndarray) -> np.ndarray:
    return np.arctan2(np.sin(x), np.cos(x))


def reference_rates(yaw_ref: np.ndarray, depth_ref: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """How fast a policy moved its references: the mean |change| between consecutive decisions of the
    yaw (rad, wrapped) and depth (m) references ``[episodes, steps, envs, AUVs]``, over the decision
    period ``dt`` (s), averaged over the steps of each episode (never across two) and the fleet:
    ``(yaw rad/s, depth m/s)``, each ``[episodes, envs]``. A reference held (a hovering AUV) adds zero."""
    yaw = np.abs(_wrap(np.diff(yaw_ref, axis=1))).mean((1, 3)) / dt
    depth = np.abs(np.diff(depth_ref, axis=1)).mean((1, 3)) / dt
    return yaw, depth


def controller_experiment(checkpoint: str | Path, controllers: Mapping[str, Mapping], out_dir: str | Path, *,
                          seeds: int = 3, episodes: int = 1, seed: int = 10_000, episode_s: float | None = None,
                          sea_state: Mapping | None = None, device=None) -> dict[str, Path]:
    """Fig. 5 for ``checkpoint`` with the controller configs ``controllers`` (name -> ``controller``
    group). ``sea_state`` (a ``sea_state`` group) replaces the trained one when given."""
    from oceandiv.training.builders import keys_for, make_env, make_transformed_env
    from oceandiv.training.evaluation import load_trained_agent, run_episodes, summarize
    from oceandiv.viz.plots import plot_controller_comparison

    if not controllers:
        raise ValueError("controller_experiment needs at least one controller")
    out = Path(out_dir)
    overrides = {"sea_state": dict(sea_state)} if sea_state is not None else None
    agent, cfg = load_trained_agent(checkpoint, device=device, overrides=overrides)
    device = agent.device  # device=None: where load_trained_agent put it (CPU), not the run's config device
    with_episode_s(cfg, episode_s)
    # the tracking statistics average whole trajectories: an env that ended early would add the steps after its end
    require_full_episodes(cfg, checkpoint, "controller_experiment", "Fig. 5")
    ep_rows, traj_rows, plot_traj, stats = [], [], {}, {}
    for name, ctrl in controllers.items():
        c = {**cfg, "controller": dict(ctrl)}
        base = make_env(c, n_envs=seeds, seed=seed, device=device)
        env = make_transformed_env(base, int(c["agent"]["history_length"]), keys_for(base))
        if agent.diffusion_actor is not None:
            agent.diffusion_actor.manual_seed(seed)
        log = TrajectoryLog(env)
        rows = run_episodes(env, agent.eval_policy, episodes, seed=seed, on_step=log.capture)
        arr = log.arrays()
        steps = base.cfg.max_steps
        if len(log) != episodes * steps:
            raise RuntimeError(f"controller {name!r}: {len(log)} steps logged, expected {episodes} x {steps} "
                               "(episodes must run to their full length: env.terminate_on_collision=false)")
        eta = arr["eta"].reshape(episodes, steps, seeds, base.n_auv, 6)
        yaw_e = _wrap(arr["yaw_ref"].reshape(eta.shape[:-1]) - eta[..., 5])
        depth_e = arr["depth_ref"].reshape(eta.shape[:-1]) - eta[..., 2]
        yaw_mse = (yaw_e ** 2).mean((1, 3))  # [episodes, envs], fleet mean
        depth_mse = (depth_e ** 2).mean((1, 3))
        yaw_rate, depth_rate = reference_rates(arr["yaw_ref"].reshape(eta.shape[:-1]),
                                               arr["depth_ref"].reshape(eta.shape[:-1]), float(base.cfg.rl_dt_s))
        for r in rows:
            r2 = {"controller": name, "episode": r["episode"], "env": r["env"],
                  "yaw_mse": float(yaw_mse[r["episode"], r["env"]]), "depth_mse": float(depth_mse[r["episode"], r["env"]]),
                  "yaw_ref_rate": float(yaw_rate[r["episode"], r["env"]]),
                  "depth_ref_rate": float(depth_rate[r["episode"], r["env"]]),
                  **{m: r[m] for m in FIG5_METRICS if m in r}}
            ep_rows.append(r2)
        t = arr["t_s"].reshape(episodes, steps, seeds)[0]
        for e in range(seeds):
            for a in range(base.n_auv):
                traj_rows += [{"controller": name, "env": e, "auv": a, "t_s": float(t[i, e]),
                               "yaw_rad": float(eta[0, i, e, a, 5]), "yaw_ref_rad": float(arr["yaw_ref"][i, e, a]),
                               "depth_m": float(eta[0, i, e, a, 2]), "depth_ref_m": float(arr["depth_ref"][i, e, a])}
                              for i in range(steps)]
        plot_traj[name] = {"t_s": t[:, 0], "yaw": eta[0, :, 0, 0, 5], "yaw_ref": arr["yaw_ref"][:steps, 0, 0],
                           "depth": eta[0, :, 0, 0, 2], "depth_ref": arr["depth_ref"][:steps, 0, 0]}
        s = summarize([r for r in ep_rows if r["controller"] == name], FIG5_METRICS)
        stats[name] = {m: (v["mean"], v["std"], v["n"]) for m, v in s.items()}
    summary = [{"controller": name, "metric": m, "mean": v[0], "std": v[1], "n": v[2]}
               for name, st in stats.items() for m, v in st.items()]
    paths = {"episodes_csv": write_csv(ep_rows, out / "fig5_episodes.csv"),
             "errors_csv": write_csv(summary, out / "fig5_errors.csv"),
             "trajectories_csv": write_csv(traj_rows, out / "fig5_trajectories.csv")}
    title = (f"same {agent.name} policy (trained with {cfg['controller']['name']}), "
             f"{cfg['sea_state']['name']} sea, {seeds} evaluation envs x {episodes} episodes")
    paths["png"] = plot_controller_comparison(plot_traj, stats, out / "fig5_tracking.png", title=title, pdf=True)
    return paths
