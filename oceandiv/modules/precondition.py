"""Gaussian-prior skip for an epsilon-predicting denoiser: sensible proposals before any training.

The problem it solves. An epsilon model reconstructs the clean action as
``x0_hat = (x_t - sqrt(1 - abar_t) eps_hat) / sqrt(abar_t)``; at the first sampling steps
``sqrt(abar_t)`` is ~6e-3 (T = 1000, linear betas), so any O(0.1) error of an untrained network is
amplified ~150x and the clipped ``x0_hat`` lands on a corner of the action box. An untrained
diffusion actor therefore proposes only corners of ``[-1, 1]^A``; the replay buffer, seeded with its
proposals (Algorithm 1), then teaches the denoiser those corners, and the critic can only rank
corners (measured on Tracking-v0: no learning within 60 episodes; see BENCHMARKS.md / the README).

The fix keeps the paper's epsilon objective (eq. 4) and changes only the parameterisation::

    eps_theta(x_t, t, s) = c(t) x_t + F_theta(x_t, t, s),   c(t) = sqrt(1 - abar_t) / (abar_t sigma_a^2 + 1 - abar_t)

``c(t) x_t`` is the exact minimum-MSE noise predictor when actions are ``N(0, sigma_a^2 I)``
(``E[eps | x_t]`` for ``x_t = sqrt(abar) a + sqrt(1 - abar) eps``), the same idea as the skip
connection of Karras et al. 2022 ("Elucidating the Design Space of Diffusion-Based Generative
Models", §5, ``c_skip``). With ``F_theta``'s output layer zero-initialised, the untrained sampler
draws proposals from that Gaussian prior (std ``sigma_a``, default 0.5), and training learns only
the residual ``F_theta = eps - c(t) x_t``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import nn

from oceandiv.checks import is_real
from oceandiv.modules.schedule import DDPMSchedule
from oceandiv.modules.unet1d import ConditionalUnet1D

__all__ = ["GaussianPriorDenoiser"]


class GaussianPriorDenoiser(nn.Module):
    """``eps = c(t) x_t + net(x_t, t, s)`` (module docstring), with ``net``'s output layer zeroed.

    Args:
        net: the residual network (its ``out`` layer is zero-initialised unless ``zero_init=False``).
        schedule: the DDPM schedule whose ``alphas_cumprod`` defines ``c(t)``.
        prior_std: ``sigma_a``, std of the Gaussian action prior (> 0; actions live in [-1, 1]).

    Has the :class:`~oceandiv.modules.unet1d.ConditionalUnet1D` interface (``forward``,
    ``encode_state``, ``conditioned``, ``horizon``, ``action_dim``, ``state_dim``, ``embed_dim``),
    so the diffusion actor and loss take either.
    """

    def __init__(self, net: ConditionalUnet1D, schedule: DDPMSchedule, prior_std: float = 0.5,
                 zero_init: bool = True):
        super().__init__()
        if not (is_real(prior_std) and prior_std > 0):
            raise ValueError(f"prior_std must be a finite number > 0, got {prior_std!r}")
        self.net = net
        self.prior_std = float(prior_std)
        self.schedule_args = schedule.args  # the actor samples on this schedule (DiffusionActor checks it)
        abar = schedule.alphas_cumprod.detach().to(torch.float64).cpu()
        skip = (1.0 - abar).sqrt() / (abar * self.prior_std**2 + 1.0 - abar)
        self._skip_list = skip.tolist()  # Python floats for the sampler's per-step closure
        # on the schedule's device: training indexes it with timesteps drawn on the data's device
        self.register_buffer("skip", skip.to(device=schedule.alphas_cumprod.device, dtype=torch.get_default_dtype()),
                             persistent=False)
        if zero_init:
            with torch.no_grad():
                for p in net.out.parameters():
                    p.zero_()

    horizon = property(lambda self: self.net.horizon)
    action_dim = property(lambda self: self.net.action_dim)
    state_dim = property(lambda self: self.net.state_dim)
    embed_dim = property(lambda self: self.net.embed_dim)

    def encode_state(self, state: torch.Tensor) -> torch.Tensor:
        return self.net.encode_state(state)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, state: torch.Tensor | None = None, *,
                state_emb: torch.Tensor | None = None) -> torch.Tensor:
        """Noise prediction ``[N, H, A]`` for ``x_t [N, H, A]`` at 0-based steps ``t [N]`` (long)."""
        skip = self.skip.to(x_t.dtype)[t.expand(x_t.shape[0]) if t.dim() == 0 else t]
        return torch.addcmul(self.net(x_t, t, state, state_emb=state_emb), skip.view(-1, 1, 1), x_t)

    def conditioned(self, state_emb: torch.Tensor, timesteps: Sequence[int],
                    repeats: int = 1, compiled: bool = False) -> Callable[[torch.Tensor, int], torch.Tensor]:
        """The sampler's ``(x_t, t: int) -> eps`` for fixed states (see ``ConditionalUnet1D.conditioned``)."""
        residual = self.net.conditioned(state_emb, timesteps, repeats, compiled)
        skip = self._skip_list

        def denoise(x_t: torch.Tensor, t: int) -> torch.Tensor:
            return torch.add(residual(x_t, t), x_t, alpha=skip[t])

        return denoise
