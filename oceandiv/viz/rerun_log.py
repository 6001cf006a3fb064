"""Episode recordings of the data-collection task for the rerun viewer (``.rrd`` files).

An :class:`EpisodeRecorder` owns its own :class:`rerun.RecordingStream` (never the global one),
streams into one ``.rrd`` file and logs, on the timelines ``step`` (RL steps, sequence) and
``sim_time`` (seconds, duration):

- static: the seabed mesh, the sensor-node (SN) positions, the USV at the surface;
- per step: AUV poses and paths, the line to each AUV's target SN, SN buffer colours (green empty
  -> red full), collection events (a text log line and a marker), the mean current, and scalar
  plots (reward, cumulative SDR, power and EC, yaw and depth reference vs actual);
- on request (:meth:`EpisodeRecorder.log_candidates`): K diffusion candidates executed from one
  state, per denoising stage (paper Figs. 3 and 7).

Coordinates. The env works in NED (x north, y east, z down = depth). The viewer gets the
right-handed, z-up ENU frame ``view = (east, north, up) = (y, x, -z)`` (:func:`ned_to_view`),
declared on ``world`` with ``rr.ViewCoordinates.RIGHT_HAND_Z_UP``: depth reads as negative height
and a turn to starboard still turns clockwise seen from above (mapping to ``(x, y, -z)`` instead
would be a mirror image). Angles and scalar plots stay in the env's units (rad, m, W, Mbit/s).

Nothing in the env changes when a recorder exists: the recorder only reads the env's public
state after each step, with one batched device-to-host copy per step.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from oceandiv.checks import is_int
from oceandiv.physics.kinematics import rotation_matrix, wrap_angle

__all__ = ["EpisodeRecorder", "record_episode", "run_recorded_episode", "default_blueprint", "ned_to_view",
           "NED_TO_VIEW"]

#: Rotation taking NED vectors (north, east, down) to the viewer's ENU frame (east, north, up).
NED_TO_VIEW = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

# REMUS 100 hull (Fossen 2021, §8.4.2): 1.6 m long, 0.19 m in diameter; drawn in the body frame.
_HULL_HALF_SIZES = (0.8, 0.095, 0.095)
_BOW_ARROW_M = 6.0  # heading arrow, long enough to read the heading at the 200 m scale
_CURRENT_ARROW_S = 40.0  # current arrow length per m/s (m per m/s)
_AUV_COLORS = np.array([[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
                        [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207]],
                       dtype=np.uint8)
_EMPTY, _FULL = np.array([0.0, 200.0, 0.0]), np.array([220.0, 0.0, 0.0])
_BLACK = np.zeros(3, np.uint8)
_SHALLOW, _DEEP = np.array([194.0, 178.0, 128.0]), np.array([70.0, 80.0, 110.0])


def ned_to_view(p: np.ndarray | torch.Tensor) -> np.ndarray:
    """NED points ``[..., 3]`` (m) to the viewer frame ``(east, north, up) = (y, x, -z)``, float32."""
    if isinstance(p, torch.Tensor):
        p = p.detach().cpu().numpy()
    p = np.asarray(p, dtype=np.float32)
    if p.shape[-1:] != (3,):
        raise ValueError(f"points must have a last dimension of 3 (x, y, z NED), got shape {p.shape}")
    return np.stack((p[..., 1], p[..., 0], -p[..., 2]), -1)


def _fill_colors(fill: np.ndarray) -> np.ndarray:
    """Buffer fill ratios in [0, 1] -> RGB uint8, green (empty) to red (full)."""
    f = np.clip(fill, 0.0, 1.0)[..., None]
    return ((1.0 - f) * _EMPTY + f * _FULL).astype(np.uint8)


def _unwrap(env):
    """The DataCollectionEnv under any TransformedEnv wrappers (TypeError for another env)."""
    from oceandiv.envs.data_collection import DataCollectionEnv
    from oceandiv.envs.transforms import unwrap

    env = unwrap(env)
    if not isinstance(env, DataCollectionEnv):
        raise TypeError(f"rerun recordings are of the data-collection task (DataCollectionEnv), got {type(env).__name__}")
    return env


def default_blueprint() -> rrb.Blueprint:
    """3-D view of ``world`` with the event log below it, beside time-series panels for reward,
    cumulative SDR, power / EC, and yaw and depth (actual and reference of every AUV)."""
    series = [rrb.TimeSeriesView(origin="plots/reward", name="reward per AUV"),
              rrb.TimeSeriesView(origin="plots/sdr_mbps", name="cumulative SDR (Mbit/s)"),
              rrb.TimeSeriesView(origin="plots/power_w", name="power and EC (W)")]
    series += [rrb.TimeSeriesView(origin="plots/yaw_rad", name="yaw (rad): actual and reference"),
               rrb.TimeSeriesView(origin="plots/depth_m", name="depth (m): actual and reference")]
    left = rrb.Vertical(rrb.Spatial3DView(origin="world", name="world (east, north, up)"),
                        rrb.TextLogView(origin="events", name="events"), row_shares=[4, 1])
    return rrb.Blueprint(rrb.Horizontal(left, rrb.Vertical(*series), column_shares=[3, 2]), collapse_panels=False)


class EpisodeRecorder:
    """Streams one env's episode into an ``.rrd`` file for the rerun viewer (``rerun path.rrd``).

    Call :meth:`log_step` right after ``env.reset()`` (the initial frame, ``step`` 0) and after
    every ``env.step``; :meth:`log_static` runs on the first :meth:`log_step` unless called before.
    One recorder holds one episode: a frame whose step counter is not past the last one's (the env
    was reset) raises, as a second episode on the same timelines would show both at once.

    Entity paths (viewer frame, see the module docstring):

    - ``world`` view coordinates; ``world/seabed`` Mesh3D; ``world/sensors`` Points3D (positions
      static, colours per step); ``world/usv`` Boxes3D; ``world/current`` Arrows3D
      (``40 m`` per m/s of mean current);
    - ``world/auv/<a>`` Transform3D (body FRD -> view), with ``hull`` (Boxes3D) and ``bow``
      (Arrows3D) in the body frame; ``world/paths/auv<a>`` LineStrips3D; ``world/targets``
      LineStrips3D (one per AUV, AUV -> target SN); ``world/collections`` Points3D (SNs where a
      collection started so far); ``events`` TextLog;
    - ``plots/reward`` (one series per AUV), ``plots/sdr_mbps`` (``metrics["sdr_mbps"]``),
      ``plots/power_w`` (per-AUV mean power since the previous frame, and EC = fleet energy /
      elapsed time, the env's ``ec_w``), ``plots/yaw_rad`` and ``plots/depth_m`` (series
      ``auv<a>`` and ``auv<a> ref`` in that order, AUV after AUV; the yaw is continuous, without
      the env's wrap to (-pi, pi], and each reference within pi of its AUV's yaw, so that a heading
      near south and its reference plot close together);
    - ``world/candidates/stage_<s>/k<k>`` (s from 1) from :meth:`log_candidates`.

    The file is written as ``<path>.part`` and renamed to ``path`` by :meth:`close`: an episode
    interrupted by an error stays at the ``.part`` name (the error says so), never passing for a
    whole one.

    Args:
        path: the ``.rrd`` file to write (parent folders are created).
        env: a :class:`~oceandiv.envs.data_collection.DataCollectionEnv`, possibly inside
            ``TransformedEnv`` wrappers.
        env_index: which env of the batch to record.
        application_id: rerun application id (recordings of one id share viewer blueprints).
        blueprint: True for :func:`default_blueprint`, False / None for none, or a
            ``rerun.blueprint.Blueprint``.
        reward_key: key of the per-AUV reward ``[E, A, 1]`` in the step TensorDict given to
            :meth:`log_step`.
        mesh_resolution: seabed grid points per side (int >= 2).
    """

    def __init__(self, path: str | Path, env, env_index: int = 0, application_id: str = "oceandiv",
                 blueprint: bool | rrb.Blueprint | None = True, reward_key=("next", "agents", "reward"),
                 mesh_resolution: int = 65):
        base = _unwrap(env)
        n_envs = int(base.batch_size[0])
        if not (is_int(env_index) and 0 <= env_index < n_envs):
            raise ValueError(f"env_index must be an integer in [0, {n_envs}), got {env_index!r}")
        if isinstance(blueprint, bool) or blueprint is None:
            bp = default_blueprint() if blueprint else None
        elif isinstance(blueprint, rrb.Blueprint):
            bp = blueprint
        else:
            raise ValueError(f"blueprint must be a bool, None or a rerun.blueprint.Blueprint, got {blueprint!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.env, self.env_index = base, env_index
        self.reward_key = reward_key
        self.mesh_resolution = mesh_resolution
        self.n_auv, self.n_sensors = base.n_auv, base.cfg.n_sensors
        if not (isinstance(mesh_resolution, int) and mesh_resolution >= 2):
            raise ValueError(f"mesh_resolution must be an integer >= 2, got {mesh_resolution!r}")
        self.rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
        # Only the simulation's own timelines (step, sim_time): wall-clock log_time would make
        # files of the same episode differ and clutter the viewer's timeline choice.
        self.rec.set_log_time_enabled(False)
        self.part = self.path.with_name(self.path.name + ".part")  #: where the file grows until close()
        self.rec.save(self.part, default_blueprint=bp)
        self.rec.send_recording_name(self.path.stem)
        self.frames = 0  #: log_step calls so far
        self._static_done = False
        self._closed = False
        self._sensors_view = np.zeros((self.n_sensors, 3), np.float32)
        self._path = np.zeros((64, self.n_auv, 3), np.float32)
        self._path_len = 0
        self._last_step: int | None = None
        self._prev_hover: np.ndarray | None = None
        self._prev_energy: np.ndarray | None = None
        self._prev_t: float | None = None
        self._yaw: np.ndarray | None = None  # continuous yaw of the last frame (rad)
        self._collections: list[tuple[int, int]] = []  # (auv, SN) of each started collection

    # ------------------------------------------------------------------ helpers

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"EpisodeRecorder for {self.path} is closed")

    def _resolve(self, env, method: str):
        if env is None:
            return self.env
        base = _unwrap(env)
        if base is not self.env:
            raise ValueError(f"{method}(env=...) must be given the env the recorder was built with "
                             "(or a TransformedEnv around it)")
        return base

    def _set_time(self, step: int, t_s: float) -> None:
        self.rec.set_time("step", sequence=step)
        self.rec.set_time("sim_time", duration=t_s)

    # ------------------------------------------------------------------ static scene
    def log_static(self) -> None:
        """Log the time-independent scene of the current episode: view coordinates, the seabed
        mesh (vertex colours by depth, normals from the height field), SN positions and the USV
        at the centre of the area at the surface."""
        self._check_open()
        env, e, rec = self.env, self.env_index, self.rec
        cfg = env.cfg
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

        verts, tris = env.seabed.mesh(e, self.mesh_resolution)
        n = self.mesh_resolution
        h = verts[:, 2].astype(np.float64).reshape(n, n)  # depth on the (x north, y east) grid
        dx, dy = cfg.area_m / (n - 1), cfg.area_m / (n - 1)
        dh_dx, dh_dy = np.gradient(h, dx, dy)
        # Surface up = -h(x, y) in (east, north, up): its normal is (dh/dy, dh/dx, 1), normalised.
        normals = np.stack((dh_dy, dh_dx, np.ones_like(h)), -1).reshape(-1, 3)
        normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
        lo, hi = cfg.seabed_depth_m
        frac = ((h.reshape(-1) - lo) / (hi - lo))[:, None]
        colors = ((1.0 - frac) * _SHALLOW + frac * _DEEP).astype(np.uint8)
        rec.log("world/seabed", rr.Mesh3D(vertex_positions=ned_to_view(verts), triangle_indices=tris,
                                          vertex_normals=normals.astype(np.float32), vertex_colors=colors),
                static=True)

        self._sensors_view = ned_to_view(env.sensor_pos[e])
        rec.log("world/sensors", rr.Points3D.from_fields(
            positions=self._sensors_view, radii=1.0, labels=[f"SN {i}" for i in range(self.n_sensors)],
            show_labels=False), static=True)
        c = cfg.area_m / 2.0
        rec.log("world/usv", rr.Boxes3D(centers=[[c, c, 0.0]], half_sizes=[[1.0, 2.0, 0.5]],
                                        colors=[[250, 250, 250]], labels=["USV"], fill_mode="solid"),
                static=True)
        colors = _AUV_COLORS[np.arange(self.n_auv) % len(_AUV_COLORS)]
        for a in range(self.n_auv):
            rec.log(f"world/auv/{a}/hull", rr.Boxes3D(half_sizes=[_HULL_HALF_SIZES], colors=colors[a:a + 1],
                                                      labels=[f"AUV {a}"], fill_mode="solid"), static=True)
            rec.log(f"world/auv/{a}/bow", rr.Arrows3D(origins=[[_HULL_HALF_SIZES[0], 0.0, 0.0]],
                                                      vectors=[[_BOW_ARROW_M, 0.0, 0.0]], colors=colors[a:a + 1]),
                    static=True)
            rec.log(f"world/paths/auv{a}", rr.LineStrips3D.from_fields(radii=0.25, colors=colors[a:a + 1]),
                    static=True)
        # Per-step logs carry only what changes; styles are static (a static component shadows
        # any temporal one of the same name, so the two sets never overlap).
        rec.log("world/targets", rr.LineStrips3D.from_fields(radii=0.15, colors=colors), static=True)
        rec.log("world/current", rr.Arrows3D.from_fields(origins=[[c, c, 0.0]], colors=[[0, 160, 255]]),
                static=True)
        names = [f"auv{a}" for a in range(self.n_auv)]
        # Series order of the yaw / depth plots: (auv0, auv0 ref, auv1, auv1 ref, ...).
        paired = [n for a in names for n in (a, f"{a} ref")]
        ref_colors = (colors.astype(np.float64) * 0.45 + 255 * 0.55).astype(np.uint8)
        paired_colors = np.stack((colors, ref_colors), 1).reshape(-1, 3)
        rec.log("plots/reward", rr.SeriesLines(names=names, colors=colors), static=True)
        rec.log("plots/sdr_mbps", rr.SeriesLines(names=["SDR (cumulative)"]), static=True)
        rec.log("plots/power_w", rr.SeriesLines(names=names + ["EC (fleet energy / time)"],
                                                colors=np.concatenate((colors, _BLACK[None]))), static=True)
        rec.log("plots/yaw_rad", rr.SeriesLines(names=paired, colors=paired_colors), static=True)
        rec.log("plots/depth_m", rr.SeriesLines(names=paired, colors=paired_colors), static=True)
        self._static_done = True

    # ------------------------------------------------------------------ per step
    def _pack(self, env, td: TensorDictBase | None) -> dict[str, np.ndarray]:
        """Everything a frame needs from env ``env_index``, moved to the host in one copy."""
        e, A = self.env_index, self.n_auv
        eta = env.vehicles.eta[e]
        R = rotation_matrix(eta[:, 3:6].cos(), eta[:, 3:6].sin())
        parts = {
            "eta": eta, "R": R, "yaw_ref": env.yaw_ref[e], "depth_ref": env.depth_ref[e],
            "target": env.target[e], "hover": env.hover_left[e], "energy": env.energy_j[e],
            "buffers": env.buffers[e], "t_s": env.t_s[e:e + 1], "steps": env.steps[e:e + 1],
            "sdr": env.metrics["sdr_mbps"][e:e + 1], "current": env.ocean.current.velocity_n[e],
        }
        if td is not None:
            reward = td.get(self.reward_key, None)
            if reward is None:
                raise ValueError(f"log_step(td=...): td has no reward at {self.reward_key!r}; "
                                 "pass the TensorDict returned by env.step or set reward_key")
            parts["reward"] = reward[e].reshape(A)
        flat = torch.cat([v.reshape(-1).to(torch.float64) for v in parts.values()]).cpu().numpy()
        out, i = {}, 0
        for k, v in parts.items():
            out[k] = flat[i:i + v.numel()].reshape(v.shape)
            i += v.numel()
        return out

    def log_step(self, env=None, td: TensorDictBase | None = None) -> None:
        """Log one frame of env ``env_index`` at its current ``step`` and ``sim_time``.

        Args:
            env: the recorded env (default: the one given at construction).
            td: the TensorDict returned by ``env.step`` (optional); its ``reward_key`` entry is
                plotted under ``plots/reward``.
        """
        self._check_open()
        env = self._resolve(env, "log_step")
        s = self._pack(env, td)
        step, t = int(s["steps"][0]), float(s["t_s"][0])
        if self._last_step is not None and step <= self._last_step:
            raise ValueError(f"an EpisodeRecorder holds one episode: env {self.env_index}'s step went from "
                             f"{self._last_step} to {step} (the env was reset); record the next episode with a "
                             f"new EpisodeRecorder ({self.path} keeps the first)")
        if not self._static_done:
            self.log_static()
        rec, A = self.rec, self.n_auv
        cfg = env.cfg
        self._set_time(step, t)

        pos = ned_to_view(s["eta"][:, :3])  # [A, 3]
        R = NED_TO_VIEW @ s["R"]  # body (FRD) -> view
        if self._path_len == len(self._path):
            self._path = np.concatenate((self._path, np.zeros_like(self._path)))
        self._path[self._path_len] = pos
        self._path_len += 1
        colors = _AUV_COLORS[np.arange(A) % len(_AUV_COLORS)]
        for a in range(A):
            rec.log(f"world/auv/{a}", rr.Transform3D(translation=pos[a], mat3x3=R[a]))
            rec.log(f"world/paths/auv{a}", rr.LineStrips3D.from_fields(strips=[self._path[:self._path_len, a]]))
        target = s["target"].astype(np.int64)
        hover = s["hover"].astype(np.int64)
        tgt = self._sensors_view[target]
        labels = [f"AUV {a} -> SN {target[a]}" + (" (collecting)" if hover[a] > 0 else "") for a in range(A)]
        rec.log("world/targets", rr.LineStrips3D.from_fields(strips=np.stack((pos, tgt), 1), labels=labels))
        rec.log("world/sensors", rr.Points3D.from_fields(colors=_fill_colors(s["buffers"] / cfg.buffer_capacity)))
        cur = s["current"]
        rec.log("world/current", rr.Arrows3D.from_fields(vectors=ned_to_view(cur[None] * _CURRENT_ARROW_S),
                                                          labels=[f"current {np.linalg.norm(cur):.2f} m/s"]))

        if self._prev_hover is not None:
            started = np.flatnonzero((self._prev_hover == 0) & (hover > 0))
            for a in started:
                d = float(np.linalg.norm(pos[a] - tgt[a]))
                self._collections.append((int(a), int(target[a])))
                rec.log("events", rr.TextLog(f"AUV {a} starts collecting SN {target[a]} at {d:.1f} m, "
                                             f"hovering {hover[a] * cfg.rl_dt_s:g} s", level=rr.TextLogLevel.INFO,
                                             color=colors[a]))
            if len(started):
                auv, sn = np.array(self._collections).T
                rec.log("world/collections", rr.Points3D(self._sensors_view[sn], radii=2.5,
                                                         colors=_AUV_COLORS[auv % len(_AUV_COLORS)]))

        if "reward" in s:
            rec.log("plots/reward", rr.Scalars(s["reward"]))
        rec.log("plots/sdr_mbps", rr.Scalars(s["sdr"]))
        energy = s["energy"]
        if self._prev_energy is not None and t > self._prev_t:
            power = (energy - self._prev_energy) / (t - self._prev_t)
            rec.log("plots/power_w", rr.Scalars(np.append(power, energy.sum() / t)))
        yaw, finite = s["eta"][:, 5], np.isfinite(s["eta"][:, 5])
        if self._yaw is None:
            self._yaw = yaw.copy()
        else:  # a NaN heading is not plotted and does not carry into the later frames
            fresh = ~np.isfinite(self._yaw)
            self._yaw = np.where(finite, np.where(fresh, yaw, self._yaw + wrap_angle(yaw - self._yaw)), self._yaw)
        shown = np.where(finite, self._yaw, np.nan)
        rec.log("plots/yaw_rad", rr.Scalars(np.stack((shown, shown + wrap_angle(s["yaw_ref"] - yaw)), 1).reshape(-1)))
        rec.log("plots/depth_m", rr.Scalars(np.stack((s["eta"][:, 2], s["depth_ref"]), 1).reshape(-1)))

        self._prev_hover, self._prev_energy, self._prev_t = hover, energy, t
        self._last_step = step
        self.frames += 1

    # ------------------------------------------------------------------ candidates
    def log_candidates(self, paths, stage_labels: Sequence[str], q_values=None, env=None,
                       q_label: str = "Q") -> None:
        """Log K candidate trajectories executed from one state, per denoising stage.

        Written to ``world/candidates/stage_<s>/k<k>`` (s = 1..S as in the Fig. 3 CSVs and labels,
        k = 0..K-1 as the candidate index; one LineStrips3D each, coloured by k; the
        best-Q candidate of a stage is drawn thicker) at the time of ``env`` if given, else of
        the last :meth:`log_step` frame (step 0 before any); the static scene is logged first if no
        frame was.

        Args:
            paths: NED positions ``[S, K, T, 3]`` (m), tensor or array, or ``[S, K, T, n_auv, 3]``
                for a fleet (candidate ``k`` of every AUV: one entity holding one strip per AUV).
            stage_labels: S labels (e.g. ``"t=999"``), shown with each strip.
            q_values: optional critic values ``[K]`` (one state for all stages) or ``[S, K]``.
            env: take the time from this env instead of the last frame.
            q_label: what ``q_values`` are, shown in the labels (``"<q_label>=<value>"``).
        """
        self._check_open()
        p = paths.detach().cpu().numpy() if isinstance(paths, torch.Tensor) else np.asarray(paths)
        if p.ndim not in (4, 5) or p.shape[-1] != 3:
            raise ValueError(f"paths must have shape [S, K, T, 3] or [S, K, T, n_auv, 3] (NED positions), "
                             f"got {list(p.shape)}")
        if p.ndim == 4:
            p = p[:, :, :, None]  # one vehicle
        S, K = p.shape[:2]
        labels = list(stage_labels)
        if len(labels) != S:
            raise ValueError(f"stage_labels must have one label per stage ({S}), got {len(labels)}")
        q = None
        if q_values is not None:
            q = q_values.detach().cpu().numpy() if isinstance(q_values, torch.Tensor) else np.asarray(q_values)
            q = q.astype(np.float64)
            if q.shape == (K,):
                q = np.broadcast_to(q, (S, K))
            if q.shape != (S, K):
                raise ValueError(f"q_values must have shape [K]=[{K}] or [S, K]=[{S}, {K}], got {list(q.shape)}")
        if not self._static_done:
            self.log_static()
        if env is not None:
            base = self._resolve(env, "log_candidates")
            e = self.env_index
            self._set_time(int(base.steps[e]), float(base.t_s[e]))
        elif self._last_step is None:
            self._set_time(0, 0.0)
        view = ned_to_view(p)
        palette = _AUV_COLORS[np.arange(K) % len(_AUV_COLORS)]
        for s in range(S):
            best = int(np.argmax(q[s])) if q is not None else -1
            for k in range(K):
                text = f"{labels[s]} k{k}" + (f" {q_label}={q[s, k]:.3g}" if q is not None else "")
                n = view.shape[3]  # a strip per AUV
                self.rec.log(f"world/candidates/stage_{s + 1}/k{k}",
                             rr.LineStrips3D(list(view[s, k].swapaxes(0, 1)), radii=[0.5 if k == best else 0.2] * n,
                                             colors=[palette[k]] * n, labels=[f"{text} auv{a}" for a in range(n)]))

    # ------------------------------------------------------------------ closing
    def close(self, complete: bool = True) -> None:
        """Flush everything and finalise the file (idempotent): renamed to :attr:`path` when
        ``complete``, else left at :attr:`part`."""
        if self._closed:
            return
        self.rec.flush()
        self.rec.disconnect()
        self._closed = True
        if complete:
            os.replace(self.part, self.path)

    def __enter__(self) -> EpisodeRecorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(complete=exc_type is None)
        if exc is not None and self.part.exists():
            exc.add_note(f"the recording so far is in {self.part} ({self.frames} frames), not {self.path}")


def record_episode(env, policy: Callable[[TensorDictBase], TensorDictBase], path: str | Path,
                   steps: int | None = None, env_index: int = 0, **recorder_kwargs) -> Path:
    """Reset ``env``, run ``policy`` for one episode (or ``steps`` steps) and record it
    (:func:`run_recorded_episode` into a new :class:`EpisodeRecorder`).

    Args:
        env: a DataCollectionEnv (possibly transformed).
        policy: TensorDict -> TensorDict callable writing the action (e.g. ``GreedyPolicy``).
        path: the ``.rrd`` file.
        steps: number of steps (default: the episode length ``cfg.max_steps``).
        env_index: the env of the batch to record.
        **recorder_kwargs: passed to :class:`EpisodeRecorder`.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    """
    steps = checked_steps(env, steps)  # before the recorder: a bad value leaves no .part file
    with EpisodeRecorder(path, env, env_index=env_index, **recorder_kwargs) as rec:
        run_recorded_episode(rec, env, policy, steps)
    return Path(path)


def checked_steps(env, steps: int | None) -> int:
    """The number of steps to record: ``steps``, or the episode length of ``env`` for None."""
    n = _unwrap(env).cfg.max_steps if steps is None else steps
    if not (is_int(n) and n >= 0):
        raise ValueError(f"steps must be None or an integer >= 0, got {steps!r}")
    return int(n)


def run_recorded_episode(rec: EpisodeRecorder, env, policy: Callable[[TensorDictBase], TensorDictBase],
                         steps: int | None = None,
                         on_state: Callable[[EpisodeRecorder, int, TensorDictBase], None] | None = None) -> int:
    """Reset ``env`` and run ``policy`` for one episode (or ``steps`` steps), logging every frame to
    ``rec``: the initial state (step 0) and one per step. Returns the number of steps taken.

    The policy runs under ``ExplorationType.DETERMINISTIC`` and ``torch.no_grad()``; the run stops
    early when the recorded env is done. ``on_state(rec, i, td)`` is called at every state ``i``
    a decision could be taken in, ``i = 0 .. steps`` (the last only if the episode has not ended
    there), before the policy acts on ``td``.
    """
    base = _unwrap(env)
    if base is not rec.env:
        raise ValueError("run_recorded_episode: env must be the env the recorder was built with "
                         "(or a TransformedEnv around it)")
    n = checked_steps(base, steps)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = env.reset()
        rec.log_step(env)
        for i in range(n + 1):
            if on_state is not None:
                on_state(rec, i, td)
            if i == n:
                return n
            out = env.step(policy(td))
            rec.log_step(env, out)
            if bool(out.get(("next", "done"))[rec.env_index].any()):
                return i + 1
            td = step_mdp(out)
    return n
