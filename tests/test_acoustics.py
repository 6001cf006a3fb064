"""Acoustic channel (Stojanovic 2007): hand-computed link budgets, monotonicity, conventions, validation."""
import dataclasses
import math

import pytest
import torch

from oceandiv.physics.acoustics import (
    MIN_DISTANCE_M,
    AcousticChannel,
    data_rate_bps,
    noise_level_db,
    noise_psd_db,
    path_loss_db,
    snr_db,
    source_level_db,
    thorp_absorption_db_per_km,
)

# Hand computation for the defaults f = 20 kHz, B = 1000 Hz, k = 1.5, s = 0.5, w = 0, P = 0.09 W.
#
# Thorp, f^2 = 400:
#   0.11 * 400 / 401        = 44 / 401     = 0.1097257
#   44 * 400 / (4100 + 400) = 17600 / 4500 = 3.9111111
#   2.75e-4 * 400                          = 0.1100000
#   + 0.003                                = 0.0030000
#   a(20)                                  = 4.1338368 dB/km
A_20 = 4.1338368
# Path loss TL = 15 log10 d + a d / 1000:
#   d = 100 m: 15 * 2                = 30.0000000, + 4.1338368 * 0.1   = 0.4133837 -> 30.4133837 dB
#   d = 18 m:  15 * 1.2552725 (lg18) = 18.8290876, + 4.1338368 * 0.018 = 0.0744091 -> 18.9034966 dB
TL_100, TL_18 = 30.4133837, 18.9034966
# Noise PSD, log10 20 = 1.3010300, log10 20.03 = 1.3016809, log10 20.4 = 1.3096302:
#   turbulence 17 - 30 * 1.3010300                        = -22.0308999 dB -> 10^-2.2030900 =   0.0062648
#   shipping   40 + 0 + 26 * 1.3010300 - 60 * 1.3016809   =  -4.2740771 dB -> 10^-0.4274077 =   0.3737595
#   wind       50 + 0 + 20 * 1.3010300 - 40 * 1.3096302   =  23.6353932 dB -> 10^2.3635393  = 230.9613565
#   thermal   -15 + 20 * 1.3010300                        =  11.0205999 dB -> 10^1.1020600  =  12.6491106
#   sum = 243.9904915 -> N = 10 log10(243.9904915) = 23.8737290 dB re uPa^2/Hz
#   NL = 10 log10(1000) + 23.8737290 = 53.8737290 dB
PSD_20, NL = 23.8737290, 53.8737290
# SL = 10 log10 0.09 + 170.77 = -10.4575749 + 170.77 = 160.3124251 dB
SL = 160.3124251
# SNR = SL - TL - NL:
#   d = 18 m:  160.3124251 - 18.9034966 - 53.8737290 = 87.5351995 dB
#   d = 100 m: 160.3124251 - 30.4133837 - 53.8737290 = 76.0253124 dB
SNR_18, SNR_100 = 87.5351995, 76.0253124
# Rate = 1000 log2(1 + 10^(SNR/10)); 10^(SNR/10) >> 1 so log2(...) = SNR/10 * log2(10) = SNR * 0.33219281
# (the neglected log2(1 + 10^-8.75) is ~3e-9):
#   d = 18 m:  1000 * 87.5351995 * 0.33219281 = 29078.56 bit/s
#   d = 100 m: 1000 * 76.0253124 * 0.33219281 = 25255.06 bit/s
# Legacy (10^SNR): 1000 * SNR * log2(10) = 290785.6 and 252550.6 bit/s, exactly ten times.
RATE_18, RATE_100 = 29078.56, 25255.06
LEGACY_18, LEGACY_100 = 290785.6, 252550.6

REL = 1e-3


def rel_close(actual, expected, rel=REL):
    return torch.allclose(torch.as_tensor(actual, dtype=torch.float64),
                          torch.as_tensor(expected, dtype=torch.float64), rtol=rel, atol=0.0)


def test_component_levels_match_hand_computation():
    assert rel_close(thorp_absorption_db_per_km(torch.tensor(20.0)), A_20, 1e-6)
    assert rel_close(path_loss_db(torch.tensor([100.0, 18.0]), 20.0, 1.5), [TL_100, TL_18], 1e-6)
    assert rel_close(noise_psd_db(20.0, 0.5, 0.0), PSD_20, 1e-6)
    assert rel_close(noise_level_db(20.0, 1000.0, 0.5, 0.0), NL, 1e-6)
    assert rel_close(source_level_db(0.09), SL, 1e-6)
    ch = AcousticChannel()
    assert ch.absorption_db_per_km == pytest.approx(A_20, rel=1e-6)
    assert ch.noise_level_db == pytest.approx(NL, rel=1e-6)
    assert ch.source_level_db == pytest.approx(SL, rel=1e-6)


def test_noise_with_shipping_and_wind_matches_hand_computation():
    # s = 1 adds 20 (1 - 0.5) = 10 dB to shipping, w = 4 adds 7.5 * 2 = 15 dB to wind:
    #   turbulence -22.0308999 -> 0.0062648;  shipping 5.7259229 -> 3.7375955
    #   wind 38.6353932 -> 7303.6393804;      thermal 11.0205999 -> 12.6491106
    #   sum 7320.0323514 -> 38.6451300 dB
    assert rel_close(noise_psd_db(20.0, 1.0, 4.0), 38.6451300, 1e-6)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_snr_and_rate_match_hand_computation(dtype):
    d = torch.tensor([18.0, 100.0], dtype=dtype)
    ch = AcousticChannel()
    snr, rate = ch.snr_db(d), ch.rate_bps(d)
    assert snr.dtype == dtype and rate.dtype == dtype
    assert rel_close(snr, [SNR_18, SNR_100])
    assert rel_close(rate, [RATE_18, RATE_100])
    assert rel_close(snr_db(d, ch), [SNR_18, SNR_100])
    assert rel_close(data_rate_bps(d, ch), [RATE_18, RATE_100])
    if dtype == torch.float64:
        assert rel_close(rate, [RATE_18, RATE_100], 1e-6)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_rate_strictly_decreases_with_distance(dtype):
    d = torch.logspace(0.0, math.log10(5000.0), 400, dtype=dtype)
    rate = AcousticChannel().rate_bps(d)
    assert torch.all(rate[1:] < rate[:-1])
    assert torch.all(rate > 0)


def test_absorption_strictly_increases_with_frequency():
    f = torch.linspace(1.0, 100.0, 1000, dtype=torch.float64)
    a = thorp_absorption_db_per_km(f)
    assert torch.all(a[1:] > a[:-1])


def test_rate_equals_shannon_formula_from_snr_over_a_wide_snr_range():
    # 1 m .. 100 km spans SNR from +106 dB to about -380 dB; the reference uses log1p so that tiny
    # SNRs are not rounded to zero, and is computed independently with Python's math module.
    ch = AcousticChannel()
    d = torch.logspace(0.0, 5.0, 60, dtype=torch.float64)
    rate = ch.rate_bps(d)
    for di, ri in zip(d.tolist(), rate.tolist()):
        snr = SL - (15.0 * math.log10(di) + A_20 * di / 1000.0) - NL
        expected = 1000.0 * math.log1p(10.0 ** (snr / 10.0)) / math.log(2.0)
        assert ri == pytest.approx(expected, rel=1e-5)


def test_legacy_linear_is_larger_and_equals_unscaled_exponent():
    d = torch.tensor([18.0, 100.0, 1000.0], dtype=torch.float64)
    db = AcousticChannel()
    legacy = AcousticChannel(snr_convention="legacy_linear")
    assert torch.all(legacy.rate_bps(d) > db.rate_bps(d))
    assert rel_close(legacy.rate_bps(d[:2]), [LEGACY_18, LEGACY_100])
    # Against B log2(1 + 10^SNR) from the channel's own SNR, formed with math (not softplus).
    # SNRs here are >= 41 dB, so 10^SNR does not overflow a float.
    expected = [1000.0 * math.log2(1.0 + 10.0 ** s) for s in db.snr_db(d).tolist()]
    assert rel_close(legacy.rate_bps(d), expected, 1e-9)
    assert torch.equal(legacy.snr_db(d), db.snr_db(d))


def test_db_is_the_default_convention():
    assert AcousticChannel().snr_convention == "db"


def test_distance_below_minimum_is_clamped():
    ch = AcousticChannel()
    d = torch.tensor([0.0, 0.5, MIN_DISTANCE_M])
    rate = ch.rate_bps(d)
    assert torch.isfinite(rate).all()
    assert torch.equal(rate, rate[-1].expand(3))
    assert torch.isfinite(path_loss_db(torch.zeros(2), 20.0)).all()


def test_batched_shapes_and_broadcasting():
    ch = AcousticChannel()
    d = torch.rand(3, 4, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 500.0 + 1.0
    assert ch.rate_bps(d).shape == (3, 4, 2)
    flat = ch.rate_bps(d.reshape(-1))
    assert torch.equal(ch.rate_bps(d).reshape(-1), flat)
    # per-link frequencies broadcast against distances in the module-level functions
    f = torch.tensor([10.0, 20.0, 40.0], dtype=torch.float64)
    tl = path_loss_db(torch.tensor([[100.0], [1000.0]], dtype=torch.float64), f, 1.5)
    assert tl.shape == (2, 3)
    assert tl[0, 1].item() == pytest.approx(TL_100, rel=1e-6)
    assert noise_psd_db(f).shape == (3,)


def test_channel_parameters_change_rates_in_the_expected_direction():
    d = torch.tensor([100.0, 1000.0], dtype=torch.float64)
    base = AcousticChannel().rate_bps(d)
    assert torch.all(AcousticChannel(tx_power_w=1.0).rate_bps(d) > base)
    assert torch.all(AcousticChannel(shipping_activity=1.0, wind_speed_mps=10.0).rate_bps(d) < base)
    assert torch.all(AcousticChannel(spreading_k=2.0).rate_bps(d) < base)


@pytest.mark.parametrize(
    "field_name, value",
    [
        ("frequency_khz", 0.0),
        ("frequency_khz", -5.0),
        ("frequency_khz", float("nan")),
        ("bandwidth_hz", 0.0),
        ("spreading_k", 0.5),
        ("spreading_k", 2.5),
        ("shipping_activity", -0.1),
        ("shipping_activity", 1.1),
        ("wind_speed_mps", -1.0),
        ("tx_power_w", 0.0),
        ("tx_power_w", float("inf")),
        ("frequency_khz", "20"),  # compared before it was checked a number: a TypeError naming nothing
        ("wind_speed_mps", None),
        ("snr_convention", "linear"),
    ],
)
def test_bad_values_rejected(field_name, value):
    with pytest.raises(ValueError, match=rf"^env.channel.{field_name} \(AcousticChannel.{field_name}\) must be"):
        AcousticChannel(**{field_name: value})


def test_frozen_and_replace_recomputes_constants():
    ch = AcousticChannel()
    with pytest.raises(dataclasses.FrozenInstanceError):
        ch.frequency_khz = 10.0
    other = dataclasses.replace(ch, frequency_khz=10.0)
    assert other.absorption_db_per_km == pytest.approx(thorp_absorption_db_per_km(10.0).item())
