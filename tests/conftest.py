"""Shared test settings: one intra-op thread (CI machines have 2 cores) and float64-friendly seeds."""
import os

import pytest
import torch

torch.set_num_threads(1)
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def gen():
    """A seeded CPU generator; tests that need randomness take it instead of the global RNG."""
    return torch.Generator().manual_seed(1234)
