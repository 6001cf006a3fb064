"""Figs. 3 and 7: the K diffusion candidates at three denoising stages, each executed from one state.

From one env state (after ``start_steps`` steps of the trained policy), the state is tiled over
``S x K`` envs; env ``(s, k)`` executes, at every decision, candidate ``k`` as it stands after
denoising step ``stage_steps[s]`` (the K candidates are re-sampled from each env's own state), for
``steps`` decisions. Early stages are still mostly noise (scattered paths), the last stage is what
the agent proposes (paper §III-B). The figure draws the fleet's paths per stage in 2-D (top view)
and 3-D (with seabed and sensor nodes); the CSVs hold every path point, per-candidate summaries
(critic value of the first executed action, mean value along the path, path length, SSN / SDR /
data gained over the horizon) and per-stage spread (mean pairwise distance between candidates).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase

from oceandiv.envs.transforms import unwrap
from oceandiv.experiments.candidates import StageCandidatePolicy, stage_steps as to_stage_steps
from oceandiv.experiments.io import write_csv
from oceandiv.experiments.rollouts import TrajectoryLog, require_full_episodes, run_from, start_state, tile

__all__ = ["CandidateRollout", "execute_stage_candidates", "candidate_stages_experiment", "sibling_key"]

_GAINS = ("sdr_mbps", "ssn", "data_mbit", "energy_j")


def sibling_key(key, name: str):
    """``name`` in the same group as ``key`` (``("agents", "x") -> ("agents", name)``; plain -> plain)."""
    return (*key[:-1], name) if isinstance(key, tuple) else name


@dataclass
class CandidateRollout:
    """Result of :func:`execute_stage_candidates` (S stages, K candidates, T decisions, A AUVs).

    paths: NED positions ``[S, K, T + 1, A, 3]`` (m), the shared start first.
    t_s: times ``[T + 1]`` (s). stage_steps / timesteps: denoising step index and diffusion
    timestep of each stage. first_q: critic value of the first executed action ``[S, K, A]``;
    mean_q: mean value along the path ``[S, K]``. gains: metric -> ``[S, K]`` increase over the
    horizon (SDR Mbit/s, SSN, data Mbit, energy J).
    """

    paths: np.ndarray
    t_s: np.ndarray
    stage_steps: list[int]
    timesteps: list[int]
    n_steps: int
    first_q: np.ndarray
    mean_q: np.ndarray
    gains: dict[str, np.ndarray]

    @property
    def stage_labels(self) -> list[str]:
        return [f"stage {i + 1}: step {s + 1}/{self.n_steps} (t={t})"
                for i, (s, t) in enumerate(zip(self.stage_steps, self.timesteps))]

    def spread(self) -> np.ndarray:
        """Mean pairwise distance between the K candidates ``[S, T + 1]`` (m), averaged over AUVs."""
        p = self.paths  # [S, K, T, A, 3]
        d = np.linalg.norm(p[:, :, None] - p[:, None, :], axis=-1)  # [S, K, K, T, A]
        k = p.shape[1]
        if k < 2:
            return np.zeros(p.shape[0:1] + p.shape[2:3])
        return d.sum((1, 2)).mean(-1) / (k * (k - 1))


@torch.no_grad()
def execute_stage_candidates(agent, cfg: Mapping, snapshot: TensorDictBase, td: TensorDictBase,
                             stages: Sequence[float | int], steps: int, *, stage_output: str = "x",
                             device=None) -> CandidateRollout:
    """Execute each of the K candidates at each denoising stage for ``steps`` decisions from the
    one-env state ``snapshot`` / ``td`` (see the module docstring). ``stages``: fractions in
    [0, 1] or step indices (:func:`~oceandiv.experiments.candidates.stage_steps`). ``device``: where
    the copies run (default: the agent's)."""
    actor = agent.diffusion_actor
    if actor is None:
        raise ValueError(f"agent {agent.name!r} has no diffusion actor; candidate stages need agent=diffusion_td3")
    if int(snapshot.batch_size[0]) != 1:
        raise ValueError(f"execute_stage_candidates takes a one-env state, got {int(snapshot.batch_size[0])} envs")
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    k, n = actor.n_candidates, actor.n_steps
    st = to_stage_steps(list(stages), n)
    s = len(st)
    env, tdk = tile(cfg, snapshot, td, s * k, agent.device if device is None else device)
    selector = agent.policy.selector
    q_key = sibling_key(selector.q_key, "executed_q")
    policy = StageCandidatePolicy(actor, st, torch.arange(s).repeat_interleave(k), torch.arange(k).repeat(s),
                                  output=stage_output, action_key=selector.action_key, selector=selector,
                                  q_key=q_key, copies=s * k)
    log = TrajectoryLog(env, {"q": q_key})
    log.capture()
    # energy_j is a state of its own (the metrics entry is only written when observed)
    start = {m: (snapshot["energy_j"].sum(-1) if m == "energy_j" else snapshot["metrics", m]).double().cpu().numpy()
             for m in _GAINS}
    final, _ = run_from(env, tdk, policy, steps, on_step=log.capture)
    arr = log.arrays()
    t1 = arr["eta"].shape[0]
    a = arr["eta"].shape[2]
    paths = arr["eta"][..., :3].transpose(1, 0, 2, 3).reshape(s, k, t1, a, 3)
    q = arr["q"].reshape(t1 - 1, s, k, -1)  # [T, S, K, A]
    gains = {m: (final["episode", m].double().cpu().numpy() - start[m][0]).reshape(s, k) for m in _GAINS}
    ts = actor.schedule.timestep_list(n)
    return CandidateRollout(paths=paths, t_s=arr["t_s"][:, 0], stage_steps=st, timesteps=[ts[i] for i in st],
                            n_steps=n, first_q=q[0], mean_q=q.mean((0, 3)), gains=gains)


def candidate_stages_experiment(checkpoint: str | Path, out_dir: str | Path, *, seed: int = 10_000,
                                start_steps: int = 0, steps: int = 60,
                                stages: Sequence[float | int] = (0.0, 0.5, 1.0), stage_output: str = "x",
                                overrides: Mapping | None = None, record: bool = True,
                                max_wait_steps: int = 200, device=None) -> dict[str, Path]:
    """Figs. 3 / 7 for a trained diffusion-TD3 checkpoint; writes under ``out_dir``:
    ``fig3_candidates_2d.png/.pdf``, ``fig7_candidates_3d.png/.pdf``, ``fig3_paths.csv``,
    ``fig3_candidates.csv``, ``fig3_stages.csv`` and (``record``) ``fig3_candidates.rrd``.

    The shared state is the first one from ``start_steps`` on (at most ``max_wait_steps`` later)
    where no AUV hovers; ``fig3_stages.csv`` records its time (``start_t_s``)."""
    from oceandiv.training.evaluation import load_trained_agent
    from oceandiv.viz.plots import plot_candidate_paths_2d, plot_candidate_paths_3d
    from oceandiv.viz.rerun_log import EpisodeRecorder

    out = Path(out_dir)
    agent, cfg = load_trained_agent(checkpoint, device=device, overrides=overrides)
    device = agent.device  # device=None: where load_trained_agent put it (CPU), not the run's config device
    if agent.diffusion_actor is None:
        raise ValueError(f"checkpoint {str(checkpoint)!r} holds agent {agent.name!r}; Figs. 3/7 need diffusion_td3")
    require_full_episodes(cfg, checkpoint, "candidate_stages_experiment", "the Fig. 3 / 7 experiment")
    agent.diffusion_actor.manual_seed(seed)
    # From start_steps on, the first state where no AUV hovers at a sensor (a hovering AUV ignores
    # its action, so its candidates would all coincide).
    env0, td0 = start_state(cfg, 1, seed, device, agent.eval_policy, start_steps,
                            until=lambda b: not bool((b.hover_left > 0).any()), max_extra_steps=max_wait_steps,
                            reserve_steps=steps + 1)
    base0 = unwrap(env0)
    left = base0.cfg.max_steps - int(base0.steps[0])
    if steps > left:  # the candidates' rollouts would stop at the episode's end, shorter than asked
        raise ValueError(f"candidate_stages_experiment: steps={steps} from the shared state at step "
                         f"{int(base0.steps[0])} (start_steps={start_steps}) run past the episode's "
                         f"{base0.cfg.max_steps} steps: at most {left} fit")
    run = execute_stage_candidates(agent, cfg, base0.snapshot(), td0, stages, steps, stage_output=stage_output,
                                   device=device)
    S, K, T1, A, _ = run.paths.shape
    labels = run.stage_labels
    path_rows = [{"stage": si + 1, "denoise_step": run.stage_steps[si], "timestep": run.timesteps[si],
                  "candidate": k, "auv": a, "t_s": float(run.t_s[t]),
                  "x_m": float(run.paths[si, k, t, a, 0]), "y_m": float(run.paths[si, k, t, a, 1]),
                  "z_m": float(run.paths[si, k, t, a, 2])}
                 for si in range(S) for k in range(K) for a in range(A) for t in range(T1)]
    seg = np.linalg.norm(np.diff(run.paths, axis=2), axis=-1).sum(2).mean(-1)  # [S, K] path length per AUV
    cand_rows = [{"stage": si + 1, "denoise_step": run.stage_steps[si], "timestep": run.timesteps[si],
                  "candidate": k, "first_q": float(run.first_q[si, k].mean()), "mean_q": float(run.mean_q[si, k]),
                  "path_length_m": float(seg[si, k]),
                  **{f"{m}_gain": float(run.gains[m][si, k]) for m in run.gains}}
                 for si in range(S) for k in range(K)]
    spread = run.spread()
    stage_rows = [{"stage": si + 1, "denoise_step": run.stage_steps[si], "timestep": run.timesteps[si],
                   "n_steps": run.n_steps, "candidates": K, "horizon_steps": T1 - 1,
                   "start_t_s": float(run.t_s[0]),
                   "spread_end_m": float(spread[si, -1]), "spread_mean_m": float(spread[si].mean()),
                   "mean_q": float(run.mean_q[si].mean()), "best_candidate": int(run.mean_q[si].argmax()),
                   "ssn_gain_mean": float(run.gains["ssn"][si].mean()),
                   "sdr_mbps_gain_mean": float(run.gains["sdr_mbps"][si].mean())}
                  for si in range(S)]
    paths = {"paths_csv": write_csv(path_rows, out / "fig3_paths.csv"),
             "candidates_csv": write_csv(cand_rows, out / "fig3_candidates.csv"),
             "stages_csv": write_csv(stage_rows, out / "fig3_stages.csv")}
    sensors = base0.sensor_pos[0].double().cpu().numpy()
    verts, _ = base0.seabed.mesh(0, 41)
    grid = np.asarray(verts, dtype=np.float64).reshape(41, 41, 3)
    title = (f"{K} candidates per denoising stage, executed {T1 - 1} s from one state "
             f"({cfg['sea_state']['name']} sea, {cfg['controller']['name']})")
    paths["fig3_png"] = plot_candidate_paths_2d(run.paths, labels, out / "fig3_candidates_2d.png", sensors=sensors,
                                                q=run.mean_q, area_m=float(base0.cfg.area_m), title=title, pdf=True)
    paths["fig7_png"] = plot_candidate_paths_3d(run.paths, labels, out / "fig7_candidates_3d.png", seabed=grid,
                                                sensors=sensors, title=title, pdf=True)
    if record:
        with EpisodeRecorder(out / "fig3_candidates.rrd", env0) as rec:
            rec.log_step(env0)
            rec.log_candidates(run.paths, labels, run.mean_q)
        paths["rrd"] = out / "fig3_candidates.rrd"
    return paths
