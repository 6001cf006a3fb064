"""Propulsion/hover power model (docs/DESIGN.md §4.5) and the batched energy meter."""
import pytest
import torch

from oceandiv.physics.energy import PropulsionEnergy

# Hand computation at V = 1.5 m/s with the defaults:
#   F   = 0.5 * 0.7 * 60 * 1.5^2 = 21 * 2.25 = 47.25 N;  F V = 70.875 W
#   eta = -0.081 * 3.375 + 0.215 * 2.25 - 0.01 * 1.5 + 0.541
#       = -0.273375 + 0.48375 - 0.015 + 0.541 = 0.736375
#   P   = 70.875 / 0.736375 + 15 = 96.248514 + 15 = 111.248514 W
ETA_15, P_15 = 0.736375, 111.248514
# End of the validity range, V = 2.5: eta = -1.265625 + 1.34375 - 0.025 + 0.541 = 0.594125,
#   P = 21 * 15.625 / 0.594125 + 15 = 552.282769 + 15 = 567.282769 W.
# Beyond it (V = 3) eta stays 0.594125 (the raw cubic would give 0.259):
#   P = 21 * 27 / 0.594125 + 15 = 954.344624 + 15 = 969.344624 W.
ETA_25, P_25, P_3 = 0.594125, 567.282769, 969.344624


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_moving_power_matches_hand_computation(dtype):
    m = PropulsionEnergy()
    v = torch.tensor([1.5, 2.5, 3.0, 0.0], dtype=dtype)
    p = m.moving_power_w(v)
    assert p.dtype == dtype
    expected = torch.tensor([P_15, P_25, P_3, 15.0], dtype=torch.float64)
    assert torch.allclose(p.double(), expected, rtol=1e-6 if dtype == torch.float64 else 1e-5, atol=0.0)
    eta = m.propulsion_efficiency(v.double())
    assert torch.allclose(eta, torch.tensor([ETA_15, ETA_25, ETA_25, 0.541], dtype=torch.float64), rtol=1e-12)


def test_hover_power_is_105_w():
    assert PropulsionEnergy().hover_power_w() == 105.0


def test_power_positive_and_strictly_increasing_over_speed_range():
    v = torch.linspace(0.0, 2.5, 501, dtype=torch.float64)
    p = PropulsionEnergy().moving_power_w(v)
    assert torch.all(p > 0)
    assert torch.all(p[1:] > p[:-1])
    # and it keeps increasing past the clamp (continuous at 2.5 m/s)
    beyond = PropulsionEnergy().moving_power_w(torch.linspace(2.5, 4.0, 100, dtype=torch.float64))
    assert torch.all(beyond[1:] > beyond[:-1]) and torch.isfinite(beyond).all()


def test_negative_speed_costs_its_magnitude():
    m = PropulsionEnergy()
    v = torch.tensor([0.7, 1.5], dtype=torch.float64)
    assert torch.equal(m.moving_power_w(-v), m.moving_power_w(v))
    assert torch.equal(m.propulsion_efficiency(-v), m.propulsion_efficiency(v))


def test_power_w_selects_hover_where_mask_true():
    m = PropulsionEnergy()
    speed = torch.full((2, 3), 1.5, dtype=torch.float64)
    hovering = torch.tensor([[True, False, False], [False, False, True]])
    p = m.power_w(speed, hovering)
    assert p.shape == (2, 3) and p.dtype == torch.float64
    expected = torch.where(hovering, torch.tensor(105.0, dtype=torch.float64), torch.tensor(P_15, dtype=torch.float64))
    assert torch.allclose(p, expected, rtol=1e-6)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"drag_coefficient": 0.0}, "drag_coefficient"),
        ({"reference_area": -1.0}, "reference_area"),
        ({"hotel_power_w": -1.0}, "hotel_power_w"),
        ({"hover_thruster_power_w": float("nan")}, "hover_thruster_power_w"),
        ({"efficiency_max_speed_mps": 0.0}, "efficiency_max_speed_mps"),
        # raw cubic at 3.5 m/s: -3.472875 + 2.63375 - 0.035 + 0.541 = -0.333 < MIN_EFFICIENCY
        ({"efficiency_max_speed_mps": 3.5}, "efficiency_coeffs"),
        ({"efficiency_coeffs": (0.0, 0.0, 0.0, 1.2)}, "efficiency_coeffs"),
        ({"efficiency_coeffs": (0.0, 0.0, 0.5)}, "efficiency_coeffs"),
        # interior minima with fine endpoints (0.51 and 0.135 for the first, 0.5 and 0.5 for the second):
        # 0.5 (V - 1)^2 + 0.01 = 0.5 V^2 - V + 0.51 dips to 0.01 at V = 1;
        # 1.2 V (V - 1)(V - 2) + 0.5 = 1.2 V^3 - 3.6 V^2 + 2.4 V + 0.5 dips to
        # 0.5 - 1.2 * 0.3849 = 0.0381 at V = 1 + 1/sqrt(3)
        ({"efficiency_coeffs": (0.0, 0.5, -1.0, 0.51), "efficiency_max_speed_mps": 1.5}, "efficiency_coeffs"),
        ({"efficiency_coeffs": (1.2, -3.6, 2.4, 0.5), "efficiency_max_speed_mps": 2.0}, "efficiency_coeffs"),
        ({"hotel_power_w": "15"}, r"^PropulsionEnergy.hotel_power_w must be finite and >= 0, got '15'"),
        ({"drag_coefficient": None}, r"^PropulsionEnergy.drag_coefficient must be finite"),
    ],
)
def test_bad_values_rejected(kwargs, name):
    with pytest.raises(ValueError, match=name):
        PropulsionEnergy(**kwargs)


def test_valid_alternative_efficiency_fits_accepted():
    # default cubic down to eta(3) = 0.259 at 3 m/s; 1.0 V (V - 1)(V - 2) + 0.5 stays in [0.115, 0.885]
    assert PropulsionEnergy(efficiency_max_speed_mps=3.0).efficiency_max_speed_mps == 3.0
    m = PropulsionEnergy(efficiency_coeffs=(1.0, -3.0, 2.0, 0.5), efficiency_max_speed_mps=2.0)
    assert m.propulsion_efficiency(torch.tensor([1.0], dtype=torch.float64)).item() == pytest.approx(0.5)
