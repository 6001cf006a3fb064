"""Tracking metrics on hand-made signals with known overshoot, settling time and total variation,
and the streaming TrackingStats against the trajectory functions."""
import math

import pytest
import torch

from oceandiv.control.metrics import (
    TrackingStats,
    error_stats,
    overshoot_pct,
    settling_time,
    step_response_metrics,
    total_variation,
)

D = torch.float64


def _second_order_error(zeta, wn, dt, T):
    """Error 1 - y of the unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2) (Ogata 2010, eq. 5-10)."""
    time = torch.arange(int(round(T / dt)), dtype=D) * dt
    wd = wn * math.sqrt(1 - zeta**2)
    y = 1 - torch.exp(-zeta * wn * time) / math.sqrt(1 - zeta**2) * torch.sin(wd * time + math.acos(zeta))
    return 1 - y


def test_first_order_response_settling_time_and_no_overshoot():
    tau, dt, e0 = 2.0, 0.01, 3.0
    time = torch.arange(3000, dtype=D) * dt
    err = e0 * torch.exp(-time / tau)
    # |e| <= 0.02 e0 from t = tau ln 50 on; the first sample at or after it:
    expected = math.ceil(tau * math.log(50.0) / dt - 1e-9) * dt
    m = step_response_metrics(err, dt)
    assert m["settling_time_s"].item() == pytest.approx(expected, abs=1e-12)
    assert m["overshoot_pct"].item() == 0.0
    assert settling_time(err, 0.5, dt).item() == pytest.approx(math.ceil(tau * math.log(6.0) / dt) * dt)


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_second_order_overshoot_matches_closed_form(zeta):
    err = _second_order_error(zeta, wn=1.0, dt=0.001, T=40.0)
    closed = 100.0 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))  # Ogata (2010) eq. 5-21
    assert overshoot_pct(err).item() == pytest.approx(closed, abs=1e-3)
    # A step downwards (error starting negative) overshoots by the same amount.
    assert overshoot_pct(-2.0 * err).item() == pytest.approx(closed, abs=1e-3)


def test_settling_time_against_a_brute_force_scan():
    dt = 0.01
    err = _second_order_error(0.3, wn=1.5, dt=dt, T=30.0)
    tol = 0.05
    last_out = max(k for k in range(len(err)) if abs(err[k].item()) > tol)
    assert settling_time(err, tol, dt).item() == pytest.approx((last_out + 1) * dt, abs=1e-12)


def test_settling_edge_cases_and_batching():
    dt = 0.5
    err = torch.tensor([[1.0, 0.01, 1.0], [0.5, 0.01, 0.0], [0.01, 0.01, 0.2], [0.01, 0.01, 0.3]], dtype=D)
    ts = settling_time(err, 0.1, dt)
    assert ts.tolist() == [1.0, 0.0, math.inf]  # settles at sample 2 / inside from the start / never
    ts_tensor_tol = settling_time(err, torch.tensor([0.6, 0.001, 0.5], dtype=D), dt)
    assert ts_tensor_tol.tolist() == [0.5, math.inf, 0.5]
    with pytest.raises(ValueError, match="dt must be"):
        settling_time(err, 0.1, 0.0)
    with pytest.raises(ValueError, match="time-major"):
        settling_time(torch.zeros(0), 0.1, dt)


def test_overshoot_with_explicit_step_and_batched_columns():
    err = torch.tensor([[2.0, -1.0], [0.5, 0.2], [-0.3, 0.1], [0.0, 0.0]], dtype=D)
    torch.testing.assert_close(overshoot_pct(err), torch.tensor([15.0, 20.0], dtype=D))
    # With a given step of +4 for both columns, column 1 starts 1 past the reference: 25 %.
    torch.testing.assert_close(overshoot_pct(err, 4.0), torch.tensor([7.5, 25.0], dtype=D))
    # a channel without a step has no overshoot: NaN, not a number that looks measured
    assert overshoot_pct(torch.zeros(4, 2, dtype=D)).isnan().all()


def test_total_variation_of_known_signals():
    n, a = 11, 0.3
    alternating = a * torch.tensor([(-1.0) ** k for k in range(n)], dtype=D)
    assert total_variation(alternating).item() == pytest.approx(2 * a * (n - 1))
    ramp = torch.linspace(-1.0, 2.0, 50, dtype=D)
    assert total_variation(ramp).item() == pytest.approx(3.0)
    u = torch.stack((alternating, torch.zeros(n, dtype=D)), -1).unsqueeze(1).expand(n, 3, 2)
    tv = total_variation(u)
    assert tv.shape == (3, 2)
    torch.testing.assert_close(tv, torch.tensor([[2 * a * (n - 1), 0.0]] * 3, dtype=D))
    assert total_variation(torch.ones(1, dtype=D)).item() == 0.0


def test_error_stats_by_hand():
    s = error_stats(torch.tensor([3.0, -4.0, 3.0, -4.0], dtype=D))
    assert s["mean"].item() == pytest.approx(3.5)  # mean |e|
    assert s["std"].item() == pytest.approx(0.5)  # population std of |e|
    assert s["mse"].item() == pytest.approx(12.5)
    with pytest.raises(ValueError, match="band must be"):
        step_response_metrics(torch.ones(3, dtype=D), 0.05, band=-0.1)


def test_tracking_stats_streaming_equals_trajectory_functions_with_masked_reset():
    gen = torch.Generator().manual_seed(7)
    T, B, cut = 60, 4, 25
    yaw = torch.randn(T, B, generator=gen, dtype=D) * 0.1
    depth = torch.randn(T, B, generator=gen, dtype=D)
    fins = torch.randn(T, B, 2, generator=gen, dtype=D) * 0.2
    stats = TrackingStats()
    assert stats.compute() == {}
    mask = torch.tensor([True, False, True, False])
    for k in range(T):
        if k == cut:
            stats.reset(mask)
        stats.update(yaw[k], depth[k], fins[k])
    out = stats.compute()
    for b in range(B):
        start = cut if mask[b] else 0
        ys, ds = error_stats(yaw[start:, b]), error_stats(depth[start:, b])
        for key in ("mean", "std", "mse"):
            assert out[f"yaw_{key}"][b].item() == pytest.approx(ys[key].item(), rel=1e-9, abs=1e-12)
            assert out[f"depth_{key}"][b].item() == pytest.approx(ds[key].item(), rel=1e-9, abs=1e-12)
        tv = total_variation(fins[start:, b])
        assert out["rudder_tv"][b].item() == pytest.approx(tv[0].item(), rel=1e-12)
        assert out["stern_tv"][b].item() == pytest.approx(tv[1].item(), rel=1e-12)
        assert out["steps"][b].item() == T - start
    stats.reset(torch.tensor([False, True, False, False]))
    after = stats.compute()
    assert math.isnan(after["yaw_mean"][1].item()) and after["rudder_tv"][1].item() == 0.0
    assert after["yaw_mean"][0].item() == out["yaw_mean"][0].item()
    stats.reset()
    assert bool(stats.compute()["steps"].eq(0).all())


def test_tracking_stats_moving_only_statistics_are_those_of_the_moving_steps():
    gen = torch.Generator().manual_seed(3)
    T, B = 50, 3
    yaw = torch.randn(T, B, generator=gen, dtype=D) * 0.1
    depth = torch.randn(T, B, generator=gen, dtype=D)
    fins = torch.randn(T, B, 2, generator=gen, dtype=D) * 0.2
    moving = torch.rand(T, B, generator=gen) < 0.6
    moving[:, 2] = True  # always under way: the same as the all-steps statistics
    stats = TrackingStats()
    for k in range(T):
        stats.update(yaw[k], depth[k], fins[k], moving[k])
    out = stats.compute()
    for b in range(B):
        sel = moving[:, b]
        ys, ds, ya, da = error_stats(yaw[sel, b]), error_stats(depth[sel, b]), error_stats(yaw[:, b]), error_stats(depth[:, b])
        assert out["steps_moving"][b].item() == int(sel.sum()) and out["steps"][b].item() == T
        for key in ("mean", "std", "mse"):
            assert out[f"yaw_{key}_moving"][b].item() == pytest.approx(ys[key].item(), rel=1e-9)
            assert out[f"depth_{key}_moving"][b].item() == pytest.approx(ds[key].item(), rel=1e-9)
            assert out[f"yaw_{key}"][b].item() == pytest.approx(ya[key].item(), rel=1e-9)  # every step still counts
            assert out[f"depth_{key}"][b].item() == pytest.approx(da[key].item(), rel=1e-9)
        assert out["rudder_tv"][b].item() == pytest.approx(total_variation(fins[:, b])[0].item(), rel=1e-12)
    assert out["yaw_mean_moving"][0] != out["yaw_mean"][0]
    stats.reset(torch.tensor([True, False, False]))
    assert stats.compute()["steps_moving"].tolist() == [0, int(moving[:, 1].sum()), T]
    # a row at rest keeps a non-finite error out of its moving statistics (a 0/1 weight would not)
    stats.update(yaw[0].clone().fill_(math.inf), depth[0], fins[0], torch.tensor([False, True, True]))
    after = stats.compute()
    assert math.isinf(after["yaw_mean"][0].item()) and after["steps_moving"][0].item() == 0
    assert math.isnan(after["yaw_mean_moving"][0].item())  # no moving step since the reset: 0 / 0
    stats.reset(torch.tensor([True, False, False]))
    stats.update(yaw[1].clone().fill_(math.inf), depth[1], fins[1], torch.tensor([False, True, True]))
    stats.update(yaw[2], depth[2], fins[2], torch.tensor([True, True, True]))
    assert stats.compute()["yaw_mean_moving"][0].item() == pytest.approx(abs(yaw[2, 0].item()))
    with pytest.raises(ValueError, match=r"moving must have the batch shape \(3,\), got \(2,\)"):
        stats.update(yaw[0], depth[0], fins[0], moving[0, :2])


def test_tracking_stats_std_survives_float32_cancellation_over_an_episode():
    # 20,000 float32 steps (1000 s at 20 Hz) of an error 10 +- 0.001: E[e^2] - E[|e|]^2 = 1e-6 is below
    # float32's resolution of E[e^2] = 100, so float32 sums would give a std of 0 or of a few 1e-3
    gen = torch.Generator().manual_seed(0)
    T, B = 20000, 3
    yaw = (10.0 + 0.001 * torch.randn(T, B, generator=gen, dtype=torch.float64)).float()
    depth = (-4.0 + 0.01 * torch.randn(T, B, generator=gen, dtype=torch.float64)).float()
    fins = (0.3 + 1e-4 * torch.randn(T, B, 2, generator=gen, dtype=torch.float64)).float()
    stats = TrackingStats()
    for k in range(T):
        stats.update(yaw[k], depth[k], fins[k])
    out = stats.compute()
    assert out["yaw_std"].dtype == torch.float32 and out["steps"].dtype == torch.float32
    ys, ds = error_stats(yaw.double()), error_stats(depth.double())
    torch.testing.assert_close(out["yaw_std"].double(), ys["std"], rtol=1e-4, atol=0.0)
    torch.testing.assert_close(out["depth_std"].double(), ds["std"], rtol=1e-4, atol=0.0)
    torch.testing.assert_close(out["yaw_mean"].double(), ys["mean"], rtol=1e-6, atol=0.0)
    torch.testing.assert_close(out["rudder_tv"].double(), total_variation(fins.double())[..., 0], rtol=1e-5, atol=0.0)


def test_tracking_stats_rejects_bad_shapes():
    stats = TrackingStats()
    with pytest.raises(ValueError, match="fin_cmd must have shape"):
        stats.update(torch.zeros(3), torch.zeros(3), torch.zeros(3))
    stats.update(torch.zeros(3), torch.zeros(3), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="batch shape"):
        stats.reset(torch.zeros(2, dtype=torch.bool))
