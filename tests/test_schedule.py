"""DDPM schedule and samplers against closed forms (Ho et al. 2020; Song et al. 2021)."""

import math

import numpy as np
import pytest
import torch

from oceandiv.modules.schedule import DDPMSchedule

T = 1000


def abar_reference(n=T, b0=1e-4, b1=0.02):
    """Independent float64 abar_t = prod_{s<=t}(1 - beta_s) with a Python loop."""
    out, acc = [], 1.0
    for i in range(n):
        acc *= 1.0 - (b0 + (b1 - b0) * i / (n - 1))
        out.append(acc)
    return torch.tensor(out, dtype=torch.float64)


@pytest.fixture(scope="module")
def sched():
    return DDPMSchedule()


def test_betas_linear_endpoints(sched):
    b = sched.betas
    assert b.shape == (T,)
    assert b[0].item() == pytest.approx(1e-4, rel=1e-12)
    assert b[-1].item() == pytest.approx(0.02, rel=1e-12)
    step = (0.02 - 1e-4) / (T - 1)
    torch.testing.assert_close(b.diff(), torch.full((T - 1,), step, dtype=torch.float64), rtol=0, atol=1e-12)
    torch.testing.assert_close(sched.alphas, 1.0 - b)


def test_alphas_cumprod_independent(sched):
    ref = abar_reference()
    torch.testing.assert_close(sched.alphas_cumprod, ref, rtol=1e-10, atol=0)
    torch.testing.assert_close(sched.alphas_cumprod_prev[1:], ref[:-1], rtol=1e-10, atol=0)
    assert sched.alphas_cumprod_prev[0].item() == 1.0
    # abar_T is tiny: x_T is close to N(0, I).
    assert 1e-5 < sched.alphas_cumprod[-1].item() < 1e-4


def test_posterior_closed_forms(sched):
    ab = abar_reference()
    ab_prev = torch.cat([torch.ones(1, dtype=torch.float64), ab[:-1]])
    beta = torch.tensor([1e-4 + (0.02 - 1e-4) * i / (T - 1) for i in range(T)], dtype=torch.float64)
    torch.testing.assert_close(sched.posterior_variance, beta * (1 - ab_prev) / (1 - ab), rtol=1e-9, atol=1e-15)
    assert sched.posterior_variance[0].item() == 0.0
    torch.testing.assert_close(sched.posterior_mean_coef1, beta * ab_prev.sqrt() / (1 - ab), rtol=1e-9, atol=0)
    coef2 = (1 - ab_prev) * (1 - beta).sqrt() / (1 - ab)
    torch.testing.assert_close(sched.posterior_mean_coef2, coef2, rtol=1e-9, atol=0)


def test_buffers_float64_and_q_sample_follows_input_dtype(gen):
    s = DDPMSchedule()
    assert s.alphas_cumprod.dtype == torch.float64
    x0 = torch.rand(5, 2, 3, generator=gen)
    out = s.q_sample(x0, torch.tensor([0, 1, 2, 500, 999]), torch.randn(5, 2, 3, generator=gen))
    assert out.dtype == torch.float32
    # the coefficients are taken in float64 before the cast: 1 - abar_0 ~ 1e-4 kept its digits
    noise_only = s.q_sample(torch.zeros(1, 1, 1), torch.tensor([0]), torch.ones(1, 1, 1))
    torch.testing.assert_close(noise_only.double(), (1.0 - s.alphas_cumprod[0]).sqrt().view(1, 1, 1), rtol=1e-7, atol=0)
    fn = perfect_predictor(torch.zeros(3, 1, 1, dtype=torch.float64))
    assert s.sample(lambda x, t: fn(x, t).float(), (3, 1, 1), 10, "ddim", generator=gen).dtype == torch.float32


def test_q_sample_exact_and_statistics(sched, gen):
    ab = abar_reference()
    x0 = torch.tensor([[0.5, -0.25, 1.0]], dtype=torch.float64).expand(4, 3).reshape(4, 1, 3)
    t = torch.tensor([0, 10, 500, 999])
    noise = torch.randn(4, 1, 3, generator=gen, dtype=torch.float64)
    got = sched.q_sample(x0, t, noise)
    want = ab[t].sqrt().view(4, 1, 1) * x0 + (1 - ab[t]).sqrt().view(4, 1, 1) * noise
    torch.testing.assert_close(got, want)
    # Statistics of many draws at t = 300: mean sqrt(abar) x0, std sqrt(1 - abar).
    n = 40000
    x0 = torch.full((n, 1, 1), 0.8, dtype=torch.float64)
    tt = torch.full((n,), 300)
    xs = sched.q_sample(x0, tt, torch.randn(n, 1, 1, generator=gen, dtype=torch.float64))
    assert xs.mean().item() == pytest.approx(0.8 * math.sqrt(ab[300].item()), abs=0.02)
    assert xs.std().item() == pytest.approx(math.sqrt(1 - ab[300].item()), abs=0.02)
    with pytest.raises(ValueError, match="q_sample"):
        sched.q_sample(x0, tt[:3], xs)


def test_sampling_timesteps(sched):
    ts = sched.sampling_timesteps(50)
    assert ts.dtype == torch.long and ts.shape == (50,)
    assert ts[0].item() == T - 1 and ts[-1].item() == 0
    assert bool((ts.diff() < 0).all())
    # Evenly spaced: gaps are 20 or 21 (999 / 49 = 20.39).
    assert set(ts.diff().neg().tolist()) <= {20, 21}
    assert sched.sampling_timesteps(T).tolist() == list(range(T - 1, -1, -1))
    assert sched.sampling_timesteps(1).tolist() == [T - 1]
    assert sched.sampling_timesteps(10).tolist() == [999, 888, 777, 666, 555, 444, 333, 222, 111, 0]
    for bad in (0, T + 1, 2.5):
        with pytest.raises(ValueError, match="n_steps"):
            sched.sampling_timesteps(bad)


def test_full_ddpm_coefficients_are_the_posterior(sched):
    """With n_steps = T the strided DDPM step is Ho et al.'s posterior (eqs. 6-7)."""
    ab = abar_reference()
    ab_prev = torch.cat([torch.ones(1, dtype=torch.float64), ab[:-1]])
    beta = 1 - ab / ab_prev
    c = sched.step_coefficients(T, "ddpm")
    t = c["timesteps"].long()
    assert t.tolist() == list(range(T - 1, -1, -1))
    torch.testing.assert_close(c["coef_x0"], (beta * ab_prev.sqrt() / (1 - ab))[t], rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(c["coef_xt"], ((1 - ab_prev) * (1 - beta).sqrt() / (1 - ab))[t], rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(c["sigma"] ** 2, (beta * (1 - ab_prev) / (1 - ab))[t], rtol=1e-9, atol=1e-15)
    torch.testing.assert_close(c["c_x"], 1 / ab[t].sqrt())
    torch.testing.assert_close(c["c_eps"], ((1 - ab) / ab).sqrt()[t])


def test_ddim_deterministic_coefficients(sched):
    """DDIM eta=0 (Song et al. 2021, eq. 12): x_s = sqrt(ab_s) x0 + sqrt(1-ab_s) eps, eps from (x_t, x0)."""
    ab = abar_reference()
    c = sched.step_coefficients(10, "ddim", eta=0.0)
    assert torch.all(c["sigma"] == 0)
    ts = [999, 888, 777, 666, 555, 444, 333, 222, 111, 0]
    for i, t in enumerate(ts):
        a_t = ab[t].item()
        a_s = ab[ts[i + 1]].item() if i + 1 < len(ts) else 1.0
        # eps = (x_t - sqrt(a_t) x0) / sqrt(1 - a_t) => coefficient of x_t is sqrt(1-a_s)/sqrt(1-a_t).
        assert c["coef_xt"][i].item() == pytest.approx(math.sqrt(1 - a_s) / math.sqrt(1 - a_t), rel=1e-12)
        assert c["coef_x0"][i].item() == pytest.approx(
            math.sqrt(a_s) - math.sqrt(1 - a_s) * math.sqrt(a_t) / math.sqrt(1 - a_t), rel=1e-9, abs=1e-15
        )
    with pytest.raises(ValueError, match="eta"):
        sched.step_coefficients(10, "ddim", eta=-0.1)
    with pytest.raises(ValueError, match="eta must be in"):
        sched.step_coefficients(10, "ddim", eta=1.5)
    with pytest.raises(ValueError, match="method"):
        sched.step_coefficients(10, "euler")


def perfect_predictor(a_star):
    ab = abar_reference()

    def eps_hat(x, t):
        return (x - ab[t].sqrt() * a_star) / (1 - ab[t]).sqrt()

    return eps_hat


@pytest.mark.parametrize("method", ["ddpm", "ddim"])
@pytest.mark.parametrize("n_steps", [50, 10])
def test_perfect_predictor_recovers_target(sched, gen, method, n_steps):
    a_star = torch.tensor([[-0.7, 0.1, 0.95]], dtype=torch.float64).repeat(16, 1).view(16, 1, 3)
    x = sched.sample(perfect_predictor(a_star), (16, 1, 3), n_steps, method, generator=gen, dtype=torch.float64)
    assert x.dtype == torch.float64
    torch.testing.assert_close(x, a_star, rtol=0, atol=1e-9)


def test_ddim_stages_follow_closed_form(sched, gen):
    """With a perfect predictor the DDIM eta=0 path is x_s = sqrt(ab_s) a* + sqrt(1-ab_s) e, e fixed."""
    ab = abar_reference()
    a_star = torch.tensor([0.3, -0.9], dtype=torch.float64).view(1, 1, 2).expand(5, 4, 2)
    z = torch.randn(1, 5, 4, 2, generator=gen, dtype=torch.float64)
    x, st = sched.sample(perfect_predictor(a_star), (5, 4, 2), 10, "ddim", return_stages=True, noise=z)
    ts = [999, 888, 777, 666, 555, 444, 333, 222, 111, 0]
    e = (z[0] - ab[999].sqrt() * a_star) / (1 - ab[999]).sqrt()
    assert st["step"].tolist() == list(range(10)) and st["timestep"].tolist() == ts
    for i in range(10):
        a_s = ab[ts[i + 1]] if i + 1 < 10 else torch.tensor(1.0, dtype=torch.float64)
        torch.testing.assert_close(st["x"][i], a_s.sqrt() * a_star + (1 - a_s).sqrt() * e)
        torch.testing.assert_close(st["x0"][i], a_star)
    torch.testing.assert_close(st["x"][-1], x)


def test_ddpm_stage_marginals(sched, gen):
    """Ancestral steps with a perfect predictor keep x_s ~ N(sqrt(ab_s) a*, 1 - ab_s)."""
    ab = abar_reference()
    n = 20000
    a_star = torch.full((n, 1, 1), 0.6, dtype=torch.float64)
    stages = [0, 12, 25, 40, 48]
    _, st = sched.sample(
        perfect_predictor(a_star), (n, 1, 1), 50, "ddpm", generator=gen, return_stages=stages, dtype=torch.float64
    )
    ts = sched.sampling_timesteps(50).tolist()
    for j, i in enumerate(stages):
        a_s = ab[ts[i + 1]].item()
        xs = st["x"][j]
        # 5 standard errors of the sample mean and variance (the late stages' variance is ~1e-4)
        assert xs.mean().item() == pytest.approx(0.6 * math.sqrt(a_s), abs=5 * math.sqrt((1 - a_s) / n))
        assert xs.var().item() == pytest.approx(1 - a_s, rel=5 * math.sqrt(2 / n))


def test_noise_scale_multiplies_noise(sched, gen):
    seen = []

    def record(x, t):
        seen.append(x.clone())
        return torch.zeros_like(x)

    z = torch.randn(50, 3, 1, 2, generator=gen, dtype=torch.float64)
    sched.sample(record, (3, 1, 2), 50, "ddpm", noise=z, noise_scale=0.3, clip=None)
    torch.testing.assert_close(seen[0], 0.3 * z[0])
    # Second input: coef_x0 x0_hat + coef_xt x_T + sigma_0 * 0.3 z_1, with x0_hat = c_x x_T (eps = 0).
    c = sched.step_coefficients(50, "ddpm")
    x_t = 0.3 * z[0]
    want = (c["coef_x0"][0] * c["c_x"][0] + c["coef_xt"][0]) * x_t + c["sigma"][0] * 0.3 * z[1]
    torch.testing.assert_close(seen[1], want)
    with pytest.raises(ValueError, match="noise must have shape"):
        sched.sample(record, (3, 1, 2), 10, "ddim", noise=z)
    with pytest.raises(ValueError, match="noise_scale"):
        sched.sample(record, (3, 1, 2), 10, "ddim", noise_scale=-1.0)


def test_clipping_of_x0(sched, gen):
    def far(x, t):  # implies x0_hat = 5 at every step
        return perfect_predictor(torch.full_like(x, 5.0))(x, t)

    x = sched.sample(far, (8, 2, 3), 10, "ddim", generator=gen, dtype=torch.float64)
    assert torch.all(x == 1.0)
    x = sched.sample(far, (8, 2, 3), 10, "ddim", generator=gen, dtype=torch.float64, clip=2.0)
    assert torch.all(x == 2.0)
    x = sched.sample(far, (8, 2, 3), 10, "ddim", generator=gen, dtype=torch.float64, clip=None)
    torch.testing.assert_close(x, torch.full_like(x, 5.0))


def test_generator_reproducible_and_stage_validation(sched):
    fn = perfect_predictor(torch.zeros(4, 1, 1, dtype=torch.float64))
    outs = []
    for seed in (7, 7, 8):
        g = torch.Generator().manual_seed(seed)
        outs.append(sched.sample(fn, (4, 1, 1), 10, "ddpm", generator=g, return_stages=[0], dtype=torch.float64)[1]["x"])
    torch.testing.assert_close(outs[0], outs[1])
    assert not torch.allclose(outs[0], outs[2])
    with pytest.raises(ValueError, match="return_stages"):
        sched.sample(fn, (4, 1, 1), 10, "ddim", return_stages=[10])
    x = sched.sample(fn, (4, 1, 1), 10, "ddim", return_stages=[])
    assert isinstance(x, torch.Tensor)


def test_bad_constructor_values():
    with pytest.raises(ValueError, match="num_train_steps"):
        DDPMSchedule(0)
    with pytest.raises(ValueError, match="beta"):
        DDPMSchedule(beta_start=0.03, beta_end=0.02)
    # 0.4^1000 underflows: the sampler would divide by sqrt(0) (a bare ZeroDivisionError before)
    with pytest.raises(ValueError, match=r"abar_T = 0 \(num_train_steps=1000, beta_start=0.6, beta_end=0.6\) is below"):
        DDPMSchedule(1000, 0.6, 0.6)
    assert DDPMSchedule(1000, 1e-4, 0.05).args == (1000, 1e-4, 0.05)  # abar_T ~ 1e-11 is usable
    fn = perfect_predictor(torch.zeros(4, 1, 1, dtype=torch.float64))
    for good in ((0, 9), range(0, 10, 9), np.array([0, 9]), torch.tensor([0, 9]), iter([9, 0])):
        assert DDPMSchedule().stage_indices(good, 10) == {0, 9}
    for bad in (0, 49, "0", [0.5], [True], torch.tensor([True, False]), np.array([True])):  # an int used to fail with "int object is not iterable"
        with pytest.raises(ValueError, match=r"return_stages must be True, False or a sequence of step indices"):
            DDPMSchedule().sample(fn, (4, 1, 1), 10, "ddim", return_stages=bad)


def test_dtype_casts_leave_the_buffers_float64():
    """`.half()` / `.to(bfloat16)` on an actor used to cast the schedule: abar_0 = 0.9999 rounds to 1
    in half precision, and q_sample added no noise at t = 0."""
    ref = DDPMSchedule()
    for cast in (lambda m: m.half(), lambda m: m.to(torch.bfloat16), lambda m: m.float()):
        s = cast(DDPMSchedule())
        for name, buf in s.named_buffers():
            assert buf.dtype == torch.float64 and torch.equal(buf, getattr(ref, name)), name
    x0 = torch.zeros(3, 1, 2, dtype=torch.float16)
    noisy = DDPMSchedule().half().q_sample(x0, torch.zeros(3, dtype=torch.long), torch.ones_like(x0))
    assert (noisy > 0).all()


F64 = torch.float64


def test_ddim_with_partial_eta_follows_song_et_al_eq_12(sched, gen):
    """0 < eta < 1: sigma = eta x the DDPM posterior std (Song et al. 2021, eq. 16), the direction
    to x_t keeps sqrt(1 - abar_s - sigma^2) (eq. 12), and the sampler uses those coefficients."""
    ab = abar_reference()
    ts = [999, 888, 777, 666, 555, 444, 333, 222, 111, 0]
    half = sched.step_coefficients(10, "ddim", eta=0.5)
    ddpm = sched.step_coefficients(10, "ddpm")
    torch.testing.assert_close(half["sigma"], 0.5 * ddpm["sigma"], rtol=1e-12, atol=0)
    for i, t in enumerate(ts):
        a_t, a_s = ab[t], (ab[ts[i + 1]] if i + 1 < len(ts) else torch.tensor(1.0, dtype=F64))
        sig = 0.5 * ((1 - a_s) / (1 - a_t) * (1 - a_t / a_s)).sqrt()
        direction = (1 - a_s - sig**2).clamp_min(0).sqrt()
        torch.testing.assert_close(half["sigma"][i], sig, rtol=1e-9, atol=1e-15)
        torch.testing.assert_close(half["coef_xt"][i], direction / (1 - a_t).sqrt(), rtol=1e-9, atol=1e-15)
        torch.testing.assert_close(half["coef_x0"][i], a_s.sqrt() - direction * (a_t / (1 - a_t)).sqrt(),
                                   rtol=1e-9, atol=1e-12)
    # one step from a fixed x_T with a zero predictor: x0_hat = c_x x_T, then the eq. 12 update
    z = torch.randn(10, 3, 1, 2, generator=gen, dtype=F64)  # x_T, then the ancestral noise of 9 steps
    x = sched.sample(lambda x, t: torch.zeros_like(x), (3, 1, 2), 1, "ddim", eta=0.5, noise=z[:1], clip=None)
    c = sched.step_coefficients(1, "ddim", eta=0.5)
    x0 = c["c_x"][0] * z[0]
    torch.testing.assert_close(x, c["coef_x0"][0] * x0 + c["coef_xt"][0] * z[0])  # the last step adds no noise
    y = sched.sample(lambda x, t: torch.zeros_like(x), (3, 1, 2), 10, "ddim", eta=0.5, noise=z, clip=None)
    y0 = sched.sample(lambda x, t: torch.zeros_like(x), (3, 1, 2), 10, "ddim", eta=0.0, noise=z[:1], clip=None)
    assert not torch.allclose(y, y0)  # eta reaches the sampler


def test_loading_another_schedules_state_is_refused():
    """The sampler's coefficients come from the constructor: loading another schedule's buffers would
    train (q_sample) on one schedule and sample on another."""
    ours = DDPMSchedule(100, 1e-3, 0.2)
    with pytest.raises(ValueError, match=r"diffusion schedule: the loaded state \(100 steps, betas 0.0001 to 0.02\) "
                                         r"is not this schedule's \(100 steps, betas 0.001 to 0.2\)"):
        ours.load_state_dict(DDPMSchedule(100, 1e-4, 0.02).state_dict())
    with pytest.raises(ValueError, match=r"the loaded state \(50 steps"):
        ours.load_state_dict(DDPMSchedule(50, 1e-3, 0.2).state_dict())
    ours.load_state_dict(DDPMSchedule(100, 1e-3, 0.2).float().state_dict())  # its own, in float32: fine
    assert DDPMSchedule(10, 0.01, 0.01).betas.unique().numel() == 1  # constant betas, as the agent config allows
