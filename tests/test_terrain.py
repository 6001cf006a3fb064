"""Procedural seabed: range, smoothness, reproducibility, batching, mean depth and mesh."""

import numpy as np
import pytest
import torch

from oceandiv.physics.terrain import Seabed
from oceandiv.rng import BatchRNG

F64 = torch.float64


def dense_grid(n_env, step=0.5, size=200.0, dtype=F64):
    g = torch.arange(0.0, size + 1e-9, step, dtype=dtype)
    x, y = torch.meshgrid(g, g, indexing="ij")
    return x.expand(n_env, *x.shape).contiguous(), y.expand(n_env, *y.shape).contiguous(), g


def seabed(seeds, dtype=F64, **kw):
    sb = Seabed((len(seeds),), dtype=dtype, **kw)
    sb.reset(BatchRNG(seeds))
    return sb


@pytest.mark.parametrize("dtype", [F64, torch.float32])
def test_depth_within_range_and_range_used(dtype):
    seeds = list(range(100, 108))
    sb = seabed(seeds, dtype=dtype)
    x, y, _ = dense_grid(len(seeds), dtype=dtype)
    h = sb.depth(x, y)
    assert h.dtype == dtype
    # Strictly inside: depth() clamps to the range, so a value at a bound would be a clamped one
    # (a fit that overshoots the range inside the area).
    assert h.min().item() > 40.0 and h.max().item() < 60.0
    # The rescaling maps the seabed's own extremes to the range, up to its small margin
    # (measured: [40.01, 59.99] on this grid for these seeds).
    spread = h.amax(dim=(1, 2)) - h.amin(dim=(1, 2))
    assert spread.min().item() > 19.5
    # The range also holds outside the area.
    far = sb.depth(x - 500.0, y + 300.0)
    assert far.min().item() >= 40.0 and far.max().item() <= 60.0


def test_custom_range_and_area():
    sb = seabed([1, 2, 3], size_m=(300.0, 120.0), depth_range_m=(10.0, 15.0), n_modes=3)
    g_x = torch.arange(0.0, 300.01, 1.0, dtype=F64)
    g_y = torch.arange(0.0, 120.01, 1.0, dtype=F64)
    x, y = torch.meshgrid(g_x, g_y, indexing="ij")
    h = sb.depth(x.expand(3, *x.shape).contiguous(), y.expand(3, *y.shape).contiguous())
    assert h.min().item() > 10.0 and h.max().item() < 15.0  # not clamped: fitted to this area's sides
    assert (h.amax(dim=(1, 2)) - h.amin(dim=(1, 2))).min().item() > 4.8


def test_seabed_is_smooth():
    sb = seabed([7, 8, 9, 10])
    x, y, _ = dense_grid(4, step=0.5)
    h = sb.depth(x, y)
    slope = torch.maximum(h.diff(dim=1).abs().amax(), h.diff(dim=2).abs().amax()).item() / 0.5
    assert slope < 1.0  # never steeper than 45 degrees
    # No structure below ~40 m: bilinear interpolation from a 5 m grid reproduces the 0.5 m grid.
    coarse = h[:, ::10, ::10]
    fine = torch.nn.functional.interpolate(coarse.unsqueeze(1), size=h.shape[1:], mode="bilinear",
                                           align_corners=True).squeeze(1)
    assert (fine - h).abs().max().item() < 0.5


def test_seeded_reproducibility_and_batch_equals_single():
    seeds = [3, 4, 5]
    x, y, _ = dense_grid(3, step=5.0)
    h = seabed(seeds).depth(x, y)
    torch.testing.assert_close(seabed(seeds).depth(x, y), h, rtol=0, atol=0)
    for e, s in enumerate(seeds):
        single = seabed([s]).depth(x[e:e + 1], y[e:e + 1])[0]
        torch.testing.assert_close(single, h[e], rtol=1e-12, atol=1e-12)
    other = seabed([6, 7, 8]).depth(x, y)
    assert (other - h).abs().amax(dim=(1, 2)).min().item() > 1.0
    assert (h[0] - h[1]).abs().max().item() > 1.0


def test_masked_reset_changes_only_masked_envs():
    sb = Seabed((4,), dtype=F64)
    rng = BatchRNG([1, 2, 3, 4])
    sb.reset(rng)
    x, y, _ = dense_grid(4, step=10.0)
    before = sb.depth(x, y)
    mask = torch.tensor([False, True, False, True])
    sb.reset(rng, mask)
    after = sb.depth(x, y)
    assert torch.equal(after[~mask], before[~mask])
    assert (after[mask] - before[mask]).abs().amax(dim=(1, 2)).min().item() > 1.0
    assert after.min().item() >= 40.0 and after.max().item() <= 60.0
    sb.reset(rng, torch.zeros(4, dtype=torch.bool))
    assert torch.equal(sb.depth(x, y), after)


def test_depth_shapes_and_mean_depth():
    sb = Seabed((2, 3), dtype=F64)
    sb.reset(BatchRNG(torch.arange(6).view(2, 3)))
    pts = torch.rand(2, 3, 5, generator=torch.Generator().manual_seed(0), dtype=F64) * 200.0
    assert sb.depth(pts, pts.flip(-1)).shape == (2, 3, 5)
    assert sb.depth(pts[..., 0], pts[..., 1]).shape == (2, 3)
    mean = sb.mean_depth
    assert mean.shape == (2, 3)
    g = torch.arange(0.25, 200.0, 0.5, dtype=F64)  # midpoint rule
    gx, gy = torch.meshgrid(g, g, indexing="ij")
    grid_mean = sb.depth(gx.expand(2, 3, *gx.shape).contiguous(),
                         gy.expand(2, 3, *gy.shape).contiguous()).mean(dim=(-2, -1))
    torch.testing.assert_close(mean, grid_mean, rtol=0, atol=1e-3)


def test_mesh_matches_depth_and_covers_area():
    sb = seabed([11, 12])
    nx, ny = 21, 11
    vertices, triangles = sb.mesh(1, (nx, ny))
    assert vertices.shape == (nx * ny, 3) and vertices.dtype == np.float32
    assert triangles.shape == (2 * (nx - 1) * (ny - 1), 3) and triangles.dtype == np.uint32
    assert triangles.max() == nx * ny - 1
    x = torch.tensor(vertices[:, 0], dtype=F64)
    y = torch.tensor(vertices[:, 1], dtype=F64)
    depth = sb.depth(torch.stack([x, x]), torch.stack([y, y]))[1]
    np.testing.assert_allclose(vertices[:, 2], depth.numpy(), rtol=0, atol=1e-4)
    # Seen from above (map: east right, north up) every triangle is counter-clockwise and the
    # triangles tile the 200 m x 200 m area exactly.
    p = vertices[triangles][..., :2].astype(np.float64)  # [M, 3, (north, east)]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    signed = 0.5 * (e1[:, 1] * e2[:, 0] - e1[:, 0] * e2[:, 1])  # cross product in (east, north)
    assert (signed > 0).all()
    assert signed.sum() == pytest.approx(200.0 * 200.0, rel=1e-9)


@pytest.mark.parametrize("kwargs,key", [
    (dict(size_m=(0.0, 200.0)), "size_m"),
    (dict(size_m=(200.0,)), "size_m"),
    (dict(depth_range_m=(60.0, 40.0)), "depth_range_m"),
    (dict(depth_range_m=(-5.0, 40.0)), "depth_range_m"),
    (dict(n_modes=0), "n_modes"),
    (dict(n_modes=2.5), "n_modes"),
    (dict(wavelength_range_m=(100.0, 50.0)), "wavelength_range_m"),
    (dict(batch_shape=(-2,)), "batch_shape"),
])
def test_bad_arguments_name_the_key(kwargs, key):
    args = dict(batch_shape=(2,))
    args.update(kwargs)
    with pytest.raises(ValueError, match=key):
        Seabed(**args)


def test_bad_calls_are_rejected():
    sb = Seabed((2,), dtype=F64)
    with pytest.raises(RuntimeError, match="reset"):
        sb.depth(torch.zeros(2, 3, dtype=F64), torch.zeros(2, 3, dtype=F64))
    with pytest.raises(ValueError, match="rng.batch_shape"):
        sb.reset(BatchRNG([1, 2, 3]))
    rng = BatchRNG([1, 2])
    with pytest.raises(ValueError, match="mask"):
        sb.reset(rng, torch.tensor([True]))
    sb.reset(rng)
    with pytest.raises(ValueError, match="x and y"):
        sb.depth(torch.zeros(2, 3, dtype=F64), torch.zeros(2, 4, dtype=F64))
    with pytest.raises(ValueError, match="x and y"):
        sb.depth(torch.zeros(3, 3, dtype=F64), torch.zeros(3, 3, dtype=F64))
    with pytest.raises(ValueError, match="dtype"):
        sb.depth(torch.zeros(2, 3), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="resolution"):
        sb.mesh(0, 1)
    with pytest.raises(ValueError, match="env_index"):
        sb.mesh(5, 8)
