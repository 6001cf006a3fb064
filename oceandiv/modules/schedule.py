"""DDPM noise schedule and the strided DDPM / DDIM samplers (epsilon prediction).

Forward process (Ho, Jain & Abbeel 2020, "Denoising Diffusion Probabilistic Models", NeurIPS, eqs. 2-4):
``q(x_t | x_0) = N(sqrt(abar_t) x_0, (1 - abar_t) I)`` with ``abar_t = prod_{s<=t} (1 - beta_s)`` and a
linear ``beta`` from 1e-4 to 0.02 over ``T = 1000`` steps (the paper, §II-A, eq. 1). Posterior
``q(x_{t-1} | x_t, x_0)`` has mean ``coef1 x_0 + coef2 x_t`` and variance
``beta_tilde_t = beta_t (1 - abar_{t-1}) / (1 - abar_t)`` (Ho et al. 2020, eqs. 6-7).

Sampling visits a strided, descending subset ``tau_0 > tau_1 > ... > tau_{n-1}`` of ``0..T-1``. Both
samplers are the generalised step of Song, Meng & Ermon 2021 ("Denoising Diffusion Implicit Models",
ICLR, eq. 12) from ``t = tau_i`` to ``s = tau_{i+1}`` (``abar_s = 1`` after the last step)::

    x0_hat = clip((x_t - sqrt(1 - abar_t) eps_hat) / sqrt(abar_t))
    sigma  = eta sqrt((1 - abar_s) / (1 - abar_t)) sqrt(1 - abar_t / abar_s)
    x_s    = sqrt(abar_s) x0_hat + sqrt(1 - abar_s - sigma^2) eps' + sigma z

``eps'`` is re-derived from the clipped ``x0_hat`` (``(x_t - sqrt(abar_t) x0_hat) / sqrt(1 - abar_t)``), so
the step is ``x_s = p x0_hat + q x_t + sigma z`` with two scalars per step; it is DDIM eq. 12 exactly
when no clipping happens. ``method="ddpm"`` is ``eta = 1``: the ancestral step whose mean and variance
are the DDPM posterior for the effective ``beta = 1 - abar_t / abar_s`` between strided steps (with
``n_steps = T`` it is Ho et al.'s sampler, variance ``beta_tilde``). ``method="ddim"`` takes ``eta``
(0 = deterministic).

Every scalar coefficient is computed once per ``(n_steps, method, eta)`` in float64 Python floats, so
one denoising step costs about seven tensor ops on top of the denoiser, in any dtype or device.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Sequence

import torch
from torch import nn


__all__ = ["DDPMSchedule", "SAMPLING_METHODS", "ABAR_FLOOR"]

SAMPLING_METHODS = ("ddpm", "ddim")

#: Smallest abar_T a schedule may reach: the first step's x0_hat = (x_T - sqrt(1 - abar_T) eps_hat) /
#: sqrt(abar_T) magnifies float32's relative 1e-7 by 1 / sqrt(abar_T), which must stay below 1e7.
ABAR_FLOOR = 1e-14

DenoiserFn = Callable[[torch.Tensor, int], torch.Tensor]


class DDPMSchedule(nn.Module):
    """Linear-beta DDPM schedule with q-sampling and strided DDPM / DDIM samplers.

    Buffers (float64: ``1 - abar_t`` is ~1e-4 near ``t = 0`` and loses digits in float32; consumers cast
    to their own dtype), each of length ``num_train_steps``:
    ``betas``, ``alphas``, ``alphas_cumprod`` (abar_t), ``alphas_cumprod_prev`` (abar_{t-1}, with
    abar_{-1} = 1), ``posterior_variance`` (beta_tilde_t), ``posterior_mean_coef1`` (multiplies x_0)
    and ``posterior_mean_coef2`` (multiplies x_t). All are computed in float64 first (Ho et al.
    2020, eqs. 4, 6, 7). Timesteps are 0-based: index ``t`` holds ``beta_{t+1}`` of the paper.
    """

    def __init__(self, num_train_steps: int = 1000, beta_start: float = 1e-4, beta_end: float = 0.02):
        super().__init__()
        if int(num_train_steps) != num_train_steps or num_train_steps < 1:
            raise ValueError(f"num_train_steps must be an integer >= 1, got {num_train_steps!r}")
        if not 0.0 < beta_start <= beta_end < 1.0:
            raise ValueError(
                f"betas must satisfy 0 < beta_start <= beta_end < 1, got beta_start={beta_start}, "
                f"beta_end={beta_end}"
            )
        self.num_train_steps = int(num_train_steps)
        self.beta_start, self.beta_end = float(beta_start), float(beta_end)
        betas = torch.linspace(beta_start, beta_end, self.num_train_steps, dtype=torch.float64)
        alphas = 1.0 - betas
        abar = torch.cumprod(alphas, 0)
        if not float(abar[-1]) >= ABAR_FLOOR:
            raise ValueError(
                f"the schedule's abar_T = {float(abar[-1]):.3g} (num_train_steps={self.num_train_steps}, "
                f"beta_start={beta_start}, beta_end={beta_end}) is below {ABAR_FLOOR:g}: the first denoising "
                "step divides by sqrt(abar_T), which leaves nothing of a float32 prediction; use fewer steps "
                "or smaller betas")
        abar_prev = torch.cat([abar.new_ones(1), abar[:-1]])
        buffers = {
            "betas": betas,
            "alphas": alphas,
            "alphas_cumprod": abar,
            "alphas_cumprod_prev": abar_prev,
            "posterior_variance": betas * (1.0 - abar_prev) / (1.0 - abar),
            "posterior_mean_coef1": betas * abar_prev.sqrt() / (1.0 - abar),
            "posterior_mean_coef2": (1.0 - abar_prev) * alphas.sqrt() / (1.0 - abar),
        }
        for name, value in buffers.items():
            self.register_buffer(name, value)
        self._host64 = {name: value.clone() for name, value in buffers.items()}  # see _apply
        # Float64 host copy: sampler coefficients must not depend on the buffers' dtype or device.
        self._abar64: list[float] = abar.tolist()
        self._coef_cache: dict[tuple, tuple[list[float], ...]] = {}

    @property
    def args(self) -> tuple[int, float, float]:
        """``(num_train_steps, beta_start, beta_end)``: what builds this schedule again."""
        return self.num_train_steps, self.beta_start, self.beta_end

    def _apply(self, fn, recurse=True):
        # The buffers follow the module's device but stay float64: `.half()`, `.float()` or
        # `.to(torch.bfloat16)` on an actor would otherwise round abar_t ~ 0.9999 to 1 (no noise at t = 0).
        super()._apply(fn, recurse)
        for name, buf in self._buffers.items():
            if buf is not None and buf.dtype != torch.float64:
                self._buffers[name] = self._host64[name].to(buf.device)
        return self

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # The sampler's coefficients come from the constructor's betas (a float64 host copy), so a
        # state of another schedule would train on one schedule and sample on another: refused.
        betas = state_dict.get(prefix + "betas")
        mine = self.betas.detach().double().cpu()
        if betas is not None and (betas.shape != mine.shape or not torch.allclose(
                betas.detach().double().cpu(), mine, rtol=1e-5, atol=1e-10)):
            def span(b):
                return f"{b.numel()} steps, betas {float(b[0]):.6g} to {float(b[-1]):.6g}"
            raise ValueError(f"diffusion schedule: the loaded state ({span(betas)}) is not this schedule's "
                             f"({span(mine)}); build it with the checkpoint's agent.diffusion.train_steps, "
                             "beta_start and beta_end")
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Draw ``x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) noise`` (Ho et al. 2020, eq. 4).

        ``x0`` and ``noise`` are ``[N, ...]``; ``t`` is a long tensor ``[N]`` of 0-based timesteps.
        """
        if t.shape != x0.shape[:1] or noise.shape != x0.shape:
            raise ValueError(
                f"q_sample expects t [N] and noise shaped like x0 [N, ...], got x0 {tuple(x0.shape)}, "
                f"t {tuple(t.shape)}, noise {tuple(noise.shape)}"
            )
        abar = self.alphas_cumprod[t].view(-1, *([1] * (x0.dim() - 1)))  # float64: 1 - abar keeps its digits
        return abar.sqrt().to(x0.dtype) * x0 + (1.0 - abar).sqrt().to(x0.dtype) * noise

    def sampling_timesteps(self, n_steps: int) -> torch.Tensor:
        """``n_steps`` distinct timesteps, evenly spaced and descending from ``T - 1`` to ``0``.

        Returns a long tensor on the buffers' device. ``n_steps = 1`` gives ``[T - 1]``.
        """
        return torch.tensor(self.timestep_list(n_steps), dtype=torch.long, device=self.betas.device)

    def timestep_list(self, n_steps: int) -> list[int]:
        """``sampling_timesteps`` as Python ints (no device round trip)."""
        if int(n_steps) != n_steps or not 1 <= n_steps <= self.num_train_steps:
            raise ValueError(f"n_steps must be an integer in [1, {self.num_train_steps}], got {n_steps!r}")
        n = int(n_steps)
        if n == 1:
            return [self.num_train_steps - 1]
        span = self.num_train_steps - 1
        # Spacing span/(n-1) >= 1, so rounding keeps the steps distinct.
        return [round(span * (n - 1 - i) / (n - 1)) for i in range(n)]

    def step_coefficients(self, n_steps: int, method: str = "ddpm", eta: float = 0.0) -> dict[str, torch.Tensor]:
        """Per-step scalars of the sampler as float64 tensors ``[n_steps]`` (see the module docstring).

        Keys: ``timesteps``, ``c_x`` and ``c_eps`` (``x0_hat = c_x x_t - c_eps eps_hat``), ``coef_x0``
        and ``coef_xt`` (``x_s = coef_x0 x0_hat + coef_xt x_t + sigma z``) and ``sigma``.
        """
        coefs = self._coefficients(n_steps, method, eta)
        names = ("timesteps", "c_x", "c_eps", "coef_x0", "coef_xt", "sigma")
        return {k: torch.tensor(v, dtype=torch.float64) for k, v in zip(names, coefs)}

    def noise_draws(self, n_steps: int, method: str, eta: float = 0.0) -> int:
        """How many standard-normal draws per sample the sampler takes: ``x_T`` plus one per step
        after the first when it is stochastic (the leading size of :meth:`sample`'s ``noise``)."""
        ts, *_, sigma = self._coefficients(n_steps, method, eta)
        return 1 + (len(ts) - 1 if sigma[0] > 0.0 else 0)

    def _coefficients(self, n_steps: int, method: str, eta: float) -> tuple[list, ...]:
        if method not in SAMPLING_METHODS:
            raise ValueError(f"method must be one of {SAMPLING_METHODS}, got {method!r}")
        if method == "ddpm":
            eta = 1.0
        elif not 0.0 <= eta <= 1.0:
            # above 1, sigma^2 can exceed 1 - abar_s and the step no longer has the forward marginals
            raise ValueError(f"eta must be in [0, 1], got {eta!r}")
        key = (int(n_steps), method, float(eta))
        if key not in self._coef_cache:
            ts = self.timestep_list(n_steps)
            c_x, c_eps, coef_x0, coef_xt, sigma = [], [], [], [], []
            for i, t in enumerate(ts):
                a_t = self._abar64[t]
                a_s = self._abar64[ts[i + 1]] if i + 1 < len(ts) else 1.0
                sig = eta * math.sqrt((1.0 - a_s) / (1.0 - a_t) * (1.0 - a_t / a_s))
                direction = math.sqrt(max(1.0 - a_s - sig * sig, 0.0))
                c_x.append(1.0 / math.sqrt(a_t))
                c_eps.append(math.sqrt(1.0 - a_t) / math.sqrt(a_t))
                coef_xt.append(direction / math.sqrt(1.0 - a_t))
                coef_x0.append(math.sqrt(a_s) - direction * math.sqrt(a_t) / math.sqrt(1.0 - a_t))
                sigma.append(sig)
            self._coef_cache[key] = (ts, c_x, c_eps, coef_x0, coef_xt, sigma)
        return self._coef_cache[key]

    def sample(
        self,
        denoiser_fn: DenoiserFn,
        shape: Sequence[int],
        n_steps: int = 50,
        method: str = "ddpm",
        generator: torch.Generator | None = None,
        return_stages: bool | Sequence[int] = False,
        noise_scale: float = 1.0,
        *,
        eta: float = 0.0,
        clip: float | None = 1.0,
        noise: torch.Tensor | None = None,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
    ):
        """Denoise ``x_T ~ N(0, noise_scale^2 I)`` of ``shape`` in ``n_steps`` strided steps.

        Args:
            denoiser_fn: ``(x_t [*shape], t: int) -> eps_hat [*shape]``; ``t`` is the 0-based timestep
                as a Python int so a denoiser can look up precomputed per-timestep tensors.
            shape: sample shape, e.g. ``[N, H, A]``.
            n_steps: number of denoising steps (``1..T``), the timesteps of ``sampling_timesteps``.
            method: ``"ddpm"`` (ancestral, eta = 1) or ``"ddim"`` (uses ``eta``).
            generator: torch.Generator on ``device`` for the initial and ancestral noise.
            return_stages: ``True`` for every step, or the 0-based step indices to keep.
            noise_scale: multiplies the initial and the ancestral noise (the paper's sigma_t, §II-B).
            eta: DDIM stochasticity (ignored by ``"ddpm"``).
            clip: ``x0_hat`` is clamped to ``[-clip, clip]`` at every step; ``None`` disables it.
            noise: optional pre-drawn standard normal noise ``[1 + n_sigma, *shape]`` (index 0 is
                ``x_T``, index ``i`` the ancestral noise of step ``i - 1``), where ``n_sigma`` is
                ``n_steps - 1`` for a stochastic sampler and 0 for ``eta = 0``; replaces ``generator``.
            dtype, device: of the drawn noise; default ``torch.get_default_dtype()`` and the buffers'
                device (a given ``noise`` keeps its own).

        Returns:
            ``x_0 [*shape]``, or ``(x_0, stages)`` when ``return_stages`` is truthy, where ``stages``
            holds ``step`` and ``timestep`` (long ``[S]``, the timestep at which the prediction was
            made), ``x`` (the sample after that step) and ``x0`` (its clean-action prediction), both
            ``[S, *shape]``.
        """
        ts, c_x, c_eps, coef_x0, coef_xt, sigma = self._coefficients(n_steps, method, eta)
        if not noise_scale >= 0.0:
            raise ValueError(f"noise_scale must be >= 0, got {noise_scale!r}")
        if clip is not None and not clip > 0.0:
            raise ValueError(f"clip must be > 0 or None, got {clip!r}")
        dtype = torch.get_default_dtype() if dtype is None else dtype
        device = self.betas.device if device is None else torch.device(device)
        shape = tuple(shape)
        n = len(ts)
        stochastic = sigma[0] > 0.0
        n_noise = self.noise_draws(n_steps, method, eta)
        if noise is None:
            noise = torch.randn((n_noise, *shape), generator=generator, dtype=dtype, device=device)
        elif tuple(noise.shape) != (n_noise, *shape):
            raise ValueError(f"noise must have shape {(n_noise, *shape)} for this sampler, got {tuple(noise.shape)}")
        else:
            device = noise.device
        if noise_scale != 1.0:
            noise = noise * noise_scale
        keep = self.stage_indices(return_stages, n)
        xs, x0s = [], []
        z = noise.unbind(0)
        x = z[0]
        for i, t in enumerate(ts):
            eps = denoiser_fn(x, t)
            x0 = torch.add(x * c_x[i], eps, alpha=-c_eps[i])
            if clip is not None:
                x0 = x0.clamp(-clip, clip)
            x_next = torch.add(x0 * coef_x0[i], x, alpha=coef_xt[i])
            if stochastic and i + 1 < n:
                x_next = x_next.add(z[i + 1], alpha=sigma[i])
            x = x_next
            if i in keep:
                xs.append(x)
                x0s.append(x0)
        if not keep:
            return x
        steps = sorted(keep)
        stages = {
            "step": torch.tensor(steps, dtype=torch.long, device=device),
            "timestep": torch.tensor([ts[i] for i in steps], dtype=torch.long, device=device),
            "x": torch.stack(xs),
            "x0": torch.stack(x0s),
        }
        return x, stages

    @staticmethod
    def stage_indices(return_stages: bool | Sequence[int] | None, n: int) -> frozenset[int]:
        """The 0-based steps ``return_stages`` selects out of ``n`` (True: all; False/None: none)."""
        if return_stages is True:
            return frozenset(range(n))
        if return_stages is False or return_stages is None:
            return frozenset()
        steps = None
        if not isinstance(return_stages, str) and getattr(return_stages, "dtype", None) not in (torch.bool, bool):
            try:  # any iterable of integers (list, range, numpy or torch integer arrays); not a bare int
                items = list(return_stages)
                steps = None if any(isinstance(s, bool) for s in items) else [operator.index(s) for s in items]
            except TypeError:
                pass
        if steps is None:
            raise ValueError(f"return_stages must be True, False or a sequence of step indices (integers in "
                             f"[0, {n - 1}]), got {return_stages!r}")
        bad = [s for s in steps if not 0 <= s < n]
        if bad:
            raise ValueError(f"return_stages indices must be in [0, {n - 1}] for n_steps={n}, got {bad}")
        return frozenset(steps)
