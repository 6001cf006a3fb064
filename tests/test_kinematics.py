"""Rigid-body kinematics against independent references: rotation properties, the NED axes, and
Euler-angle rates integrated against the exact attitude under a constant body rate."""

import math

import torch

from oceandiv.physics.kinematics import euler_rates, rotation_matrix, wrap_angle

D = torch.float64


def rot(angles: torch.Tensor) -> torch.Tensor:
    return rotation_matrix(angles.cos(), angles.sin())


def test_rotation_is_proper_orthonormal():
    gen = torch.Generator().manual_seed(0)
    angles = (torch.rand(200, 3, generator=gen, dtype=D) - 0.5) * torch.tensor([2 * math.pi, 3.0, 2 * math.pi], dtype=D)
    r = rot(angles)
    torch.testing.assert_close(r @ r.mT, torch.eye(3, dtype=D).expand(200, 3, 3), atol=1e-12, rtol=0)
    torch.testing.assert_close(torch.linalg.det(r), torch.ones(200, dtype=D), atol=1e-12, rtol=0)


def test_heading_and_pitch_turn_the_body_x_axis_in_ned():
    e_x = torch.tensor([1.0, 0.0, 0.0], dtype=D)
    psi, theta = 0.7, 0.3
    torch.testing.assert_close(rot(torch.tensor([0.0, 0.0, psi], dtype=D)) @ e_x,
                               torch.tensor([math.cos(psi), math.sin(psi), 0.0], dtype=D))
    # nose up (theta > 0) points the body x axis upwards, i.e. towards negative z (NED: z down)
    torch.testing.assert_close(rot(torch.tensor([0.0, theta, 0.0], dtype=D)) @ e_x,
                               torch.tensor([math.cos(theta), 0.0, -math.sin(theta)], dtype=D))
    # roll (phi > 0, starboard down) turns the body y axis downwards
    phi = 0.4
    torch.testing.assert_close(rot(torch.tensor([phi, 0.0, 0.0], dtype=D)) @ torch.tensor([0.0, 1.0, 0.0], dtype=D),
                               torch.tensor([0.0, math.cos(phi), math.sin(phi)], dtype=D))


def test_euler_rates_are_the_body_rates_at_zero_attitude():
    omega = torch.tensor([0.1, -0.2, 0.3], dtype=D)
    z = torch.zeros(3, dtype=D)
    torch.testing.assert_close(euler_rates(z.cos(), z.sin(), omega), omega)


def test_integrated_euler_rates_reproduce_the_exact_attitude():
    """Constant body rate omega: R(T) = R(0) expm(S(omega) T) exactly. Integrating the Euler angles
    with ``euler_rates`` (RK4, fine step) must reach the same attitude, at non-zero roll and pitch."""
    angles0 = torch.tensor([0.3, -0.4, 1.0], dtype=D)
    omega = torch.tensor([0.05, 0.08, -0.12], dtype=D)
    skew = torch.tensor([[0.0, -omega[2], omega[1]], [omega[2], 0.0, -omega[0]], [-omega[1], omega[0], 0.0]],
                        dtype=D)
    T, n = 4.0, 400
    exact = rot(angles0) @ torch.linalg.matrix_exp(skew * T)

    def f(a):
        return euler_rates(a.cos(), a.sin(), omega)

    a, h = angles0.clone(), T / n
    for _ in range(n):
        k1 = f(a)
        k2 = f(a + 0.5 * h * k1)
        k3 = f(a + 0.5 * h * k2)
        k4 = f(a + h * k3)
        a = a + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert (rot(a) - rot(angles0)).abs().max() > 0.1  # the attitude did change
    torch.testing.assert_close(rot(a), exact, atol=1e-9, rtol=0)


def test_wrap_angle_range_and_equivalence():
    a = torch.linspace(-20.0, 20.0, 4001, dtype=D)
    w = wrap_angle(a)
    assert (w > -math.pi).all() and (w <= math.pi + 1e-15).all()
    torch.testing.assert_close(torch.remainder(w - a + math.pi, 2 * math.pi) - math.pi,
                               torch.zeros_like(a), atol=1e-12, rtol=0)
    assert wrap_angle(torch.tensor(-math.pi, dtype=D)).item() == math.pi
