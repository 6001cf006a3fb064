"""Gaussian-prior skip of the denoiser: the closed form, the interface, untrained proposals."""

import pytest
import torch

from oceandiv.modules.diffusion_actor import DiffusionActor
from oceandiv.modules.precondition import GaussianPriorDenoiser
from oceandiv.modules.schedule import DDPMSchedule
from oceandiv.modules.unet1d import ConditionalUnet1D


def net(state_dim=6, horizon=1):
    torch.manual_seed(0)
    return ConditionalUnet1D(3, horizon, state_dim, channels=(16, 32), embed_dim=32)


def test_skip_is_the_least_squares_noise_predictor_under_a_gaussian_prior():
    """For a ~ N(0, s^2), regress eps on x_t = sqrt(abar) a + sqrt(1 - abar) eps: the slope is c(t)."""
    sched = DDPMSchedule()
    den = GaussianPriorDenoiser(net(), sched, prior_std=0.5)
    gen = torch.Generator().manual_seed(1)
    for t in (0, 300, 999):
        a = 0.5 * torch.randn(200_000, dtype=torch.float64, generator=gen)
        eps = torch.randn(200_000, dtype=torch.float64, generator=gen)
        abar = sched.alphas_cumprod[t].double()
        x_t = abar.sqrt() * a + (1 - abar).sqrt() * eps
        slope = (x_t * eps).sum() / (x_t * x_t).sum()
        stderr = (1.0 / (x_t * x_t).sum()).sqrt().item()  # residual variance <= 1
        assert abs(slope.item() - den.skip[t].item()) < 4 * stderr


def test_untrained_network_predicts_the_skip_only():
    sched = DDPMSchedule()
    den = GaussianPriorDenoiser(net(), sched)
    x = torch.randn(4, 1, 3)
    t = torch.tensor([0, 10, 500, 999])
    expected = den.skip[t].view(-1, 1, 1) * x
    torch.testing.assert_close(den(x, t, torch.randn(4, 6)), expected)


@pytest.mark.parametrize("horizon", [1, 4])
def test_conditioned_path_matches_forward(horizon):
    sched = DDPMSchedule()
    den = GaussianPriorDenoiser(net(horizon=horizon), sched, zero_init=False)
    state = torch.randn(3, 6)
    x = torch.randn(6, horizon, 3)
    fn = den.conditioned(den.encode_state(state), [999, 500], repeats=2)
    t = torch.full((6,), 500)
    torch.testing.assert_close(fn(x, 500), den(x, t, state.repeat_interleave(2, 0)), rtol=1e-5, atol=1e-5)


def test_untrained_proposals_spread_inside_the_box_not_on_corners():
    sched = DDPMSchedule()
    state = torch.randn(200, 6)
    plain = DiffusionActor(net(), sched, n_candidates=5, n_steps=50, seed=0).propose(state)
    pre = DiffusionActor(GaussianPriorDenoiser(net(), sched, prior_std=0.5), sched, n_candidates=5,
                         n_steps=50, seed=0).propose(state)
    at_bound = lambda c: (c.abs() > 0.99).float().mean().item()  # noqa: E731
    assert at_bound(plain) > 0.15  # the failure this module fixes (measured ~0.3)
    assert at_bound(pre) < 0.05  # N(0, 0.5^2): 4.6 % beyond +-1, clipped
    assert 0.35 < pre.std().item() < 0.6


def test_bad_prior_std():
    with pytest.raises(ValueError, match="prior_std"):
        GaussianPriorDenoiser(net(), DDPMSchedule(), prior_std=0.0)
