"""Rigid-body kinematics in the NED frame (z down), batched over any leading dims.

Euler angles follow the zyx convention (Fossen 2021, Handbook of Marine Craft Hydrodynamics and
Motion Control, 2nd ed., §2.2.1): ``R = Rz(psi) Ry(theta) Rx(phi)`` maps body-frame vectors to NED.
Positive pitch ``theta`` raises the nose; positive yaw ``psi`` turns from north towards east.
"""

from __future__ import annotations

import math

import torch

__all__ = ["wrap_angle", "rotation_matrix", "euler_rates", "yaw_rate"]


def wrap_angle(a):
    """Wrap angles (rad) to (-pi, pi]: a tensor (``torch.remainder``) or a NumPy array or float
    (``np.remainder``), the same formula for both."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def rotation_matrix(cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Body-to-NED rotation ``[*B, 3, 3]`` from the cosines and sines of (phi, theta, psi) ``[*B, 3]``.

    Taking cos/sin rather than angles lets the caller share them with :func:`euler_rates`.
    Fossen (2021) eq. (2.18).
    """
    cphi, cth, cpsi = cos.unbind(-1)
    sphi, sth, spsi = sin.unbind(-1)
    rows = (
        cpsi * cth, -spsi * cphi + cpsi * sth * sphi, spsi * sphi + cpsi * cphi * sth,
        spsi * cth, cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi,
        -sth, cth * sphi, cth * cphi,
    )
    return torch.stack(rows, -1).unflatten(-1, (3, 3))


def euler_rates(cos: torch.Tensor, sin: torch.Tensor, omega: torch.Tensor) -> torch.Tensor:
    """Euler-angle rates ``[*B, 3]`` (rad/s) from body rates ``omega = (p, q, r)``.

    Fossen (2021) eq. (2.41); singular at theta = +-90 deg, where |cos(theta)| is floored at 1e-6
    with its sign kept (a REMUS never gets there under its pitch-limited controllers; the floor only
    keeps the integrator finite).
    """
    cphi, cth, _ = cos.unbind(-1)
    sphi, sth, _ = sin.unbind(-1)
    p, q, r = omega.unbind(-1)
    cth = _floor_cos(cth)
    qr = q * sphi + r * cphi
    return torch.stack((p + qr * sth / cth, q * cphi - r * sphi, qr / cth), -1)


def yaw_rate(cos_phi: torch.Tensor, sin_phi: torch.Tensor, cos_theta: torch.Tensor,
             q: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    """Heading rate psi_dot = (q sin(phi) + r cos(phi)) / cos(theta) (rad/s), the third row of
    Fossen (2021) eq. (2.41), with :func:`euler_rates`' floor on |cos(theta)|. It differs from the
    body yaw rate r once the vehicle rolls or pitches (in VES rolls reach about 26 deg)."""
    return (q * sin_phi + r * cos_phi) / _floor_cos(cos_theta)


def _floor_cos(cth: torch.Tensor) -> torch.Tensor:
    return torch.where(cth < 0, cth.clamp_max(-1e-6), cth.clamp_min(1e-6))
