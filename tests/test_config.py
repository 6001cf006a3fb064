"""Hydra config groups: every option composes and builds; bad values fail naming the key."""

import dataclasses

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import MissingConfigException

from oceandiv.config import CONF_DIR, controller_from_cfg, sea_state_from_cfg
from oceandiv.control.autopilot import CONTROLLERS, build_controller
from oceandiv.physics.ocean import SEA_STATES

SEA = sorted(p.stem for p in (CONF_DIR / "sea_state").glob("*.yaml"))
CTRL = sorted(p.stem for p in (CONF_DIR / "controller").glob("*.yaml"))


def _compose(overrides=(), name="config"):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


def test_groups_hold_the_expected_options():
    assert SEA == ["es", "ideal", "ves"]
    assert CTRL == ["pid", "s_surface", "smc"]


@pytest.mark.parametrize("name", SEA)
def test_every_sea_state_composes_and_matches_its_preset(name):
    cfg = _compose([f"sea_state={name}"])
    assert sea_state_from_cfg(cfg.sea_state) == SEA_STATES[name]


@pytest.mark.parametrize("name", CTRL)
def test_every_controller_composes_and_builds_with_library_defaults(name):
    cfg = _compose([f"controller={name}"])
    built = controller_from_cfg(cfg.controller, dt=0.05)
    assert built["name"] == name
    defaults = dataclasses.asdict(CONTROLLERS[name][1]())
    got = {k: (tuple(v) if isinstance(v, list) else v) for k, v in built.items() if k != "name"}
    assert got == defaults  # the yaml documents exactly the library's defaults
    ctrl = build_controller(built)
    assert isinstance(ctrl, CONTROLLERS[name][0])


@pytest.mark.parametrize("overrides, key", [
    (["sea_state.hs_m=-1.0"], "hs_m"),
    (["sea_state.n_components=0"], "n_components"),
    (["sea_state.tp_s=0.0"], "tp_s"),
    (["sea_state.gamma=abc"], "gamma"),
    (["+sea_state.bogus=1"], "bogus"),
])
def test_bad_sea_state_values_are_rejected_naming_the_key(overrides, key):
    cfg = _compose(overrides)
    with pytest.raises(ValueError, match=key):
        sea_state_from_cfg(cfg.sea_state)


@pytest.mark.parametrize("overrides, key", [
    (["controller=pid", "controller.kp=[1.0,2.0,3.0]"], "kp"),
    (["controller=s_surface", "controller.zeta1=[-1.0,1.0]"], "zeta1"),
    (["controller=smc", "controller.switching=bang"], "switching"),
    (["controller=pid", "+controller.gain=3"], "gain"),
])
def test_bad_controller_values_are_rejected_naming_the_key(overrides, key):
    cfg = _compose(overrides)
    with pytest.raises(ValueError, match=key):
        controller_from_cfg(cfg.controller, dt=0.05)


def test_zero_time_step_is_rejected():
    cfg = _compose(["controller=pid"])
    with pytest.raises(ValueError, match="dt"):
        controller_from_cfg(cfg.controller, dt=0.0)


def test_unknown_group_option_lists_the_allowed_ones():
    with pytest.raises(MissingConfigException) as e:
        _compose(["sea_state=stormy"])
    msg = str(e.value)
    assert "stormy" in msg and all(n in msg for n in SEA)


def test_simulate_config_composes():
    cfg = _compose(["sea_state=ves", "controller=smc"], name="simulate")
    assert cfg.sea_state.name == "ves" and cfg.controller.name == "smc"
