"""TD3 networks and the TD3Loss wiring: shapes, bounds, gradients, Polyak update, clipped target noise."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded, Composite

from oceandiv.modules.networks import expand_done_to_group, make_td3_actor, make_td3_loss, make_twin_critic

B, N_AUV, OBS, ACT = 6, 3, 5, 3
SA_KEYS = dict(action_key="action", reward_key="reward", done_key="done", terminated_key="terminated",
               state_action_value_key="state_action_value")


def ma_batch(gen, terminated=None, dtype=torch.float32, truncated=None):
    """Fake multi-agent transition batch [B] with root done flags, as a TorchRL env emits them
    (done = terminated | truncated)."""
    term = torch.zeros(B, 1, dtype=torch.bool) if terminated is None else terminated
    done = term if truncated is None else term | truncated
    td = TensorDict({
        "agents": TensorDict({"observation": torch.randn(B, N_AUV, OBS, generator=gen, dtype=dtype),
                              "action": torch.rand(B, N_AUV, ACT, generator=gen, dtype=dtype) * 2 - 1}, [B, N_AUV]),
        "next": TensorDict({
            "agents": TensorDict({"observation": torch.randn(B, N_AUV, OBS, generator=gen, dtype=dtype),
                                  "reward": torch.randn(B, N_AUV, 1, generator=gen, dtype=dtype)}, [B, N_AUV]),
            "done": done.clone(), "terminated": term.clone()}, [B]),
    }, [B])
    return expand_done_to_group(td)


def sa_batch(gen):
    return TensorDict({
        "observation": torch.randn(B, OBS, generator=gen), "action": torch.rand(B, ACT, generator=gen) * 2 - 1,
        "next": TensorDict({"observation": torch.randn(B, OBS, generator=gen),
                            "reward": torch.randn(B, 1, generator=gen),
                            "done": torch.zeros(B, 1, dtype=torch.bool),
                            "terminated": torch.zeros(B, 1, dtype=torch.bool)}, [B]),
    }, [B])


def test_actor_bounded_and_layer_sizes(gen):
    actor = make_td3_actor(OBS, ACT)
    linears = [m for m in actor.modules() if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(OBS, 128), (128, 128), (128, 128), (128, ACT)]
    assert sum(isinstance(m, nn.Tanh) for m in actor.modules()) == 4  # 3 hidden + output squashing
    with torch.no_grad():
        for p in actor.parameters():
            p.mul_(50.0)  # saturate: the output must still be inside [-1, 1]
    td = actor(TensorDict({("agents", "observation"): 10 * torch.randn(B, N_AUV, OBS, generator=gen)}, [B]))
    a = td["agents", "action"]
    assert a.shape == (B, N_AUV, ACT)
    assert a.abs().max() <= 1.0 and a.abs().max() > 0.99


def test_critic_layer_sizes_and_shapes(gen):
    critic = make_twin_critic(OBS, ACT)
    linears = [m for m in critic.modules() if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(OBS + ACT, 128), (128, 128), (128, 1)]
    assert sum(isinstance(m, nn.ReLU) for m in critic.modules()) == 2
    td = TensorDict({("agents", "observation"): torch.randn(B, N_AUV, OBS, generator=gen),
                     ("agents", "action"): torch.randn(B, N_AUV, ACT, generator=gen)}, [B])
    assert critic(td)["agents", "state_action_value"].shape == (B, N_AUV, 1)


def test_shared_params_apply_the_same_function_to_every_auv(gen):
    actor = make_td3_actor(OBS, ACT)
    obs = torch.randn(1, OBS, generator=gen).expand(B, N_AUV, OBS)
    a = actor(TensorDict({("agents", "observation"): obs}, [B]))["agents", "action"]
    torch.testing.assert_close(a, a[:1, :1].expand_as(a))
    per_agent = make_td3_actor(OBS, ACT, n_agents=N_AUV, share_params=False)
    b = per_agent(TensorDict({("agents", "observation"): obs}, [B]))["agents", "action"]
    assert b.shape == (B, N_AUV, ACT)
    assert not torch.allclose(b[:, 0], b[:, 1])  # own weights per AUV
    with pytest.raises(ValueError, match="n_agents"):
        make_td3_actor(OBS, ACT, share_params=False)


@pytest.mark.parametrize("setting", ["multi", "single", "multi_unshared", "multi_centralised"])
def test_td3_loss_forward_backward_and_soft_update(gen, setting):
    if setting == "single":
        actor = make_td3_actor(OBS, ACT, in_key="observation", out_key="action")
        critic = make_twin_critic(OBS, ACT, observation_key="observation", action_key="action",
                                  out_key="state_action_value")
        loss, updater = make_td3_loss(actor, critic, **SA_KEYS)
        data = sa_batch(gen)
        value_shape = (B,)
    else:
        kw = {"multi": {}, "multi_unshared": dict(n_agents=N_AUV, share_params=False),
              "multi_centralised": dict(n_agents=N_AUV, centralised=True)}[setting]
        actor = make_td3_actor(OBS, ACT, **{k: v for k, v in kw.items() if k != "centralised"})
        critic = make_twin_critic(OBS, ACT, **kw)
        loss, updater = make_td3_loss(actor, critic)
        data = ma_batch(gen)
        value_shape = (B, N_AUV)
    # the twins are independently initialised copies
    w = [v for k, v in loss.qvalue_network_params.items(True, True) if k[-1] == "weight"][0]
    assert w.shape[0] == 2 and not torch.allclose(w[0], w[1])
    out = loss(data)
    assert out["target_value"].shape == value_shape
    assert out["pred_value"].shape == (2, *value_shape)
    # the critic loss is the MSE of Fujimoto's TD3 (l2), summed over the twins: not TorchRL's smooth-L1 default
    torch.testing.assert_close(out["loss_qvalue"], (out["pred_value"] - out["target_value"]).pow(2).sum(0).mean())
    (out["loss_actor"] + out["loss_qvalue"]).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in actor.parameters())
    qgrads = [p.grad for p in loss.qvalue_network_params.values(True, True)]
    assert all(g is not None for g in qgrads) and sum(g.abs().sum() for g in qgrads) > 0
    # Polyak: target <- (1 - tau) target + tau online, tau = 0.005
    with torch.no_grad():
        for p in loss.qvalue_network_params.values(True, True):
            p.add_(1.0)
    before = loss.target_qvalue_network_params.clone()
    online = loss.qvalue_network_params.detach().clone()
    updater.step()
    expected = before.apply(lambda t, o: 0.995 * t + 0.005 * o, online)
    for k, v in expected.items(True, True):
        torch.testing.assert_close(loss.target_qvalue_network_params.get(k), v)


class SumQ(nn.Module):
    """Q(o, a) = scale * sum(a): a hand-made critic whose value reveals the action it was given."""

    def __init__(self):
        super().__init__()
        self.scale = nn.Parameter(torch.ones(()))  # constant: TD3Loss's twin re-sampling keeps it at 1

    def forward(self, obs, action):
        return self.scale * action.sum(-1, keepdim=True) + 0.0 * obs[..., :1]


@pytest.mark.parametrize("policy_noise, expected_levels", [(1e3, (-1.5, -0.5, 0.5, 1.5)), (0.0, (0.0,))])
def test_critic_target_uses_clipped_policy_noise(gen, policy_noise, expected_levels):
    """mu'(s') = 0 and Q = sum(a): each next-action component is clip(N(0, sigma), -0.5, 0.5).

    With sigma = 1000 nearly every draw is clipped, so Q' = sum of three +-0.5 values: {+-0.5, +-1.5}.
    Unclipped noise would be clamped to the action bounds instead, giving {+-1, +-3}.
    """
    torch.manual_seed(0)  # TorchRL draws the target noise from the global RNG
    actor = make_td3_actor(OBS, ACT)
    with torch.no_grad():
        for p in actor.parameters():
            p.zero_()
    critic = TensorDictModule(SumQ(), in_keys=[("agents", "observation"), ("agents", "action")],
                              out_keys=[("agents", "state_action_value")])
    loss, _ = make_td3_loss(actor, critic, policy_noise=policy_noise, noise_clip=0.5)
    term = torch.zeros(B, 1, dtype=torch.bool)
    term[0] = True
    data = ma_batch(gen, terminated=term)
    out = loss(data)
    nxt = out["next_state_value"]
    levels = torch.tensor(expected_levels)
    dist = (nxt.unsqueeze(-1) - levels).abs().amin(-1)
    assert dist.max() < 1e-5
    if policy_noise > 0:
        assert len(torch.unique(nxt.round(decimals=3))) >= 3
    # y = r + gamma (1 - terminated) Q', gamma = 0.97 (paper Table I)
    r = data["next", "agents", "reward"].squeeze(-1)
    not_term = (~data["next", "agents", "terminated"]).squeeze(-1).float()
    torch.testing.assert_close(out["target_value"], r + 0.97 * not_term * nxt)


def test_an_episode_cut_by_the_time_limit_still_bootstraps(gen):
    """The env ends episodes at the time limit with truncated (done) but not terminated: the target
    of such a step keeps gamma Q'(s', mu'(s')); only a terminated step drops it. mu'(s') = tanh(0.5)
    in every component (zero weights, output bias 0.5) and Q = sum(a), so Q' = 3 tanh(0.5)."""
    actor = make_td3_actor(OBS, ACT)
    with torch.no_grad():
        for p in actor.parameters():
            p.zero_()
        [m for m in actor.modules() if isinstance(m, nn.Linear)][-1].bias.fill_(0.5)
    critic = TensorDictModule(SumQ(), in_keys=[("agents", "observation"), ("agents", "action")],
                              out_keys=[("agents", "state_action_value")])
    loss, _ = make_td3_loss(actor, critic, policy_noise=0.0)
    term, trunc = torch.zeros(B, 1, dtype=torch.bool), torch.zeros(B, 1, dtype=torch.bool)
    term[1], trunc[0], trunc[2], term[2] = True, True, True, True
    data = ma_batch(gen, terminated=term, truncated=trunc)
    assert data["next", "agents", "done"][0].all() and not data["next", "agents", "terminated"][0].any()
    out = loss(data)
    r = data["next", "agents", "reward"].squeeze(-1)
    q_next = 3 * torch.tanh(torch.tensor(0.5))
    want = r + 0.97 * q_next
    want[1], want[2] = r[1], r[2]  # terminated (row 2 also truncated): no bootstrap
    torch.testing.assert_close(out["target_value"], want)


def test_action_spec_composite_and_bad_arguments():
    actor, critic = make_td3_actor(OBS, ACT), make_twin_critic(OBS, ACT)
    spec = Composite(agents=Composite(action=Bounded(-2.0, 2.0, (4, N_AUV, ACT)), shape=(4, N_AUV)), shape=(4,))
    loss, _ = make_td3_loss(actor, critic, action_spec=spec)
    assert torch.equal(loss.max_action, torch.full((ACT,), 2.0))
    with pytest.raises(ValueError, match="gamma"):
        make_td3_loss(actor, critic, gamma=1.5)
    with pytest.raises(ValueError, match="action_key"):
        make_td3_loss(actor, critic, action_key="action")
    with pytest.raises(ValueError, match="hidden"):
        make_td3_actor(OBS, ACT, hidden=(128, 0))
    with pytest.raises(ValueError, match="obs_dim"):
        make_twin_critic(0, ACT)


def test_float64_loss(gen):
    actor, critic = make_td3_actor(OBS, ACT).double(), make_twin_critic(OBS, ACT).double()
    loss, _ = make_td3_loss(actor, critic)
    out = loss(ma_batch(gen, dtype=torch.float64))
    assert out["loss_qvalue"].dtype == torch.float64


def test_make_adam_matches_reference_adam():
    """The fused Adam of the agents takes the same steps as torch's reference implementation."""
    from oceandiv.training.builders import make_adam

    torch.manual_seed(0)
    a = torch.nn.Linear(7, 5)
    b = torch.nn.Linear(7, 5)
    b.load_state_dict(a.state_dict())
    w0 = a.weight.detach().clone()
    fused, ref = make_adam(a.parameters(), 1e-2), torch.optim.Adam(b.parameters(), lr=1e-2, foreach=False)
    x = torch.randn(16, 7)
    for _ in range(5):
        for net, opt in ((a, fused), (b, ref)):
            opt.zero_grad()
            net(x).square().mean().backward()
            opt.step()
    assert (a.weight - w0).abs().max() > 1e-3  # the steps moved the weights
    torch.testing.assert_close(a.weight, b.weight, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(a.bias, b.bias, rtol=1e-5, atol=1e-6)
