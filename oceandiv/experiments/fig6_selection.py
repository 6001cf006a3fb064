"""Fig. 6: the critic's choice (OA) vs the other diffusion candidates (CA1..CA4) vs plain TD3.

From the same start state (``n_starts`` of them, env ``s`` of a batch seeded ``seed``), the diffusion-TD3
agent runs one full episode per rank ``r = 0..K-1`` of its critic's ordering, re-ranked at every
decision: rank 0 is the agent itself (OA), rank ``r`` always executes the ``r``-th best candidate
(CA\\ ``r``). The TD3 agent runs the same episode from the same state. All runs of one start share
the start's random streams (waves, current, data arrivals). Writes

- ``fig6_selection.png/.pdf``: (a) yaw and depth of AUV 0, (b) the executed action's Q over the
  episode, and bars of E[Q] (mean over the episode and AUVs), SDR, EC and SSN (mean +- std over
  starts; TD3's Q comes from its own critic, so it is on another scale);
- ``fig6_episodes.csv`` (per strategy and start), ``fig6_metrics.csv`` (mean, std over starts),
  ``fig6_trajectories.csv`` (start 0: positions, yaw / depth and references, Q, per AUV and step).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from tensordict.nn import TensorDictSequential

from oceandiv.config import config_differences
from oceandiv.experiments.candidates import ExecutedQ, RankedCandidatePolicy
from oceandiv.experiments.fig3_candidates import sibling_key
from oceandiv.experiments.io import write_csv
from oceandiv.experiments.rollouts import TrajectoryLog, require_full_episodes, run_from, shared_start, with_episode_s
from oceandiv.training.evaluation import summarize

__all__ = ["FIG6_METRICS", "ENV_GROUPS", "selection_experiment", "strategy_labels"]

FIG6_METRICS = ("expected_q", "sdr_mbps", "ec_w", "ssn", "yaw_err_mean", "depth_err_mean")

#: Config groups that must agree between the two checkpoints (same task, same state encoding).
ENV_GROUPS = ("env", "sea_state", "controller")


def strategy_labels(k: int) -> list[str]:
    """``["OA", "CA1", ..., "CA<k-1>"]``."""
    return ["OA"] + [f"CA{i}" for i in range(1, k)]


def _check_same_task(cfg_a: Mapping, cfg_b: Mapping, a: str, b: str) -> None:
    # as the pipeline compares runs: a key one run was saved without reads as what its absence means
    bad = [g for g in ENV_GROUPS if config_differences({g: cfg_a.get(g)}, {g: cfg_b.get(g)}, ignore=())]
    if cfg_a["agent"]["history_length"] != cfg_b["agent"]["history_length"]:
        bad.append("agent.history_length")
    if bad:
        raise ValueError(f"checkpoints {a!r} and {b!r} differ in {bad}; Fig. 6 compares agents on the same task")


def selection_experiment(diffusion_checkpoint: str | Path, td3_checkpoint: str | Path | None, out_dir: str | Path, *,
                         seed: int = 10_000, n_starts: int = 1, episode_s: float | None = None,
                         device=None) -> dict[str, Path]:
    """Fig. 6 for a diffusion-TD3 checkpoint and (optionally) a TD3 checkpoint of the same task."""
    from oceandiv.training.evaluation import load_trained_agent
    from oceandiv.modules.selection import TwinQ
    from oceandiv.viz.plots import plot_selection_comparison

    out = Path(out_dir)
    agent, cfg = load_trained_agent(diffusion_checkpoint, device=device)
    device = agent.device  # device=None: where load_trained_agent put it (CPU), not the run's config device
    if agent.diffusion_actor is None:
        raise ValueError(f"checkpoint {str(diffusion_checkpoint)!r} holds agent {agent.name!r}; Fig. 6 needs diffusion_td3")
    with_episode_s(cfg, episode_s)
    require_full_episodes(cfg, diffusion_checkpoint, "selection_experiment", "Fig. 6")
    k = agent.diffusion_actor.n_candidates
    labels = strategy_labels(k)
    selector = agent.policy.selector
    q_key = sibling_key(selector.q_key, "executed_q")
    agent.diffusion_actor.manual_seed(seed)
    start = shared_start(cfg, n_starts, k, seed, device)
    ranks = torch.arange(k).repeat(n_starts)
    runs = {"diffusion": (start, RankedCandidatePolicy(agent.diffusion_actor, selector, ranks, q_key=q_key, copies=k),
                          labels)}
    if td3_checkpoint is not None:
        td3, cfg_td3 = load_trained_agent(td3_checkpoint, device=device)
        with_episode_s(cfg_td3, episode_s)
        _check_same_task(cfg, cfg_td3, str(diffusion_checkpoint), str(td3_checkpoint))
        require_full_episodes(cfg_td3, td3_checkpoint, "selection_experiment", "Fig. 6")
        keys = td3.td3_loss.tensor_keys
        critic = TwinQ.from_loss(td3.td3_loss)
        pol = TensorDictSequential(td3.eval_policy, ExecutedQ(critic, action_key=keys.action, q_key=q_key,
                                                                reduce=selector.reduce))
        runs["td3"] = (shared_start(cfg_td3, n_starts, 1, seed, device), pol, ["TD3"])
    ep_rows, traj_rows, plot_traj = [], [], {}
    for st, policy, names in runs.values():
        log = TrajectoryLog(st.env, {"q": q_key})
        log.capture()
        final, _ = run_from(st.env, st.td, policy, on_step=log.capture)
        arr = log.arrays()
        c = st.copies
        q = arr["q"]  # [T, E, A]
        eq = q.mean((0, 2))  # [E]
        metrics = {m: final["episode", m].double().cpu().numpy() for m in ("sdr_mbps", "ec_w", "ssn", "yaw_err_mean",
                                                                            "depth_err_mean")}
        for e in range(st.env.batch_size[0]):
            s, r = divmod(e, c)
            ep_rows.append({"strategy": names[r], "start": s, "expected_q": float(eq[e]),
                            **{m: float(v[e]) for m, v in metrics.items()}})
        for r, name in enumerate(names):  # start 0 of every strategy: env r
            eta = arr["eta"][:, r]
            plot_traj[name] = {"t_s": arr["t_s"][:, r], "yaw": eta[:, 0, 5], "yaw_ref": arr["yaw_ref"][:, r, 0],
                               "depth": eta[:, 0, 2], "depth_ref": arr["depth_ref"][:, r, 0], "q": q[:, r].mean(-1)}
            for i in range(eta.shape[0]):
                for a in range(eta.shape[1]):
                    traj_rows.append({"strategy": name, "auv": a, "t_s": float(arr["t_s"][i, r]),
                                      "x_m": float(eta[i, a, 0]), "y_m": float(eta[i, a, 1]), "z_m": float(eta[i, a, 2]),
                                      "yaw_rad": float(eta[i, a, 5]), "yaw_ref_rad": float(arr["yaw_ref"][i, r, a]),
                                      "depth_ref_m": float(arr["depth_ref"][i, r, a]),
                                      # Q(s_t, a_t) of the action chosen at this row's state
                                      "q": float(q[i, r, a]) if i < q.shape[0] else None})
    stats = {}
    summary = []
    for name in plot_traj:
        st = summarize([r for r in ep_rows if r["strategy"] == name], FIG6_METRICS)
        stats[name] = {m: (v["mean"], v["std"]) for m, v in st.items()}
        summary += [{"strategy": name, "metric": m, **v} for m, v in st.items()]
    paths = {"episodes_csv": write_csv(ep_rows, out / "fig6_episodes.csv"),
             "metrics_csv": write_csv(summary, out / "fig6_metrics.csv"),
             "trajectories_csv": write_csv(traj_rows, out / "fig6_trajectories.csv")}
    title = (f"critic-selected action (OA) vs the other candidates vs TD3, {cfg['sea_state']['name']} sea, "
             f"{cfg['controller']['name']}, {n_starts} start state(s)")
    paths["png"] = plot_selection_comparison(plot_traj, stats, out / "fig6_selection.png", title=title, pdf=True)
    return paths
