"""DiffusionLoss: closed-form values with an oracle denoiser, training on small distributions, Q-guided targets."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from oceandiv.modules.diffusion_actor import DiffusionActor
from oceandiv.modules.schedule import DDPMSchedule
from oceandiv.modules.selection import TwinQ
from oceandiv.modules.unet1d import ConditionalUnet1D
from oceandiv.objectives.diffusion import DiffusionLoss

B, N_AUV, OBS, ACT = 8, 3, 4, 2
OBS_KEY, ACT_KEY, Q_KEY = ("agents", "observation"), ("agents", "action"), ("agents", "state_action_value")


def a_star(obs):
    """The deterministic 'expert' action of a state (for every leading shape)."""
    return torch.tanh(obs[..., :ACT])


class ZeroEps(nn.Module):
    """A denoiser that predicts zero noise: the loss is then the mean squared noise drawn."""

    def forward(self, x_t, t, state):
        return torch.zeros_like(x_t)


class OracleDenoiser(nn.Module):
    """The exact eps-predictor for data a = a*(s): eps = (x_t - sqrt(abar_t) a*(s)) / sqrt(1 - abar_t)."""

    def __init__(self, schedule):
        super().__init__()
        self.schedule = schedule
        self.dummy = nn.Parameter(torch.zeros(()))

    def forward(self, x_t, t, state):
        abar = self.schedule.alphas_cumprod[t].view(-1, 1, 1)
        target = a_star(state).unsqueeze(1)
        return (x_t - abar.sqrt() * target) / (1 - abar).sqrt() + 0 * self.dummy


class Holder(nn.Module):
    """Minimal object with the DiffusionActor interface the loss needs (.denoiser, .schedule)."""

    def __init__(self, denoiser, schedule):
        super().__init__()
        self.denoiser, self.schedule = denoiser, schedule


class DistanceQ(nn.Module):
    """Q(s, a) = -||a - a*(s) - offset||^2; its gradient is -2 (a - a*(s) - offset)."""

    def __init__(self, offset=0.0):
        super().__init__()
        self.offset = nn.Parameter(torch.full((ACT,), float(offset)))

    def forward(self, obs, action):
        return -(action - a_star(obs) - self.offset).square().sum(-1, keepdim=True)


def ma_batch(gen, action=None, b=B):
    obs = torch.randn(b, N_AUV, OBS, generator=gen)
    act = a_star(obs) if action is None else action
    return TensorDict({"agents": TensorDict({"observation": obs, "action": act}, [b, N_AUV])}, [b])


def draws(seed, n, shape, T=1000):
    """The loss's documented draw order: t, then eps."""
    g = torch.Generator().manual_seed(seed)
    return torch.randint(T, (n,), generator=g), torch.randn(shape, generator=g)


def test_oracle_denoiser_gives_zero_loss_and_closed_form_offsets(gen):
    schedule = DDPMSchedule()
    loss_fn = DiffusionLoss(Holder(OracleDenoiser(schedule), schedule), generator=torch.Generator().manual_seed(3))
    td = ma_batch(gen)
    out = loss_fn(td)
    assert out["loss_diffusion"].abs() < 1e-8  # rows of states and actions stay paired when flattened
    # replay actions off by delta: eps_theta - eps = sqrt(abar_t / (1 - abar_t)) * (a - a*) per component
    delta = torch.randn(B, N_AUV, ACT, generator=gen) * 0.1
    td2 = ma_batch(gen)
    td2["agents", "action"] = a_star(td2["agents", "observation"]) + delta
    loss_fn.generator = torch.Generator().manual_seed(4)
    got = loss_fn(td2)["loss_diffusion"]
    t, _ = draws(4, B * N_AUV, (B * N_AUV, 1, ACT))
    abar = schedule.alphas_cumprod[t]
    ref = (abar / (1 - abar) * delta.reshape(-1, ACT).square().mean(-1)).mean()
    torch.testing.assert_close(got, ref, rtol=1e-4, atol=1e-7)


def test_zero_denoiser_loss_is_mean_squared_noise_for_every_layout():
    schedule = DDPMSchedule()

    holder = Holder(ZeroEps(), schedule)
    cases = {
        "multi_agent_H1": (("agents", "observation"), ("agents", "action"), (B, N_AUV), (ACT,), 1),
        "multi_agent_chunk": (("agents", "observation"), ("agents", "chunk"), (B, N_AUV), (4, ACT), 4),
        "single_agent": ("observation", "action", (B,), (ACT,), 1),
    }
    for name, (ok, ak, lead, ashape, H) in cases.items():
        td = TensorDict({ok: torch.randn(*lead, OBS), ak: torch.rand(*lead, *ashape)}, [B])
        fn = DiffusionLoss(holder, observation_key=ok, action_key=ak, generator=torch.Generator().manual_seed(9))
        got = fn(td)
        n = torch.Size(lead).numel()
        _, eps = draws(9, n, (n, H, ACT))
        torch.testing.assert_close(got["loss_diffusion"], eps.square().mean(), msg=name)
        per = DiffusionLoss(holder, observation_key=ok, action_key=ak, reduction="none",
                            generator=torch.Generator().manual_seed(9))(td)["loss_diffusion"]
        assert per.shape == lead


def small_actor(state_dim=OBS, action_dim=ACT, n_candidates=1):
    torch.manual_seed(0)
    net = ConditionalUnet1D(action_dim, 1, state_dim, channels=(32, 64), embed_dim=64)
    return DiffusionActor(net, DDPMSchedule(), n_candidates=n_candidates, n_steps=50, seed=5,
                          observation_key="observation", candidates_key="candidates",
                          candidate_actions_key="candidate_actions")


def test_training_on_a_fixed_conditional_action_reduces_the_loss():
    actor = small_actor()
    loss_fn = DiffusionLoss(actor, observation_key="observation", action_key="action",
                            generator=torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(1)
    eval_obs = torch.randn(512, OBS, generator=g)
    eval_td = TensorDict({"observation": eval_obs, "action": a_star(eval_obs)}, [512])

    def eval_loss():
        with torch.no_grad():
            fn = DiffusionLoss(actor, observation_key="observation", action_key="action",
                               generator=torch.Generator().manual_seed(123))
            return fn(eval_td.clone())["loss_diffusion"].item()

    before = eval_loss()
    opt = torch.optim.Adam(loss_fn.parameters(), lr=3e-3)
    for _ in range(150):
        obs = torch.randn(128, OBS, generator=g)
        out = loss_fn(TensorDict({"observation": obs, "action": a_star(obs)}, [128]))
        opt.zero_grad()
        out["loss_diffusion"].backward()
        opt.step()
    after = eval_loss()
    assert after < 0.2 * before, (before, after)


def test_two_mode_mixture_samples_cover_both_modes():
    actor = small_actor(state_dim=2, action_dim=1, n_candidates=400)
    loss_fn = DiffusionLoss(actor, observation_key="observation", action_key="action",
                            generator=torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(2)
    opt = torch.optim.Adam(loss_fn.parameters(), lr=3e-3)
    for _ in range(250):
        sign = torch.randint(2, (128, 1), generator=g) * 2 - 1
        td = TensorDict({"observation": torch.zeros(128, 2), "action": 0.6 * sign.float()}, [128])
        out = loss_fn(td)
        opt.zero_grad()
        out["loss_diffusion"].backward()
        opt.step()
    samples = actor(TensorDict({"observation": torch.zeros(1, 2)}, [1]))["candidate_actions"].reshape(-1)
    upper = ((samples - 0.6).abs() < 0.2).float().mean()
    lower = ((samples + 0.6).abs() < 0.2).float().mean()
    assert upper >= 0.2 and lower >= 0.2, (upper, lower)
    assert upper + lower >= 0.7, (upper, lower)


def critic(offset=0.0):
    return TensorDictModule(DistanceQ(offset), in_keys=[OBS_KEY, ACT_KEY], out_keys=[Q_KEY])


def test_q_improved_moves_actions_along_grad_q(gen):
    schedule = DDPMSchedule()
    holder = Holder(OracleDenoiser(schedule), schedule)
    q = critic(0.1)
    td = ma_batch(gen, action=torch.rand(B, N_AUV, ACT, generator=gen) * 2 - 1)
    a, best = td["agents", "action"].clone(), a_star(td["agents", "observation"]) + 0.1
    eta = 0.2
    fn = DiffusionLoss(holder, target="q_improved", critic=q, eta=eta, generator=torch.Generator().manual_seed(5))
    out = fn(td)
    step1 = (a + eta * (-2) * (a - best)).clamp(-1, 1)
    torch.testing.assert_close(td["agents", "action_improved"], step1)
    assert ((step1 - best).norm(dim=-1) < (a - best).norm(dim=-1)).all()  # closer to the maximiser
    out["loss_diffusion"].backward()
    assert q.module.offset.grad is None  # the critic is never trained by this loss
    # the denoising target is a': same draws on a replay batch whose actions are a'
    replay = DiffusionLoss(holder, generator=torch.Generator().manual_seed(5))
    ref = replay(TensorDict({"agents": TensorDict({"observation": td["agents", "observation"], "action": step1},
                                                  [B, N_AUV])}, [B]))
    torch.testing.assert_close(out["loss_diffusion"], ref["loss_diffusion"])
    # two steps, and clipping with a huge step
    two = DiffusionLoss(holder, target="q_improved", critic=q, eta=eta, steps=2)
    td2 = td.clone()
    td2["agents", "action"] = a
    two(td2)
    torch.testing.assert_close(td2["agents", "action_improved"], (step1 + eta * (-2) * (step1 - best)).clamp(-1, 1))
    big = DiffusionLoss(holder, target="q_improved", critic=q, eta=50.0)
    td3 = td.clone()
    td3["agents", "action"] = a
    big(td3)
    assert td3["agents", "action_improved"].abs().max() <= 1.0


def test_q_improved_with_twins_uses_min(gen):
    schedule = DDPMSchedule()
    holder = Holder(OracleDenoiser(schedule), schedule)
    twins = TwinQ.from_modules(critic(0.3), critic(-0.3), action_key=ACT_KEY, value_key=Q_KEY)
    td = ma_batch(gen, action=torch.rand(B, N_AUV, ACT, generator=gen) * 2 - 1)
    a, s = td["agents", "action"].clone(), a_star(td["agents", "observation"])
    DiffusionLoss(holder, target="q_improved", critic=twins, eta=0.1)(td)
    q1, q2 = -(a - s - 0.3).square().sum(-1, keepdim=True), -(a - s + 0.3).square().sum(-1, keepdim=True)
    grad = torch.where(q1 <= q2, -2 * (a - s - 0.3), -2 * (a - s + 0.3))
    torch.testing.assert_close(td["agents", "action_improved"], (a + 0.1 * grad).clamp(-1, 1))


@pytest.mark.parametrize("weighting", ["qadv", "exp"])
def test_q_weighted_weights_grow_with_q(gen, weighting):
    schedule = DDPMSchedule()

    holder = Holder(ZeroEps(), schedule)
    td = ma_batch(gen, action=torch.rand(B, N_AUV, ACT, generator=gen) * 2 - 1)
    kw = dict(reduction="none")
    weighted = DiffusionLoss(holder, target="q_weighted", critic=critic(), weighting=weighting, temperature=0.5,
                             generator=torch.Generator().manual_seed(8), **kw)(td.clone())
    plain = DiffusionLoss(holder, generator=torch.Generator().manual_seed(8), **kw)(td.clone())
    w = weighted["loss_diffusion"] / plain["loss_diffusion"]
    qv = -(td["agents", "action"] - a_star(td["agents", "observation"])).square().sum(-1)
    adv = qv - qv.mean()
    ref = adv.clamp_min(0) if weighting == "qadv" else torch.exp(adv / 0.5).clamp_max(100.0)
    ref = ref / ref.mean()
    torch.testing.assert_close(w, ref, rtol=1e-4, atol=1e-6)
    order = qv.flatten().argsort()
    assert (w.flatten()[order].diff() >= -1e-6).all()  # monotone in Q
    assert w.flatten()[order[-1]] > w.flatten()[order[0]]
    torch.testing.assert_close(weighted["weight_max"], ref.max())


def test_q_weighted_baseline_actor(gen):
    schedule = DDPMSchedule()

    class Half(nn.Module):  # baseline policy: half-way to the optimum
        def forward(self, obs):
            return 0.5 * a_star(obs)

    holder = Holder(ZeroEps(), schedule)
    actor = TensorDictModule(Half(), in_keys=[OBS_KEY], out_keys=[ACT_KEY])
    td = ma_batch(gen, action=torch.rand(B, N_AUV, ACT, generator=gen) * 2 - 1)
    weighted = DiffusionLoss(holder, target="q_weighted", critic=critic(), baseline_actor=actor, reduction="none",
                             generator=torch.Generator().manual_seed(8))(td.clone())
    plain = DiffusionLoss(holder, reduction="none", generator=torch.Generator().manual_seed(8))(td.clone())
    s = a_star(td["agents", "observation"])
    adv = -(td["agents", "action"] - s).square().sum(-1) + (0.5 * s - s).square().sum(-1)
    ref = adv.clamp_min(0) / adv.clamp_min(0).mean()
    torch.testing.assert_close(weighted["loss_diffusion"] / plain["loss_diffusion"], ref, rtol=1e-4, atol=1e-6)


def test_parameters_and_errors():
    schedule = DDPMSchedule()
    holder = Holder(OracleDenoiser(schedule), schedule)
    fn = DiffusionLoss(holder, target="q_improved", critic=critic())
    assert {id(p) for p in fn.parameters()} == {id(p) for p in holder.parameters()}
    with pytest.raises(ValueError, match="target"):
        DiffusionLoss(holder, target="bc")
    with pytest.raises(ValueError, match="critic"):
        DiffusionLoss(holder, target="q_weighted")
    with pytest.raises(ValueError, match="eta"):
        DiffusionLoss(holder, target="q_improved", critic=critic(), eta=0.0)
    with pytest.raises(ValueError, match="denoiser"):
        DiffusionLoss(nn.Module())
    td = TensorDict({"agents": TensorDict({"observation": torch.zeros(B, N_AUV, OBS),
                                           "action": torch.zeros(B, N_AUV + 1, ACT)}, [B])}, [B])
    with pytest.raises(ValueError, match="action"):
        DiffusionLoss(holder)(td)


def test_float64(gen):
    schedule = DDPMSchedule().double()
    holder = Holder(OracleDenoiser(schedule), schedule).double()
    td = ma_batch(gen, action=torch.rand(B, N_AUV, ACT, generator=gen) * 2 - 1).double()
    for target in ("replay", "q_improved", "q_weighted"):
        out = DiffusionLoss(holder, target=target, critic=critic().double())(td.clone())
        assert out["loss_diffusion"].dtype == torch.float64, target


def test_single_agent_q_improved_key(gen):
    schedule = DDPMSchedule()
    holder = Holder(OracleDenoiser(schedule), schedule)
    q = TensorDictModule(DistanceQ(), in_keys=["observation", "action"], out_keys=["q"])
    td = TensorDict({"observation": torch.randn(B, OBS, generator=gen),
                     "action": torch.rand(B, ACT, generator=gen) * 2 - 1}, [B])
    DiffusionLoss(holder, target="q_improved", critic=q, observation_key="observation", action_key="action",
                  eta=0.1)(td)
    a, s = td["action"], a_star(td["observation"])
    torch.testing.assert_close(td["action_improved"], (a - 0.2 * (a - s)).clamp(-1, 1))


def test_q_best_takes_the_better_of_replay_and_actor(gen):
    schedule = DDPMSchedule()
    holder = Holder(OracleDenoiser(schedule), schedule)

    class Half(nn.Module):  # the actor: half-way to the optimum a*(s)
        def forward(self, obs):
            return 0.5 * a_star(obs)

    actor = TensorDictModule(Half(), in_keys=[OBS_KEY], out_keys=[ACT_KEY])
    q = critic()  # Q = -||a - a*(s)||^2
    td = ma_batch(gen, action=torch.rand(B, N_AUV, ACT, generator=gen) * 2 - 1)
    a, s = td["agents", "action"].clone(), a_star(td["agents", "observation"])
    out = DiffusionLoss(holder, target="q_best", critic=q, baseline_actor=actor,
                        generator=torch.Generator().manual_seed(5))(td)
    actor_wins = (0.5 * s - s).norm(dim=-1) < (a - s).norm(dim=-1)
    assert 0 < int(actor_wins.sum()) < actor_wins.numel()  # the batch mixes both cases
    expected = torch.where(actor_wins.unsqueeze(-1), 0.5 * s, a)
    torch.testing.assert_close(td["agents", "action_improved"], expected)
    torch.testing.assert_close(out["actor_fraction"], actor_wins.float().mean())
    # the denoising target is a': same draws on a replay batch whose actions are a'
    ref = DiffusionLoss(holder, generator=torch.Generator().manual_seed(5))(
        TensorDict({"agents": TensorDict({"observation": td["agents", "observation"], "action": expected},
                                         [B, N_AUV])}, [B]))
    torch.testing.assert_close(out["loss_diffusion"], ref["loss_diffusion"])
    with pytest.raises(ValueError, match="baseline_actor"):
        DiffusionLoss(holder, target="q_best", critic=q)


def test_q_weighted_falls_back_to_uniform_weights_when_no_sample_has_an_advantage(gen):
    """A baseline actor at the critic's optimum leaves every advantage <= 0: the qadv weights are
    all 0, and the loss falls back to the unweighted one (mean-1 weights of 1, no 0/0)."""
    schedule = DDPMSchedule()
    holder = Holder(ZeroEps(), schedule)

    class Optimal(nn.Module):
        def forward(self, obs):
            return a_star(obs)

    actor = TensorDictModule(Optimal(), in_keys=[OBS_KEY], out_keys=[ACT_KEY])
    td = ma_batch(gen, action=torch.rand(B, N_AUV, ACT, generator=gen) * 2 - 1)
    out = DiffusionLoss(holder, target="q_weighted", critic=critic(), baseline_actor=actor,
                        generator=torch.Generator().manual_seed(8))(td.clone())
    plain = DiffusionLoss(holder, generator=torch.Generator().manual_seed(8))(td.clone())
    assert torch.isfinite(out["loss_diffusion"])
    torch.testing.assert_close(out["loss_diffusion"], plain["loss_diffusion"])
    assert out["weight_max"].item() == 1.0 and out["weight_ess"].item() == pytest.approx(1.0)


def test_weight_ess_and_sum_reduction(gen):
    """weight_ess = (sum w)^2 / (n sum w^2): 1 for equal weights, 1/k when k of n samples share the
    weight; reduction='sum' is n x the mean."""
    schedule = DDPMSchedule()
    holder = Holder(ZeroEps(), schedule)
    td = ma_batch(gen, action=torch.rand(B, N_AUV, ACT, generator=gen) * 2 - 1)
    # Q = -|a - a*|^2 with one sample far better than the rest: with qadv against the batch mean,
    # the weights are the positive advantages
    act = td["agents", "action"].clone()
    act[0, 0] = a_star(td["agents", "observation"])[0, 0]
    td["agents", "action"] = act
    out = DiffusionLoss(holder, target="q_weighted", critic=critic(), reduction="none",
                        generator=torch.Generator().manual_seed(2))(td.clone())
    q = -(act - a_star(td["agents", "observation"])).square().sum(-1)
    w = (q - q.mean()).clamp_min(0)
    w = w / w.mean()
    torch.testing.assert_close(out["weight_ess"], w.sum().square() / w.square().sum() / w.numel())
    assert 0 < out["weight_ess"].item() < 1
    mean = DiffusionLoss(holder, generator=torch.Generator().manual_seed(2))(td.clone())["loss_diffusion"]
    total = DiffusionLoss(holder, reduction="sum", generator=torch.Generator().manual_seed(2))(td.clone())
    torch.testing.assert_close(total["loss_diffusion"], mean * B * N_AUV)


def test_q_improved_on_chunks_replaces_only_the_first_action(gen):
    """H = 4 chunks: the critic scores the first action; a' replaces it and the rest of the chunk
    stays the replay's (the loss then equals a replay loss on that chunk, same draws)."""
    schedule = DDPMSchedule()

    class Recorder(nn.Module):  # eps = x_t: the loss sees the denoising target through x_t
        def forward(self, x_t, t, state):
            return x_t

    holder = Holder(Recorder(), schedule)
    H = 4
    obs = torch.randn(B, OBS, generator=gen)
    chunk = torch.rand(B, H, ACT, generator=gen) * 2 - 1
    q = TensorDictModule(DistanceQ(), in_keys=["observation", "action"], out_keys=["q"])
    td = TensorDict({"observation": obs, "chunk": chunk}, [B])
    out = DiffusionLoss(holder, target="q_improved", critic=q, observation_key="observation", action_key="chunk",
                        critic_action_key="action", improved_action_key="improved", eta=0.1,
                        generator=torch.Generator().manual_seed(6))(td)
    first = (chunk[:, 0] - 0.2 * (chunk[:, 0] - a_star(obs))).clamp(-1, 1)
    torch.testing.assert_close(td["improved"], first)
    expected = torch.cat([first.unsqueeze(1), chunk[:, 1:]], 1)
    ref = DiffusionLoss(holder, observation_key="observation", action_key="chunk",
                        generator=torch.Generator().manual_seed(6))(TensorDict({"observation": obs, "chunk": expected}, [B]))
    torch.testing.assert_close(out["loss_diffusion"], ref["loss_diffusion"])
    wrong = DiffusionLoss(holder, observation_key="observation", action_key="chunk",
                          generator=torch.Generator().manual_seed(6))(
        TensorDict({"observation": obs, "chunk": first.unsqueeze(1).expand(B, H, ACT).clone()}, [B]))
    assert not torch.allclose(out["loss_diffusion"], wrong["loss_diffusion"])


def test_a_float64_observation_reaches_a_float32_denoiser_in_the_actions_dtype(gen):
    """As the sampler (DiffusionActor.propose) casts the state: an env without DoubleToFloat in front
    of float32 networks trains as it samples, instead of failing inside nn.Linear."""
    class Linear(nn.Module):
        def __init__(self):
            super().__init__()
            self.lin = nn.Linear(OBS, ACT)

        def forward(self, x_t, t, state):
            return x_t + self.lin(state).unsqueeze(1)

    holder = Holder(Linear(), DDPMSchedule())
    td = ma_batch(gen)
    td["agents", "observation"] = td["agents", "observation"].double()
    out = DiffusionLoss(holder, generator=torch.Generator().manual_seed(0))(td)
    assert out["loss_diffusion"].dtype == torch.float32 and torch.isfinite(out["loss_diffusion"])


def test_a_float64_replay_batch_trains_a_float32_denoiser(gen):
    """The loss casts the batch to the network's dtype, as DiffusionActor.propose does (it cast to the
    action's dtype: float64 observations and actions met float32 weights in the U-Net's matmuls)."""
    schedule = DDPMSchedule()
    net = ConditionalUnet1D(ACT, 1, OBS, channels=(16, 32), embed_dim=32)
    loss_fn = DiffusionLoss(DiffusionActor(net, schedule, n_steps=5), generator=torch.Generator().manual_seed(1))
    batch = ma_batch(gen).apply(lambda x: x.double())
    loss = loss_fn(batch)["loss_diffusion"]
    assert loss.dtype == torch.float32 and torch.isfinite(loss)
    loss.backward()
    assert all(p.grad is not None for p in net.parameters() if p.requires_grad)


def test_exp_weights_are_capped_at_max_weight_before_normalising(gen):
    """The cap was never reached (the largest exp(A / T) of the weighting test is ~8 of 100): here
    a low temperature drives several samples above it."""
    schedule = DDPMSchedule()

    holder = Holder(ZeroEps(), schedule)
    td = ma_batch(gen, action=torch.rand(B, N_AUV, ACT, generator=gen) * 2 - 1)
    cap, temperature = 2.0, 0.05
    weighted = DiffusionLoss(holder, target="q_weighted", critic=critic(), weighting="exp", temperature=temperature,
                             max_weight=cap, generator=torch.Generator().manual_seed(8), reduction="none")(td.clone())
    plain = DiffusionLoss(holder, generator=torch.Generator().manual_seed(8), reduction="none")(td.clone())
    w = weighted["loss_diffusion"] / plain["loss_diffusion"]
    qv = -(td["agents", "action"] - a_star(td["agents", "observation"])).square().sum(-1)
    raw = torch.exp((qv - qv.mean()) / temperature)
    capped = raw > cap
    assert 1 < int(capped.sum()) < raw.numel()  # several samples above the cap, not all
    ref = raw.clamp_max(cap)
    torch.testing.assert_close(w, ref / ref.mean(), rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(weighted["weight_max"], cap / ref.mean())
    assert torch.allclose(w[capped], w[capped][0].expand_as(w[capped]))  # every capped sample weighs the same


def test_q_best_keeps_the_replay_action_on_a_tie(gen):
    """a' = a if Q(s, a) >= Q(s, mu(s)): mirrored actions around a*(s) = 0 score exactly alike."""
    schedule = DDPMSchedule()
    holder = Holder(OracleDenoiser(schedule), schedule)
    c = torch.rand(B, N_AUV, ACT, generator=gen) * 2 - 1

    class Mirror(nn.Module):  # mu(s) = c, the replay action -c
        def forward(self, obs):
            return c

    actor = TensorDictModule(Mirror(), in_keys=[OBS_KEY], out_keys=[ACT_KEY])
    td = TensorDict({"agents": TensorDict({"observation": torch.zeros(B, N_AUV, OBS), "action": -c},
                                          [B, N_AUV])}, [B])
    out = DiffusionLoss(holder, target="q_best", critic=critic(), baseline_actor=actor,
                        generator=torch.Generator().manual_seed(5))(td)
    torch.testing.assert_close(td["agents", "action_improved"], -c, rtol=0, atol=0)
    assert out["actor_fraction"] == 0
