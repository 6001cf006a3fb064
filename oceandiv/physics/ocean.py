"""Sea states, Gauss-Markov ocean current and JONSWAP linear wave field, batched over environments.

This is the disturbance ``d(s)`` of the paper's control-affine MDP. Everything lives in the NED
frame: x north, y east, z down (depth positive); directions are measured from north towards east
and name where the water or the waves *go to*.

- :class:`SeaState` and the presets :data:`SEA_STATES` (``ideal``, ``es``, ``ves``) hold the
  configuration; the wave heights follow the WMO sea-state code (WMO-No. 306, Manual on Codes,
  code table 3700 "State of the sea").
- :func:`jonswap_spectrum` and :func:`wave_number` are the closed forms the wave field uses.
- :class:`WaveField` superposes linear (Airy) wave components with random phases and evaluates
  their orbital velocity and acceleration only at the given vehicle positions.
- :class:`GaussMarkovCurrent` is the slowly varying mean current (Fossen 2011, ch. 8).
- :class:`Ocean` owns one of each and returns the total water velocity and acceleration.

Randomness comes only from :class:`oceandiv.rng.BatchRNG` (per-env streams), so a batch of E envs
reproduces E single envs with the same seeds. An ``ideal`` sea draws nothing from the stream. The
envs give the ocean a stream of its own (:func:`ocean_stream_seeds` of their task streams' seeds),
so that a seed draws the same task (layouts, starts, targets) in every sea state.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import torch

from oceandiv.checks import is_real
from oceandiv.rng import BatchRNG, derive_seeds

__all__ = [
    "SeaState",
    "SEA_STATES",
    "get_sea_state",
    "jonswap_spectrum",
    "wave_number",
    "WaveField",
    "GaussMarkovCurrent",
    "Ocean",
    "ocean_stream_seeds",
]

_OCEAN_SALT = 0xBB67AE8584CAA73B  # SHA-512's second initial hash word (sqrt(3)'s fraction, truncated)


def ocean_stream_seeds(task_seeds: torch.Tensor) -> torch.Tensor:
    """Seeds (int64 ``[*E]``) of the sea's streams (current, wave phases) of envs whose task streams
    have seeds ``task_seeds``: a family of its own (:func:`oceandiv.rng.derive_seeds`)."""
    return derive_seeds(task_seeds, _OCEAN_SALT)

GRAVITY = 9.81  # m/s^2


def _batch_shape(batch_shape: Sequence[int] | int) -> torch.Size:
    if isinstance(batch_shape, int):
        batch_shape = (batch_shape,)
    shape = torch.Size(batch_shape)
    if any(n < 0 for n in shape):
        raise ValueError(f"batch_shape must contain non-negative sizes, got {tuple(batch_shape)}")
    return shape


def _per_env(value: float | torch.Tensor, name: str, shape: torch.Size, device,
             dtype: torch.dtype) -> torch.Tensor:
    """A positive, finite per-env quantity broadcast to ``shape`` (flattened to ``[E]``)."""
    t = torch.as_tensor(value, dtype=dtype, device=device)
    try:
        t = t.expand(shape)
    except RuntimeError:
        raise ValueError(f"{name} must be a float or a tensor broadcastable to {tuple(shape)}, "
                         f"got shape {tuple(t.shape)}") from None
    if not bool(torch.isfinite(t).all()) or not bool((t > 0).all()):
        raise ValueError(f"{name} must be finite and > 0, got {t.flatten()[:8].tolist()}")
    return t.reshape(-1).clone()


def _mask(mask: torch.Tensor | None, shape: torch.Size, device) -> torch.Tensor | None:
    """Validate a reset mask ``[*E]`` and flatten it to ``[E]`` (None means all envs)."""
    if mask is None:
        return None
    mask = torch.as_tensor(mask, device=device)
    if mask.dtype != torch.bool or mask.shape != shape:
        raise ValueError(f"mask must be a bool tensor of shape {tuple(shape)}, "
                         f"got {mask.dtype} {tuple(mask.shape)}")
    return mask.reshape(-1)


def _wrap(a: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to (-pi, pi]."""
    return a + 2.0 * math.pi * torch.floor((math.pi - a) / (2.0 * math.pi))


def _check_rng(rng: BatchRNG, shape: torch.Size) -> None:
    if rng.batch_shape != shape:
        raise ValueError(f"rng.batch_shape must equal the ocean batch_shape {tuple(shape)}, "
                         f"got {tuple(rng.batch_shape)}")


# --------------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SeaState:
    """Waves and current of one sea condition (validated on construction).

    Waves (JONSWAP, Hasselmann et al. 1973, with cos^2s directional spreading):

    Args:
        name: label, e.g. ``"es"``.
        hs_m: significant wave height Hs = Hm0 = 4 sqrt(m0) (m), >= 0; 0 means no waves.
        tp_s: peak period Tp (s), > 0 when ``hs_m > 0``.
        gamma: JONSWAP peak-enhancement factor in [1, 10] (3.3 is the JONSWAP mean).
        wave_direction_rad: mean direction the waves travel towards, from north towards east.
        spreading_s: exponent s of the cos^(2s) spreading around the mean direction (> 0;
            ``math.inf`` gives long-crested waves all travelling along the mean direction).
        n_components: number of superposed wave components (int >= 1).
        omega_min_factor, omega_max_factor: frequency band [min, max] x omega_p sampled by the
            components, 0 < min < max. The default 0.5..3 holds about 99 % of the JONSWAP energy.

    Current (first-order Gauss-Markov processes, Fossen 2011, Handbook of Marine Craft
    Hydrodynamics and Motion Control, ch. 8; Fossen 2021, §10.3):

    Args:
        current_mean_mps: mean horizontal current speed V_mean (m/s), >= 0.
        current_std_mps: stationary standard deviation of the speed (m/s), >= 0.
        current_max_mps: speed saturation, >= ``current_mean_mps``; the speed stays in [0, max].
        current_mu: inverse time constant mu (1/s) of all current processes, > 0.
        current_direction_rad: mean direction the current flows towards, from north towards east.
        current_direction_std_rad: stationary standard deviation of the slowly wandering direction
            (rad), >= 0.
        current_vertical_max_mps: bound of the small vertical component (m/s), >= 0; its
            stationary standard deviation is half of it.
    """

    name: str
    hs_m: float
    tp_s: float
    gamma: float = 3.3
    wave_direction_rad: float = 0.0
    spreading_s: float = 1.0
    n_components: int = 32
    omega_min_factor: float = 0.5
    omega_max_factor: float = 3.0
    current_mean_mps: float = 0.0
    current_std_mps: float = 0.0
    current_max_mps: float = 0.0
    current_mu: float = 0.01
    current_direction_rad: float = 0.0
    current_direction_std_rad: float = 0.0
    current_vertical_max_mps: float = 0.0

    def __post_init__(self) -> None:
        def fail(key: str, rule: str) -> None:
            raise ValueError(f"sea_state.{key} must be {rule}, got {getattr(self, key)!r}")

        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "name":
                if not isinstance(v, str):
                    fail("name", "a string")
            elif f.name == "n_components":
                if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                    fail("n_components", "an int >= 1")
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
                fail(f.name, "a number")
            elif math.isinf(v) and f.name != "spreading_s":
                fail(f.name, "finite")
        for key in ("hs_m", "tp_s", "current_mean_mps", "current_std_mps",
                    "current_direction_std_rad", "current_vertical_max_mps"):
            if getattr(self, key) < 0:
                fail(key, ">= 0")
        if self.hs_m > 0 and self.tp_s <= 0:
            fail("tp_s", "> 0 when sea_state.hs_m > 0")
        if not 1.0 <= self.gamma <= 10.0:
            fail("gamma", "in [1, 10]")
        if self.spreading_s <= 0:
            fail("spreading_s", "> 0 (math.inf for long-crested waves)")
        if self.omega_min_factor <= 0:
            fail("omega_min_factor", "> 0")
        if self.omega_max_factor <= self.omega_min_factor:
            fail("omega_max_factor", f"> sea_state.omega_min_factor ({self.omega_min_factor})")
        if self.current_max_mps < self.current_mean_mps:
            fail("current_max_mps", f">= sea_state.current_mean_mps ({self.current_mean_mps})")
        if self.current_mu <= 0:
            fail("current_mu", "> 0")

    @property
    def has_waves(self) -> bool:
        return self.hs_m > 0

    @property
    def has_current(self) -> bool:
        return (self.current_mean_mps > 0 or self.current_std_mps > 0
                or self.current_vertical_max_mps > 0)


SEA_STATES: dict[str, SeaState] = {
    # Still water: no current, no waves (the paper's "ideal" environment).
    "ideal": SeaState(name="ideal", hs_m=0.0, tp_s=0.0),
    # "Extreme sea": WMO sea state 7 "high" (Hs 6-9 m, WMO-No. 306 code table 3700).
    "es": SeaState(
        name="es", hs_m=7.5, tp_s=12.0, gamma=3.3, wave_direction_rad=0.0, spreading_s=1.0,
        current_mean_mps=0.3, current_std_mps=0.1, current_max_mps=0.6, current_mu=0.01,
        current_direction_rad=math.pi / 4, current_direction_std_rad=0.2,
        current_vertical_max_mps=0.03),
    # "Very extreme sea": WMO sea state 8 "very high" (Hs 9-14 m, WMO-No. 306 code table 3700).
    "ves": SeaState(
        name="ves", hs_m=11.5, tp_s=15.0, gamma=3.3, wave_direction_rad=0.0, spreading_s=1.0,
        current_mean_mps=0.6, current_std_mps=0.2, current_max_mps=1.2, current_mu=0.01,
        current_direction_rad=math.pi / 4, current_direction_std_rad=0.3,
        current_vertical_max_mps=0.06),
}
"""Preset sea states. The paper names ES and VES without numbers; these are ours (docs/DESIGN.md §4.2):
wave heights inside the WMO sea-state code bands (WMO-No. 306, Manual on Codes, code table 3700:
7 "high" 6-9 m, 8 "very high" 9-14 m), peak periods typical of such storm seas, and mean currents
of 0.3 and 0.6 m/s."""


def get_sea_state(name: str) -> SeaState:
    """The preset :class:`SeaState` called ``name`` (one of :data:`SEA_STATES`)."""
    try:
        return SEA_STATES[name]
    except KeyError:
        raise ValueError(f"sea_state must be one of {list(SEA_STATES)}, got {name!r}") from None


# --------------------------------------------------------------------------------------------------
# Closed forms
# --------------------------------------------------------------------------------------------------


def jonswap_spectrum(omega: torch.Tensor, hs_m: float, tp_s: float,
                     gamma: float = 3.3) -> torch.Tensor:
    """JONSWAP wave-elevation spectrum S(omega) in m^2 s / rad.

    S(omega) = beta_J Hs^2 omega_p^4 omega^-5 exp(-1.25 (omega_p/omega)^4) gamma^r,
    r = exp(-(omega - omega_p)^2 / (2 sigma^2 omega_p^2)), sigma = 0.07 for omega <= omega_p and
    0.09 above, omega_p = 2 pi / Tp (Hasselmann et al. 1973). The normalisation is Goda's closed
    form (Goda 1988, "Statistical variability of sea state parameters as a function of wave spectrum",
    Coastal Eng. in Japan 31(1); Goda 2000, Random Seas and Design of Maritime Structures, ch. 2)
    beta_J = 0.0624 / (0.230 + 0.0336 gamma - 0.185 / (1.9 + gamma)), which makes
    integral S d omega = Hs^2 / 16 (Hs = Hm0) within 0.5 % for 1 <= gamma <= 10. Goda's extra
    factor (1.094 - 0.01915 ln gamma) converts to the zero-crossing height H_1/3 (6-9 % more
    energy) and is deliberately left out: here Hs is the spectral height Hm0.

    Args:
        omega: angular frequencies (rad/s), > 0, any shape; the result follows its dtype/device.
        hs_m: significant wave height Hm0 (m).
        tp_s: peak period (s), > 0.
        gamma: peak-enhancement factor (>= 1).
    """
    omega_p = 2.0 * math.pi / tp_s
    beta = 0.0624 / (0.230 + 0.0336 * gamma - 0.185 / (1.9 + gamma))
    sigma = 0.07 + 0.02 * (omega > omega_p).to(omega.dtype)
    r = torch.exp(-((omega - omega_p) ** 2) / (2.0 * sigma**2 * omega_p**2))
    x = omega_p / omega
    return beta * hs_m**2 * omega_p**4 * omega.pow(-5) * torch.exp(-1.25 * x**4) * gamma**r


def wave_number(omega: torch.Tensor, depth_m: float | torch.Tensor, g: float = GRAVITY,
                iterations: int = 3) -> torch.Tensor:
    """Wave number k (rad/m) solving the finite-depth dispersion relation omega^2 = g k tanh(k h).

    Newton's method on x = k h, F(x) = x tanh x - omega^2 h / g, started from the explicit
    approximation of Fenton & McKee (1990, "On calculating the lengths of water waves", Coastal
    Eng. 14) x0 = a coth(a^(3/4))^(2/3), a = omega^2 h / g, which is within 1.7 % everywhere;
    three fixed iterations bring the relative residual to float64 round-off (residuals after 1,
    2, 3 iterations: 2e-4, 5e-9, 1e-15), with no data-dependent branching.

    Args:
        omega: angular frequencies (rad/s), > 0.
        depth_m: water depth h (m), > 0 and finite, broadcastable against ``omega``.
        g: gravitational acceleration (m/s^2).
        iterations: Newton iterations.
    """
    h = torch.as_tensor(depth_m, dtype=omega.dtype, device=omega.device)
    a = omega * omega * h / g
    x = a / torch.tanh(a.pow(0.75)).pow(2.0 / 3.0)
    for _ in range(iterations):
        th = torch.tanh(x)
        x = x - (x * th - a) / (th + x * (1.0 - th * th))
    return x / h


def _spreading_table(s: float, dtype: torch.dtype, device,
                     n: int = 4097) -> tuple[torch.Tensor, torch.Tensor]:
    """Tabulated CDF of the cos^(2s) spreading density on [-pi/2, pi/2] (grid, cdf)."""
    theta = torch.linspace(-math.pi / 2, math.pi / 2, n, dtype=torch.float64)
    pdf = torch.cos(theta).clamp_min(0.0).pow(2.0 * s)
    cdf = torch.cat([torch.zeros(1, dtype=torch.float64),
                     torch.cumsum(0.5 * (pdf[1:] + pdf[:-1]), 0)])
    cdf = cdf / cdf[-1]
    return theta.to(device=device, dtype=dtype), cdf.to(device=device, dtype=dtype)


# --------------------------------------------------------------------------------------------------
# Waves
# --------------------------------------------------------------------------------------------------


class WaveField:
    """Linear (Airy) short-crested wave field, one independent realisation per environment.

    Each episode every env draws ``n_components`` components (Faltinsen 1990, Sea Loads on Ships
    and Offshore Structures, ch. 2; Fossen 2021, §10.2): frequencies omega_i, one per equal bin
    of [omega_min, omega_max] at a uniform random position inside the bin (no repetition period),
    directions theta_i = mean + Theta_i with Theta_i drawn from the cos^(2s) spreading by inverse
    CDF, phases phi_i uniform in [0, 2 pi), amplitudes a_i = sqrt(2 S(omega_i) d omega) from the
    JONSWAP spectrum, and k_i from the finite-depth dispersion relation.

    With psi_i = k_i (x cos th_i + y sin th_i) - omega_i t + phi_i and d the depth below the surface
    the surface elevation is eta = sum a_i cos psi_i and (z down, w = -upward velocity)

        u, v  = sum a_i omega_i cosh(k_i (h - d)) / sinh(k_i h) (cos th_i, sin th_i) cos psi_i
        w_NED = -sum a_i omega_i sinh(k_i (h - d)) / sinh(k_i h) sin psi_i

    and the accelerations are their local time derivatives at a fixed point (for linear waves
    the convective part is second order). The hyperbolic ratios are evaluated as
    (e^{-kd} +- e^{-k(2h-d)}) / (1 - e^{-2kh}), whose exponents are never positive.

    Simplification: the wave kinematics use one reference depth per env, ``water_depth_m``
    (typically the mean seabed depth), for both dispersion and attenuation, while the actual
    seabed under a vehicle varies. ``d`` is clamped to [0, h]: above the surface the surface
    kinematics hold, below the reference depth those at the bottom.

    Args:
        sea: the sea state (with ``hs_m == 0`` the field is identically zero and costs nothing).
        batch_shape: env batch shape ``[*E]``.
        water_depth_m: reference depth h (m), a float or a tensor broadcastable to ``[*E]``.
        device, dtype: of all buffers and results.

    Attributes (after :meth:`reset`, ``[*E, n_components]``): ``omega`` (rad/s), ``k`` (rad/m),
    ``direction`` (rad), ``amplitude`` (m), ``phase`` (rad); ``water_depth_m`` ``[*E]``.
    """

    def __init__(self, sea: SeaState, batch_shape: Sequence[int] | int,
                 water_depth_m: float | torch.Tensor, device: torch.device | str | None = None,
                 dtype: torch.dtype = torch.float32):
        self.sea = sea
        self.batch_shape = _batch_shape(batch_shape)
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.dtype = dtype
        self.active = sea.has_waves
        n_env = self.batch_shape.numel()
        self._depth = _per_env(water_depth_m, "water_depth_m", self.batch_shape, self.device, dtype)
        n = sea.n_components
        self._n = n
        omega_p = 2.0 * math.pi / sea.tp_s if self.active else 0.0
        self._omega_lo = sea.omega_min_factor * omega_p
        self._d_omega = (sea.omega_max_factor - sea.omega_min_factor) * omega_p / n
        if math.isinf(sea.spreading_s):
            self._spread = None
        else:
            self._spread = _spreading_table(sea.spreading_s, dtype, self.device)
        zeros = torch.zeros(n_env, n, device=self.device, dtype=dtype)
        self._omega, self._k, self._theta = zeros.clone(), zeros.clone(), zeros.clone()
        self._amp, self._phase = zeros.clone(), zeros.clone()
        self._packed = False
        self._basis: dict[tuple[int, bool], torch.Tensor] = {}

    # -- public views --------------------------------------------------------------------------
    def _view(self, t: torch.Tensor) -> torch.Tensor:
        return t.reshape(*self.batch_shape, self._n)

    @property
    def omega(self) -> torch.Tensor:
        return self._view(self._omega)

    @property
    def k(self) -> torch.Tensor:
        return self._view(self._k)

    @property
    def direction(self) -> torch.Tensor:
        return self._view(self._theta)

    @property
    def amplitude(self) -> torch.Tensor:
        return self._view(self._amp)

    @property
    def phase(self) -> torch.Tensor:
        return self._view(self._phase)

    @property
    def water_depth_m(self) -> torch.Tensor:
        return self._depth.reshape(self.batch_shape)

    # -- episode sampling ----------------------------------------------------------------------
    def reset(self, rng: BatchRNG, mask: torch.Tensor | None = None,
              water_depth_m: float | torch.Tensor | None = None) -> None:
        """Draw new components for the envs in ``mask`` (all if None).

        One ``rng.uniform(3, n_components)`` draw is made for all envs (none for a wave-free sea);
        unmasked envs keep their components and depth. ``water_depth_m`` optionally replaces the
        reference depth of the masked envs (e.g. the new seabed's mean depth).
        """
        _check_rng(rng, self.batch_shape)
        m = _mask(mask, self.batch_shape, self.device)
        depth = self._depth if water_depth_m is None else _per_env(
            water_depth_m, "water_depth_m", self.batch_shape, self.device, self.dtype)
        if m is not None:
            depth = torch.where(m, depth, self._depth)
        self._depth = depth
        if not self.active:
            return
        sea, n = self.sea, self._n
        u = rng.uniform(3, n, dtype=self.dtype).to(self.device).reshape(-1, 3, n)
        bins = torch.arange(n, device=self.device, dtype=self.dtype)
        omega = self._omega_lo + (bins + u[:, 0]) * self._d_omega
        if self._spread is None:
            spread = torch.zeros_like(omega)
        else:
            grid, cdf = self._spread
            hi = torch.searchsorted(cdf, u[:, 1].contiguous()).clamp(1, cdf.numel() - 1)
            c0, c1 = cdf[hi - 1], cdf[hi]
            frac = ((u[:, 1] - c0) / (c1 - c0).clamp_min(torch.finfo(self.dtype).tiny)).clamp(0, 1)
            spread = grid[hi - 1] + frac * (grid[hi] - grid[hi - 1])
        new = {
            "_omega": omega,
            "_k": wave_number(omega, depth.unsqueeze(-1)),
            "_theta": _wrap(sea.wave_direction_rad + spread),
            "_amp": torch.sqrt(2.0 * jonswap_spectrum(omega, sea.hs_m, sea.tp_s, sea.gamma)
                               * self._d_omega),
            "_phase": 2.0 * math.pi * u[:, 2],
        }
        for name, value in new.items():
            old = getattr(self, name)
            setattr(self, name, value if m is None else torch.where(m.unsqueeze(-1), value, old))
        self._pack()

    def restored(self) -> None:
        """Rebuild the orbital-velocity constants after a snapshot set the components
        (:class:`~oceandiv.envs.snapshot.SnapshotMixin`)."""
        if self.active:
            self._pack()

    def _pack(self) -> None:
        """Precompute the per-episode constants of :meth:`orbital` (see its layout notes)."""
        k, om, th, a, h = self._k, self._omega, self._theta, self._amp, self._depth.unsqueeze(-1)
        c, s = torch.cos(th), torch.sin(th)
        kh2 = 2.0 * k * h
        # Envs never drawn (masked out of the first reset) have a = k = 0: keep them at zero.
        inv = 1.0 / (-torch.expm1(-kh2)).clamp_min(torch.finfo(self.dtype).tiny)
        a1 = a * om * inv
        a2 = a1 * om
        z = torch.zeros_like(a1)
        # Phase rows for (cos psi, sin psi = cos(psi - pi/2)), both blocks of length N.
        self._kx2 = torch.cat([k * c, k * c], dim=-1).unsqueeze(1)            # [E, 1, 2N]
        self._ky2 = torch.cat([k * s, k * s], dim=-1).unsqueeze(1)
        self._phase2 = torch.cat([self._phase, self._phase - 0.5 * math.pi], dim=-1)
        self._omega2 = torch.cat([om, om], dim=-1)
        # Attenuation exponents for (P, Q, P), P = exp(-k d), Q = exp(k d - 2 k h): two plain
        # products of (cos psi, sin psi) with overlapping slices give the basis
        # (cos P, sin Q, cos Q, sin P) without a slow broadcast outer product.
        self._kpq = torch.cat([-k, k, -k], dim=-1).unsqueeze(1)               # [E, 1, 3N]
        self._off = torch.cat([z, -kh2, z], dim=-1).unsqueeze(1)              # [E, 1, 3N]
        # Outputs (u, v, w, du, dv, dw) per basis block, stored output-major: a transposed
        # operand makes the small batched matmul markedly faster.
        blocks = [
            torch.stack([a1 * c, a1 * s, z, z, z, a2], dim=1),      # cos P
            torch.stack([z, z, a1, a2 * c, a2 * s, z], dim=1),      # sin Q
            torch.stack([a1 * c, a1 * s, z, z, z, -a2], dim=1),     # cos Q
            torch.stack([z, z, -a1, a2 * c, a2 * s, z], dim=1),     # sin P
        ]
        self._coef_t = torch.cat(blocks, dim=-1)                              # [E, 6, 4N]
        self._depth_b = self._depth.view(-1, 1, 1)
        self._zero = torch.zeros((), device=self.device, dtype=self.dtype)
        self._packed = True

    # -- hot path ------------------------------------------------------------------------------
    def orbital(self, pos_n: torch.Tensor, t_s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Wave orbital velocity and acceleration at vehicle positions.

        About ten tensor ops whatever the batch; nothing is evaluated on a grid. In float32 the
        phase omega t loses ~1e-4 rad by t = 1000 s (episode times are meant, not wall-clock).

        Args:
            pos_n: NED positions ``[*E, A, 3]`` (m), in the field's dtype.
            t_s: time ``[*E]`` (or a scalar) in s since the components were drawn.

        Returns:
            ``(vel_n, acc_n)``, each ``[*E, A, 3]`` (m/s, m/s^2), NED. Zeros for a wave-free sea.
        """
        shape = pos_n.shape
        if shape[:-2] != self.batch_shape or shape[-1] != 3 or pos_n.dtype != self.dtype:
            raise ValueError(f"pos_n must be a {self.dtype} tensor shaped "
                             f"[*{tuple(self.batch_shape)}, A, 3], got {pos_n.dtype} {tuple(shape)}")
        if not self.active:
            return torch.zeros_like(pos_n), torch.zeros_like(pos_n)
        if not self._packed:
            raise RuntimeError("WaveField.reset(rng) must be called before orbital()")
        n_auv, n = pos_n.shape[-2], self._n
        p = pos_n.reshape(-1, n_auv, 3)
        t = torch.as_tensor(t_s, dtype=self.dtype, device=self.device).reshape(-1, 1)
        bias = torch.addcmul(self._phase2, self._omega2, t, value=-1.0).unsqueeze(1)
        trig = torch.addcmul(torch.addcmul(bias, p[..., :1], self._kx2), p[..., 1:2], self._ky2)
        trig = trig.cos_()                                                    # [E, A, 2N]
        d = torch.clamp(p[..., 2:], self._zero, self._depth_b)
        pqp = torch.addcmul(self._off, d, self._kpq).exp_()                   # [E, A, 3N]
        if torch.compiler.is_compiling() or pos_n.requires_grad:
            # Functional form for torch.compile (which fuses it anyway) and for autograd.
            basis = torch.cat([trig * pqp[..., : 2 * n], trig * pqp[..., n:]], dim=-1)
        else:
            # Eager: writing both products into a reused scratch tensor halves their cost.
            # one scratch per inference-mode state: one made under torch.inference_mode() is an
            # inference tensor, which may not be written outside it
            key = (n_auv, torch.is_inference_mode_enabled())
            basis = self._basis.get(key)
            if basis is None:
                basis = self._basis[key] = torch.empty(p.shape[0], n_auv, 4 * n, device=self.device, dtype=self.dtype)
            torch.mul(trig, pqp[..., : 2 * n], out=basis[..., : 2 * n])
            torch.mul(trig, pqp[..., n:], out=basis[..., 2 * n:])
        out = torch.bmm(basis, self._coef_t.transpose(1, 2))                  # [E, A, 6]
        out = out.view(*pos_n.shape[:-1], 6)
        return out[..., :3], out[..., 3:]


# --------------------------------------------------------------------------------------------------
# Current
# --------------------------------------------------------------------------------------------------


class GaussMarkovCurrent:
    """Slowly varying 3-D ocean current in NED, one independent process per environment.

    Speed, direction and vertical component are first-order Gauss-Markov (Ornstein-Uhlenbeck)
    processes x' = -mu (x - x_mean) + w (Fossen 2011, Handbook of Marine Craft Hydrodynamics and
    Motion Control, §8.3; Fossen 2021, §10.3), discretised exactly,
    x_{k+1} = x_mean + e^{-mu dt} (x_k - x_mean) + sigma sqrt(1 - e^{-2 mu dt}) n_k,
    with sigma the stationary standard deviation, then saturated: speed V in [0, current_max_mps]
    around ``current_mean_mps``, direction beta around ``current_direction_rad`` (a mean-reverting
    random walk, kept unwrapped internally so that it reverts across +-pi), vertical w_c in
    +-``current_vertical_max_mps`` around 0. The velocity is (V cos beta, V sin beta, w_c).
    Reset draws each env's state from the stationary law.

    Each :meth:`reset` and :meth:`step` makes one ``rng.normal(3)`` draw for all envs; a sea
    without current draws nothing and stays exactly zero.

    Args:
        sea: the sea state.
        batch_shape: env batch shape ``[*E]``.
        device, dtype: of the state and results.
    """

    def __init__(self, sea: SeaState, batch_shape: Sequence[int] | int,
                 device: torch.device | str | None = None, dtype: torch.dtype = torch.float32):
        self.sea = sea
        self.batch_shape = _batch_shape(batch_shape)
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.dtype = dtype
        self.active = sea.has_current
        kw = dict(device=self.device, dtype=dtype)
        self._mean = torch.tensor([sea.current_mean_mps, sea.current_direction_rad, 0.0], **kw)
        self._std = torch.tensor([sea.current_std_mps, sea.current_direction_std_rad,
                                  0.5 * sea.current_vertical_max_mps], **kw)
        self._lo = torch.tensor([0.0, -math.inf, -sea.current_vertical_max_mps], **kw)
        self._hi = torch.tensor([sea.current_max_mps, math.inf, sea.current_vertical_max_mps], **kw)
        self._shift = torch.tensor([0.0, 0.5 * math.pi], **kw)
        self._coeffs: dict[float, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
        self._state = torch.zeros(*self.batch_shape, 3, **kw)    # (V, beta, w_c)
        self._state[..., 1] = sea.current_direction_rad
        self.velocity_n = torch.zeros(*self.batch_shape, 3, **kw)

    @property
    def speed_mps(self) -> torch.Tensor:
        """Horizontal current speed ``[*E]`` (m/s)."""
        return self._state[..., 0]

    @property
    def direction_rad(self) -> torch.Tensor:
        """Direction the current flows towards ``[*E]``, wrapped to (-pi, pi]."""
        return _wrap(self._state[..., 1])

    def _velocity(self) -> torch.Tensor:
        x = self._state
        horiz = x[..., :1] * torch.cos(x[..., 1:2] - self._shift)
        return torch.cat([horiz, x[..., 2:]], dim=-1)

    def reset(self, rng: BatchRNG, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Draw the state of the envs in ``mask`` (all if None) from the stationary law.

        Returns the current velocity ``[*E, 3]`` (m/s, NED).
        """
        _check_rng(rng, self.batch_shape)
        m = _mask(mask, self.batch_shape, self.device)
        if not self.active:
            return self.velocity_n
        n = rng.normal(3, dtype=self.dtype).to(self.device)
        x = torch.clamp(torch.addcmul(self._mean, self._std, n), self._lo, self._hi)
        self._state = x if m is None else torch.where(m.view(*self.batch_shape, 1), x, self._state)
        self.velocity_n = self._velocity()
        return self.velocity_n

    def step(self, dt: float, rng: BatchRNG) -> torch.Tensor:
        """Advance every env by ``dt`` seconds; returns (and stores) ``velocity_n`` ``[*E, 3]``.

        The process is slow (1/mu ~ 100 s for the presets): stepping once per decision step
        (e.g. 1 s) instead of every physics step is accurate, as the discretisation is exact.
        """
        if not self.active:
            return self.velocity_n
        coeffs = self._coeffs.get(dt)
        if coeffs is None:
            if not (is_real(dt) and dt > 0):
                raise ValueError(f"dt must be a finite float > 0 (s), got {dt!r}")
            phi = math.exp(-self.sea.current_mu * dt)
            coeffs = (torch.full_like(self._mean, phi), self._mean * (1.0 - phi),
                      self._std * math.sqrt(1.0 - phi * phi))
            self._coeffs[dt] = coeffs
        decay, drift, scale = coeffs
        n = rng.normal(3, dtype=self.dtype).to(self.device)
        x = torch.addcmul(torch.addcmul(drift, decay, self._state), scale, n)
        self._state = torch.clamp(x, self._lo, self._hi)
        self.velocity_n = self._velocity()
        return self.velocity_n


# --------------------------------------------------------------------------------------------------
# Ocean
# --------------------------------------------------------------------------------------------------


class Ocean:
    """Current plus waves: the water velocity and acceleration seen by the vehicles.

    Args:
        sea: the sea state.
        batch_shape: env batch shape ``[*E]``.
        water_depth_m: wave reference depth (m), float or ``[*E]`` (see :class:`WaveField`).
        device, dtype: of all state and results.

    The current's own acceleration is neglected in :meth:`water` (its time constant is ~100 s, so
    dV/dt ~ sigma mu ~ 1e-3 m/s^2, far below the wave accelerations).
    """

    def __init__(self, sea: SeaState, batch_shape: Sequence[int] | int,
                 water_depth_m: float | torch.Tensor, device: torch.device | str | None = None,
                 dtype: torch.dtype = torch.float32):
        self.sea = sea
        self.current = GaussMarkovCurrent(sea, batch_shape, device=device, dtype=dtype)
        self.waves = WaveField(sea, batch_shape, water_depth_m, device=device, dtype=dtype)
        self.batch_shape = self.current.batch_shape

    def reset(self, rng: BatchRNG, mask: torch.Tensor | None = None,
              water_depth_m: float | torch.Tensor | None = None) -> None:
        """New episode for the envs in ``mask``: current state first, then wave components."""
        self.current.reset(rng, mask)
        self.waves.reset(rng, mask, water_depth_m)

    def step(self, dt: float, rng: BatchRNG) -> torch.Tensor:
        """Advance the current by ``dt`` s; returns the current velocity ``[*E, 3]``."""
        return self.current.step(dt, rng)

    def water(self, pos_n: torch.Tensor, t_s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Water velocity and acceleration ``[*E, A, 3]`` (NED) at positions ``pos_n [*E, A, 3]``
        and times ``t_s [*E]``: current (uniform over the vehicles) plus wave orbital motion."""
        vel, acc = self.waves.orbital(pos_n, t_s)
        if self.current.active:
            vel = vel + self.current.velocity_n.unsqueeze(-2)
        return vel, acc
