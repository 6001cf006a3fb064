"""Smooth, seeded procedural seabed, one per environment (docs/DESIGN.md §4.3).

The seabed depth (m, positive down, NED) over the operating area [0, Lx] x [0, Ly] is a sum of a
few low-wavenumber plane cosine modes,

    h(x, y) = c + sum_j A_j cos(kx_j x + ky_j y + phi_j),

with wavelengths log-uniform in ``wavelength_range_m``, uniform directions and phases, and raw
amplitudes proportional to the squared wavelength (times a uniform factor in [0.5, 1]), a red
spectrum in which long undulations carry most of the relief. Each env's modes are then rescaled
so that its depth spans ``depth_range_m`` over the area: the raw field's extremes are taken on a
grid, widened by the bilinear-interpolation error bound (dx^2 max|h_xx| + dy^2 max|h_yy|) / 8
(with max|h_xx| <= sum |A_j| kx_j^2), and that interval is mapped onto the depth range. The range
therefore holds everywhere in the area, not just on the grid; outside it the depth is clamped.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from oceandiv.rng import BatchRNG

__all__ = ["Seabed"]


def _pair(value, name: str, *, ordered: bool) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair of numbers, got {value!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and a > 0 and b > 0):
        raise ValueError(f"{name} must hold two finite numbers > 0, got {value!r}")
    if ordered and not a < b:
        raise ValueError(f"{name} must be (min, max) with min < max, got {value!r}")
    return a, b


class Seabed:
    """Procedural seabed for a batch of environments.

    Args:
        batch_shape: env batch shape ``[*E]``.
        size_m: area (Lx, Ly) in m; x in [0, Lx] (north), y in [0, Ly] (east).
        depth_range_m: (min, max) seabed depth in m over the area, 0 < min < max.
        n_modes: number of cosine modes (int >= 1).
        wavelength_range_m: (min, max) mode wavelengths in m, 0 < min <= max.
        device, dtype: of all buffers and results.

    Call :meth:`reset` before :meth:`depth`. Each reset makes one ``rng.uniform(4, n_modes)``
    draw for all envs.
    """

    def __init__(self, batch_shape: Sequence[int] | int, size_m: Sequence[float] = (200.0, 200.0),
                 depth_range_m: Sequence[float] = (40.0, 60.0), n_modes: int = 8,
                 wavelength_range_m: Sequence[float] = (40.0, 200.0),
                 device: torch.device | str | None = None, dtype: torch.dtype = torch.float32):
        if isinstance(batch_shape, int):
            batch_shape = (batch_shape,)
        self.batch_shape = torch.Size(batch_shape)
        if any(n < 0 for n in self.batch_shape):
            raise ValueError(f"batch_shape must contain non-negative sizes, "
                             f"got {tuple(batch_shape)}")
        self.size_m = _pair(size_m, "size_m", ordered=False)
        self.depth_range_m = _pair(depth_range_m, "depth_range_m", ordered=True)
        lam = _pair(wavelength_range_m, "wavelength_range_m", ordered=False)
        if lam[0] > lam[1]:
            raise ValueError(f"wavelength_range_m must be (min, max) with min <= max, "
                             f"got {wavelength_range_m!r}")
        self.wavelength_range_m = lam
        if isinstance(n_modes, bool) or not isinstance(n_modes, int) or n_modes < 1:
            raise ValueError(f"n_modes must be an int >= 1, got {n_modes!r}")
        self.n_modes = n_modes
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.dtype = dtype
        n_env = self.batch_shape.numel()
        kw = dict(device=self.device, dtype=dtype)
        self._kx = torch.zeros(n_env, 1, n_modes, **kw)
        self._ky = torch.zeros(n_env, 1, n_modes, **kw)
        self._phase = torch.zeros(n_env, 1, n_modes, **kw)
        self._amp = torch.zeros(n_env, n_modes, 1, **kw)
        self._offset = torch.full((n_env, 1, 1), 0.5 * sum(self.depth_range_m), **kw)
        self._ready = False

    def reset(self, rng: BatchRNG, mask: torch.Tensor | None = None) -> None:
        """Draw a new seabed for the envs in ``mask`` (all if None); the others keep theirs."""
        if rng.batch_shape != self.batch_shape:
            raise ValueError(f"rng.batch_shape must equal the seabed batch_shape "
                             f"{tuple(self.batch_shape)}, got {tuple(rng.batch_shape)}")
        if mask is not None:
            mask = torch.as_tensor(mask, device=self.device)
            if mask.dtype != torch.bool or mask.shape != self.batch_shape:
                raise ValueError(f"mask must be a bool tensor of shape {tuple(self.batch_shape)}, "
                                 f"got {mask.dtype} {tuple(mask.shape)}")
            mask = mask.reshape(-1)
        u = rng.uniform(4, self.n_modes, dtype=self.dtype).to(self.device)
        u = u.reshape(-1, 4, self.n_modes)
        lam_lo, lam_hi = self.wavelength_range_m
        lam = lam_lo * (lam_hi / lam_lo) ** u[:, 0]
        k = 2.0 * math.pi / lam
        heading = 2.0 * math.pi * u[:, 1]
        kx, ky = k * torch.cos(heading), k * torch.sin(heading)
        phase = 2.0 * math.pi * u[:, 2]
        raw = lam * lam * (0.5 + 0.5 * u[:, 3])
        sel = slice(None) if mask is None else mask.nonzero().squeeze(-1)
        amp, offset = self._fit(kx[sel], ky[sel], phase[sel], raw[sel])
        if mask is None:
            self._kx, self._ky = kx.unsqueeze(1), ky.unsqueeze(1)
            self._phase, self._amp, self._offset = phase.unsqueeze(1), amp.unsqueeze(-1), offset
        else:
            # out of place: the modes of a full reset under torch.inference_mode() are inference tensors
            self._kx = self._kx.index_put((sel,), kx[sel].unsqueeze(1))
            self._ky = self._ky.index_put((sel,), ky[sel].unsqueeze(1))
            self._phase = self._phase.index_put((sel,), phase[sel].unsqueeze(1))
            self._amp = self._amp.index_put((sel,), amp.unsqueeze(-1))
            self._offset = self._offset.index_put((sel,), offset)
        self._ready = True

    def restored(self) -> None:
        """Mark the seabed drawn once a snapshot has set its modes (:class:`~oceandiv.envs.snapshot.SnapshotMixin`):
        restored into an env never reset, it would otherwise refuse :meth:`depth`."""
        self._ready = True

    def _fit(self, kx: torch.Tensor, ky: torch.Tensor, phase: torch.Tensor,
             raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Scale raw amplitudes ``[e, M]`` so the depth spans the range; returns (amp, offset)."""
        (lx, ly), (d_lo, d_hi) = self.size_m, self.depth_range_m
        # Grid spacing a sixteenth of the shortest wavelength keeps the error margin ~1 %.
        step = self.wavelength_range_m[0] / 16.0
        nx, ny = math.ceil(lx / step) + 1, math.ceil(ly / step) + 1
        kw = dict(device=self.device, dtype=self.dtype)
        gx = torch.linspace(0.0, lx, nx, **kw).view(1, nx, 1)
        gy = torch.linspace(0.0, ly, ny, **kw).view(1, ny, 1)
        # cos(a + b) = cos a cos b - sin a sin b turns the grid into one batched matmul.
        ax = kx.unsqueeze(1) * gx                                   # [e, nx, M]
        by = ky.unsqueeze(1) * gy + phase.unsqueeze(1)              # [e, ny, M]
        left = torch.cat([torch.cos(ax), -torch.sin(ax)], -1) * raw.repeat(1, 2).unsqueeze(1)
        right = torch.cat([torch.cos(by), torch.sin(by)], -1)
        field = torch.bmm(left, right.transpose(1, 2))              # [e, nx, ny]
        dx, dy = lx / (nx - 1), ly / (ny - 1)
        margin = (dx * dx * (raw * kx * kx).sum(-1) + dy * dy * (raw * ky * ky).sum(-1)) / 8.0
        lo = field.amin(dim=(1, 2)) - margin
        hi = field.amax(dim=(1, 2)) + margin
        scale = (d_hi - d_lo) / (hi - lo).clamp_min(torch.finfo(self.dtype).tiny)
        return raw * scale.unsqueeze(-1), (d_lo - scale * lo).view(-1, 1, 1)

    def depth(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Seabed depth (m, positive down) at NED horizontal positions.

        Args:
            x, y: north / east coordinates (m), shaped ``[*E, ...]`` (e.g. ``[*E, A]``).

        Returns:
            Depth shaped like ``x``, within ``depth_range_m`` everywhere.
        """
        if not self._ready:
            raise RuntimeError("Seabed.reset(rng) must be called before depth()")
        if x.shape != y.shape or x.shape[: len(self.batch_shape)] != self.batch_shape:
            raise ValueError(f"x and y must share a shape starting with {tuple(self.batch_shape)}, "
                             f"got {tuple(x.shape)} and {tuple(y.shape)}")
        if x.dtype != self.dtype or y.dtype != self.dtype:
            raise ValueError(f"x and y must have the seabed dtype {self.dtype}, "
                             f"got {x.dtype}, {y.dtype}")
        n_env = self._offset.shape[0]
        xf = x.reshape(n_env, -1, 1)
        yf = y.reshape(n_env, -1, 1)
        arg = torch.addcmul(torch.addcmul(self._phase, xf, self._kx), yf, self._ky).cos_()
        h = torch.baddbmm(self._offset, arg, self._amp)             # [E, P, 1]
        return h.clamp_(*self.depth_range_m).view(x.shape)

    @property
    def mean_depth(self) -> torch.Tensor:
        """Mean seabed depth over the area ``[*E]`` (m), in closed form.

        The area mean of cos(kx x + ky y + phi) over [0, Lx] x [0, Ly] is
        cos(phi + kx Lx / 2 + ky Ly / 2) sinc(kx Lx / 2) sinc(ky Ly / 2), sinc(z) = sin(z) / z.
        """
        if not self._ready:
            raise RuntimeError("Seabed.reset(rng) must be called before mean_depth")
        lx, ly = self.size_m
        hx, hy = 0.5 * lx * self._kx, 0.5 * ly * self._ky
        mean_mode = (torch.cos(self._phase + hx + hy) * torch.sinc(hx / math.pi)
                     * torch.sinc(hy / math.pi))
        return torch.baddbmm(self._offset, mean_mode, self._amp).view(self.batch_shape)

    def mesh(self, env_index: int | Sequence[int] = 0, resolution: int | Sequence[int] = 65
             ) -> tuple[np.ndarray, np.ndarray]:
        """Triangle mesh of one env's seabed over the area, for visualisation.

        Args:
            env_index: index into the batch (an int for 1-D batches, else a tuple).
            resolution: grid points per side (int >= 2) or (nx, ny).

        Returns:
            ``(vertices [nx*ny, 3] float32 (x, y, depth) in NED, triangles [2(nx-1)(ny-1), 3]
            uint32)``, counter-clockwise seen from above (from -z).
        """
        if isinstance(resolution, int):
            resolution = (resolution, resolution)
        try:
            nx, ny = (int(r) for r in resolution)
        except (TypeError, ValueError):
            raise ValueError(f"resolution must be an int or a pair of ints, "
                             f"got {resolution!r}") from None
        if nx < 2 or ny < 2:
            raise ValueError(f"resolution must be >= 2 per side, got {resolution!r}")
        idx = (env_index,) if isinstance(env_index, int) else tuple(env_index)
        flat = torch.arange(self.batch_shape.numel()).view(self.batch_shape)
        try:
            e = int(flat[idx])
        except (IndexError, TypeError, RuntimeError):
            raise ValueError(f"env_index must index batch_shape {tuple(self.batch_shape)}, "
                             f"got {env_index!r}") from None
        lx, ly = self.size_m
        kw = dict(device=self.device, dtype=self.dtype)
        gx, gy = torch.meshgrid(torch.linspace(0.0, lx, nx, **kw),
                                torch.linspace(0.0, ly, ny, **kw), indexing="ij")
        gx, gy = gx.reshape(-1, 1), gy.reshape(-1, 1)
        arg = torch.cos(self._phase[e] + gx * self._kx[e] + gy * self._ky[e])
        h = (arg @ self._amp[e] + self._offset[e, 0]).clamp(*self.depth_range_m).squeeze(-1)
        vertices = torch.stack([gx.squeeze(-1), gy.squeeze(-1), h], -1)
        vertices = vertices.cpu().numpy().astype(np.float32)
        i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
        v00 = (i * ny + j).reshape(-1)
        v10, v01, v11 = v00 + ny, v00 + 1, v00 + ny + 1
        # With x north and y east, (x, y) is left-handed seen from above: v00 -> v01 -> v10 turns
        # counter-clockwise for a viewer looking down.
        tris = np.concatenate([np.stack([v00, v01, v10], -1), np.stack([v10, v01, v11], -1)])
        return vertices, tris.astype(np.uint32)
