"""BatchRNG: per-env streams independent of the batch, and the same bits inside a compiled graph."""

import pytest
import torch

from oceandiv.rng import BatchRNG, resumed_first_env, splitmix64
from oceandiv.compiling import compile_step


def test_batch_equals_single_envs():
    seeds = [3, 17, -4, 2**40 + 1]
    batch = BatchRNG(seeds)
    singles = [BatchRNG([s]) for s in seeds]
    for shape in ((5,), (2, 3)):
        b = batch.uniform(*shape)
        for i, r in enumerate(singles):
            assert torch.equal(b[i], r.uniform(*shape)[0])


def test_uniform_open_interval_and_moments():
    u = BatchRNG(torch.arange(64)).uniform(4096, dtype=torch.float64)
    assert bool((u > 0).all() and (u < 1).all())
    assert abs(u.mean().item() - 0.5) < 0.005 and abs(u.var().item() - 1 / 12) < 0.002
    n = BatchRNG(torch.arange(64)).normal(4096, dtype=torch.float64)
    assert abs(n.mean().item()) < 0.01 and abs(n.std().item() - 1.0) < 0.01


def test_reseed_mask_restarts_only_masked_streams():
    r = BatchRNG([1, 2])
    first = r.uniform(3)
    r.uniform(3)
    r.reseed(torch.tensor([1, 2]), mask=torch.tensor([True, False]))
    again = r.uniform(3)
    assert torch.equal(again[0], first[0]) and not torch.equal(again[1], first[1])


def test_splitmix64_known_value():
    # SplitMix64 of 0 (Vigna's reference splitmix64.c, first output for seed 0): 0xE220A8397B1DCDAF
    assert splitmix64(torch.tensor([0]))[0].item() == 0xE220A8397B1DCDAF - (1 << 64)


def test_compiled_draws_match_eager_bit_for_bit():
    """The env draws inside compiled graphs; inductor must produce the eager bits (it once did not,
    for an ``arange * constant`` fused into the hash: wrong bits from 16 elements on, the
    vectorised kernel; see oceandiv/rng.py). Normal draws go through log and cos, whose vectorised
    versions in inductor's kernels may differ from ATen's by an ulp (seen on an AMD EPYC, AVX2)."""

    def draws(rng):
        return (rng.bits(60), rng.uniform(2, 30), rng.counter), (rng.normal(5, dtype=torch.float64), rng.normal(7))

    seeds = [123456789, -5, 2**62 + 7]
    eager = draws(BatchRNG(seeds))
    compiled = compile_step(draws)(BatchRNG(seeds))
    for e, c in zip(eager[0], compiled[0]):
        assert torch.equal(e, c)
    for e, c in zip(eager[1], compiled[1]):
        ulp = torch.finfo(e.dtype).eps
        torch.testing.assert_close(c, e, rtol=4 * ulp, atol=4 * ulp)


def test_reseed_without_seeds_moves_every_stream_to_a_fresh_reproducible_one():
    """What an env does at each reset after its first: new draws every episode, the same sequence
    of episodes from the same seed."""
    a, b = BatchRNG([7, 8]), BatchRNG([7, 8])
    first = a.uniform(3)
    a.reseed()
    second = a.uniform(3)
    a.reseed()
    third = a.uniform(3)
    assert not torch.equal(first, second) and not torch.equal(second, third) and not torch.equal(first, third)
    assert torch.equal(b.uniform(3), first)
    b.reseed()
    assert torch.equal(b.uniform(3), second)
    b.reseed()
    assert torch.equal(b.uniform(3), third)


def test_uniform_maps_the_extreme_bit_patterns_inside_the_open_interval():
    """All-zero and all-one 64-bit draws (the ends a logical shift must keep apart from 0 and 1,
    also in float32, whose spacing below 1 is 2^-24; log(u) follows in normal())."""
    r = BatchRNG([0, 1])
    r.bits = lambda *shape: torch.tensor([0, -1], dtype=torch.int64).view(2, 1).expand(2, *shape)
    for dtype, step in ((torch.float32, 2.0**-23), (torch.float64, 2.0**-52)):
        u = r.uniform(1, dtype=dtype)
        assert u.dtype == dtype
        assert u[0].item() == step / 2 and u[1].item() == 1 - step / 2
        assert bool((u > 0).all() and (u < 1).all())
    assert bool(torch.isfinite(r.normal(1)).all())


def test_stream_seeds_of_runs_and_purposes_are_distinct_and_stable():
    from oceandiv.rng import stream_seed

    purposes = ["torch", "diffusion_actor", "selector", "diffusion_loss"]
    seeds = {(s, p): stream_seed(s, p) for s in range(50) for p in purposes}
    assert len(set(seeds.values())) == len(seeds)  # seed, seed + 1, ... would collide across runs
    assert all(0 <= v < 2**63 for v in seeds.values())
    assert stream_seed(3, "torch") == stream_seed(3, "torch") == stream_seed(3 + 2**64, "torch")
    assert stream_seed(-1, "torch") != stream_seed(1, "torch")


def test_derived_seed_families_share_no_stream_with_their_parents():
    from oceandiv.rng import derive_seeds

    parents = torch.arange(1000, dtype=torch.int64) * 7919
    a, b = derive_seeds(parents, 0x6A09E667F3BCC908), derive_seeds(parents, 0xBB67AE8584CAA73B)  # > 2**63 too
    assert len(set(torch.cat((parents, a, b)).tolist())) == 3000
    assert torch.equal(a, splitmix64(parents ^ 0x6A09E667F3BCC908))


def test_resumed_runs_play_envs_their_earlier_parts_did_not():
    """Parts continued after f frames with n envs use envs [first, first + n): disjoint whatever the
    env counts (frames x n envs overlapped: 2 workers x 4 envs from frame F, then 4 envs from 2F)."""
    for parts in ([(0, 4), (1, 4), (2, 4)], [(0, 8), (10, 8), (20, 4)], [(0, 1), (80, 64), (81, 2)]):
        used = [set(range(resumed_first_env(f, n), resumed_first_env(f, n) + n)) for f, n in parts]
        for i, earlier in enumerate(used):
            for later in used[i + 1:]:
                assert not earlier & later, parts
    assert resumed_first_env(0, 4) == 0  # a fresh run's envs are 0 .. n - 1
    with pytest.raises(ValueError, match="1 to 1048576 envs"):
        resumed_first_env(5, 2**20 + 1)
