"""Low-level controllers (S-surface, PID, SMC) and the autopilot: laws against hand-computed values,
anti-windup, sign conventions, masked resets, batching, dtypes, config validation, and closed-loop
heading / depth steps on the REMUS 100 in still water."""
import math

import pytest
import torch

from oceandiv.control.autopilot import CONTROLLERS, Autopilot, build_autopilot, build_controller, make_controller
from oceandiv.control.metrics import overshoot_pct, settling_time, total_variation
from oceandiv.control.pid import PIDConfig, PIDController
from oceandiv.control.s_surface import SSurfaceConfig, SSurfaceController
from oceandiv.control.smc import SMCConfig, SMCController
from oceandiv.physics.kinematics import wrap_angle
from oceandiv.physics.remus100 import Remus100, VehicleState

D = torch.float64
NAMES = sorted(CONTROLLERS)
FIN = math.radians(15.0)


def t(*x):
    return torch.tensor(x, dtype=D)


# ------------------------------------------------------------------------------------ S-surface
def test_s_surface_module_matches_eq8_for_zero_du():
    ctrl = SSurfaceController(disturbance="none")  # Table I gains: yaw (2, 1), depth (1, 1)
    gen = torch.Generator().manual_seed(0)
    e = (torch.rand(50, 2, generator=gen, dtype=D) - 0.5) * 6
    e_dot = (torch.rand(50, 2, generator=gen, dtype=D) - 0.5) * 4
    got = ctrl(e, e_dot)
    zeta = [(2.0, 1.0), (1.0, 1.0)]
    for i in range(50):
        for c in range(2):
            x = zeta[c][0] * e[i, c].item() + zeta[c][1] * e_dot[i, c].item()
            assert got[i, c].item() == pytest.approx(2.0 / (1.0 + math.exp(-x)) - 1.0, abs=1e-12)


def test_s_surface_integral_estimate_closed_form_band_and_bound():
    g, tau, dt = (0.4, 0.2), 5.0, 0.05
    ctrl = SSurfaceController(du_gain=g, du_tau_s=tau, du_band=(0.1, 1.0), du_limit=(1.0, 1.0), dt=dt)
    e = t(0.05, 0.5)  # inside both bands
    z = torch.zeros(2, dtype=D)
    n = 40
    for _ in range(n):
        u = ctrl(e, z)
    a = math.exp(-dt / tau)
    for c in range(2):
        du = g[c] * dt * e[c].item() * (1 - a**n) / (1 - a)  # geometric sum of the leaky integral
        assert ctrl.disturbance_estimate[c].item() == pytest.approx(du, rel=1e-12)
        bare = math.tanh(0.5 * (2.0, 1.0)[c] * e[c].item())
        assert u[c].item() == pytest.approx(bare + du, rel=1e-12)
    # Outside the band nothing is integrated (the leak still acts) ...
    before = ctrl.disturbance_estimate.clone()
    ctrl(t(0.5, 5.0), z)
    torch.testing.assert_close(ctrl.disturbance_estimate, before * a)
    # ... and inside it the estimate saturates at du_limit.
    ctrl = SSurfaceController(du_gain=(100.0, 100.0), du_limit=(0.15, 0.25), du_band=(1.0, 1.0))
    for _ in range(100):
        ctrl(t(-0.5, 0.5), z)
    torch.testing.assert_close(ctrl.disturbance_estimate, t(-0.15, 0.25))


# ------------------------------------------------------------------------------------------ PID
def test_pid_matches_hand_computed_parallel_form():
    kp, ki, kd, dt = (0.8, 0.3), (0.5, 0.2), (0.4, 0.6), 0.05
    ctrl = PIDController(kp=kp, ki=ki, kd=kd, integral_limit=(10.0, 10.0), dt=dt)
    gen = torch.Generator().manual_seed(1)
    e = (torch.rand(30, 2, generator=gen, dtype=D) - 0.5) * 0.4
    e_dot = (torch.rand(30, 2, generator=gen, dtype=D) - 0.5) * 0.4
    acc = [0.0, 0.0]
    for k in range(30):
        u = ctrl(e[k], e_dot[k])
        for c in range(2):
            acc[c] += e[k, c].item() * dt
            ref = kp[c] * e[k, c].item() + ki[c] * acc[c] + kd[c] * e_dot[k, c].item()
            assert u[c].item() == pytest.approx(ref, abs=1e-12)


def test_pid_integral_clamp_bounds_the_integral_contribution():
    ctrl = PIDController(kp=(0.0, 0.0), ki=(1.0, 2.0), kd=(0.0, 0.0), integral_limit=(0.3, 0.5))
    z = torch.zeros(2, dtype=D)
    for _ in range(400):  # 20 s of constant error: an unclamped integral would reach ki * 2.0
        u = ctrl(t(0.1, -0.1), z)
    torch.testing.assert_close(u, t(0.3, -0.5))
    torch.testing.assert_close(ctrl.integral, t(0.3, -0.25))


def test_pid_conditional_integration_freezes_only_when_saturated_in_direction_of_error():
    ctrl = PIDController(kp=(5.0, 5.0), ki=(1.0, 1.0), kd=(0.0, 0.0), integral_limit=(1.0, 1.0))
    z = torch.zeros(2, dtype=D)
    for _ in range(200):  # kp e = 5: saturated, error pushing further
        u = ctrl(t(1.0, -1.0), z)
    torch.testing.assert_close(u, t(1.0, -1.0))
    torch.testing.assert_close(ctrl.integral, torch.zeros(2, dtype=D))
    # When the error reverses, the command follows at once (no wound-up integral to discharge).
    torch.testing.assert_close(ctrl(t(-0.1, 0.1), z), t(-0.5 - 0.005, 0.5 + 0.005))
    # Saturated by the derivative against the error: the integrator keeps integrating.
    ctrl = PIDController(kp=(0.0, 0.0), ki=(1.0, 1.0), kd=(10.0, 10.0), integral_limit=(1.0, 1.0))
    ctrl(t(0.1, 0.1), t(-1.0, -1.0))
    torch.testing.assert_close(ctrl.integral, t(0.005, 0.005))


# ------------------------------------------------------------------------------------------ SMC
def test_smc_sign_behaviour_and_boundary_layer():
    cfg = dict(lam=(2.0, 1.0), k_eq=(0.5, 0.2), k_sw=(0.1, 0.3))
    ctrl = SMCController(**cfg)
    e, e_dot = t(0.1, -0.5), t(0.05, 0.2)  # s = (0.25, -0.3)
    torch.testing.assert_close(ctrl.sliding_variable(e, e_dot), t(0.25, -0.3))
    torch.testing.assert_close(ctrl(e, e_dot), t(0.5 * 0.25 + 0.1, -0.2 * 0.3 - 0.3))
    # A tiny s of either sign still gets the full switching gain (the plain discontinuous law) ...
    torch.testing.assert_close(ctrl(t(1e-9, -1e-9), t(0.0, 0.0)), t(0.1 + 1e-9, -0.3 - 2e-10))
    # ... while the boundary layer scales it by s / phi inside the layer.
    sat = SMCController(**cfg, switching="sat", phi=(0.5, 1.0))
    torch.testing.assert_close(sat(e, e_dot), t(0.5 * 0.25 + 0.1 * 0.5, -0.2 * 0.3 - 0.3 * 0.3))
    torch.testing.assert_close(sat(t(1.0, -2.0), t(0.0, 0.0)), t(1.0, -0.2 * 2 - 0.3))


def test_smc_integral_variant_adds_clamped_error_integral():
    ctrl = SMCController(
        lam=(0.0, 0.0), k_eq=(1.0, 1.0), k_sw=(0.0, 0.0), lam_i=(2.0, 4.0), integral_limit=(0.1, 0.1)
    )
    z = torch.zeros(2, dtype=D)
    u = ctrl(t(0.2, 1.0), z)
    torch.testing.assert_close(u, t(2.0 * 0.2 * 0.05, 0.1))  # depth: 4 * 1.0 * 0.05 clamped to 0.1
    for _ in range(100):
        u = ctrl(t(0.2, -0.2), z)
    torch.testing.assert_close(u, t(0.1, -0.1))


@pytest.mark.parametrize("name", NAMES)
def test_each_law_steers_a_toy_plant_to_the_reference(name):
    """y'' = b u - c y' with b > 0 (the positive-command convention): every law must reach y_ref."""
    ctrl = make_controller(name)
    dt, b, c = 0.05, 0.5, 0.5
    y = torch.zeros(2, dtype=D)
    v = torch.zeros(2, dtype=D)
    ref = t(0.5, 3.0)
    for _ in range(2400):
        u = ctrl(ref - y, -v)
        v = v + dt * (b * u - c * v)
        y = y + dt * v
    assert (ref - y).abs().max().item() < 0.05


# --------------------------------------------------------------------- common module behaviour
def _drive(ctrl, e, e_dot):
    return torch.stack([ctrl(e[k], e_dot[k]) for k in range(e.shape[0])])


def _inputs(shape, steps=40, seed=3, dtype=D):
    gen = torch.Generator().manual_seed(seed)
    scale = torch.tensor([0.3, 3.0], dtype=D)  # rad, m
    e = (torch.rand(steps, *shape, 2, generator=gen, dtype=D) - 0.5) * scale
    e_dot = (torch.rand(steps, *shape, 2, generator=gen, dtype=D) - 0.5) * 0.2
    return e.to(dtype), e_dot.to(dtype)


STATEFUL = {
    "s_surface": dict(du_band=(1.0, 10.0), du_gain=(0.5, 0.5)),
    "pid": dict(ki=(0.5, 0.5)),
    "smc": dict(lam_i=(0.5, 0.5)),
}


@pytest.mark.parametrize("name", NAMES)
def test_batch_equals_per_row(name):
    e, e_dot = _inputs((2, 3))
    batched = _drive(make_controller(name, **STATEFUL[name]), e, e_dot)
    for i in range(2):
        for j in range(3):
            row = _drive(make_controller(name, **STATEFUL[name]), e[:, i, j], e_dot[:, i, j])
            torch.testing.assert_close(batched[:, i, j], row, atol=1e-14, rtol=0)


def _two_driven(name, e, e_dot, steps):
    """Two identical controllers, each driven through the first ``steps`` inputs."""
    pair = make_controller(name, **STATEFUL[name]), make_controller(name, **STATEFUL[name])
    for ctrl in pair:
        _drive(ctrl, e[:steps], e_dot[:steps])
    return pair


@pytest.mark.parametrize("name", NAMES)
def test_reset_by_mask_resets_only_masked_rows(name):
    e, e_dot = _inputs((3,), steps=30)
    ctrl, untouched = _two_driven(name, e, e_dot, 20)
    ctrl.reset(torch.tensor([True, False, True]))
    after = _drive(ctrl, e[20:], e_dot[20:])
    kept = _drive(untouched, e[20:], e_dot[20:])
    fresh = _drive(make_controller(name, **STATEFUL[name]), e[20:], e_dot[20:])
    torch.testing.assert_close(after[:, 1], kept[:, 1], atol=0, rtol=0)
    torch.testing.assert_close(after[:, [0, 2]], fresh[:, [0, 2]], atol=0, rtol=0)
    assert not torch.allclose(kept[:, 0], fresh[:, 0])  # the state did matter
    with pytest.raises(ValueError, match="batch shape"):
        ctrl.reset(torch.tensor([True, False]))


def _law_state(ctrl):
    return (ctrl.disturbance_estimate if isinstance(ctrl, SSurfaceController) else ctrl.integral).clone()


@pytest.mark.parametrize("name", NAMES)
def test_inactive_rows_hold_the_law_state(name):
    e, e_dot = _inputs((3,), steps=20)
    ctrl, free = _two_driven(name, e, e_dot, 10)
    before = _law_state(ctrl)
    active = torch.tensor([True, False, True])
    for k in range(10, 20):
        ctrl(e[k], e_dot[k], active)
        free(e[k], e_dot[k])
    held = _law_state(ctrl)
    torch.testing.assert_close(held[1], before[1], atol=0, rtol=0)
    torch.testing.assert_close(held[[0, 2]], _law_state(free)[[0, 2]], atol=0, rtol=0)
    assert not torch.equal(_law_state(free)[1], before[1])  # without the mask it would have moved


@pytest.mark.parametrize("name", NAMES)
def test_float64_and_float32_agree(name):
    e64, d64 = _inputs((4,), dtype=torch.float64)
    ctrl64, surface = make_controller(name, **STATEFUL[name]), []
    out = []
    for k in range(e64.shape[0]):
        if name == "smc":  # the surface the step switches on: this controller's, with its integral
            surface.append(ctrl64.sliding_variable(e64[k], d64[k]))
        out.append(ctrl64(e64[k], d64[k]))
    out64 = torch.stack(out)
    out32 = _drive(make_controller(name, **STATEFUL[name]), e64.float(), d64.float())
    assert out64.dtype == torch.float64 and out32.dtype == torch.float32
    # SMC's sign(s) may flip where |s| ~ float32 eps; compare away from the switching surface.
    keep = torch.stack(surface).abs() > 1e-5 if name == "smc" else torch.ones_like(out64, dtype=torch.bool)
    torch.testing.assert_close(out32.double()[keep], out64[keep], atol=1e-5, rtol=0)
    assert out64.abs().max() <= 1.0


BAD = [
    ("pid", dict(kp=(-1.0, 1.0)), "controller.yaw.kp must be >= 0"),
    ("pid", dict(ki=(0.1, math.nan)), "controller.depth.ki must be finite"),
    ("pid", dict(kd=(1.0, 2.0, 3.0)), "controller.kd must have 2 entries"),
    ("pid", dict(integral_limit=(0.1, -0.1)), "controller.depth.integral_limit must be >= 0"),
    ("pid", dict(dt=0.0), "controller.dt must be"),
    ("s_surface", dict(zeta1=(math.inf, 1.0)), "controller.yaw.zeta1 must be finite"),
    ("s_surface", dict(zeta2="ab"), "controller.zeta2 must be a .yaw, depth. pair"),
    ("s_surface", dict(disturbance="kalman"), "controller.disturbance must be one of"),
    ("s_surface", dict(du_tau_s=-1.0), "controller.du_tau_s must be a number > 0"),
    ("s_surface", dict(du_tau_s=True), r"controller.du_tau_s must be a number > 0 \(inf for no leak\), got True"),
    ("s_surface", dict(du_tau_s="60"), r"controller.du_tau_s must be a number > 0 \(inf for no leak\), got '60'"),
    ("s_surface", dict(du_tau_s=math.nan), "controller.du_tau_s must be a number > 0"),
    ("pid", dict(kp="12"), r"controller.kp must be a \(yaw, depth\) pair of numbers, got '12'"),
    ("smc", dict(phi=(0.0, 0.1)), "controller.yaw.phi must be > 0"),
    ("smc", dict(k_sw=(0.1,)), "controller.k_sw must have 2 entries"),
    ("smc", dict(switching="tanh"), "controller.switching must be one of"),
    ("smc", dict(gain=1.0), "controller.gain is not a smc setting"),
]


@pytest.mark.parametrize("name,kwargs,match", BAD)
def test_bad_configs_are_rejected_naming_the_key(name, kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_controller(name, **kwargs)


def test_factory_names_and_mapping_configs():
    with pytest.raises(ValueError, match=r"controller.name must be one of \['pid', 's_surface', 'smc'\]"):
        make_controller("lqr")
    with pytest.raises(ValueError, match="controller.name is required"):
        build_controller({"kp": [1.0, 1.0]})
    ctrl = build_controller({"name": "pid", "kp": [2.0, 3.0]})  # lists, as Hydra passes them
    assert isinstance(ctrl, PIDController) and ctrl.config.kp == (2.0, 3.0)
    assert isinstance(make_controller("s_surface"), SSurfaceController)
    assert isinstance(make_controller("smc"), SMCController)
    assert SSurfaceConfig().zeta1 == (2.0, 1.0) and SSurfaceConfig().zeta2 == (1.0, 1.0)  # Table I
    assert SMCConfig().switching == "sign"  # the plain switching term by default
    assert PIDConfig(kp=[1, 2]).kp == (1.0, 2.0)
    ap = build_autopilot({"name": "smc", "dt": 0.1})
    assert ap.dt == 0.1 and isinstance(ap.controller, SMCController)


# ------------------------------------------------------------------------------------ autopilot
def _state(n, psi=0.0, z=20.0, theta=0.0, u=2.0, q=0.0, r=0.0, rpm=1000.0):
    eta = torch.zeros(n, 6, dtype=D)
    nu = torch.zeros(n, 6, dtype=D)
    eta[:, 2], eta[:, 4], eta[:, 5] = z, theta, psi
    nu[:, 0], nu[:, 4], nu[:, 5] = u, q, r
    act = torch.zeros(n, 3, dtype=D)
    act[:, 2] = rpm
    return VehicleState(eta, nu, act)


def test_autopilot_signs_scaling_and_wrapping():
    ap = Autopilot(make_controller("s_surface", disturbance="none"), pitch_gain=0.0, pitch_rate_gain=0.0)
    st = _state(1)
    cmd = ap(st, t(0.1), t(20.5), t(1000.0))
    assert cmd.shape == (1, 3) and cmd.dtype == D
    assert cmd[0, 0].item() == pytest.approx(math.tanh(0.5 * 2.0 * 0.1) * FIN, rel=1e-12)  # turn to starboard
    assert cmd[0, 1].item() == pytest.approx(math.tanh(0.5 * 0.5) * FIN, rel=1e-12)  # dive
    # Across the +-pi seam: psi = 179 deg, reference -179 deg is 2 deg to starboard.
    ap.reset()
    a = ap(_state(1, psi=math.radians(179.0)), t(math.radians(-179.0)), t(20.0), t(1000.0))
    ap.reset()
    b = ap(_state(1), t(math.radians(2.0)), t(20.0), t(1000.0))
    torch.testing.assert_close(a[:, 0], b[:, 0])
    assert a[0, 0] > 0
    # Saturated commands sit exactly at the fin limit (PID: the S-surface only tends to it).
    ap = Autopilot(make_controller("pid"), pitch_gain=0.0, pitch_rate_gain=0.0)
    sat = ap(_state(1), t(3.0), t(80.0), t(1000.0))
    assert sat[0, 0].item() == pytest.approx(FIN) and sat[0, 1].item() == pytest.approx(FIN)


def test_autopilot_depth_rate_and_inner_pitch_term():
    theta, q, u = 0.1, -0.05, 2.0
    ap = Autopilot(make_controller("s_surface", disturbance="none"), pitch_gain=1.5, pitch_rate_gain=1.0)
    cmd = ap(_state(1, theta=theta, q=q, u=u), t(0.0), t(20.0), t(1000.0))
    z_dot = -u * math.sin(theta)  # nose up at speed: climbing
    expected = (math.tanh(0.5 * (1.0 * 0.0 + 1.0 * -z_dot)) + 1.5 * theta + 1.0 * q) * FIN
    assert cmd[0, 1].item() == pytest.approx(expected, rel=1e-12)
    assert cmd[0, 0].item() == 0.0


def test_autopilot_error_rates_are_the_heading_and_heave_rates():
    """e_dot = (-psi_dot, -z_dot) with psi_dot = (q sin(phi) + r cos(phi)) / cos(theta) (Fossen 2021
    eq. 2.41, not the body rate r) and z_dot = -u sin(theta) + cos(theta)(v sin(phi) + w cos(phi))
    (third row of R(Theta) nu, eq. 2.18), at a general attitude and body velocity."""
    seen = {}

    class Spy:
        dt = 0.05

        def __call__(self, error, error_rate, active):
            seen["e"], seen["e_dot"] = error.clone(), error_rate.clone()
            return torch.zeros_like(error)

        def reset(self, mask=None):
            pass

    ap = Autopilot(Spy(), pitch_gain=0.0, pitch_rate_gain=0.0)
    st = _state(1, psi=3.0, z=20.0, theta=0.1, u=2.0, q=-0.04, r=0.05)
    phi, v, w = 0.2, 0.1, 0.3
    st.eta[:, 3], st.nu[:, 1], st.nu[:, 2] = phi, v, w
    ap(st, t(-3.0), t(22.0), t(1000.0))
    psi_dot = (-0.04 * math.sin(phi) + 0.05 * math.cos(phi)) / math.cos(0.1)
    z_dot = -2.0 * math.sin(0.1) + math.cos(0.1) * (v * math.sin(phi) + w * math.cos(phi))
    torch.testing.assert_close(seen["e_dot"], torch.tensor([[-psi_dot, -z_dot]], dtype=D), rtol=1e-12, atol=1e-12)
    # yaw error wrapped the short way round (-3 - 3 = -6 rad is +0.28 rad), depth error ref - z
    torch.testing.assert_close(seen["e"], torch.tensor([[2 * math.pi - 6.0, 2.0]], dtype=D), rtol=1e-12, atol=1e-12)


def test_autopilot_rpm_rate_limit_clip_and_reset():
    ap = Autopilot(make_controller("pid"), rpm_rate_limit=500.0, rpm_limits=(0.0, 1525.0))
    st = _state(2, rpm=1000.0)
    ref = t(2000.0, 0.0)
    seen = [ap(st, t(0.0, 0.0), t(20.0, 20.0), ref)[:, 2] for _ in range(30)]
    torch.testing.assert_close(seen[0], t(1025.0, 975.0))  # 500 rpm/s * 0.05 s from the actual rpm
    torch.testing.assert_close(seen[9], t(1250.0, 750.0))
    torch.testing.assert_close(seen[-1], t(1525.0, 250.0))  # clipped at the 1525 rpm limit
    ap.reset(torch.tensor([False, True]))
    nxt = ap(_state(2, rpm=400.0), t(0.0, 0.0), t(20.0, 20.0), ref)[:, 2]
    torch.testing.assert_close(nxt, t(1525.0, 375.0))  # reset row restarts from the vehicle's rpm


@pytest.mark.parametrize("name", NAMES)
def test_autopilot_holds_the_law_state_while_the_propeller_is_stopped(name):
    """Under way, then row 0's rpm reference drops to 0: its law integrates while the rate limiter
    ramps the command down, and holds its state exactly once the command is 0; row 1 keeps going.
    A stopped vehicle cannot correct its errors, so its law must not wind up."""
    def run(hold):
        ap = Autopilot(make_controller(name, **STATEFUL[name]), hold_when_stopped=hold)
        st, e_ref = _state(2, rpm=1000.0), (t(0.01, 0.01), t(20.02, 20.02))  # below every clamp
        for _ in range(10):
            ap(st, *e_ref, t(1000.0, 1000.0))
        seen = []
        for _ in range(60):  # 1000 rpm at 500 rpm/s: the command reaches 0 after 40 periods
            ap(st, *e_ref, t(0.0, 1000.0))
            seen.append((ap._rpm[0].item(), _law_state(ap.controller)))
        return seen

    seen = run(True)
    ramp = [state for rpm, state in seen if rpm > 0]
    stopped = [state for rpm, state in seen if rpm == 0]
    assert len(ramp) == 39 and len(stopped) == 21
    assert not torch.equal(ramp[0][0], ramp[-1][0])  # integrating while the command ramps down
    for state in stopped:
        torch.testing.assert_close(state[0], stopped[0][0], atol=0, rtol=0)
    assert not torch.equal(stopped[0][1], stopped[-1][1])  # the row under way goes on integrating
    free = run(False)  # the old behaviour: row 0 integrates regardless
    assert not torch.equal(free[-1][1][0], free[39][1][0])


def test_a_two_argument_law_runs_without_the_hold():
    """A custom law written for (e, e_dot) only still runs with hold_when_stopped=False."""
    class TwoArgs:
        dt = 0.05

        def __call__(self, error, error_rate):
            return torch.full_like(error, 0.5)

        def reset(self, mask=None):
            pass

    ap = Autopilot(TwoArgs(), pitch_gain=0.0, pitch_rate_gain=0.0, hold_when_stopped=False)
    assert ap(_state(1), t(0.1), t(20.0), t(1000.0))[0, 0].item() == pytest.approx(0.5 * FIN)
    with pytest.raises(TypeError):
        Autopilot(TwoArgs())(_state(1), t(0.1), t(20.0), t(1000.0))


def test_autopilot_rejects_bad_settings():
    with pytest.raises(ValueError, match="autopilot.hold_when_stopped must be true or false, got 'no'"):
        Autopilot(make_controller("pid"), hold_when_stopped="no")
    with pytest.raises(ValueError, match=r"autopilot.dt \(0.1\) must equal controller.dt"):
        Autopilot(make_controller("pid"), dt=0.1)
    with pytest.raises(ValueError, match="autopilot.fin_limit_rad"):
        Autopilot(make_controller("pid"), fin_limit_rad=-0.1)
    with pytest.raises(ValueError, match="autopilot.rpm_limits"):
        Autopilot(make_controller("pid"), rpm_limits=(1525.0, 0.0))
    with pytest.raises(ValueError, match="autopilot.pitch_gain"):
        Autopilot(make_controller("pid"), pitch_gain=math.nan)


# ---------------------------------------------------------------- closed loop on the REMUS 100
RPM, U0, Z0, T_S = 1300.0, 2.18, 20.0, 60.0  # 2.18 m/s is the still-water speed at 1300 rpm
YAW_STEP, DEPTH_STEP = math.radians(30.0), 10.0
# Measured at 1300 rpm, float64 (s; to 2 deg / 0.5 m), at f87c363:  yaw  S 8.95, PID 16.05, SMC 6.30;
# depth  S 16.6, PID 15.65, SMC 15.5.  Overshoot (%): yaw S 1.8, PID 6.8, SMC 0.1; depth 1.3/1.9/0.3.
# Fin total variation over 60 s (rad): rudder S 0.13, PID 0.14, SMC 9.8; stern 0.27/0.27/2.4.
# With the heading rate psi_dot as the yaw error rate (was r) the settling times and overshoots
# are unchanged to these digits; SMC's rudder total variation is 10.1 rad (79x S-surface's).
BOUNDS = {  # (yaw settle s, depth settle s, yaw overshoot %, depth overshoot %)
    "s_surface": (12.0, 22.0, 5.0, 5.0),
    "pid": (20.0, 22.0, 12.0, 5.0),
    "smc": (9.0, 22.0, 3.0, 3.0),
}


def _closed_loop(name):
    """Row 0: 30 deg heading step at constant depth; row 1: 10 m depth step at constant heading."""
    sim = Remus100(dtype=D)
    ap = Autopilot(make_controller(name))
    st = sim.initial_state((2,), eta=t(0.0, 0.0, Z0, 0.0, 0.0, 0.0), u=U0, rpm=RPM)
    yaw_ref, depth_ref, rpm_ref = t(YAW_STEP, 0.0), t(Z0, Z0 + DEPTH_STEP), t(RPM, RPM)
    yaw_e, depth_e, fins = [], [], []
    for _ in range(int(T_S / 0.05)):
        cmd = ap(st, yaw_ref, depth_ref, rpm_ref)
        yaw_e.append(wrap_angle(yaw_ref - st.eta[:, 5]))
        depth_e.append(depth_ref - st.eta[:, 2])
        fins.append(cmd[:, :2])
        st, _ = sim.step(st, cmd)
    return torch.stack(yaw_e), torch.stack(depth_e), torch.stack(fins)


@pytest.fixture(scope="module")
def closed_loop_runs():
    return {name: _closed_loop(name) for name in NAMES}


@pytest.mark.parametrize("name", NAMES)
def test_closed_loop_heading_and_depth_steps_settle(name, closed_loop_runs):
    yaw_e, depth_e, _ = closed_loop_runs[name]
    ts_yaw_max, ts_depth_max, os_yaw_max, os_depth_max = BOUNDS[name]
    ts_yaw = settling_time(yaw_e[:, 0], math.radians(2.0), 0.05).item()
    ts_depth = settling_time(depth_e[:, 1], 0.5, 0.05).item()
    assert ts_yaw <= ts_yaw_max, f"{name}: heading settled in {ts_yaw:.2f} s"
    assert ts_depth <= ts_depth_max, f"{name}: depth settled in {ts_depth:.2f} s"
    assert overshoot_pct(yaw_e[:, 0]).item() <= os_yaw_max
    assert overshoot_pct(depth_e[:, 1]).item() <= os_depth_max
    # The other channel holds while one manoeuvres, and the end state is close to the reference.
    assert depth_e[:, 0].abs().max() < 0.5 and yaw_e[:, 1].abs().max() < math.radians(2.0)
    assert abs(yaw_e[-1, 0].item()) < math.radians(1.0) and abs(depth_e[-1, 1].item()) < 0.2


def test_smc_chatters_more_than_s_surface(closed_loop_runs):
    tv_s = total_variation(closed_loop_runs["s_surface"][2])  # [2 rows, (rudder, stern)]
    tv_smc = total_variation(closed_loop_runs["smc"][2])
    assert tv_smc[0, 0] > 10 * tv_s[0, 0]  # rudder during the heading step (measured 79x)
    assert tv_smc[1, 1] > 4 * tv_s[1, 1]  # stern plane during the depth step (measured ~9x)


@pytest.mark.parametrize("name", NAMES)
def test_only_per_row_state_lives_in_the_instance_dict(name):
    """Env snapshots collect the tensors of ``vars(module)``; constants must not be among them."""
    ap = Autopilot(make_controller(name, **STATEFUL[name]))
    ap(_state(2), t(0.1, 0.2), t(20.0, 21.0), t(1000.0, 1000.0))
    state = {"s_surface": ["_du"], "pid": ["_integral"], "smc": ["_integral"]}[name]
    assert [k for k, v in vars(ap.controller).items() if isinstance(v, torch.Tensor)] == state
    assert [k for k, v in vars(ap).items() if isinstance(v, torch.Tensor)] == ["_rpm"]


def test_closed_loop_records_fins_at_the_autopilot_limit_and_clipped_rpm_references():
    """The autopilot clips its commands to the limits, so the vehicle never sees one beyond them: the
    loop's saturated mask counts fins at the fin limit and rpm references outside the rpm range."""
    from oceandiv.simulation import ClosedLoop, reference_schedule

    sim = Remus100(dtype=D)
    loop = ClosedLoop(sim, Autopilot(make_controller("pid")))
    st = sim.initial_state((2, 1), eta=t(0.0, 0.0, Z0, 0.0, 0.0, 0.0), u=U0, rpm=RPM)
    refs = reference_schedule(400, 0.05, (2, 1), start_depth_m=Z0, rpm=RPM, step_at_s=1.0, second_at_s=1e9,
                              yaw_step_rad=0.0, depth_step_m=0.0, dtype=D)
    refs[:, 0, :, 0] = 2.5  # env 0: a 143 deg heading step saturates the rudder; env 1 holds its course
    refs[200:, 1, :, 2] = 2000.0  # env 1: an rpm reference beyond the 1525 rpm limit from step 200
    run = loop.rollout(st, refs)
    sat, cmd = run["saturated"], run["command"]
    assert sat.shape == cmd.shape == (400, 2, 1, 3)
    assert torch.equal(sat[..., :2], cmd[..., :2].abs() >= FIN)
    assert sat[:, 0, 0, 0].float().mean() > 0.2  # the rudder sits at its limit for a good part of the turn
    assert not sat[:, 1, :, :2].any()  # a course held at constant depth never reaches the limit
    assert not sat[:200, 1, 0, 2].any() and sat[200:, 1, 0, 2].all() and not sat[:, 0, 0, 2].any()
    assert cmd[..., 2].max() <= 1525.0  # the reference is clipped, and the mask records it


def test_rollout_times_come_from_the_step_count_not_an_accumulated_sum():
    """``t + dt`` repeated in float32 lags (0.17 s by 1000 s), and the waves are evaluated at that time."""
    from oceandiv.simulation import ClosedLoop, reference_schedule

    sim = Remus100(dtype=torch.float32)
    loop = ClosedLoop(sim, Autopilot(make_controller("pid")))
    st = sim.initial_state((1, 1), eta=torch.tensor([0.0, 0.0, Z0, 0.0, 0.0, 0.0]), u=U0, rpm=RPM)
    n = 4000
    refs = reference_schedule(n, 0.05, (1, 1), start_depth_m=Z0, rpm=RPM, dtype=torch.float32)
    seen = []
    step = loop.substep

    def spy(state, t_s, *refs):
        seen.append(t_s.clone())
        return step(state, t_s, *refs)

    loop.substep = spy
    loop.rollout(st, refs, t0_s=10.0)
    times = torch.cat(seen)
    expected = 10.0 + torch.arange(n, dtype=torch.float32) * 0.05
    assert torch.allclose(times, expected, atol=1e-4, rtol=0)  # rounding of one product; the sum drifted 8e-3 s
