"""Single-AUV yaw/depth tracking: a small, fast task for testing agents end to end.

A REMUS 100 at constant propeller speed must follow a desired heading and depth that jump to new
random values every ``segment_s`` seconds. The policy acts at 1 Hz on the *references* of the
20 Hz autopilot (as in the data-collection task): action in [-1, 1]^2 changes the yaw reference
by ``yaw_step_rad a0`` and the depth reference by ``depth_step_m a1``. Reward per step, against the
targets the action was chosen for (new targets take effect from the next step on):
``-(|wrap(psi_d - psi)| / pi + |z_d - z| / depth_scale_m)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from oceandiv.checks import checked_seed, is_int, is_real
from oceandiv.control.autopilot import Autopilot, build_env_controller, controller_config
from oceandiv.physics.kinematics import wrap_angle
from oceandiv.physics.ocean import Ocean, SeaState, get_sea_state, ocean_stream_seeds
from oceandiv.physics.remus100 import Remus100, Remus100Params
from oceandiv.rng import BatchRNG, env_seeds
from oceandiv.envs.snapshot import SnapshotMixin
from oceandiv.envs.specs import done_spec, reset_mask, step_action
from oceandiv.simulation import ClosedLoop

__all__ = ["TrackingConfig", "TrackingEnv"]


@dataclass(frozen=True)
class TrackingConfig:
    """Configuration of :class:`TrackingEnv` (SI units)."""

    episode_steps: int = 60
    segment_s: float = 30.0
    rl_dt_s: float = 1.0
    physics_dt_s: float = 0.05
    rpm: float = 1140.0
    yaw_step_rad: float = 0.3
    depth_step_m: float = 2.0
    depth_range_m: tuple[float, float] = (10.0, 40.0)
    depth_scale_m: float = 20.0
    water_depth_m: float = 60.0

    def __post_init__(self):
        if (not isinstance(self.depth_range_m, (list, tuple)) or len(self.depth_range_m) != 2
                or not all(is_real(v) for v in self.depth_range_m)):
            raise ValueError(f"env.depth_range_m must be [min, max] (m), got {self.depth_range_m!r}")
        object.__setattr__(self, "depth_range_m", tuple(float(v) for v in self.depth_range_m))
        for key in ("segment_s", "rl_dt_s", "physics_dt_s", "rpm", "yaw_step_rad", "depth_step_m",
                    "depth_scale_m", "water_depth_m"):
            v = getattr(self, key)
            if not (is_real(v) and v > 0):
                raise ValueError(f"env.{key} must be a finite number > 0, got {v!r}")
        if self.segment_s < self.rl_dt_s:
            raise ValueError(f"env.segment_s must be >= rl_dt_s = {self.rl_dt_s} (targets change at most "
                             f"once a step), got {self.segment_s!r}")
        if abs(self.segment_s / self.rl_dt_s - round(self.segment_s / self.rl_dt_s)) > 1e-9:
            # the targets change on steps: 2.5 s segments of 1-s steps were rounded (to even) without a record
            raise ValueError(f"env.segment_s must be a whole multiple of rl_dt_s = {self.rl_dt_s}, got "
                             f"{self.segment_s!r}")
        rpm_max = Remus100Params().rpm_max
        if self.rpm > rpm_max:
            raise ValueError(f"env.rpm must be <= the propeller's {rpm_max} rpm, got {self.rpm!r}")
        if not (is_int(self.episode_steps) and self.episode_steps >= 1):
            raise ValueError(f"env.episode_steps must be an integer >= 1, got {self.episode_steps!r}")
        lo, hi = self.depth_range_m
        if not (0 < lo < hi < self.water_depth_m):
            raise ValueError(f"env.depth_range_m must satisfy 0 < min < max < water_depth_m, got {self.depth_range_m}")
        steps = self.rl_dt_s / self.physics_dt_s
        if abs(steps - round(steps)) > 1e-9:
            raise ValueError(f"env.rl_dt_s must be a whole multiple of physics_dt_s, got {self.rl_dt_s}")

    @property
    def substeps(self) -> int:
        return int(round(self.rl_dt_s / self.physics_dt_s))


class TrackingEnv(SnapshotMixin, EnvBase):
    """Batched single-AUV reference-tracking env with plain ``observation`` / ``action`` keys.

    Observation (10): sin/cos of the heading error to the desired heading, depth error / scale,
    heading error of the reference, depth error of the reference / scale, desired minus reference
    heading / pi and depth / scale (what the action has to close), yaw rate, heave rate, surge
    speed / 2.5. ``actions_clipped`` counts the action entries clipped to [-1, 1] since the reset,
    ``depth_ref_limited`` the steps whose depth reference was held at its bound (``depth_range_m``
    widened by 5 m, within the surface and ``water_depth_m``). A batch of envs draws what its envs
    would draw one by one, whenever some of them reset; the sea draws from a stream of its own, so a
    seed gives the same start and targets in every sea state. Env ``i`` draws from stream
    ``(seed, first_env + i)`` (:func:`~oceandiv.rng.env_seeds`): a collection worker's envs are those
    of one larger batch, and a resumed worker's new ones.
    :meth:`snapshot` / :meth:`restore` hold its full dynamic state (a run resumes exactly).
    """

    obs_dim = 10

    def __init__(self, config: TrackingConfig | None = None, sea_state: SeaState | str = "ideal",
                 controller: str | dict | None = None, batch_size=(1,), seed: int = 0, device=None,
                 dtype: torch.dtype = torch.float32, first_env: int = 0):
        device = torch.device(device) if device is not None else torch.device("cpu")
        if not (is_int(first_env) and first_env >= 0):
            raise ValueError(f"first_env must be an integer >= 0, got {first_env!r}")
        self.first_env = int(first_env)
        batch_size = torch.Size([batch_size] if isinstance(batch_size, int) else batch_size)
        if len(batch_size) != 1:
            raise ValueError(f"tracking batch_size must be [n_envs], got {list(batch_size)}")
        super().__init__(device=device, batch_size=batch_size)
        self.cfg = cfg = config or TrackingConfig()
        self.sea = get_sea_state(sea_state) if isinstance(sea_state, str) else sea_state
        E = batch_size[0]
        self.n_envs = E
        self.sim_dtype = dtype
        self.rng = BatchRNG(env_seeds(checked_seed(seed), E, self.first_env), device=device)
        self.ocean_rng = BatchRNG(ocean_stream_seeds(self.rng.seed), device=device)
        ocean = Ocean(self.sea, (E,), water_depth_m=cfg.water_depth_m, device=device, dtype=dtype)
        ctrl = build_env_controller(controller_config(controller), cfg.physics_dt_s)
        vehicle = Remus100(dt=cfg.physics_dt_s, device=device, dtype=dtype)
        self.loop = ClosedLoop(vehicle, Autopilot(ctrl, dt=cfg.physics_dt_s), ocean)
        self.vehicles = vehicle.initial_state((E, 1))  # one AUV per env: [E, A=1]
        z = torch.zeros(E, device=device, dtype=dtype)
        self.t_s, self.yaw_ref, self.depth_ref, self.yaw_des, self.depth_des = z, z, z, z, z
        self.steps = torch.zeros(E, dtype=torch.long, device=device)
        self.clipped = torch.zeros(E, dtype=torch.long, device=device)
        self.depth_limited = torch.zeros(E, dtype=torch.long, device=device)
        # The autopilot's internal state is lazy: allocate it now so snapshots always hold it and a
        # restore into a fresh env is not undone by the first step's allocation.
        z1 = torch.zeros(E, 1, device=device, dtype=dtype)
        self.loop.autopilot(self.vehicles, z1, z1, z1)
        self.loop.autopilot.reset()
        self.observation_spec = Composite(observation=Unbounded((E, self.obs_dim), device=device, dtype=dtype),
                                          actions_clipped=Unbounded((E,), device=device, dtype=torch.long),
                                          depth_ref_limited=Unbounded((E,), device=device, dtype=torch.long),
                                          shape=(E,), device=device)
        self.action_spec = Bounded(-1.0, 1.0, (E, 2), device=device, dtype=dtype)
        self.reward_spec = Unbounded((E, 1), device=device, dtype=dtype)
        self.done_spec = done_spec(E, device)

    _STATE_ATTRS = ("t_s", "yaw_ref", "depth_ref", "yaw_des", "depth_des", "steps", "clipped")
    _COMPONENT_STATE = {
        "rng": ("seed", "counter"),
        "ocean_rng": ("seed", "counter"),
        "current": ("_state", "velocity_n"),
        "waves": ("_omega", "_k", "_theta", "_amp", "_phase", "_depth"),
        "autopilot": ("_rpm",),
        "controller": ("_du", "_integral"),
    }
    _DERIVED_STREAMS = {"ocean_rng": ocean_stream_seeds}

    def _components(self):
        ocean, pilot = self.loop.ocean, self.loop.autopilot
        return {"rng": self.rng, "ocean_rng": self.ocean_rng, "current": ocean.current, "waves": ocean.waves,
                "autopilot": pilot, "controller": pilot.controller}

    _started = False

    def _snapshot_extra(self) -> dict:
        return {"depth_limited": self.depth_limited}

    def _restore_extra(self, snap: TensorDictBase) -> None:
        # a snapshot from before the count starts it at zero
        self.depth_limited = snap["depth_limited"] if "depth_limited" in snap.keys() else torch.zeros_like(
            snap["clipped"])

    def _set_seed(self, seed: int | None) -> None:
        self.rng.reseed(env_seeds(checked_seed(seed), self.n_envs, self.first_env, device=self.device))
        self._reseed_derived()

    def _draw_targets(self, mask: torch.Tensor):
        u = self.rng.uniform(2, dtype=self.sim_dtype)
        lo, hi = self.cfg.depth_range_m
        self.yaw_des = torch.where(mask, wrap_angle(2 * math.pi * u[:, 0]), self.yaw_des)
        self.depth_des = torch.where(mask, lo + (hi - lo) * u[:, 1], self.depth_des)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        E, cfg, dt = self.n_envs, self.cfg, self.sim_dtype
        mask = reset_mask(tensordict, E, self._started, "TrackingEnv")
        if mask is None:
            mask = torch.ones(E, dtype=torch.bool, device=self.device)
        self._started = True
        # every env draws, the envs that do not reset then get their counters back: a batch draws
        # what its envs would draw one by one, whenever the others reset
        kept = {r: r.counter for r in self._streams().values()}
        self.loop.ocean.reset(self.ocean_rng, mask)
        u = self.rng.uniform(2, dtype=dt)
        lo, hi = cfg.depth_range_m
        heading, depth = wrap_angle(2 * math.pi * u[:, 0]), lo + (hi - lo) * u[:, 1]
        fresh = self.loop.vehicle.initial_state((E, 1), u=1.5, rpm=cfg.rpm)
        zero = torch.zeros_like(depth)
        fresh.eta = torch.stack((zero, zero, depth, zero, zero, heading), -1).unsqueeze(1)
        self.vehicles = self.vehicles.where(mask.unsqueeze(-1), fresh)
        self.yaw_ref = torch.where(mask, heading, self.yaw_ref)
        self.depth_ref = torch.where(mask, depth, self.depth_ref)
        self.t_s = torch.where(mask, torch.zeros_like(self.t_s), self.t_s)
        self.steps = torch.where(mask, torch.zeros_like(self.steps), self.steps)
        self.clipped = torch.where(mask, torch.zeros_like(self.clipped), self.clipped)
        self.depth_limited = torch.where(mask, torch.zeros_like(self.depth_limited), self.depth_limited)
        self._draw_targets(mask)
        for r, counter in kept.items():
            r.counter = torch.where(mask, r.counter, counter)
        self.loop.autopilot.reset(mask.unsqueeze(-1) if self.loop.autopilot._rpm is not None else None)
        return TensorDict({"observation": self._obs(), "actions_clipped": self.clipped.clone(),
                           "depth_ref_limited": self.depth_limited.clone()}, batch_size=[E], device=self.device)

    def _obs(self) -> torch.Tensor:
        eta, nu, s = self.vehicles.eta[:, 0], self.vehicles.nu[:, 0], self.cfg.depth_scale_m
        e_yaw = wrap_angle(self.yaw_des - eta[:, 5])
        return torch.stack((e_yaw.sin(), e_yaw.cos(), (self.depth_des - eta[:, 2]) / s,
                            wrap_angle(self.yaw_ref - eta[:, 5]), (self.depth_ref - eta[:, 2]) / s,
                            wrap_angle(self.yaw_des - self.yaw_ref) / math.pi, (self.depth_des - self.depth_ref) / s,
                            nu[:, 5], nu[:, 2], nu[:, 0] / 2.5), -1)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        E, cfg = self.n_envs, self.cfg
        action = step_action(tensordict, "action")
        if action.shape != (E, 2):
            raise ValueError(f"tracking 'action' must have shape [{E}, 2], got {list(action.shape)}")
        if not bool(torch.isfinite(action).all()):
            raise ValueError("tracking 'action' contains NaN or Inf; allowed values are finite numbers "
                             "(clipped to [-1, 1], counted in 'actions_clipped')")
        raw = action.to(self.sim_dtype)
        a = raw.clamp(-1.0, 1.0)
        self.clipped = self.clipped + (a != raw).sum(-1)
        self.yaw_ref = wrap_angle(self.yaw_ref + cfg.yaw_step_rad * a[:, 0])
        lo, hi = cfg.depth_range_m
        wanted = self.depth_ref + cfg.depth_step_m * a[:, 1]
        self.depth_ref = wanted.clamp(max(lo - 5.0, 0.0), min(hi + 5.0, cfg.water_depth_m))
        self.depth_limited = self.depth_limited + (self.depth_ref != wanted).long()
        rpm = torch.full_like(self.yaw_ref, cfg.rpm).unsqueeze(-1)
        yaw_ref, depth_ref = self.yaw_ref.unsqueeze(-1), self.depth_ref.unsqueeze(-1)
        state, t = self.vehicles, self.t_s
        for _ in range(cfg.substeps):
            state, *_ = self.loop.substep(state, t, yaw_ref, depth_ref, rpm)
            t = t + cfg.physics_dt_s
        self.vehicles = state
        self.loop.ocean.step(cfg.rl_dt_s, self.ocean_rng)
        self.steps = self.steps + 1
        # the clock from the step count, as the data-collection env's: summed steps drift in float32
        self.t_s = self.steps.to(self.t_s.dtype) * cfg.rl_dt_s
        eta = state.eta[:, 0]
        # scored against the targets the action was chosen for, before a segment's new ones are drawn
        reward = -(wrap_angle(self.yaw_des - eta[:, 5]).abs() / math.pi
                   + (self.depth_des - eta[:, 2]).abs() / cfg.depth_scale_m)
        seg = int(round(cfg.segment_s / cfg.rl_dt_s))
        self._draw_targets((self.steps % seg) == 0)
        truncated = (self.steps >= cfg.episode_steps).unsqueeze(-1)
        return TensorDict({"observation": self._obs(), "actions_clipped": self.clipped.clone(),
                           "depth_ref_limited": self.depth_limited.clone(),
                           "reward": reward.unsqueeze(-1),
                           "done": truncated.clone(), "terminated": torch.zeros_like(truncated),
                           "truncated": truncated}, batch_size=[E], device=self.device)
