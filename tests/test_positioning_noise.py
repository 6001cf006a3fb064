"""USBL-style positioning noise: the policy sees noisy positions, the physics keeps the true ones."""

import torch

from oceandiv.envs.data_collection import DataCollectionConfig, DataCollectionEnv


def test_noise_changes_observed_positions_not_the_physics():
    action = torch.tensor([0.1, -0.2, 0.5]).expand(1, 2, 3)
    runs = {}
    for noise in (0.0, 3.0):
        env = DataCollectionEnv(DataCollectionConfig(episode_s=50.0, positioning_noise_m=noise), sea_state="ideal",
                                seed=4)
        td = env.reset()
        obs, eta = [], []
        for _ in range(5):
            td.set(("agents", "action"), action)
            td = env.step(td)["next"].clone()
            obs.append(td["agents", "observation"])
            eta.append(env.vehicles.eta.clone())
        runs[noise] = (torch.stack(obs), torch.stack(eta), env.cfg.obs_layout["position"])
    (o0, e0, pos), (o1, e1, _) = runs[0.0], runs[3.0]
    assert torch.equal(e0, e1)  # same true trajectory: noise never reaches the dynamics
    err = (o1[..., pos] - o0[..., pos]) * torch.tensor([200.0, 200.0, 60.0])  # back to metres
    assert 1.5 < err.std().item() < 4.5  # about the 3 m standard deviation asked for
    assert torch.equal(o0[..., pos], (e0[..., :3] / torch.tensor([200.0, 200.0, 60.0])))
