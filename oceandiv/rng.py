"""Counter-based random streams, one per environment, drawn in one batched tensor program.

Why not ``torch.Generator``: a batch of ``E`` envs must produce exactly the numbers that ``E``
single envs with the same seeds produce, while drawing for all envs at once (no Python loop over
envs). A single generator shared by the batch cannot do that. Here every number is a pure function
``hash(seed[e], counter[e], element)`` (SplitMix64 finaliser, Steele, Lea & Flood 2014, "Fast
splittable pseudorandom number generators", OOPSLA), so env ``e`` sees the same stream whatever
batch it is part of, on CPU and CUDA alike.

Each draw advances the per-env ``counter`` by one; ``reseed`` restarts the stream of the envs in a
mask. Integer arithmetic wraps modulo 2**64 in int64 tensors, which SplitMix64 relies on.

Draws can run inside ``torch.compile`` graphs (the data-collection env draws its step's noise in
its compiled task update): the element offsets ``arange(n) * golden`` come from a per-size table
built eagerly, because inductor miscompiles that product when it fuses it with the ``arange``
(wrong bits from 16 elements on, the vectorised kernel, in torch 2.13); the integer hash and the
uniform draws compile to the same bits as eager, normal draws (log, cos) to within an ulp or two,
as inductor's vectorised math may round differently from ATen's (tests/test_rng.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

__all__ = ["BatchRNG", "env_seeds", "resumed_first_env", "RESUME_ENV_STRIDE", "splitmix64", "derive_seeds",
           "stream_seed"]


def _signed(c: int) -> int:
    """A 64-bit unsigned constant as the int64 with the same bits."""
    return c - (1 << 64) if c >= (1 << 63) else c


_GOLDEN = _signed(0x9E3779B97F4A7C15)
_M1 = _signed(0xBF58476D1CE4E5B9)
_M2 = _signed(0x94D049BB133111EB)
_STREAM = _signed(0xD1B54A32D192ED03)


def _shr(x: torch.Tensor, s: int) -> torch.Tensor:
    """Logical right shift of int64 bits (torch's ``>>`` is arithmetic on signed ints)."""
    return (x >> s) & ((1 << (64 - s)) - 1)


def splitmix64(x: torch.Tensor) -> torch.Tensor:
    """SplitMix64 finaliser on int64 tensors: a bijective 64-bit mix with good avalanche."""
    z = x + _GOLDEN
    z = (z ^ _shr(z, 30)) * _M1
    z = (z ^ _shr(z, 27)) * _M2
    return z ^ _shr(z, 31)


def env_seeds(seed: int, n: int, first: int = 0, device: torch.device | str | None = None) -> torch.Tensor:
    """Stream seeds ``[n]`` (int64) of envs ``first .. first + n - 1`` of a run seeded ``seed``.

    ``splitmix64(seed) + index``: an env is identified by (run seed, env index), so runs with
    different seeds share no env (with ``seed + index``, the run seeded 1 would replay envs 1, 2, ...
    of the run seeded 0), while envs ``first ..`` of any batch are the same envs as in one larger
    batch (a worker of a distributed collection passes its offset as ``first``).
    """
    base = splitmix64(torch.tensor(int(seed), dtype=torch.int64, device=device))
    return base + (int(first) + torch.arange(int(n), dtype=torch.int64, device=device))


#: Env indices reserved per frame of a run for the envs of a part continued after it: a run of
#: up to this many envs side by side (all workers together) never replays its earlier parts' envs.
RESUME_ENV_STRIDE = 2**20


def resumed_first_env(frames_done: int, n_envs: int) -> int:
    """First env index of ``n_envs`` envs (all workers together) that continue a run after
    ``frames_done`` frames.

    ``frames_done * RESUME_ENV_STRIDE``: a part continued after ``f`` frames uses envs
    ``f * stride .. f * stride + n - 1``; the first part ``0 .. n - 1``. Parts start at distinct
    frame counts, so their envs never overlap, whatever number of envs each part runs (a run
    collected by workers may continue in one process, with another ``env.n_envs`` or
    ``collector.num_workers``). ``frames_done * n_envs`` overlapped when the env count changed.
    """
    if not 1 <= int(n_envs) <= RESUME_ENV_STRIDE:
        raise ValueError(f"a run continues with 1 to {RESUME_ENV_STRIDE} envs side by side, got {n_envs}")
    return int(frames_done) * RESUME_ENV_STRIDE


def derive_seeds(seeds: torch.Tensor, salt: int) -> torch.Tensor:
    """Seeds of a family of side streams derived from stream seeds ``seeds`` (int64) by a 64-bit
    ``salt``: ``splitmix64(seeds ^ salt)``. Distinct salts give families that share no stream with
    each other nor with the parents (SplitMix64 is a bijection), e.g. an env's positioning noise
    and its sea, which must not shift the task's draws."""
    return splitmix64(seeds ^ _signed(int(salt)))


def stream_seed(seed: int, purpose: str) -> int:
    """The seed of the ``torch.Generator`` that serves ``purpose`` (``"torch"``, ``"diffusion_actor"``,
    ...) in a run seeded ``seed``: SplitMix64 of the seed salted with a hash of the purpose, as a
    non-negative 63-bit int. Seeding generators ``seed``, ``seed + 1``, ... instead would give
    run 0's second generator run 1's first stream, coupling the replicates of a seed sweep."""
    import hashlib

    salt = int.from_bytes(hashlib.blake2b(purpose.encode(), digest_size=8).digest(), "little")
    mixed = derive_seeds(torch.tensor(_signed(int(seed) % (1 << 64)), dtype=torch.int64), salt)
    return int(mixed) & ((1 << 63) - 1)


@torch.compiler.disable
def _golden_offsets(n: int, device: torch.device) -> torch.Tensor:
    """``arange(n) * golden`` (int64, wrapping), computed eagerly; see the module docstring."""
    return torch.arange(n, device=device, dtype=torch.int64) * _GOLDEN


class BatchRNG:
    """Independent, reproducible random streams for a batch of environments.

    Args:
        seeds: int64 tensor ``[*E]`` of per-env seeds (or a sequence of ints).
        device: where the counters live; draws are made there.

    Draws are shaped ``[*E, *shape]``. Env ``e``'s numbers depend only on ``seeds[e]`` and on how
    many draws that env has made since its last ``reseed``.
    """

    def __init__(self, seeds: torch.Tensor | Sequence[int], device: torch.device | str | None = None):
        seeds = torch.as_tensor(seeds, dtype=torch.int64, device=device)
        self.seed = seeds.clone()
        self.counter = torch.zeros_like(seeds)
        self._offsets: dict[tuple, torch.Tensor] = {}  # (n, device) -> arange(n) * golden

    @property
    def batch_shape(self) -> torch.Size:
        return self.seed.shape

    @property
    def device(self) -> torch.device:
        return self.seed.device

    def reseed(self, seeds: torch.Tensor | None = None, mask: torch.Tensor | None = None) -> None:
        """Restart the streams of the envs in ``mask`` (all if None).

        With ``seeds`` given, those envs take the new seeds; without, each derives a fresh seed from
        its current one, so successive episodes of one env differ yet stay reproducible.
        """
        new = splitmix64(self.seed ^ _STREAM) if seeds is None else torch.as_tensor(
            seeds, dtype=torch.int64, device=self.device).expand_as(self.seed)
        if mask is None:
            self.seed = new.clone()
            self.counter = torch.zeros_like(self.counter)
        else:
            self.seed = torch.where(mask, new, self.seed)
            self.counter = torch.where(mask, torch.zeros_like(self.counter), self.counter)

    def bits(self, *shape: int) -> torch.Tensor:
        """Raw 64-bit draws ``[*E, *shape]`` as int64; advances every env's counter by one."""
        n = math.prod(shape)
        offsets = self._offsets.get((n, self.device))
        if offsets is None:
            offsets = self._offsets[n, self.device] = _golden_offsets(n, self.device)
        key = splitmix64(self.seed * _M2 + self.counter * _STREAM)
        self.counter = self.counter + 1
        out = splitmix64(key.unsqueeze(-1) + offsets)
        return out.reshape(*self.seed.shape, *shape)

    def uniform(self, *shape: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """Uniform draws in the open interval (0, 1), ``[*E, *shape]``."""
        b = self.bits(*shape)
        # (m + 0.5) 2^-k with k = mantissa bits: m + 0.5 and both ends, 2^-(k+1) and 1 - 2^-(k+1),
        # are exact (one more bit would round the top draw to 1.0).
        if dtype == torch.float64:
            return (_shr(b, 12).to(dtype) + 0.5) * 2.0**-52
        return (_shr(b, 41).to(dtype) + 0.5) * 2.0**-23

    def normal(self, *shape: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """Standard normal draws ``[*E, *shape]`` (Box-Muller on two uniform streams)."""
        u = self.uniform(2, *shape, dtype=dtype)
        u1, u2 = u.unbind(len(self.seed.shape))
        return torch.sqrt(-2.0 * torch.log(u1)) * torch.cos(2.0 * math.pi * u2)
