"""Conditional 1-D U-Net: building blocks against torch references, shapes, gradients, fast path."""

import math

import pytest
import torch
import torch.nn.functional as F

from oceandiv.modules.unet1d import (
    ConditionalUnet1D,
    SinusoidalEmbedding,
    conv1d_cl,
    group_count,
    group_norm_cl,
    group_norm_mish_rows,
)

SMALL = dict(channels=(16, 32), embed_dim=32)


@pytest.mark.parametrize(
    "k,stride,length", [(1, 1, 5), (3, 1, 1), (3, 1, 2), (3, 1, 8), (5, 1, 4), (3, 2, 8), (3, 2, 5), (3, 2, 2)]
)
def test_conv1d_cl_matches_conv1d(gen, k, stride, length):
    n, cin, cout = 4, 6, 5
    w = torch.randn(cout, cin, k, generator=gen, dtype=torch.float64)
    b = torch.randn(cout, generator=gen, dtype=torch.float64)
    x = torch.randn(n, cin, length, generator=gen, dtype=torch.float64)
    ref = F.conv1d(x, w, b, stride=stride, padding=k // 2)  # [N, C_out, L_out]
    got = conv1d_cl(x.transpose(1, 2), w.reshape(cout, cin * k).t(), b, k, stride)
    torch.testing.assert_close(got, ref.transpose(1, 2))


def test_conv1d_cl_two_dim_is_linear(gen):
    x = torch.randn(3, 4, generator=gen)
    w = torch.randn(4, 7, generator=gen)
    b = torch.randn(7, generator=gen)
    torch.testing.assert_close(conv1d_cl(x, w, b, 1), x @ w + b)
    torch.testing.assert_close(conv1d_cl(x, w, None, 1), x @ w)


def test_group_norm_cl_matches_groupnorm(gen):
    gn = torch.nn.GroupNorm(4, 8).double()
    with torch.no_grad():
        gn.weight.uniform_(0.5, 2.0, generator=gen)
        gn.bias.uniform_(-1.0, 1.0, generator=gen)
    x = torch.randn(3, 8, 5, generator=gen, dtype=torch.float64)  # [N, C, L]
    got = group_norm_cl(x.transpose(1, 2), 4, gn.weight, gn.bias)
    torch.testing.assert_close(got, gn(x).transpose(1, 2))
    x2 = torch.randn(3, 8, generator=gen, dtype=torch.float64)
    torch.testing.assert_close(group_norm_cl(x2, 4, gn.weight, gn.bias), gn(x2.unsqueeze(-1)).squeeze(-1))


def test_group_count():
    assert group_count(64, 8) == 8
    assert group_count(128, 8) == 8
    assert group_count(32, 8) == 4
    assert group_count(16, 8) == 2
    assert group_count(12, 8) == 1
    assert group_count(3, 8) == 1
    assert group_count(12, 8, min_group_channels=1) == 6
    assert group_count(7, 8, min_group_channels=1) == 7
    assert group_count(10, 4, min_group_channels=1) == 2
    with pytest.raises(ValueError, match="n_groups"):
        group_count(8, 0)
    net = ConditionalUnet1D(3, 1, 5, channels=(16, 32), n_groups=8)
    assert (net.down0.block1.num_groups, net.mid.block2.num_groups) == (2, 4)


def test_length_one_denoiser_learns_a_conditional_action():
    """Regression for GroupNorm at H = 1: 150 Adam steps on eps-loss for a = tanh(s) cut the loss by 5x."""
    g = torch.Generator().manual_seed(1)
    torch.manual_seed(0)
    net = ConditionalUnet1D(2, 1, 4, **SMALL)
    abar = torch.cumprod(1 - torch.linspace(1e-4, 0.02, 1000), 0)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)

    def loss(n):
        s = torch.randn(n, 4, generator=g)
        a = torch.tanh(s[:, :2]).unsqueeze(1)
        t = torch.randint(0, 1000, (n,), generator=g)
        eps = torch.randn(n, 1, 2, generator=g)
        ab = abar[t].view(-1, 1, 1)
        return ((net(ab.sqrt() * a + (1 - ab).sqrt() * eps, t, s) - eps) ** 2).mean()

    with torch.no_grad():
        before = loss(2048).item()
    for _ in range(150):
        opt.zero_grad()
        loss(128).backward()
        opt.step()
    with torch.no_grad():
        after = loss(2048).item()
    assert after < 0.2 * before, (before, after)


def test_sinusoidal_embedding_closed_form():
    emb = SinusoidalEmbedding(8).double()  # frequencies are built in the default dtype (float32)
    t = torch.tensor([0, 1, 999])
    out = emb(t)
    for row, tv in enumerate([0.0, 1.0, 999.0]):
        for i in range(4):
            w = torch.tensor(10000.0 ** (-i / 3), dtype=torch.float32).item()
            assert out[row, i].item() == pytest.approx(math.sin(tv * w), abs=1e-9)
            assert out[row, 4 + i].item() == pytest.approx(math.cos(tv * w), abs=1e-9)
    torch.testing.assert_close(emb(t.double()), out)
    with pytest.raises(ValueError, match="embed_dim"):
        SinusoidalEmbedding(7)


@pytest.mark.parametrize("horizon", [1, 2, 3, 4, 8])
@pytest.mark.parametrize("action_dim", [1, 3, 6])
def test_output_shapes(gen, horizon, action_dim):
    net = ConditionalUnet1D(action_dim, horizon, 11, **SMALL)
    x = torch.randn(5, horizon, action_dim, generator=gen)
    s = torch.randn(5, 11, generator=gen)
    t = torch.randint(0, 1000, (5,), generator=gen)
    eps = net(x, t, s)
    assert eps.shape == (5, horizon, action_dim) and eps.dtype == torch.float32
    torch.testing.assert_close(net(x, t.float(), s), eps)
    assert torch.isfinite(eps).all()


@pytest.mark.parametrize("horizon", [1, 4, 8])
def test_gradients_reach_every_parameter(gen, horizon):
    net = ConditionalUnet1D(3, horizon, 9, **SMALL)
    x = torch.randn(6, horizon, 3, generator=gen)
    s = torch.randn(6, 9, generator=gen)
    t = torch.randint(0, 1000, (6,), generator=gen)
    ((net(x, t, s) - torch.randn(6, horizon, 3, generator=gen)) ** 2).mean().backward()
    for name, p in net.named_parameters():
        assert p.grad is not None, name
        assert p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("horizon", [1, 3, 4])
def test_conditioned_fast_path_equals_forward(gen, horizon):
    net = ConditionalUnet1D(2, horizon, 7, **SMALL).double()
    s = torch.randn(3, 7, generator=gen, dtype=torch.float64)
    x = torch.randn(3 * 4, horizon, 2, generator=gen, dtype=torch.float64)
    timesteps = [999, 500, 17, 0]
    with torch.no_grad():  # as the sampler runs it: the rows path of ConvNormMish where it applies
        fn = net.conditioned(net.encode_state(s), timesteps, repeats=4)
    rows = s.repeat_interleave(4, dim=0)  # row n*4 + k belongs to state n
    for tv in timesteps:
        want = net(x, torch.full((12,), tv), rows)  # with autograd: the ATen GroupNorm + Mish
        assert want.requires_grad
        with torch.no_grad():
            torch.testing.assert_close(fn(x, tv), want, rtol=1e-10, atol=1e-12)
    emb = net.encode_state(rows)
    torch.testing.assert_close(net(x, torch.full((12,), 17), state_emb=emb), net(x, torch.full((12,), 17), rows))


@pytest.mark.parametrize("channels,groups", [(64, 8), (128, 8), (16, 2), (24, 1)])
def test_group_norm_mish_rows_matches_aten(gen, channels, groups):
    x = torch.randn(70, channels, generator=gen) * 3.0
    x[0, :4] = torch.tensor([40.0, -40.0, 0.0, 1e-4])  # the exp clamp and both tails
    w = torch.randn(channels, generator=gen)
    b = torch.randn(channels, generator=gen)
    want = F.mish(F.group_norm(x, groups, w, b))
    got = group_norm_mish_rows(x, groups, w, b)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    # large pre-activations (|h| up to ~100): the clamp inside the exponent must keep Mish(h) = h
    big = group_norm_mish_rows(x * 1e3, groups, w * 30, b)
    torch.testing.assert_close(big, F.mish(F.group_norm(x * 1e3, groups, w * 30, b)), rtol=1e-5, atol=1e-5)


def test_sampler_takes_the_rows_path_for_large_batches(gen, monkeypatch):
    """Large no-grad batches go through group_norm_mish_rows, small or autograd ones through ATen."""
    import oceandiv.modules.unet1d as unet

    calls = []
    real = unet.group_norm_mish_rows
    monkeypatch.setattr(unet, "group_norm_mish_rows", lambda *a, **k: calls.append(a[0].shape) or real(*a, **k))
    net = ConditionalUnet1D(3, 1, 5, **SMALL)
    big, small = 4096 // 16, 4  # rows; the narrowest block has 16 channels
    with torch.no_grad():
        net(torch.randn(small, 1, 3), torch.zeros(small, dtype=torch.long), torch.randn(small, 5))
        assert calls == []
        inputs = (torch.randn(big, 1, 3, generator=gen), torch.randint(0, 1000, (big,), generator=gen),
                  torch.randn(big, 5, generator=gen))
        fast = net(*inputs)
        assert len(calls) == 11 and all(shape[0] == big for shape in calls)  # 5 blocks x 2 + head
    calls.clear()
    slow = net(*inputs)  # with autograd: the ATen kernels, the same numbers
    slow.sum().backward()
    assert calls == []
    torch.testing.assert_close(fast, slow.detach(), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("horizon", [1, 4])
def test_rows_are_independent(gen, horizon):
    """GroupNorm normalises per row: a row's output does not depend on the rest of the batch."""
    net = ConditionalUnet1D(3, horizon, 5, **SMALL).double()
    x = torch.randn(4, horizon, 3, generator=gen, dtype=torch.float64)
    s = torch.randn(4, 5, generator=gen, dtype=torch.float64)
    t = torch.tensor([1, 200, 600, 999])
    full = net(x, t, s)
    for i in range(4):
        torch.testing.assert_close(net(x[i : i + 1], t[i : i + 1], s[i : i + 1]), full[i : i + 1])


def test_float64_and_default_size(gen):
    net = ConditionalUnet1D(3, 1, 360).double()
    x = torch.randn(10, 1, 3, generator=gen, dtype=torch.float64)
    eps = net(x, torch.arange(10), torch.zeros(10, 360, dtype=torch.float64))
    assert eps.dtype == torch.float64 and eps.shape == (10, 1, 3)
    assert net.embed_dim == 256


def test_bad_inputs(gen):
    net = ConditionalUnet1D(3, 4, 5, **SMALL)
    s = torch.randn(2, 5)
    with pytest.raises(ValueError, match="horizon=4"):
        net(torch.randn(2, 3, 3), torch.tensor([1, 2]), s)
    with pytest.raises(ValueError, match="exactly one"):
        net(torch.randn(2, 4, 3), torch.tensor([1, 2]))
    with pytest.raises(ValueError, match="state_dim=5"):
        net.encode_state(torch.randn(2, 6))
    with pytest.raises(ValueError, match="kernel_size"):
        ConditionalUnet1D(3, 4, 5, kernel_size=4)
    with pytest.raises(ValueError, match="channels"):
        ConditionalUnet1D(3, 4, 5, channels=(16, 32, 64))
    with pytest.raises(ValueError, match="horizon"):
        ConditionalUnet1D(3, 0, 5)


def test_time_hidden_sets_the_time_mlp_width_and_is_checked():
    assert ConditionalUnet1D(3, 1, 5, embed_dim=32).time_encoder[1].out_features == 128  # 4 x embed_dim
    net = ConditionalUnet1D(3, 1, 5, embed_dim=32, time_hidden=48)
    assert (net.time_encoder[1].out_features, net.time_encoder[3].in_features) == (48, 48)
    with pytest.raises(ValueError, match="time_hidden"):
        ConditionalUnet1D(3, 1, 5, embed_dim=32, time_hidden=0)
