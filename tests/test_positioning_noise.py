"""USBL-style positioning noise: the policy sees noisy positions, the physics and the task keep
the true ones, and the noise has a random stream of its own."""

import torch

from oceandiv.envs.data_collection import DataCollectionConfig, DataCollectionEnv, _noise_seeds

SCALE = torch.tensor([200.0, 200.0, 60.0])  # the position slots' normalisation (area, area, max depth)


def run(noise, steps, seed=4, episode_s=200.0):
    env = DataCollectionEnv(DataCollectionConfig(episode_s=episode_s, positioning_noise_m=noise), sea_state="es",
                            seed=seed)
    action = torch.tensor([0.1, -0.2, 0.5]).expand(1, 2, 3)
    td = env.reset()
    out = {k: [] for k in ("obs", "eta", "buffers", "target", "current", "data")}
    for _ in range(steps):
        td.set(("agents", "action"), action)
        td = env.step(td)["next"].clone()
        out["obs"].append(td["agents", "observation"])
        out["eta"].append(env.vehicles.eta.clone())
        out["buffers"].append(env.buffers.clone())
        out["target"].append(env.target.clone())
        out["current"].append(env.ocean.current.velocity_n.clone())
        out["data"].append(td["episode", "data_mbit"].clone())
    return env, {k: torch.stack(v) for k, v in out.items()}


def test_noise_changes_observed_positions_not_the_physics_nor_the_task():
    env, clean = run(0.0, 60)
    _, noisy = run(3.0, 60)
    pos = env.cfg.obs_layout["position"]
    for k in ("eta", "buffers", "target", "current", "data"):
        assert torch.equal(clean[k], noisy[k]), k  # same dynamics, data arrivals, targets, currents
    assert clean["data"][-1].item() > 0  # the AUVs collected: the task ran, not only the physics
    torch.testing.assert_close(clean["obs"][..., pos] * SCALE, clean["eta"][..., :3])
    err = ((noisy["obs"][..., pos] - clean["obs"][..., pos]) * SCALE).reshape(-1, 3)  # back to metres
    # 120 draws per axis: each axis' std within 25 % of the 3 m asked for, mean near 0
    std = err.std(0)
    assert bool(((std > 2.25) & (std < 3.75)).all()), std
    assert bool((err.mean(0).abs() < 1.0).all()), err.mean(0)
    # a fresh draw every step: successive errors uncorrelated
    per_auv = ((noisy["obs"][..., pos] - clean["obs"][..., pos]) * SCALE)[:, 0]  # [steps, AUVs, 3]
    lag = torch.corrcoef(torch.stack([per_auv[1:].flatten(), per_auv[:-1].flatten()]))[0, 1]
    assert abs(lag.item()) < 0.25
    # the relative slots see the same noisy positions: the target's and the other AUV's offsets
    # are taken from them, not from the true ones
    seen = noisy["obs"][..., pos] * SCALE  # [steps, 1, AUVs, 3]
    L = env.cfg.obs_layout
    sensors = env.sensor_pos[0][noisy["target"][:, 0]]  # [steps, AUVs, 3] (one episode: the SNs stay put)
    torch.testing.assert_close(noisy["obs"][:, 0][..., L["target"]] * SCALE, sensors - seen[:, 0], rtol=0, atol=1e-3)
    torch.testing.assert_close(noisy["obs"][..., L["others"]] * SCALE, seen[..., [1, 0], :] - seen, rtol=0, atol=1e-3)
    # the rest of the observation is the noise-free one
    rest = torch.ones(env.cfg.obs_dim, dtype=torch.bool)
    rest[pos] = False
    rest[env.cfg.obs_layout["others"]] = False
    rest[env.cfg.obs_layout["target"]] = False
    assert torch.equal(clean["obs"][..., rest], noisy["obs"][..., rest])


def test_the_noise_stream_is_reseeded_with_the_task_and_restored_with_a_snapshot():
    env, first = run(3.0, 5, episode_s=5.0)  # the 5th step ends the episode
    again, second = run(3.0, 5, episode_s=5.0)
    assert torch.equal(first["obs"], second["obs"])  # same seed, same noise
    seeds = env.noise_rng.seed.clone()
    a = env.reset()["agents", "observation"]  # the next episode: a new noise stream from the new task seed
    assert not torch.equal(env.noise_rng.seed, seeds)
    assert torch.equal(env.noise_rng.seed, _noise_seeds(env.rng.seed)) and env.noise_rng.counter.item() == 1
    assert torch.equal(a, again.reset()["agents", "observation"])
    env.set_seed(4)  # the first episode of a fresh env again, noise included
    fresh = DataCollectionEnv(env.cfg, sea_state="es", seed=4)
    assert torch.equal(env.reset()["agents", "observation"], fresh.reset()["agents", "observation"])
    # snapshot / restore carries the noise stream: the continuation sees the same noise
    snap = env.snapshot()
    obs_a = env._observe()["agents", "observation"]
    env.restore(snap)
    assert torch.equal(env._observe()["agents", "observation"], obs_a)
    old = snap.exclude("noise_rng")  # a snapshot from before the stream existed still restores
    env.restore(old)
    assert torch.equal(env.noise_rng.counter, torch.zeros_like(env.noise_rng.counter))
    assert torch.equal(env.noise_rng.seed, _noise_seeds(snap["rng", "seed"]))
