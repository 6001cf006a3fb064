"""Sea states, JONSWAP spectrum, dispersion, wave kinematics and Gauss-Markov current.

References are closed forms recomputed here in float64 numpy (naive cosh/sinh, an independent
bisection dispersion solver), physical identities (phase speed, w = -d eta / dt at the surface),
finite differences, and statistics of long runs.
"""

import dataclasses
import math

import numpy as np
import pytest
import torch

from oceandiv.physics.ocean import (
    SEA_STATES,
    GaussMarkovCurrent,
    Ocean,
    SeaState,
    WaveField,
    get_sea_state,
    jonswap_spectrum,
    wave_number,
)
from oceandiv.rng import BatchRNG

G = 9.81
F64 = torch.float64


def k_bisect(omega: float, h: float) -> float:
    """Independent dispersion solve: bisection on omega^2 = g k tanh(k h)."""
    lo, hi = 0.0, max(omega * omega / G, omega / math.sqrt(G * h)) * 2.0 + 1e-9
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if G * mid * math.tanh(mid * h) < omega * omega:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def one_wave(direction=0.3, hs=2.0, tp=10.0) -> SeaState:
    """A single long-crested component (n_components=1, spreading_s=inf)."""
    return SeaState(name="one", hs_m=hs, tp_s=tp, n_components=1, spreading_s=math.inf,
                    wave_direction_rad=direction)


def make_waves(sea, seeds, depth, dtype=F64):
    rng = BatchRNG(seeds)
    wf = WaveField(sea, (len(seeds),), depth, dtype=dtype)
    wf.reset(rng)
    return wf


def naive_kinematics(wf: WaveField, pos: np.ndarray, t: np.ndarray):
    """Textbook Airy kinematics with cosh/sinh, float64 numpy, from the drawn components."""
    a, om, k, th, ph = (x.numpy().astype(np.float64) for x in
                        (wf.amplitude, wf.omega, wf.k, wf.direction, wf.phase))
    h = wf.water_depth_m.numpy().astype(np.float64)[:, None, None]
    x, y, d = pos[..., 0:1], pos[..., 1:2], np.clip(pos[..., 2:3], 0.0, h)
    a, om, k, th, ph = (v[:, None, :] for v in (a, om, k, th, ph))
    psi = k * (x * np.cos(th) + y * np.sin(th)) - om * t[:, None, None] + ph
    fh = np.cosh(k * (h - d)) / np.sinh(k * h)
    fv = np.sinh(k * (h - d)) / np.sinh(k * h)
    u = (a * om * fh * np.cos(th) * np.cos(psi)).sum(-1)
    v = (a * om * fh * np.sin(th) * np.cos(psi)).sum(-1)
    w = -(a * om * fv * np.sin(psi)).sum(-1)
    du = (a * om**2 * fh * np.cos(th) * np.sin(psi)).sum(-1)
    dv = (a * om**2 * fh * np.sin(th) * np.sin(psi)).sum(-1)
    dw = (a * om**2 * fv * np.cos(psi)).sum(-1)
    return np.stack([u, v, w], -1), np.stack([du, dv, dw], -1)


# ------------------------------------------------------------------------------- JONSWAP --------


@pytest.mark.parametrize("name", ["es", "ves"])
@pytest.mark.parametrize("gamma", [1.0, 3.3, 5.0])
def test_jonswap_integrates_to_hs2_over_16(name, gamma):
    sea = get_sea_state(name)
    omega = torch.linspace(1e-3, 60.0, 600_001, dtype=F64)
    m0 = torch.trapezoid(jonswap_spectrum(omega, sea.hs_m, sea.tp_s, gamma), omega).item()
    # Hs = Hm0 = 4 sqrt(m0); Goda's normalisation is good to well under 1 %.
    assert m0 == pytest.approx(sea.hs_m**2 / 16.0, rel=0.01)


@pytest.mark.parametrize("gamma", [1.0, 3.3, 5.0])
def test_jonswap_peak_at_omega_p_with_closed_form_height(gamma):
    hs, tp = 7.5, 12.0
    wp = 2 * math.pi / tp
    omega = torch.linspace(0.2, 2.0, 180_001, dtype=F64)
    s = jonswap_spectrum(omega, hs, tp, gamma)
    assert omega[s.argmax()].item() == pytest.approx(wp, abs=2e-5)
    beta = 0.0624 / (0.230 + 0.0336 * gamma - 0.185 / (1.9 + gamma))
    peak = beta * hs**2 / wp * math.exp(-1.25) * gamma  # S(omega_p) by hand
    s_p = jonswap_spectrum(torch.tensor([wp], dtype=F64), hs, tp, gamma).item()
    assert s_p == pytest.approx(peak, rel=1e-12)


# ---------------------------------------------------------------------------- dispersion -------


@pytest.mark.parametrize("dtype,tol", [(F64, 1e-10), (torch.float32, 2e-6)])
def test_wave_number_satisfies_dispersion(dtype, tol, gen):
    omega = (0.02 + 6.0 * torch.rand(4000, generator=gen, dtype=F64))
    h = 10 ** (-1.0 + 4.0 * torch.rand(4000, generator=gen, dtype=F64))  # 0.1 m .. 1000 m
    k = wave_number(omega.to(dtype), h.to(dtype)).to(F64)
    residual = (omega**2 - G * k * torch.tanh(k * h)) / omega**2
    assert residual.abs().max().item() < tol
    for i in range(0, 4000, 400):  # and it is the same root an independent solver finds
        assert k[i].item() == pytest.approx(k_bisect(omega[i].item(), h[i].item()), rel=10 * tol)


def test_wave_number_limits():
    omega = torch.tensor([0.3, 1.0, 3.0], dtype=F64)
    deep = wave_number(omega, 1.0e4)
    assert torch.allclose(deep, omega**2 / G, rtol=1e-9)
    shallow = wave_number(torch.tensor([0.01, 0.05], dtype=F64), 0.5)
    c0 = math.sqrt(G * 0.5)
    assert torch.allclose(shallow, torch.tensor([0.01, 0.05], dtype=F64) / c0, rtol=1e-3)


# ---------------------------------------------------------------------------- components -------


def test_components_respect_bins_spectrum_and_spreading():
    sea = dataclasses.replace(get_sea_state("es"), n_components=256)
    wf = make_waves(sea, list(range(64)), 50.0)
    wp = 2 * math.pi / sea.tp_s
    lo, d_om = 0.5 * wp, 2.5 * wp / 256
    rel = (wf.omega - lo) / d_om - torch.arange(256, dtype=F64)
    assert bool(((rel > 0) & (rel < 1)).all())  # one frequency inside each bin
    # sum a^2/2 estimates the in-band elevation variance (~99 % of Hs^2/16).
    var = (wf.amplitude**2 / 2).sum(-1).mean().item()
    assert var == pytest.approx(0.99 * sea.hs_m**2 / 16, rel=0.03)
    # Directions follow cos^2 spreading: KS distance to F = (x + pi/2)/pi + sin(2x)/(2 pi).
    x = torch.sort((wf.direction - sea.wave_direction_rad).flatten()).values
    assert x.min() >= -math.pi / 2 and x.max() <= math.pi / 2
    cdf = (x + math.pi / 2) / math.pi + torch.sin(2 * x) / (2 * math.pi)
    n = x.numel()
    ks = torch.maximum(torch.arange(1, n + 1) / n - cdf, cdf - torch.arange(n) / n).max().item()
    assert ks < 1.63 / math.sqrt(n)  # 1 % significance


def test_long_crested_direction_is_exact():
    wf = make_waves(dataclasses.replace(one_wave(direction=-2.0), n_components=8), [1, 2], 30.0)
    assert torch.equal(wf.direction, torch.full((2, 8), -2.0, dtype=F64))


# ---------------------------------------------------------------------------- kinematics -------


@pytest.mark.parametrize("name", ["es", "ves"])
def test_orbital_matches_textbook_airy_kinematics(name, gen):
    wf = make_waves(get_sea_state(name), [3, 4, 5], torch.tensor([45.0, 52.0, 60.0]))
    pos = torch.rand(3, 5, 3, generator=gen, dtype=F64) * torch.tensor([200.0, 200.0, 70.0]) \
        - torch.tensor([0.0, 0.0, 5.0])  # includes points above the surface and below h
    t = torch.tensor([0.0, 17.3, 812.9], dtype=F64)
    vel, acc = wf.orbital(pos, t)
    ref_v, ref_a = naive_kinematics(wf, pos.numpy(), t.numpy())
    np.testing.assert_allclose(vel.numpy(), ref_v, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(acc.numpy(), ref_a, rtol=1e-9, atol=1e-12)


def test_surface_amplitude_and_depth_decay_single_component():
    h = 40.0
    wf = make_waves(one_wave(), [7], h)
    a, om = wf.amplitude.item(), wf.omega.item()
    k = k_bisect(om, h)
    period = 2 * math.pi / om
    depths = torch.linspace(0.0, h, 41, dtype=F64)
    pos = torch.stack([torch.full_like(depths, 12.0), torch.full_like(depths, -7.0), depths], -1)
    pos = pos[None]
    # Two instants a quarter period apart: |u_h|^2 + |u_h'|^2 is the squared amplitude.
    v0, _ = wf.orbital(pos, torch.tensor([3.0], dtype=F64))
    v1, _ = wf.orbital(pos, torch.tensor([3.0 + period / 4], dtype=F64))
    amp_h = torch.sqrt((v0[0, :, :2] ** 2).sum(-1) + (v1[0, :, :2] ** 2).sum(-1))
    amp_w = torch.sqrt(v0[0, :, 2] ** 2 + v1[0, :, 2] ** 2)
    assert amp_h[0].item() == pytest.approx(a * om / math.tanh(k * h), rel=1e-9)  # a w coth(kh)
    assert amp_w[0].item() == pytest.approx(a * om, rel=1e-9)
    expected_h = a * om * torch.cosh(k * (h - depths)) / math.sinh(k * h)
    torch.testing.assert_close(amp_h, expected_h, rtol=1e-9, atol=1e-12)
    assert bool((amp_h.diff() < 0).all()) and bool((amp_w.diff() < 0).all())
    assert amp_w[-1].item() < 1e-12  # no flow through the bottom


def test_rms_velocity_decays_monotonically_with_depth(gen):
    wf = make_waves(get_sea_state("es"), [11], 55.0)
    depths = torch.arange(0.0, 56.0, 5.0, dtype=F64)
    t = torch.rand(400, generator=gen, dtype=F64) * 1000.0
    rms = []
    for d in depths:
        pos = torch.tensor([[[50.0, 80.0, d.item()]]], dtype=F64)
        speed2 = [(wf.orbital(pos, ti.view(1))[0] ** 2).sum().item() for ti in t]
        rms.append(math.sqrt(sum(speed2) / len(speed2)))
    assert all(b < a for a, b in zip(rms, rms[1:])), rms


def test_phase_speed_from_zero_crossing():
    h, direction = 35.0, 0.3
    wf = make_waves(one_wave(direction=direction), [5], h)
    om = wf.omega.item()
    c_expected = om / k_bisect(om, h)
    s = torch.linspace(0.0, 400.0, 400_001, dtype=F64)  # distance along the wave direction
    pos = torch.stack([s * math.cos(direction), s * math.sin(direction),
                       torch.full_like(s, 10.0)], -1)[None]

    def crossings(t):
        u = wf.orbital(pos, torch.tensor([t], dtype=F64))[0][0, :, 0]
        i = torch.nonzero((u[:-1] < 0) & (u[1:] >= 0)).squeeze(-1)  # upward zero crossings
        return s[i] - u[i] * (s[i + 1] - s[i]) / (u[i + 1] - u[i])

    x0, x1 = crossings(20.0)[0].item(), crossings(20.5)
    x1 = x1[x1 > x0][0].item()
    assert (x1 - x0) / 0.5 == pytest.approx(c_expected, rel=1e-5)


def test_vertical_velocity_sign_is_ned(gen):
    """At the surface w_NED = -d eta/dt: water rises (w < 0) where the elevation grows."""
    wf = make_waves(get_sea_state("es"), [8, 9], 50.0)
    a, om, k, th, ph = wf.amplitude, wf.omega, wf.k, wf.direction, wf.phase
    xy = torch.rand(2, 6, 2, generator=gen, dtype=F64) * 200.0
    t = torch.tensor([4.0, 60.0], dtype=F64)

    def eta(tt):
        along = xy[..., :1] * torch.cos(th)[:, None] + xy[..., 1:] * torch.sin(th)[:, None]
        psi = k[:, None] * along - om[:, None] * tt[:, None, None] + ph[:, None]
        return (a[:, None] * torch.cos(psi)).sum(-1)

    deta_dt = (eta(t + 1e-5) - eta(t - 1e-5)) / 2e-5
    vel, _ = wf.orbital(torch.cat([xy, torch.zeros(2, 6, 1, dtype=F64)], -1), t)
    torch.testing.assert_close(vel[..., 2], -deta_dt, rtol=1e-6, atol=1e-8)
    # Under a single crest the horizontal flow goes with the wave.
    one = make_waves(one_wave(direction=1.0), [2], 50.0)
    x_crest = (one.omega * 10.0 - one.phase).item() / one.k.item()  # psi = 0 at t = 10 s
    pos = torch.tensor([[[x_crest * math.cos(1.0), x_crest * math.sin(1.0), 0.0]]], dtype=F64)
    v, _ = one.orbital(pos, torch.tensor([10.0], dtype=F64))
    assert v[0, 0, 0].item() > 0 and v[0, 0, 1].item() > 0
    assert v[0, 0, 1].item() / v[0, 0, 0].item() == pytest.approx(math.tan(1.0), rel=1e-9)


def test_acceleration_is_time_derivative_of_velocity(gen):
    wf = make_waves(get_sea_state("ves"), [21, 22], 48.0)
    pos = torch.rand(2, 3, 3, generator=gen, dtype=F64) * torch.tensor([200.0, 200.0, 48.0])
    t = torch.tensor([5.0, 333.0], dtype=F64)
    dt = 1e-4
    _, acc = wf.orbital(pos, t)
    fd = (wf.orbital(pos, t + dt)[0] - wf.orbital(pos, t - dt)[0]) / (2 * dt)
    torch.testing.assert_close(acc, fd, rtol=1e-6, atol=1e-9)


# ------------------------------------------------------------------------------- current -------


def test_ideal_sea_is_exactly_still_and_draws_nothing():
    oc = Ocean(get_sea_state("ideal"), (3, 2), 50.0)
    rng = BatchRNG(torch.arange(6).view(3, 2))
    oc.reset(rng)
    for _ in range(5):
        oc.step(0.05, rng)
    pos = torch.randn(3, 2, 4, 3) * 50.0
    vel, acc = oc.water(pos, torch.full((3, 2), 12.0))
    assert vel.shape == acc.shape == (3, 2, 4, 3)
    assert bool((vel == 0).all()) and bool((acc == 0).all())
    assert bool((rng.counter == 0).all())


def test_es_current_statistics_over_a_long_run():
    sea = get_sea_state("es")
    n_env, dt = 200, 1.0
    cur = GaussMarkovCurrent(sea, (n_env,), dtype=F64)
    rng = BatchRNG(torch.arange(n_env) + 100)
    cur.reset(rng)
    vel = torch.stack([cur.step(dt, rng).clone() for _ in range(3000)])  # [T, E, 3]
    speed = vel[..., :2].norm(dim=-1)
    assert speed.mean().item() == pytest.approx(sea.current_mean_mps, abs=0.01)
    assert speed.std().item() == pytest.approx(sea.current_std_mps, rel=0.1)
    assert speed.max().item() <= sea.current_max_mps + 1e-12 and speed.min().item() >= 0.0
    assert vel[..., 2].abs().max().item() <= sea.current_vertical_max_mps + 1e-12
    mean_dir = torch.atan2(vel[..., 1].sum(), vel[..., 0].sum()).item()
    assert mean_dir == pytest.approx(sea.current_direction_rad, abs=0.05)
    # First-order Gauss-Markov: autocorrelation exp(-mu tau) at tau = 1/mu.
    lag = round(1.0 / (sea.current_mu * dt))
    ds = speed - speed.mean()
    rho = ((ds[:-lag] * ds[lag:]).mean() / ds.var()).item()
    assert rho == pytest.approx(math.exp(-1.0), abs=0.08)
    assert torch.allclose(cur.direction_rad, torch.atan2(vel[-1, :, 1], vel[-1, :, 0]))
    # the direction wanders with its own std around the mean, the vertical part with half its bound
    # (clipped at the bound, 2 std: a few % less)
    beta = torch.atan2(vel[..., 1], vel[..., 0])
    dev = torch.remainder(beta - sea.current_direction_rad + math.pi, 2 * math.pi) - math.pi
    assert dev.std().item() == pytest.approx(sea.current_direction_std_rad, rel=0.15)
    assert vel[..., 2].std().item() == pytest.approx(0.5 * sea.current_vertical_max_mps, rel=0.15)
    assert abs(vel[..., 2].mean().item()) < 0.1 * sea.current_vertical_max_mps


def test_current_resets_draw_from_the_stationary_law():
    """A reset starts each env's current from the stationary distribution (not from the mean), so
    the first step of an episode is as varied as its last."""
    sea = get_sea_state("ves")
    cur = GaussMarkovCurrent(sea, (4000,), dtype=F64)
    cur.reset(BatchRNG(torch.arange(4000) + 7))
    v = cur.velocity_n
    speed = v[..., :2].norm(dim=-1)
    assert speed.mean().item() == pytest.approx(sea.current_mean_mps, abs=0.02)
    assert speed.std().item() == pytest.approx(sea.current_std_mps, rel=0.1)
    beta = torch.atan2(v[..., 1], v[..., 0])
    dev = torch.remainder(beta - sea.current_direction_rad + math.pi, 2 * math.pi) - math.pi
    assert dev.std().item() == pytest.approx(sea.current_direction_std_rad, rel=0.1)


def test_the_water_is_the_uniform_current_plus_the_wave_orbital_motion():
    sea = get_sea_state("es")
    oc = Ocean(sea, (3,), 50.0, dtype=F64)
    rng = BatchRNG(torch.arange(3) + 40)
    oc.reset(rng)
    oc.step(1.0, rng)
    pos = torch.tensor([[[10.0, 20.0, 5.0], [50.0, 60.0, 30.0]]], dtype=F64).expand(3, 2, 3)
    t = torch.tensor([3.0, 4.0, 5.0], dtype=F64)
    vel, acc = oc.water(pos, t)
    orb_v, orb_a = oc.waves.orbital(pos, t)
    assert orb_v.abs().max() > 0.05 and oc.current.velocity_n.abs().max() > 0.05
    torch.testing.assert_close(vel - orb_v, oc.current.velocity_n.unsqueeze(1).expand(3, 2, 3))
    torch.testing.assert_close(acc, orb_a)  # the current changes over minutes: no acceleration term


# --------------------------------------------------------------------- batch and precision -----


def _ocean_trace(seeds, dtype=F64, name="es"):
    e = len(seeds)
    oc = Ocean(get_sea_state(name), (e,), torch.linspace(45.0, 55.0, 4)[:e] if e == 4 else 50.0,
               dtype=dtype)
    rng = BatchRNG(seeds)
    oc.reset(rng)
    pos = (torch.arange(e * 2 * 3, dtype=F64).view(e, 2, 3) * 7.3 % 45.0).to(dtype)
    out = []
    for i in range(5):
        oc.step(1.0, rng)
        out.append(torch.cat(oc.water(pos, torch.full((e,), 10.0 * i, dtype=dtype)), -1))
    return torch.stack(out, 1)  # [E, T, A, 6]


def test_batch_equals_single_envs():
    seeds = [11, 22, 33, 44]
    batch = _ocean_trace(seeds)
    depths = torch.linspace(45.0, 55.0, 4)
    for e, s in enumerate(seeds):
        oc = Ocean(get_sea_state("es"), (1,), depths[e].view(1), dtype=F64)
        rng = BatchRNG([s])
        oc.reset(rng)
        pos = (torch.arange(4 * 2 * 3, dtype=F64).view(4, 2, 3) * 7.3 % 45.0)[e:e + 1]
        for i in range(5):
            oc.step(1.0, rng)
            single = torch.cat(oc.water(pos, torch.full((1,), 10.0 * i, dtype=F64)), -1)
            torch.testing.assert_close(batch[e, i], single[0], rtol=1e-12, atol=1e-12)


def test_float32_agrees_with_float64():
    seeds = [1, 2, 3, 4]
    ref = _ocean_trace(seeds, F64)
    low = _ocean_trace(seeds, torch.float32)
    assert low.dtype == torch.float32
    assert (low.double() - ref).abs().max().item() < 1e-4 * ref.abs().max().item() + 1e-5


def test_masked_reset_changes_only_masked_envs():
    sea = get_sea_state("ves")
    oc = Ocean(sea, (4,), 50.0, dtype=F64)
    rng = BatchRNG([5, 6, 7, 8])
    oc.reset(rng)
    oc.step(1.0, rng)
    pos = torch.full((4, 2, 3), 10.0, dtype=F64)
    t = torch.full((4,), 3.0, dtype=F64)
    before = torch.cat(oc.water(pos, t), -1)
    comps = [x.clone() for x in (oc.waves.omega, oc.waves.phase, oc.current.velocity_n)]
    mask = torch.tensor([True, False, True, False])
    oc.reset(rng, mask, water_depth_m=torch.full((4,), 30.0))
    after = torch.cat(oc.water(pos, t), -1)
    keep = ~mask
    assert torch.equal(after[keep], before[keep])
    assert bool((after[mask] != before[mask]).any(-1).all())
    for old, new in zip(comps, (oc.waves.omega, oc.waves.phase, oc.current.velocity_n)):
        assert torch.equal(old[keep], new[keep]) and bool((old[mask] != new[mask]).any(-1).all())
    assert oc.waves.water_depth_m.tolist() == [30.0, 50.0, 30.0, 50.0]


# ------------------------------------------------------------------------------ validation -----


def test_presets_follow_the_design():
    assert set(SEA_STATES) == {"ideal", "es", "ves"}
    ideal, es, ves = (get_sea_state(n) for n in ("ideal", "es", "ves"))
    assert ideal.hs_m == 0 and not ideal.has_current and not ideal.has_waves
    assert (es.hs_m, es.tp_s, es.current_mean_mps) == (7.5, 12.0, 0.3)
    assert (ves.hs_m, ves.tp_s, ves.current_mean_mps) == (11.5, 15.0, 0.6)
    assert 6.0 <= es.hs_m < 9.0 and 9.0 <= ves.hs_m < 14.0  # WMO code 3700 states 7 and 8


@pytest.mark.parametrize("key,value", [
    ("hs_m", -1.0), ("tp_s", 0.0), ("gamma", 0.5), ("gamma", float("nan")), ("spreading_s", 0.0),
    ("n_components", 0), ("n_components", 2.0), ("omega_min_factor", 0.0),
    ("omega_max_factor", 0.4), ("current_mean_mps", -0.1), ("current_std_mps", -1.0),
    ("current_max_mps", 0.1), ("current_mu", 0.0), ("current_direction_std_rad", -0.1),
    ("current_vertical_max_mps", -0.01), ("wave_direction_rad", float("inf")),
])
def test_bad_sea_state_values_name_the_key(key, value):
    with pytest.raises(ValueError, match=f"sea_state.{key}"):
        dataclasses.replace(get_sea_state("es"), **{key: value})


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="sea_state.*ideal.*es.*ves.*'rough'"):
        get_sea_state("rough")
    es = get_sea_state("es")
    with pytest.raises(ValueError, match="water_depth_m"):
        WaveField(es, (2,), -5.0)
    with pytest.raises(ValueError, match="water_depth_m"):
        WaveField(es, (2,), torch.tensor([50.0, 40.0, 30.0]))
    oc = Ocean(es, (2,), 50.0)
    rng = BatchRNG([1, 2])
    with pytest.raises(ValueError, match="rng.batch_shape"):
        oc.reset(BatchRNG([1, 2, 3]))
    with pytest.raises(ValueError, match="mask"):
        oc.reset(rng, torch.tensor([1, 0]))
    oc.reset(rng)
    with pytest.raises(ValueError, match="pos_n"):
        oc.water(torch.zeros(3, 2, 3), torch.zeros(3))
    with pytest.raises(ValueError, match="pos_n"):
        oc.water(torch.zeros(2, 2, 3, dtype=F64), torch.zeros(2))
    with pytest.raises(ValueError, match="dt"):
        oc.step(0.0, rng)
    with pytest.raises(ValueError, match="batch_shape"):
        Ocean(es, (-1,), 50.0)


def test_differentiable_path_matches_and_has_gradients(gen):
    wf = make_waves(get_sea_state("es"), [1, 2], 50.0)
    pos = torch.rand(2, 3, 3, generator=gen, dtype=F64) * torch.tensor([200.0, 200.0, 40.0])
    t = torch.tensor([2.0, 9.0], dtype=F64)
    vel, acc = wf.orbital(pos, t)
    p = pos.clone().requires_grad_(True)
    vel_g, acc_g = wf.orbital(p, t)
    torch.testing.assert_close(vel_g.detach(), vel, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(acc_g.detach(), acc, rtol=1e-12, atol=1e-12)
    vel_g[..., 0].sum().backward()
    eps = 1e-6
    step = torch.zeros_like(pos)
    step[..., 2] = eps
    fd = (wf.orbital(pos + step, t)[0][..., 0] - wf.orbital(pos - step, t)[0][..., 0]) / (2 * eps)
    torch.testing.assert_close(p.grad[..., 2], fd, rtol=1e-5, atol=1e-8)  # du/dz


def test_an_ocean_and_seabed_used_under_inference_mode_work_outside_it_after():
    """The wave scratch buffer and the seabed's masked reset wrote in place into tensors made under
    torch.inference_mode(): the next call outside it raised "Inplace update to inference tensor"."""
    from oceandiv.envs.data_collection import DataCollectionConfig, DataCollectionEnv
    from oceandiv.envs.baselines import GreedyPolicy

    cfg = DataCollectionConfig(episode_s=20.0)
    env = DataCollectionEnv(cfg, sea_state="ves", batch_size=(2,), seed=1)
    policy = GreedyPolicy(cfg)
    with torch.inference_mode():
        td = env.step(policy(env.reset()))["next"]
    td = env.step(policy(td.clone()))["next"]  # the waves' scratch buffer
    env.reset(td.clone().set("_reset", torch.tensor([[True], [False]])))  # the seabed's masked reset
    assert torch.isfinite(env.vehicles.eta).all()
