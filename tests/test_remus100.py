"""REMUS 100 dynamics: still-water behaviour, signs, currents, integrator accuracy, batching."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from oceandiv.physics.kinematics import rotation_matrix, wrap_angle
from oceandiv.physics.remus100 import Remus100, Remus100Params, VehicleState

DEG = math.pi / 180
F64 = torch.float64


def simulate(cmd, seconds, dt=0.05, u0=0.0, rpm0=0.0, water=None, dtype=F64, batch=(1,)):
    sim = Remus100(dt=dt, dtype=dtype)
    s = sim.initial_state(batch, u=u0, rpm=rpm0)
    c = torch.as_tensor(cmd, dtype=dtype).expand(*batch, 3)
    w = None if water is None else torch.as_tensor(water, dtype=dtype).expand(*batch, 3)
    trace = []
    for _ in range(int(round(seconds / dt))):
        s, _ = sim.step(s, c, w)
        trace.append(s.nu[..., 0].clone())
    return s, torch.stack(trace)


def test_steady_surge_monotonic_in_rpm_and_25_mps_at_full():
    speeds = [simulate([0, 0, rpm], 40.0)[0].nu[0, 0].item() for rpm in (300, 600, 900, 1200, 1525)]
    assert all(b > a for a, b in zip(speeds, speeds[1:])), speeds
    assert speeds[-1] == pytest.approx(2.55, abs=0.01)  # README: 2.55 m/s at 1525 rpm


def test_surge_settles_with_time_constant_of_a_few_seconds():
    _, u = simulate([0, 0, 1525], 40.0)
    u = u[:, 0]
    final = u[-1].item()
    assert (u[-100:] - final).abs().max() < 1e-3 * final  # settled, not drifting
    t63 = (u >= 0.632 * final).nonzero()[0].item() * 0.05
    assert 0.5 <= t63 <= 5.0, t63


def test_constant_rudder_gives_steady_turn_growing_with_angle():
    rates = []
    for deg in (3, 6, 10, 15):
        s, _ = simulate([deg * DEG, 0, 1200], 60.0, u0=1.8, rpm0=1200)
        s2, _ = simulate([deg * DEG, 0, 1200], 65.0, u0=1.8, rpm0=1200)
        r = s.nu[0, 5].item()
        assert r > 0  # positive rudder turns to starboard (psi grows)
        assert s2.nu[0, 5].item() == pytest.approx(r, rel=1e-3)  # steady
        rates.append(r)
    assert all(b > a for a, b in zip(rates, rates[1:])), rates


def test_positive_stern_plane_pitches_down_and_dives():
    s, _ = simulate([0, 5 * DEG, 1200], 8.0, u0=1.8, rpm0=1200)
    assert s.eta[0, 4].item() < -2 * DEG  # nose down in NED (theta < 0)
    assert s.eta[0, 2].item() > 1.0  # depth grows
    s, _ = simulate([0, -5 * DEG, 1200], 8.0, u0=1.8, rpm0=1200)
    assert s.eta[0, 4].item() > 2 * DEG and s.eta[0, 2].item() < -1.0


def test_passive_vehicle_drifts_with_uniform_current():
    current = torch.tensor([0.3, -0.2, 0.05], dtype=F64)
    s, _ = simulate([0, 0, 0], 120.0, water=current)
    ang = s.eta[:, 3:]
    ground = (rotation_matrix(ang.cos(), ang.sin()) @ s.nu[:, :3, None])[0, :, 0]
    torch.testing.assert_close(ground, current, atol=2e-3, rtol=0)


def test_integrator_matches_ten_times_finer_step():
    """Semi-implicit Euler at 0.05 s against 0.005 s over a 60 s combined turn and dive."""
    cmd = [6 * DEG, 3 * DEG, 1300]
    coarse, _ = simulate(cmd, 60.0, dt=0.05, u0=1.5, rpm0=1300)
    fine, _ = simulate(cmd, 60.0, dt=0.005, u0=1.5, rpm0=1300)
    travelled = 60.0 * 1.5
    assert (coarse.eta[0, :3] - fine.eta[0, :3]).norm() < 1e-3 * travelled
    assert wrap_angle(coarse.eta[0, 3:] - fine.eta[0, 3:]).abs().max() < 0.5 * DEG
    assert (coarse.nu - fine.nu).abs().max() < 1e-3


def test_batched_equals_per_vehicle_and_float32_matches_float64():
    gen = torch.Generator().manual_seed(0)
    n = 6
    cmds = torch.stack([(torch.rand(n, generator=gen) - 0.5) * 0.5, (torch.rand(n, generator=gen) - 0.5) * 0.5,
                        400 + 1100 * torch.rand(n, generator=gen)], -1).to(F64)
    water = ((torch.rand(n, 3, generator=gen) - 0.5) * 0.8).to(F64)

    def run(dtype, idx=None):
        sim = Remus100(dtype=dtype)
        c, w = cmds.to(dtype), water.to(dtype)
        if idx is not None:
            c, w = c[idx:idx + 1], w[idx:idx + 1]
        s = sim.initial_state(c.shape[:1], u=1.0, rpm=800)
        for _ in range(400):
            s, _ = sim.step(s, c, w)
        return s

    batched = run(F64)
    for i in range(n):
        single = run(F64, i)
        torch.testing.assert_close(batched.eta[i], single.eta[0], rtol=1e-12, atol=1e-12)
    f32 = run(torch.float32)
    torch.testing.assert_close(f32.eta.to(F64), batched.eta, rtol=0, atol=5e-3)
    torch.testing.assert_close(f32.nu.to(F64), batched.nu, rtol=0, atol=1e-3)


def test_extra_batch_dims_broadcast():
    sim = Remus100()
    s = sim.initial_state((3, 2), u=1.0, rpm=900)
    s2, sat = sim.step(s, torch.zeros(3, 2, 3), torch.zeros(3, 2, 3), torch.zeros(3, 2, 3))
    assert s2.eta.shape == (3, 2, 6) and sat.shape == (3, 2, 3)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), current=st.floats(0.0, 1.0), wave=st.floats(0.0, 3.0))
def test_random_commands_and_seas_stay_finite(seed, current, wave):
    """1000 steps of random (also out-of-range) commands in rough water never give NaN/Inf."""
    gen = torch.Generator().manual_seed(seed)
    sim = Remus100()
    b = 8
    s = sim.initial_state((b,), u=1.0, rpm=800)
    heading = torch.rand(b, generator=gen) * 2 * math.pi
    base = torch.stack([heading.cos(), heading.sin(), torch.zeros(b)], -1) * current
    for k in range(1000):
        cmd = torch.stack([torch.randn(b, generator=gen) * 0.5, torch.randn(b, generator=gen) * 0.5,
                           torch.rand(b, generator=gen) * 2500 - 300], -1)
        phase = 2 * math.pi * k * 0.05 / 12.0 + heading
        orb = wave * torch.stack([phase.cos(), phase.sin() * 0.3, phase.sin()], -1)
        acc = wave * (2 * math.pi / 12.0) * torch.stack([-phase.sin(), phase.cos() * 0.3, phase.cos()], -1)
        s, _ = sim.step(s, cmd, base + orb, acc)
        assert torch.isfinite(s.eta).all() and torch.isfinite(s.nu).all()
    assert (s.actuators[:, :2].abs() <= 15 * DEG + 1e-6).all()


@settings(max_examples=30, deadline=None)
@given(rudder=st.floats(-3.0, 3.0), stern=st.floats(-3.0, 3.0), rpm=st.floats(-5000.0, 5000.0))
def test_out_of_range_commands_saturate_and_are_recorded(rudder, stern, rpm):
    sim = Remus100(dtype=F64)
    s = sim.initial_state((1,))
    cmd = torch.tensor([[rudder, stern, rpm]], dtype=F64)
    for _ in range(200):
        s, sat = sim.step(s, cmd)
    lim = 15 * DEG
    expected_sat = [abs(rudder) > lim, abs(stern) > lim, rpm < 0 or rpm > 1525]
    assert sat[0].tolist() == expected_sat
    assert abs(s.actuators[0, 0].item()) <= lim + 1e-12 and abs(s.actuators[0, 1].item()) <= lim + 1e-12
    assert 0.0 <= s.actuators[0, 2].item() <= 1525.0


def test_state_where_and_clone():
    sim = Remus100()
    a = sim.initial_state((4,))
    b = sim.initial_state((4,), u=1.0)
    m = torch.tensor([True, False, True, False])
    c = a.where(m, b)
    assert c.nu[:, 0].tolist() == [1.0, 0.0, 1.0, 0.0]
    d = c.clone()
    d.nu[0, 0] = 5.0
    assert c.nu[0, 0].item() == 1.0
    assert isinstance(d, VehicleState)


@pytest.mark.parametrize("r_bg, pitch, roll", [((0.02, 0.0, 0.02), -math.pi / 4, 0.0),
                                                ((-0.01, 0.0, 0.02), math.atan(0.5), 0.0),
                                                ((0.0, 0.01, 0.02), 0.0, math.atan(0.5))])
def test_a_vehicle_at_rest_settles_where_its_cg_hangs_below_the_cb(r_bg, pitch, roll):
    """Fossen's g(eta) with W = B, CB at the CO: a CG forward (x_g > 0) pitches the nose down to
    tan(theta) = -x_g / z_g; a CG to starboard (y_g > 0) rolls to tan(phi) = y_g / z_g."""
    sim = Remus100(Remus100Params(r_bg_m=r_bg), dt=0.05, dtype=F64)
    s = sim.initial_state((1,), u=0.0, rpm=0.0)
    for _ in range(int(60 / 0.05)):
        s, _ = sim.step(s, torch.zeros(1, 3, dtype=F64))
    assert s.eta[0, 4].item() == pytest.approx(pitch, abs=1e-3)
    assert s.eta[0, 3].item() == pytest.approx(roll, abs=1e-3)
    assert s.nu[0, 3:].abs().max().item() < 1e-4  # at rest there


@pytest.mark.parametrize("kwargs, key", [
    (dict(length_m=-1.0), "length_m"),
    (dict(t_rpm_s=0.0), "t_rpm_s"),
    (dict(rho_kg_m3=float("nan")), "rho_kg_m3"),
    (dict(length_m="1.6"), r"^remus100.length_m must be a finite number, got '1.6'"),
    (dict(crossflow_strips=0), "crossflow_strips"),
    (dict(crossflow_strips=2.5), "crossflow_strips must be an integer"),
    (dict(cl_rudder=-0.5), "cl_rudder must be > 0"),
    (dict(r_bg_m=(0.02,)), "r_bg_m must be"),
    (dict(r_bg_m=(0.0, 0.0, -0.02)), r"r_bg_m\[2\] must be > 0 \(CG below CB\) for a stable vehicle, got -0.02"),
    (dict(diameter_m=2.0), r"diameter_m must be smaller than remus100.length_m \(1.6\), got 2.0"),
    (dict(fin_x_m=0.8), r"fin_x_m must be < 0 \(the fins' x behind the CO, m\), got 0.8"),
    (dict(zeta_pitch=-0.1), r"zeta_pitch must be >= 0, got -0.1"),
    (dict(roll_added_inertia_ratio=-0.3), r"roll_added_inertia_ratio must be >= 0"),
    (dict(cd_hull=-0.42), r"cd_hull must be >= 0, got -0.42"),
    (dict(crossflow_cd_2d=-1.0), r"crossflow_cd_2d must be >= 0"),
    (dict(linear_damping_fade=-3.0), r"linear_damping_fade must be >= 0"),
    (dict(thrust_deduction=1.0), r"thrust_deduction must be in \[0, 1\)"),
])
def test_bad_parameters_are_rejected_with_the_key(kwargs, key):
    with pytest.raises(ValueError, match=key):
        Remus100Params(**kwargs)


def test_a_list_cg_offset_is_taken_as_a_tuple():
    assert Remus100Params(r_bg_m=[0, 0, 0.02]).r_bg_m == (0.0, 0.0, 0.02)


@pytest.mark.parametrize("dt", [0.0, -0.05, float("inf")])
def test_bad_time_step_is_rejected(dt):
    with pytest.raises(ValueError, match="dt"):
        Remus100(dt=dt)


def test_mass_matches_published_figure():
    """Spheroid mass plus surge added mass is the published 31.9 kg."""
    d = Remus100Params().derived()
    assert d["mass"] + d["added"][0] == pytest.approx(31.9, abs=0.1)


def _acc(model, nu, water_vel=None, water_acc=None, rpm=0.0, rudder=0.0, stern=0.0):
    """Body accelerations at zero attitude with ``nu [6]``, NED water velocity / acceleration and the
    actuators at ``rudder``, ``stern`` (rad) and ``rpm``."""
    ang = torch.zeros(1, 3, dtype=F64)
    rot = rotation_matrix(ang.cos(), ang.sin())
    act = torch.tensor([[rudder, stern, rpm]], dtype=F64)
    wv = None if water_vel is None else torch.tensor([water_vel], dtype=F64)
    wa = None if water_acc is None else torch.tensor([water_acc], dtype=F64)
    return model.accelerations(torch.tensor([nu], dtype=F64), act, ang.cos(), ang.sin(), rot, wv, wa)[0]


def test_water_from_astern_mirrors_water_from_ahead():
    """Sinking slowly (w = 0.01 m/s) in 0.6 m/s of flow from ahead or from astern: surge and pitch
    mirror, heave is damped the same way (the angle of attack must not wrap to ~pi astern)."""
    m = Remus100(dtype=F64)
    ahead = _acc(m, [0.0, 0, 0.01, 0, 0, 0], water_vel=[-0.6, 0, 0])  # u_r = +0.6
    astern = _acc(m, [0.0, 0, 0.01, 0, 0, 0], water_vel=[0.6, 0, 0])  # u_r = -0.6
    torch.testing.assert_close(astern[[0, 4]], -ahead[[0, 4]])
    torch.testing.assert_close(astern[2], ahead[2])
    assert ahead[2] < 0 and ahead[0] < 0  # heave damped; drag pushes the hull along with the flow (-x)


def test_thrust_depends_on_the_speed_through_the_water_not_over_ground():
    m = Remus100(dtype=F64)
    still = _acc(m, [1.5, 0, 0, 0, 0, 0], rpm=1200.0)
    in_current = _acc(m, [2.0, 0, 0, 0, 0, 0], water_vel=[0.5, 0, 0], rpm=1200.0)  # same 1.5 m/s through the water
    torch.testing.assert_close(in_current, still)


def test_water_acceleration_acts_at_the_centre_of_buoyancy():
    """Accelerating water pushes with (m + A) a_c at the body origin and no moment: nu' solves
    M nu' = [(m + A_11) a_c, 0, ...], so the CG below the CB swings the vehicle nose-down."""
    m = Remus100(dtype=F64)
    d = m.params.derived()
    mass = torch.tensor(d["mrb"], dtype=F64) + torch.diag(torch.tensor(d["added"], dtype=F64))
    force = torch.zeros(6, dtype=F64)
    force[0] = mass[0, 0]
    expected = torch.linalg.solve(mass, force)
    got = _acc(m, [0.0] * 6, water_vel=[0.0, 0, 0], water_acc=[1.0, 0, 0])
    torch.testing.assert_close(got, expected)
    assert got[4] < -0.01  # a pitch response: the rigid body's M [a_c; 0] alone would give none


def test_a_turning_diving_vehicle_in_a_uniform_current_moves_as_in_still_water_plus_the_drift():
    """Galilean invariance (Fossen 2021, §10.3: a constant irrotational current enters only through
    nu_r): started with its still-water twin's velocity through the water, a vehicle in a uniform
    current c follows the twin's path shifted by c t, with the same attitude, while it turns and
    dives (R and vc_b x omega both matter). The residual is the integrator's (0.08 m at dt 0.05)."""
    c = torch.tensor([0.4, -0.3, 0.05], dtype=F64)
    sim = Remus100(dt=0.05, dtype=F64)
    still, moving = sim.initial_state((1,), u=1.5, rpm=1200), sim.initial_state((1,), u=1.5, rpm=1200)
    moving = VehicleState(moving.eta, moving.nu + torch.cat((c, torch.zeros(3, dtype=F64))), moving.actuators)
    cmd = torch.tensor([[0.1, 0.05, 1200.0]], dtype=F64)
    for _ in range(600):  # 30 s
        still, _ = sim.step(still, cmd)
        moving, _ = sim.step(moving, cmd, c.expand(1, 3))
    assert abs(still.eta[0, 5].item()) > 1.0 and still.eta[0, 2].item() > 1.0  # it turned and dived
    shifted = moving.eta[0, :3] - 30.0 * c
    assert (shifted - still.eta[0, :3]).norm().item() < 0.15
    assert wrap_angle(moving.eta[0, 3:] - still.eta[0, 3:]).abs().max().item() < 2e-3


def test_actuators_follow_first_order_lags_to_the_saturated_command():
    """Fins and propeller are first-order lags, discretised exactly: a step from rest reaches
    cmd (1 - exp(-n dt / T)) after n steps (T = t_fin_s, t_rpm_s), and settles on the saturated
    command (fins +-15 deg, propeller 0-1525 rpm)."""
    sim = Remus100(dt=0.05, dtype=F64)
    p = sim.params
    s = sim.initial_state((1,))
    cmd = torch.tensor([[0.1, -0.1, 1000.0]], dtype=F64)
    for n in range(1, 4):
        s, _ = sim.step(s, cmd)
        want = torch.tensor([[0.1 * (1 - math.exp(-n * 0.05 / p.t_fin_s)), -0.1 * (1 - math.exp(-n * 0.05 / p.t_fin_s)),
                              1000.0 * (1 - math.exp(-n * 0.05 / p.t_rpm_s))]], dtype=F64)
        torch.testing.assert_close(s.actuators, want, rtol=1e-12, atol=1e-12)
    big = torch.tensor([[1.0, -1.0, 3000.0]], dtype=F64)
    for _ in range(600):
        s, sat = sim.step(s, big)
    torch.testing.assert_close(s.actuators, torch.tensor([[15 * DEG, -15 * DEG, 1525.0]], dtype=F64),
                               rtol=0, atol=1e-9)
    assert sat.all()


def _crossflow_wrench(nu):
    """The cross-flow part of the body wrench at nu: M (nu'(Cd) - nu'(Cd = 0)), rest unchanged."""
    with_cf, without = Remus100(dtype=F64), Remus100(Remus100Params(crossflow_cd_2d=0.0), dtype=F64)
    d = with_cf.params.derived()
    mass = torch.tensor(d["mrb"], dtype=F64) + torch.diag(torch.tensor(d["added"], dtype=F64))
    return mass @ (_acc(with_cf, nu) - _acc(without, nu))


def test_crossflow_drag_is_hoerners_strip_integral_and_damps_rotation():
    """Per metre of hull, -1/2 rho D Cd |l| l on the local cross velocities l_v = v + x r and
    l_w = w - x q (the strip theory of Fossen's REMUS 100 model; the sign of x q is this module's
    documented departure from the reference code):
    Y = int f_v, Z = int f_w, N = int x f_v, M = -int x f_w over the 1.6-m hull."""
    p = Remus100Params()
    k = 0.5 * p.rho_kg_m3 * p.diameter_m * p.crossflow_cd_2d
    x = torch.linspace(-0.8, 0.8, 160001, dtype=F64)
    nu = [1.0, 0.1, 0.2, 0.0, 0.3, -0.2]
    lv, lw = nu[1] + x * nu[5], nu[2] - x * nu[4]
    fv, fw = -k * lv.abs() * lv, -k * lw.abs() * lw
    want = [torch.trapezoid(f, x).item() for f in (fv, fw, x * fv, -x * fw)]
    got = _crossflow_wrench(nu)
    assert got[[0, 3]].abs().max().item() < 1e-9  # no surge force, no roll moment
    for g, w in zip(got[[1, 2, 5, 4]].tolist(), want):
        assert g == pytest.approx(w, rel=0.01)  # 20 midpoint strips against the integral
    # pure rotation: the moments oppose the rates (the stern swings through the water)
    assert _crossflow_wrench([1.0, 0, 0, 0, 0, 0.3])[5] < 0  # r > 0: N < 0
    assert _crossflow_wrench([1.0, 0, 0, 0, 0.3, 0])[4] < 0  # q > 0 (nose up): M < 0
    assert _crossflow_wrench([1.0, 0.2, 0, 0, 0, 0])[1] < 0 and _crossflow_wrench([1.0, 0, 0.2, 0, 0, 0])[2] < 0


def test_water_acceleration_without_water_velocity_is_refused():
    """It would be dropped: without a water velocity the model takes the still-water path."""
    sim = Remus100(dtype=torch.float64)
    st = sim.initial_state((1,), u=1.5, rpm=1000.0)
    cmd = torch.tensor([[0.0, 0.0, 1000.0]], dtype=torch.float64)
    with pytest.raises(ValueError, match="water_acc_n needs water_vel_n"):
        sim.step(st, cmd, None, torch.ones(1, 3, dtype=torch.float64))
    zero = torch.zeros(1, 3, dtype=torch.float64)
    still, _ = sim.step(st, cmd)
    at_rest, _ = sim.step(st, cmd, zero, zero)
    assert torch.allclose(still.nu, at_rest.nu, atol=1e-12)


def _m2c(m: torch.Tensor, nu: torch.Tensor) -> torch.Tensor:
    """Fossen's m2c: the Coriolis-centripetal matrix of a 6x6 mass matrix at body velocity ``nu [6]``."""
    def skew(a):
        x, y, z = a
        return torch.tensor([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], dtype=a.dtype)
    ms = 0.5 * (m + m.T)
    p1, p2 = ms[:3] @ nu, ms[3:] @ nu
    c = torch.zeros(6, 6, dtype=nu.dtype)
    c[:3, 3:], c[3:, :3], c[3:, 3:] = -skew(p1), -skew(p1), -skew(p2)
    return c


def test_coriolis_is_fossens_m2c_with_the_reference_models_zeroed_added_mass_entries():
    """C_RB(nu_r) + C_A(nu_r) as explicit matrices (Fossen 2021 eq. 3.63 / m2c; C_A with the eight
    entries remus100.m zeroes), against the model's cross-product form, at random velocities."""
    sim = Remus100(Remus100Params(r_bg_m=(0.01, -0.005, 0.02)), dtype=torch.float64)
    d = sim.params.derived()
    mrb, ma = torch.tensor(d["mrb"], dtype=torch.float64), torch.diag(torch.tensor(d["added"], dtype=torch.float64))
    nus = torch.randn(16, 6, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    got = sim.coriolis(nus)
    for nu, g in zip(nus, got):
        ca = _m2c(ma, nu)
        for i, j in ((5, 3), (3, 5), (5, 1), (1, 5), (6, 1), (1, 6), (6, 2), (2, 6)):  # 1-based, as in remus100.m
            ca[i - 1, j - 1] = 0.0
        crb = _m2c(mrb, nu)
        assert torch.allclose(g, (crb + ca) @ nu, atol=1e-10)
        assert abs(float(nu @ (crb @ nu))) < 1e-10  # the rigid-body terms do no work


def _wrench(model, nu, **actuators):
    """The body wrench the actuators add at ``nu``: M (nu'(actuators) - nu'(none))."""
    d = model.params.derived()
    mass = torch.tensor(d["mrb"], dtype=F64) + torch.diag(torch.tensor(d["added"], dtype=F64))
    return mass @ (_acc(model, nu, **actuators) - _acc(model, nu))


def test_fin_forces_are_the_lift_of_two_fins_per_plane_at_the_stern():
    """Fossen's REMUS 100 model: Y = -1/2 rho (2 A_fin) CL_r U^2 d_r and Z = -1/2 rho (2 A_fin) CL_s U^2 d_s
    at x_fin (N = x_fin Y, M = -x_fin Z), and the deflected fins' drag X = Y d_r + Z d_s. The turn
    and dive tests saw signs only: a rudder twice as strong passed them."""
    model = Remus100(dtype=F64)
    p = model.params
    u, dr, ds = 2.0, 0.1, -0.15
    k = 0.5 * p.rho_kg_m3 * 2 * p.fin_area_m2 * u**2
    y, z = -k * p.cl_rudder * dr, -k * p.cl_stern * ds
    want = torch.tensor([y * dr + z * ds, y, z, 0.0, -p.fin_x_m * z, p.fin_x_m * y], dtype=F64)
    torch.testing.assert_close(_wrench(model, [u, 0, 0, 0, 0, 0], rudder=dr, stern=ds), want, rtol=1e-9, atol=1e-12)


def test_propeller_thrust_and_roll_torque_are_the_reference_open_water_curves():
    """T = (1 - t) rho D^4 KT(J) n^2 and K = rho D^5 KQ(J) n^2 / 10 (the reference's scaled roll
    torque, positive), with KT(J) = KT0 + (KTmax - KT0) J / Jmax (KQ alike) at J = Va / (n D),
    Va = 0.944 U; the propeller adds nothing else."""
    model = Remus100(dtype=F64)
    p = model.params
    u, rpm = 1.5, 1200.0
    n = rpm / 60.0
    j = p.wake_fraction_factor * u / (n * p.prop_diameter_m)
    kt = p.kt0 + (p.kt_max - p.kt0) * j / p.j_max
    kq = p.kq0 + (p.kq_max - p.kq0) * j / p.j_max
    thrust = (1 - p.thrust_deduction) * p.rho_kg_m3 * p.prop_diameter_m**4 * kt * n * n
    torque = p.rho_kg_m3 * p.prop_diameter_m**5 * kq * n * n / 10.0
    want = torch.tensor([thrust, 0.0, 0.0, torque, 0.0, 0.0], dtype=F64)
    torch.testing.assert_close(_wrench(model, [u, 0, 0, 0, 0, 0], rpm=rpm), want, rtol=1e-9, atol=1e-12)
    assert torque > 0
