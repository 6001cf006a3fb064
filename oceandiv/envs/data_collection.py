"""The multi-AUV underwater data-collection task of the paper (§III-A) as a batched TorchRL env.

Sensor nodes (SNs) on a procedural seabed generate data; AUVs, steered at 1 Hz by a high-level
policy through a 20 Hz low-level autopilot, visit SNs and collect their buffers over an acoustic
link. Everything is batched over ``[n_envs, n_auv]`` with per-env counter-based randomness
(:class:`oceandiv.rng.BatchRNG`), so a batch of envs reproduces the same envs run one by one.

Model (the predecessor task of Xu et al., see the paper's ref. [30]):

- SN data: Poisson arrivals per RL step with rates drawn from ``data_rates``; buffers start
  U{0..buffer_init_max} and are capped at ``buffer_capacity`` (a full buffer counts an overflow).
- Target choice: priority ``lambda_i b_i / capacity - alpha d`` (d in m, 3-D), never another AUV's
  target.
- Collection: within ``collect_radius_m`` (3-D) of its target, if the buffer holds at least
  ``min_collect_fill`` of the capacity (our addition: without it an AUV re-collects the SN it has
  just emptied every step and inflates SSN and SDR, which sum per collection), an AUV hovers for
  ``ceil(Q b_i / capacity / R)`` RL steps, with ``R`` the acoustic link rate at that distance; the
  buffer empties. SDR sums the per-collection rates R (Mbit/s), as the paper's tables do.
- Action per AUV in [-1, 1]^3: depth reference += ``depth_step_m a0``, held in
  [``min_depth_m`` / 2, ``seabed_depth_m[1]``] (the AUV-steps it meets a bound are counted in the
  episode metric ``depth_ref_limited``); yaw reference += ``yaw_step_rad a1``; propeller
  ``(a2 + 3) rpm_per_unit`` (760-1520 rpm by default).
- Positioning noise (optional, ``positioning_noise_m``): Gaussian noise on the positions the
  policy observes (USBL from the surface USV), from a stream of its own, so that it changes what
  the policy sees and nothing of the task.
- Reward per AUV (weights in :class:`RewardWeights`): approach to the target (m gained), collection
  bonus, energy (per kJ), AUV-AUV proximity inside ``proximity_m``, leaving the area, seabed or
  surface clearance violations.
- Tracking metrics (20 Hz, fleet mean of each AUV's episode statistics): ``yaw_err_mean`` /
  ``yaw_err_std`` (mean and std of |yaw ref - yaw|, rad), ``depth_err_*`` (m) over every step, and
  the same ``*_moving`` over the steps an AUV is under way (hovering AUVs stop their propeller,
  without fin authority, and drift with the water; the mean is over the AUVs that have moved).
- Limits kept so that trained runs stay comparable (README, "Limits of the task model"): a
  collection's SSN, SDR and data are booked when its hover starts (a hover the episode's end cuts
  short counts in full), at the link rate of the distance where it started.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from oceandiv.checks import checked_seed, is_int, is_real, whole_floats_as_ints
from oceandiv.compiling import compile_step
from oceandiv.control.autopilot import Autopilot, build_env_controller, controller_config
from oceandiv.control.metrics import TrackingStats
from oceandiv.envs.snapshot import SnapshotMixin
from oceandiv.envs.specs import done_spec, reset_mask, step_action
from oceandiv.physics.acoustics import AcousticChannel
from oceandiv.physics.energy import PropulsionEnergy
from oceandiv.physics.kinematics import wrap_angle
from oceandiv.physics.ocean import Ocean, SeaState, get_sea_state, ocean_stream_seeds
from oceandiv.physics.remus100 import Remus100, Remus100Params, VehicleState
from oceandiv.physics.terrain import Seabed
from oceandiv.rng import BatchRNG, derive_seeds, env_seeds
from oceandiv.simulation import ClosedLoop

__all__ = ["RewardWeights", "DataCollectionConfig", "DataCollectionEnv", "EPISODE_METRICS"]

_NOISE_SALT = 0x6A09E667F3BCC908  # SHA-512's first initial hash word (sqrt(2)'s fraction, truncated)


def _noise_seeds(task_seeds: torch.Tensor) -> torch.Tensor:
    """Seeds of the positioning-noise streams of envs whose task streams have ``task_seeds``."""
    return derive_seeds(task_seeds, _NOISE_SALT)


#: Below this many vehicles (``n_envs * n_auv``) a compiled step is dominated by the fixed cost of
#: each compiled call (~100 us of guards and dispatch at batch 1), not by arithmetic, so the
#: compiled physics unrolls :data:`SMALL_BATCH_PERIODS` control periods per graph; from it on, one.
SMALL_BATCH_VEHICLES = 32

#: Control periods per compiled graph at small batch sizes (the largest divisor of the step's
#: periods up to this). Measured at batch 1 on the 2-core CPU, in one process: 2 periods make the
#: env step ~1.35x faster than 1 for 10-30 % more compilation; 5 looked another ~1.35x faster in a
#: first measurement, within noise of 2 in two later pairs of runs (BENCHMARKS.md, the env section),
#: and compiles in 36-60 s per batch shape instead of 23-40 s (all 20 periods of a step took 141 s).
SMALL_BATCH_PERIODS = 2


EPISODE_METRICS = (
    "sdr_mbps", "data_mbit", "ec_w", "energy_j", "ssn", "collisions", "border_violations",
    "seabed_violations", "surface_violations", "overflows", "yaw_err_mean", "yaw_err_std",
    "depth_err_mean", "depth_err_std", "fin_tv", "actions_clipped", "depth_ref_limited", "fin_saturation_frac",
    "yaw_err_mean_moving", "yaw_err_std_moving", "depth_err_mean_moving", "depth_err_std_moving",
)


def _fail(key: str, rule: str, value) -> None:
    raise ValueError(f"env.{key} must be {rule}, got {value!r}")


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the dense per-AUV reward terms (each term documented in the module docstring)."""

    approach: float = 0.5  # per metre closer to the target
    collect: float = 10.0  # per started collection
    energy: float = 0.002  # per kJ spent over the step
    proximity: float = 1.0  # times (1 - d/proximity_m) for every other AUV closer than proximity_m
    border: float = 1.0  # per step outside the area
    clearance: float = 1.0  # per step below the seabed margin or above the surface margin

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not (is_real(v) and v >= 0):
                _fail(f"reward.{f.name}", "a finite number >= 0", v)


@dataclass(frozen=True)
class DataCollectionConfig:
    """Configuration of :class:`DataCollectionEnv` (SI units). Validated on construction."""

    n_auv: int = 2
    n_sensors: int = 60
    area_m: float = 200.0
    seabed_depth_m: tuple[float, float] = (40.0, 60.0)
    sensor_margin_m: float = 10.0
    start_altitude_m: float = 10.0
    start_separation_m: float = 20.0
    rl_dt_s: float = 1.0
    physics_dt_s: float = 0.05
    episode_s: float = 1000.0
    data_rates: tuple[float, ...] = (4.0, 6.0, 9.0, 12.0)
    buffer_init_max: int = 999
    buffer_capacity: float = 5000.0
    priority_alpha: float = 0.05
    collect_radius_m: float = 18.0
    packet_mbit: float = 2.0  # Q: data of a full buffer (Mbit)
    min_collect_fill: float = 0.05  # SNs below this buffer fraction are not collected and are targeted last
    depth_step_m: float = 0.8
    yaw_step_rad: float = 0.15
    rpm_per_unit: float = 380.0
    collision_m: float = 5.0
    proximity_m: float = 10.0
    min_altitude_m: float = 2.0
    min_depth_m: float = 1.0
    positioning_noise_m: float = 0.0  # USBL-style noise on observed positions (std, m)
    terminate_on_collision: bool = False
    # the autopilot holds its law's integrators while an AUV's rpm command is 0 (hovering); False:
    # they integrate regardless, as before the hold existed (a saved config without the key means
    # False: oceandiv.config.ABSENT_MEANS)
    hold_when_stopped: bool = True
    reward: RewardWeights = field(default_factory=RewardWeights)

    def __post_init__(self):
        if isinstance(self.reward, Mapping):
            allowed = {f.name for f in fields(RewardWeights)}
            bad = sorted(set(self.reward) - allowed)
            if bad:
                raise ValueError(f"unknown env.reward key(s) {bad}; allowed: {sorted(allowed)}")
            object.__setattr__(self, "reward", RewardWeights(**self.reward))
        for key in ("seabed_depth_m", "data_rates"):
            values = getattr(self, key)
            if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
                _fail(key, "a sequence of numbers", values)
            values = tuple(values)
            if not all(is_real(v) for v in values):
                _fail(key, "a sequence of finite numbers", getattr(self, key))
            object.__setattr__(self, key, tuple(float(v) for v in values))
        if len(self.seabed_depth_m) != 2:
            _fail("seabed_depth_m", "(min, max): two depths in m", self.seabed_depth_m)
        for key in ("terminate_on_collision", "hold_when_stopped"):
            if not isinstance(getattr(self, key), bool):
                _fail(key, "true or false", getattr(self, key))
        if not isinstance(self.reward, RewardWeights):
            _fail("reward", f"a mapping of the weights {[f.name for f in fields(RewardWeights)]}", self.reward)
        for key in ("n_auv", "n_sensors"):
            v = getattr(self, key)
            if not (is_int(v) and v >= 1):
                _fail(key, "an integer >= 1", v)
        for key in ("area_m", "rl_dt_s", "physics_dt_s", "episode_s", "buffer_capacity", "collect_radius_m",
                    "packet_mbit", "depth_step_m", "yaw_step_rad", "rpm_per_unit", "start_altitude_m"):
            v = getattr(self, key)
            if not (is_real(v) and v > 0):
                _fail(key, "a finite number > 0", v)
        for key in ("sensor_margin_m", "start_separation_m", "priority_alpha", "collision_m", "proximity_m",
                    "min_altitude_m", "min_depth_m", "positioning_noise_m"):
            v = getattr(self, key)
            if not (is_real(v) and v >= 0):
                _fail(key, "a finite number >= 0", v)
        if not (is_real(self.min_collect_fill) and 0 <= self.min_collect_fill <= 1):
            _fail("min_collect_fill", "a fraction in [0, 1]", self.min_collect_fill)
        lo, hi = self.seabed_depth_m
        if not (0 < lo < hi):
            _fail("seabed_depth_m", "(min, max) with 0 < min < max", self.seabed_depth_m)
        if self.start_altitude_m >= lo:
            _fail("start_altitude_m", f"below the shallowest seabed ({lo} m)", self.start_altitude_m)
        if 2 * self.sensor_margin_m >= self.area_m:
            _fail("sensor_margin_m", f"< area_m / 2 = {self.area_m / 2}", self.sensor_margin_m)
        steps = self.rl_dt_s / self.physics_dt_s
        if abs(steps - round(steps)) > 1e-9:
            _fail("rl_dt_s", f"a whole multiple of physics_dt_s = {self.physics_dt_s}", self.rl_dt_s)
        if abs(self.episode_s / self.rl_dt_s - round(self.episode_s / self.rl_dt_s)) > 1e-9:
            _fail("episode_s", f"a whole multiple of rl_dt_s = {self.rl_dt_s}", self.episode_s)
        if not self.data_rates or min(self.data_rates) <= 0:
            _fail("data_rates", "a non-empty tuple of rates > 0 (units/s)", self.data_rates)
        if not (is_int(self.buffer_init_max) and 0 <= self.buffer_init_max <= self.buffer_capacity):
            _fail("buffer_init_max", f"an integer in [0, buffer_capacity={self.buffer_capacity}]",
                  self.buffer_init_max)
        if self.n_auv > 1 and self.start_separation_m <= self.collision_m:
            _fail("start_separation_m", f"> collision_m = {self.collision_m} (the AUVs would start in collision)",
                  self.start_separation_m)
        if self.n_auv > self.n_sensors:
            _fail("n_auv", f"<= n_sensors ({self.n_sensors}) so every AUV can have its own target", self.n_auv)
        # AUVs start on a line with start_separation_m spacing, 10 m inside the border.
        span = (self.n_auv - 1) * self.start_separation_m
        if span > self.area_m - 20.0:
            _fail("n_auv", f"at most {int((self.area_m - 20.0) // max(self.start_separation_m, 1e-9)) + 1} "
                  f"AUVs fit {self.start_separation_m} m apart in a {self.area_m} m area", self.n_auv)

    @property
    def substeps(self) -> int:
        return int(round(self.rl_dt_s / self.physics_dt_s))

    @property
    def max_steps(self) -> int:
        return int(math.ceil(self.episode_s / self.rl_dt_s))

    @property
    def obs_layout(self) -> dict[str, slice]:
        """Name -> slice of each feature in the per-AUV observation vector (normalised units):
        ``others`` relative positions of the other AUVs / (area, area, max depth); ``target``
        relative target position / same; ``position``; ``current`` (m/s); ``altitude`` /
        start altitude; ``heading_sin``, ``heading_cos``; ``violations`` / 100; ``overflow`` ratio
        of full SN buffers; ``speed`` u / 2.5 m/s; ``hovering`` flag; ``target_fill`` buffer
        ratio; ``depth_ref_err`` (ref - z) / 10 m; ``yaw_ref_err`` wrap(ref - psi) rad; ``rpm_ref``
        / the propeller's rpm_max (1525 rpm for the REMUS 100); ``time`` fraction of the episode."""
        sizes = [("others", 3 * (self.n_auv - 1)), ("target", 3), ("position", 3), ("current", 3),
                 ("altitude", 1), ("heading_sin", 1), ("heading_cos", 1), ("violations", 1), ("overflow", 1),
                 ("speed", 1), ("hovering", 1), ("target_fill", 1), ("depth_ref_err", 1), ("yaw_ref_err", 1),
                 ("rpm_ref", 1), ("time", 1)]
        out, i = {}, 0
        for name, n in sizes:
            out[name] = slice(i, i + n)
            i += n
        return out

    @property
    def obs_dim(self) -> int:
        return self.obs_layout["time"].stop


class DataCollectionEnv(SnapshotMixin, EnvBase):
    """Batched multi-AUV IoUT data-collection env (TorchRL ``EnvBase``).

    Keys (``A = n_auv``): ``("agents", "observation") [E, A, obs_dim]``, ``("agents", "action")
    [E, A, 3]`` in [-1, 1], ``("agents", "reward") [E, A, 1]``, root ``done`` / ``terminated`` /
    ``truncated`` ``[E, 1]``, and the running episode metrics ``("episode", name) [E]`` (final
    when ``done``; see :data:`EPISODE_METRICS`).

    Args:
        config: task configuration.
        sea_state: a :class:`SeaState` or a preset name (``ideal``, ``es``, ``ves``).
        controller: low-level controller: a name or a config mapping with ``name`` (``s_surface``, ``pid``,
            ``smc``) and its gains, e.g. ``{"name": "pid"}``.
        channel: acoustic channel model.
        energy: propulsion energy model.
        vehicle: REMUS 100 parameters.
        batch_size: ``[n_envs]``.
        seed: the run's seed; env ``i`` draws from stream ``(seed, first_env + i)``
            (:func:`~oceandiv.rng.env_seeds`), so runs with different seeds share no episode.
        device: torch device of all state.
        dtype: floating dtype of the simulation.
        autopilot: extra :class:`~oceandiv.control.autopilot.Autopilot` settings (rate limits, pitch gains;
            its ``hold_when_stopped`` is the config's).
        compile_physics: run the step's tensor programs through ``torch.compile``
            (:func:`oceandiv.compiling.compile_step`): the 20 Hz physics with its per-period
            statistics (several periods per graph for small batches, see
            :data:`SMALL_BATCH_VEHICLES`), the action-to-reference update, and the 1 Hz task
            update with the step's random draws.
            Compiles on the first step: 25-40 s per new batch shape on the 2-core CPU, a few
            seconds when inductor's on-disk cache already holds the graphs.
    """

    def __init__(self, config: DataCollectionConfig | None = None, sea_state: SeaState | str = "ideal",
                 controller: str | dict | None = None, channel: AcousticChannel | None = None,
                 energy: PropulsionEnergy | None = None, vehicle: Remus100Params | None = None,
                 batch_size=(1,), seed: int = 0, device=None, dtype: torch.dtype = torch.float32,
                 autopilot: dict | None = None, compile_physics: bool = False, first_env: int = 0):
        device = torch.device(device) if device is not None else torch.device("cpu")
        batch_size = torch.Size([batch_size] if isinstance(batch_size, int) else batch_size)
        if len(batch_size) != 1 or batch_size[0] < 1:
            raise ValueError(f"env.batch_size must be [n_envs] with n_envs >= 1, got {list(batch_size)}")
        super().__init__(device=device, batch_size=batch_size)
        self.cfg = cfg = config or DataCollectionConfig()
        self.sea = get_sea_state(sea_state) if isinstance(sea_state, str) else sea_state
        self.channel = channel or AcousticChannel()
        self.energy_model = energy or PropulsionEnergy()
        self.sim_dtype = dtype
        self.controller_cfg = controller_config(controller)
        E, A = batch_size[0], cfg.n_auv
        self.n_envs, self.n_auv = E, A
        kw = dict(device=device, dtype=dtype)
        self._kw = kw

        if not (is_int(first_env) and first_env >= 0):
            raise ValueError(f"first_env must be an integer >= 0, got {first_env!r}")
        self.first_env = int(first_env)
        # what ranks a near-empty SN below all others: just above the priority score's range
        # (lambda b / capacity <= max rate; alpha d within 3 area + depth, an AUV well outside the
        # area included). Not 1e6: float32 resolves only 0.06 there, a metre and more of distance.
        self._low_penalty = 1.0 + max(cfg.data_rates) + cfg.priority_alpha * 3.0 * (cfg.area_m + cfg.seabed_depth_m[1])
        # the streams an env's first episode draws from, restarted by set_seed
        self._seeded = env_seeds(checked_seed(seed), E, first_env, device)
        self._fresh = torch.ones(E, dtype=torch.bool, device=device)
        self.rng = BatchRNG(self._seeded, device=device)
        # The positioning noise and the sea draw from streams of their own, derived from the task
        # stream's seed: with and without noise, and in every sea state, the same seed gives the same
        # task (seabed, sensor layout, data rates and arrivals, AUV starts).
        self.noise_rng = BatchRNG(_noise_seeds(self.rng.seed), device=device)
        self.ocean_rng = BatchRNG(ocean_stream_seeds(self.rng.seed), device=device)
        self.seabed = Seabed((E,), size_m=(cfg.area_m, cfg.area_m), depth_range_m=cfg.seabed_depth_m,
                             device=device, dtype=dtype)
        self.ocean = Ocean(self.sea, (E,), water_depth_m=sum(cfg.seabed_depth_m) / 2, device=device, dtype=dtype)
        vehicle_model = Remus100(vehicle, dt=cfg.physics_dt_s, device=device, dtype=dtype)
        self._rpm_scale = float(vehicle_model.params.rpm_max)  # the observed rpm reference's scale
        if 4.0 * cfg.rpm_per_unit > vehicle_model.params.rpm_max:
            # the full-throttle action (a2 = 1) would be clipped by the autopilot without a record
            _fail("rpm_per_unit", f"<= rpm_max / 4 = {vehicle_model.params.rpm_max / 4} (a2 = 1 asks for "
                  "4 rpm_per_unit)", cfg.rpm_per_unit)
        ctrl = build_env_controller(self.controller_cfg, cfg.physics_dt_s)
        # the vehicle's limits and the physics step are the env's; the rest may be tuned
        tunable = ("rpm_rate_limit", "pitch_gain", "pitch_rate_gain")
        bad = sorted(set(autopilot or {}) - set(tunable))
        if bad:
            raise ValueError(f"autopilot setting(s) {bad} cannot be set here; allowed: {list(tunable)} "
                             "(fin and rpm limits come from the vehicle, dt from env.physics_dt_s)")
        pilot = Autopilot(ctrl, fin_limit_rad=vehicle_model.params.fin_limit_rad,
                          rpm_limits=(0.0, vehicle_model.params.rpm_max), dt=cfg.physics_dt_s,
                          hold_when_stopped=cfg.hold_when_stopped, **(autopilot or {}))
        self.loop = ClosedLoop(vehicle_model, pilot, self.ocean)
        self._periods_per_call = cfg.substeps
        self._steer_fn, self._advance_fn, self._task_fn = self._steer, self._advance, self._task_update
        if compile_physics:
            periods = SMALL_BATCH_PERIODS if E * A < SMALL_BATCH_VEHICLES else 1
            self._periods_per_call = max(d for d in range(1, periods + 1) if cfg.substeps % d == 0)
            self._steer_fn = compile_step(self._steer, device)
            self._advance_fn = compile_step(self._advance, device)
            self._task_fn = compile_step(self._task_update, device)

        rates = torch.tensor(cfg.data_rates, **kw)
        self._rates = rates
        lam_max = float(rates.max()) * cfg.rl_dt_s
        self._poisson_k = torch.arange(int(math.ceil(lam_max + 10 * math.sqrt(lam_max) + 10)), **kw)
        # Flat (self, other) pair indices i * A + j, j != i, in row-major order: an index_select
        # instead of boolean-mask indexing, whose data-dependent shape would break a compiled graph.
        self._others_index = torch.tensor([i * A + j for i in range(A) for j in range(A) if j != i],
                                          dtype=torch.long, device=device)
        self._eye = torch.eye(A, dtype=torch.bool, device=device)
        self._obs_scale = torch.tensor([cfg.area_m, cfg.area_m, cfg.seabed_depth_m[1]], **kw)
        self._alloc_state()
        self._make_specs()
        # Allocate the controller's internal state now (it is lazy) so snapshots always hold it.
        z = torch.zeros(E, A, **kw)
        self.loop.autopilot(self.vehicles, z, z, z)
        self.loop.autopilot.reset()

    # ------------------------------------------------------------------ specs
    def _make_specs(self):
        E, A, dev = self.n_envs, self.n_auv, self.device
        fdt = self.sim_dtype
        self.observation_spec = Composite(
            agents=Composite(observation=Unbounded((E, A, self.cfg.obs_dim), device=dev, dtype=fdt),
                             shape=(E, A), device=dev),
            episode=Composite({k: Unbounded((E,), device=dev, dtype=fdt) for k in EPISODE_METRICS},
                              shape=(E,), device=dev),
            shape=(E,), device=dev,
        )
        self.action_spec = Composite(
            agents=Composite(action=Bounded(-1.0, 1.0, (E, A, 3), device=dev, dtype=fdt), shape=(E, A), device=dev),
            shape=(E,), device=dev,
        )
        self.reward_spec = Composite(
            agents=Composite(reward=Unbounded((E, A, 1), device=dev, dtype=fdt), shape=(E, A), device=dev),
            shape=(E,), device=dev,
        )
        self.done_spec = done_spec(E, dev)

    # ------------------------------------------------------------------ state
    def _alloc_state(self):
        E, A, N = self.n_envs, self.n_auv, self.cfg.n_sensors
        kw = self._kw
        z = lambda *s: torch.zeros(*s, **kw)  # noqa: E731
        self.vehicles = self.loop.vehicle.initial_state((E, A))
        self.t_s = z(E)
        self.steps = torch.zeros(E, dtype=torch.long, device=self.device)
        self.yaw_ref, self.depth_ref, self.rpm_ref = z(E, A), z(E, A), z(E, A)
        self.sensor_pos = z(E, N, 3)
        self.sensor_rate = z(E, N)
        self.poisson_cdf = z(E, N, len(self._poisson_k))
        self.buffers = z(E, N)
        self.target = torch.zeros(E, A, dtype=torch.long, device=self.device)
        self.target_dist = z(E, A)
        self.hover_left = torch.zeros(E, A, dtype=torch.long, device=self.device)
        self.metrics = {k: z(E) for k in EPISODE_METRICS}
        self.energy_j = z(E, A)
        self.violations = z(E, A)
        self.tracking = TrackingStats()
        # Allocate the accumulators now so that snapshots taken before the first step hold them.
        self.tracking.update(z(E, A), z(E, A), z(E, A, 2))
        self.tracking.reset()
        self.sat_count = z(E)
        self.close_pairs = torch.zeros(E, A, A, dtype=torch.bool, device=self.device)

    #: attributes of the env itself that make up its dynamic state (see :meth:`snapshot`).
    _STATE_ATTRS = ("t_s", "steps", "yaw_ref", "depth_ref", "rpm_ref", "sensor_pos", "sensor_rate", "poisson_cdf",
                    "buffers", "target", "target_dist", "hover_left", "energy_j", "violations", "sat_count",
                    "close_pairs")

    # Per-env state tensors of the components, named explicitly: constants (gains, spectra
    # tables) are not state and must not be tiled by repeat_snapshot. tests/test_data_collection.py
    # checks that a restored env (with positioning noise) continues exactly, which catches a
    # missing entry.
    _COMPONENT_STATE = {
        "rng": ("seed", "counter"),
        "noise_rng": ("seed", "counter"),
        "ocean_rng": ("seed", "counter"),
        "seabed": ("_kx", "_ky", "_phase", "_amp", "_offset"),
        "current": ("_state", "velocity_n"),
        "waves": ("_omega", "_k", "_theta", "_amp", "_phase", "_depth"),
        "autopilot": ("_rpm",),
        "controller": ("_du", "_integral"),
        "tracking": ("_n", "_sum_abs", "_sum_sq", "_n_moving", "_sum_abs_moving", "_sum_sq_moving", "_tv", "_prev"),
    }
    _DERIVED_STREAMS = {"noise_rng": _noise_seeds, "ocean_rng": ocean_stream_seeds}

    def _components(self):
        return {"rng": self.rng, "noise_rng": self.noise_rng, "ocean_rng": self.ocean_rng, "seabed": self.seabed,
                "current": self.ocean.current, "waves": self.ocean.waves, "autopilot": self.loop.autopilot,
                "controller": self.loop.autopilot.controller, "tracking": self.tracking}

    def _snapshot_extra(self) -> dict:
        return {"metrics": dict(self.metrics)}

    def _restore_extra(self, snap: TensorDictBase) -> None:
        self._fresh = torch.zeros_like(self._fresh)  # a snapshot is of running episodes
        m = snap["metrics"]
        # snapshots from before a metric existed start it at zero
        self.metrics = {k: m[k] if k in m.keys() else torch.zeros_like(m["ssn"]) for k in EPISODE_METRICS}

    # ------------------------------------------------------------------ seeding
    def _set_seed(self, seed: int | None) -> None:
        """Seed every env with ``seed`` (an integer): each env's next reset, whichever ``_reset`` mask
        it comes with, is the first episode of a fresh env built with that seed. Envs that do not reset
        at once run their episodes on with their streams as they were (restarting them now would make
        the rest of the episode draw the numbers its successor's first episode draws again)."""
        self._seeded = env_seeds(checked_seed(seed), self.n_envs, self.first_env, self.device)
        self._fresh = torch.ones_like(self._fresh)

    def _start_streams(self, m: torch.Tensor) -> None:
        """Streams of the envs ``m`` that start an episode: an env fresh from construction or
        :meth:`_set_seed` starts its seeded stream, any other the next one of its sequence."""
        self.rng.reseed(mask=m & ~self._fresh)
        self.rng.reseed(self._seeded, mask=m & self._fresh)
        self._reseed_derived(m)
        self._fresh = self._fresh & ~m

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        E, A, N, cfg = self.n_envs, self.n_auv, self.cfg.n_sensors, self.cfg
        mask = reset_mask(tensordict, E, self._started, "DataCollectionEnv")
        if mask is not None:
            # Envs that do not reset keep their streams as they were: a batch then draws what its
            # envs would draw one by one, whenever the others reset
            streams = self._streams()
            kept = {name: r.counter for name, r in streams.items()}
            if not mask.any():
                obs = self._observe()
                for name, r in streams.items():
                    r.counter = kept[name]
                return obs
        m = torch.ones(E, dtype=torch.bool, device=self.device) if mask is None else mask
        self._start_streams(m)
        self._started = True
        dt = self.sim_dtype
        rng = self.rng

        self.seabed.reset(rng, m)
        self.ocean.reset(self.ocean_rng, m, water_depth_m=self.seabed.mean_depth)
        # Sensor nodes on the seabed
        u = rng.uniform(N, 3, dtype=dt)
        lo, span = cfg.sensor_margin_m, cfg.area_m - 2 * cfg.sensor_margin_m
        sx, sy = lo + span * u[..., 0], lo + span * u[..., 1]
        spos = torch.stack((sx, sy, self.seabed.depth(sx, sy)), -1)
        rate = self._rates[(u[..., 2] * len(self._rates)).long().clamp_max(len(self._rates) - 1)]
        buf = torch.floor(rng.uniform(N, dtype=dt) * (cfg.buffer_init_max + 1))
        self.sensor_pos = torch.where(m[:, None, None], spos, self.sensor_pos)
        self.sensor_rate = torch.where(m[:, None], rate, self.sensor_rate)
        self.buffers = torch.where(m[:, None], buf, self.buffers)
        lam = (self.sensor_rate * cfg.rl_dt_s).unsqueeze(-1)
        k = self._poisson_k
        logpmf = k * torch.log(lam) - lam - torch.lgamma(k + 1)
        self.poisson_cdf = torch.cumsum(torch.exp(logpmf), -1)

        # AUVs on a line, start_separation_m apart, start_altitude_m above the seabed
        u = rng.uniform(4, dtype=dt)
        ang = 2 * math.pi * u[:, 0]
        span_line = (A - 1) * cfg.start_separation_m
        d = torch.stack((ang.cos(), ang.sin()), -1)
        room = cfg.area_m - 20.0 - span_line * d.abs()  # [E, 2]
        start = 10.0 + room * u[:, 1:3] + span_line * torch.relu(-d)
        offs = torch.arange(A, device=self.device, dtype=dt) * cfg.start_separation_m
        xy = start[:, None, :] + offs[None, :, None] * d[:, None, :]
        z = self.seabed.depth(xy[..., 0], xy[..., 1]) - cfg.start_altitude_m
        heading = wrap_angle(2 * math.pi * u[:, 3:4] + 0 * offs)
        eta = torch.cat((xy, z.unsqueeze(-1), torch.zeros(E, A, 2, device=self.device, dtype=dt),
                         heading.unsqueeze(-1)), -1)
        fresh = self.loop.vehicle.initial_state((E, A))
        fresh.eta = eta
        self.vehicles = self.vehicles.where(m[:, None], fresh)
        mid_rpm = 3.0 * cfg.rpm_per_unit
        mA = m[:, None]
        self.yaw_ref = torch.where(mA, heading, self.yaw_ref)
        self.depth_ref = torch.where(mA, z, self.depth_ref)
        self.rpm_ref = torch.where(mA, torch.full_like(z, mid_rpm), self.rpm_ref)
        self.loop.autopilot.reset(mA.expand(E, A).clone())

        zero = lambda x: torch.where(m.reshape(-1, *[1] * (x.dim() - 1)), torch.zeros_like(x), x)  # noqa: E731
        self.t_s, self.steps = zero(self.t_s), zero(self.steps)
        self.hover_left, self.energy_j, self.violations = zero(self.hover_left), zero(self.energy_j), zero(self.violations)
        self.sat_count = zero(self.sat_count)
        self.tracking.reset(mA.expand(E, A))
        self.close_pairs = zero(self.close_pairs)
        self.metrics = {k: zero(v) for k, v in self.metrics.items()}
        # Targets: all AUVs of reset envs choose afresh
        self.target = torch.where(mA, torch.full_like(self.target, -1), self.target)
        self._assign_targets(mA.expand(E, A))
        self.target_dist = self._target_distance()
        obs = self._observe()
        if mask is not None:
            for name, r in streams.items():
                r.counter = torch.where(mask, r.counter, kept[name])
        return obs

    _started = False

    # ------------------------------------------------------------------ task mechanics
    def _target_distance(self) -> torch.Tensor:
        tgt = self.sensor_pos.gather(1, self.target.clamp_min(0).unsqueeze(-1).expand(-1, -1, 3))
        return (self.vehicles.eta[..., :3] - tgt).norm(dim=-1)

    def _assign_targets(self, need: torch.Tensor) -> None:
        """Give each AUV in ``need [E, A]`` the free SN of highest priority.

        Conflicts (two AUVs wanting one SN) are settled greedily, best score first: at most
        ``n_auv`` rounds, each batched over all envs and AUVs. Eager, the rounds stop as soon as
        nobody needs a target (on most steps nobody does); compiled, all rounds always run (they
        are no-ops then) so that the graph has no data-dependent branch.
        """
        eager = not torch.compiler.is_compiling()
        if eager and not bool(need.any()):
            return
        cfg = self.cfg
        pos = self.vehicles.eta[..., :3]
        dist = torch.cdist(pos, self.sensor_pos)  # [E, A, N]
        score = (self.sensor_rate * self.buffers / cfg.buffer_capacity).unsqueeze(1) - cfg.priority_alpha * dist
        # SNs with less than min_collect_fill rank below all others: an AUV that just emptied an SN
        # does not pick it again straight away (which would farm SSN/SDR from near-empty buffers).
        low = (self.buffers < cfg.min_collect_fill * cfg.buffer_capacity).unsqueeze(1)
        score = score - low.to(score.dtype) * self._low_penalty
        N = cfg.n_sensors
        taken = torch.zeros(self.n_envs, N + 1, dtype=torch.bool, device=self.device)
        keep = ~need & (self.target >= 0)
        taken.scatter_(1, torch.where(keep, self.target, N), True)
        taken = taken[:, :N]
        need = need.clone()
        neg_inf = torch.finfo(score.dtype).min
        for _ in range(self.n_auv):
            s = score.masked_fill(taken.unsqueeze(1), neg_inf)
            best, idx = s.max(-1)  # [E, A]
            best = best.masked_fill(~need, neg_inf)
            winner = best.argmax(-1, keepdim=True)  # one AUV per env per round
            won = torch.zeros_like(need).scatter_(1, winner, True) & need
            self.target = torch.where(won, idx, self.target)
            taken = taken | (torch.zeros_like(taken).scatter_(1, idx.gather(1, winner), True)
                             & won.any(-1, keepdim=True))
            need = need & ~won
            if eager and not bool(need.any()):
                break

    def _observe(self) -> TensorDictBase:
        """Observation and running episode metrics of the current state, as the env's output TensorDict."""
        return self._output(*self._features(self._position_noise()))

    def _position_noise(self) -> torch.Tensor | None:
        """Positioning noise ``[E, A, 3]`` (m) for the next observation, None without noise."""
        if self.cfg.positioning_noise_m > 0:
            return self.cfg.positioning_noise_m * self.noise_rng.normal(self.n_auv, 3, dtype=self.sim_dtype)
        return None

    def _output(self, feats: torch.Tensor, metrics: dict, reward: torch.Tensor | None = None,
                **flags: torch.Tensor) -> TensorDictBase:
        """The env's output TensorDict; ``flags`` are root entries (``done`` etc.)."""
        E, A, dev = self.n_envs, self.n_auv, self.device
        agents = {"observation": feats} if reward is None else {"observation": feats, "reward": reward}
        # Every level gets the device: a device-less sub-TensorDict would be re-validated and
        # moved by its parent, which costs ~3x the construction itself.
        return TensorDict({"agents": TensorDict(agents, batch_size=[E, A], device=dev),
                           "episode": TensorDict(metrics, batch_size=[E], device=dev), **flags},
                          batch_size=[E], device=dev)

    def _features(self, noise: torch.Tensor | None) -> tuple[torch.Tensor, dict]:
        """Per-AUV observation vectors ``[E, A, obs_dim]`` (layout: ``cfg.obs_layout``) and the
        running episode metrics, with ``noise`` (m) added to the observed positions."""
        cfg, E, A = self.cfg, self.n_envs, self.n_auv
        eta, nu = self.vehicles.eta, self.vehicles.nu
        pos = eta[..., :3] if noise is None else eta[..., :3] + noise
        scale = self._obs_scale
        rel = (pos.unsqueeze(1) - pos.unsqueeze(2)) / scale  # [E, A(self), A(other), 3]
        others = rel.flatten(1, 2).index_select(1, self._others_index).reshape(E, A, 3 * (A - 1))
        tgt = self.sensor_pos.gather(1, self.target.clamp_min(0).unsqueeze(-1).expand(-1, -1, 3))
        tgt_rel = (tgt - pos) / scale
        current = self.ocean.current.velocity_n.unsqueeze(1).expand(E, A, 3)
        altitude = self.seabed.depth(eta[..., 0], eta[..., 1]) - eta[..., 2]
        heading = eta[..., 5]
        fill = self.buffers.gather(1, self.target.clamp_min(0)) / cfg.buffer_capacity
        overflow_ratio = (self.buffers >= cfg.buffer_capacity).to(self.sim_dtype).mean(-1, keepdim=True)
        feats = torch.cat((
            others, tgt_rel, pos / scale, current,
            (altitude / cfg.start_altitude_m).unsqueeze(-1),
            heading.sin().unsqueeze(-1), heading.cos().unsqueeze(-1),
            (self.violations / 100.0).unsqueeze(-1), overflow_ratio.unsqueeze(1).expand(E, A, 1),
            (nu[..., 0] / 2.5).unsqueeze(-1), (self.hover_left > 0).to(self.sim_dtype).unsqueeze(-1),
            fill.unsqueeze(-1), (self.depth_ref - eta[..., 2]).unsqueeze(-1) / 10.0,
            wrap_angle(self.yaw_ref - heading).unsqueeze(-1), (self.rpm_ref / self._rpm_scale).unsqueeze(-1),
            (self.steps.to(self.sim_dtype) / cfg.max_steps).reshape(E, 1, 1).expand(E, A, 1),
        ), -1)
        return feats, self._finalise_metrics()

    def _finalise_metrics(self) -> dict:
        m = dict(self.metrics)
        dur = self.t_s.clamp_min(1e-9)
        m["energy_j"] = self.energy_j.sum(-1)
        m["ec_w"] = torch.where(self.t_s > 0, m["energy_j"] / dur, torch.zeros_like(dur))
        tr = self.tracking.compute()
        steps = tr["steps"][:, 0]
        # the fleet mean over the AUVs with steps (under way only: those that have moved; a hovering
        # AUV has no fin authority), 0 before any
        for suffix in ("", "_moving"):
            counted = tr["steps" + suffix] > 0
            n = counted.sum(-1).clamp_min(1)
            for name in ("yaw_mean", "yaw_std", "depth_mean", "depth_std"):
                v = tr[name + suffix]
                m[name.replace("_", "_err_") + suffix] = torch.where(counted, v, torch.zeros_like(v)).sum(-1) / n
        m["fin_tv"] = (tr["rudder_tv"] + tr["stern_tv"]).sum(-1)
        m["fin_saturation_frac"] = self.sat_count / (2 * self.n_auv * steps).clamp_min(1.0)
        return m

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        cfg = self.cfg
        action = self._checked_action(step_action(tensordict, ("agents", "action")))
        hovering = self._steer_fn(action)

        state, t, sat_count = self.vehicles, self.t_s, self.sat_count
        speed_sum = torch.zeros_like(self.yaw_ref)
        moving = ~hovering
        for _ in range(cfg.substeps // self._periods_per_call):
            state, t, sat_count, speed_sum = self._advance_fn(state, t, self.yaw_ref, self.depth_ref, self.rpm_ref,
                                                              moving, sat_count, speed_sum)
        self.vehicles, self.t_s, self.sat_count = state, t, sat_count

        feats, metrics, reward, flags = self._task_fn(hovering, speed_sum)
        return self._output(feats, metrics, reward, **flags)

    def _checked_action(self, action: torch.Tensor) -> torch.Tensor:
        """The action in the simulation dtype; ValueError on a wrong shape, NaN or Inf (clipping comes later)."""
        E, A = self.n_envs, self.n_auv
        if action.shape != (E, A, 3):
            raise ValueError(f"('agents', 'action') must have shape [{E}, {A}, 3], got {list(action.shape)}")
        if not bool(torch.isfinite(action).all()):
            raise ValueError("('agents', 'action') contains NaN or Inf; allowed values are finite numbers (clipped "
                             "to [-1, 1], counted in ('episode', 'actions_clipped'))")
        return action.to(self.sim_dtype)

    def _steer(self, action: torch.Tensor) -> torch.Tensor:
        """New depth, yaw and rpm references from the (clipped) action; hovering AUVs keep their
        references at 0 rpm.

        Returns the AUVs hovering (collecting) at the start of the step ``[E, A]``."""
        cfg = self.cfg
        hovering = self.hover_left > 0
        clipped = action.clamp(-1.0, 1.0)
        moving = ~hovering
        # a hovering AUV's action is not applied at all (its references hold): only clipping that
        # changed an applied action is counted
        self.metrics["actions_clipped"] = (self.metrics["actions_clipped"]
                                           + ((clipped != action) & moving.unsqueeze(-1)).sum((-1, -2)))
        asked = self.depth_ref + cfg.depth_step_m * clipped[..., 0]
        held = asked.clamp(cfg.min_depth_m * 0.5, cfg.seabed_depth_m[1])
        self.metrics["depth_ref_limited"] = self.metrics["depth_ref_limited"] + (moving & (held != asked)).sum(-1)
        self.depth_ref = torch.where(moving, held, self.depth_ref)
        self.yaw_ref = torch.where(moving, wrap_angle(self.yaw_ref + cfg.yaw_step_rad * clipped[..., 1]), self.yaw_ref)
        self.rpm_ref = torch.where(moving, (clipped[..., 2] + 3.0) * cfg.rpm_per_unit, torch.zeros_like(self.rpm_ref))
        return hovering

    def _advance(self, state: VehicleState, t: torch.Tensor, yaw_ref: torch.Tensor, depth_ref: torch.Tensor,
                 rpm_ref: torch.Tensor, moving: torch.Tensor, sat_count: torch.Tensor, speed_sum: torch.Tensor):
        """``self._periods_per_call`` control periods at fixed references, with their statistics.

        Updates the tracking statistics (``moving [E, A]``: the AUVs under way, not hovering) and returns (state, time ``[E]``, fin saturation count
        ``[E]``, sum of the speeds through the water ``[E, A]``). One function so that, compiled, the
        bookkeeping fuses with the physics instead of costing ~20 eager ops per period.
        """
        dt = self.cfg.physics_dt_s
        for _ in range(self._periods_per_call):
            state, cmd, saturated, speed = self.loop.substep(state, t, yaw_ref, depth_ref, rpm_ref)
            t = t + dt
            fins = cmd[..., :2]
            # contiguous: the tracker keeps this as its previous command, and a strided view would
            # flip that tensor's strides between steps and resets, recompiling the graph
            self.tracking.update(wrap_angle(yaw_ref - state.eta[..., 5]), depth_ref - state.eta[..., 2],
                                 fins.contiguous(), moving)
            sat_count = sat_count + saturated[..., :2].sum((-1, -2))
            speed_sum = speed_sum + speed
        return state, t, sat_count, speed_sum

    def _task_update(self, hovering: torch.Tensor, speed_sum: torch.Tensor):
        """The 1 Hz task mechanics after the physics of a step: the step's random draws (current,
        Poisson data arrivals, positioning noise, in this order), energy, SN data, collection,
        targets, safety and reward.

        Args:
            hovering: AUVs that were collecting at the start of the step ``[E, A]``.
            speed_sum: sum of the per-period speeds through the water ``[E, A]`` (m/s).

        Returns (observation, metrics, reward ``[E, A, 1]``, the ``terminated`` / ``truncated`` /
        ``done`` flags ``[E, 1]``).
        """
        cfg = self.cfg
        self.ocean.step(cfg.rl_dt_s, self.ocean_rng)
        arrival_u = self.rng.uniform(cfg.n_sensors, dtype=self.sim_dtype)
        noise = self._position_noise()
        moving = ~hovering
        self.steps = self.steps + 1
        # The clock from the step count: 20,000 float32 additions of 0.05 s lag 0.17 s by 1000 s.
        self.t_s = self.steps.to(self.sim_dtype) * cfg.rl_dt_s

        # Energy over the step
        power = self.energy_model.power_w(speed_sum / cfg.substeps, hovering)
        self.energy_j = self.energy_j + power * cfg.rl_dt_s

        # Sensor data: Poisson arrivals (inverse CDF), capped buffers
        arrivals = (arrival_u.unsqueeze(-1) > self.poisson_cdf).sum(-1).to(self.sim_dtype)
        newbuf = self.buffers + arrivals
        full_now = newbuf >= cfg.buffer_capacity
        was_full = self.buffers >= cfg.buffer_capacity
        self.metrics["overflows"] = self.metrics["overflows"] + (full_now & ~was_full).sum(-1)
        self.buffers = newbuf.clamp_max(cfg.buffer_capacity)

        # Collection
        self.hover_left = (self.hover_left - 1).clamp_min(0)
        dist = self._target_distance()
        fill = self.buffers.gather(1, self.target)
        start = moving & (dist < cfg.collect_radius_m) & (fill >= cfg.min_collect_fill * cfg.buffer_capacity)
        rate_bps = self.channel.rate_bps(dist)
        bits = cfg.packet_mbit * 1e6 * fill / cfg.buffer_capacity
        steps_needed = torch.ceil(bits / rate_bps.clamp_min(1e-9) / cfg.rl_dt_s).long().clamp_min(1)
        self.hover_left = torch.where(start, steps_needed, self.hover_left)
        startf = start.to(self.sim_dtype)
        self.metrics["ssn"] = self.metrics["ssn"] + startf.sum(-1)
        self.metrics["sdr_mbps"] = self.metrics["sdr_mbps"] + (startf * rate_bps / 1e6).sum(-1)
        self.metrics["data_mbit"] = self.metrics["data_mbit"] + (startf * bits / 1e6).sum(-1)
        emptied = torch.zeros_like(self.buffers).scatter_add_(1, self.target, startf) > 0
        self.buffers = self.buffers.masked_fill(emptied, 0.0)
        # A new target once the hover is over (AUVs that just started collecting keep theirs)
        finished = hovering & (self.hover_left == 0)
        self._assign_targets(finished)
        new_dist = self._target_distance()
        approach = torch.where(moving & ~start, self.target_dist - dist, torch.zeros_like(dist))
        self.target_dist = new_dist

        # Safety: border, seabed, surface, AUV-AUV
        eta = self.vehicles.eta
        x, y, z = eta[..., 0], eta[..., 1], eta[..., 2]
        outside = (x < 0) | (x > cfg.area_m) | (y < 0) | (y > cfg.area_m)
        altitude = self.seabed.depth(x, y) - z
        seabed_v = altitude < cfg.min_altitude_m
        surface_v = z < cfg.min_depth_m
        self.metrics["border_violations"] = self.metrics["border_violations"] + outside.sum(-1)
        self.metrics["seabed_violations"] = self.metrics["seabed_violations"] + seabed_v.sum(-1)
        self.metrics["surface_violations"] = self.metrics["surface_violations"] + surface_v.sum(-1)
        self.violations = self.violations + (outside | seabed_v | surface_v).to(self.sim_dtype)
        pos = eta[..., :3]
        pair = (pos.unsqueeze(1) - pos.unsqueeze(2)).norm(dim=-1)
        close = (pair < cfg.collision_m) & ~self._eye
        new_coll = close & ~self.close_pairs
        self.metrics["collisions"] = self.metrics["collisions"] + new_coll.triu(1).sum((-1, -2))
        self.close_pairs = close
        prox = torch.relu(1.0 - pair / max(cfg.proximity_m, 1e-9)).masked_fill(self._eye, 0.0).sum(-1)

        w = cfg.reward
        reward = (w.approach * approach + w.collect * startf - w.energy * power * cfg.rl_dt_s / 1000.0
                  - w.proximity * prox - w.border * outside.to(self.sim_dtype)
                  - w.clearance * (seabed_v | surface_v).to(self.sim_dtype))

        truncated = (self.steps >= cfg.max_steps).unsqueeze(-1)
        terminated = (close.any(-1).any(-1, keepdim=True) if cfg.terminate_on_collision
                      else torch.zeros_like(truncated))
        feats, metrics = self._features(noise)
        flags = {"terminated": terminated, "truncated": truncated, "done": terminated | truncated}
        return feats, metrics, reward.unsqueeze(-1), flags


def repeat_snapshot(snap: TensorDictBase, k: int, index: int = 0) -> TensorDictBase:
    """Tile env ``index`` of a snapshot ``k`` times, for an env with ``batch_size=[k]``."""
    one = snap[index:index + 1]
    return one.expand(k).clone()


def config_from_dict(d: dict | None) -> DataCollectionConfig:
    """Build a validated :class:`DataCollectionConfig` from a plain mapping (e.g. Hydra's ``env``).

    Unknown keys raise a ValueError listing the allowed ones; a whole float for an integer key
    (``env.n_auv=2.0``) is taken as that integer, as for the other config groups."""
    d = whole_floats_as_ints(DataCollectionConfig, dict(d or {}))
    allowed = {f.name for f in fields(DataCollectionConfig)}
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ValueError(f"unknown env config key(s) {unknown}; allowed: {sorted(allowed)}")
    return DataCollectionConfig(**d)
