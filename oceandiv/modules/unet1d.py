"""Conditional 1-D U-Net noise predictor over action chunks, laid out channels-last for small CPU batches.

Idea from the ConditionalUnet1D of Chi et al. 2023 ("Diffusion Policy: Visuomotor Policy Learning via
Action Diffusion", RSS, §IV-A): the action chunk is a 1-D signal (time = length, action components =
channels) processed by Conv1d + GroupNorm + Mish residual blocks whose features are modulated by FiLM
(Perez et al. 2018, AAAI) from a global conditioning vector. Here the conditioning is
``concat[MLP(s), TimeEmb(t)]`` with ``TimeEmb(t) = MLP(sinusoidal(t))`` (the paper, §II-A, eqs. 2 and 4;
sinusoids of Vaswani et al. 2017, "Attention Is All You Need", §3.5).

Layout (``c0, c1 = channels``; ``L0 = H``, ``L1 = ceil(H / 2)``, no resampling when ``H == 1``)::

    x [N,H,A] -> down0: ResBlock(A->c0)          -> skip0 -> stride-2 conv    (L0 -> L1)
              -> down1: ResBlock(c0->c1)         -> skip1
              -> mid:   ResBlock(c1->c1)
              -> up1:   ResBlock([h, skip1]->c0) -> sub-pixel conv upsample   (L1 -> L0)
              -> up0:   ResBlock([h, skip0]->c0) -> Conv-GN-Mish -> 1x1 conv -> eps [N,H,A]

Speed (CPU eager at N ~ 10 rows is dominated by per-op overhead, see benchmarks/bench_policy.py):

- Activations stay ``[N, L, C]`` (the action layout); a convolution is pad + unfold + one ``addmm``
  (``conv1d_cl``), 2-3x faster than ``F.conv1d`` at these sizes.
- A kernel is trimmed to ``min(kernel_size, 2 L - 1)`` taps, the only ones that ever see data at
  length ``L``. With ``H == 1`` the network runs on ``[N, C]`` and every convolution is one ``addmm``.
- Each Conv-GroupNorm-Mish is one module (one Python call), and residual projections are
  accumulated by ``addmm``.
- One Linear produces every block's FiLM scale and bias at once. It is linear in the conditioning,
  so ``conditioned`` splits it into a state part (once per decision) and a time part (one table row
  per sampling timestep); a denoising step then costs one add for all the conditioning.
- ``conditioned(..., compiled=True)`` runs the body through ``torch.compile`` (inductor), which fuses
  the GroupNorm, Mish and FiLM ops between the matmuls: about 2x faster per denoising step on this
  CPU (benchmarks/bench_policy.py --compile), for ~15 s of compilation per row count.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from oceandiv.compiling import compile_step

__all__ = [
    "ConditionalUnet1D",
    "Conv1dCL",
    "ConvNormMish",
    "ResBlockCL",
    "SinusoidalEmbedding",
    "conv1d_cl",
    "group_count",
    "group_norm_cl",
    "group_norm_mish_rows",
]


def group_count(channels: int, max_groups: int, min_group_channels: int = 8) -> int:
    """GroupNorm groups for ``channels``: the largest divisor ``G <= max_groups`` with
    ``channels / G >= min_group_channels`` (1 if none).

    Why a minimum: with length-1 chunks (H = 1) a group's statistics come from its channels alone,
    and a group of 2 channels maps every pair to +-1; such a denoiser does not learn (measured: loss
    0.49 vs 0.06 after 300 Adam steps with groups of 2 vs >= 4 channels).
    """
    if max_groups < 1 or min_group_channels < 1:
        raise ValueError(f"n_groups and min_group_channels must be >= 1, got {max_groups}, {min_group_channels}")
    fits = [
        g for g in range(1, min(channels, max_groups) + 1)
        if channels % g == 0 and channels // g >= min_group_channels
    ]
    return max(fits, default=1)


class SinusoidalEmbedding(nn.Module):
    """``[sin(t w_i), cos(t w_i)]`` with ``w_i = 10000^(-i / (dim/2 - 1))`` (Vaswani et al. 2017, §3.5).

    ``t`` is ``[N]`` (long or float diffusion steps); the output is ``[N, dim]`` in the buffer dtype.
    """

    def __init__(self, dim: int):
        super().__init__()
        if dim < 4 or dim % 2:
            raise ValueError(f"embed_dim must be an even integer >= 4, got {dim}")
        half = dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float64) / (half - 1))
        self.register_buffer("freqs", freqs.to(torch.get_default_dtype()))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        arg = t.to(self.freqs.dtype).unsqueeze(-1) * self.freqs
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


def conv1d_cl(
    x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, kernel_size: int, stride: int = 1
) -> torch.Tensor:
    """Zero-padded 1-D convolution of channels-last ``x [N, L, C_in]`` (or ``[N, C_in]`` for L = 1).

    ``weight`` is ``[C_in * k, C_out]``: ``nn.Conv1d``'s ``[C_out, C_in, k]`` flattened and transposed,
    so the call is im2col (pad + unfold) and one ``addmm`` with no per-call weight transpose. At
    N ~ 10 rows this costs a third to a half of ``F.conv1d``.
    ``L_out = floor((L + 2 (k // 2) - k) / stride) + 1``.
    """
    if x.dim() == 2:
        return x @ weight if bias is None else torch.addmm(bias, x, weight)
    if kernel_size > 1 or stride > 1:
        pad = kernel_size // 2
        x = F.pad(x, (0, 0, pad, pad)).unfold(1, kernel_size, stride)  # [N, L_out, C_in, k]
    n, length = x.shape[:2]
    cols = x.reshape(n * length, -1)
    out = cols @ weight if bias is None else torch.addmm(bias, cols, weight)
    return out.view(n, length, -1)


def group_norm_cl(x: torch.Tensor, num_groups: int, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """GroupNorm (Wu & He 2018, ECCV; eps 1e-5) of channels-last ``[N, L, C]`` or ``[N, C]`` input.

    The ``[N, L, C]`` case goes through a transposed view: cheaper here than normalising the
    ``[N, L, G, C/G]`` view by hand (several ops).
    """
    if x.dim() == 2:
        return F.group_norm(x, num_groups, weight, bias)
    return F.group_norm(x.transpose(1, 2), num_groups, weight, bias).transpose(1, 2)


_ROWS_PATH_MIN_NUMEL = 4096
"""Below ~5 k elements the rows path's ten small ops cost more than the two ATen calls (measured
on this CPU: 0.96x at 80 x 64, 2-3x slower at 10 rows, 0.5x at 320 x 64 and 320 x 128)."""


def group_norm_mish_rows(
    x: torch.Tensor, num_groups: int, weight: torch.Tensor, bias: torch.Tensor, eps: float = 1e-5
) -> torch.Tensor:
    """``Mish(GroupNorm(x))`` of ``[N, C]`` rows, for the sampler (no autograd): the numbers of
    ``F.mish(F.group_norm(x, ...))`` up to float rounding in half the time at ~300 rows on CPU
    (``ConvNormMish`` takes it from 4096 elements up, see ``_ROWS_PATH_MIN_NUMEL``).

    Why not the ATen kernels: at ``[320, 64]`` ``F.group_norm`` and ``F.mish`` took two thirds of a
    50-step decision (benchmarks/bench_policy.py --profile). Here the normalisation is four
    vectorised elementwise/reduction ops, and Mish uses ``tanh(softplus(x)) = w / (w + 2)`` with
    ``w = e^x (e^x + 2)`` (exact; ``x`` clamped at 20 inside the exponent, where ``w / (w + 2) = 1``
    in float32 already), which avoids ``log1p`` and ``tanh``.
    """
    n, c = x.shape
    v = x.view(n, num_groups, c // num_groups)
    centred = v - v.mean(-1, keepdim=True)
    inv_std = (centred * centred).mean(-1, keepdim=True).add_(eps).rsqrt_()
    h = torch.addcmul(bias, centred.mul_(inv_std).view(n, c), weight)
    e = h.clamp(max=20.0).exp_()
    w = (e + 2.0).mul_(e)
    return w.div_(w + 2.0).mul_(h)


def _conv_weight(in_channels: int, out_channels: int, kernel_size: int) -> nn.Parameter:
    """``[C_in k, C_out]`` weight initialised like ``nn.Conv1d`` (Kaiming uniform, a = sqrt(5))."""
    weight = torch.empty(out_channels, in_channels * kernel_size)
    nn.init.kaiming_uniform_(weight, a=math.sqrt(5.0))
    return nn.Parameter(weight.t().contiguous())


def _conv_bias(in_channels: int, out_channels: int, kernel_size: int) -> nn.Parameter:
    """``[C_out]`` bias initialised like ``nn.Conv1d`` (uniform in +-1/sqrt(fan_in))."""
    bound = 1.0 / math.sqrt(in_channels * kernel_size)
    return nn.Parameter(torch.empty(out_channels).uniform_(-bound, bound))


def _check_kernel(kernel_size: int) -> None:
    if kernel_size < 1 or kernel_size % 2 == 0:
        raise ValueError(f"kernel_size must be a positive odd integer, got {kernel_size}")


class Conv1dCL(nn.Module):
    """``conv1d_cl`` as a module: ``[N, L, C_in] -> [N, L_out, C_out]``."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 1, stride: int = 1):
        super().__init__()
        _check_kernel(kernel_size)
        self.kernel_size, self.stride = kernel_size, stride
        self.weight = _conv_weight(in_channels, out_channels, kernel_size)
        self.bias = _conv_bias(in_channels, out_channels, kernel_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return conv1d_cl(x, self.weight, self.bias, self.kernel_size, self.stride)


class ConvNormMish(nn.Module):
    """Conv1dCL -> GroupNorm -> Mish (Misra 2019, "Mish: A Self Regularized Non-Monotonic Activation").

    One module holding all four tensors (``weight``, ``bias``, ``norm_weight``, ``norm_bias``), so a use
    costs one Python module call instead of three (~1.5 us each, a tenth of a denoising step).
    """

    def __init__(
        self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int, min_group_channels: int
    ):
        super().__init__()
        _check_kernel(kernel_size)
        self.kernel_size = kernel_size
        self.num_groups = group_count(out_channels, n_groups, min_group_channels)
        self.weight = _conv_weight(in_channels, out_channels, kernel_size)
        self.bias = _conv_bias(in_channels, out_channels, kernel_size)
        self.norm_weight = nn.Parameter(torch.ones(out_channels))
        self.norm_bias = nn.Parameter(torch.zeros(out_channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = conv1d_cl(x, self.weight, self.bias, self.kernel_size)
        if h.dim() == 2 and not h.requires_grad and h.numel() >= _ROWS_PATH_MIN_NUMEL:
            return group_norm_mish_rows(h, self.num_groups, self.norm_weight, self.norm_bias)
        return F.mish(group_norm_cl(h, self.num_groups, self.norm_weight, self.norm_bias))


class ResBlockCL(nn.Module):
    """``h = ConvNormMish(x); h = scale * h + bias; h = ConvNormMish(h); return h + x W_proj``.

    ``scale`` and ``bias`` are ``[N, 1, C_out]`` (or ``[N, C_out]``) FiLM terms supplied by the caller
    (the U-Net computes every block's terms with one Linear). Terms with one more leading dimension,
    ``[M, 1, (1,) C_out]`` with ``N = M R``, are shared by ``R`` consecutive rows (the K candidates of
    one state), so the sampler never materialises them per row. ``W_proj [C_in, C_out]`` is a bias-free 1x1
    convolution when the channel count changes, else the identity; its product is accumulated into
    ``h`` by one ``addmm``. A bias there would be redundant: every consumer of a block output is affine.
    """

    def __init__(
        self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int, min_group_channels: int
    ):
        super().__init__()
        self.out_channels = out_channels
        self.block1 = ConvNormMish(in_channels, out_channels, kernel_size, n_groups, min_group_channels)
        self.block2 = ConvNormMish(out_channels, out_channels, kernel_size, n_groups, min_group_channels)
        self.proj_weight = _conv_weight(in_channels, out_channels, 1) if in_channels != out_channels else None

    def forward(self, x: torch.Tensor, scale: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        h = self.block1(x)
        if scale.dim() > h.dim():
            h = torch.addcmul(bias, h.view(scale.shape[0], -1, *h.shape[1:]), scale).view(h.shape)
        else:
            h = torch.addcmul(bias, h, scale)
        h = self.block2(h)
        if self.proj_weight is None:
            return h + x
        if x.dim() == 2:
            return torch.addmm(h, x, self.proj_weight)
        rows = torch.addmm(h.reshape(-1, h.shape[-1]), x.reshape(-1, x.shape[-1]), self.proj_weight)
        return rows.view(h.shape)


def _trim(kernel_size: int, length: int) -> int:
    """Taps of a centred odd kernel that can touch data at sequence length ``length``."""
    return min(kernel_size, 2 * length - 1)


class ConditionalUnet1D(nn.Module):
    """Two-level conditional 1-D U-Net: ``eps_theta(x_t, t, s)`` for action chunks ``[N, H, A]``.

    Args:
        action_dim: A, action components (channels).
        horizon: H, chunk length (>= 1); fixed at construction so kernels and resampling fit it.
        state_dim: dimension of the conditioning state ``s`` (the encoded observation history).
        channels: ``(c0, c1)`` widths of the two resolution levels.
        embed_dim: width of the state and time embeddings (the paper's 256).
        time_hidden: hidden width of the time MLP ``Linear(E, time_hidden) - Mish - Linear(time_hidden, E)``;
            ``None`` is Diffusion Policy's ``4 * embed_dim``. 256, the paper's diffusion hidden-layer
            size (Table I), is a quarter of the time MLP's arithmetic, the largest term of an
            update at batch 64 (benchmarks/bench_update.py).
        kernel_size: odd convolution kernel (trimmed per level, see ``_trim``).
        n_groups: maximum GroupNorm groups (the anchor's 8).
        min_group_channels: minimum channels per GroupNorm group (see ``group_count``).

    ``forward(x_t, t, state)`` is the training call. For sampling, ``encode_state`` once per decision
    and ``conditioned(state_emb, timesteps)`` give a ``(x_t, t: int) -> eps`` function that reuses the
    state and time terms across denoising steps (identical numbers, fewer ops).
    """

    # The compiled sampler bodies (``conditioned(compiled=True)``), one per device, made on first use.
    # They are caches, not state: copies and pickles of the module leave them out and compile anew.
    _compiled_bodies: dict | None = None

    def __init__(
        self,
        action_dim: int,
        horizon: int,
        state_dim: int,
        channels: Sequence[int] = (64, 128),
        embed_dim: int = 256,
        time_hidden: int | None = None,
        kernel_size: int = 3,
        n_groups: int = 8,
        min_group_channels: int = 8,
    ):
        super().__init__()
        for name, v in (("action_dim", action_dim), ("horizon", horizon), ("state_dim", state_dim)):
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if len(channels) != 2 or min(channels) < 1:
            raise ValueError(f"channels must be two positive widths (c0, c1), got {tuple(channels)}")
        _check_kernel(kernel_size)
        c0, c1 = (int(c) for c in channels)
        self.action_dim, self.horizon, self.state_dim = int(action_dim), int(horizon), int(state_dim)
        self.embed_dim = int(embed_dim)
        time_hidden = 4 * self.embed_dim if time_hidden is None else time_hidden
        if int(time_hidden) != time_hidden or time_hidden < 1:
            raise ValueError(f"time_hidden must be an integer >= 1, got {time_hidden!r}")
        self.len0 = self.horizon
        self.len1 = (self.horizon + 1) // 2
        k0, k1 = _trim(kernel_size, self.len0), _trim(kernel_size, self.len1)

        self.state_encoder = nn.Sequential(
            nn.Linear(state_dim, embed_dim), nn.Mish(), nn.Linear(embed_dim, embed_dim)
        )
        self.time_encoder = nn.Sequential(
            SinusoidalEmbedding(embed_dim),
            nn.Linear(embed_dim, int(time_hidden)),
            nn.Mish(),
            nn.Linear(int(time_hidden), embed_dim),
        )
        groups = (n_groups, min_group_channels)
        self.down0 = ResBlockCL(action_dim, c0, k0, *groups)
        self.down1 = ResBlockCL(c0, c1, k1, *groups)
        self.mid = ResBlockCL(c1, c1, k1, *groups)
        self.up1 = ResBlockCL(2 * c1, c0, k1, *groups)
        self.up0 = ResBlockCL(2 * c0, c0, k0, *groups)
        self.resample = self.len0 > 1
        if self.resample:
            self.downsample = Conv1dCL(c0, c0, 3, stride=2)
            # Sub-pixel upsampling: each position emits the channels of two output positions.
            self.upsample = Conv1dCL(c0, 2 * c0, _trim(3, self.len1))
        self.head = ConvNormMish(c0, c0, k0, *groups)
        self.out = Conv1dCL(c0, action_dim)

        # One Linear for all FiLM terms: (scale, bias) of down0, down1, mid, up1, up0 in that order.
        blocks = (self.down0, self.down1, self.mid, self.up1, self.up0)
        self._film_sizes = [c for b in blocks for c in (b.out_channels, b.out_channels)]
        self.film = nn.Linear(2 * embed_dim, sum(self._film_sizes))
        with torch.no_grad():
            # Scale terms start near 1 so each FiLM starts near the identity.
            for part, size in zip(self.film.bias.split(self._film_sizes)[::2], self._film_sizes[::2]):
                part += 1.0

    def encode_state(self, state: torch.Tensor) -> torch.Tensor:
        """``MLP(s)``: ``[N, state_dim] -> [N, embed_dim]``."""
        if state.shape[-1] != self.state_dim:
            raise ValueError(f"state last dim must be state_dim={self.state_dim}, got {tuple(state.shape)}")
        return self.state_encoder(state)

    def forward(
        self,
        x_t: torch.Tensor,
        t: torch.Tensor,
        state: torch.Tensor | None = None,
        *,
        state_emb: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Predict the noise ``eps [N, H, A]`` in ``x_t [N, H, A]`` at steps ``t [N]`` given ``state [N, S]``.

        Pass ``state_emb = encode_state(state)`` instead of ``state`` to reuse an embedding.
        """
        if (state is None) == (state_emb is None):
            raise ValueError("pass exactly one of state or state_emb")
        if state_emb is None:
            state_emb = self.encode_state(state)
        if t.dim() == 0:
            t = t.expand(x_t.shape[0])
        cond = F.mish(torch.cat([state_emb, self.time_encoder(t)], dim=-1))
        return self._unet(x_t, self.film(cond))

    def __getstate__(self):
        state = super().__getstate__()
        state.pop("_compiled_bodies", None)
        return state

    def compiled_body(self, device: torch.device | str) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """The U-Net body ``(x [N, H, A], film) -> eps`` through :func:`oceandiv.compiling.compile_step`
        for ``device``, compiled on its first call and again for each new row count (inductor
        specialises on shapes); it reads the module's current parameters at every call."""
        key = str(torch.device(device))
        if self._compiled_bodies is None:
            self._compiled_bodies = {}
        if key not in self._compiled_bodies:
            self._compiled_bodies[key] = compile_step(self._unet, key)
        return self._compiled_bodies[key]

    def conditioned(
        self, state_emb: torch.Tensor, timesteps: Sequence[int], repeats: int = 1, compiled: bool = False
    ) -> Callable[[torch.Tensor, int], torch.Tensor]:
        """A sampler denoiser ``(x_t [N*repeats, H, A], t: int) -> eps`` for fixed states and timesteps.

        ``state_emb [N, E]`` rows are repeated ``repeats`` times consecutively (row ``n`` serves rows
        ``n*repeats .. n*repeats + repeats - 1``, e.g. K candidates per state). The time MLP runs once
        on ``timesteps``; ``t`` passed to the returned function must be one of them. ``compiled``:
        run the body through :meth:`compiled_body` (the same numbers up to float rounding).
        """
        e = self.embed_dim
        w_state, w_time = self.film.weight[:, :e], self.film.weight[:, e:]
        film_state = F.linear(F.mish(state_emb), w_state, self.film.bias)
        if repeats > 1:  # [M, 1, F]: shared by each state's `repeats` rows (see ResBlockCL)
            film_state = film_state.unsqueeze(1)
        t = torch.as_tensor(list(timesteps), dtype=torch.long, device=state_emb.device)
        rows = F.linear(F.mish(self.time_encoder(t)), w_time).unbind(0)
        film_time = dict(zip((int(s) for s in timesteps), rows))
        body = self.compiled_body(state_emb.device) if compiled else self._unet

        def denoise(x_t: torch.Tensor, t: int) -> torch.Tensor:
            return body(x_t, film_state + film_time[t])

        return denoise

    def _unet(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        """The U-Net body given all FiLM terms ``film [N, F]`` (or ``[M, 1, F]`` shared by groups of
        ``N / M`` consecutive rows)."""
        if x.dim() != 3 or x.shape[1:] != (self.horizon, self.action_dim):
            raise ValueError(
                f"x_t must be [N, horizon={self.horizon}, action_dim={self.action_dim}], got {tuple(x.shape)}"
            )
        if self.horizon == 1:
            x = x.squeeze(1)  # length-1 sequences run as [N, C]: every convolution is one addmm
        else:
            film = film.unsqueeze(-2)  # broadcast over the length
        f = film.split(self._film_sizes, dim=-1)
        skip0 = self.down0(x, f[0], f[1])
        h = self.downsample(skip0) if self.resample else skip0
        skip1 = self.down1(h, f[2], f[3])
        h = self.mid(skip1, f[4], f[5])
        h = self.up1(torch.cat([h, skip1], dim=-1), f[6], f[7])
        if self.resample:
            h = self.upsample(h).reshape(h.shape[0], 2 * self.len1, -1)[:, : self.len0]
        h = self.up0(torch.cat([h, skip0], dim=-1), f[8], f[9])
        eps = self.out(self.head(h))
        return eps.unsqueeze(1) if self.horizon == 1 else eps
