"""DiffusionActor: TensorDict keys and shapes, one state encoding per decision, batching, seeding."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from oceandiv.modules.diffusion_actor import DiffusionActor, NoiseScaleSchedule
from oceandiv.modules.schedule import DDPMSchedule
from oceandiv.modules.unet1d import ConditionalUnet1D

OBS = 9


def make_actor(horizon=1, action_dim=3, **kw):
    torch.manual_seed(0)  # parameter init only; sampling uses the actor's generator
    net = ConditionalUnet1D(action_dim, horizon, OBS, channels=(16, 32), embed_dim=32)
    kw.setdefault("n_steps", 10)
    return DiffusionActor(net, **kw)


def agents_td(batch, n_auv, gen):
    obs = torch.randn(*batch, n_auv, OBS, generator=gen)
    return TensorDict({"agents": TensorDict({"observation": obs}, [*batch, n_auv])}, batch)


@pytest.mark.parametrize("horizon", [1, 4])
def test_multi_agent_shapes_and_bounds(gen, horizon):
    actor = make_actor(horizon, seed=0)
    td = actor(agents_td([3], 2, gen))
    cand = td["agents", "candidates"]
    assert cand.shape == (3, 2, 5, horizon, 3)
    assert td["agents", "candidate_actions"].shape == (3, 2, 5, 3)
    torch.testing.assert_close(td["agents", "candidate_actions"], cand[..., 0, :])
    assert cand.abs().max() <= 1.0
    assert not cand.requires_grad
    # Candidates of one state differ (independent noise per candidate).
    assert (cand[0, 0, 0] - cand[0, 0, 1]).abs().max() > 1e-3
    assert actor.in_keys == [("agents", "observation")]
    assert actor.out_keys == [("agents", "candidates"), ("agents", "candidate_actions")]


def test_single_agent_keys(gen):
    actor = make_actor(
        4, action_dim=2, seed=1, observation_key="observation", candidates_key="candidates",
        candidate_actions_key="candidate_actions", n_candidates=3, method="ddim",
    )
    td = actor(TensorDict({"observation": torch.randn(4, OBS, generator=gen)}, [4]))
    assert td["candidates"].shape == (4, 3, 4, 2)
    assert td["candidate_actions"].shape == (4, 3, 2)
    td0 = actor(TensorDict({"observation": torch.randn(OBS, generator=gen)}, []))
    assert td0["candidates"].shape == (3, 4, 2)
    no_first = make_actor(seed=1, observation_key="observation", candidates_key="c", candidate_actions_key=None)
    out = no_first(TensorDict({"observation": torch.randn(2, OBS, generator=gen)}, [2]))
    assert set(out.keys()) == {"observation", "c"}


def test_state_and_time_mlps_run_once_per_decision(gen):
    actor = make_actor(4, n_steps=50, seed=0)
    calls = {"state": 0, "time": 0, "rows": None}

    def count_state(mod, inp, out):
        calls["state"] += 1
        calls["rows"] = inp[0].shape[0]

    def count_time(mod, inp, out):
        calls["time"] += 1

    actor.denoiser.state_encoder.register_forward_hook(count_state)
    actor.denoiser.time_encoder.register_forward_hook(count_time)
    actor(agents_td([2], 2, gen))
    # One call on the 4 distinct states (not on the 20 candidate rows), one on the 50 timesteps.
    assert calls == {"state": 1, "time": 1, "rows": 4}


@pytest.mark.parametrize("method", ["ddpm", "ddim"])
def test_batched_equals_per_row(gen, method):
    actor = make_actor(4, method=method, eta=0.5).double()
    states = torch.randn(2, 3, OBS, generator=gen, dtype=torch.float64)
    k, n_noise = 5, 10  # 1 + (n_steps - 1) noise tensors for a stochastic sampler
    noise = torch.randn(n_noise, 2 * 3 * k, 4, 3, generator=gen, dtype=torch.float64)
    batched = actor.propose(states, noise=noise)
    assert batched.shape == (2, 3, k, 4, 3)
    nz = noise.view(n_noise, 2, 3, k, 4, 3)
    for i in range(2):
        for j in range(3):
            single = actor.propose(states[i, j], noise=nz[:, i, j])
            torch.testing.assert_close(single, batched[i, j], rtol=1e-9, atol=1e-10)
    # The conditioning really is used: other states give other candidates from the same noise.
    assert (batched[0, 0] - batched[1, 2]).abs().max() > 1e-4


def test_seeded_generator_reproducible(gen):
    td = agents_td([2], 2, gen)
    a, b = make_actor(seed=42), make_actor(seed=42)
    first = a(td.clone())["agents", "candidates"]
    torch.testing.assert_close(b(td.clone())["agents", "candidates"], first)
    second = a(td.clone())["agents", "candidates"]
    assert (second - first).abs().max() > 1e-3  # the stream advances between decisions
    a.manual_seed(42)
    torch.testing.assert_close(a(td.clone())["agents", "candidates"], first)
    other = make_actor(seed=43)(td.clone())["agents", "candidates"]
    assert (other - first).abs().max() > 1e-3


def test_stages_written(gen):
    actor = make_actor(4, n_steps=50, seed=0, return_stages=[0, 25, 49])
    td = actor(agents_td([3], 2, gen))
    st = td["agents", "diffusion_stages"]
    assert st["x"].shape == (3, 2, 5, 3, 4, 3) and st["x0"].shape == (3, 2, 5, 3, 4, 3)
    assert st["step"][0, 0].tolist() == [0, 25, 49]
    ts = DDPMSchedule().sampling_timesteps(50)
    assert st["timestep"][1, 1].tolist() == ts[[0, 25, 49]].tolist()
    torch.testing.assert_close(st["x"][..., -1, :, :], td["agents", "candidates"])
    assert ("agents", "diffusion_stages", "x") in actor.out_keys
    actor.return_stages = False
    assert actor.out_keys == [("agents", "candidates"), ("agents", "candidate_actions")]
    assert "diffusion_stages" not in actor(agents_td([3], 2, gen))["agents"].keys()
    actor.return_stages = True
    assert actor(agents_td([1], 2, gen))["agents", "diffusion_stages", "x"].shape == (1, 2, 5, 50, 4, 3)
    with pytest.raises(ValueError, match="return_stages"):
        actor.return_stages = [50]


def test_noise_scale_zero_collapses_ddim_candidates(gen):
    actor = make_actor(4, method="ddim", eta=0.0, seed=0, noise_scale=0.0)
    cand = actor(agents_td([2], 2, gen))["agents", "candidates"]
    torch.testing.assert_close(cand, cand[:, :, :1].expand_as(cand))
    actor.set_noise_scale(1.0)
    cand = actor(agents_td([2], 2, gen))["agents", "candidates"]
    assert (cand[:, :, 0] - cand[:, :, 1]).abs().max() > 1e-3
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="noise_scale"):
            actor.set_noise_scale(bad)


def test_noise_scale_schedule():
    s = NoiseScaleSchedule(1.0, 0.2, 100)
    assert s.value(0) == 1.0
    assert s.value(50) == pytest.approx(0.6)
    assert s.value(100) == pytest.approx(0.2)
    assert s.value(10_000) == pytest.approx(0.2)
    with pytest.raises(ValueError, match="decay_steps"):
        NoiseScaleSchedule(1.0, 0.1, 0)
    with pytest.raises(ValueError, match="start"):
        NoiseScaleSchedule(-1.0, 0.1, 10)
    with pytest.raises(ValueError, match="step"):
        s.value(-1)


def test_training_interface_and_float64(gen):
    actor = make_actor(4).double()
    assert isinstance(actor.schedule, DDPMSchedule)
    x0 = torch.rand(6, 4, 3, generator=gen, dtype=torch.float64) * 2 - 1
    t = torch.randint(0, 1000, (6,), generator=gen)
    noise = torch.randn(6, 4, 3, generator=gen, dtype=torch.float64)
    state = torch.randn(6, OBS, generator=gen, dtype=torch.float64)
    eps = actor.denoiser(actor.schedule.q_sample(x0, t, noise), t, state)
    assert eps.shape == (6, 4, 3) and eps.dtype == torch.float64
    ((eps - noise) ** 2).mean().backward()
    assert actor.denoiser.film.weight.grad is not None
    cand = actor(agents_td([2], 2, gen))["agents", "candidates"]
    assert cand.dtype == torch.float64


def test_bad_constructor_values():
    net = ConditionalUnet1D(3, 1, OBS, channels=(16, 32), embed_dim=32)
    with pytest.raises(ValueError, match="n_candidates"):
        DiffusionActor(net, n_candidates=0)
    with pytest.raises(ValueError, match="method"):
        DiffusionActor(net, method="euler")
    with pytest.raises(ValueError, match="n_steps"):
        DiffusionActor(net, n_steps=0)
    with pytest.raises(ValueError, match="eta"):
        DiffusionActor(net, method="ddim", eta=-1.0)
    with pytest.raises(ValueError, match="clip"):
        DiffusionActor(net, clip=0.0)
    for seed in (True, 1.5):
        with pytest.raises(ValueError, match=f"seed must be an integer, got {seed}"):
            DiffusionActor(net, seed=seed)
        with pytest.raises(ValueError, match=f"seed must be an integer, got {seed}"):
            DiffusionActor(net).manual_seed(seed)


def test_return_stages_given_as_an_iterator_or_array_records_every_call(gen):
    net = ConditionalUnet1D(3, 1, OBS, channels=(16, 32), embed_dim=32)
    for stages in (iter([3, 0]), np.array([0, 3])):
        actor = DiffusionActor(net, n_steps=4, seed=0, return_stages=stages)
        for _ in range(2):  # an iterator spent by the check used to record nothing from then on
            out = actor(agents_td([2], 2, gen))
            assert out["agents", "diffusion_stages", "step"][0, 0].tolist() == [0, 3]


def test_a_gaussian_prior_denoiser_brings_its_schedule_and_refuses_another():
    """c(t) is built from one schedule: the actor defaults to it (it used to make a fresh 1000-step
    one and fail with an IndexError at the first decision) and refuses another."""
    from oceandiv.modules.precondition import GaussianPriorDenoiser

    net = ConditionalUnet1D(3, 1, OBS, channels=(16, 32), embed_dim=32)
    den = GaussianPriorDenoiser(net, DDPMSchedule(200, 1e-4, 0.05))
    actor = DiffusionActor(den, n_steps=5, seed=0)
    assert actor.schedule.args == (200, 1e-4, 0.05)
    assert actor(agents_td([2], 2, torch.Generator().manual_seed(0)))["agents", "candidates"].shape[-3] == 5
    with pytest.raises(ValueError, match=r"Gaussian prior was built for the schedule \(200, 0.0001, 0.05\) .* the "
                                         r"actor was given \(1000, 0.0001, 0.02\)"):
        DiffusionActor(den, DDPMSchedule())


@pytest.mark.parametrize("precondition", [False, True])
def test_compiled_sampler_matches_eager_and_follows_parameter_updates(gen, precondition):
    import copy
    import pickle

    from torch._dynamo.utils import counters

    from oceandiv.modules.precondition import GaussianPriorDenoiser

    actor = make_actor(seed=0)
    if precondition:  # the default agent's denoiser wraps the U-Net
        actor = DiffusionActor(GaussianPriorDenoiser(actor.denoiser, actor.schedule, zero_init=False),
                               actor.schedule, n_steps=10, seed=0)
    compiled = DiffusionActor(actor.denoiser, actor.schedule, n_steps=10, seed=0, compile=True)
    # a row count of its own per case: a graph compiled for a shape serves every U-Net of that shape
    td = agents_td([2 + precondition], 2, gen)
    graphs = counters["stats"]["unique_graphs"]
    torch.testing.assert_close(compiled(td.clone())["agents", "candidates"],
                               actor(td.clone())["agents", "candidates"], atol=1e-5, rtol=1e-5)
    assert counters["stats"]["unique_graphs"] > graphs  # dynamo compiled a graph (no silent eager fallback)
    with torch.no_grad():  # a training step changes the weights in place: the compiled body must see it
        for p in actor.denoiser.parameters():
            p.mul_(1.5)
    actor.manual_seed(1), compiled.manual_seed(1)
    torch.testing.assert_close(compiled(td.clone())["agents", "candidates"],
                               actor(td.clone())["agents", "candidates"], atol=1e-5, rtol=1e-5)
    # the compiled body is a cache: copies and pickles leave it out (a worker process compiles its own)
    unet = actor.denoiser.net if precondition else actor.denoiser
    assert unet._compiled_bodies
    for clone in (copy.deepcopy(compiled), pickle.loads(pickle.dumps(compiled))):
        clone_unet = clone.denoiser.net if precondition else clone.denoiser
        assert clone_unet._compiled_bodies is None and clone.compiled_sampler
        torch.testing.assert_close(clone_unet.out.weight, unet.out.weight)
    with pytest.raises(ValueError, match="compile must be True or False, got 'yes'"):
        DiffusionActor(actor.denoiser, compile="yes")


def test_the_configured_method_is_the_sampler_that_runs(gen):
    """method reached only an attribute in the tests: a sampler that always ran DDPM passed them all."""
    ddim = make_actor(4, method="ddim", eta=0.0).double()
    ddpm = make_actor(4, method="ddpm").double()
    ddpm.load_state_dict(ddim.state_dict())
    states = torch.randn(3, OBS, generator=gen, dtype=torch.float64)
    x_T = torch.randn(1, 3 * 5, 4, 3, generator=gen, dtype=torch.float64)
    deterministic = ddim.propose(states, noise=x_T)  # deterministic DDIM draws the initial noise only
    with pytest.raises(ValueError, match=r"noise must have shape \(10, 15, 4, 3\)"):
        ddpm.propose(states, noise=x_T)  # ancestral sampling draws once more per step
    no_step_noise = ddpm.propose(states, noise=torch.cat([x_T, torch.zeros(9, 15, 4, 3, dtype=torch.float64)]))
    assert (deterministic - no_step_noise).abs().max() > 1e-3  # DDPM's posterior mean is another update


def test_candidates_stay_inside_the_actor_s_clip(gen):
    wide = make_actor(4, seed=0, noise_scale=3.0)  # wide initial noise: many samples end past 0.5
    narrow = make_actor(4, seed=0, clip=0.5, noise_scale=3.0)
    td = agents_td([8], 2, gen)
    assert wide(td.clone())["agents", "candidates"].abs().max() > 0.5
    cand = narrow(td.clone())["agents", "candidates"]
    assert cand.abs().max() <= 0.5 and (cand.abs() == 0.5).any()  # clipped at 0.5, not at 1
