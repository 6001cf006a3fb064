"""The IoUT data-collection env: specs, determinism, batching, mechanics, snapshots, bad input."""

import dataclasses
import math

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from tensordict import TensorDict
from torchrl.envs import GymEnv, check_env_specs

import oceandiv  # noqa: F401  (registers the gymnasium ids)
from oceandiv.envs.baselines import GreedyPolicy, RandomPolicy, make_baseline
from oceandiv.envs.data_collection import (EPISODE_METRICS, DataCollectionConfig, DataCollectionEnv,
                                           RewardWeights, config_from_dict, repeat_snapshot)
from oceandiv.envs.tracking import TrackingConfig, TrackingEnv
from oceandiv.physics.kinematics import wrap_angle
from oceandiv.physics.ocean import ocean_stream_seeds
from oceandiv.rng import env_seeds

SHORT = DataCollectionConfig(episode_s=200.0)
NOISY = dataclasses.replace(SHORT, positioning_noise_m=2.0)  # exercises the noise stream too


def make(n=2, sea="ideal", seed=0, cfg=SHORT, **kw):
    return DataCollectionEnv(cfg, sea_state=sea, batch_size=(n,), seed=seed, **kw)


@pytest.mark.parametrize("sea", ["ideal", "es", "ves"])
@pytest.mark.parametrize("n", [1, 8])
def test_check_env_specs(sea, n):
    check_env_specs(make(n, sea), seed=3)


def test_tracking_env_specs():
    check_env_specs(TrackingEnv(batch_size=3, sea_state="es"), seed=1)


@pytest.mark.parametrize("env_id", ["oceandiv/DataCollection-v0", "oceandiv/Tracking-v0"])
def test_gymnasium_env_checker_and_torchrl_gymenv(env_id):
    env = gymnasium.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    td = GymEnv(env_id).rollout(3)
    assert td["next", "reward"].shape == (3, 1)


def test_gymnasium_make_forwards_options_and_takes_the_episode_statistics_wrapper():
    env = gymnasium.make("oceandiv/DataCollection-v0", sea_state="es", controller={"name": "pid"})
    obs, info = env.reset(seed=4)
    assert obs.shape == (2, SHORT.obs_dim)
    assert env.unwrapped.env.sea.name == "es"
    assert set(info["metrics"]) == set(EPISODE_METRICS)
    # info["episode"] is the episode-statistics wrappers' key: they run on top of the adapter
    wrapped = gymnasium.wrappers.RecordEpisodeStatistics(gymnasium.make(
        "oceandiv/DataCollection-v0", config=DataCollectionConfig(episode_s=5.0)))
    wrapped.reset(seed=0)
    for _ in range(5):
        _, _, terminated, truncated, info = wrapped.step(wrapped.action_space.sample())
    assert truncated and info["episode"]["l"] == 5 and set(info["metrics"]) == set(EPISODE_METRICS)


def test_the_tracking_gym_env_reports_its_clipped_actions():
    env = gymnasium.make("oceandiv/Tracking-v0")
    _, info = env.reset(seed=0)
    assert info == {"metrics": {"actions_clipped": 0.0, "depth_ref_limited": 0.0}}
    env.step(np.array([9.0, 0.5], dtype=np.float32))
    _, _, _, _, info = env.step(np.array([-2.0, 3.0], dtype=np.float32))
    assert info["metrics"]["actions_clipped"] == 3.0  # summed over the episode's steps


def test_seeded_episodes_are_identical():
    runs = []
    for _ in range(2):
        env = make(2, "es", seed=11)
        runs.append(env.rollout(15, RandomPolicy(seed=5)))
    assert torch.equal(runs[0]["next", "agents", "observation"], runs[1]["next", "agents", "observation"])
    assert torch.equal(runs[0]["next", "agents", "reward"], runs[1]["next", "agents", "reward"])
    other = make(2, "es", seed=12).rollout(15, RandomPolicy(seed=5))
    assert not torch.equal(other["next", "agents", "observation"], runs[0]["next", "agents", "observation"])


def test_clock_is_the_step_count_times_the_step():
    """Summing 0.05-s physics periods in float32 lags 0.17 s by 1000 s; the clock must not drift."""
    env = make(2, "es", seed=3)
    env.rollout(7, RandomPolicy(seed=1))
    assert torch.equal(env.steps, torch.full((2,), 7))
    assert torch.equal(env.t_s, torch.full((2,), 7.0, dtype=env.sim_dtype))


def test_batch_of_eight_equals_eight_single_envs():
    kw = dict(sea="es", dtype=torch.float64)
    policy = GreedyPolicy(SHORT)
    batched = make(8, seed=100, **kw).rollout(8, policy)
    for i in range(8):
        single = make(1, seed=100, first_env=i, **kw).rollout(8, policy)
        torch.testing.assert_close(batched["next", "agents", "observation"][i],
                                   single["next", "agents", "observation"][0], rtol=1e-9, atol=1e-9)
        torch.testing.assert_close(batched["next", "agents", "reward"][i], single["next", "agents", "reward"][0],
                                   rtol=1e-9, atol=1e-9)


def _layout(env) -> torch.Tensor:
    env.reset()
    return env.sensor_pos.clone()


def test_runs_with_different_seeds_share_no_env():
    """Env i of a run seeded s is stream (s, i): the run seeded 1 does not replay the envs 1.. of
    the run seeded 0 (as ``seed + i`` did), and env 1 alone is env 1 of the batch."""
    run0, run1 = _layout(make(4, "ideal", seed=0)), _layout(make(4, "ideal", seed=1))
    for i in range(4):
        for j in range(4):
            assert not torch.allclose(run0[i], run1[j])
    torch.testing.assert_close(_layout(make(1, "ideal", seed=0, first_env=1))[0], run0[1], rtol=1e-6, atol=1e-4)


def test_set_seed_replays_the_episodes_of_a_fresh_env():
    fresh = make(2, "es", seed=5)
    first, second = _layout(fresh), _layout(fresh)
    assert not torch.allclose(first, second)  # each reset draws a new layout, not the seed's again
    used = make(2, "es", seed=9)
    used.rollout(3, GreedyPolicy(SHORT))
    used.set_seed(5)
    torch.testing.assert_close(_layout(used), first, rtol=0, atol=0)
    torch.testing.assert_close(_layout(used), second, rtol=0, atol=0)


def test_after_set_seed_each_env_starts_the_seeded_first_episode_at_its_own_reset():
    """TorchRL merges only the masked envs' reset outputs: a partial reset after set_seed must start
    those envs alone (on their seeded first episodes), the others run on and start theirs later."""
    first = _layout(make(2, "es", seed=5))
    used, policy = make(2, "es", seed=9), GreedyPolicy(SHORT)
    td = used.reset()
    for _ in range(3):
        td = used.step(policy(td))["next"].clone()
    streams = {n: (r.seed.clone(), r.counter.clone()) for n, r in used._streams().items()}
    used.set_seed(5)
    # running episodes keep their streams: restarted, they would draw their successors' numbers again
    assert all(torch.equal(r.seed, streams[n][0]) and torch.equal(r.counter, streams[n][1])
               for n, r in used._streams().items())
    eta, layout = used.vehicles.eta.clone(), used.sensor_pos.clone()
    td = used.reset(td.set("_reset", torch.tensor([[True], [False]])))
    assert torch.equal(used.sensor_pos[0], first[0]) and torch.equal(used.sensor_pos[1], layout[1])
    assert torch.equal(used.vehicles.eta[1], eta[1]) and used.steps.tolist() == [0, 3]
    td = used.step(policy(td))["next"].clone()
    used.reset(td.set("_reset", torch.tensor([[False], [True]])))
    assert torch.equal(used.sensor_pos[1], first[1]) and used.steps.tolist() == [1, 0]


@pytest.mark.parametrize("tracking", [False, True], ids=["data_collection", "tracking"])
def test_a_first_reset_with_a_partial_mask_is_refused(tracking):
    """Before any reset the unmasked envs have no episode, and TorchRL would merge only the masked
    envs' outputs: the first reset must be whole."""
    env = TrackingEnv(batch_size=2) if tracking else make(2)
    with pytest.raises(ValueError, match=r"first reset of a \w+ must reset all 2 envs; its '_reset' mask selects 1"):
        env.reset(TensorDict({"_reset": torch.tensor([[True], [False]])}, batch_size=[2]))
    env.reset(TensorDict({"_reset": torch.tensor([[True], [True]])}, batch_size=[2]))
    env.reset(TensorDict({"_reset": torch.tensor([[True], [False]])}, batch_size=[2]))  # now it may be partial


@pytest.mark.parametrize("build", [
    lambda seed: make(1, seed=seed), lambda seed: TrackingEnv(seed=seed),
    lambda seed: make(1).set_seed(seed), lambda seed: TrackingEnv().set_seed(seed)],
    ids=["data_collection", "tracking", "data_collection.set_seed", "tracking.set_seed"])
@pytest.mark.parametrize("seed", [None, 1.5, True, "3"])
def test_a_seed_that_is_not_an_integer_is_refused_by_name(build, seed):
    with pytest.raises(ValueError, match=f"seed must be an integer, got {seed!r}"):
        build(seed)


def test_a_negative_first_env_is_refused():
    with pytest.raises(ValueError, match="first_env must be an integer >= 0, got -1"):
        make(1, first_env=-1)


def test_a_step_without_the_action_key_names_it():
    env = make(1)
    td = env.reset().set("action", torch.zeros(1, 2, 3))  # a single-agent key on the multi-agent env
    with pytest.raises(KeyError, match=r"no action \('agents', 'action'\); it holds .*'action'"):
        env.step(td)
    tracking = TrackingEnv()
    with pytest.raises(KeyError, match=r"no action 'action'"):
        tracking.step(tracking.reset())


def test_a_partial_reset_leaves_the_other_envs_streams_alone():
    env = make(3, "es", seed=2, cfg=NOISY)
    td = env.reset()
    td = env.step(env.rand_action(td))
    before, noise_before = env.rng.counter.clone(), env.noise_rng.counter.clone()
    noise_seeds = env.noise_rng.seed.clone()
    reset = torch.tensor([True, False, False]).reshape(3, 1)
    env.reset(td["next"].clone().set("_reset", reset))
    assert (env.rng.counter[1:] == before[1:]).all() and env.rng.counter[0] != before[0]
    assert (env.noise_rng.counter[1:] == noise_before[1:]).all() and torch.equal(env.noise_rng.seed[1:],
                                                                                 noise_seeds[1:])
    assert env.noise_rng.seed[0] != noise_seeds[0] and env.noise_rng.counter[0] == 1  # restarted, one draw
    env.reset(td["next"].clone().set("_reset", torch.zeros_like(reset)))  # nothing resets
    assert (env.rng.counter[1:] == before[1:]).all() and (env.noise_rng.counter[1:] == noise_before[1:]).all()


def test_a_batch_with_partial_resets_and_noise_equals_single_envs():
    """Env 0 of 3 resets after 2 steps: every env, its observation noise included, continues as
    the same env run alone (stream (seed, i), first_env=i)."""
    from torchrl.envs.utils import step_mdp

    kw = dict(sea="es", seed=2, cfg=NOISY, dtype=torch.float64)
    policy = GreedyPolicy(NOISY)
    batch, singles = make(3, **kw), [make(1, first_env=i, **kw) for i in range(3)]
    tdb, tds = batch.reset(), [s.reset() for s in singles]

    def advance(tdb, tds):
        tdb = step_mdp(batch.step(policy(tdb)))
        return tdb, [step_mdp(s.step(policy(t))) for s, t in zip(singles, tds)]

    for _ in range(2):
        tdb, tds = advance(tdb, tds)
    tdb = batch.reset(tdb.clone().set("_reset", torch.tensor([True, False, False]).reshape(3, 1)))
    tds[0] = singles[0].reset()
    for step in range(3):
        for i in range(3):
            torch.testing.assert_close(tdb["agents", "observation"][i], tds[i]["agents", "observation"][0],
                                       rtol=1e-9, atol=1e-9, msg=f"env {i}, step {step}")
        tdb, tds = advance(tdb, tds)


def test_greedy_collects_and_random_collects_clearly_less():
    cfg = DataCollectionConfig(episode_s=150.0)
    out = {}
    for name in ("greedy", "random"):
        env = make(2, "ideal", seed=7, cfg=cfg)
        td = env.rollout(150, make_baseline(name, cfg, seed=3))
        ep = td["next", "episode"][:, -1]
        assert td["next", "done"][:, -1].all()
        out[name] = (ep["ssn"].sum().item(), ep["sdr_mbps"].sum().item())
    assert out["greedy"][0] > 0 and out["greedy"][1] > 0
    assert out["greedy"][0] >= 2 * out["random"][0] + 2, out


def test_collision_is_counted_when_two_auvs_are_driven_together():
    env = make(1, "ideal")
    env.reset()
    eta = env.vehicles.eta.clone()
    depth = (env.seabed.depth(torch.tensor([[100.0, 125.0]]), torch.tensor([[100.0, 100.0]])) - 10.0).min()
    eta[0, 0, :] = torch.tensor([100.0, 100.0, depth, 0, 0, 0.0])  # heading north, towards the other
    eta[0, 1, :] = torch.tensor([125.0, 100.0, depth, 0, 0, math.pi])  # heading south
    env.vehicles.eta = eta
    env.yaw_ref = eta[..., 5].clone()
    env.depth_ref = eta[..., 2].clone()
    env.target_dist = env._target_distance()
    td = env._observe()
    td.set(("agents", "action"), torch.tensor([[[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]]))
    collisions = 0.0
    for _ in range(15):
        td = env.step(td)["next"].clone()
        td.set(("agents", "action"), torch.tensor([[[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]]))
        collisions = td["episode", "collisions"].item()
    assert collisions == 1  # one head-on pass is one collision, however many steps it stays close
    assert (td["agents", "observation"].shape[-1]) == SHORT.obs_dim


def test_a_tracking_env_restored_into_another_continues_exactly():
    """VES (waves and current) under PID (an integrator): a fresh env of another seed, given the
    snapshot, steps like the original, targets, references and returns included."""
    make_t = lambda seed: TrackingEnv(TrackingConfig(episode_steps=40, segment_s=5.0), sea_state="ves",
                                      controller={"name": "pid"}, batch_size=2, seed=seed)
    env, gen = make_t(3), torch.Generator().manual_seed(0)
    td = env.reset()
    actions = (torch.rand(15, 2, 2, generator=gen) * 2.4 - 1.2)
    for a in actions[:7]:
        td = env.step(td.set("action", a))["next"].clone()

    def continue_(env, td):
        out = []
        for a in actions[7:]:
            td = env.step(td.set("action", a))["next"].clone()
            out.append(torch.cat((td["observation"], td["reward"], td["actions_clipped"].unsqueeze(-1)), -1))
        return torch.stack(out)

    snap, before = env.snapshot(), td.clone()
    first = continue_(env, td)
    other = make_t(99)
    other.reset()
    other.restore(snap)
    torch.testing.assert_close(other._obs(), before["observation"], rtol=0, atol=0)
    assert torch.equal(continue_(other, before), first)


def test_a_snapshot_from_before_the_moving_statistics_restores_with_a_warning():
    env = make(2, "es", seed=21)
    policy = RandomPolicy(seed=1)
    td = env.reset()
    for _ in range(3):
        td = env.step(policy(td))["next"].clone()
    snap = env.snapshot()
    old = snap.exclude(*[("tracking", k) for k in ("_n_moving", "_sum_abs_moving", "_sum_sq_moving")])
    fresh = make(2, "es", seed=5)
    fresh.reset()
    with pytest.warns(UserWarning, match="predates the moving-only tracking statistics"):
        fresh.restore(old)
    tr = fresh.tracking.compute()
    for k in ("yaw_mean", "depth_std", "steps"):  # the steps so far count as moving, not as none
        assert torch.equal(tr[f"{k}_moving"], tr[k])
    assert tr["steps"].eq(3 * env.cfg.substeps).all()


def test_snapshot_restore_reproduces_the_continuation_exactly():
    env = make(2, "es", seed=21, cfg=NOISY)
    policy = RandomPolicy(seed=1)
    td = env.reset()
    for _ in range(5):
        td = env.step(policy(td))["next"].clone()
    snap = env.snapshot()
    gen_state = policy.gen.get_state()

    def continue_(env, td):
        obs = []
        for _ in range(10):
            td = env.step(policy(td))["next"].clone()
            obs.append(td["agents", "observation"])
        return torch.stack(obs)

    first = continue_(env, td.clone())
    env.restore(snap)
    policy.gen.set_state(gen_state)
    second = continue_(env, td.clone())
    assert torch.equal(first, second)
    never_reset = make(2, "es", seed=77, cfg=NOISY)  # its seabed and waves come from the snapshot alone
    never_reset.restore(snap)
    policy.gen.set_state(gen_state)
    assert torch.equal(continue_(never_reset, td.clone()), first)

    # one env's state cloned K times: every clone continues like the original under one action
    k_env = make(3, "es", seed=999, cfg=NOISY)
    k_env.reset()
    k_env.restore(repeat_snapshot(snap, 3, index=1))
    action = torch.tensor([0.2, -0.3, 0.5]).expand(3, 2, 3)
    env.restore(snap)
    ref_td = env._observe()
    k_td = k_env._observe()
    torch.testing.assert_close(k_td["agents", "observation"], ref_td["agents", "observation"][1:2].expand(3, -1, -1))
    for _ in range(5):
        ref_td.set(("agents", "action"), action[:2])
        ref_td = env.step(ref_td)["next"].clone()
        k_td.set(("agents", "action"), action)
        k_td = k_env.step(k_td)["next"].clone()
    for j in range(3):
        torch.testing.assert_close(k_td["agents", "observation"][j], ref_td["agents", "observation"][1])


def test_partial_reset_only_touches_masked_envs():
    env = make(2, "es", seed=3)
    td = env.reset()
    policy = RandomPolicy(seed=2)
    for _ in range(3):
        td = env.step(policy(td))["next"].clone()
    before = env.vehicles.eta.clone()
    metrics = td["episode"].clone()
    assert metrics["ec_w"].gt(0).all() and metrics["yaw_err_mean"].gt(0).all()  # running: something to keep
    td.set("_reset", torch.tensor([[False], [True]]))  # as a collector resets: into the step's output
    out = env.reset(td)
    assert torch.equal(env.vehicles.eta[0], before[0])
    assert not torch.equal(env.vehicles.eta[1], before[1])
    assert env.steps.tolist() == [3, 0]
    assert out["episode", "ssn"].shape == (2,)
    for k, v in out["episode"].items():  # env 1's metrics restart, env 0's are its step's
        assert torch.equal(v[0], metrics[k][0]) and torch.equal(v[1], torch.zeros_like(v[1])), k
    # and the env's running sums agree: env 0's energy goes on from its 3 steps, env 1's from zero
    one = env.step(policy(out))["next"]["episode", "energy_j"]
    assert one[0] > metrics["energy_j"][0] and one[1] < 0.5 * metrics["energy_j"][1]


def test_nan_action_raises_and_out_of_range_is_clipped_and_counted():
    env = make(1, "ideal")
    td = env.reset()
    td.set(("agents", "action"), torch.full((1, 2, 3), float("nan")))
    with pytest.raises(ValueError, match="NaN or Inf"):
        env.step(td)
    td.set(("agents", "action"), torch.tensor([[[0.0, 0.0, 0.0], [float("-inf"), 0.0, 0.0]]]))
    with pytest.raises(ValueError, match="NaN or Inf"):
        env.step(td)
    td = env.reset()
    td.set(("agents", "action"), torch.tensor([[[2.0, 0.0, -3.0], [0.5, 0.0, 0.0]]]))
    out = env.step(td)["next"]
    assert out["episode", "actions_clipped"].item() == 2
    assert out["episode", "depth_ref_limited"].item() == 0
    assert env.rpm_ref[0, 0].item() == pytest.approx(2 * 380.0)  # a2 = -3 clipped to -1


def test_a_controller_may_be_given_by_name_and_a_wrong_kind_is_named():
    assert type(make(1, controller="pid").loop.autopilot.controller).__name__ == "PIDController"
    assert type(TrackingEnv(controller="smc").loop.autopilot.controller).__name__ == "SMCController"
    with pytest.raises(ValueError, match=r"controller must be a name \['pid', 's_surface', 'smc'\] or a mapping"):
        make(1, controller=3)


@pytest.mark.parametrize("key", ["dt", "fin_limit_rad", "pitch_gian"])
def test_autopilot_settings_the_env_owns_or_does_not_know_are_refused_by_name(key):
    with pytest.raises(ValueError, match=rf"autopilot setting\(s\) \['{key}'\] cannot be set here; allowed: "
                                         r"\['rpm_rate_limit', 'pitch_gain', 'pitch_rate_gain'\]"):
        make(1, autopilot={key: 1.0})
    assert make(1, autopilot={"pitch_gain": 2.0}).loop.autopilot.pitch_gain == 2.0


def test_settings_that_would_start_in_collision_or_round_a_segment_are_refused():
    with pytest.raises(ValueError, match=r"start_separation_m must be > collision_m = 5.0 \(the AUVs would start "
                                         r"in collision\), got 3.0"):
        DataCollectionConfig(start_separation_m=3.0)
    DataCollectionConfig(start_separation_m=0.0, n_auv=1)  # one AUV: no separation to keep
    with pytest.raises(ValueError, match=r"env.segment_s must be a whole multiple of rl_dt_s = 1.0, got 2.5"):
        TrackingConfig(segment_s=2.5)


def test_the_observed_rpm_reference_is_scaled_by_the_vehicles_rpm_max():
    from oceandiv.physics.remus100 import Remus100Params

    obs = {}
    for rpm_max in (1525.0, 3050.0):
        env = make(1, "ideal", seed=3, vehicle=Remus100Params(rpm_max=rpm_max))
        td = env.reset()
        td.set(("agents", "action"), torch.zeros(1, env.n_auv, 3))
        obs[rpm_max] = env.step(td)["next", "agents", "observation"][0, 0, env.cfg.obs_layout["rpm_ref"]].item()
    assert obs[3050.0] == pytest.approx(obs[1525.0] / 2) and obs[1525.0] > 0


def test_clipped_actions_are_counted_for_auvs_under_way_only():
    """A hovering AUV's action is ignored (its references hold): out of range or not, nothing of it was
    clipped into the simulation, so it is not counted as clipped."""
    env = make(1, "ideal", seed=3)
    td = env.reset()
    env.hover_left[0, 1] = 5  # AUV 1 collecting
    refs = env.depth_ref[0, 1].item(), env.yaw_ref[0, 1].item()
    td.set(("agents", "action"), torch.tensor([[[2.0, 0.0, -3.0], [4.0, 4.0, 4.0]]]))
    td = env.step(td)["next"]
    assert td["episode", "actions_clipped"].item() == 2  # AUV 0's two entries
    assert (env.depth_ref[0, 1].item(), env.yaw_ref[0, 1].item()) == refs


def test_a_depth_reference_held_at_its_bound_is_counted():
    """a0 = 1 every step pushes AUV 0's reference down depth_step_m a step until it is held at the
    deepest seabed; each step that asks for more is counted (AUV 1, a0 = 0, never), and the count
    restarts with the episode."""
    env = make(1, "ideal", seed=3)
    td = env.reset()
    asked, deepest, expected = env.depth_ref[0, 0].clone(), env.cfg.seabed_depth_m[1], 0
    for _ in range(80):
        td.set(("agents", "action"), torch.tensor([[[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]]))
        moving = bool(env.hover_left[0, 0] == 0)
        td = env.step(td)["next"].clone()
        if moving:
            asked = asked + env.cfg.depth_step_m
            expected += int(asked > deepest)
            asked = asked.clamp(max=deepest)
    assert env.depth_ref[0, 0].item() == deepest and expected > 10
    assert td["episode", "depth_ref_limited"].item() == expected
    assert env.reset()["episode", "depth_ref_limited"].item() == 0


def test_a_depth_reference_is_held_at_half_the_minimum_depth_going_up():
    """The shallow bound of the reference, min_depth_m / 2 (the deep one is tested above)."""
    env = make(1, "ideal", seed=3)
    td = env.reset()
    for _ in range(60):
        td.set(("agents", "action"), torch.tensor([[[-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]]))
        td = env.step(td)["next"].clone()
    assert env.depth_ref[0, 0].item() == env.cfg.min_depth_m * 0.5 == 0.5
    assert td["episode", "depth_ref_limited"].item() > 0


def test_the_waves_take_each_env_s_mean_seabed_depth_as_their_reference_depth():
    env = make(3, "es", seed=2)
    env.reset()
    depth = env.seabed.mean_depth
    assert depth.shape == (3,) and depth.std() > 0  # the envs' seabeds differ
    torch.testing.assert_close(env.ocean.waves.water_depth_m.reshape(3), depth.to(env.ocean.waves.water_depth_m.dtype))


def test_wrong_action_shape_raises():
    env = make(1, "ideal")
    with pytest.raises(ValueError, match="shape"):
        env._step(TensorDict({"agents": TensorDict({"action": torch.zeros(1, 3, 3)}, batch_size=[1, 3])},
                             batch_size=[1]))


@pytest.mark.parametrize("kwargs, key", [
    (dict(n_auv=12), "n_auv"),
    (dict(collect_radius_m=0.0), "collect_radius_m"),
    (dict(rl_dt_s=1.01), "rl_dt_s"),
    (dict(seabed_depth_m=(60.0, 40.0)), "seabed_depth_m"),
    (dict(data_rates=()), "data_rates"),
    (dict(reward=dict(collect=-1.0)), "reward.collect"),
    (dict(seabed_depth_m=(40.0, 50.0, 60.0)), "seabed_depth_m"),
    (dict(data_rates=(float("nan"),)), "data_rates"),
    (dict(data_rates=("fast",)), "data_rates"),
    (dict(terminate_on_collision="no"), "terminate_on_collision"),
    (dict(episode_s=10.5), "episode_s"),
    (dict(reward=None), r"env.reward must be a mapping of the weights \['approach'"),
    (dict(reward={"energi": 0.1}), r"unknown env.reward key\(s\) \['energi'\]; allowed: \['approach', "),
    # a YAML true is not a count or a length (bool is a subclass of int in Python)
    (dict(n_auv=True), "env.n_auv must be an integer >= 1, got True"),
    (dict(buffer_init_max=True), "env.buffer_init_max"),
    (dict(area_m=True), "env.area_m must be a finite number > 0, got True"),
    (dict(collision_m=False), "env.collision_m"),
    (dict(min_collect_fill=True), "env.min_collect_fill"),
    (dict(reward=dict(collect=True)), "env.reward.collect"),
    (dict(data_rates=(4.0, True)), "env.data_rates must be a sequence of finite numbers"),
    (dict(data_rates=4), "env.data_rates must be a sequence of numbers, got 4"),
    (dict(data_rates="4"), "env.data_rates must be a sequence of numbers, got '4'"),
])
def test_bad_config_values_fail_at_construction_naming_the_key(kwargs, key):
    with pytest.raises(ValueError, match=key):
        DataCollectionConfig(**kwargs)
    with pytest.raises(ValueError, match=key):  # the config group's dict, as Hydra gives it
        config_from_dict(kwargs)


def test_a_throttle_range_beyond_the_propeller_is_refused():
    """(a2 + 3) rpm_per_unit at a2 = 1 must not exceed 1525 rpm (the autopilot would clip it)."""
    with pytest.raises(ValueError, match="rpm_per_unit"):
        make(1, cfg=DataCollectionConfig(rpm_per_unit=400.0))


@pytest.mark.parametrize("kwargs, key", [(dict(segment_s=0.2), "segment_s"), (dict(rpm=3000.0), "rpm"),
                                         (dict(depth_range_m=(10.0, 20.0, 30.0)), r"depth_range_m must be \[min, max\]"),
                                         (dict(depth_range_m=5.0), r"depth_range_m must be \[min, max\] \(m\), got 5.0"),
                                         (dict(depth_range_m=("10", 20.0)), r"depth_range_m must be \[min, max\]"),
                                         (dict(episode_steps=True), "episode_steps must be an integer >= 1, got True"),
                                         (dict(rpm=True), "rpm must be a finite number > 0, got True")])
def test_bad_tracking_config_values_name_the_key(kwargs, key):
    from oceandiv.envs.tracking import TrackingConfig

    with pytest.raises(ValueError, match=f"^env.{key}"):  # the key as the config spells it (env=tracking)
        TrackingConfig(**kwargs)


def test_an_experiment_preset_on_the_tracking_task_says_which_key_to_drop():
    from oceandiv.config import compose_config
    from oceandiv.training.builders import make_env

    with pytest.raises(ValueError, match=r"env.episode_s is the data-collection task's episode length \(experiment="):
        make_env(compose_config(["experiment=quick", "env=tracking", "device=cpu"]))


def test_tracking_envs_of_a_batch_are_the_envs_run_alone_at_their_offset():
    """first_env: a worker's tracking envs are those of one larger batch (make_env refused any offset,
    so a second worker, or any resumed worker collection, failed inside its process)."""
    from oceandiv.config import compose_config
    from oceandiv.training.builders import make_env

    cfg = compose_config(["env=tracking", "device=cpu", "sea_state=es"])
    batch = make_env(cfg, n_envs=3, seed=4)
    singles = [make_env(cfg, n_envs=1, seed=4, first_env=i) for i in range(3)]
    action = torch.tensor([[0.3, -0.2]])
    tdb = batch.reset()
    tds = [s.reset() for s in singles]
    for _ in range(4):
        tdb = batch.step(tdb.set("action", action.expand(3, 2)))["next"].clone()
        tds = [s.step(t.set("action", action))["next"].clone() for s, t in zip(singles, tds)]
    for i in range(3):
        torch.testing.assert_close(tdb["observation"][i], tds[i]["observation"][0])
    assert not torch.equal(tdb["observation"][0], tdb["observation"][1])
    with pytest.raises(ValueError, match="first_env must be an integer >= 0, got -1"):
        TrackingEnv(first_env=-1)


def test_tracking_refuses_non_finite_actions_and_counts_the_clipped_ones_per_episode():
    env = TrackingEnv(batch_size=2, sea_state="ideal")
    td = env.reset()
    assert td["actions_clipped"].tolist() == [0, 0]
    for bad in (float("nan"), float("inf")):
        td["action"] = torch.tensor([[0.0, 0.0], [bad, 0.0]])
        with pytest.raises(ValueError, match="NaN or Inf"):
            env.step(td)
    td["action"] = torch.tensor([[1.5, -1.0], [0.2, -4.0]])
    yaw0 = env.yaw_ref.clone()
    td = env.step(td)["next"]
    assert td["actions_clipped"].tolist() == [1, 1]
    assert torch.allclose(wrap_angle(env.yaw_ref - yaw0), torch.tensor([0.3, 0.06]))  # 1.5 acted as 1
    td["action"] = torch.tensor([[3.0, 3.0], [0.0, 0.0]])
    assert env.step(td)["next", "actions_clipped"].tolist() == [3, 1]  # summed over the episode
    assert env.reset()["actions_clipped"].tolist() == [0, 0]


def test_metrics_are_present_every_step_and_final_at_done():
    env = make(2, "ideal", cfg=DataCollectionConfig(episode_s=20.0))
    td = env.rollout(20, GreedyPolicy())
    assert td["next", "done"][:, -1].all() and not td["next", "done"][:, :-1].any()
    ep = td["next", "episode"]
    assert set(ep.keys()) == set(EPISODE_METRICS)
    assert (ep["energy_j"][:, -1] > 0).all()
    # mean power (EC) is energy over elapsed time
    torch.testing.assert_close(ep["ec_w"][:, -1], ep["energy_j"][:, -1] / 20.0)


def test_nearly_empty_sensors_are_neither_collected_nor_targeted():
    env = make(1, "ideal")
    td = env.reset()
    n = env.target[0, 0].item()
    sn = env.sensor_pos[0, n]
    eta = env.vehicles.eta.clone()
    eta[0, 0, :3] = sn + torch.tensor([0.0, 0.0, -8.0])  # 8 m above its target SN
    env.vehicles.eta = eta
    env.buffers[0, n] = 10.0  # far below min_collect_fill (5 % of 5000)
    td = env._observe()
    td.set(("agents", "action"), torch.zeros(1, 2, 3))
    out = env.step(td)["next"]
    assert env.hover_left[0, 0].item() == 0  # AUV 0 did not start collecting
    env._assign_targets(torch.tensor([[True, False]]))
    assert env.target[0, 0].item() != n  # an emptied SN is not picked again while others hold data
    env.target[0, 0] = n
    env.buffers[0, n] = 1000.0
    td = env._observe()
    td.set(("agents", "action"), torch.zeros(1, 2, 3))
    env.step(td)
    assert env.hover_left[0, 0].item() > 0 and env.buffers[0, n].item() < 50.0  # collected, emptied


@pytest.mark.slow
def test_compiled_step_matches_eager():
    """compile_physics=True steps like eager, to float32 round-off: waves and current, a collection
    and the target re-assignment after it (branch-free in the compiled task graph), and the step's
    random draws (current, arrivals, positioning noise) made inside the compiled graph."""
    gen = torch.Generator().manual_seed(8)
    actions = torch.rand(8, 2, 2, 3, generator=gen) * 2 - 1
    runs = []
    noisy = dataclasses.replace(SHORT, positioning_noise_m=2.0)
    for compiled in (False, True):
        env = make(2, "es", seed=31, cfg=noisy, compile_physics=compiled)
        env.reset()
        # AUV 0 of env 0 5 m above its target SN, whose buffer (just above min_collect_fill) takes
        # a few steps to collect; then it needs a new target
        tgt = int(env.target[0, 0])
        eta = env.vehicles.eta.clone()
        eta[0, 0, :3] = env.sensor_pos[0, tgt] - torch.tensor([0.0, 0.0, 5.0])
        env.vehicles.eta = eta
        env.depth_ref = eta[..., 2].clone()
        env.buffers[0, tgt] = 300.0
        env.target_dist = env._target_distance()
        td = env._observe()
        out = []
        for a in actions:
            td.set(("agents", "action"), a)
            td = env.step(td)["next"].clone()
            out.append(td.select(("agents", "observation"), ("agents", "reward"), "episode"))
        runs.append((torch.stack(out), env.target.clone()))
    (eager, eager_target), (comp, comp_target) = runs
    assert eager["episode", "ssn"][-1, 0] >= 2 and eager_target[0, 0] != tgt  # collected, re-assigned
    assert torch.equal(comp_target, eager_target)
    torch.testing.assert_close(comp["agents", "observation"], eager["agents", "observation"], rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(comp["agents", "reward"], eager["agents", "reward"], rtol=1e-4, atol=1e-4)
    for key in EPISODE_METRICS:
        torch.testing.assert_close(comp["episode", key], eager["episode", key], rtol=1e-4, atol=1e-4)


def test_substep_reports_the_speed_through_the_water():
    """Propulsion power is computed from it: in VES the ground speed differs a lot."""
    from oceandiv.physics.kinematics import rotation_matrix

    env = make(2, "ves", seed=3, dtype=torch.float64)
    env.reset()
    st, t = env.vehicles, env.t_s
    vel, _ = env.loop.water(st, t)
    nxt, _, _, speed = env.loop.substep(st, t, env.yaw_ref, env.depth_ref, env.rpm_ref)
    ang = st.eta[..., 3:]
    rel = nxt.nu[..., :3] - (vel.unsqueeze(-2) @ rotation_matrix(ang.cos(), ang.sin())).squeeze(-2)
    torch.testing.assert_close(speed, rel.norm(dim=-1))
    assert not torch.allclose(speed, nxt.nu[..., :3].norm(dim=-1), atol=0.05)


# ------------------------------------------------------------------ reward, collection, targets by hand
def _placed(weights: dict, poses=(), n_auv: int = 2) -> DataCollectionEnv:
    """One ideal-sea env whose reward has only ``weights`` (the other weights 0), AUV ``a`` placed at
    ``poses[a] = (x, y, depth or None for 10 m, yaw)`` with its references held there."""
    rw = RewardWeights(**({f.name: 0.0 for f in dataclasses.fields(RewardWeights)} | weights))
    env = make(1, "ideal", cfg=dataclasses.replace(SHORT, reward=rw, n_auv=n_auv))
    env.reset()
    eta = env.vehicles.eta.clone()
    for a, (x, y, z, yaw) in enumerate(poses):
        if z is None:
            z = 10.0
        eta[0, a, :] = torch.tensor([x, y, z, 0.0, 0.0, yaw])
    env.vehicles.eta = eta
    env.yaw_ref = eta[..., 5].clone()
    env.depth_ref = eta[..., 2].clone()
    env.target_dist = env._target_distance()
    env.buffers = torch.full_like(env.buffers, 10.0)  # below min_collect_fill: nobody starts collecting
    return env


def _step(env, action=(0.0, 0.0, 1.0)):
    td = env._observe()
    td.set(("agents", "action"), torch.tensor(action).expand(1, env.n_auv, 3).clone())
    return env.step(td)["next"]


def test_approach_reward_is_the_distance_gained_on_the_target():
    env = _placed({"approach": 0.5}, [(100.0, 100.0, None, 0.0), (100.0, 130.0, None, 0.0)])
    for _ in range(5):  # under way
        _step(env)
    before, target = env.target_dist.clone(), env.target.clone()
    out = _step(env)
    assert torch.equal(env.target, target) and (env.hover_left == 0).all()
    gained = before - env._target_distance()
    assert gained.abs().min() > 0.1  # the AUVs moved
    torch.testing.assert_close(out["agents", "reward"][..., 0], 0.5 * gained)


def test_energy_reward_is_minus_weight_times_kilojoules_spent():
    env = _placed({"energy": 0.002})
    for _ in range(10):  # up to speed: propulsion power goes with the speed through the water cubed
        _step(env)
    before, v0 = env.energy_j.clone(), env.vehicles.nu[..., :3].norm(dim=-1)
    out = _step(env)
    spent = env.energy_j - before
    # the propulsion model's power at the period-mean speed through the (still) water, over 1 s
    speed = (v0 + env.vehicles.nu[..., :3].norm(dim=-1)) / 2
    torch.testing.assert_close(spent, env.energy_model.moving_power_w(speed) * env.cfg.rl_dt_s, rtol=1e-3, atol=0)
    torch.testing.assert_close(out["agents", "reward"][..., 0], -0.002 * spent / 1000.0)


def test_proximity_reward_grows_as_two_auvs_close_in():
    env = _placed({"proximity": 1.0}, [(100.0, 100.0, None, 0.0), (100.0, 106.0, None, 0.0)])  # 6 m abreast
    out = _step(env)
    d = (env.vehicles.eta[0, 0, :3] - env.vehicles.eta[0, 1, :3]).norm()
    assert 4.0 < d < 8.0
    torch.testing.assert_close(out["agents", "reward"][0, :, 0], -(1.0 - d / 10.0).expand(2))
    assert out["episode", "collisions"].item() == 0


def test_border_and_clearance_penalties_count_the_violating_auv_only():
    env = _placed({"border": 1.0, "clearance": 1.0},
                  [(-5.0, 100.0, None, math.pi), (100.0, 100.0, 0.5, 0.0)])  # outside; above the surface margin
    out = _step(env)
    assert out["agents", "reward"][0, :, 0].tolist() == [-1.0, -1.0]
    ep = out["episode"]
    assert (ep["border_violations"].item(), ep["surface_violations"].item(), ep["seabed_violations"].item()) == (1, 1, 0)


def test_the_seabed_clearance_penalty_counts_an_auv_below_min_altitude_only():
    env = _placed({"clearance": 1.0})
    x, y = torch.tensor([[100.0, 120.0]]), torch.tensor([[100.0, 100.0]])
    bottom = env.seabed.depth(x, y)[0]
    assert env.cfg.min_altitude_m == 2.0
    # 1 m above the bottom (inside the 2-m margin) and 3 m above it (clear of it), both under way
    env = _placed({"clearance": 1.0}, [(100.0, 100.0, float(bottom[0]) - 1.0, 0.0),
                                       (120.0, 100.0, float(bottom[1]) - 3.0, 0.0)])
    out = _step(env)
    assert out["agents", "reward"][0, :, 0].tolist() == [-1.0, 0.0]
    ep = out["episode"]
    assert (ep["seabed_violations"].item(), ep["surface_violations"].item(), ep["border_violations"].item()) == (1, 0, 0)


def test_the_border_counts_every_side_of_the_area():
    area = SHORT.area_m
    env = _placed({"border": 1.0}, [(100.0, area + 3.0, None, math.pi / 2), (area + 3.0, 100.0, None, 0.0)])
    out = _step(env)
    assert out["agents", "reward"][0, :, 0].tolist() == [-1.0, -1.0]  # east and north of the area
    env = _placed({"border": 1.0}, [(100.0, -3.0, None, -math.pi / 2), (100.0, 100.0, None, 0.0)])
    assert _step(env)["agents", "reward"][0, :, 0].tolist() == [-1.0, 0.0]  # west of it; the other inside


@pytest.mark.parametrize("above_m, starts", [(17.0, True), (19.0, False)])
def test_a_collection_starts_inside_the_collection_radius_only(above_m, starts):
    """collect_radius_m = 18 m (3-D) from the target SN after the step: 17 m above it starts a
    collection, 19 m does not (the AUV barely moves vertically in one step with its depth held)."""
    env = _placed({"collect": 10.0}, [(50.0, 50.0, None, 0.0), (100.0, 100.0, None, 0.0)])
    env.buffers = torch.full_like(env.buffers, 500.0)
    n = env.target[0, 0].item()
    eta = env.vehicles.eta.clone()
    eta[0, 0, :3] = env.sensor_pos[0, n] + torch.tensor([0.0, 0.0, -above_m])
    env.vehicles.eta = eta
    env.depth_ref = eta[..., 2].clone()
    out = _step(env)
    assert abs(env._target_distance()[0, 0].item() - above_m) < 0.5
    assert (out["episode", "ssn"].item() == 1) is starts and (env.hover_left[0, 0].item() > 0) is starts


def test_a_collection_books_its_reward_hover_time_and_data():
    # AUV 1 at 10 m depth, over 18 m above every SN on the >= 40-m seabed: it cannot collect
    env = _placed({"collect": 10.0}, [(50.0, 50.0, None, 0.0), (100.0, 100.0, None, 0.0)])
    env.poisson_cdf = torch.full_like(env.poisson_cdf, 2.0)  # no data arrives: the buffer is exactly 1000
    env.buffers = torch.full_like(env.buffers, 500.0)  # every SN worth collecting
    n = env.target[0, 0].item()
    eta = env.vehicles.eta.clone()
    eta[0, 0, :3] = env.sensor_pos[0, n] + torch.tensor([0.0, 0.0, -8.0])  # 8 m above its target SN
    env.vehicles.eta = eta
    env.depth_ref = eta[..., 2].clone()
    env.buffers[0, n] = 1000.0
    out = _step(env)
    dist = env._target_distance()[0, 0]
    rate = env.channel.rate_bps(dist)
    bits = 2e6 * 1000.0 / 5000.0  # packet_mbit x fill / capacity
    need = math.ceil(bits / rate.item() / 1.0)
    ep = out["episode"]
    assert out["agents", "reward"][0, :, 0].tolist() == [10.0, 0.0]
    assert env.hover_left[0, 0].item() == need >= 1
    assert ep["ssn"].item() == 1 and env.buffers[0, n].item() == 0.0
    assert ep["data_mbit"].item() == pytest.approx(0.4)
    assert ep["sdr_mbps"].item() == pytest.approx(rate.item() / 1e6)
    # it hovers (propeller stopped, same target) for exactly `need` steps, then takes a new target
    for k in range(need):
        assert env.target[0, 0].item() == n, k
        _step(env)
        assert env.rpm_ref[0, 0].item() == 0.0
    assert env.target[0, 0].item() != n and env.hover_left[0, 0].item() == 0
    last = _step(env)
    assert env.rpm_ref[0, 0].item() > 0.0
    # the moving-only tracking statistics leave out AUV 0's hovering steps (the collecting step and
    # the one after the hover are under way), the all-steps ones count every step
    tr, sub = env.tracking.compute(), env.cfg.substeps
    assert tr["steps"][0].tolist() == [(need + 2) * sub] * 2
    assert tr["steps_moving"][0].tolist() == [2 * sub, (need + 2) * sub]
    ep = last["episode"]
    for m in ("yaw", "depth"):
        for k in ("mean", "std"):
            assert ep[f"{m}_err_{k}_moving"].item() == pytest.approx(tr[f"{m}_{k}_moving"][0].mean().item(), rel=1e-6)
            assert ep[f"{m}_err_{k}"].item() == pytest.approx(tr[f"{m}_{k}"][0].mean().item(), rel=1e-6)
    assert tr["yaw_mean_moving"][0, 0] != tr["yaw_mean"][0, 0] and tr["yaw_mean_moving"][0, 1] == tr["yaw_mean"][0, 1]


def _greedy_reference(score: torch.Tensor) -> list[int]:
    """Best (AUV, SN) pair first, then the best among the rest: the documented assignment rule."""
    score = score.clone()
    target = [-1] * score.shape[0]
    for _ in range(score.shape[0]):
        a, n = divmod(int(score.argmax()), score.shape[1])
        target[a] = n
        score[a, :] = -math.inf
        score[:, n] = -math.inf
    return target


def test_targets_follow_the_priority_rule_and_are_never_shared():
    cfg = SHORT
    env = _placed({}, [(60.0, 60.0, None, 0.0), (62.0, 60.0, None, 0.0), (140.0, 150.0, None, 0.0)], n_auv=3)
    gen = torch.Generator().manual_seed(5)
    env.buffers = torch.rand(1, cfg.n_sensors, generator=gen) * 4000.0 + 300.0
    env.sensor_rate = torch.tensor(cfg.data_rates)[torch.randint(0, 4, (1, cfg.n_sensors), generator=gen)]
    env.target = torch.full_like(env.target, -1)
    env._assign_targets(torch.ones(1, 3, dtype=torch.bool))
    dist = torch.cdist(env.vehicles.eta[0, :, :3], env.sensor_pos[0])
    score = env.sensor_rate[0] * env.buffers[0] / cfg.buffer_capacity - cfg.priority_alpha * dist
    assert env.target[0].tolist() == _greedy_reference(score)
    # AUVs 0 and 1 are 2 m apart, so they rank the SNs alike: the rule has to settle a conflict
    assert score[0].argmax() == score[1].argmax()

    env = make(4, "es", seed=3, cfg=dataclasses.replace(SHORT, n_auv=3))
    policy = GreedyPolicy(env.cfg)
    td = env.reset()
    for _ in range(80):
        td = env.step(policy(td))["next"].clone()
        t = env.target
        assert (t >= 0).all() and (t[:, 0] != t[:, 1]).all() and (t[:, 0] != t[:, 2]).all() \
            and (t[:, 1] != t[:, 2]).all()


def test_observation_features_are_the_state_in_their_documented_units():
    env = make(2, "es", seed=4)
    td = env.reset()
    policy = GreedyPolicy(env.cfg)
    for _ in range(5):
        td = env.step(policy(td))["next"].clone()
    obs, L, cfg = td["agents", "observation"], env.cfg.obs_layout, env.cfg
    scale = torch.tensor([cfg.area_m, cfg.area_m, cfg.seabed_depth_m[1]])
    eta = env.vehicles.eta
    target = env.sensor_pos.gather(1, env.target.unsqueeze(-1).expand(-1, -1, 3))
    torch.testing.assert_close(obs[..., L["target"]] * scale, target - eta[..., :3])
    torch.testing.assert_close(obs[..., L["others"]] * scale, eta[:, [1, 0], :3] - eta[..., :3])  # 2 AUVs
    torch.testing.assert_close(obs[..., L["heading_sin"]].squeeze(-1), eta[..., 5].sin())
    torch.testing.assert_close(obs[..., L["rpm_ref"]].squeeze(-1), env.rpm_ref / 1525.0)
    torch.testing.assert_close(obs[..., L["time"]], torch.full_like(obs[..., L["time"]], 5 / cfg.max_steps))
    torch.testing.assert_close(obs[..., L["position"]] * scale, eta[..., :3])
    torch.testing.assert_close(obs[..., L["heading_cos"]].squeeze(-1), eta[..., 5].cos())
    torch.testing.assert_close(obs[..., L["current"]], env.ocean.current.velocity_n.unsqueeze(1).expand(2, 2, 3))
    assert env.ocean.current.velocity_n.abs().max() > 0.01  # ES has a current to show
    altitude = env.seabed.depth(eta[..., 0], eta[..., 1]) - eta[..., 2]  # positive above the seabed
    torch.testing.assert_close(obs[..., L["altitude"]].squeeze(-1), altitude / cfg.start_altitude_m)
    torch.testing.assert_close(obs[..., L["speed"]].squeeze(-1), env.vehicles.nu[..., 0] / 2.5)
    torch.testing.assert_close(obs[..., L["depth_ref_err"]].squeeze(-1), (env.depth_ref - eta[..., 2]) / 10.0)
    torch.testing.assert_close(obs[..., L["yaw_ref_err"]].squeeze(-1), wrap_angle(env.yaw_ref - eta[..., 5]))
    fill = env.buffers.gather(1, env.target) / cfg.buffer_capacity
    torch.testing.assert_close(obs[..., L["target_fill"]].squeeze(-1), fill)
    torch.testing.assert_close(obs[..., L["hovering"]].squeeze(-1), (env.hover_left > 0).float())


def test_each_action_channel_moves_its_own_reference():
    """a0 -> depth reference (+ 0.8 m per unit, down), a1 -> yaw reference (+ 0.15 rad per unit,
    wrapped), a2 -> propeller ((a2 + 3) x 380 rpm), module docstring."""
    env = _placed({}, [(100.0, 100.0, None, 3.1), (100.0, 130.0, None, 0.0)])
    z0, yaw0 = env.depth_ref.clone(), env.yaw_ref.clone()
    _step(env, (0.5, 0.4, -0.5))
    cfg = env.cfg
    torch.testing.assert_close(env.depth_ref, z0 + 0.5 * cfg.depth_step_m)
    torch.testing.assert_close(env.yaw_ref, wrap_angle(yaw0 + 0.4 * cfg.yaw_step_rad))
    assert env.yaw_ref[0, 0].item() < 0  # 3.1 + 0.06 wrapped past pi
    torch.testing.assert_close(env.rpm_ref, torch.full_like(env.rpm_ref, 2.5 * cfg.rpm_per_unit))
    _step(env, (-1.0, -1.0, 1.0))
    torch.testing.assert_close(env.depth_ref, z0 + (0.5 - 1.0) * cfg.depth_step_m)
    torch.testing.assert_close(env.yaw_ref, wrap_angle(yaw0 + (0.4 - 1.0) * cfg.yaw_step_rad))
    torch.testing.assert_close(env.rpm_ref, torch.full_like(env.rpm_ref, 4.0 * cfg.rpm_per_unit))


def test_an_overflow_is_counted_once_when_a_buffer_fills():
    """A buffer that reaches capacity counts one overflow, not one per step it stays full; the
    observation's overflow slot is the fraction of full buffers."""
    env = _placed({})
    cap = env.cfg.buffer_capacity
    env.poisson_cdf = torch.full_like(env.poisson_cdf, 2.0)  # no arrivals ...
    env.buffers[0, 3] = cap - 1.0
    env.poisson_cdf[0, 3] = -1.0  # ... except at SN 3, every step
    outs = [_step(env) for _ in range(3)]
    assert env.buffers[0, 3].item() == cap
    assert [o["episode", "overflows"].item() for o in outs] == [1, 1, 1]
    L = env.cfg.obs_layout
    obs = outs[-1]["agents", "observation"][0, :, L["overflow"]]
    torch.testing.assert_close(obs, torch.full_like(obs, 1.0 / env.cfg.n_sensors))


def test_tracking_reward_scores_the_targets_the_action_was_chosen_for():
    """The reward is minus the error the next observation shows, except on a step that ends a
    segment: there the next observation shows the new targets, and the reward the old ones."""
    env = TrackingEnv(TrackingConfig(segment_s=10.0), batch_size=3, sea_state="es", seed=2)
    td = env.reset()
    rewards, from_next, from_old = [], [], []
    for _ in range(25):  # crosses the segment boundaries at 10 and 20 s (new targets)
        yaw_des, depth_des = env.yaw_des.clone(), env.depth_des.clone()
        out = env.step(env.rand_action(td))["next"]
        eta = env.vehicles.eta[:, 0]
        obs = out["observation"]
        rewards.append(out["reward"][..., 0])
        from_next.append(-(torch.atan2(obs[..., 0], obs[..., 1]).abs() / math.pi + obs[..., 2].abs()))
        from_old.append(-(wrap_angle(yaw_des - eta[:, 5]).abs() / math.pi
                          + (depth_des - eta[:, 2]).abs() / env.cfg.depth_scale_m))
        td = out.clone()
    reward, from_next, from_old = torch.stack(rewards), torch.stack(from_next), torch.stack(from_old)
    torch.testing.assert_close(reward, from_old)
    ends = torch.tensor([s in (9, 19) for s in range(25)])  # steps 10 and 20 draw new targets
    torch.testing.assert_close(reward[~ends], from_next[~ends])
    assert ((reward[ends] - from_next[ends]).abs() > 1e-3).all()  # the redraw moved every target
    assert (reward < 0).all() and reward.std() > 0.01


def test_a_tracking_batch_with_partial_resets_equals_single_envs():
    """Env 1 of 3 resets after 4 steps: the others continue as the same envs run alone (their
    streams untouched), and env 1 starts what it would start alone after the same reset."""
    gen = torch.Generator().manual_seed(1)
    actions = torch.rand(9, 3, 2, generator=gen) * 2 - 1
    make_t = lambda n: TrackingEnv(TrackingConfig(segment_s=3.0), sea_state="ves", batch_size=n, seed=4)
    batch = make_t(3)
    td = batch.reset()
    outs = []
    for t, a in enumerate(actions):
        td = batch.step(td.set("action", a))["next"].clone()
        outs.append(td["observation"])
        if t == 3:
            td = batch.reset(td.set("_reset", torch.tensor([[False], [True], [False]])))
    outs = torch.stack(outs)
    # env i alone is env 0 of a batch with stream seeds shifted by i: rebuild it from the batch's seed
    for i in range(3):
        one = make_t(1)
        one.rng.reseed(batch_seed := env_seeds(4, 3)[i:i + 1])
        one.ocean_rng.reseed(ocean_stream_seeds(batch_seed))
        td1 = one.reset()
        for t, a in enumerate(actions):
            td1 = one.step(td1.set("action", a[i:i + 1]))["next"].clone()
            torch.testing.assert_close(td1["observation"][0], outs[t, i], rtol=0, atol=0)
            if t == 3 and i == 1:
                td1 = one.reset(td1.set("_reset", torch.tensor([[True]])))


def test_the_sea_state_does_not_change_the_task_a_seed_draws():
    """The sea draws from a stream of its own: with the same seed, ideal, ES and VES lay out the same
    seabed, sensors, data rates, buffers and starts, and their task streams advance alike while the
    sea's streams differ; the tracking task starts at the same depth, heading and targets."""
    envs = {sea: make(3, sea, seed=3) for sea in ("ideal", "es", "ves")}
    ref = envs["ideal"]
    tds = {sea: env.reset() for sea, env in envs.items()}
    for sea, env in envs.items():
        for name in ("sensor_pos", "sensor_rate", "buffers", "depth_ref", "yaw_ref"):
            assert torch.equal(getattr(env, name), getattr(ref, name)), (sea, name)
        assert torch.equal(env.vehicles.eta, ref.vehicles.eta), sea
        assert torch.equal(env.seabed._amp, ref.seabed._amp), sea
    for sea, env in envs.items():
        env.step(tds[sea].set(("agents", "action"), torch.zeros(3, env.n_auv, 3)))
    for sea, env in envs.items():
        assert torch.equal(env.rng.seed, ref.rng.seed) and torch.equal(env.rng.counter, ref.rng.counter), sea
    assert envs["ideal"].ocean_rng.counter.max() == 0 < envs["es"].ocean_rng.counter.min()
    assert not torch.equal(envs["es"].ocean.current.velocity_n, envs["ves"].ocean.current.velocity_n)
    track = {sea: TrackingEnv(sea_state=sea, batch_size=2, seed=5) for sea in ("ideal", "es")}
    for env in track.values():
        env.reset()
    for name in ("depth_ref", "yaw_ref", "depth_des", "yaw_des"):
        assert torch.equal(getattr(track["ideal"], name), getattr(track["es"], name)), name


def test_a_tracking_depth_reference_held_at_its_bound_is_counted():
    env = TrackingEnv(batch_size=2, sea_state="ideal")
    td = env.reset()
    bound = env.cfg.depth_range_m[1] + 5.0  # 45 m, above the 60-m water depth
    expected = torch.zeros(2, dtype=torch.long)
    for _ in range(60):  # env 0 dives its reference to the bound and holds it there; env 1 keeps it
        before = env.depth_ref.clone()
        td = env.step(td.set("action", torch.tensor([[0.0, 1.0], [0.0, 0.0]])))["next"].clone()
        expected += (before + env.cfg.depth_step_m * torch.tensor([1.0, 0.0]) > bound).long()
        assert torch.equal(td["depth_ref_limited"], expected)
    assert env.depth_ref[0] == bound and 0 < expected[0] < 60 and expected[1] == 0
    snap = env.snapshot()
    fresh = TrackingEnv(batch_size=2, sea_state="ideal", seed=9)
    fresh.reset()
    fresh.restore(snap)  # the count travels with the snapshot
    assert torch.equal(fresh.depth_limited, expected)
    fresh.restore(snap.exclude("depth_limited"))  # a snapshot from before the count starts it at zero
    assert fresh.depth_limited.tolist() == [0, 0]
    assert env.reset()["depth_ref_limited"].tolist() == [0, 0]
    deep = TrackingEnv(TrackingConfig(depth_range_m=(10.0, 58.0)), batch_size=1, sea_state="ideal")
    td = deep.reset()
    for _ in range(60):
        td = deep.step(td.set("action", torch.tensor([[0.0, 1.0]])))["next"].clone()
    assert deep.depth_ref.item() == deep.cfg.water_depth_m  # not 63 m, below the seabed


def test_reset_places_the_sensors_on_the_seabed_and_the_auvs_on_a_line_at_their_altitude():
    """Over many envs: SNs inside the sensor margin, on the seabed, rates from data_rates, buffers
    U{0..buffer_init_max}; AUVs start_separation_m apart on a straight line inside [10, area - 10],
    start_altitude_m above the seabed, level, at rest, with their references on their start pose."""
    cfg = dataclasses.replace(SHORT, n_auv=3)
    env = make(64, "es", seed=11, cfg=cfg)
    env.reset()
    sp = env.sensor_pos
    lo, hi = cfg.sensor_margin_m, cfg.area_m - cfg.sensor_margin_m
    assert bool(((sp[..., :2] >= lo) & (sp[..., :2] <= hi)).all())
    torch.testing.assert_close(sp[..., 2], env.seabed.depth(sp[..., 0], sp[..., 1]))
    assert set(env.sensor_rate.unique().tolist()) == set(float(r) for r in cfg.data_rates)
    b = env.buffers
    assert bool((b == b.floor()).all() and (b >= 0).all() and (b <= cfg.buffer_init_max).all())
    assert b.max().item() > 0.9 * cfg.buffer_init_max and b.min().item() < 0.1 * cfg.buffer_init_max
    eta = env.vehicles.eta
    xy = eta[..., :2]
    assert bool(((xy >= 10.0) & (xy <= cfg.area_m - 10.0)).all())
    gaps = (xy[:, 1:] - xy[:, :-1]).norm(dim=-1)
    torch.testing.assert_close(gaps, torch.full_like(gaps, cfg.start_separation_m))
    d1, d2 = xy[:, 1] - xy[:, 0], xy[:, 2] - xy[:, 1]
    torch.testing.assert_close(d1, d2, rtol=0, atol=1e-4)  # one straight line (float32 positions ~100 m)
    altitude = env.seabed.depth(xy[..., 0], xy[..., 1]) - eta[..., 2]
    torch.testing.assert_close(altitude, torch.full_like(altitude, cfg.start_altitude_m))
    assert torch.equal(eta[..., 3:5], torch.zeros_like(eta[..., 3:5]))
    assert torch.equal(env.vehicles.nu, torch.zeros_like(env.vehicles.nu))
    torch.testing.assert_close(env.depth_ref, eta[..., 2])
    torch.testing.assert_close(env.yaw_ref, eta[..., 5])
    assert env.yaw_ref.std().item() > 1.0  # headings spread over the circle


def test_collisions_end_the_episode_when_asked():
    cfg = dataclasses.replace(SHORT, terminate_on_collision=True)
    env = make(1, "ideal", cfg=cfg)
    env.reset()
    eta = env.vehicles.eta.clone()
    depth = (env.seabed.depth(torch.tensor([[100.0, 125.0]]), torch.tensor([[100.0, 100.0]])) - 10.0).min()
    eta[0, 0, :] = torch.tensor([100.0, 100.0, depth, 0, 0, 0.0])
    eta[0, 1, :] = torch.tensor([125.0, 100.0, depth, 0, 0, math.pi])
    env.vehicles.eta = eta
    env.yaw_ref, env.depth_ref = eta[..., 5].clone(), eta[..., 2].clone()
    env.target_dist = env._target_distance()
    ended = []
    for _ in range(15):
        td = env._observe()
        td.set(("agents", "action"), torch.tensor([[[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]]))
        out = env.step(td)["next"]
        ended.append((out["episode", "collisions"].item(), out["terminated"].item(), out["done"].item()))
        if out["done"].item():
            break
    assert ended[-1] == (1, True, True)  # the step of the collision ends it, terminated (no bootstrap)
    assert all(e == (0, False, False) for e in ended[:-1])


def test_sensor_data_arrive_as_poisson_counts_at_each_sensors_rate():
    """Per step, an SN's buffer grows by a Poisson(rate x rl_dt_s) count: per rate, the mean and
    the variance of the growth both equal rate x dt (4 standard errors); SNs being collected
    (their buffer drops) are left out."""
    env = make(128, "es", seed=8)
    td = env.reset()
    policy = GreedyPolicy(env.cfg)
    growth, rates = [], []
    for _ in range(4):
        before = env.buffers.clone()
        td = env.step(policy(td))["next"].clone()
        kept = (env.buffers >= before) & (env.buffers < env.cfg.buffer_capacity)
        growth.append((env.buffers - before)[kept])
        rates.append(env.sensor_rate[kept])
    growth, rates = torch.cat(growth), torch.cat(rates)
    assert bool((growth == growth.round()).all())  # whole packets
    for r in env.cfg.data_rates:
        g = growth[rates == r].double()
        lam = r * env.cfg.rl_dt_s
        assert g.numel() > 1000
        assert abs(g.mean().item() - lam) < 4 * math.sqrt(lam / g.numel())
        # the sample variance of Poisson counts has relative standard error sqrt((2 + 1 / lam) / n)
        assert g.var().item() == pytest.approx(lam, rel=4 * math.sqrt((2 + 1 / lam) / g.numel()))


def test_fin_saturation_is_the_fraction_of_fin_commands_at_their_limit():
    """Counted per fin and 20-Hz period: 2 fins x 2 AUVs x 20 periods = 80 commands a step. A PID
    autopilot told to turn by 1.5 rad holds both rudders at the limit through the first step."""
    env = DataCollectionEnv(SHORT, sea_state="ideal", seed=0, controller={"name": "pid"})
    env.reset()
    env.yaw_ref = env.vehicles.eta[..., 5] + 1.5
    for k in range(1, 5):
        out = _step(env, (0.0, 0.0, 0.0))
        frac, count = out["episode", "fin_saturation_frac"].item(), env.sat_count.item()
        assert frac == pytest.approx(count / (80 * k))
        if k == 1:
            assert count >= 40  # both rudders, every period
    assert 0 < frac < 1


def test_near_empty_sensors_are_ranked_by_their_priority_in_float32_too():
    """Near-empty SNs ranked below the others by a 1e6 offset: float32 resolves 0.06 there (a metre
    and more of distance), so 34 of 512 AUVs of all-empty tasks took another target than in float64."""
    cfg = DataCollectionConfig(episode_s=20.0, buffer_init_max=0)
    single = DataCollectionEnv(cfg, batch_size=(256,), seed=3)
    double = DataCollectionEnv(cfg, batch_size=(256,), seed=3, dtype=torch.float64)
    single.reset(), double.reset()
    assert torch.equal(single.target, double.target)


@pytest.mark.parametrize("build", [lambda c: DataCollectionEnv(controller=c), lambda c: TrackingEnv(controller=c)])
def test_a_controller_dt_other_than_the_physics_step_is_refused_not_replaced(build):
    dt = DataCollectionConfig().physics_dt_s
    with pytest.raises(ValueError, match=r"^controller.dt=0.1 must equal env.physics_dt_s=0.05 "):
        build({"name": "pid", "dt": 0.1})
    assert build({"name": "pid", "dt": dt}).loop.autopilot.controller.dt == dt


def test_gym_reset_refuses_options_it_would_ignore():
    env = gymnasium.make("oceandiv/DataCollection-v0")
    env.reset(seed=0, options={})
    with pytest.raises(ValueError, match=r"^reset\(options=\{'n_auv': 3\}\): this env takes no reset options"):
        env.reset(options={"n_auv": 3})


def test_the_greedy_policy_refuses_an_observation_of_another_config():
    three = DataCollectionConfig(n_auv=3)
    td = make(1, cfg=three).reset()
    with pytest.raises(ValueError, match=rf"^GreedyPolicy: the observation has {three.obs_dim} features, its config's "
                                         rf"obs_dim is {DataCollectionConfig().obs_dim} \(n_auv=2\)"):
        GreedyPolicy(DataCollectionConfig())(td)
    assert GreedyPolicy(three)(td)["agents", "action"].shape == (1, 3, 3)
