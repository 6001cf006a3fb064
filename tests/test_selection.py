"""CriticSelector / TwinQ: argmax against hand-made critics, twin reduction, softmax statistics."""

import pickle

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from oceandiv.modules.networks import expand_done_to_group, make_td3_actor, make_td3_loss, make_twin_critic
from oceandiv.modules.selection import CriticSelector, DiffusionPolicy, TwinQ

B, N_AUV, K, OBS, ACT = 7, 3, 5, 4, 2
OBS_KEY, ACT_KEY, Q_KEY = ("agents", "observation"), ("agents", "action"), ("agents", "state_action_value")


class DistanceQ(nn.Module):
    """Q(s, a) = -||a - a*(s)||^2 with a*(s) = tanh(s[:A]) + offset (offset: a parameter, so twins can differ)."""

    def __init__(self, offset=0.0):
        super().__init__()
        self.offset = nn.Parameter(torch.full((ACT,), float(offset)))

    def forward(self, obs, action):
        return -(action - torch.tanh(obs[..., :ACT]) - self.offset).square().sum(-1, keepdim=True)


def hand_q(obs, cand, offset=0.0):
    """Reference Q for every candidate by an explicit loop: obs [..., OBS], cand [..., K, A] -> [..., K]."""
    cols = [-(cand[..., k, :] - torch.tanh(obs[..., :ACT]) - offset).square().sum(-1) for k in range(cand.shape[-2])]
    return torch.stack(cols, -1)


def critic_module(offset=0.0):
    return TensorDictModule(DistanceQ(offset), in_keys=[OBS_KEY, ACT_KEY], out_keys=[Q_KEY])


def batch(gen, b=B):
    return TensorDict({"agents": TensorDict({
        "observation": torch.randn(b, N_AUV, OBS, generator=gen),
        "candidate_actions": torch.rand(b, N_AUV, K, ACT, generator=gen) * 2 - 1}, [b, N_AUV])}, [b])


def test_argmax_picks_the_true_best_candidate(gen):
    td = batch(gen)
    sel = CriticSelector(critic_module())
    sel(td)
    ref_q = hand_q(td["agents", "observation"], td["agents", "candidate_actions"])
    best = ref_q.argmax(-1)
    torch.testing.assert_close(td["agents", "candidate_q"], ref_q)
    assert torch.equal(td["agents", "candidate_index"], best)
    cand = td["agents", "candidate_actions"]
    for b in range(B):
        for i in range(N_AUV):
            torch.testing.assert_close(td["agents", "action"][b, i], cand[b, i, best[b, i]])
    assert len(torch.unique(best)) > 1  # not a degenerate case


def test_reduce_over_disagreeing_twins(gen):
    td = batch(gen, b=64)
    twins = TwinQ.from_modules(critic_module(0.6), critic_module(-0.6), action_key=ACT_KEY, value_key=Q_KEY)
    obs, cand = td["agents", "observation"], td["agents", "candidate_actions"]
    q1, q2 = hand_q(obs, cand, 0.6), hand_q(obs, cand, -0.6)
    refs = {"min": torch.minimum(q1, q2), "mean": (q1 + q2) / 2, "first": q1}
    chosen = {}
    for reduce, ref in refs.items():
        out = CriticSelector(twins, reduce=reduce)(td.clone())
        torch.testing.assert_close(out["agents", "candidate_q"], ref)
        assert torch.equal(out["agents", "candidate_index"], ref.argmax(-1))
        chosen[reduce] = out["agents", "candidate_index"]
    # the reductions must lead to different choices somewhere, or this test proves nothing
    assert (chosen["min"] != chosen["first"]).any() and (chosen["min"] != chosen["mean"]).any()


def test_softmax_frequencies_follow_boltzmann_weights():
    n, temp = 40000, 0.5
    q_levels = torch.tensor([0.0, -0.3, -0.6, -1.0, -2.0])  # Q of the 5 candidates (same for every sample)
    # With Q = -||a - 0||^2 and obs = 0, the candidate (sqrt(-q), 0) has exactly Q = q.
    cand = torch.zeros(n, 1, K, ACT)
    cand[..., 0] = (-q_levels).sqrt()
    td = TensorDict({"agents": TensorDict({"observation": torch.zeros(n, 1, OBS), "candidate_actions": cand},
                                          [n, 1])}, [n])
    g = torch.Generator().manual_seed(7)
    sel = CriticSelector(critic_module(), mode="softmax", temperature=temp, generator=g)
    idx = sel(td)["agents", "candidate_index"].reshape(-1)
    counts = torch.bincount(idx, minlength=K).double()
    expected = torch.softmax(q_levels.double() / temp, 0) * n
    chi2 = ((counts - expected) ** 2 / expected).sum()
    assert chi2 < 18.47, (counts, expected)  # chi-square, 4 dof, p = 0.001
    # deterministic exploration (evaluation) falls back to argmax and draws nothing (evaluation
    # does not reseed the selector)
    state = g.get_state()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        idx = sel(td.clone())["agents", "candidate_index"]
    assert (idx == 0).all() and torch.equal(g.get_state(), state)


def test_joint_softmax_samples_one_k_from_the_fleet_mean_q():
    """k ~ softmax(mean over AUVs of Q / T), one draw per env: averaging per-AUV Gumbel draws (one per
    AUV) would sharpen the distribution with the fleet size."""
    n, n_auv, temp = 40000, 4, 0.5
    q_levels = torch.tensor([0.0, -0.3, -0.6, -1.0, -2.0])
    offset = torch.tensor([0.0, 0.2, 0.4, 0.6])  # AUV a's Q is q_levels - offset[a]: the AUVs' Qs differ
    cand = torch.zeros(n, n_auv, K, ACT)
    cand[..., 0] = (offset[:, None] - q_levels).sqrt()  # Q = -||a||^2 at obs 0
    td = TensorDict({"agents": TensorDict({"observation": torch.zeros(n, n_auv, OBS), "candidate_actions": cand},
                                          [n, n_auv])}, [n])
    sel = CriticSelector(critic_module(), mode="softmax", temperature=temp, joint=True,
                         generator=torch.Generator().manual_seed(3))
    out = sel(td)
    mean_q = out["agents", "candidate_q"].mean(-2)[0]
    idx = out["agents", "candidate_index"]
    assert (idx == idx[:, :1]).all()
    counts = torch.bincount(idx[:, 0], minlength=K).double()
    expected = torch.softmax(mean_q.double() / temp, 0) * n
    chi2 = ((counts - expected) ** 2 / expected).sum()
    assert chi2 < 18.47, (counts, expected)  # chi-square, 4 dof, p = 0.001


def test_include_actor_adds_a_candidate(gen):
    td = batch(gen)

    class BestActor(nn.Module):  # proposes a*(s) exactly, the critic's maximiser
        def forward(self, obs):
            return torch.tanh(obs[..., :ACT])

    actor = TensorDictModule(BestActor(), in_keys=[OBS_KEY], out_keys=[ACT_KEY])
    sel = CriticSelector(critic_module(), include_actor=actor)
    sel(td)
    assert not list(sel.parameters())
    assert td["agents", "candidate_q"].shape == (B, N_AUV, K + 1)
    assert (td["agents", "candidate_index"] == K).all()
    torch.testing.assert_close(td["agents", "action"], torch.tanh(td["agents", "observation"][..., :ACT]))
    torch.testing.assert_close(td["agents", "candidate_q"][..., K], torch.zeros(B, N_AUV))


def td3_batch(gen):
    """A replay batch TD3Loss can take: observation, action, next observation and reward per AUV."""
    td = TensorDict({
        "agents": TensorDict({"observation": torch.randn(B, N_AUV, OBS, generator=gen),
                              "action": torch.rand(B, N_AUV, ACT, generator=gen) * 2 - 1}, [B, N_AUV]),
        "next": TensorDict({"agents": TensorDict({"observation": torch.randn(B, N_AUV, OBS, generator=gen),
                                                  "reward": torch.randn(B, N_AUV, 1, generator=gen)}, [B, N_AUV]),
                            "done": torch.zeros(B, 1, dtype=torch.bool),
                            "terminated": torch.zeros(B, 1, dtype=torch.bool)}, [B])}, [B])
    return expand_done_to_group(td)


def test_twinq_from_loss_matches_td3loss_and_stays_live(gen):
    actor, critic = make_td3_actor(OBS, ACT), make_twin_critic(OBS, ACT)
    loss, updater = make_td3_loss(actor, critic)
    td = td3_batch(gen)
    twin, target = TwinQ.from_loss(loss), TwinQ.from_loss(loss, target=True)
    out = loss(td.clone())
    torch.testing.assert_close(twin(td, td["agents", "action"]), out["pred_value"])
    assert len(list(twin.parameters())) == 0
    opt = torch.optim.SGD(loss.parameters(), lr=0.5)
    (out["loss_qvalue"]).backward()
    opt.step()
    after = loss(td.clone())["pred_value"]
    assert not torch.allclose(after, out["pred_value"])
    torch.testing.assert_close(twin(td, td["agents", "action"]), after)  # follows the trained weights
    torch.testing.assert_close(target(td, td["agents", "action"]), out["pred_value"])  # targets not updated yet
    # the selector's values are min over the loss's twins
    cand = torch.rand(B, N_AUV, K, ACT, generator=gen) * 2 - 1
    td["agents", "candidate_actions"] = cand
    selector = CriticSelector(twin)
    selector(td)
    ref = torch.stack([twin(td, cand[..., k, :]).amin(0) for k in range(K)], -1)
    torch.testing.assert_close(td["agents", "candidate_q"], ref)
    # picklable (multi-process collectors ship the policy to workers)
    clone = pickle.loads(pickle.dumps(selector))
    torch.testing.assert_close(clone(td.clone())["agents", "candidate_q"], ref)


def test_twinq_stacked_matmuls_match_the_vmap_path_with_action_gradients(gen):
    loss, _ = make_td3_loss(make_td3_actor(OBS, ACT), make_twin_critic(OBS, ACT, hidden=(16, 8)))
    fast = TwinQ.from_loss(loss)
    slow = TwinQ(loss.qvalue_network, loss.qvalue_network_params, action_key=fast.action_key,
                 value_key=fast.value_key, stacked_matmul=False)
    assert fast._layers is not None and slow._layers is None
    with torch.no_grad():  # distinct twins, so a mixed-up ensemble index would show
        for p in loss.qvalue_network_params.values(True, True):
            p.normal_(generator=gen)
    td = TensorDict({"agents": TensorDict({"observation": torch.randn(B, N_AUV, OBS, generator=gen)},
                                          [B, N_AUV])}, [B])
    action = (torch.rand(B, N_AUV, ACT, generator=gen) * 2 - 1).requires_grad_(True)
    q_fast, q_slow = fast(td, action), slow(td, action)
    assert q_fast.shape == (2, B, N_AUV)
    torch.testing.assert_close(q_fast, q_slow)
    assert not torch.allclose(q_fast[0], q_fast[1])
    (g_fast,) = torch.autograd.grad(q_fast.sum(), action)
    (g_slow,) = torch.autograd.grad(q_slow.sum(), action)
    torch.testing.assert_close(g_fast, g_slow)
    assert all(p.grad is None for p in loss.qvalue_network_params.values(True, True))  # critics stay frozen


@pytest.mark.parametrize("kind", [dict(share_params=False), dict(centralised=True, share_params=False),
                                  dict(centralised=True)])
def test_twinq_on_multiagent_critics_is_td3loss_s_own_q(gen, kind):
    """On MultiAgentMLP critics TwinQ takes the vmap path; it was compared with itself only."""
    loss, _ = make_td3_loss(make_td3_actor(OBS, ACT), make_twin_critic(OBS, ACT, n_agents=N_AUV, **kind))
    twin = TwinQ.from_loss(loss)
    assert twin._layers is None
    td = td3_batch(gen)
    q = twin(td, td["agents", "action"])
    torch.testing.assert_close(q, loss(td.clone())["pred_value"])
    assert not torch.allclose(q[0], q[1])  # the twins differ: a swapped ensemble index would show


def test_unshared_multiagent_critic_and_single_agent_keys(gen):
    critic = make_twin_critic(OBS, ACT, n_agents=N_AUV, share_params=False)
    loss, _ = make_td3_loss(make_td3_actor(OBS, ACT), critic)
    twin = TwinQ.from_loss(loss)
    assert twin._layers is None  # not a plain MLP: the vmap path
    td = batch(gen)
    CriticSelector(twin)(td)
    cand = td["agents", "candidate_actions"]
    ref = torch.stack([twin(td, cand[..., k, :]).amin(0) for k in range(K)], -1)
    torch.testing.assert_close(td["agents", "candidate_q"], ref)

    sa = TensorDictModule(DistanceQ(), in_keys=["observation", "action"], out_keys=["q"])
    td = TensorDict({"observation": torch.randn(B, OBS, generator=gen),
                     "candidate_actions": torch.rand(B, K, ACT, generator=gen)}, [B])
    CriticSelector(sa, candidates_key="candidate_actions", action_key="action", index_key="index",
                   q_key="candidate_q")(td)
    ref = hand_q(td["observation"], td["candidate_actions"])
    assert torch.equal(td["index"], ref.argmax(-1))
    assert td["action"].shape == (B, ACT)


def test_diffusion_policy_composition_and_errors(gen):
    class Proposals(nn.Module):
        def __init__(self):
            super().__init__()
            self.lin = nn.Linear(OBS, K * ACT)

        def forward(self, obs):
            return torch.tanh(self.lin(obs)).unflatten(-1, (K, ACT))

    proposer = TensorDictModule(Proposals(), in_keys=[OBS_KEY], out_keys=[("agents", "candidate_actions")])
    policy = DiffusionPolicy(proposer, CriticSelector(critic_module()))
    td = policy(TensorDict({OBS_KEY: torch.randn(B, N_AUV, OBS, generator=gen)}, [B]))
    ref = hand_q(td["agents", "observation"], td["agents", "candidate_actions"])
    assert torch.equal(td["agents", "candidate_index"], ref.argmax(-1))
    assert {id(p) for p in policy.parameters()} == {id(p) for p in proposer.parameters()}
    with pytest.raises(ValueError, match="reduce"):
        CriticSelector(critic_module(), reduce="max")
    with pytest.raises(ValueError, match="temperature"):
        CriticSelector(critic_module(), mode="softmax", temperature=0.0)
    with pytest.raises(ValueError, match="temperature must be a finite number > 0, got inf"):
        CriticSelector(critic_module(), mode="softmax", temperature=float("inf"))
    with pytest.raises(ValueError, match="mode"):
        CriticSelector(critic_module(), mode="greedy")


def test_float64(gen):
    td = batch(gen).double()
    twins = TwinQ.from_modules(critic_module(0.2).double(), critic_module(-0.2).double(), action_key=ACT_KEY,
                               value_key=Q_KEY)
    CriticSelector(twins, mode="softmax", generator=torch.Generator().manual_seed(0))(td)
    assert td["agents", "candidate_q"].dtype == torch.float64 and td["agents", "action"].dtype == torch.float64


def test_diffusion_policy_in_a_collector_with_history_encoding():
    """Diffusion actor -> selector on a history-encoded single-agent env, driven by TorchRL's Collector."""
    pytest.importorskip("gymnasium")
    from torchrl.collectors import Collector
    from torchrl.envs import GymEnv, TransformedEnv

    from oceandiv.envs.transforms import HistoryEncoding
    from oceandiv.modules.diffusion_actor import DiffusionActor
    from oceandiv.modules.schedule import DDPMSchedule
    from oceandiv.modules.unet1d import ConditionalUnet1D

    torch.manual_seed(0)
    env = TransformedEnv(GymEnv("Pendulum-v1"), HistoryEncoding(2, "observation", "action", "state"))
    sdim = env.observation_spec["state"].shape[-1]
    net = ConditionalUnet1D(1, 1, sdim, channels=(8, 16), embed_dim=16)
    proposer = DiffusionActor(net, DDPMSchedule(), n_candidates=K, n_steps=5, seed=0, observation_key="state",
                              candidates_key="candidates", candidate_actions_key="candidate_actions")
    actor = make_td3_actor(sdim, 1, in_key="state", out_key="action")
    critic = make_twin_critic(sdim, 1, observation_key="state", action_key="action", out_key="state_action_value")
    loss, _ = make_td3_loss(actor, critic, action_key="action", reward_key="reward", done_key="done",
                            terminated_key="terminated", state_action_value_key="state_action_value")
    selector = CriticSelector(TwinQ.from_loss(loss), candidates_key="candidate_actions", action_key="action",
                              index_key="candidate_index", q_key="candidate_q", include_actor=actor)
    policy = DiffusionPolicy(proposer, selector)
    collector = Collector(env, policy, frames_per_batch=6, total_frames=12)
    data = next(iter(collector))
    collector.shutdown()
    assert data["candidate_q"].shape == (6, K + 1)
    idx = data["candidate_index"]
    cand = torch.cat([data["candidate_actions"], actor(data.clone())["action"].unsqueeze(-2)], -2)
    torch.testing.assert_close(data["action"], cand[torch.arange(6), idx])
    ref = torch.stack([TwinQ.from_loss(loss)(data, cand[:, k]).amin(0) for k in range(K + 1)], -1)
    torch.testing.assert_close(data["candidate_q"], ref)
    # candidates clipped to the same bound tie, so compare the chosen value, not the index
    torch.testing.assert_close(ref.gather(-1, idx[:, None]).squeeze(-1), ref.amax(-1))


def test_joint_selection_executes_the_joint_action_a_centralised_critic_scored(gen):
    """A centralised critic scores candidate k of every AUV with the others' candidate k: with
    joint=True every AUV takes the same k, and the reported Q is the executed joint action's."""
    critic = make_twin_critic(OBS, ACT, n_agents=N_AUV, centralised=True, share_params=False, hidden=(16, 16))
    loss, _ = make_td3_loss(make_td3_actor(OBS, ACT), critic)
    twin = TwinQ.from_loss(loss)
    td = batch(gen, b=64)
    out = CriticSelector(twin, joint=True)(td.clone())
    index = out["agents", "candidate_index"]
    assert (index == index[:, :1]).all()
    executed = twin(td, out["agents", "action"]).amin(0)
    torch.testing.assert_close(out["agents", "candidate_q"].gather(-1, index.unsqueeze(-1)).squeeze(-1), executed)
    q = out["agents", "candidate_q"]
    assert torch.equal(index[:, 0], q.mean(-2).argmax(-1))  # ranked by the fleet's mean Q
    apart = CriticSelector(twin)(td.clone())["agents", "candidate_index"]
    assert (apart != apart[:, :1]).any()  # per-AUV argmax mixes candidates: what joint prevents
    with pytest.raises(ValueError, match="joint must be true or false"):
        CriticSelector(twin, joint=1)


def test_candidates_of_the_wrong_shape_are_named(gen):
    td = batch(gen)
    sel = CriticSelector(critic_module())
    with pytest.raises(ValueError, match=r"must be \[\*batch, K, A\] with K >= 1, got shape \(7, 3, 0, 2\)"):
        sel(td.clone().set(("agents", "candidate_actions"), torch.zeros(B, N_AUV, 0, ACT)))
    with pytest.raises(ValueError, match=r"must be \[\*lead, K, A\] with the leading shape \(7, 3\) of the critic's "
                                         r"input \('agents', 'observation'\)"):
        sel(td.clone().set(("agents", "candidate_actions"), torch.zeros(B, N_AUV, K, 1, ACT)))
