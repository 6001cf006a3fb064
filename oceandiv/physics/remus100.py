"""REMUS 100 six-degree-of-freedom dynamics, batched in torch.

Model: the geometry-based REMUS 100 of Fossen (2021), *Handbook of Marine Craft Hydrodynamics and
Motion Control*, 2nd ed., §8.4.2, re-derived from its equations:

    M nu_r' + C(nu_r) nu_r + D(nu_r) nu_r + g(eta) = tau_prop + tau_fins + tau_liftdrag + tau_crossflow
    nu' = nu_c' + nu_r',   eta' = J(eta) nu

with ``nu_r = nu - nu_c`` the velocity relative to the water. The water velocity (mean current plus
wave orbital velocity) is given in NED; its body-frame derivative ``nu_c' = R^T a_n + nu_c x omega``
includes the water acceleration, so the fluid inertia force (Froude-Krylov plus added mass,
``(m + A) a_c`` at the centre of buoyancy, exact for a neutrally buoyant body) acts on the hull.
``M nu_c'`` alone would also apply the moment ``m r_g x a_c`` through the rigid body's CG offset,
which the fluid does not exert; it is subtracted, so the vehicle keeps its pendulum response to
wave accelerations. The propeller's advance speed and the hull and fin forces use the velocity
through the water, also when the water comes from astern.

Departures from the reference implementation, on purpose:
- the cross-flow strips sample the local velocity ``v + omega x r`` at strip midpoints, so the heave
  velocity at station x is ``w - x q`` (the reference adds ``x q``);
- actuator lags are integrated exactly for a command held constant over the step (zero-order
  hold: the exponential solution), which is stable for any step, unlike forward Euler at
  T_delta = 2 dt.

Integration: semi-implicit (symplectic) Euler at 0.05 s: velocities first, then positions with the
new velocities: one right-hand-side evaluation per step (RK4 would cost four) and, unlike explicit
Euler, it does not pump energy into the lightly damped roll mode. ``tests/test_remus100.py`` checks it
against a ten times finer step in still water (position error < 0.1 % of the distance run over 60 s);
in waves the error is first order in dt and larger: against dt = 0.0025 s, 0.22 % (ES) and 0.43 % (VES)
of the distance at 0.05 s, 0.10 % / 0.17 % at 0.025 s (a 60-s open-loop run, measured by a review).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import torch

from oceandiv.checks import is_real
from oceandiv.physics.kinematics import euler_rates, rotation_matrix, wrap_angle

__all__ = ["Remus100Params", "VehicleState", "Remus100"]

DEG = math.pi / 180.0


@dataclass(frozen=True)
class Remus100Params:
    """Physical parameters of the REMUS 100 (SI units).

    Sources: Fossen (2021) §8.4.2 and the docstring of his MIT-licensed reference model; drag
    coefficient from Allen et al. (2000), "REMUS: a small, low cost AUV; system description, field
    trials and performance results", OCEANS; propeller coefficients are the linearised Wageningen
    B-series KT/KQ (3 blades, blade-area ratio 0.718) between J = 0 and J_max = 0.6632.
    """

    length_m: float = 1.6
    diameter_m: float = 0.19
    rho_kg_m3: float = 1026.0
    g_m_s2: float = 9.81
    r_bg_m: tuple[float, float, float] = (0.0, 0.0, 0.02)  # CG w.r.t. the CO; CB at the CO
    cd_hull: float = 0.42  # Allen et al. (2000)
    roll_added_inertia_ratio: float = 0.3  # A44 = r44 Ix
    # Low-speed linear damping (Fossen 2021 §8.4.2)
    t_surge_s: float = 20.0
    t_sway_s: float = 20.0
    t_heave_s: float = 20.0
    zeta_roll: float = 0.3
    zeta_pitch: float = 0.8
    t_yaw_s: float = 1.0
    linear_damping_fade: float = 3.0  # surge/sway/yaw linear damping scaled by exp(-fade U_r)
    oswald_efficiency: float = 0.7
    crossflow_cd_2d: float = 1.198  # Hoerner's 2-D coefficient at B/(2T) = 0.5 (Fossen's Hoerner.m table, interpolated)
    crossflow_strips: int = 20
    # Fins: one fin is 0.00665 m^2; rudder and stern plane are pairs
    fin_area_m2: float = 0.00665
    cl_rudder: float = 0.5
    cl_stern: float = 0.7
    fin_x_m: float = -0.8
    # Propeller
    prop_diameter_m: float = 0.14
    thrust_deduction: float = 0.1
    wake_fraction_factor: float = 0.944  # advance speed Va = 0.944 U
    kt0: float = 0.4566
    kq0: float = 0.0700
    kt_max: float = 0.1798
    kq_max: float = 0.0312
    j_max: float = 0.6632
    roll_torque_scale: float = 0.1  # the reference scales the propeller roll torque by 1/10
    # Actuators
    fin_limit_rad: float = 15.0 * DEG
    rpm_max: float = 1525.0
    t_fin_s: float = 0.1
    t_rpm_s: float = 1.0

    def __post_init__(self):
        r = self.r_bg_m
        if not (isinstance(r, (list, tuple)) and len(r) == 3 and all(is_real(x) for x in r)):
            raise ValueError(f"remus100.r_bg_m must be [x_g, y_g, z_g] (m, the CG w.r.t. the CO), got {r!r}")
        object.__setattr__(self, "r_bg_m", tuple(float(x) for x in r))
        for f in fields(self):
            v = getattr(self, f.name)
            vals = v if isinstance(v, tuple) else (v,)
            if not all(is_real(x) for x in vals):
                raise ValueError(f"remus100.{f.name} must be a finite number, got {v!r}")
        positive = ("length_m", "diameter_m", "rho_kg_m3", "g_m_s2", "t_surge_s", "t_sway_s",
                    "t_heave_s", "t_yaw_s", "fin_area_m2", "prop_diameter_m", "j_max",
                    "fin_limit_rad", "rpm_max", "t_fin_s", "t_rpm_s", "oswald_efficiency")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"remus100.{name} must be > 0, got {getattr(self, name)!r}")
        if self.diameter_m >= self.length_m:
            raise ValueError(f"remus100.diameter_m must be smaller than remus100.length_m "
                             f"({self.length_m!r}), got {self.diameter_m!r}")
        if isinstance(self.crossflow_strips, bool) or not isinstance(self.crossflow_strips, int) \
                or self.crossflow_strips < 1:
            # a fraction would give strips that cover more than the hull
            raise ValueError(f"remus100.crossflow_strips must be an integer >= 1, got {self.crossflow_strips!r}")
        for name in ("cl_rudder", "cl_stern"):
            if getattr(self, name) <= 0:  # a negative lift slope reverses the fin silently
                raise ValueError(f"remus100.{name} must be > 0 (lift slope per rad), got {getattr(self, name)!r}")
        if self.fin_x_m >= 0:  # fins ahead of the CO would reverse both fin moments silently
            raise ValueError(f"remus100.fin_x_m must be < 0 (the fins' x behind the CO, m), got {self.fin_x_m!r}")
        for name in ("zeta_roll", "zeta_pitch", "roll_added_inertia_ratio", "cd_hull", "crossflow_cd_2d",
                     "linear_damping_fade"):
            # negative damping, drag or inertia: an unstable or undefined model (a negative fade
            # makes the linear damping grow exponentially with speed)
            if getattr(self, name) < 0:
                raise ValueError(f"remus100.{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0 <= self.thrust_deduction < 1:
            raise ValueError(f"remus100.thrust_deduction must be in [0, 1) (fraction of thrust lost), got "
                             f"{self.thrust_deduction!r}")
        if self.r_bg_m[2] <= 0:
            raise ValueError(f"remus100.r_bg_m[2] must be > 0 (CG below CB) for a stable vehicle, got "
                             f"{self.r_bg_m[2]!r}")

    # ---- derived quantities (plain floats / nested lists, computed once per simulator) ----
    def derived(self) -> dict:
        """Mass, added mass, damping and force coefficients in the body frame at the CO."""
        a, b = self.length_m / 2, self.diameter_m / 2
        m = 4.0 / 3.0 * math.pi * self.rho_kg_m3 * a * b * b  # spheroid displacement mass
        ix = 0.4 * m * b * b
        iy = 0.2 * m * (a * a + b * b)
        # Lamb's k-factors for a prolate spheroid (Fossen 2021 §8.4.2; Lamb 1932)
        e = math.sqrt(1 - (b / a) ** 2)
        log_e = math.log((1 + e) / (1 - e))
        alpha0 = 2 * (1 - e * e) / e**3 * (0.5 * log_e - e)
        beta0 = 1 / e**2 - (1 - e * e) / (2 * e**3) * log_e
        k1 = alpha0 / (2 - alpha0)
        k2 = beta0 / (2 - beta0)
        kp = e**4 * (beta0 - alpha0) / ((2 - e * e) * (2 * e * e - (2 - e * e) * (beta0 - alpha0)))
        added = [m * k1, m * k2, m * k2, self.roll_added_inertia_ratio * ix, kp * iy, kp * iy]
        # Rigid-body mass at the CO: H(r_g)^T diag(m, m, m, I) H(r_g)
        xg, yg, zg = self.r_bg_m
        s = [[0.0, -zg, yg], [zg, 0.0, -xg], [-yg, xg, 0.0]]  # S(r_g)
        mrb = [[0.0] * 6 for _ in range(6)]
        inertia = [ix, iy, iy]
        for i in range(3):
            mrb[i][i] = m
            for j in range(3):
                mrb[i][3 + j] = -m * s[i][j]
                mrb[3 + i][j] = m * s[i][j]
                # I_CO = I_CG - m S(r_g)^2
                mrb[3 + i][3 + j] = (inertia[i] if i == j else 0.0) - m * sum(
                    s[i][k] * s[k][j] for k in range(3))
        weight = m * self.g_m_s2
        total_diag = [mrb[i][i] + added[i] for i in range(6)]
        w_roll = math.sqrt(weight * zg / total_diag[3])
        w_pitch = math.sqrt(weight * zg / total_diag[4])
        lin_damp = [total_diag[0] / self.t_surge_s, total_diag[1] / self.t_sway_s,
                    total_diag[2] / self.t_heave_s, total_diag[3] * 2 * self.zeta_roll * w_roll,
                    total_diag[4] * 2 * self.zeta_pitch * w_pitch, total_diag[5] / self.t_yaw_s]
        area = 0.7 * self.length_m * self.diameter_m  # lifting/wetted reference area S
        aspect = self.diameter_m**2 / area
        return dict(
            mass=m, mrb=mrb, added=added, weight=weight, lin_damp=lin_damp, area=area,
            cd0=self.cd_hull * math.pi * b * b / area,
            cl_alpha=math.pi * aspect / (1 + math.sqrt(1 + (aspect / 2) ** 2)),
            induced=1.0 / (math.pi * self.oswald_efficiency * aspect),
        )


@dataclass
class VehicleState:
    """Batched vehicle state.

    eta: ``[*B, 6]`` NED position (m) and Euler angles (rad): x, y, z (depth), phi, theta, psi.
    nu: ``[*B, 6]`` body velocities: u, v, w (m/s), p, q, r (rad/s).
    actuators: ``[*B, 3]`` actual rudder (rad), stern plane (rad), propeller (rpm).
    """

    eta: torch.Tensor
    nu: torch.Tensor
    actuators: torch.Tensor

    def clone(self) -> "VehicleState":
        return VehicleState(self.eta.clone(), self.nu.clone(), self.actuators.clone())

    def where(self, mask: torch.Tensor, other: "VehicleState") -> "VehicleState":
        """Take ``other`` where ``mask [*B]`` is true, ``self`` elsewhere."""
        m = mask.unsqueeze(-1)
        return VehicleState(torch.where(m, other.eta, self.eta), torch.where(m, other.nu, self.nu),
                            torch.where(m, other.actuators, self.actuators))


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.linalg.cross(a, b, dim=-1)


class Remus100:
    """Batched REMUS 100 simulator stepping ``dt`` seconds per call.

    Args:
        params: physical parameters (defaults: Fossen 2021 §8.4.2).
        dt: integration step (s); 0.05 s is the paper's 20 Hz control period.
        device, dtype: where and in which precision the state lives.
    """

    def __init__(self, params: Remus100Params | None = None, dt: float = 0.05,
                 device: torch.device | str | None = None, dtype: torch.dtype = torch.float32):
        if not (is_real(dt) and dt > 0):
            raise ValueError(f"remus100.dt must be a positive number of seconds, got {dt!r}")
        self.params = p = params or Remus100Params()
        self.dt = float(dt)
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.dtype = dtype
        d = p.derived()
        self.derived = d
        kw = dict(device=self.device, dtype=dtype)
        mrb = torch.tensor(d["mrb"], **kw)
        added = torch.tensor(d["added"], **kw)
        self._mrb_t = mrb.T.contiguous()  # row-vector form: p = nu_r @ MRB^T
        self._minv_t = torch.linalg.inv(mrb + torch.diag(added)).T.contiguous()
        # m r_g: the CG offset's share of M [a_c; 0], a moment the fluid does not exert (module docstring)
        self._m_rg = mrb[0, 0] * torch.tensor(p.r_bg_m, **kw)
        self._added_lin = added[:3]
        self._added_rot = added[3:]
        lin = torch.tensor(d["lin_damp"], **kw)
        fade = torch.tensor([1.0, 1.0, 0.0, 0.0, 0.0, 1.0], **kw)
        self._damp_const, self._damp_fade = lin * (1 - fade), lin * fade
        # Restoring (W = B, CB at the CO): the moments of the weight at r_g only (Fossen's g(eta)).
        w = d["weight"]
        self._w_xg, self._w_yg, self._righting = w * p.r_bg_m[0], w * p.r_bg_m[1], w * p.r_bg_m[2]
        q = 0.5 * p.rho_kg_m3
        self._q_area = q * d["area"]
        self._cd0, self._cl_alpha, self._induced = d["cd0"], d["cl_alpha"], d["induced"]
        # Cross-flow strips at midpoints; weights give (sum dx, sum x dx) per channel
        n = p.crossflow_strips
        dx = p.length_m / n
        xs = -p.length_m / 2 + (torch.arange(n, **kw) + 0.5) * dx
        self._strip_x = xs
        k_cf = q * p.diameter_m * p.crossflow_cd_2d
        self._strip_w = torch.stack((torch.full_like(xs, -k_cf * dx), -k_cf * xs * dx), -1)  # [n, 2]
        # Fins: force coefficient 0.5 rho A CL
        self._k_rudder = q * 2 * p.fin_area_m2 * p.cl_rudder
        self._k_stern = q * 2 * p.fin_area_m2 * p.cl_stern
        # Propeller: T = rho D^4 (KT0 n|n| + dKT/dJ (Va/D) |n|), n in rps
        dp = p.prop_diameter_m
        self._t_n2 = p.rho_kg_m3 * dp**4 * p.kt0 * (1 - p.thrust_deduction)
        self._t_nv = p.rho_kg_m3 * dp**3 * (p.kt_max - p.kt0) / p.j_max * p.wake_fraction_factor \
            * (1 - p.thrust_deduction)
        self._q_n2 = p.rho_kg_m3 * dp**5 * p.kq0 * p.roll_torque_scale
        self._q_nv = p.rho_kg_m3 * dp**4 * (p.kq_max - p.kq0) / p.j_max * p.wake_fraction_factor \
            * p.roll_torque_scale
        self._lag = torch.tensor([math.exp(-dt / p.t_fin_s)] * 2 + [math.exp(-dt / p.t_rpm_s)], **kw)
        self._cmd_lo = torch.tensor([-p.fin_limit_rad, -p.fin_limit_rad, 0.0], **kw)
        self._cmd_hi = torch.tensor([p.fin_limit_rad, p.fin_limit_rad, p.rpm_max], **kw)

    # ------------------------------------------------------------------ state
    def initial_state(self, batch_shape: tuple[int, ...] | torch.Size, eta: torch.Tensor | None = None,
                      u: float | torch.Tensor = 0.0, rpm: float | torch.Tensor | None = None) -> VehicleState:
        """A state at rest (or at surge speed ``u`` m/s) with fins centred.

        ``rpm`` defaults to zero at rest; pass the steady rpm when starting at speed.
        """
        kw = dict(device=self.device, dtype=self.dtype)
        batch_shape = torch.Size(batch_shape)
        e = torch.zeros(*batch_shape, 6, **kw) if eta is None else \
            torch.as_tensor(eta, **kw).expand(*batch_shape, 6).clone()
        nu = torch.zeros(*batch_shape, 6, **kw)
        nu[..., 0] = torch.as_tensor(u, **kw)
        act = torch.zeros(*batch_shape, 3, **kw)
        if rpm is not None:
            act[..., 2] = torch.as_tensor(rpm, **kw)
        return VehicleState(e, nu, act)

    # --------------------------------------------------------------- dynamics
    def saturate(self, command: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Clip ``command [*B, 3]`` to the actuator limits; also return which entries were clipped."""
        clipped = torch.maximum(torch.minimum(command, self._cmd_hi), self._cmd_lo)
        return clipped, clipped != command

    def coriolis(self, nu_r: torch.Tensor) -> torch.Tensor:
        """Coriolis-centripetal wrench ``C(nu_r) nu_r [*B, 6]`` (N, N m) at relative velocity ``nu_r``.

        Rigid body: Fossen (2021) eq. 3.63, ``m2c(M_RB, nu_r) nu_r`` through the momenta. Added mass:
        ``m2c(M_A, nu_r) nu_r`` with the entries (1,5), (1,6), (2,6), (3,5), (5,1), (5,3), (6,1), (6,2)
        zeroed in pairs, as Fossen's ``remus100.m`` does: without quadratic rotational damping
        these pitch and yaw couplings (the Munk moments among them) destabilise the model.
        """
        v_r, omega = nu_r[..., :3], nu_r[..., 3:]
        vv_r, w_r = v_r[..., 1], v_r[..., 2]
        mom = nu_r @ self._mrb_t
        mom_lin, mom_rot = mom[..., :3], mom[..., 3:]
        c_lin = _cross(omega, mom_lin)
        c_rot = _cross(v_r, mom_lin) + _cross(omega, mom_rot)
        a_rot = _cross(omega, self._added_rot * omega)
        a_v = self._added_lin[1] * vv_r
        a_w = self._added_lin[2] * w_r
        p_ = omega[..., 0]
        zero = torch.zeros_like(w_r)
        ca_lin = torch.stack((zero, -a_w * p_, a_v * p_), -1)
        ca_rot = a_rot + torch.stack((a_w * vv_r - a_v * w_r, zero, zero), -1)
        return torch.cat((c_lin + ca_lin, c_rot + ca_rot), -1)

    def accelerations(self, nu: torch.Tensor, actuators: torch.Tensor,
                      cos: torch.Tensor, sin: torch.Tensor, rot: torch.Tensor,
                      water_vel_n: torch.Tensor | None, water_acc_n: torch.Tensor | None) -> torch.Tensor:
        """Body accelerations ``nu' [*B, 6]`` at the given state (the right-hand side of the model)."""
        omega = nu[..., 3:]
        fk_wrench = None  # the CG-offset moment of M [a_c; 0], removed below (module docstring)
        if water_vel_n is None:
            nu_r = nu
            dnu_c = None
        else:
            vc_b = (water_vel_n.unsqueeze(-2) @ rot).squeeze(-2)  # R^T v_n, as a row vector
            dnu_c = _cross(vc_b, omega)
            if water_acc_n is not None:
                ac_b = (water_acc_n.unsqueeze(-2) @ rot).squeeze(-2)
                dnu_c = dnu_c + ac_b
                fk_wrench = torch.cat((torch.zeros_like(ac_b), _cross(self._m_rg.expand_as(ac_b), ac_b)), -1)
            nu_r = torch.cat((nu[..., :3] - vc_b, omega), -1)
        v_r = nu_r[..., :3]
        u_r, vv_r, w_r = v_r.unbind(-1)
        uu = u_r * u_r
        u_rh2 = uu + vv_r * vv_r
        u_rv2 = uu + w_r * w_r
        speed_r2 = u_rh2 + w_r * w_r
        speed_r = speed_r2.sqrt()

        coriolis = self.coriolis(nu_r)

        # Linear damping fading with speed, where quadratic drag and lift take over
        damp = (self._damp_const + self._damp_fade * torch.exp(-self.params.linear_damping_fade * speed_r).unsqueeze(-1)) * nu_r

        # Hull lift and drag in the flow frame, rotated by the angle of attack. Water from astern
        # (u_r < 0, e.g. wave orbital velocity at low speed) is the mirrored forward flow: the angle
        # stays in [-pi/2, pi/2] and the surge components flip with `ahead`, so drag always opposes
        # the flow (atan2(w_r, u_r) would give |alpha| near pi: 35x the drag, lift against damping).
        ahead = torch.where(u_r < 0, -1.0, 1.0).to(u_r.dtype)
        alpha = torch.atan2(w_r, u_r.abs())
        cl = self._cl_alpha * alpha
        qs = self._q_area * speed_r2
        f_drag = qs * (self._cd0 + self._induced * cl * cl)
        f_lift = qs * cl
        ca_, sa_ = torch.cos(alpha), torch.sin(alpha)
        x_ld = ahead * (-ca_ * f_drag + sa_ * f_lift)
        z_ld = -sa_ * f_drag - ca_ * f_lift

        # Cross-flow drag on strips: local sway v + x r, local heave w - x q
        vw = torch.stack((vv_r, w_r), -1).unsqueeze(-1)
        rq = torch.stack((omega[..., 2], -omega[..., 1]), -1).unsqueeze(-1)
        local = vw + rq * self._strip_x
        cf = (local.abs() * local) @ self._strip_w  # [*B, 2, 2]: (sway, heave) x (force, x*force)
        y_cf, n_cf = cf[..., 0, 0], cf[..., 0, 1]
        z_cf, m_cf = cf[..., 1, 0], -cf[..., 1, 1]

        # Fins (rudder, stern plane) at x = fin_x
        d_r, d_s, n_rpm = actuators.unbind(-1)
        # Fin lift reverses with the flow over the fins (signed dynamic pressure)
        y_r = -self._k_rudder * (ahead * u_rh2) * d_r
        z_s = -self._k_stern * (ahead * u_rv2) * d_s
        x_fin = y_r * d_r + z_s * d_s  # induced drag of the deflected fins

        # Propeller (forward only: rpm is limited to [0, rpm_max])
        n_rps = n_rpm * (1.0 / 60.0)
        # Advance speed 0.944 U through the water (folded into _t_nv, _q_nv): a current does not
        # change the thrust at a given speed through the water
        x_prop = self._t_n2 * n_rps * n_rps + self._t_nv * speed_r * n_rps
        k_prop = self._q_n2 * n_rps * n_rps + self._q_nv * speed_r * n_rps

        # Restoring moments (W = B, CB at the CO), Fossen (2021) §4.1 g(eta) with r_b = 0:
        # K = W (z_g cth sphi - y_g cth cphi), M = W (z_g sth + x_g cth cphi), N = -W (x_g cth sphi + y_g sth)
        cth = cos[..., 1]
        k_g = self._righting * cth * sin[..., 0]
        m_g = self._righting * sin[..., 1]
        n_g = 0.0
        if self._w_xg or self._w_yg:  # a CG off the centre line (constant per simulator)
            cth_cphi, cth_sphi = cth * cos[..., 0], cth * sin[..., 0]
            k_g = k_g - self._w_yg * cth_cphi
            m_g = m_g + self._w_xg * cth_cphi
            n_g = -(self._w_xg * cth_sphi + self._w_yg * sin[..., 1])

        x_fin_m = self.params.fin_x_m
        tau = torch.stack((
            x_prop + x_fin + x_ld,
            y_r + y_cf,
            z_s + z_cf + z_ld,
            k_prop - k_g,
            -x_fin_m * z_s + m_cf - m_g,
            x_fin_m * y_r + n_cf - n_g,
        ), -1) - coriolis - damp
        if fk_wrench is not None:
            tau = tau - fk_wrench
        acc = tau @ self._minv_t
        return acc if dnu_c is None else acc + torch.cat((dnu_c, torch.zeros_like(omega)), -1)

    def step(self, state: VehicleState, command: torch.Tensor, water_vel_n: torch.Tensor | None = None,
             water_acc_n: torch.Tensor | None = None) -> tuple[VehicleState, torch.Tensor]:
        """Advance one step ``dt``.

        Args:
            state: current state.
            command: ``[*B, 3]`` commanded rudder (rad), stern plane (rad), propeller (rpm); values
                outside the limits are saturated.
            water_vel_n, water_acc_n: ``[*B, 3]`` water velocity (m/s) and acceleration (m/s^2) at the
                vehicle, NED; None for still water.

        Returns:
            (next state, ``saturated [*B, 3]`` bool: which command entries were clipped).
        """
        if water_vel_n is None and water_acc_n is not None:  # it would be dropped: the still-water path
            raise ValueError("water_acc_n needs water_vel_n (pass zeros for water at rest that accelerates)")
        cmd, saturated = self.saturate(command)
        eta, nu = state.eta, state.nu
        ang = eta[..., 3:]
        cos, sin = torch.cos(ang), torch.sin(ang)
        rot = rotation_matrix(cos, sin)
        acc = self.accelerations(nu, state.actuators, cos, sin, rot, water_vel_n, water_acc_n)
        nu_next = nu + self.dt * acc
        pos_rate = (rot @ nu_next[..., :3].unsqueeze(-1)).squeeze(-1)
        ang_rate = euler_rates(cos, sin, nu_next[..., 3:])
        eta_next = eta + self.dt * torch.cat((pos_rate, ang_rate), -1)
        eta_next = torch.cat((eta_next[..., :3], wrap_angle(eta_next[..., 3:])), -1)
        act_next = cmd + (state.actuators - cmd) * self._lag
        return VehicleState(eta_next, nu_next, act_next), saturated
