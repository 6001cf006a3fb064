"""Underwater acoustic channel: absorption, path loss, ambient noise, SNR and achievable data rate.

The model is the one used by Stojanovic (2007), "On the relationship between capacity and distance
in an underwater acoustic communication channel", ACM SIGMOBILE MC2R 11(4), §2: Thorp (1967)
absorption, practical spreading, and the empirical ambient-noise spectra of Coates (1990),
"Underwater Acoustic Systems", §5 (turbulence, shipping, wind, thermal). The source level follows
Urick (1983), "Principles of Underwater Sound", §4.2. The rate is Shannon's bound over the band,
B log2(1 + SNR), with the noise level taken at the carrier frequency (narrow band, B << f).

Units: frequency f in kHz, distance d in m, bandwidth B in Hz, power P in W, levels in dB re 1 uPa
(noise spectral densities in dB re 1 uPa^2/Hz), rates in bit/s. All functions are batched over links:
tensor inputs of any shape broadcast together, and results follow their dtype and device; Python
numbers are promoted to float64 0-d tensors (which never up-cast a float32 tensor they meet).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from oceandiv.checks import is_real

__all__ = [
    "MIN_DISTANCE_M",
    "SNR_CONVENTIONS",
    "AcousticChannel",
    "thorp_absorption_db_per_km",
    "path_loss_db",
    "noise_psd_db",
    "noise_level_db",
    "source_level_db",
    "snr_db",
    "data_rate_bps",
]

MIN_DISTANCE_M = 1.0
"""Distances below this are evaluated at it (m). The source level is referenced to 1 m, so path
loss, and hence SNR and rate, are undefined closer than that (and log10(0) would be -inf)."""

SNR_CONVENTIONS = ("db", "legacy_linear")

_LN10 = math.log(10.0)
_LN2 = math.log(2.0)


def _as_tensor(x: torch.Tensor | float) -> torch.Tensor:
    return x if isinstance(x, torch.Tensor) else torch.as_tensor(x, dtype=torch.float64)


def thorp_absorption_db_per_km(f_khz: torch.Tensor | float) -> torch.Tensor:
    """Thorp (1967) absorption coefficient a(f) in dB/km, f in kHz.

    a(f) = 0.11 f^2/(1 + f^2) + 44 f^2/(4100 + f^2) + 2.75e-4 f^2 + 0.003 (boric-acid and
    magnesium-sulphate relaxations, pure-water viscosity, low-frequency floor), as written in
    Stojanovic (2007) eq. (3); fitted for frequencies above a few hundred Hz.
    """
    f2 = _as_tensor(f_khz) ** 2
    return 0.11 * f2 / (1.0 + f2) + 44.0 * f2 / (4100.0 + f2) + 2.75e-4 * f2 + 0.003


def path_loss_db(
    d_m: torch.Tensor | float, f_khz: torch.Tensor | float, k: torch.Tensor | float = 1.5
) -> torch.Tensor:
    """Transmission loss TL = k 10 log10(d) + a(f) d / 1000 in dB (Stojanovic 2007, eq. 1-2).

    d in m (clamped below at `MIN_DISTANCE_M`), f in kHz, k the spreading exponent (1 cylindrical,
    1.5 practical, 2 spherical).
    """
    d = _as_tensor(d_m).clamp_min(MIN_DISTANCE_M)
    return 10.0 * k * torch.log10(d) + thorp_absorption_db_per_km(f_khz) * (d / 1000.0)


def noise_psd_db(
    f_khz: torch.Tensor | float,
    shipping: torch.Tensor | float = 0.5,
    wind_mps: torch.Tensor | float = 0.0,
) -> torch.Tensor:
    """Total ambient-noise power spectral density in dB re 1 uPa^2/Hz (Coates 1990; Stojanovic 2007 eq. 7).

    The four components (f in kHz, s the shipping activity in [0, 1], w the wind speed in m/s)
    turbulence 17 - 30 log f, shipping 40 + 20 (s - 0.5) + 26 log f - 60 log(f + 0.03),
    wind 50 + 7.5 w^0.5 + 20 log f - 40 log(f + 0.4) and thermal -15 + 20 log f
    are summed as powers, 10 log10(sum 10^(N_i / 10)).
    """
    f = _as_tensor(f_khz)
    s = _as_tensor(shipping)
    w = _as_tensor(wind_mps)
    log_f = torch.log10(f)
    n_turbulence = 17.0 - 30.0 * log_f
    n_shipping = 40.0 + 20.0 * (s - 0.5) + 26.0 * log_f - 60.0 * torch.log10(f + 0.03)
    n_wind = 50.0 + 7.5 * torch.sqrt(w) + 20.0 * log_f - 40.0 * torch.log10(f + 0.4)
    n_thermal = -15.0 + 20.0 * log_f
    power = sum(10.0 ** (n / 10.0) for n in (n_turbulence, n_shipping, n_wind, n_thermal))
    return 10.0 * torch.log10(power)


def noise_level_db(
    f_khz: torch.Tensor | float,
    bandwidth_hz: torch.Tensor | float,
    shipping: torch.Tensor | float = 0.5,
    wind_mps: torch.Tensor | float = 0.0,
) -> torch.Tensor:
    """In-band noise level NL = 10 log10(B) + N(f) in dB re 1 uPa, B in Hz (PSD flat over the band)."""
    return 10.0 * torch.log10(_as_tensor(bandwidth_hz)) + noise_psd_db(f_khz, shipping, wind_mps)


def source_level_db(tx_power_w: torch.Tensor | float) -> torch.Tensor:
    """Source level SL = 10 log10(P) + 170.77 in dB re 1 uPa at 1 m, P the acoustic power in W.

    170.77 dB = 10 log10(rho c / (4 pi r^2 p_ref^2)) for an omnidirectional point source
    (intensity P / (4 pi r^2) against the reference I_ref = p_ref^2 / (rho c)) with
    rho c = 1.5e6 kg/(m^2 s), r = 1 m and p_ref = 1 uPa (Urick 1983, §4.2).
    """
    return 10.0 * torch.log10(_as_tensor(tx_power_w)) + 170.77


@dataclass(frozen=True)
class AcousticChannel:
    """Point-to-point acoustic link budget (Stojanovic 2007) with precomputed distance-free terms.

    Fields: carrier `frequency_khz` (> 0), `bandwidth_hz` (> 0), `spreading_k` (in [1, 2]),
    `shipping_activity` (in [0, 1]), `wind_speed_mps` (>= 0), `tx_power_w` (> 0) and
    `snr_convention`, how the SNR in dB enters Shannon's formula:

    - ``"db"`` (default, correct): R = B log2(1 + 10^(SNR/10)).
    - ``"legacy_linear"``: R = B log2(1 + 10^SNR). WARNING: this is a reproduction of a bug in the
      predecessor code of the paper's authors (the /10 is missing), which treats an SNR in dB as if
      it were in bels and inflates rates about ten-fold (29.1 kbit/s becomes 290.8 kbit/s at 18 m
      with the defaults). Use it only to compare with numbers produced by that code.

    Only SNR = C - k 10 log10(d) - a d remains per call, with C = SL - NL and a the absorption in
    dB/m fixed at construction; `rate_bps` folds the rest into one softplus (see there).
    """

    frequency_khz: float = 20.0
    bandwidth_hz: float = 1000.0
    spreading_k: float = 1.5
    shipping_activity: float = 0.5
    wind_speed_mps: float = 0.0
    tx_power_w: float = 0.09
    snr_convention: str = "db"

    _snr_offset_db: float = field(init=False, repr=False, compare=False)
    _absorption_db_per_m: float = field(init=False, repr=False, compare=False)
    _rate_offset: float = field(init=False, repr=False, compare=False)
    _rate_absorption_per_m: float = field(init=False, repr=False, compare=False)
    _rate_log_coeff: float = field(init=False, repr=False, compare=False)
    _rate_scale: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        checks = (  # the ranges are tested after is_real: a string or None is refused by name, not a TypeError
            ("frequency_khz", lambda v: v > 0.0, "> 0"),
            ("bandwidth_hz", lambda v: v > 0.0, "> 0"),
            ("spreading_k", lambda v: 1.0 <= v <= 2.0, "in [1, 2]"),
            ("shipping_activity", lambda v: 0.0 <= v <= 1.0, "in [0, 1]"),
            ("wind_speed_mps", lambda v: v >= 0.0, ">= 0"),
            ("tx_power_w", lambda v: v > 0.0, "> 0"),
        )
        for name, ok, allowed in checks:
            value = getattr(self, name)
            if not (is_real(value) and ok(value)):
                raise ValueError(f"env.channel.{name} (AcousticChannel.{name}) must be finite and {allowed}, "
                                 f"got {value!r}")
        if self.snr_convention not in SNR_CONVENTIONS:
            raise ValueError(
                f"env.channel.snr_convention (AcousticChannel.snr_convention) must be one of {SNR_CONVENTIONS}, "
                f"got {self.snr_convention!r}"
            )
        sl = source_level_db(self.tx_power_w).item()
        nl = noise_level_db(
            self.frequency_khz, self.bandwidth_hz, self.shipping_activity, self.wind_speed_mps
        ).item()
        object.__setattr__(self, "_snr_offset_db", sl - nl)
        absorption_db_per_m = thorp_absorption_db_per_km(self.frequency_khz).item() / 1000.0
        object.__setattr__(self, "_absorption_db_per_m", absorption_db_per_m)
        # 10^(SNR/10) = exp(c SNR) with c = ln10/10; the legacy convention drops the /10.
        c = _LN10 / 10.0 if self.snr_convention == "db" else _LN10
        object.__setattr__(self, "_rate_offset", c * (sl - nl))
        object.__setattr__(self, "_rate_absorption_per_m", c * absorption_db_per_m)
        object.__setattr__(self, "_rate_log_coeff", 10.0 * self.spreading_k * c / _LN10)
        object.__setattr__(self, "_rate_scale", self.bandwidth_hz / _LN2)

    @property
    def absorption_db_per_km(self) -> float:
        """Thorp absorption at the carrier frequency, dB/km."""
        return self._absorption_db_per_m * 1000.0

    @property
    def source_level_db(self) -> float:
        """SL in dB re 1 uPa at 1 m."""
        return source_level_db(self.tx_power_w).item()

    @property
    def noise_level_db(self) -> float:
        """In-band NL in dB re 1 uPa."""
        return self.source_level_db - self._snr_offset_db

    def snr_db(self, d_m: torch.Tensor | float) -> torch.Tensor:
        """SNR = SL - TL(d) - NL in dB for link lengths d in m (any shape; clamped at `MIN_DISTANCE_M`)."""
        d = _as_tensor(d_m).clamp_min(MIN_DISTANCE_M)
        return (self._snr_offset_db - self._absorption_db_per_m * d).sub_(
            torch.log10(d), alpha=10.0 * self.spreading_k
        )

    def rate_bps(self, d_m: torch.Tensor | float) -> torch.Tensor:
        """Shannon rate in bit/s for link lengths d in m (any shape; clamped at `MIN_DISTANCE_M`).

        B log2(1 + exp(c SNR)) = (B / ln 2) softplus(c SNR), with c = ln10/10 ("db") or ln10
        ("legacy_linear"), and c SNR = c C - k' ln d - a' d with k' = 10 k c / ln10, a' = c a all
        precomputed: seven tensor ops per call (clamp, log, multiply, two subtractions, softplus,
        scale), and finite at any SNR (10^SNR is never formed, so it cannot overflow).
        """
        d = _as_tensor(d_m).clamp_min(MIN_DISTANCE_M)
        y = (self._rate_offset - self._rate_absorption_per_m * d).sub_(torch.log(d), alpha=self._rate_log_coeff)
        return F.softplus(y).mul_(self._rate_scale)


def snr_db(d_m: torch.Tensor | float, channel: AcousticChannel) -> torch.Tensor:
    """SNR in dB of `channel` over link lengths d in m; see `AcousticChannel.snr_db`."""
    return channel.snr_db(d_m)


def data_rate_bps(d_m: torch.Tensor | float, channel: AcousticChannel) -> torch.Tensor:
    """Achievable rate in bit/s of `channel` over link lengths d in m; see `AcousticChannel.rate_bps`."""
    return channel.rate_bps(d_m)
