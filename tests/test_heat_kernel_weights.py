"""benchmarks/heat_kernel_weights.py: the statistics behind the heat-kernel weight tables."""

from __future__ import annotations

from pathlib import Path

import torch
from scripts import load_script

ROOT = Path(__file__).resolve().parents[1]


def load():
    return load_script("benchmarks/heat_kernel_weights.py")


def test_random_strengths_are_symmetric_sigmoid_graphs_without_self_loops():
    weights = load()
    strength = weights.random_strengths(5, 10, scale=1.0, seed=0)
    torch.testing.assert_close(strength, strength.transpose(-1, -2))
    assert torch.all(strength.diagonal(dim1=-2, dim2=-1) == 0)
    off = strength[:, ~torch.eye(5, dtype=torch.bool)]
    assert torch.all((off > 0) & (off < 1))
