"""Hydra config groups: every option composes and builds; bad values fail naming the key."""

import dataclasses

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import MissingConfigException
from omegaconf import open_dict

from oceandiv.config import CONF_DIR, controller_from_cfg, float_setting, int_setting, sea_state_from_cfg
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


# The patterns are anchored: a schema error lists every allowed key after the offending one.
@pytest.mark.parametrize("overrides, key", [
    (["sea_state.hs_m=-1.0"], "hs_m"),
    (["sea_state.n_components=0"], "n_components"),
    (["sea_state.tp_s=0.0"], "tp_s"),
    (["sea_state.gamma=abc"], "gamma"),
    (["+sea_state.bogus=1"], "bogus"),
])
def test_bad_sea_state_values_are_rejected_naming_the_key(overrides, key):
    cfg = _compose(overrides)
    with pytest.raises(ValueError, match=rf"^sea_state\.{key}\b"):
        sea_state_from_cfg(cfg.sea_state)


@pytest.mark.parametrize("overrides, key", [
    (["controller=pid", "controller.kp=[1.0,2.0,3.0]"], "kp"),
    (["controller=s_surface", "controller.zeta1=[-1.0,1.0]"], r"yaw\.zeta1"),
    (["controller=smc", "controller.switching=bang"], "switching"),
    (["controller=pid", "+controller.gain=3"], "gain"),
])
def test_bad_controller_values_are_rejected_naming_the_key(overrides, key):
    cfg = _compose(overrides)
    with pytest.raises(ValueError, match=rf"^controller\.{key}\b"):
        controller_from_cfg(cfg.controller, dt=0.05)


@pytest.mark.parametrize("value", ["2.5", "true", "abc", "0"])
def test_a_bad_env_count_is_refused_not_truncated(value):
    from oceandiv.training.builders import make_env

    with pytest.raises(ValueError, match=r"^env\.n_envs must be an integer >= 1, got "):
        make_env(_compose(["experiment=quick", f"env.n_envs={value}"]))


def test_a_whole_float_for_an_integer_env_key_is_taken_and_a_fraction_refused():
    """Hydra reads ``env.n_auv=2.0`` (or ``1e2``) as a float, as for the other groups' integer keys."""
    from oceandiv.training.builders import make_env

    assert make_env(_compose(["experiment=quick", "env.n_auv=3.0", "env.n_envs=1"])).n_auv == 3
    with pytest.raises(ValueError, match=r"^env\.n_auv must be an integer >= 1, got 2.5"):
        make_env(_compose(["experiment=quick", "env.n_auv=2.5"]))


def test_hold_when_stopped_is_on_from_conf_and_off_for_a_config_saved_without_it():
    """A run saved before env.hold_when_stopped existed was trained without the hold; its config
    must build that autopilot again (evaluate.py, record.py, the experiments on old runs)."""
    from oceandiv.training.builders import make_env

    cfg = _compose(["experiment=quick", "env.n_envs=1"])
    assert make_env(cfg).loop.autopilot.hold_when_stopped is True
    old = cfg.copy()
    with open_dict(old):
        del old.env["hold_when_stopped"]
    assert make_env(old).loop.autopilot.hold_when_stopped is False
    assert make_env(_compose(["experiment=quick", "env.hold_when_stopped=false"])).loop.autopilot.hold_when_stopped is False
    with pytest.raises(ValueError, match=r"env\.hold_when_stopped must be true or false, got 1"):
        make_env(_compose(["experiment=quick", "env.hold_when_stopped=1"]))


def test_device_names_are_parsed_whole_and_checked_against_the_machine():
    from oceandiv.config import resolve_device

    assert resolve_device("cpu") == torch.device("cpu") and resolve_device("auto").type in ("cpu", "cuda")
    for bad in ("cudafoo", "cuda:x", "gpu"):
        with pytest.raises(ValueError, match=rf"device must be one of auto, cpu, cuda\[:N\], got '{bad}'"):
            resolve_device(bad)
    if torch.cuda.device_count() < 8:  # no CUDA here, or fewer than 8 devices: refused by name, not later
        with pytest.raises(ValueError, match=r"device='cuda:7'"):
            resolve_device("cuda:7")


def test_zero_time_step_is_rejected():
    cfg = _compose(["controller=pid"])
    with pytest.raises(ValueError, match="dt"):
        controller_from_cfg(cfg.controller, dt=0.0)


def test_unknown_group_option_lists_the_allowed_ones():
    with pytest.raises(MissingConfigException) as e:
        _compose(["sea_state=stormy"])
    msg = str(e.value)
    assert "stormy" in msg and all(n in msg for n in SEA)


def test_recipe_settings_take_whole_numbers_and_refuse_the_rest_by_name():
    cfg = {"seeds": 3, "big": 2e3, "frac": 1.5, "flag": True, "text": "4", "dt": 0.05, "inf": float("inf")}
    assert int_setting(cfg, "seeds", 1) == 3 and int_setting(cfg, "big") == 2000
    assert isinstance(int_setting(cfg, "big"), int)
    for key in ("frac", "flag", "text"):
        with pytest.raises(ValueError, match=f"^{key} must be an integer, got"):
            int_setting(cfg, key)
    with pytest.raises(ValueError, match=r"^seeds must be an integer >= 4, got 3$"):
        int_setting(cfg, "seeds", 4)
    assert float_setting(cfg, "dt", above=0.0) == 0.05 and float_setting(cfg, "seeds") == 3.0
    with pytest.raises(ValueError, match=r"^dt must be a finite number > 0.05, got 0.05$"):
        float_setting(cfg, "dt", above=0.05)
    for key in ("inf", "flag", "text"):
        with pytest.raises(ValueError, match=f"^{key} must be a finite number, got"):
            float_setting(cfg, key)


def test_recipe_flags_and_name_lists_refuse_what_they_would_misread_by_name():
    from omegaconf import OmegaConf

    from oceandiv.config import bool_setting, names_setting

    cfg = OmegaConf.create({"force": "no", "on": True, "stages": "fig4", "many": ["fig4", "table2"], "num": 3,
                            "mixed": ["a", 1]})
    with pytest.raises(ValueError, match=r"^force must be true or false, got 'no'$"):  # bool("no") is True
        bool_setting(cfg, "force")
    assert bool_setting(cfg, "on") is True and bool_setting(cfg, "absent", False) is False
    assert names_setting(cfg, "stages") == ["fig4"]  # list("fig4") was ['f', 'i', 'g', '4']
    assert names_setting(cfg, "many") == ["fig4", "table2"] and names_setting(cfg, "absent", ("x",)) == ["x"]
    for key in ("num", "mixed"):
        with pytest.raises(ValueError, match=rf"^{key} must be a name or a list of names"):
            names_setting(cfg, key)


@pytest.mark.parametrize("recipe", ["evaluate", "record"])
def test_recipes_that_take_a_checkpoint_list_the_sea_states_for_an_unknown_one(recipe):
    """Their sea_state / controller groups were optional, so a misspelt option was dropped silently."""
    from hydra import compose, initialize_config_dir

    from oceandiv.config import CONF_DIR

    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        assert compose(recipe, overrides=["checkpoint=x"]).get("sea_state") is None
        with pytest.raises(MissingConfigException, match="sea_state/rough"):
            compose(recipe, overrides=["checkpoint=x", "sea_state=rough"])
        with pytest.raises(MissingConfigException, match="controller/lqr"):
            compose(recipe, overrides=["checkpoint=x", "controller=lqr"])


def test_simulate_config_composes():
    cfg = _compose(["sea_state=ves", "controller=smc"], name="simulate")
    assert cfg.sea_state.name == "ves" and cfg.controller.name == "smc"


AGENTS = sorted(p.stem for p in (CONF_DIR / "agent").glob("*.yaml"))
EXPERIMENTS = sorted(p.stem for p in (CONF_DIR / "experiment").glob("*.yaml"))
ENVS = sorted(p.stem for p in (CONF_DIR / "env").glob("*.yaml"))


@pytest.mark.parametrize("agent", AGENTS)
@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_agent_and_experiment_composes_and_builds(agent, experiment):
    from omegaconf import OmegaConf

    from oceandiv.training.builders import make_agent, make_env, make_transformed_env

    cfg = OmegaConf.to_container(_compose([f"agent={agent}", f"experiment={experiment}", "device=cpu"]),
                                 resolve=False)
    assert cfg["agent"]["name"] == agent
    env = make_transformed_env(make_env(cfg, n_envs=1), int(cfg["agent"]["history_length"]))
    built = make_agent(cfg["agent"], env)
    assert built.name == agent and (built.diffusion_actor is not None) == (agent == "diffusion_td3")


def test_selection_and_the_diffusion_target_score_with_the_critic_td3_trains():
    """The selector and the diffusion loss must use the TD3 loss's online critic parameters: TD3Loss
    keeps its own copies, so a selector on the critic as built would rank with weights that never
    train, and one on the target critic with lagging ones (only the slow learning test would notice)."""
    from omegaconf import OmegaConf

    from oceandiv.training.builders import make_agent, make_env, make_transformed_env

    cfg = OmegaConf.to_container(_compose(["agent=diffusion_td3", "experiment=quick", "device=cpu"]), resolve=False)
    base = make_env(cfg, n_envs=1)
    env = make_transformed_env(base, int(cfg["agent"]["history_length"]))
    agent = make_agent(cfg["agent"], env)
    trained = agent.td3_loss.qvalue_network_params
    for twin in (agent.policy.selector.critic, agent.diffusion_loss.critic):
        assert twin.params is trained
    # and through the values: a change to the trained parameters reaches the selector's scores
    td = env.reset()
    action = torch.zeros(*td.batch_size, base.n_auv, 3)
    before = agent.policy.selector.critic(td, action)
    with torch.no_grad():
        for p in trained.values(True, True):
            p.add_(0.05)
    assert not torch.allclose(agent.policy.selector.critic(td, action), before)


def test_the_agents_generators_share_no_stream_across_purposes_or_run_seeds():
    """Runs seeded 0, 1, 2: the proposal, selection and diffusion-loss generators and the global
    torch RNG of every run start apart (with seeds s, s + 1, s + 2, run 0's selector would draw run
    1's proposals)."""
    import torch
    from omegaconf import OmegaConf

    from oceandiv.rng import stream_seed
    from oceandiv.training.builders import make_agent, make_env, make_transformed_env

    cfg = OmegaConf.to_container(_compose(["agent=diffusion_td3", "experiment=quick", "device=cpu"]), resolve=False)
    env = make_transformed_env(make_env(cfg, n_envs=1), int(cfg["agent"]["history_length"]))
    firsts = {}
    for seed in range(3):
        agent = make_agent(cfg["agent"], env, seed=seed)
        gens = {"actor": agent.diffusion_actor.generator(torch.device("cpu")),
                "selector": agent.policy.selector.generator, "loss": agent.diffusion_loss.generator,
                "torch": torch.Generator().manual_seed(stream_seed(seed, "torch"))}  # Trainer: test_training.py
        firsts.update({(seed, k): tuple(torch.randn(4, generator=g).tolist()) for k, g in gens.items()})
    assert len(set(firsts.values())) == len(firsts) == 12


@pytest.mark.parametrize("override, message", [
    ("+agent.diffusion.n_candiates=10", r"agent.diffusion.n_candiates: Key 'n_candiates' not in"),
    ("+agent.bach_size=32", r"agent.bach_size: Key 'bach_size' not in"),
    ("agent.batch_size=0", r"agent.batch_size must be an integer >= 1, got 0"),
    ("agent.policy_delay=1.5", r"agent.policy_delay: .*1.5"),
    ("agent.diffusion.lr=0", r"agent.diffusion.lr must be a finite number > 0.0, got 0.0"),
    ("agent.diffusion.n_steps=2000", r"agent.diffusion.n_steps \(2000\) must be <= agent.diffusion.train_steps \(1000\)"),
    ("agent.diffusion.method=euler", r"agent.diffusion.method must be one of \['ddpm', 'ddim'\], got 'euler'"),
    ("agent.diffusion.channels=[64]", r"agent.diffusion.channels must be two widths"),
    ("agent.diffusion.include_actor=maybe", r"agent.diffusion.include_actor must be true or false, got 'maybe'"),
    ("agent.diffusion.compile=sometimes", r"agent.diffusion.compile must be true or false, got 'sometimes'"),
    ("agent.diffusion.include_actor=1", r"agent.diffusion.include_actor must be true or false, got 1"),
    ("agent.warmup=none", r"agent.warmup must be one of \['random', 'policy'\], got 'none'"),
    ("agent.gamma=1.5", r"agent.gamma must be in \[0, 1\], got 1.5"),
    ("agent.exploration_sigma_end=0.5", r"agent.exploration_sigma_end \(0.5\) must be <= agent.exploration_sigma "
                                        r"\(0.3\)"),
    ("agent.exploration_sigma=0", r"agent.exploration_sigma_end \(0.05\) must be <= agent.exploration_sigma \(0.0\)"),
    ("agent.diffusion.ddim_eta=1.5", r"agent.diffusion.ddim_eta must be in \[0, 1\], got 1.5"),
    ("agent.diffusion.ddim_eta=-0.1", r"agent.diffusion.ddim_eta must be a finite number >= 0.0, got -0.1"),
    ("agent.diffusion.beta_end=0.5", r"agent.diffusion.train_steps=1000, beta_start=0.0001 and beta_end=0.5 give "
                                     r"abar_T = [0-9.e-]+, below 1e-14"),
])
def test_bad_agent_configs_name_the_key(override, message):
    from oceandiv.training.agent_settings import check_agent_config

    cfg = _compose(["agent=diffusion_td3", override])
    with pytest.raises(ValueError, match=message):
        check_agent_config(cfg["agent"])


def test_agent_settings_built_directly_refuse_bools_as_numbers_and_take_constant_betas():
    """Without the structured config in front (a recipe composing the settings itself), True is not 1."""
    from oceandiv.training.agent_settings import DiffusionSettings

    with pytest.raises(ValueError, match=r"^agent.diffusion.select_temperature must be a finite number > 0.0, got True"):
        DiffusionSettings(select_temperature=True)
    with pytest.raises(ValueError, match=r"^agent.diffusion.channels must be a non-empty list of integers >= 1"):
        DiffusionSettings(channels=(True, 8))
    assert DiffusionSettings(beta_start=0.01, beta_end=0.01).beta_end == 0.01  # as DDPMSchedule takes them


@pytest.mark.parametrize("settings, kwargs, message", [
    ("training.loop.TrainSettings", dict(episodes=True), r"^train.episodes must be an integer >= 1, got True"),
    ("training.loop.TrainSettings", dict(updates_per_step=True),
     r"^train.updates_per_step must be a finite number >= 0, got True"),
    ("training.evaluation.EvalSettings", dict(seeds=True), r"^eval.seeds must be an integer >= 1, got True"),
    ("training.distributed.CollectorSettings", dict(num_workers=True),
     r"^collector.num_workers must be an integer >= 1, got True"),
    ("training.distributed.CollectorSettings", dict(backend="ray", cpus_per_worker=True),
     r"^collector.cpus_per_worker must be > 0, got True"),
    ("training.agent_settings.AgentSettings", dict(name="td3", gamma=True), r"^agent.gamma must be in \[0, 1\], got True"),
    ("training.agent_settings.AgentSettings", dict(name="td3", tau=True), r"^agent.tau must be in \(0, 1\], got True"),
    ("physics.acoustics.AcousticChannel", dict(frequency_khz=True), r"^env.channel.frequency_khz .* got True"),
    ("physics.energy.PropulsionEnergy", dict(hotel_power_w=True), r"^PropulsionEnergy.hotel_power_w .* got True"),
    ("control.pid.PIDConfig", dict(dt=True), r"^controller.dt must be a finite number > 0, got True"),
    ("control.smc.SMCConfig", dict(dt=True), r"^controller.dt must be a finite number > 0, got True"),
    ("control.s_surface.SSurfaceConfig", dict(dt=True), r"^controller.dt must be a finite number > 0, got True"),
    ("control.pid.PIDConfig", dict(kp=(True, 1.0)), r"^controller.kp must be a \(yaw, depth\) pair of numbers"),
])
def test_settings_dataclasses_built_directly_refuse_bools_as_numbers(settings, kwargs, message):
    """Python's True is an int; a settings class built without the structured config must still refuse it."""
    import importlib

    module, name = settings.rsplit(".", 1)
    with pytest.raises(ValueError, match=message):
        getattr(importlib.import_module(f"oceandiv.{module}"), name)(**kwargs)


def test_an_env_acting_outside_the_unit_box_is_refused_by_name():
    """The agents act in [-1, 1]; an env with other action bounds is named, not clipped inconsistently."""
    from omegaconf import OmegaConf
    from torchrl.data import Bounded
    from torchrl.envs import GymEnv

    from oceandiv.training.builders import Keys, make_agent, make_transformed_env

    keys, cfg = Keys.single_agent(), OmegaConf.to_container(_compose(["agent=td3"])["agent"])
    base = GymEnv("Pendulum-v1")  # torque in [-2, 2]
    with pytest.raises(ValueError, match=r"action spec at 'action' must be bounded to \[-1, 1\].*got Bounded"
                                         r"Continuous \[-2.0, 2.0\]"):
        make_agent(cfg, make_transformed_env(base, 1, keys), keys)
    base.action_spec = Bounded(-1.0, 1.0, base.action_spec.shape)  # rescaled: accepted
    assert make_agent(cfg, make_transformed_env(base, 1, keys), keys).name == "td3"


def test_agent_check_leaves_a_config_as_it_is():
    """An older config without a key keeps the code's meaning of its absence (e.g. time_hidden)."""
    from omegaconf import OmegaConf

    from oceandiv.config import time_hidden_of
    from oceandiv.training.agent_settings import check_agent_config

    cfg = OmegaConf.to_container(_compose(["agent=diffusion_td3", "agent.diffusion.embed_dim=32"])["agent"])
    del cfg["diffusion"]["time_hidden"]
    out = check_agent_config(cfg)
    assert out == cfg and "time_hidden" not in out["diffusion"] and time_hidden_of(out["diffusion"]) == 128
    with pytest.raises(ValueError, match="agent.diffusion is required with agent.name='diffusion_td3'"):
        check_agent_config({k: v for k, v in cfg.items() if k != "diffusion"})
    # a key without such a meaning is refused by name (the builder failed on it with a bare KeyError)
    for group, key in (("agent", "actor_hidden"), ("agent.diffusion", "q_eta")):
        broken = _compose(["agent=diffusion_td3", f"~{group}.{key}"])["agent"]
        with pytest.raises(ValueError, match=rf"^{group} lacks \['{key}'\]: required keys"):
            check_agent_config(broken)


@pytest.mark.parametrize("env", ENVS)
def test_every_env_config_builds(env):
    from omegaconf import OmegaConf

    from oceandiv.training.builders import make_env

    cfg = OmegaConf.to_container(_compose([f"env={env}", "device=cpu"]), resolve=False)
    built = make_env(cfg, n_envs=2)
    assert tuple(built.batch_size) == (2,)
    # without keys, the builders take the env's own (single-agent tracking: plain keys; they used to
    # assume the multi-agent ones and fail with a bare KeyError ('agents', 'state'))
    from oceandiv.training.builders import keys_for, make_agent, make_transformed_env

    for agent in ("td3", "diffusion_td3"):
        acfg = OmegaConf.to_container(_compose([f"env={env}", f"agent={agent}", "agent.diffusion.n_steps=2"]
                                               if agent == "diffusion_td3" else [f"env={env}"]).agent)
        tenv = make_transformed_env(built, 2)
        td = tenv.step(make_agent(acfg, tenv).policy(tenv.reset()))  # the policy's action steps the env
        assert keys_for(built).reward in td["next"].keys(True)


def test_agent_defaults_are_the_papers_table_one():
    cfg = _compose(["agent=diffusion_td3"])
    a, d = cfg.agent, cfg.agent.diffusion
    assert (d.train_steps, d.n_steps, d.beta_start, d.beta_end) == (1000, 50, 1e-4, 0.02)
    assert (a.history_length, d.n_candidates, d.embed_dim, d.time_hidden) == (10, 5, 256, 1024)
    assert (a.batch_size, d.batch_size, a.lr_critic, d.lr, a.gamma) == (64, 32, 1e-3, 1e-4, 0.97)
    assert list(a.critic_hidden) == [128, 128] and list(a.actor_hidden) == [128, 128, 128]
    assert a.noise_clip == 0.5


def test_a_diffusion_setting_in_a_sweep_over_both_agents_takes_the_plus_plus_form():
    """td3 has no `diffusion` block: `agent.diffusion.n_steps=10` fails its jobs; `++` sets it on
    diffusion_td3 (its other settings kept) and adds a block td3 validates and ignores."""
    from hydra.errors import ConfigCompositionException
    from omegaconf import OmegaConf

    from oceandiv.training.agent_settings import check_agent_config

    with pytest.raises(ConfigCompositionException, match="Could not override 'agent.diffusion.n_steps'"):
        _compose(["agent=td3", "agent.diffusion.n_steps=10"])
    d = _compose(["agent=diffusion_td3", "++agent.diffusion.n_steps=10"]).agent
    assert d.diffusion.n_steps == 10 and d.diffusion.n_candidates == 5
    t = OmegaConf.to_container(_compose(["agent=td3", "++agent.diffusion.n_steps=10"]).agent)
    assert t["name"] == "td3" and check_agent_config(t)["diffusion"] == {"n_steps": 10}


def test_hydra_multirun_runs_as_a_subprocess_into_a_sweep_dir(tmp_path):
    import subprocess
    import sys

    root = CONF_DIR.parent
    cmd = [sys.executable, str(root / "recipes" / "train.py"), "-m", "experiment=quick", "agent=td3,diffusion_td3",
           "++agent.diffusion.n_steps=2", "++agent.diffusion.channels=[16,32]", "++agent.diffusion.embed_dim=32",
           "train.episodes=2", "eval.episodes=0", "eval.record=false", f"hydra.sweep.dir={tmp_path}"]
    out = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    runs = sorted(p.parent.parent for p in tmp_path.rglob("checkpoints/last.pt"))
    assert len(runs) == 2, runs
    assert {p.name.split("_")[1] for p in runs} == {"td3", "diffusion"}
    for run in runs:
        assert (run / "training_curves.png").stat().st_size > 0


def test_agent_config_values_reach_the_built_modules():
    from omegaconf import OmegaConf

    from oceandiv.training.builders import make_agent, make_env, make_transformed_env

    cfg = OmegaConf.to_container(_compose([
        "agent=diffusion_td3", "device=cpu", "agent.gamma=0.9", "agent.policy_noise=0.3", "agent.noise_clip=0.4",
        "agent.tau=0.01", "agent.diffusion.n_candidates=3", "agent.diffusion.n_steps=7",
        "agent.diffusion.method=ddim", "agent.diffusion.select_mode=softmax", "agent.diffusion.select_reduce=mean",
        "agent.diffusion.include_actor=true", "agent.diffusion.target=q_weighted", "agent.lr_critic=0.002",
        "agent.diffusion.compile=true", "agent.lr_actor=0.0007", "agent.diffusion.lr=0.0003",
        "agent.diffusion.q_eta=0.02", "agent.diffusion.select_temperature=0.5", "agent.diffusion.prior_std=0.7",
        "agent.diffusion.precondition=gaussian_prior", "agent.diffusion.noise_scale_start=0.9",
        "agent.diffusion.noise_scale_end=0.3", "agent.diffusion.noise_decay_frames=5000",
        "agent.diffusion.beta_start=0.0002", "agent.diffusion.beta_end=0.03", "agent.diffusion.train_steps=500",
        "agent.diffusion.ddim_eta=0.4"]),
        resolve=False)
    env = make_transformed_env(make_env(cfg, n_envs=1), int(cfg["agent"]["history_length"]))
    a = make_agent(cfg["agent"], env)
    loss = a.td3_loss
    assert loss.value_estimator.gamma == pytest.approx(0.9)
    assert (loss.policy_noise, loss.noise_clip) == pytest.approx((0.3, 0.4))
    assert a.target_updater.eps == pytest.approx(0.99)  # SoftUpdate keeps 1 - tau
    d = a.diffusion_actor
    assert (d.n_candidates, d.n_steps, d.method, d.compiled_sampler, d.eta) == (3, 7, "ddim", True, 0.4)
    sel = a.policy.selector
    assert (sel.mode, sel.reduce) == ("softmax", "mean") and sel.actor is not None
    assert a.diffusion_loss.target == "q_weighted"
    assert a.optimizers["critic"].param_groups[0]["lr"] == pytest.approx(0.002)
    assert a.optimizers["actor"].param_groups[0]["lr"] == pytest.approx(0.0007)
    assert a.optimizers["diffusion"].param_groups[0]["lr"] == pytest.approx(0.0003)
    assert {id(p) for g in a.optimizers["diffusion"].param_groups for p in g["params"]} == \
        {id(p) for p in d.denoiser.parameters()}
    assert (a.diffusion_loss.eta, sel.temperature) == pytest.approx((0.02, 0.5))
    # q_weighted: V(s) = Q(s, mu(s)) with the TD3 actor being trained
    base = a.diffusion_loss.baseline_actor
    assert {p.data_ptr() for p in base.parameters()} == \
        {p.data_ptr() for p in loss.actor_network_params.values(True, True)}
    assert d.denoiser.prior_std == pytest.approx(0.7)
    ns = a.noise_schedule
    assert (ns.start, ns.end, ns.decay_steps) == (pytest.approx(0.9), pytest.approx(0.3), 5000)
    assert d.noise_scale == pytest.approx(0.9)
    sch = d.schedule
    assert sch.num_train_steps == 500
    assert (sch.betas[0].item(), sch.betas[-1].item()) == pytest.approx((0.0002, 0.03))

    td3 = make_agent(OmegaConf.to_container(_compose([
        "agent=td3", "device=cpu", "agent.exploration_sigma=0.4", "agent.exploration_sigma_end=0.1",
        "agent.exploration_anneal_frames=1234"]), resolve=False)["agent"], env)
    ex = td3.exploration
    assert (ex.sigma.item(), ex.sigma_end.item(), ex.annealing_num_steps) == \
        (pytest.approx(0.4), pytest.approx(0.1), 1234)


def test_compiling_the_sampler_or_an_older_config_without_the_key_is_the_same_run():
    import copy

    from omegaconf import OmegaConf

    from oceandiv.config import config_differences

    new = OmegaConf.to_container(_compose(["agent=diffusion_td3", "agent.diffusion.compile=true"]))
    old = copy.deepcopy(new)
    del old["agent"]["diffusion"]["compile"]  # a run configured before the key existed
    assert config_differences(old, new) == []
    new["agent"]["diffusion"]["n_steps"] = 10
    assert config_differences(old, new) == ["agent.diffusion.n_steps"]


def test_default_output_folders_name_each_condition_and_seed():
    """Runs of two seeds started in one second shared the default run folder (its name had no seed),
    and every baselines.py run wrote results/baselines."""
    from omegaconf import OmegaConf

    def run_dir(*over):
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            cfg = compose("config", overrides=list(over), return_hydra_config=True)
            return OmegaConf.select(cfg, "hydra.run.dir").split("/")[-1].split("_", 1)[1]  # the time left out

    assert run_dir("seed=3") == "diffusion_td3_es_s_surface_s3"
    assert run_dir("seed=4", "agent=td3", "sea_state=ves", "controller=pid") == "td3_ves_pid_s4"
    assert _compose(["sea_state=ves", "controller=smc", "seed=2"], name="baselines").out_dir \
        == "results/baselines/ves_smc_s2"


def test_a_sweep_asked_for_in_any_form_is_refused_by_one_job_recipes():
    from oceandiv.config import refuse_multirun

    for argv in (["-m"], ["--multirun"], ["hydra.mode=MULTIRUN"], ["++hydra.mode=MULTIRUN"], ["+hydra.mode=multirun"]):
        with pytest.raises(SystemExit, match="x.py runs one job, not a sweep"):
            refuse_multirun(["seed=1", *argv], "x.py", "one output")
    refuse_multirun(["seed=1", "hydra.mode=RUN"], "x.py", "one output")  # a single run passes


@pytest.mark.parametrize("name, bad, good", [
    ("reproduce", "+stage=fig4", "stages=[fig4]"), ("simulate", "+n_auvs=4", "n_auv=4"),
    ("evaluate", "+env={episode_s: 300}", "sea_state=ves"), ("record", "+candidate_step=3", "controller=pid"),
    ("figures", "+stage=fig3", "figure=fig3"), ("results", "+results=x", "results_dir=x"),
    ("baselines", "+policy=[greedy]", "policies=[greedy]")])
def test_every_recipe_refuses_a_top_level_key_its_config_lacks(name, bad, good):
    """Added with +, a misspelt key composed without a word and the recipe ran its defaults (all six
    stages for reproduce.py +stage=fig4); the optional groups of a recipe's defaults list stay allowed."""
    from oceandiv.config import check_recipe_keys, compose_config

    check_recipe_keys(compose_config([good], config_name=name), name)
    key = bad.lstrip("+").split("=")[0]
    with pytest.raises(ValueError, match=rf"^unknown top-level key\(s\) \['{key}'\] for conf/{name}.yaml"):
        check_recipe_keys(compose_config([bad], config_name=name), name)


def test_a_controller_dt_in_the_config_must_be_the_physics_step():
    from oceandiv.config import compose_config
    from oceandiv.training.builders import make_env

    with pytest.raises(ValueError, match=r"^controller.dt=0.5 must equal env.physics_dt_s=0.05 "):
        make_env(compose_config(["+controller.dt=0.5"]), n_envs=1)
    assert make_env(compose_config(["+controller.dt=0.025", "env.physics_dt_s=0.025"]),
                    n_envs=1).loop.autopilot.controller.dt == 0.025
    with pytest.raises(ValueError, match=r"^controller.dt=0.1 must equal physics_dt_s=0.05 "):
        controller_from_cfg({"name": "pid", "dt": 0.1}, dt=0.05, dt_setting="physics_dt_s")


@pytest.mark.parametrize("argv", [["-m"], ["--multirun"], ["--multi"], ["--mu"], ["hydra.mode=MULTIRUN"]])
def test_refuse_multirun_sees_every_spelling_hydra_takes(argv):
    from oceandiv.config import refuse_multirun

    with pytest.raises(SystemExit, match="runs one job, not a sweep"):
        refuse_multirun(["seed=1", *argv], "x.py", "why")
    refuse_multirun(["seed=1", "--cfg", "job"], "x.py", "why")  # not a sweep


def test_rounding_only_and_storage_only_keys_do_not_change_a_run():
    from oceandiv.config import compose_config, config_differences

    base = compose_config([])
    assert config_differences(base, compose_config(["env.compile_physics=true"])) == []
    # a continuation from a checkpoint without its buffer starts from an empty one: another run
    assert config_differences(base, compose_config(["train.checkpoint_buffer=false"])) == ["train.checkpoint_buffer"]
    assert config_differences(base, compose_config(["env.n_envs=3"])) == ["env.n_envs"]


def test_a_resume_of_the_demo_run_writes_its_hydra_files_beside_the_run(tmp_path):
    """experiment=demo fixed hydra.run.dir to demo_out/train: a resume overwrote the run's own .hydra files."""
    from omegaconf import OmegaConf

    ckpt = tmp_path / "demo_out" / "train" / "checkpoints" / "last.pt"
    ckpt.parent.mkdir(parents=True)
    ckpt.write_bytes(b"")
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        for overrides, want in ((["experiment=demo"], "demo_out/train"),
                                (["experiment=demo", f"resume={ckpt}"], f"{tmp_path}/demo_out/train/resumes/")):
            cfg = compose("config", overrides=overrides, return_hydra_config=True)
            cfg.hydra.runtime.output_dir = "unused"  # set by a running app; the resolver reads only run.dir's inputs
            assert OmegaConf.select(cfg, "hydra.run.dir").startswith(want)


def test_a_derived_field_given_as_a_setting_is_refused_not_dropped():
    from oceandiv.config import compose_config
    from oceandiv.training.builders import make_env

    with pytest.raises(ValueError, match=r"^env.channel._rate_scale is derived, not a setting \(allowed keys: "
                                         r"\['bandwidth_hz'"):
        make_env(compose_config(["+env.channel._rate_scale=5"]), n_envs=1)


def test_reproduce_refuses_an_out_dir_that_is_no_path(tmp_path):
    from oceandiv.config import compose_config
    from oceandiv.experiments.pipeline import reproduce

    cfg = compose_config(["preset=quick", f"out_dir={tmp_path}"], config_name="reproduce")
    with pytest.raises(ValueError, match=r"^out_dir must be a path \(a non-empty string\), got None$"):
        reproduce({**cfg, "out_dir": None}, log=lambda m: None)


def test_a_train_sweep_that_would_continue_one_run_in_several_jobs_is_refused():
    from oceandiv.config import refuse_a_sweep_of_one_resume

    for argv in (["-m", "resume=r/checkpoints/last.pt", "train.episodes=400,600"],
                 ["-m", "resume=a.pt,b.pt", "train.episodes=400,600"],  # each checkpoint continued twice
                 ["--multirun", "resume=r.pt", "seed=range(0,2)"]):
        with pytest.raises(SystemExit, match=r"^train.py -m resume=\S+ with \S+ swept: several jobs"):
            refuse_a_sweep_of_one_resume(argv)
    refuse_a_sweep_of_one_resume(["-m", "resume=a/checkpoints/last.pt,b/checkpoints/last.pt"])  # one job a run
    refuse_a_sweep_of_one_resume(["-m", "hydra/launcher=oceandiv_slurm", "resume=r.pt"])  # one job, via a launcher
    refuse_a_sweep_of_one_resume(["-m", "resume=r.pt", "agent.actor_hidden=[64,64]"])  # a list, not a sweep
    refuse_a_sweep_of_one_resume(["resume=r/checkpoints/last.pt", "train.episodes=400"])  # not a sweep
    refuse_a_sweep_of_one_resume(["-m", "seed=0,1"])  # fresh runs
